"""Native MuJoCo C learns like the MJX learner, same seeds and noise: through the trace API (a
Python loop around mj_step) and as the jitted learner's step (``env.backend = "native"``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import pgsd_jax.envs.mjcf as mjcf
from pgsd_jax import stats
from pgsd_jax.core.rollout import rollout
from pgsd_jax.estimators.exact import exact_gradient
from pgsd_jax.experiments import experiment
from pgsd_jax.experiments.tasks import native_model
from pgsd_jax.interop.native import (
    _Pool,
    native_jacobians,
    native_rollout,
    native_step,
    native_tangents,
    run_native_seeds,
)

MIN_STEPS_PER_THREAD = _Pool.MIN_STEPS_PER_THREAD


@pytest.mark.slow
def test_native_arm_learns_like_the_mjx_arm(arm_pgsd):
    # 4 seeds, 300 steps: the first 60 updates of configs/arm.toml (shared with tests/test_arm.py)
    cfg, problem, mjx = arm_pgsd
    keys, n_updates = experiment.seed_keys(cfg), cfg.steps // problem.H
    _, optimizer = cfg.method["pgsd"].make()
    native = run_native_seeds(problem, native_model("arm"), keys, n_updates, optimizer)
    assert not np.any(mjx.diverged) and not np.any(native["diverged"])
    c_mjx, c_nat = np.asarray(mjx.cost, np.float64), native["cost"]
    # Same noise and physics that agree to ~1e-6: each seed's curve matches step by step.
    np.testing.assert_allclose(c_nat, c_mjx, rtol=5e-3, atol=1e-8)
    moved = np.abs(np.asarray(mjx.theta) - np.asarray(problem.theta0)).max()
    assert moved > 0.05  # learning happened, so matching parameters is not trivial
    np.testing.assert_allclose(native["theta"], mjx.theta, atol=2e-3 * moved)
    # And the curves lie within each other's 95% CIs in every 50-step bin.
    _assert_within_cis(c_nat, c_mjx, 50)

    # The jitted learner itself with its step on native MuJoCo C (env.backend = "native"): the
    # same updates as the trace-API loop, so the same curves.
    import pgsd_jax.envs.arm as arm

    backend = experiment.build_problem(cfg, arm.build(arm.Config(backend="native")))
    fused, _ = experiment.learn(backend, cfg.method["pgsd"], keys, cfg.steps)
    c_fused = np.asarray(fused.cost, np.float64)
    np.testing.assert_allclose(c_fused, c_mjx, rtol=5e-3, atol=1e-8)
    np.testing.assert_allclose(fused.theta, mjx.theta, atol=2e-3 * moved)
    _assert_within_cis(c_fused, c_mjx, 50)


@pytest.mark.slow
def test_a_residual_mlp_learns_on_native_mujoco_as_in_the_jitted_learner():
    """Any policy through the native loop (trace API around mj_step): the residual MLP on the
    arm, 2 seeds x 20 updates, against the jitted learner with its step on native MuJoCo C (the
    same physics and noise): the same costs (rtol 1e-3) and parameters, leaf by leaf, to float
    tolerance (float32 JAX updates either way, float64 physics in both)."""
    import pgsd_jax.envs.arm as arm
    from pgsd_jax.experiments import config

    raw = config.load_raw(config.default_config_path())
    raw.update(seeds=2, steps=100, methods=["pgsd"], policy={"kind": "residual_mlp", "hidden": [8]})
    raw["env"] = {**raw.get("env", {}), "backend": "native"}
    cfg = config.from_dict(raw)
    problem = experiment.build_problem(cfg, arm.build(arm.Config(backend="native")))
    keys, n_updates = experiment.seed_keys(cfg), cfg.steps // problem.H
    fused, _ = experiment.learn(problem, cfg.method["pgsd"], keys, cfg.steps)
    _, optimizer = cfg.method["pgsd"].make()
    loop = run_native_seeds(problem, native_model("arm"), keys, n_updates, optimizer)
    assert not np.any(fused.diverged) and not np.any(loop["diverged"])
    np.testing.assert_allclose(loop["cost"], np.asarray(fused.cost), rtol=1e-3, atol=1e-9)
    moved = jax.tree.map(lambda a, b: float(np.abs(np.asarray(a)[:, -1] - b).max()),
                         fused.theta_hist, problem.theta0)  # fmt: skip
    assert max(jax.tree.leaves(moved)) > 1e-3, moved  # both parts learned something
    # Each leaf to 5e-3 of how far it moved (measured at most 1.4e-3: float32 updates whose
    # order of operations differs between the jitted learner and the trace updater).
    leaves = jax.tree.leaves(loop["theta_hist"]), jax.tree.leaves(fused.theta_hist)
    for a, b, by in zip(*leaves, jax.tree.leaves(moved), strict=True):
        np.testing.assert_allclose(a, np.asarray(b), rtol=0, atol=5e-3 * by)


def _assert_within_cis(a, b, bin_steps):
    assert np.all(stats.inside_ci(a, b, bin_steps)) and np.all(stats.inside_ci(b, a, bin_steps))


def test_native_step_is_mj_step_batched_and_records_the_states():
    import mujoco

    import pgsd_jax.envs.arm as arm

    mj_model = arm.load_native()
    rng = np.random.default_rng(0)
    B = 40  # 40 x 4 steps: on the 2 threads' pool; its first 3 (12 steps): on the calling thread
    qpos, qvel, u = rng.normal(size=(B, 2)), rng.normal(size=(B, 2)), rng.normal(size=(B, 4, 2))
    assert B * 4 >= 2 * MIN_STEPS_PER_THREAD > 3 * 4
    with jax.enable_x64(True):  # float64 in and out: equal to mj_step to rounding
        run = jax.jit(jax.vmap(native_rollout(mj_model, threads=2, record=True)))
        q_traj, v_traj = run(qpos, qvel, u)
        q_few, v_few = run(qpos[:3], qvel[:3], u[:3])
        step = native_step(mj_model, substeps=2, ctrl=lambda u: 2.0 * u, threads=1)
        q2, v2 = jax.vmap(step)((qpos[:3], qvel[:3]), u[:3, 0])
    np.testing.assert_array_equal(q_few, q_traj[:3])
    np.testing.assert_array_equal(v_few, v_traj[:3])
    data = mujoco.MjData(mj_model)
    for i in range(B):
        data.qpos[:], data.qvel[:] = qpos[i], qvel[i]
        for j in range(4):
            data.ctrl[:] = u[i, j]
            mujoco.mj_step(mj_model, data)
            np.testing.assert_allclose(q_traj[i, j], data.qpos, rtol=0, atol=1e-12)
            np.testing.assert_allclose(v_traj[i, j], data.qvel, rtol=0, atol=1e-12)
        if i >= 3:
            continue
        data.qpos[:], data.qvel[:], data.ctrl[:] = qpos[i], qvel[i], 2.0 * u[i, 0]
        mujoco.mj_step(mj_model, data, nstep=2)
        np.testing.assert_allclose(q2[i], data.qpos, rtol=0, atol=1e-12)
        np.testing.assert_allclose(v2[i], data.qvel, rtol=0, atol=1e-12)
    # An unstable step comes back NaN, as from MJX, not reset to qpos0 as by mj_step.
    nan, zero = np.full(2, np.nan, np.float32), np.zeros(2, np.float32)
    q_bad, _ = native_step(mj_model)((nan, zero), zero)
    assert np.all(np.isnan(q_bad))


def test_native_jacobians_are_differences_of_mj_step_and_match_a_hand_loop():
    """native_jacobians on the arm, float64: the step is mj_step's, and each column is the
    difference quotient of two mj_step calls made here by hand (substeps and a control map
    included), forward and centred."""
    import mujoco

    import pgsd_jax.envs.arm as arm
    from pgsd_jax.interop.native import native_jacobians

    mj_model = arm.load_native()
    rng = np.random.default_rng(1)
    qpos, qvel, u = rng.normal(size=2), rng.normal(size=2), rng.normal(size=2)
    ctrl = lambda u: jnp.stack([2.0 * u[0] - u[1], u[1]])  # noqa: E731
    dc_du = np.array([[2.0, -1.0], [0.0, 1.0]])

    def mj(x, c):  # 2 physics steps from x with ctrl c, float64
        data = mujoco.MjData(mj_model)
        data.qpos[:], data.qvel[:], data.ctrl[:] = x[:2], x[2:], c
        mujoco.mj_step(mj_model, data, nstep=2)
        return np.concatenate([data.qpos, data.qvel])

    x, c = np.concatenate([qpos, qvel]), dc_du @ u
    with jax.enable_x64(True):
        for centered in (False, True):
            jac = native_jacobians(mj_model, 2, ctrl, eps=1e-6, centered=centered, threads=2)
            x_next, Fx, Fu = jax.jit(jac)((qpos, qvel), u)
            np.testing.assert_allclose(x_next, mj(x, c), rtol=0, atol=1e-12)
            e = np.eye(4)
            if centered:
                hand_x = [
                    (mj(x + 1e-6 * e[i], c) - mj(x - 1e-6 * e[i], c)) / 2e-6 for i in range(4)
                ]
            else:
                hand_x = [(mj(x + 1e-6 * e[i], c) - mj(x, c)) / 1e-6 for i in range(4)]
            np.testing.assert_allclose(Fx, np.stack(hand_x, 1), rtol=1e-7, atol=1e-9)
            ec = np.eye(2)
            quotient = [(mj(x, c + 1e-6 * ec[i]) - mj(x, c)) / 1e-6 for i in range(2)]
            if centered:
                quotient = [
                    (mj(x, c + 1e-6 * ec[i]) - mj(x, c - 1e-6 * ec[i])) / 2e-6 for i in range(2)
                ]
            np.testing.assert_allclose(Fu, np.stack(quotient, 1) @ dc_du, rtol=1e-7, atol=1e-9)
        # under vmap, one call for every seed: the same as one by one
        xs = (np.stack([qpos, -qpos]), np.stack([qvel, 2 * qvel]))
        us = np.stack([u, -u])
        batched = jax.jit(jax.vmap(jac))(xs, us)
        for i in range(2):
            single = jac((xs[0][i], xs[1][i]), us[i])
            for a, b in zip(batched, single, strict=True):
                np.testing.assert_allclose(a[i], b, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_the_exact_gradient_on_native_mujoco_matches_mjx_forward_mode(arm_pgsd):
    """The exact gradient of one arm window with the step on native MuJoCo C (env.backend =
    "native", Jacobians by native_jacobians' differences) against MJX's forward mode on the
    same trace: measured 2e-7 relative; the bound leaves a factor of 400 (float32 forward mode
    against float64 differences on other CPUs)."""
    import pgsd_jax.envs.arm as arm
    from pgsd_jax.core.rollout import rollout
    from pgsd_jax.estimators.exact import exact_gradient

    cfg, problem, _ = arm_pgsd
    native = experiment.build_problem(cfg, arm.build(arm.Config(backend="native")))
    x0 = problem.task.init(problem.params, jax.random.PRNGKey(0))
    args = (x0, 0, jnp.zeros(2), jax.random.PRNGKey(3), problem.H)
    # the window drawn on MuJoCo C (any window will do; a native rollout compiles no physics)
    trace, _ = jax.jit(rollout, static_argnums=6)(native, native.theta0, *args)
    grads = [
        np.asarray(jax.jit(exact_gradient)(p, p.theta0, trace), np.float64)
        for p in (problem, native)
    ]
    rel = np.linalg.norm(grads[1] - grads[0]) / np.linalg.norm(grads[0])
    assert np.linalg.norm(grads[0]) > 0 and rel < 1e-4, rel


def test_model_based_methods_on_the_native_backend_need_the_tasks_jacobians():
    from pgsd_jax.experiments import config

    arm_path = config.repo_root() / "configs" / "arm.toml"
    with pytest.raises(ValueError, match=r"\['lqr'\] linearises the simulator"):
        config.load(arm_path, ("env.backend=native", 'methods=["lqr"]'))
    cfg = config.load(arm_path, ("env.backend=native", 'methods=["pgsd", "exact"]'))
    assert cfg.env.backend == "native"  # the arm's native step brings its Jacobians
    quad = config.repo_root() / "configs" / "quadruped.toml"
    cfg = config.load(quad, ("env.backend=native",))
    with pytest.raises(ValueError, match=r"'quadruped' on env.backend = 'native'.*no Jacobians"):
        experiment.build_problem(cfg)


def test_a_task_without_a_native_model_is_refused():
    with pytest.raises(ValueError, match="'linear' has no native MuJoCo model"):
        native_model("linear")
    with pytest.raises(ValueError, match="unknown task 'nope'"):
        native_model("nope")


SENSED = """<mujoco model="sensed">
  <option timestep="0.005" integrator="Euler"/>
  <worldbody>
    <body name="a"><joint name="h" axis="0 1 0" damping="0.05"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02" mass="0.4"/>
      <site name="tip" pos="0.3 0 0"/>
    </body>
  </worldbody>
  <actuator><general name="f" joint="h" dyntype="filter" dynprm="0.03" gainprm="1"/></actuator>
  <sensor><jointpos joint="h"/><jointvel joint="h"/><framepos objtype="site" objname="tip"/>
    <actuatorfrc actuator="f"/></sensor>
</mujoco>"""


def test_native_rollouts_run_models_with_sensors_and_activations():
    """A model with <sensor> elements (mujoco.rollout once wanted a sensordata buffer: "sensordata
    .size should be N, got 0") and an actuator activation (state (qpos, qvel, act)): the native
    step is mj_step's, and the Jacobians are differences of mj_step made here by hand."""
    import mujoco

    from pgsd_jax.interop.native import native_jacobians

    mj_model = mujoco.MjModel.from_xml_string(SENSED)
    assert mj_model.nsensordata == 6 and mj_model.na == 1
    x = (np.array([0.3]), np.array([-0.5]), np.array([0.2]))
    u = np.array([0.7])

    def mj(qpos, qvel, act, ctrl, n=2):
        data = mujoco.MjData(mj_model)
        data.qpos[:], data.qvel[:], data.act[:], data.ctrl[:] = qpos, qvel, act, ctrl
        mujoco.mj_step(mj_model, data, nstep=n)
        return np.concatenate([data.qpos, data.qvel, data.act])

    with jax.enable_x64(True):
        step = native_step(mj_model, substeps=2, threads=1)
        got = np.concatenate(jax.jit(step)(x, u))
        np.testing.assert_allclose(got, mj(*x, u), rtol=0, atol=1e-12)
        jac = jax.jit(native_jacobians(mj_model, 2, eps=1e-6, threads=1))(x, u)
        x_next, Fx, Fu = (np.asarray(a) for a in jac)
        one = np.asarray(jax.jit(native_jacobians(mj_model, 1, eps=1e-6, threads=1))(x, u)[2])
        with pytest.raises(ValueError, match="1 actuator activations; pass act"):
            native_rollout(mj_model)(x[0], x[1], np.zeros((1, 1)))
    np.testing.assert_allclose(x_next, mj(*x, u), rtol=0, atol=1e-12)
    xf = np.concatenate(x)
    hand = [(mj(*np.split(xf + 1e-6 * e, 3), u) - mj(*x, u)) / 1e-6 for e in np.eye(3)]
    np.testing.assert_allclose(Fx, np.stack(hand, 1), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(Fu[:, 0], (mj(*x, u + 1e-6) - mj(*x, u)) / 1e-6, atol=1e-9)
    # One physics step: the control moves the activation alone; the joint follows a step later.
    assert one[2, 0] > 0.1 and one[0, 0] == 0 and one[1, 0] == 0


def test_a_failure_inside_the_native_callback_is_a_named_error(monkeypatch):
    """mujoco.rollout failing inside a jitted call: JAX raises its JaxRuntimeError, from which
    callback_failure recovers the NativeError naming the model and what failed; the same failure
    when the step is made is a ValueError at once (the pool's probe), before anything
    compiles."""
    import mujoco

    from pgsd_jax.interop import native

    mj_model = mujoco.MjModel.from_xml_string(SENSED)
    x = (np.zeros(1, np.float32), np.zeros(1, np.float32), np.zeros(1, np.float32))

    def broken(*args, **kwargs):
        raise RuntimeError("simulated rollout failure")

    monkeypatch.setattr(native._Pool, "_run", broken)
    with pytest.raises(ValueError, match=r"mujoco.rollout cannot step 'sensed': RuntimeError: "):
        native_step(mj_model)
    monkeypatch.setattr(native._Pool, "probe", lambda self, label: None)
    step = jax.jit(native_step(mj_model, name="robot.xml"))
    with pytest.raises(jax.errors.JaxRuntimeError) as info:
        step(x, np.zeros(1, np.float32))
    failure = native.callback_failure(info.value)
    assert isinstance(failure, ValueError)
    assert str(failure).startswith("native MuJoCo: mujoco.rollout on robot.xml failed inside")
    assert str(failure).endswith("RuntimeError: simulated rollout failure")
    assert native.callback_failure(RuntimeError("something else")) is None


ANT = mjcf.Config(xml="gymnasium:envs/mujoco/assets/ant.xml", contacts=True, backend="native")


def _counting(monkeypatch) -> list[int]:
    """The number of rollouts of every _Pool call from now on."""
    rows, call = [], _Pool.__call__
    monkeypatch.setattr(
        _Pool, "__call__", lambda pool, x, c: rows.append(len(x)) or call(pool, x, c)
    )
    return rows


def test_native_tangents_are_the_directional_differences_of_the_step(monkeypatch):
    """native_tangents on gymnasium's Ant standing on the floor (free root, quaternion, contacts),
    float64: x' is native_jacobians' to the bit; a direction's derivative agrees with the
    Jacobians' product as well as forward differences can (both against centred columns: their
    O(eps) truncation errors, measured 3.5e-5 of the largest entry at eps = 1e-7 for both); a zero
    direction costs no rollout and gives zero; with n_x + nu directions or more the columns are
    differenced instead, and the product is native_jacobians' to rounding."""
    mj_model = mjcf.load_native(ANT)
    data = mujoco.MjData(mj_model)
    data.qpos[:] = np.asarray(mjcf.build(ANT).params.qpos0)
    for i in range(100):  # fall onto the floor, legs moving
        data.ctrl[:] = 0.2 * np.sin(0.05 * i + np.arange(8))
        mujoco.mj_step(mj_model, data)
    assert data.ncon > 0 and mj_model.nq == 15 and mj_model.nv == 14
    ni = mj_model.nq + mj_model.nv + mj_model.nu
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        x, u = (jnp.asarray(data.qpos), jnp.asarray(data.qvel)), jnp.asarray(data.ctrl)
        x_next, Fx, Fu = jax.jit(native_jacobians(mj_model, threads=1))(x, u)
        _, Fxc, Fuc = jax.jit(native_jacobians(mj_model, threads=1, centered=True))(x, u)
        tan = jax.jit(native_tangents(mj_model, threads=1))
        rows = _counting(monkeypatch)
        for D in (12, ni + 3):  # fewer live directions than columns, then more
            dx, du = rng.normal(size=(D, 29)), rng.normal(size=(D, 8))
            dx[3:6], du[3:6] = 0.0, 0.0
            live = D - 3
            x2, T = tan(x, u, dx, du)
            np.testing.assert_array_equal(x2, x_next)
            np.testing.assert_array_equal(T[3:6], 0.0)
            forward = dx @ np.asarray(Fx).T + du @ np.asarray(Fu).T
            centred = dx @ np.asarray(Fxc).T + du @ np.asarray(Fuc).T
            scale = np.abs(centred).max()
            err_tangents = np.abs(np.asarray(T) - centred).max() / scale
            err_columns = np.abs(forward - centred).max() / scale
            assert err_tangents < 1e-4 and err_columns < 1e-4
            assert err_tangents < 2 * err_columns
            if live >= ni:  # differenced as columns: the same numbers
                np.testing.assert_allclose(T, forward, rtol=1e-9, atol=1e-9 * scale)
                assert rows[-1] == 1 + ni
            else:
                assert rows[-1] == 1 + live
        nan = np.zeros((2, 29))
        nan[0, 0] = np.nan
        _, T = tan(x, u, nan, np.zeros((2, 8)))
        assert np.all(np.isnan(T[0])) and np.all(T[1] == 0.0)


def test_the_exact_gradient_carried_forward_equals_the_per_step_adjoint_on_the_ant(monkeypatch):
    """The exact gradient on the native Ant (contacts) by mode "forward" (the window's closed-loop
    tangents, native_tangents) against mode "per_step" (every column of every step,
    native_jacobians, then the adjoint) on the same traces along the PD start: equal to float32
    rounding (both difference the same states at the same eps; measured 1e-6 of the largest
    entry), at 122 rollouts a window instead of 190."""
    problem = mjcf.build(ANT)
    theta, H, m = problem.theta0, problem.H, problem.task.m
    nx = 15 + 14
    x, u_prev = problem.task.init(problem.params, None), jnp.zeros(m)
    roll = jax.jit(rollout, static_argnums=6)
    grad = jax.jit(exact_gradient, static_argnums=3)
    rows = _counting(monkeypatch)
    for w in range(9):
        trace, x_next = roll(problem, theta, x, jnp.int32(H * w), u_prev, jax.random.PRNGKey(w), H)
        if w % 4 == 0:
            del rows[:]
            g_step = np.asarray(grad(problem, theta, trace, "per_step"))
            assert sum(rows) == H * (1 + nx + m)
            del rows[:]
            g_forward = np.asarray(grad(problem, theta, trace, "forward"))
            # step j of the window differences (j + 1) m directions, or the n_x + m columns
            assert sum(rows) == sum(1 + min((j + 1) * m, nx + m) for j in range(H)) == 122
            scale = np.abs(g_step).max()
            assert scale > 0
            np.testing.assert_allclose(g_forward, g_step, rtol=0, atol=1e-5 * scale)
        x, u_prev = x_next, trace.u[-1]
