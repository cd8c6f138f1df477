"""Shared, compile-once fixtures. MJX functions take seconds to compile, so the arm problem,
its PGSD run and one `pgsd run` with every method are made once per session and read by every
test that needs them; JAX's persistent compilation cache (below) keeps compiled programs
between sessions. Also the NumPy reference of Algorithm 1 that several tests check against."""

from __future__ import annotations

import os

# XLA's multi-threaded Eigen pool on CPU wedged (all threads parked in futex, no CPU used) in 2 of
# 4 vmapped forward-mode runs through the car's contacts here; single-threaded Eigen is the known
# workaround. Read when the CPU backend starts, so it must be set before the first computation.
_flags = os.environ.get("XLA_FLAGS", "")
if "xla_cpu_multi_thread_eigen" not in _flags:
    os.environ["XLA_FLAGS"] = f"{_flags} --xla_cpu_multi_thread_eigen=false".strip()

import functools  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

# JAX's persistent compilation cache for this pytest process (not for the subprocesses tests
# start, which count compilations or set their own): most of the suite's time is XLA compiling
# the same programs run after run (MJX models above all), and a later run loads them instead.
# Measured here (2 cores): the whole suite 531 s cold, 226 s warm; `-m "not slow"` 144 s
# cold, 67 s warm (what is left is mostly subprocesses, which start cold every time).
# PGSD_TEST_CACHE=off turns it off; PGSD_TEST_CACHE=DIR puts it elsewhere (default:
# .pytest_cache/jax in the repository, ignored by git).
_cache = os.environ.get(
    "PGSD_TEST_CACHE", str(Path(__file__).resolve().parent.parent / ".pytest_cache" / "jax")
)
if _cache.strip().lower() not in ("", "off", "0", "none"):
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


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
    trace = _random_trace(key, H, n, m, k)
    return trace if x0 is None else trace._replace(x0=x0)


@functools.partial(jax.jit, static_argnums=(1, 2, 3, 4))
def _random_trace(key, H, n, m, k):
    from pgsd_jax.core.rollout import Trace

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
        x0=None,
    )


def algorithm1_gradient(S, Q_at, R_at, s, s_star, u, phi, t):
    """Algorithm 1's direction written out with plain loops over t and t' (float64 NumPy,
    independent of the library):

        grad_u_t = sum_{t'=t+1..H} S^T Q_t' (s_t' - s*_t') + R_t u_t,
        g = (1/H) sum_t phi_t grad_u_t^T.

    Q_at(step) and R_at(step) give the diagonal weights (as vectors) at an absolute step index;
    t (H+1,) holds the step index of each state."""
    S, s, s_star, u, phi = (np.asarray(a, np.float64) for a in (S, s, s_star, u, phi))
    H, m = u.shape
    g = np.zeros((phi.shape[1], m))
    for i in range(H):
        grad_u = np.diag(R_at(int(t[i]))) @ u[i]
        for j in range(i + 1, H + 1):
            grad_u = grad_u + S.T @ np.diag(Q_at(int(t[j]))) @ (s[j] - s_star[j])
        g += np.outer(phi[i], grad_u)
    return g / H


# --- the MJX arm, compiled once per session ---------------------------------------------------

ARM_METHODS = ["pgsd", "exact", "reinforce", "reinforce_noreset", "finite_diff", "lqr"]


@pytest.fixture(scope="session")
def arm_cli_run(tmp_path_factory):
    """One `pgsd run` of the MJX arm with every method (2 seeds, 50 steps): what the arm's CLI
    test and the baselines test read. Returns (out directory, the command's stdout)."""
    import contextlib
    import io

    from pgsd_jax import cli

    out = tmp_path_factory.mktemp("arm_cli") / "run"
    args = ["run", "--seeds", "2", "--steps", "50", "--methods", ",".join(ARM_METHODS)]
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = cli.main([*args, "--out", str(out), "--quiet"])
    assert code == 0
    return out, stdout.getvalue()


@pytest.fixture(scope="session")
def arm_pgsd(arm_problem):
    """PGSD on the MJX arm with configs/arm.toml's step size: 4 seeds, 300 steps (60 updates),
    on the session's arm problem (so its compiled functions are shared). Returns (cfg, problem,
    Result as numpy arrays)."""
    import envs.arm as arm
    from pgsd_jax.experiments import config, experiment

    raw = config.load_raw(config.default_config_path())
    raw.update(seeds=4, steps=300, methods=["pgsd"])
    cfg = config.from_dict(raw)
    assert cfg.env == arm.Config(), "configs/arm.toml's [env] is the default arm's"
    problem = experiment.build_problem(cfg, arm_problem)  # the session's task and cost functions
    result, _ = experiment.learn(problem, cfg.method["pgsd"], experiment.seed_keys(cfg), cfg.steps)
    return cfg, problem, result
