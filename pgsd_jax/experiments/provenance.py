"""Where a result came from: the package versions, the git commit, the machine, the command.

Every file of measured numbers (``meta.json`` of a run, a sweep cell, ``tune.json``, the records
under ``docs/results/``) carries :func:`stamp`, so a number can be traced to the command, the
config (and its hash), the code and the machine that produced it.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import os
import platform
import subprocess
import sys
from importlib import metadata

import jax
import numpy as np

from pgsd_jax.experiments.config import repo_root

PACKAGES = ("pgsd-jax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "optax", "numpy", "scipy")


def canonical(obj):
    """Plain JSON-able data with tuples as lists and integral floats as ints (for hashing)."""
    if isinstance(obj, dict):
        return {str(k): canonical(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [canonical(v) for v in obj]
    if isinstance(obj, np.ndarray | np.generic):
        return canonical(obj.tolist())
    if isinstance(obj, float) and np.isfinite(obj) and obj.is_integer():
        return int(obj)
    return obj


def canonical_json(obj) -> str:
    """JSON of :func:`canonical` with sorted keys and no spaces: one text per value."""
    return json.dumps(canonical(obj), sort_keys=True, separators=(",", ":"))


def digest(obj) -> str:
    """16 hex digits of sha256 over :func:`canonical_json` (``alpha = 10`` and ``10.0`` alike;
    independent of Python's hash(), the process and the order of dict keys)."""
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()[:16]


def versions() -> dict:
    """{"python": ..., package: version or None} for :data:`PACKAGES`."""
    out = {"python": platform.python_version()}
    for pkg in PACKAGES:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def git_commit() -> str:
    """HEAD of the checkout, with '+dirty' when the work tree has changes; 'unknown' outside."""
    try:
        root = repo_root()
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        return head + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def machine() -> dict:
    """The machine: CPU cores, platform and the JAX devices in use."""
    return {
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "devices": [str(d) for d in jax.devices()],
    }


def program() -> str:
    """This process's program as a reader types it: ``pgsd`` for the console command and for
    ``python -m pgsd_jax.cli``, ``python -m MODULE`` for another module, else ``python
    SCRIPT`` with the script's path from the repository's root (its name alone outside it)."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    if spec is not None and spec.name.startswith("pgsd_jax.cli"):
        return "pgsd"
    if spec is not None and spec.name:
        return f"python -m {spec.name.removesuffix('.__main__')}"
    script = os.path.abspath(sys.argv[0])
    root = str(repo_root())
    inside = os.path.commonpath([script, root]) == root
    return f"python {os.path.relpath(script, root) if inside else os.path.basename(script)}"


def stamp(command: str | None = None, config: dict | None = None) -> dict:
    """Provenance of a result: the command line (default: this process's), the resolved config
    and its hash (:func:`digest`), git commit, UTC date,
    versions and machine."""
    if command is None:
        command = " ".join([program(), *sys.argv[1:]])
    out = {"command": command}
    if config is not None:
        out["config"] = config
        out["config_hash"] = digest(config)
    out.update(
        git_commit=git_commit(),
        date=datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        versions=versions(),
        machine=machine(),
    )
    return out
