"""Shared, compile-once fixtures. MJX functions take seconds to compile, so the arm problem and
its jitted learners are built once per session and reused by every test that needs them."""

from __future__ import annotations

import os

# XLA's multi-threaded Eigen pool on CPU wedged (all threads parked in futex, no CPU used) in 2 of
# 4 vmapped forward-mode runs through the car's contacts here; single-threaded Eigen is the known
# workaround. Read when the CPU backend starts, so it must be set before the first computation.
_flags = os.environ.get("XLA_FLAGS", "")
if "xla_cpu_multi_thread_eigen" not in _flags:
    os.environ["XLA_FLAGS"] = f"{_flags} --xla_cpu_multi_thread_eigen=false".strip()

import jax  # noqa: E402
import pytest  # noqa: E402


@pytest.fixture(scope="session")
def arm_problem():
    import envs.arm as arm

    return arm.build(arm.Config())


@pytest.fixture(scope="session")
def linear_problem():
    import envs.linear as linear

    return linear.build(linear.Config())


def random_trace(key, H, n, m, k, x0=None):
    """A Trace of random numbers (for estimator formulas that need no simulator)."""
    from pgsd_jax.rollout import Trace

    ks = jax.random.split(key, 6)
    normal = jax.random.normal
    t0 = jax.random.randint(ks[5], (), 0, 1000)
    return Trace(
        s=normal(ks[0], (H + 1, n)),
        ref=normal(ks[1], (H + 1, n)),
        phi=normal(ks[2], (H, k)),
        u=normal(ks[3], (H, m)),
        w=jax.numpy.zeros((H, m)),
        eps=jax.numpy.zeros((H, k, m)),
        t=t0 + jax.numpy.arange(H + 1),
        u_prev=normal(ks[4], (m,)),
        x0=x0,
    )
