"""The RC car: its track, its deviation state, its costs, bad input, and (slow) MJX learning."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pgsd_jax.envs.car as car
from pgsd_jax.core import costs
from pgsd_jax.envs.car import track as track_lib
from pgsd_jax.experiments import config, experiment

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

        @jax.jit  # one compile for the 96 evaluations below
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
    with pytest.raises(
        ValueError,
        match=r"env\.points: expected a list of \[x, y\] pairs, got \(0, 0, 0\) at index 0",
    ):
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


@pytest.fixture(scope="module")
def car_pass(car_problem):
    """6 windows (150 control steps) of the PD controller driving the MJX car with the config's
    control noise, in forward mode (the per-step Jacobians alongside): one compile of the car
    for the two tests below. Returns (run(theta) -> (trace, x_end, jac), x0, run(theta0))."""
    from pgsd_jax.core.rollout import rollout

    problem = car_problem
    x0 = problem.task.init(problem.params, jax.random.PRNGKey(1))
    rest = (jnp.zeros((), jnp.int32), jnp.zeros(2), jax.random.PRNGKey(2), 6 * problem.H, 0.0)
    roll = jax.jit(rollout, static_argnums=(6, 7, 8))

    def run(theta):
        return roll(problem, theta, x0, *rest, True)

    return run, x0, run(problem.theta0)


@pytest.mark.slow
def test_mjx_car_steps_like_native_mujoco(car_pass):
    """Same MJCF (the default pyramidal cone): native MuJoCo given MJX's executed controls
    (policy plus noise) ends where MJX did after 150 control steps of driving on contacts (both
    with the config's solver settings and substeps): 5e-7 m and 2e-6 m/s apart, measured (the
    bounds leave a factor of 40-50; an open-loop drive measured 4e-6 m after 50 steps, 2e-5 m
    after 200, for either cone)."""
    import mujoco

    _, x0, (trace, x_end, _) = car_pass
    native = car.native_model(CFG)
    data = mujoco.MjData(native)
    data.qpos[:], data.qvel[:] = np.asarray(x0[0]), np.asarray(x0[1])
    for u in np.asarray(trace.u + trace.w, np.float64):
        data.ctrl[:] = [u[0], u[1], u[1]]
        for _ in range(CFG.substeps):
            mujoco.mj_step(native, data)
    assert np.linalg.norm(data.qpos[:2] - np.asarray(x0[0][:2])) > 1.0, "it drove"
    np.testing.assert_allclose(np.asarray(x_end[0][:3]), data.qpos[:3], atol=2e-5)
    np.testing.assert_allclose(np.asarray(x_end[1][:2]), data.qvel[:2], atol=1e-4)


@pytest.mark.slow
def test_the_exact_gradient_through_the_contacts_is_finite_and_the_cost_derivative(
    car_problem, car_pass
):
    """Forward mode through MJX's contact solver: the per-step Jacobians are finite at every
    step of 6 windows of driving (with the elliptic cone they were NaN from about step 50 at
    11-14% of steps), and the exact gradient the learner builds from them (per_step mode: the
    adjoint recursion over the pass's own Jacobians) has the directional derivatives of float64
    central differences of the first window's cost (same start, same noise) on MuJoCo C."""
    from pgsd_jax.core.costs import window_grads
    from pgsd_jax.core.rollout import StepJacobians, replay_cost
    from pgsd_jax.estimators.exact import adjoint_control_gradients
    from pgsd_jax.estimators.pgsd import policy_gradient

    problem = car_problem
    theta, H = problem.theta0, problem.H
    _, _, (trace, _, jac) = car_pass
    for name, a in zip(jac._fields, jac, strict=True):
        finite = np.isfinite(np.asarray(a)).reshape(a.shape[0], -1).all(axis=1)
        assert finite.all(), (name, np.flatnonzero(~finite)[:5])

    def first(trace):  # the first window of a pass (it depends on its start and noise only)
        return trace._replace(
            s=trace.s[: H + 1], ref=trace.ref[: H + 1], phi=trace.phi[:H], u=trace.u[:H],
            w=trace.w[:H], eps=trace.eps[:H], t=trace.t[: H + 1],
        )  # fmt: skip

    window = first(trace)
    jac1 = StepJacobians(A=jac.A[:H], B=jac.B[:H], O=jac.O[: H + 1], K=jac.K[:H])
    g_s, g_u = window_grads(
        problem.cost, problem.cost_params, window.s, window.ref, window.u, window.u_prev, window.t
    )
    g = policy_gradient(window.phi, adjoint_control_gradients(jac1, g_s, g_u))
    assert np.all(np.isfinite(g)) and np.abs(g).max() > 0

    # The first window's cost re-executed from the same start with the same noise (replay) on
    # native MuJoCo C in float64: central differences independent of MJX, in the precision
    # MJX's float64 car could not give here (its rollout alone took 625 s to compile).
    # Measured along three random directions: the float32 MJX gradient within 2e-7 of the
    # differences (relative), the differences at h = 1e-5 and 1e-6 within 1e-9 of each other.
    import dataclasses

    with jax.enable_x64(True):
        native = car.build(dataclasses.replace(CFG, backend="native"))
        f64 = lambda a: a.astype(jnp.float64) if jnp.issubdtype(a.dtype, jnp.floating) else a  # noqa: E731
        window64, theta64 = jax.tree.map(f64, window), jnp.asarray(theta, jnp.float64)
        J = jax.jit(lambda theta: replay_cost(native, theta, window64))
        rng = np.random.default_rng(3)
        for _ in range(3):
            d = jnp.asarray(rng.normal(size=theta.shape)) * problem.mask
            d = d / jnp.linalg.norm(d)
            fd = [float(J(theta64 + h * d) - J(theta64 - h * d)) / (2 * h) for h in (1e-5, 1e-6)]
            np.testing.assert_allclose(fd[0], fd[1], rtol=1e-6)
            np.testing.assert_allclose(H * float(jnp.sum(g * d)), fd[1], rtol=1e-4)


@pytest.mark.slow
def test_native_finite_difference_jacobians_agree_with_mjx_forward_mode(car_pass):
    """The same 150 control steps of driving (start, noise, PD controller) on native MuJoCo C
    with its Jacobians by finite differences (env.backend = "native", the exact gradient's
    source there) against MJX's forward-mode Jacobians, step by step: relative difference of
    A = d x'/d x (closed loop) and B = d x'/d u, measured median 7e-5 and 4e-6, largest 1.1e-3
    and 4e-5 over the 150 steps (the paths stay within 5e-6). The bounds leave a factor of 9 or
    more; eps = 1e-6 instead of the default 1e-7 gave 3e-2 at two steps (a contact switching
    inside the difference)."""
    import dataclasses

    from pgsd_jax.core.rollout import rollout

    _, x0, (trace, _, jac) = car_pass
    native = car.build(dataclasses.replace(CFG, backend="native"))
    rest = (jnp.zeros((), jnp.int32), jnp.zeros(2), jax.random.PRNGKey(2), trace.u.shape[0], 0.0)
    trace_n, _, jac_n = jax.jit(rollout, static_argnums=(6, 7, 8))(
        native, native.theta0, x0, *rest, True
    )
    assert np.abs(np.asarray(trace_n.s) - np.asarray(trace.s)).max() < 1e-4
    for name, bound_median, bound_max in (("A", 1e-3, 1e-2), ("B", 1e-4, 4e-4)):
        a = np.asarray(getattr(jac, name), np.float64)
        b = np.asarray(getattr(jac_n, name), np.float64)
        rel = np.linalg.norm(a - b, axis=(1, 2)) / np.linalg.norm(a, axis=(1, 2))
        assert np.median(rel) < bound_median and rel.max() < bound_max, (name, rel.max())


@pytest.mark.slow
def test_a_short_pgsd_run_beats_pd_keeps_masked_parameters_zero_and_draws_the_figures(
    tmp_path,
):
    """PGSD on the car three ways on native MuJoCo C, the same seeds and noise: the jitted
    learner (one batched C call per control step, env.backend = "native") and the trace API
    over the first 8 updates, and `pgsd run` for 1000 steps, which beats the PD controller and
    draws the figures. (MJX's car is checked against MuJoCo C step by step above, and its
    Jacobians; the learner is task-independent code, run on MJX by the arm's tests; whole MJX
    and native runs are compared by `pgsd native-vs-mjx configs/car.toml`.)"""
    from pgsd_jax import cli, files, stats
    from pgsd_jax.experiments.tasks import native_model
    from pgsd_jax.interop.native import run_native_seeds

    path = config.repo_root() / "configs" / "car.toml"
    n_updates = 8
    overrides = ("seeds=3", f"steps={n_updates * 25}", 'methods=["pgsd"]', "env.backend=native")
    cfg = config.load(path, overrides)
    problem = experiment.build_problem(cfg)
    assert problem.H == 25
    keys = experiment.seed_keys(cfg)
    fused, _ = experiment.learn(problem, cfg.method["pgsd"], keys, cfg.steps)
    assert not fused.diverged.any()
    mask = car.mask_matrix()
    assert np.all(fused.theta_hist[..., mask == 0] == 0.0), "masked parameters moved"
    c_ref, theta_ref = np.asarray(fused.cost, np.float64), fused.theta
    moved = np.abs(theta_ref - np.asarray(problem.theta0)).max()
    assert moved > 0.01  # 0.035 measured: matching parameters is not trivial

    def same_curves(c_other, theta_other):
        # The same float64 C physics on both sides, the learners' float32 arithmetic in
        # different orders: per step over these 200 steps (3 seeds), measured relative to the
        # jitted learner: median 1.1e-6 (trace API) and 2.6e-7 (`pgsd run`), 99th percentile
        # 1.1e-5 and 7.2e-6, largest 1.8e-5 and 1.4e-5; theta to 6e-8. The bounds leave a
        # factor of 15 or more; a median-only bound would let half the steps disagree.
        rel = np.abs(c_other - c_ref) / c_ref
        assert np.median(rel) < 2e-5 and np.quantile(rel, 0.99) < 2e-4, np.quantile(
            rel, [0.5, 0.99, 1.0]
        )
        np.testing.assert_allclose(theta_other, theta_ref, atol=1e-6)
        assert np.all(stats.inside_ci(c_other, c_ref, 50))
        assert np.all(stats.inside_ci(c_ref, c_other, 50))

    # Native MuJoCo C through the trace API (no model: states, controls and features only).
    _, optimizer = cfg.method["pgsd"].make()
    native = run_native_seeds(problem, native_model("car", cfg.env), keys, n_updates, optimizer)
    assert not native["diverged"].any()
    same_curves(native["cost"], native["theta"])

    # `pgsd run` on native MuJoCo C, 1000 steps: its first 8 updates are the learner's above.
    out = tmp_path / "car_native"
    args = ["run", str(path), "--seeds", "3", "--steps", "1000", "--methods", "pgsd"]
    assert cli.main([*args, "--set", "env.backend=native", "--out", str(out), "--quiet"]) == 0
    results = files.load_npz(out / "results.npz")
    assert not results["pgsd_diverged"].any()
    hist = results["pgsd_theta_hist"]  # (seeds, updates, 13, 2)
    same_curves(
        np.asarray(results["pgsd_cost"][:, : cfg.steps], np.float64), hist[:, n_updates - 1]
    )
    # The learned controller against the initial PD one on the same lap with the same noise
    # (the evaluation pass): 0.17-0.18 of its cost per seed after these 1000 steps, measured.
    pd, learned = results["pd_eval_cost"], results["pgsd_eval_cost"]
    assert np.all(learned < 0.4 * pd), (learned, pd)
    assert np.all(hist[..., mask == 0] == 0.0), "masked parameters moved"
    assert np.abs(hist[:, -1] - hist[:, 0])[..., mask == 1].max() > 1e-3, "free ones did not"
    assert results["pgsd_xy"].shape == (3, 1000, 2)
    for png in ("fig7.png", "fig8.png", "fig9.png"):
        assert (out / png).stat().st_size > 10_000
