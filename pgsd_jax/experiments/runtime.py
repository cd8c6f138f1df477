"""Process-wide JAX settings of the ``pgsd`` command: host devices and the compilation cache.

Both must be in place before JAX creates its CPU backend (the first array or device query), so
the command line calls :func:`setup` right after parsing its arguments. Library code and tests
never call it: importing pgsd_jax changes no global setting.

* Host devices: as many CPU devices as this process may use cores (``--devices N`` picks N), so
  that ``pgsd run`` shards the seeds over all cores (:mod:`pgsd_jax.learning.shard`). An explicit
  ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS`` is left as it is.
* Single-threaded Eigen (``--xla_cpu_multi_thread_eigen=false`` added to ``XLA_FLAGS`` unless
  it names that flag): XLA hands each small matrix product of a vmapped learner to Eigen's
  thread pool, and the hand-offs cost more than the products. Measured on the JAX arm's PGSD
  learner, 1000 seeds, one device: 569 -> 339 ns per env step; the PGSD estimate alone 165 -> 26.
  (The tests set it too, first against a wedge of XLA CPU in vmapped forward mode through the
  car's contacts; with it set that run still looked wedged once, so the car keeps seed_batch.)
* Flags the tasks ask for (``xla_flags``, from :func:`pgsd_jax.experiments.tasks.xla_flags`):
  the MJCF task on a kinematic tree 6 or more bodies deep asks for
  ``--xla_cpu_use_fusion_emitters=false`` (:mod:`envs._mjx`); a flag ``XLA_FLAGS`` already
  names is left as the user set it.
* Compilation cache: JAX's persistent cache in ``$PGSD_CACHE_DIR``, by default
  ``$XDG_CACHE_HOME/pgsd-jax/jax`` (``~/.cache/pgsd-jax/jax``). ``PGSD_CACHE_DIR=off`` turns it
  off. A second run of the same config loads its compiled functions instead of compiling.
* Python's garbage collector (:func:`relax_gc`): tracing a program for XLA allocates millions
  of short-lived objects, and each of CPython's full collections walks every live one (the
  modules, the models, the compiled programs kept so far); the command freezes what it has
  imported and collects less often. Measured on three of the test files (MJX, brax and the car),
  one process: 8.0 s of 90 in the collector, 2.0 s after.
"""

from __future__ import annotations

import gc
import importlib.metadata
import importlib.util
import os
import pkgutil
import re
from pathlib import Path

import jax

from pgsd_jax._checks import cores

CACHE_ENV = "PGSD_CACHE_DIR"
SINGLE_THREADED_EIGEN = "--xla_cpu_multi_thread_eigen=false"


def cache_dir() -> Path | None:
    """Where compiled functions are kept, None when ``PGSD_CACHE_DIR`` is off (or empty)."""
    value = os.environ.get(CACHE_ENV)
    if value is not None:
        return None if value.strip().lower() in ("", "off", "0", "none") else Path(value)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "pgsd-jax" / "jax"


def _accelerator_plugins() -> bool:
    """Whether a JAX plugin (a GPU or TPU backend) is installed: then ``--devices`` counts its
    devices, not host cores (:func:`pgsd_jax.learning.shard.seed_mesh` checks them)."""
    spec = importlib.util.find_spec("jax_plugins")  # a namespace package, only with a plugin
    if spec is not None and any(
        True for _ in pkgutil.iter_modules(spec.submodule_search_locations)
    ):
        return True
    return bool(importlib.metadata.entry_points(group="jax_plugins"))


def check_devices(devices) -> None:
    """ValueError unless ``devices`` (``--devices``; None: the default) is a positive integer
    that the host can give: at most :func:`cores` host devices, or the count an explicit
    ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS`` forces. Reads no JAX state."""
    if devices is None:
        return
    if isinstance(devices, bool) or not isinstance(devices, int) or devices < 1:
        raise ValueError(f"--devices: expected a positive number of devices, got {devices!r}")
    platforms = os.environ.get("JAX_PLATFORMS", "").strip().lower()
    if platforms and not platforms.startswith("cpu"):
        return  # devices of another platform: the mesh checks them against jax.devices()
    if not platforms and _accelerator_plugins():
        return
    forced = re.search(
        r"--xla_force_host_platform_device_count=(\d+)", os.environ.get("XLA_FLAGS", "")
    )
    if forced:
        limit, what = int(forced[1]), "the host devices XLA_FLAGS forces"
    else:
        limit, what = cores(), "one host device per core this process may use"
    if devices > limit:
        raise ValueError(f"--devices: expected at most {limit} ({what}), got {devices}")


def merged_flags(flags: str, wanted) -> str:
    """``flags`` (an ``XLA_FLAGS`` value) with each of ``wanted`` (``--name=value``) appended
    unless ``flags`` already names it: a user's own setting wins."""
    add = [f for f in dict.fromkeys(wanted) if f.split("=")[0] not in flags]
    return " ".join([flags, *add]).strip()


def setup(devices: int | None = None, cache: bool = True, xla_flags=()) -> None:
    """Set the host device count (default: :func:`cores`), the XLA flags (single-threaded Eigen
    and ``xla_flags``, each unless ``XLA_FLAGS`` names it) and, with ``cache``, the compilation
    cache (benchmarks that time compilation turn it off). ValueError on a ``devices`` the host
    cannot give (:func:`check_devices`), before any setting changes."""
    check_devices(devices)
    flags = os.environ.get("XLA_FLAGS", "")
    os.environ["XLA_FLAGS"] = merged_flags(flags, (SINGLE_THREADED_EIGEN, *xla_flags))
    if "xla_force_host_platform_device_count" not in flags:
        jax.config.update("jax_num_cpu_devices", devices or cores())
    if cache:
        use_cache()
    relax_gc()


def relax_gc() -> None:
    """Collect once, exclude what survives from later collections (``gc.freeze``: what was
    imported and built so far lives as long as the process) and collect the youngest generation
    after 10,000 allocations instead of CPython's 700. Nothing is leaked: cycles made
    afterwards are still collected. Called by :func:`setup`, and by the tests' conftest
    once collection has imported the test modules."""
    gc.collect()
    gc.freeze()
    gc.set_threshold(10_000, 10, 10)


def use_cache(min_compile_s: float = 0.1) -> Path | None:
    """Turn on JAX's persistent compilation cache in :func:`cache_dir` (nothing when that is
    off) for functions that took at least ``min_compile_s`` to compile, and return the
    directory. The default caches what JAX's own 1 s would skip: the learner's chunks and
    evaluation passes are several functions of 0.1-1 s each. Scripts that keep their own device
    setup (brax's trainers split environments over the devices) call this alone."""
    path = cache_dir()
    if path is not None:
        path.mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(path))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_s)
    return path
