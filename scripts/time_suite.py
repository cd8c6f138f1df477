"""Time the test suite as CI runs it and its fast subset, each from an empty compilation cache.

    python scripts/time_suite.py [--out runs/test_suite]

Runs ``python -m pytest -q`` (the README's test command) and ``python -m pytest -q -m "not
slow"`` one after the other, each with a fresh, empty JAX compilation cache
(``PGSD_TEST_CACHE``) and no pytest cache, and writes DIR/suite.json: per run the wall time,
the counts of its summary line (passed, failed, skipped, xfailed) and the exit status, with
provenance.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pgsd_jax import files
from pgsd_jax.experiments import provenance

ROOT = Path(__file__).resolve().parents[1]
RUNS = {"full": [], "fast": ["-m", "not slow"]}


def run(extra) -> dict:
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "PGSD_TEST_CACHE": cache}
        command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *extra]
        start = time.perf_counter()
        proc = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - start
    last = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ""
    counts = {
        k: int(n) for n, k in re.findall(r"(\d+) (passed|failed|skipped|xfailed|error)", last)
    }
    return {"wall_s": round(wall, 1), "exit": proc.returncode, "summary": last, **counts}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="runs/test_suite")
    args = p.parse_args(argv)
    out = {name: run(extra) for name, extra in RUNS.items()}
    for name, r in out.items():
        print(f"{name}: {r['summary']} ({r['wall_s']} s)")
    files.save_json(Path(args.out) / "suite.json", {**out, "provenance": provenance.stamp()})
    return 0 if all(r["exit"] == 0 for r in out.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
