"""What the benchmark's sections share: the seed mesh, a timed ``pgsd run`` and a section run
in a fresh process (XLA flags are read when JAX starts, so a section that needs other flags
runs in a child ``pgsd bench`` process)."""

from __future__ import annotations

import os
import subprocess
import sys

import jax

from pgsd_jax.experiments import bench, runtime
from pgsd_jax.learning import shard

NATIVE = ("env.backend=native", 'methods=["pgsd"]')  # the PGSD learner on native MuJoCo C


def mesh():
    """The seeds sharded over every host device (one per core), None on one."""
    return shard.seed_mesh() if len(jax.devices()) > 1 else None


def timed_run(argv: list[str], cache: str | None = None) -> tuple[float, float]:
    """(wall s, peak GiB) of ``pgsd run ARGV --quiet`` in a subprocess; ``cache``: its
    compilation cache directory (None: off)."""
    env = {**os.environ, "PGSD_CACHE_DIR": cache or "off"}
    return bench.run_command([sys.executable, "-m", "pgsd_jax.cli", "run", *argv, "--quiet"], env)


def child(argv: list[str], flags: tuple[str, ...] = ()) -> str:
    """stdout of ``pgsd bench ARGV`` in a fresh process with ``flags`` added to XLA_FLAGS."""
    env = {**os.environ}
    env["XLA_FLAGS"] = runtime.merged_flags(env.get("XLA_FLAGS", ""), flags)
    argv = [sys.executable, "-m", "pgsd_jax.cli", "bench", *argv]
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv[2:])}: {proc.stderr[-2000:]}")
    return proc.stdout
