"""The result store of a sweep: one file per cell, named by the hash of its resolved config.

    DIR/cells/<hash>.npz   the cell's arrays (as in results.npz, for its one method) and
                           ``meta_json``: its config, hash, wall time, diverged seeds, versions,
                           git commit, devices; written atomically (files.write_atomic)
    DIR/index.jsonl        one JSON line per event: {"hash", "status": running | done | failed |
                           interrupted, "name", "axes", "time", ...}; a done line also carries the
                           config, wall time, diverged count, versions and git commit

A cell is finished exactly when its file exists and the config stored in it equals the cell's
(so a changed config is a new file, never mixed with an old one). The index is an append-only
log for people and for ``pgsd table``/``pgsd plot``; it is repaired from the cell files, never
trusted over them: a run killed after a cell file landed but before its index line was written
gets that line on the next run ("recovered": true). A torn last line (a kill inside a write)
is skipped by the reader and the next line starts on a fresh line.

The hash is sha256 of the canonical JSON of the config (sorted keys, integral floats written as
integers, so ``alpha = 10`` and ``alpha = 10.0`` are one cell), of the options that decide which
arrays the file holds (a cell stored without its evaluation passes is not the same cell as one
with them) and of STORE_VERSION; it does not depend on Python's hash(), the process, the sweep
file or the order of its axes.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from pgsd_jax import files
from pgsd_jax.experiments.provenance import canonical_json, digest

STORE_VERSION = 1
"""Bumped when the content of a cell file changes meaning (old cells then become new cells)."""


def config_hash(config: dict, arrays: dict | None = None) -> str:
    """16 hex digits of sha256 over the canonical config, the options that decide which arrays
    a cell file holds (``arrays``, e.g. {"evaluate": true, "full": false}) and STORE_VERSION."""
    record = {"config": config, "arrays": arrays or {}, "store_version": STORE_VERSION}
    return digest(record)


class Store:
    """A result store in directory ``root`` (created on first write)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.cells = self.root / "cells"
        self.index = self.root / "index.jsonl"

    def path(self, h: str) -> Path:
        return self.cells / f"{h}.npz"

    # -- cell files -----------------------------------------------------------------------
    def meta(self, h: str) -> dict | None:
        """The meta of cell ``h`` from its file; None when there is no readable file."""
        try:
            with np.load(self.path(h)) as z:
                return json.loads(str(z["meta_json"]))
        except (OSError, KeyError, ValueError):
            return None

    def finished(self, h: str, config: dict, arrays: dict | None = None) -> bool:
        """True when cell ``h`` has a file and it holds exactly ``config`` and ``arrays``."""
        meta = self.meta(h)
        return (
            meta is not None
            and canonical_json(meta["config"]) == canonical_json(config)
            and canonical_json(meta.get("arrays") or {}) == canonical_json(arrays or {})
        )

    def write(self, h: str, arrays: dict, meta: dict) -> None:
        """Write cell ``h`` atomically: arrays plus ``meta_json`` (meta with its hash)."""
        meta = {**meta, "hash": h, "store_version": STORE_VERSION}
        payload = {**arrays, "meta_json": np.array(json.dumps(meta, default=files._plain))}
        files.save_npz(self.path(h), payload, compress=False)

    def load(self, h: str) -> tuple[dict, dict]:
        """(arrays, meta) of cell ``h``."""
        arrays = files.load_npz(self.path(h))
        return arrays, json.loads(str(arrays.pop("meta_json")))

    def clean_temporary(self) -> list[Path]:
        """Remove temporary files left by killed writers (call only while no writer runs)."""
        stale = sorted(self.cells.glob(".*.tmp")) if self.cells.is_dir() else []
        for p in stale:
            p.unlink(missing_ok=True)
        return stale

    # -- the index ------------------------------------------------------------------------
    def log(self, record: dict) -> None:
        """Append one event line to the index (stamped with the time)."""
        line = json.dumps({**record, "time": time.strftime("%Y-%m-%dT%H:%M:%S")}, default=str)
        # No fsync: a kill loses no written line, and after a power cut the index is repaired
        # from the cell files (each fsynced before its rename) on the next run.
        files.append_line(self.index, line, fsync=False)

    def records(self) -> list[dict]:
        """Every readable index line, in order (a torn line is skipped)."""
        if not self.index.exists():
            return []
        out = []
        for text in self.index.read_text().splitlines():
            try:
                rec = json.loads(text)
            except json.JSONDecodeError:
                continue
            if isinstance(rec, dict) and "hash" in rec:
                out.append(rec)
        return out

    def done(self) -> dict[str, dict]:
        """hash -> the last 'done' index record of every cell whose file is present."""
        last = {}
        for rec in self.records():
            if rec.get("status") == "done" and self.path(rec["hash"]).exists():
                last[rec["hash"]] = rec
        return last


def done_record(h: str, name: str, axes: dict, meta: dict, **extra) -> dict:
    """The index line of a finished cell, from its meta."""
    keep = ("config", "wall_s", "diverged", "seeds", "versions", "git_commit", "devices", "tune")
    return {
        "hash": h,
        "status": "done",
        "name": name,
        "axes": axes,
        **{k: meta[k] for k in keep if k in meta},
        **extra,
    }
