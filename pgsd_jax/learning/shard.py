"""The seed axis sharded over JAX devices (one host or several processes).

Seeds are independent (the learner is vmapped over them, nothing couples two seeds), so a run
of N seeds on D devices is D runs of N_pad / D seeds, where N_pad is N rounded up to a multiple
of D. The padding seeds repeat the last seed's inputs and are dropped from every result:

    mesh = seed_mesh()                      # a 1-D Mesh over the axis 'seeds' (Auto axis type)
    keys = put(mesh, keys)                  # (N,) -> (N_pad,) placed with P('seeds')
    out = jitted_vmapped_fn(keys, problem)  # runs per device; jit keeps the seed sharding
    out = get(out, N)                       # numpy arrays of the N real seeds

The learners map over their own seeds on each device with ``jax.shard_map``
(:func:`pgsd_jax.learning.seeds.over_seeds`): left to XLA's partitioner, a vmapped MJX
learner with a contact solver ran slower on two devices than on one (its solver loop's
condition became an all-reduce over the devices: docs/performance.md), and a host callback
would run every seed on every device.

``put`` builds global arrays with ``jax.make_array_from_callback``, so the same code runs on one
process (all local devices) and on several under ``jax.distributed`` (every process passes the
same host values and holds its own shards); ``get`` gathers across processes where needed.
Everything here is a thin layer over ``jax.sharding``; no collective is written by hand.
"""

from __future__ import annotations

import math

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import AxisType, Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "seeds"


def seed_mesh(devices=None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: every device of every process) on axis 'seeds'.

    ``devices`` may be a list of devices or an int: the first that many of ``jax.devices()``.
    The axis type is Auto (jax 0.10's ``make_mesh`` defaults to Explicit axes, which would make
    sharding part of every array's type inside the learner)."""
    if devices is None:
        devices = jax.devices()
    elif isinstance(devices, int):
        all_devices = jax.devices()
        if not 1 <= devices <= len(all_devices):
            raise ValueError(
                f"devices: expected 1..{len(all_devices)} (the devices JAX sees), got {devices}"
            )
        devices = all_devices[:devices]
    return Mesh(np.asarray(devices), (AXIS,), axis_types=(AxisType.Auto,))


def padded(mesh: Mesh, n: int) -> int:
    """n rounded up to a multiple of the mesh's device count."""
    d = mesh.devices.size
    return math.ceil(n / d) * d


def _pad(x: np.ndarray, n_pad: int) -> np.ndarray:
    extra = n_pad - x.shape[0]
    return x if extra == 0 else np.concatenate([x, np.repeat(x[-1:], extra, axis=0)])


def seed_sharding(mesh: Mesh) -> NamedSharding:
    """Axis 0 split over the mesh's 'seeds' axis, the other axes whole."""
    return NamedSharding(mesh, P(AXIS))


def put(mesh: Mesh, tree):
    """Every leaf (N, ...) padded to (N_pad, ...) and sharded over the mesh on axis 0.

    Every process must pass the same values (it keeps only the shards of its own devices)."""
    sharding = seed_sharding(mesh)

    def one(x):
        x = np.asarray(jax.device_get(x))
        x = _pad(x, padded(mesh, x.shape[0]))
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(one, tree)


def replicate(mesh: Mesh, tree):
    """Every leaf copied whole to every device of the mesh (e.g. the Problem's arrays)."""
    sharding = NamedSharding(mesh, P())

    def one(x):
        x = np.asarray(jax.device_get(x))
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree.map(one, tree)


def get(tree, n: int | None = None):
    """Numpy copies of every leaf, gathered from all processes, first ``n`` rows of axis 0 (the
    padding dropped) where ``n`` is given."""

    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            x = multihost_utils.process_allgather(x, tiled=True)
        x = np.asarray(jax.device_get(x))
        return x if n is None else x[:n]

    return jax.tree.map(one, tree)


def initialize(coordinator: str | None = None, num_processes=None, process_id=None) -> None:
    """Join a multi-process run: ``jax.distributed.initialize`` with gloo CPU collectives.

    Call before anything touches a device. Arguments left None are detected by JAX from the
    cluster's environment (Slurm: SLURM_JOB_ID, SLURM_NTASKS, SLURM_PROCID, the node list;
    Open MPI; Kubernetes; JAX_COORDINATOR_ADDRESS). Afterwards ``jax.devices()`` lists every
    process's devices and ``jax.local_devices()`` this process's."""
    # CPU devices of different processes talk through gloo (compiled into jaxlib); GPUs and
    # TPUs ignore this setting.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, num_processes, process_id)
