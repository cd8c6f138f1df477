"""The XLA flag deep kinematic trees need, and MJX loading for the tasks (re-exported from
:mod:`pgsd_jax.core.mjx_model`).

XLA:CPU's fusion emitters (jax 0.10.2) fuse MJX's forward kinematics, a chain of quaternion
products down the body tree, into kernels that recompute the chain, exponentially in its depth.
Measured here (2 cores, quiet; ``pgsd bench --only mjcf_chain``, once as is and
once with ``XLA_FLAGS=--xla_cpu_use_fusion_emitters=false``: a hinge chain's MJX step vmapped
over 20 seeds, ms per step, default -> flag):

    depth 2: 0.39 -> 0.50   4: 0.56 -> 0.65   5: 1.26 -> 0.76   6: 11.3 -> 0.67
    depth 8: 1524 -> 0.98   10: 2655 -> 0.74; gymnasium's Pusher (depth 10), one step: 60 -> 2.2

The flag has a price on shallow models: the quadruped's PGSD learner (depth 3) ran at 96 -> 26
env steps/s. So it is asked for by depth (:func:`xla_flags`), and only before JAX starts (the
``pgsd`` command reads the config first, :mod:`pgsd_jax.experiments.runtime`).
"""

from __future__ import annotations

import os

from pgsd_jax.core.mjx_model import load, mjx, step

__all__ = [
    "DEEP_TREE",
    "NO_FUSION_EMITTERS",
    "load",
    "missing_flags",
    "mjx",
    "step",
    "tree_depth",
    "xla_flags",
]


NO_FUSION_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
DEEP_TREE = 6
"""Kinematic trees this many bodies deep (or deeper) get :data:`NO_FUSION_EMITTERS`."""


def tree_depth(mj_model) -> int:
    """The largest number of bodies from the world to a leaf (a body on the world: 1)."""
    depth = [0] * mj_model.nbody
    for b in range(1, mj_model.nbody):  # parents come before children in MuJoCo's order
        depth[b] = depth[mj_model.body_parentid[b]] + 1
    return max(depth)


def xla_flags(mj_model) -> tuple[str, ...]:
    """The XLA flags MJX needs on this model: :data:`NO_FUSION_EMITTERS` for a tree at least
    :data:`DEEP_TREE` deep (module docstring), else none."""
    return (NO_FUSION_EMITTERS,) if tree_depth(mj_model) >= DEEP_TREE else ()


def missing_flags(flags) -> list[str]:
    """Those of ``flags`` whose name ``XLA_FLAGS`` does not mention (what JAX started without,
    if it has started)."""
    given = os.environ.get("XLA_FLAGS", "")
    return [f for f in flags if f.split("=")[0] not in given]
