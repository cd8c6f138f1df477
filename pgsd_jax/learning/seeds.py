"""Many seeds at once: a per-seed function over a leading seed axis, vmapped, batched or split
over devices.

    over_seeds(fn)(xs, problem)              jax.vmap(fn) over xs' leading axis
    over_seeds(fn, seed_batch=B)             jax.lax.map in vmapped batches of B seeds
    over_seeds(fn, mesh=seed_mesh(D))        each of D devices maps over its own seeds

Every seed is independent, so the split over devices is written out (``jax.shard_map``) rather
than left to XLA's partitioner (why: :func:`over_seeds`).
"""

from __future__ import annotations

import jax

from pgsd_jax.learning import shard


def over_seeds(fn, seed_batch: int | None = None, mesh=None):
    """fn(per-seed value, problem, *static) over a leading seed axis of its first argument:
    ``jax.vmap`` of every seed at once, or with ``seed_batch``, ``jax.lax.map`` in vmapped
    batches of that many seeds (the same values, less batched work at a time); with a mesh as
    well, each device maps over its own seeds (``jax.shard_map``). The seeds are independent,
    so the split is written out rather than left to XLA's partitioner, which made the MJX car's
    PGSD learner 2.4x slower on two devices (and slower than on one; docs/performance.md) and
    cannot split a host callback (native MuJoCo's step,
    :func:`pgsd_jax.interop.native.host_call`): it would run it on every device with every
    seed."""
    if seed_batch is None:

        def mapped(xs, problem, *static):
            return jax.vmap(lambda x: fn(x, problem, *static))(xs)

    else:

        def mapped(xs, problem, *static):
            return jax.lax.map(lambda x: fn(x, problem, *static), xs, batch_size=seed_batch)

    if mesh is None:
        return mapped
    spec = shard.seed_sharding(mesh).spec
    # check_vma off: forward mode through MJX multiplies replicated model constants with
    # per-seed tangents, which the varying-manual-axes check rejects (nothing here is reduced
    # over devices, so there is nothing for it to guard).
    return lambda xs, problem, *static: jax.shard_map(
        lambda xs, problem: mapped(xs, problem, *static),
        mesh=mesh,
        in_specs=(spec, jax.sharding.PartitionSpec()),
        out_specs=spec,
        check_vma=False,
    )(xs, problem)
