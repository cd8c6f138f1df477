"""The result store: atomic cell files, a repairable index, resume after failures and kills."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pgsd_jax.experiments.sweeps import run as sweeps_run
from pgsd_jax.experiments.sweeps import spec, table
from pgsd_jax.experiments.sweeps.store import Store

ROOT = Path(__file__).resolve().parent.parent
SWEEP = {
    "base": {
        "task": "linear",
        "seeds": 3,
        "steps": 40,
        "method": {"pgsd": {"alpha": 0.05}, "exact": {"alpha": 0.05}},
    },
    "axes": {"method": ["pgsd", "exact"], "noise_std": [0.05, 0.1, 0.2]},
}


def _env(cache=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    if cache:  # a persistent compilation cache shared by the subprocesses of one test
        env.update(
            PGSD_CACHE_DIR=str(cache),  # the pgsd command's cache (else ~/.cache/pgsd-jax)
            JAX_COMPILATION_CACHE_DIR=str(cache),
            JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
        )
    return env


def test_a_kill_during_a_write_leaves_no_partial_file_under_the_final_name(tmp_path):
    final = tmp_path / "cells" / "cell.npz"
    final.parent.mkdir()
    size = 300 * 2**20
    code = (
        f"import sys; from pgsd_jax import files; files.write_atomic({str(final)!r}, bytes({size}))"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], env=_env())
    partial = None
    deadline = time.time() + 60
    while partial is None and time.time() < deadline and proc.poll() is None:
        for p in final.parent.glob(".cell.npz.*.tmp"):
            if 0 < p.stat().st_size < size:
                partial = p
        time.sleep(0.0005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert partial is not None, "the writer never showed a partial temporary file"
    # Killed while the temporary file was partial: the final name is absent (or, had the kill
    # come after the rename, complete), never partial.
    assert not final.exists() or final.stat().st_size == size
    assert Store(tmp_path).clean_temporary() and not list(final.parent.glob(".*.tmp"))


def test_a_torn_index_line_is_skipped_and_the_next_starts_on_its_own_line(tmp_path):
    store = Store(tmp_path)
    store.log({"hash": "a", "status": "done"})
    with open(store.index, "ab") as f:
        f.write(b'{"hash": "b", "sta')  # a writer killed inside its write
    store.log({"hash": "c", "status": "done"})
    assert [r["hash"] for r in store.records()] == ["a", "c"]


def test_a_cell_file_holding_another_config_is_not_finished(tmp_path):
    cells = spec.from_dict(SWEEP).cells
    store = Store(tmp_path)
    a, b = cells[0], cells[1]
    store.write(a.hash, {"x": np.arange(3)}, {"config": b.config.to_dict()})
    assert not store.finished(a.hash, a.config.to_dict())
    assert store.finished(a.hash, b.config.to_dict())
    assert not store.finished(b.hash, b.config.to_dict())  # no file


def test_a_cell_stored_without_evaluation_is_another_cell(tmp_path):
    with_eval = spec.from_dict(SWEEP).cells[0]
    without = spec.from_dict({**SWEEP, "sweep": {"evaluate": False}}).cells[0]
    assert with_eval.config == without.config and with_eval.hash != without.hash
    store = Store(tmp_path)
    cfg = with_eval.config.to_dict()
    store.write(with_eval.hash, {}, {"config": cfg, "arrays": {"evaluate": False, "full": False}})
    assert not store.finished(with_eval.hash, cfg, {"evaluate": True, "full": False})
    assert store.finished(with_eval.hash, cfg, {"evaluate": False, "full": False})


def _cell_arrays(root, cells):
    store = Store(root)
    return {c.hash: store.load(c.hash)[0] for c in cells}


def _assert_same(a: dict, b: dict):
    assert a.keys() == b.keys()
    for h in a:
        assert a[h].keys() == b[h].keys()
        for k in a[h]:
            np.testing.assert_array_equal(a[h][k], b[h][k], err_msg=f"{h} {k}")


def _done_counts(root):
    counts: dict[str, int] = {}
    for rec in Store(root).records():
        if rec["status"] == "done":
            counts[rec["hash"]] = counts.get(rec["hash"], 0) + 1
    return counts


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The sweep run once without interruption (compiles the linear learners once)."""
    sw = spec.from_dict(SWEEP)
    root = tmp_path_factory.mktemp("reference")
    summary = sweeps_run.run_sweep(sw, root)
    assert len(summary.ran) == 6 and not summary.failed
    return sw, root


@pytest.mark.slow
def test_resume_after_a_failing_cell_runs_each_cell_exactly_once(reference, tmp_path):
    sw, ref_root = reference
    bad = sw.cells[2].name

    def flaky(cell, *args):
        if cell.name == bad:
            raise RuntimeError("simulated failure")
        return sweeps_run.compute_cell(cell, *args)

    first = sweeps_run.run_sweep(sw, tmp_path, compute=flaky)
    assert first.failed == [bad] and len(first.ran) == 5
    statuses = [(r["name"], r["status"]) for r in Store(tmp_path).records()]
    assert (bad, "failed") in statuses and (bad, "done") not in statuses
    second = sweeps_run.run_sweep(sw, tmp_path)
    assert second.ran == [bad] and second.skipped == 5
    third = sweeps_run.run_sweep(sw, tmp_path)
    assert third.ran == [] and third.skipped == 6
    assert _done_counts(tmp_path) == {c.hash: 1 for c in sw.cells}
    _assert_same(_cell_arrays(tmp_path, sw.cells), _cell_arrays(ref_root, sw.cells))


@pytest.mark.slow
def test_a_changed_config_is_a_new_cell_never_mixed_with_old_results(reference, tmp_path):
    sw, ref_root = reference
    raw = json.loads(json.dumps(SWEEP))
    raw["base"]["seeds"] = 4
    changed = spec.from_dict(raw)
    assert not {c.hash for c in changed.cells} & {c.hash for c in sw.cells}
    # Same store: the old cells stay as they were, the changed ones are computed anew.
    store = Path(tmp_path) / "store"
    os.makedirs(store)
    summary = sweeps_run.run_sweep(spec.from_dict({**SWEEP, "axes": {"method": ["pgsd"]}}), store)
    assert len(summary.ran) == 1
    again = sweeps_run.run_sweep(spec.from_dict({**raw, "axes": {"method": ["pgsd"]}}), store)
    assert len(again.ran) == 1 and again.skipped == 0
    assert len(table.entries(store)) == 2


# `pgsd sweep` in a subprocess whose second cell never finishes: the real command (its SIGTERM
# handler, its store), with the cell's learning replaced by a wait, so that a signal always
# arrives while that cell runs, never between cells or after the last.
GATED = """
import sys, time
from pgsd_jax.cli import main
from pgsd_jax.experiments import experiment
learn, calls = experiment.method_arrays, []
def gated(*args, **kwargs):
    calls.append(1)
    if len(calls) == 2:
        time.sleep(600)  # until the test's signal
    return learn(*args, **kwargs)
experiment.method_arrays = gated
sys.exit(main(sys.argv[1:], configure=True))  # as the console command
"""


def _wait_for(root: Path, proc, ready, timeout=240):
    """Poll the store's index until ``ready(records)``; False if proc exits or time runs out."""
    deadline = time.time() + timeout
    while time.time() < deadline and proc.poll() is None:
        if ready(Store(root).records()):
            return True
        time.sleep(0.05)
    return False


def _running_after(records, pid, done: int) -> bool:
    """pid has logged `done` cells done and then a cell running."""
    mine = [r for r in records if r.get("pid") == pid]
    return sum(r["status"] == "done" for r in mine) == done and mine[-1]["status"] == "running"


@pytest.mark.slow
def test_a_sweep_killed_by_sigkill_then_sigterm_resumes_to_identical_results(reference, tmp_path):
    sw, ref_root = reference
    path = tmp_path / "sweep.toml"
    path.write_text(
        '[base]\ntask = "linear"\nseeds = 3\nsteps = 40\n'
        "[base.method.pgsd]\nalpha = 0.05\n[base.method.exact]\nalpha = 0.05\n"
        '[axes]\nmethod = ["pgsd", "exact"]\nnoise_std = [0.05, 0.1, 0.2]\n'
    )
    assert [c.hash for c in spec.load(path).cells] == [c.hash for c in sw.cells]
    root = tmp_path / "store"
    cmd = [sys.executable, "-c", GATED, "sweep", str(path), "--out", str(root)]
    env = _env(tmp_path / "jax_cache")
    # SIGKILL while the second cell runs: the first is done, the second left 'running'.
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    ready = _wait_for(root, proc, lambda recs: _running_after(recs, proc.pid, 1))
    assert ready, proc.stderr.read()[-3000:] if proc.poll() is not None else "timed out"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed = [r for r in Store(root).records() if r.get("pid") == proc.pid]
    assert [r["status"] for r in killed] == ["running", "done", "running"]
    assert killed[-1]["hash"] == sw.cells[1].hash
    # Every cell file under its final name is complete and readable.
    assert [p.stem for p in (root / "cells").glob("*.npz")] == [sw.cells[0].hash]
    Store(root).load(sw.cells[0].hash)
    # The rerun resumes with cells 2..6; SIGTERM while its second (cell 3) runs: the handler
    # logs that cell interrupted and the command exits with 130.
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    ready = _wait_for(root, proc, lambda recs: _running_after(recs, proc.pid, 1))
    assert ready, proc.stderr.read()[-3000:] if proc.poll() is not None else "timed out"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=120) == 130
    assert "pgsd: interrupted; rerun the same command to resume" in proc.stderr.read()
    second = [(r["status"], r["hash"]) for r in Store(root).records() if r.get("pid") == proc.pid]
    h = [c.hash for c in sw.cells]
    assert second == [("running", h[1]), ("done", h[1]), ("running", h[2]), ("interrupted", h[2])]
    last = sweeps_run.run_sweep(spec.load(path), root)
    assert last.skipped == 2 and len(last.ran) == 4 and not last.failed
    assert _done_counts(root) == {c.hash: 1 for c in sw.cells}
    _assert_same(_cell_arrays(root, sw.cells), _cell_arrays(ref_root, sw.cells))
    assert not list((root / "cells").glob(".*.tmp"))


@pytest.mark.slow
def test_a_finished_cell_missing_from_the_index_is_recovered(reference, tmp_path):
    sw, ref_root = reference
    import shutil

    shutil.copytree(ref_root / "cells", tmp_path / "cells")  # files, but no index
    summary = sweeps_run.run_sweep(sw, tmp_path)
    assert summary.skipped == 6 and summary.ran == []
    recs = Store(tmp_path).records()
    assert len(recs) == 6 and all(r["status"] == "done" and r["recovered"] for r in recs)
    assert _done_counts(tmp_path) == {c.hash: 1 for c in sw.cells}


@pytest.mark.slow
def test_table_and_plot_read_the_store(reference, tmp_path):
    sw, root = reference
    rows = table.table_rows(root)
    assert [r["cell"] for r in rows] == [c.name for c in sw.cells]
    store = Store(root)
    arrays, meta = store.load(sw.cells[0].hash)
    per_seed = arrays["pgsd_cost"][:, -40:].mean(axis=1)  # period 100 > steps: all 40 steps
    assert rows[0]["final"] == pytest.approx(per_seed.mean(), rel=1e-6)
    assert rows[0]["lo"] < rows[0]["final"] < rows[0]["hi"]
    text = table.table(root, {"method": "exact"})
    assert text.count("method=exact") == 3 and "method=pgsd" not in text
    out = table.curves(root, tmp_path / "c.png", by=["method"])
    assert out.stat().st_size > 10_000
    with pytest.raises(ValueError, match="--by: unknown key 'gamma'"):
        table.curves(root, tmp_path / "d.png", by=["gamma"])
    with pytest.raises(ValueError, match="no finished cell matches"):
        table.table(root, {"method": "nope"})


@pytest.mark.slow
def test_the_table_and_plot_commands(reference, tmp_path, capsys):
    from pgsd_jax import cli

    sw, root = reference
    assert cli.main(["table", str(root), "--where", "noise_std=0.1"]) == 0
    out = capsys.readouterr().out
    assert "method=pgsd noise_std=0.1" in out and "method=exact noise_std=0.1" in out
    assert "noise_std=0.2" not in out and "0/3" in out
    figure = tmp_path / "by_method.png"
    assert cli.main(["plot", str(root), "--by", "method", "--out", str(figure)]) == 0
    assert figure.stat().st_size > 10_000
    assert cli.main(["plot", str(root), "--where", "H=99"]) == 2
    assert "unknown key 'H'" in capsys.readouterr().err


def test_progress_modes_draw_chunks_only_on_the_bar():
    import io

    from pgsd_jax.cli.sweep import Bar

    cells = spec.from_dict(SWEEP).cells[:2]
    stream = io.StringIO()
    bar = Bar(0, "bar", stream)
    chunk = bar.begin(1, 2, cells[1])
    chunk(20)
    bar.end("done", 1.5)
    text = stream.getvalue()
    assert "cell 2/2 method=pgsd noise_std=0.1: 20/40 steps" in text
    assert text.count("\r") == 3 and text.endswith("done in 1.5 s\n")
    lines = io.StringIO()
    bar = Bar(0, "lines", lines)
    assert bar.begin(0, 2, cells[0]) is None  # no per-chunk callback: one line per cell
    bar.end("done", 2.0, diverged=1)
    assert lines.getvalue() == (
        f"cell 1/2 method=pgsd noise_std=0.05 [{cells[0].hash}]: done in 2.0 s, 1 seeds diverged\n"
    )
    quiet = io.StringIO()
    bar = Bar(0, "off", quiet)
    bar.begin(0, 2, cells[0])
    bar.end("done", 1.0)
    assert quiet.getvalue() == ""
