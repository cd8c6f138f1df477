"""The RC car: its track, its deviation state, its costs, bad input, and (slow) MJX learning."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs.car as car
from envs.car import track as track_lib
from pgsd_jax import config, costs, experiment

CFG = car.Config()


@pytest.fixture(scope="module")
def trk():
    return car.make_track(CFG)


@pytest.fixture(scope="module")
def ref_params(trk):
    """Params with the reference tables only (what the deviation state reads; no MJX model)."""
    f = jnp.float32
    return car.Params(
        model=None, data0=None, xy=jnp.asarray(trk.xy, f), v=jnp.asarray(trk.v, f),
        psi=jnp.asarray(trk.psi, f), omega=jnp.asarray(trk.omega, f),
        scale=jnp.asarray(CFG.feature_scale, f), x0=None, init_std=jnp.zeros(2),
        lookahead=jnp.asarray(25, jnp.int32),
    )  # fmt: skip


# --- the track ---------------------------------------------------------------------------


def test_the_path_spline_is_periodic_and_smooth():
    path = track_lib.path_spline(CFG.points)
    n = path.x[-1]
    for order in (0, 1, 2):  # value, tangent and curvature continue across the seam
        np.testing.assert_allclose(path(0.0, order), path(n, order), atol=1e-9)


def test_the_reference_is_periodic_smooth_and_consistent_in_time(trk):
    dt, P = trk.dt, trk.xy.shape[0]
    assert P == CFG.period and abs(P * dt - 8.4) < 0.5
    # Central differences of the periodic tables, across the seam too, match v and omega.
    np.testing.assert_allclose(
        (np.roll(trk.xy, -1, 0) - np.roll(trk.xy, 1, 0)) / (2 * dt), trk.v, atol=2e-3
    )
    dpsi = np.roll(trk.psi, -1) - np.roll(trk.psi, 1)
    dpsi = (dpsi + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(dpsi / (2 * dt), trk.omega, atol=2e-2)  # kinks at knots
    # Smooth: the acceleration (second differences) stays bounded everywhere, the seam included.
    acc = (np.roll(trk.xy, -1, 0) - 2 * trk.xy + np.roll(trk.xy, 1, 0)) / dt**2
    assert np.abs(acc).max() < 5.0, np.abs(acc).max()
    # A figure eight turns both ways and ends up heading where it started.
    assert trk.omega.max() > 1.0 and trk.omega.min() < -1.0
    assert abs(trk.psi[-1] + trk.omega[-1] * dt - trk.psi[0]) < 1e-2


def test_speeds_are_2_on_the_larger_loop_and_1_5_on_the_smaller(trk):
    speed, x = np.linalg.norm(trk.v, axis=1), trk.xy[:, 0]
    big, small = x > 6 * CFG.blend, x < -6 * CFG.blend
    assert big.sum() > 100 and small.sum() > 80
    np.testing.assert_allclose(speed[big], 2.0, rtol=5e-3)
    np.testing.assert_allclose(speed[small], 1.5, rtol=5e-3)
    # The loop at x > 0 is the larger one.
    assert np.ptp(trk.xy[x > 0, 1]) > np.ptp(trk.xy[x < 0, 1])


# --- the deviation state -----------------------------------------------------------------


def _state(params, p, psi, v, w, t):
    return np.asarray(car.deviation(params, jnp.asarray(p), psi, jnp.asarray(v), w, t))


@pytest.mark.parametrize("t", [0, 61, 250])
def test_the_deviation_state_is_zero_on_the_trajectory_and_signed_in_the_track_frame(
    ref_params, trk, t
):
    p, v, psi, w = trk.xy[t], trk.v[t], trk.psi[t], trk.omega[t]
    np.testing.assert_allclose(_state(ref_params, p, psi, v, w, t), 0.0, atol=1e-5)
    T = np.array([np.cos(psi), np.sin(psi)])
    N = np.array([-np.sin(psi), np.cos(psi)])
    left = _state(ref_params, p + 0.3 * N, psi, v, w, t)
    ahead = _state(ref_params, p + 0.2 * T, psi, v, w, t)
    rotated = _state(ref_params, p, psi + 0.1, v, w, t)
    np.testing.assert_allclose(left[:3], [0.0, 0.3, 0.0], atol=1e-5)
    np.testing.assert_allclose(ahead[:3], [0.2, 0.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(rotated[:3], [0.0, 0.0, 0.1], atol=1e-5)
    faster = _state(ref_params, p, psi, v + 0.5 * T, w, t)
    np.testing.assert_allclose(faster[3:], [0.5, 0.0, 0.0], atol=1e-5)
    turning = _state(ref_params, p, psi, v, w + 0.2, t)
    np.testing.assert_allclose(turning[3:], [0.0, 0.0, 0.2], atol=1e-5)
    # The car's pose comes back from (s, t): features and plots rely on it.
    s = _state(ref_params, p + 0.3 * N + 0.2 * T, psi - 0.4, v, w, t)
    p_back, psi_back = car.pose_of_state(ref_params, jnp.asarray(s), t)
    np.testing.assert_allclose(p_back, p + 0.3 * N + 0.2 * T, atol=1e-5)
    np.testing.assert_allclose(psi_back, psi - 0.4, atol=1e-5)


def test_the_deviation_rates_are_the_time_derivatives_of_the_deviations(ref_params, trk):
    # A car off the path moving at its own constant velocity and yaw rate: central differences
    # of (e_lon, e_lat, e_ang) over the control steps match (de_lon, de_lat, de_ang).
    dt, t = trk.dt, 100
    p0, v, psi0, w = trk.xy[t] + np.array([0.2, -0.3]), np.array([1.2, 0.7]), 0.3, 0.8
    pose = lambda k: (p0 + v * k * dt, psi0 + w * k * dt)  # noqa: E731
    s = [_state(ref_params, *pose(k), v, w, t + k) for k in (-1, 0, 1)]
    rate = (s[2][:3] - s[0][:3]) / (2 * dt)
    np.testing.assert_allclose(rate, s[1][3:], atol=2e-2)


def test_car_pose_reads_heading_and_world_yaw_rate_from_the_free_joint():
    psi = 2.5
    qpos = np.zeros(13)
    qpos[:3] = [1.0, -2.0, 0.04]
    qpos[3:7] = [np.cos(psi / 2), 0, 0, np.sin(psi / 2)]
    qvel = np.zeros(12)
    qvel[:2], qvel[5] = [0.3, 0.4], 0.7  # body-frame z = world z for a level car
    p, yaw, v, w = car.car_pose((jnp.asarray(qpos), jnp.asarray(qvel)))
    np.testing.assert_allclose([*p, yaw, *v, w], [1.0, -2.0, psi, 0.3, 0.4, 0.7], atol=1e-6)


# --- the costs and the mask --------------------------------------------------------------


def test_the_penalties_gradients_match_finite_differences():
    with jax.enable_x64(True):
        cost = costs.sum_costs(costs.quadratic(), costs.control_range(), costs.control_change())
        cp = {
            "Q": jnp.array([1.0, 2.0, 0.5, 0.0, 0.0, 0.0]), "R": jnp.zeros(2),
            "low": jnp.array([-1.0, -0.5]), "high": jnp.array([1.0, 0.5]),
            "range_weight": jnp.array(10.0), "change_weight": jnp.array(7.0),
            "change_limit": jnp.array([0.1, 0.05]),
        }  # fmt: skip
        H = 6
        rng = np.random.default_rng(0)
        # Controls that leave the valid range and jump by more than the limit, away from kinks.
        u = jnp.asarray(rng.uniform(-1.6, 1.6, (H, 2)))
        u_prev = jnp.array([0.2, -0.9])
        s = jnp.asarray(rng.normal(size=(H + 1, 6)))
        ref, t = jnp.zeros((H + 1, 6)), jnp.arange(H + 1)
        g_s, g_u = costs.window_grads(cost, cp, s, ref, u, u_prev, t)

        def J(s, u):
            return costs.window_cost(cost, cp, s, ref, u, u_prev, t)

        eps = 1e-6
        fd_u = np.zeros((H, 2))
        for j in range(H):
            for i in range(2):
                du = jnp.zeros((H, 2)).at[j, i].set(eps)
                fd_u[j, i] = (J(s, u + du) - J(s, u - du)) / (2 * eps)
        np.testing.assert_allclose(g_u, fd_u, rtol=1e-6, atol=1e-8)
        fd_s = np.zeros((H, 6))
        for j in range(H):
            for i in range(6):
                ds = jnp.zeros((H + 1, 6)).at[j + 1, i].set(eps)
                fd_s[j, i] = (J(s + ds, u) - J(s - ds, u)) / (2 * eps)
        np.testing.assert_allclose(g_s, fd_s, rtol=1e-6, atol=1e-8)
        # The change penalty couples u_j with u_{j-1} and u_{j+1}: by hand for the middle steps.
        d = np.diff(np.concatenate([u_prev[None], u]), axis=0)
        excess = np.maximum(np.abs(d) - np.asarray(cp["change_limit"]), 0) * np.sign(d)
        over = np.maximum(u - 1.0 * np.array([1, 0.5]), 0) - np.maximum(-np.array([1, 0.5]) - u, 0)
        hand = 2 * 7.0 * (excess - np.concatenate([excess[1:], np.zeros((1, 2))])) + 2 * 10.0 * over
        np.testing.assert_allclose(g_u, hand, rtol=1e-9, atol=1e-12)


def test_the_mask_frees_16_parameters_and_theta0_respects_it():
    mask = car.mask_matrix()
    assert mask.shape == (13, 2) and int(mask.sum()) == 16
    assert mask[car.FEATURES.index("e_lat"), 0] == 0, "throttle ignores the lateral deviation"
    assert mask[car.FEATURES.index("e_lon"), 1] == 0, "steering ignores the longitudinal one"
    theta0 = car.pd_theta0(CFG)
    assert np.all(theta0[mask == 0] == 0)
    # PD signs: ahead -> less throttle; left of the path or turned left -> steer right.
    assert theta0[0, 0] < 0 and theta0[1, 1] < 0 and theta0[2, 1] < 0 and theta0[6, 0] > 0


# --- bad input ---------------------------------------------------------------------------


def test_bad_input_gives_clear_errors():
    with pytest.raises(ValueError, match=r"env\.speeds: expected two speeds > 0"):
        car.Config(speeds=(2.0, 0.0))
    with pytest.raises(ValueError, match=r"env\.speeds"):
        car.Config(speeds=(-1.0, 1.5))
    with pytest.raises(ValueError, match=r"env\.cone: expected one of \['elliptic', 'pyramidal'\]"):
        car.Config(cone="cone")
    with pytest.raises(ValueError, match=r"env\.points: expected at least 4 control points"):
        car.Config(points=((0, 0), (1, 0), (1, 1)))
    with pytest.raises(ValueError, match=r"env\.points: expected shape \(N, 2\)"):
        car.Config(points=((0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)))
    with pytest.raises(ValueError, match=r"env\.iterations: expected >= 2"):
        car.Config(iterations=1)
    with pytest.raises(ValueError, match=r"env\.steer_range"):
        car.Config(steer_range=(0.5, -0.5))
    raw = config.load_raw(config.repo_root() / "configs" / "car.toml")
    raw["problem"]["mask"] = [[1, 0]] * 12
    with pytest.raises(ValueError, match=r"mask: expected shape \(13, 2\)"):
        experiment.build_problem(config.from_dict(raw))


# --- MJX (slow) --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def car_problem():
    return car.build(CFG)


@pytest.mark.slow
def test_mjx_car_steps_like_native_mujoco(car_problem):
    """Same MJCF (the default pyramidal cone): MJX and native MuJoCo agree through 50 control
    steps of driving on contacts (both with the config's solver settings and substeps; 4e-6 m
    measured, 2e-5 m after 200 steps, for either cone)."""
    import mujoco

    task, params = car_problem.task, car_problem.params
    native = car.native_model(CFG)
    data = mujoco.MjData(native)
    x = params.x0
    data.qpos[:], data.qvel[:] = np.asarray(x[0]), np.asarray(x[1])
    step = jax.jit(task.step)
    rng = np.random.default_rng(0)
    for k in range(50):
        u = np.array([0.6, 0.3 * np.sin(0.2 * k)]) + rng.normal(0, 0.02, 2)
        data.ctrl[:] = [u[0], u[1], u[1]]
        for _ in range(CFG.substeps):
            mujoco.mj_step(native, data)
        x = step(params, x, jnp.asarray(u, jnp.float32))
    assert np.linalg.norm(data.qpos[:2] - np.asarray(params.x0[0][:2])) > 1.0, "it drove"
    np.testing.assert_allclose(np.asarray(x[0][:3]), data.qpos[:3], atol=1e-4)
    np.testing.assert_allclose(np.asarray(x[1][:2]), data.qvel[:2], atol=2e-2)


@pytest.mark.slow
def test_the_exact_gradient_through_the_contacts_is_finite_and_the_cost_derivative(car_problem):
    """Forward mode through MJX's contact solver: the per-step Jacobians are finite at every
    step of 6 windows of driving (with the elliptic cone they were NaN from about step 50 at
    11-14% of steps), and the exact gradient's directional derivative agrees with central
    differences of the replayed window cost (same noise)."""
    from pgsd_jax.estimators.exact import exact_gradient
    from pgsd_jax.rollout import replay_cost, rollout

    problem = car_problem
    theta = problem.theta0
    x0 = problem.task.init(problem.params, jax.random.PRNGKey(1))
    zero = jnp.zeros((), jnp.int32)
    steps = 6 * problem.H
    _, _, jac = jax.jit(rollout, static_argnums=(6, 7, 8))(
        problem, theta, x0, zero, jnp.zeros(2), jax.random.PRNGKey(2), steps, 0.0, True
    )
    for name, a in zip(jac._fields, jac, strict=True):
        finite = np.isfinite(np.asarray(a)).reshape(a.shape[0], -1).all(axis=1)
        assert finite.all(), (name, np.flatnonzero(~finite)[:5])
    trace, _ = jax.jit(rollout, static_argnums=6)(
        problem, theta, x0, zero, jnp.zeros(2), jax.random.PRNGKey(2), problem.H
    )
    g = jax.jit(exact_gradient, static_argnums=3)(problem, theta, trace, "per_step")
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 0
    d = jnp.asarray(np.random.default_rng(3).normal(size=theta.shape)) * problem.mask
    d = d / jnp.linalg.norm(d)
    J = jax.jit(replay_cost)
    h = 1e-2
    fd = (J(problem, theta + h * d, trace) - J(problem, theta - h * d, trace)) / (2 * h)
    ad = problem.H * jnp.sum(g * d)
    np.testing.assert_allclose(ad, fd, rtol=0.05)


@pytest.mark.slow
def test_a_short_pgsd_run_beats_pd_keeps_masked_parameters_zero_and_draws_the_figures(
    tmp_path,
):
    from pgsd_jax import cli, files

    out = tmp_path / "car"
    path = config.repo_root() / "configs" / "car.toml"
    args = ["run", str(path), "--seeds", "3", "--steps", "1000", "--methods", "pgsd"]
    assert cli.main([*args, "--out", str(out), "--quiet"]) == 0
    results = files.load_npz(out / "results.npz")
    assert not results["pgsd_diverged"].any()
    pd = results["pd_eval_cost"].mean()
    cost = results["pgsd_cost"]
    assert cost[:, -250:].mean() < 0.5 * pd, (cost[:, -250:].mean(), pd)
    mask = car.mask_matrix()
    hist = results["pgsd_theta_hist"]  # (seeds, updates, 13, 2)
    assert np.all(hist[..., mask == 0] == 0.0), "masked parameters moved"
    assert np.abs(hist[:, -1] - hist[:, 0])[..., mask == 1].max() > 1e-3, "free ones did not"
    assert results["pgsd_xy"].shape == (3, 1000, 2)
    for png in ("fig7.png", "fig8.png", "fig9.png"):
        assert (out / png).stat().st_size > 10_000

    # The same seeds learning on native MuJoCo C through the trace API (no model: states,
    # controls and features only) give the same curves, step by step and within the CIs.
    from pgsd_jax import experiment, stats
    from pgsd_jax.native import run_native_seeds

    cfg = config.load(path, ("seeds=3", "steps=1000"))
    problem = experiment.build_problem(cfg)
    _, optimizer = cfg.method["pgsd"].make()
    native = run_native_seeds(
        problem, "car", experiment.seed_keys(cfg), 1000 // problem.H, optimizer, cfg.env
    )
    assert not native["diverged"].any()
    c_mjx = np.asarray(cost, np.float64)

    def same_curves(c_other, theta_other):
        # float32 MJX against float64 C on contacts: per step to a few percent at worst.
        assert np.median(np.abs(c_other - c_mjx) / c_mjx) < 1e-3
        np.testing.assert_allclose(theta_other, results["pgsd_theta"], atol=1e-3)
        assert np.all(stats.inside_ci(c_other, c_mjx, 100))
        assert np.all(stats.inside_ci(c_mjx, c_other, 100))

    same_curves(native["cost"], native["theta"])

    # And `pgsd run` with the learner's step on native MuJoCo C (env.backend = "native": one
    # batched C call per control step inside the jitted learner) gives the same curves again.
    fused_out = tmp_path / "car_native"
    fused_args = [*args, "--set", "env.backend=native", "--out", str(fused_out), "--quiet"]
    assert cli.main(fused_args) == 0
    fused = files.load_npz(fused_out / "results.npz")
    assert not fused["pgsd_diverged"].any()
    same_curves(np.asarray(fused["pgsd_cost"], np.float64), fused["pgsd_theta"])
