"""The MJX two-link arm: its path, its physics against native MuJoCo, and learning on it."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import (
    ARM_CLI_BACKEND,
    ARM_METHODS,
    ARM_SEEDS,
    ARM_STEPS,
    arm_pgsd_run,
    background,
    start_arm_cli,
)

import pgsd_jax.envs.arm as arm
from pgsd_jax import files
from pgsd_jax.experiments import experiment
from pgsd_jax.learning import evaluation


def test_joint_reference_puts_the_hand_on_the_path_and_its_derivatives_are_consistent():
    cfg = arm.Config()
    q, dq, ddq = (np.asarray(a, np.float64) for a in arm.joint_reference(cfg, 0.01))
    hand = np.asarray(jax.vmap(arm.forward_kinematics)(jnp.asarray(q)))
    path = arm.hand_path(cfg, np.arange(cfg.period) / cfg.period).T
    np.testing.assert_allclose(hand, path, atol=2e-6)
    # Central differences of the periodic samples agree with the spectral derivatives.
    dt = 0.01
    np.testing.assert_allclose((np.roll(q, -1, 0) - np.roll(q, 1, 0)) / (2 * dt), dq, atol=2e-3)
    np.testing.assert_allclose((np.roll(dq, -1, 0) - np.roll(dq, 1, 0)) / (2 * dt), ddq, atol=5e-3)
    assert np.all(q[:, 1] > 0), "elbow stays bent one way"


@pytest.mark.slow
def test_mjx_arm_steps_like_native_mujoco(arm_problem):
    task, params = arm_problem.task, arm_problem.params
    native = arm.load_native()
    data = mujoco.MjData(native)
    rng = np.random.default_rng(0)
    x = (jnp.array([0.3, 0.8]), jnp.array([0.1, -0.2]))
    data.qpos[:], data.qvel[:] = np.asarray(x[0]), np.asarray(x[1])
    step = jax.jit(task.step)
    for _ in range(50):
        u = rng.normal(size=2)
        data.ctrl[:] = u
        mujoco.mj_step(native, data)
        x = step(params, x, jnp.asarray(u, jnp.float32))
    np.testing.assert_allclose(np.asarray(x[0]), data.qpos, atol=2e-5)
    np.testing.assert_allclose(np.asarray(x[1]), data.qvel, atol=2e-4)


@pytest.mark.slow
def test_a_short_pgsd_run_lowers_the_cost_below_the_pd_controller(arm_pgsd):
    cfg, problem, result = arm_pgsd  # 4 seeds, 300 steps (shared with tests/test_native.py)
    assert not result.diverged.any()
    # Each controller on the same 500-step pass of the path with the same noise (the online
    # costs are no measure: the path's first 300 steps are easier than its average).
    keys, n_eval = experiment.eval_keys(cfg), experiment.eval_steps(cfg)

    def evaluate(theta):
        return evaluation.evaluate_seeds(problem, theta, keys, n_eval)[0]

    pd = evaluate(np.broadcast_to(problem.theta0, result.theta.shape))
    early, learned = evaluate(result.theta_hist[:, 9]), evaluate(result.theta)
    # Measured, relative to PD: 0.39-0.52 after 10 updates, 0.017-0.023 after 60.
    assert np.all(learned < 0.1 * pd), (pd, learned)
    assert np.all(learned < 0.2 * early), (early, learned)


@pytest.mark.slow
@background(start_arm_cli)  # the run is a subprocess beside the other tests
def test_pgsd_run_cli_writes_results_meta_and_figures(arm_cli_run, arm_jax_problem):
    out, printed = arm_cli_run  # one `pgsd run` with every method (tests/conftest.py)
    seeds, steps = ARM_SEEDS, ARM_STEPS  # 4 seeds, 300 steps, env.backend = ARM_CLI_BACKEND
    results = files.load_npz(out / "results.npz")
    for m in ("pgsd", "exact"):
        assert results[f"{m}_cost"].shape == (seeds, steps)
        assert results[f"{m}_theta"].shape == (seeds, 7, 2)
        assert results[f"{m}_diverged"].shape == (seeds,)
        assert np.all(np.isfinite(results[f"{m}_cost"]))
    # The command's PGSD is the library's learner on the same arm and seeds: bit-identical.
    _, _, learned = arm_pgsd_run(arm_jax_problem, ARM_CLI_BACKEND)
    np.testing.assert_array_equal(results["pgsd_cost"], learned.cost)
    np.testing.assert_array_equal(results["pgsd_theta"], learned.theta)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["config"]["seeds"] == seeds and meta["config"]["steps"] == steps
    assert meta["config"]["methods"] == ARM_METHODS
    assert meta["config"]["env"]["backend"] == ARM_CLI_BACKEND  # the --set reached the config
    assert set(meta["wall_time_s"]) == set(ARM_METHODS)
    assert meta["versions"]["jax"] and meta["git_commit"]
    for png in ("curves.png", "trajectory.png"):
        assert (out / png).stat().st_size > 10_000
    for m in ARM_METHODS:  # the last min(steps, period) = 300 steps
        assert f"{m}: mean cost over the last {steps} steps" in printed


@pytest.mark.slow
def test_jax_backend_agrees_with_mjx_over_a_pass_and_in_its_jacobians(arm_problem):
    """The hand-written arm (envs/arm/fast.py) is the MJX arm: states over a 500-step pass of the
    path agree to 1e-5 in float32 (to rounding in float64), and so do the per-step Jacobians that
    the exact gradient is built from -- an independent check of MJX's derivatives."""
    from pgsd_jax.core.rollout import rollout

    def states(problem, theta, steps, jacobians=False):
        x0 = problem.task.init(problem.params, None)
        zero = jnp.zeros(2, theta.dtype)
        key = jax.random.PRNGKey(0)
        out = rollout(problem, theta, x0, jnp.int32(0), zero, key, steps, 0.0, jacobians)
        return (out[0], out[2]) if jacobians else out[0]

    run = jax.jit(states, static_argnums=(2, 3))
    mjx_arm, jax_arm = arm_problem, arm.build(arm.Config(backend="jax"))
    theta = mjx_arm.theta0 + 0.3 * jax.random.normal(jax.random.PRNGKey(1), mjx_arm.theta0.shape)
    a, b = run(mjx_arm, theta, 500).s, run(jax_arm, theta, 500).s
    np.testing.assert_allclose(a, b, atol=1e-5, rtol=0)
    assert np.ptp(np.asarray(a[:, 0])) > 0.5, "the pass moves the arm"

    with jax.enable_x64(True):
        mjx_arm, jax_arm = arm.build(arm.Config()), arm.build(arm.Config(backend="jax"))
        theta = jnp.asarray(theta, jnp.float64)
        # The first window's 5 steps with their per-step Jacobians (forward mode during the
        # pass, as the exact learner takes them).
        (tm, jm), (tj, jj) = run(mjx_arm, theta, 5, True), run(jax_arm, theta, 5, True)
        assert tm.s.shape == (6, 4) and tm.s.dtype == jnp.float64
        np.testing.assert_allclose(tm.s, tj.s, rtol=1e-12, atol=1e-12)
        for name, x, y in zip(jm._fields, jm, jj, strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12, err_msg=name)
