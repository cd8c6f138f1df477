"""The MJX two-link arm: its path, its physics against native MuJoCo, and learning on it."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs.arm as arm
from pgsd_jax import cli, config, experiment, files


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
def test_a_short_pgsd_run_lowers_the_cost_below_the_pd_controller(tmp_path):
    raw = config.load_raw(config.default_config_path())
    raw.update(seeds=4, steps=500, methods=["pgsd"])
    cfg = config.from_dict(raw)
    results = experiment.run_experiment(cfg, tmp_path, progress=False)
    assert not results["pgsd_diverged"].any()
    pd, learned = results["pd_eval_cost"], results["pgsd_eval_cost"]
    assert np.all(learned < 0.2 * pd), (pd, learned)
    cost = results["pgsd_cost"]
    assert cost[:, -100:].mean() < 0.2 * cost[:, :50].mean()


@pytest.mark.slow
def test_pgsd_run_cli_writes_results_meta_and_figures(tmp_path, capsys):
    out = tmp_path / "run"
    code = cli.main(
        [
            "run",
            "--seeds",
            "2",
            "--steps",
            "50",
            "--methods",
            "pgsd,exact",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0
    results = files.load_npz(out / "results.npz")
    for m in ("pgsd", "exact"):
        assert results[f"{m}_cost"].shape == (2, 50)
        assert results[f"{m}_theta"].shape == (2, 7, 2)
        assert results[f"{m}_diverged"].shape == (2,)
        assert np.all(np.isfinite(results[f"{m}_cost"]))
    meta = json.loads((out / "meta.json").read_text())
    assert meta["config"]["seeds"] == 2 and meta["config"]["methods"] == ["pgsd", "exact"]
    assert set(meta["wall_time_s"]) == {"pgsd", "exact"}
    assert meta["versions"]["jax"] and meta["git_commit"]
    for png in ("curves.png", "trajectory.png"):
        assert (out / png).stat().st_size > 10_000
    assert "pgsd: mean cost over the last 50 steps" in capsys.readouterr().out


@pytest.mark.slow
def test_jax_backend_agrees_with_mjx_over_a_pass_and_in_its_jacobians():
    """The hand-written arm (envs/arm/fast.py) is the MJX arm: states over a 500-step pass of the
    path agree to 1e-5 in float32 (to rounding in float64), and so do the per-step Jacobians that
    the exact gradient is built from -- an independent check of MJX's derivatives."""
    from pgsd_jax.rollout import replay_jacobians, rollout

    def states(problem, theta):
        x0 = problem.task.init(problem.params, None)
        zero = jnp.zeros(2, theta.dtype)
        trace, _ = rollout(problem, theta, x0, jnp.int32(0), zero, jax.random.PRNGKey(0), 500)
        return trace

    run = jax.jit(states)
    mjx_arm, jax_arm = arm.build(arm.Config()), arm.build(arm.Config(backend="jax"))
    theta = mjx_arm.theta0 + 0.3 * jax.random.normal(jax.random.PRNGKey(1), mjx_arm.theta0.shape)
    a, b = run(mjx_arm, theta).s, run(jax_arm, theta).s
    np.testing.assert_allclose(a, b, atol=1e-5, rtol=0)
    assert np.ptp(np.asarray(a[:, 0])) > 0.5, "the pass moves the arm"

    with jax.enable_x64(True):
        mjx_arm, jax_arm = arm.build(arm.Config()), arm.build(arm.Config(backend="jax"))
        theta = jnp.asarray(theta, jnp.float64)
        trace = run(mjx_arm, theta)
        short = trace._replace(s=trace.s[:6], w=trace.w[:5], eps=trace.eps[:5], t=trace.t[:6])
        jm = jax.jit(replay_jacobians)(mjx_arm, theta, short)
        jj = jax.jit(replay_jacobians)(jax_arm, theta, short)
        for name, x, y in zip(jm._fields, jm, jj, strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12, err_msg=name)
