"""The quadruped jump: the outcome labels, pitch growing with the shift, the paper's sign update
as PGSD with H = 1 and the l1 cost, bad input, and the climb counting of the summary."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import envs.quadruped as quadruped
from envs.quadruped import jump, report
from pgsd_jax import estimators
from pgsd_jax.core import costs
from pgsd_jax.core.rollout import Trace
from pgsd_jax.experiments import config

START = (0.12, 0.1)  # torso centre 12 cm ahead of the hind foot, 0.1 m/s forward
U_GRID = np.linspace(0.0, 0.11, 12)


@pytest.fixture(scope="module")
def problem():
    return quadruped.build(quadruped.Config())


@pytest.fixture(scope="module")
def sweep(problem):
    """Jumps from START for every u of U_GRID (one compile of the MJX jump), with their
    trajectories: (outcome, peak, foot, nose, qpos (12, T, 7))."""
    sim = jax.jit(jax.vmap(lambda s, u: quadruped.simulate(problem.params, s, u, True), (None, 0)))
    out = sim(jnp.asarray(START), jnp.asarray(U_GRID, jnp.float32))
    return jax.tree.map(np.asarray, out)


def _geometry(model, qpos):
    """(front foot centre, nose centre) in the x-z plane from native MuJoCo's own kinematics of
    the MJCF (mj_kinematics), and the step's riser x and tread height from the model."""
    import mujoco

    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    foot = data.geom_xpos[model.geom("front_foot").id][[0, 2]].copy()
    nose = data.geom_xpos[model.geom("nose").id][[0, 2]].copy()
    g = model.geom("step").id
    riser = model.geom_pos[g][0] - model.geom_size[g][0]
    tread = model.geom_pos[g][2] + model.geom_size[g][2]
    return foot, nose, riser, tread


def _outcome_by_hand(pitch_max, foot, nose, riser, tread, flip):
    """The documented rule: flipped when the pitch ever exceeded the threshold; else success
    when the front foot ends on the tread (past the riser, its bottom at tread height or
    above, within half a radius) and the torso's front is above the tread; else not cleared."""
    if pitch_max > flip:
        return jump.FLIPPED
    on_tread = foot[0] > riser and foot[1] > tread + 0.5 * jump.FOOT_R and nose[1] > tread
    return jump.SUCCESS if on_tread else jump.NOT_CLEARED


@pytest.mark.slow
def test_the_outcomes_follow_from_the_geometry_and_pitch_of_each_trajectory(sweep):
    """Each jump's label from its own trajectory, without the code under test: the pitch read
    off the recorded qpos, the front foot and nose placed by native MuJoCo's kinematics at the
    state the last step starts from (where MJX's last step reads them)."""
    outcome, peak, foot, nose, qpos = sweep
    cfg = quadruped.Config()
    model = quadruped.load_native(cfg)
    start_pitch = 0.0  # the stance is level
    for i, u in enumerate(U_GRID):
        pitch_max = max(start_pitch, qpos[i, :, jump.Q_PITCH].max())
        np.testing.assert_allclose(peak[i], pitch_max, rtol=0, atol=1e-6, err_msg=u)
        foot_i, nose_i, riser, tread = _geometry(model, qpos[i, -2])
        np.testing.assert_allclose(foot[i], foot_i, atol=1e-5, err_msg=u)
        np.testing.assert_allclose(nose[i], nose_i, atol=1e-5, err_msg=u)
        expected = _outcome_by_hand(pitch_max, foot_i, nose_i, riser, tread, cfg.flip_pitch)
        assert int(outcome[i]) == expected, (u, int(outcome[i]), expected, foot_i, nose_i)


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="classify() counts any front-foot height above the tread as 'on the tread': both "
    "successes from START (u = 7 and 8 cm) end with the foot 6.5-6.9 cm above the tread and "
    "the nose sphere resting on it (z = tread + its 2 cm radius), i.e. the torso's front landed "
    "on the step, not the foot",
)
def test_a_success_ends_with_the_front_foot_standing_on_the_tread(sweep):
    """The documented success: the front foot ends on the tread (envs/quadruped/jump.py: 'the
    front foot stands on the tread'), i.e. its centre one radius above the tread surface."""
    outcome, qpos = sweep[0], sweep[4]
    model = quadruped.load_native(quadruped.Config())
    ok = np.flatnonzero(outcome == jump.SUCCESS)
    assert ok.size
    for i in ok:
        foot, _, _, tread = _geometry(model, qpos[i, -2])
        assert abs(foot[1] - (tread + jump.FOOT_R)) < 0.005, (U_GRID[i], foot, tread)


@pytest.mark.slow
def test_too_little_shift_does_not_clear_too_much_flips_and_between_succeeds(sweep):
    outcome, peak = sweep[:2]
    assert outcome[0] == jump.NOT_CLEARED and outcome[1] == jump.NOT_CLEARED  # u = 0, 1 cm
    assert np.any(outcome == jump.SUCCESS)
    assert outcome[-1] == jump.FLIPPED and outcome[-2] == jump.FLIPPED  # u = 10, 11 cm
    ok = np.flatnonzero(outcome == jump.SUCCESS)
    assert np.all(outcome[: ok[0]] == jump.NOT_CLEARED)
    assert np.all(outcome[ok[-1] + 1 :] == jump.FLIPPED)
    # The physics behind the labels: every jump that did not clear pitched less than every
    # success (too little pitch to lift the front legs onto the step).
    assert peak[outcome == jump.NOT_CLEARED].max() < peak[ok].min()


@pytest.mark.slow
def test_peak_pitch_grows_with_the_shift_until_the_robot_flips(sweep):
    outcome, peak = sweep[:2]
    first_flip = int(np.flatnonzero(outcome == jump.FLIPPED)[0])
    assert first_flip >= 4
    assert np.all(np.diff(peak[: first_flip + 1]) > 0), peak


def test_classify_on_constructed_end_states():
    riser, tread, flip = 0.28, 0.12, 1.2
    on_step, nose_up = jnp.array([0.35, 0.135]), jnp.array([0.3, 0.25])
    assert jump.classify(0.7, on_step, nose_up, riser, tread, flip) == jump.SUCCESS
    # The foot planted on the floor before the riser, or against the riser: did not clear.
    floor, riser_face = jnp.array([0.26, 0.012]), jnp.array([0.27, 0.06])
    assert jump.classify(0.2, floor, nose_up, riser, tread, flip) == jump.NOT_CLEARED
    assert jump.classify(0.5, riser_face, nose_up, riser, tread, flip) == jump.NOT_CLEARED
    # The foot on the tread but the torso's front below it (fell forward onto the step).
    assert jump.classify(0.1, on_step, jnp.array([0.3, 0.1]), riser, tread, flip) == 1
    # Any pitch beyond the threshold is a flip, wherever the foot ends.
    assert jump.classify(1.5, on_step, nose_up, riser, tread, flip) == jump.FLIPPED


def test_stance_puts_the_feet_on_the_floor_with_feet_at_rest():
    q, dq = jump.stance(jnp.float32(0.1), jnp.float32(0.15), 0.16)
    body = q[:2]
    for hip_x, i, foot_x in ((-jump.HIP_X, 3, 0.0), (jump.HIP_X, 5, jump.STANCE)):
        foot = body + jnp.array([hip_x, 0.0]) + jump.leg_fk(q[i], q[i + 1])
        np.testing.assert_allclose(foot, [foot_x, jump.FOOT_R], atol=1e-6)
    # Velocity: torso at v0 forward, feet still (the joint rates cancel the torso's motion).
    assert float(dq[0]) == pytest.approx(0.15) and float(dq[1]) == 0.0
    eps = 1e-3
    q2, _ = jump.stance(jnp.float32(0.1 + 0.15 * eps), jnp.float32(0.0), 0.16)
    np.testing.assert_allclose((q2 - q) / eps, dq, atol=2e-3)


@pytest.mark.parametrize("outcome,sign", [(1, +1.0), (0, 0.0), (2, -1.0)])
def test_pgsd_with_H_1_and_the_l1_cost_is_the_papers_sign_update(problem, outcome, sign):
    """theta + alpha phi when it did not clear, theta on success, theta - alpha phi when it
    flipped (our u shifts backward, so the signs are the paper's flipped)."""
    params = problem.params
    e = quadruped.signed_error(params, jnp.int32(outcome), jnp.float32(0.37))
    feat = jnp.array([0.11, 0.05])
    s0 = jnp.array([0.0, 0.11, 0.05])
    phi = problem.task.features(params, s0, 0)
    trace = Trace(
        s=jnp.stack([s0, jnp.concatenate([e[None], feat])]),
        ref=jnp.zeros((2, 3)),
        phi=phi[None],
        u=jnp.array([[0.05]]),
        w=jnp.zeros((1, 1)),
        eps=jnp.zeros((1, 3, 1)),
        t=jnp.arange(2),
        u_prev=jnp.zeros(1),
        x0=None,
    )
    theta, alpha = jnp.array([[0.01], [-0.02], [0.04]]), 0.003
    g = estimators.make("pgsd").gradient(problem, theta, trace, None)
    opt = optax.sgd(alpha)
    updates, _ = opt.update(g, opt.init(theta), theta)
    new = optax.apply_updates(theta, updates)
    np.testing.assert_allclose(new, theta + sign * alpha * phi[:, None], rtol=1e-6, atol=1e-9)
    assert isinstance(problem.cost, costs.Cost) and problem.H == 1


def test_bad_input_gives_clear_errors():
    with pytest.raises(ValueError, match="env.step_height: expected a positive number"):
        quadruped.Config(step_height=0.0)
    with pytest.raises(ValueError, match="env.step_height"):
        quadruped.Config(step_height=-0.05)
    with pytest.raises(ValueError, match="env.feature_center: expected 2 numbers"):
        quadruped.Config(feature_center=(0.1, 0.0, 1.0))
    with pytest.raises(ValueError, match="env.feature_scale: expected 2 numbers"):
        quadruped.Config(feature_scale=(0.03,))
    with pytest.raises(ValueError, match="env.shift_range"):
        quadruped.Config(shift_range=(0.16, 0.08))
    raw = config.load_raw(config.repo_root() / "configs" / "quadruped.toml")
    raw["problem"]["theta0"] = [[0.0], [0.03]]  # 2 parameters for 3 features
    cfg = config.from_dict(raw)
    from pgsd_jax.experiments import experiment

    with pytest.raises(ValueError, match=r"theta0: expected shape \(3, 1\)"):
        experiment.build_problem(cfg)


def test_climbs_and_convergence_are_counted_as_documented():
    S, N, F = jump.SUCCESS, jump.NOT_CLEARED, jump.FLIPPED
    o = [N, S, S, F, S, S, S, N] + [S] * 30 + [S, S, N] * 10 + [S] * 30
    done, attempts = report.climbs(o)
    np.testing.assert_array_equal(done[:3], [6, 10, 13])  # trials 4-6 climb, then 8-10, 11-13
    assert attempts[:4] == [(0, False), (1, False), (4, True), (7, False)]
    r = report.seed_summary(o)
    assert r["first_climb"] == 2  # the failures of trials 0 and 3
    # Trials 0..19 hold 17 successes: converged at trial 19, after 3 failures (0, 3, 7).
    assert r["converged_trial"] == 19 and r["converged"] == 3
    # Attempts from trial 20: 6 climbs (20-37), 10 failed (38-67), then climbs: 10 of 20.
    assert r["climbs_after"] == 10 and r["jumps_after"] == 20
    never = report.seed_summary([N] * 50)
    assert np.isnan(never["first_climb"]) and np.isnan(never["converged"])


def test_the_legs_cannot_throw_the_body_off_the_ground():
    """All four legs driven straight at once (the strongest push there is), from three crouch
    heights: both feet stay within 5 mm of the floor (native MuJoCo, same MJCF)."""
    import mujoco

    cfg = quadruped.Config()
    model = quadruped.load_native(cfg)
    feet = [model.geom("hind_foot").id, model.geom("front_foot").id]
    for height in (0.12, 0.14, cfg.height):
        data = mujoco.MjData(model)
        data.qpos[:] = np.asarray(jump.stance(np.float32(0.12), np.float32(0.0), height)[0])
        lowest = []
        for _ in range(200):
            data.ctrl[:] = 0.0
            mujoco.mj_step(model, data)
            lowest.append(min(data.geom_xpos[f][2] for f in feet) - jump.FOOT_R)
        assert max(lowest) < 0.005, (height, max(lowest))
        assert data.qpos[1] > height + 0.01  # the legs did extend: the torso rose


@pytest.mark.slow  # MJX's kinematics in float64, op by op (12 s)
def test_the_native_backend_jumps_as_mj_step_does_and_is_read_like_mjx():
    """simulate_native is one native rollout of the scripted jump: its peak pitch is the
    highest pitch of an mj_step loop with the same targets, its feet those of the kinematics
    before the last step (where MJX's last step reads them), and its outcome follows."""
    import mujoco

    from pgsd_jax.interop.native import native_rollout

    cfg = quadruped.Config(backend="native")
    with jax.enable_x64(True):
        params = quadruped.make_params(cfg)
        mj_model = quadruped.load_native(cfg)
        run = native_rollout(mj_model, record=True)
        start, u = jnp.asarray(START), jnp.asarray(0.05)
        # Eagerly, like the stance and targets below: jitted, XLA rounds them differently in
        # the last bits, which this contact-rich jump grows to 1e-3 in qpos (measured).
        result = quadruped.simulate_native(params, start, u, run, record=True)
        qpos, qvel = (np.asarray(a) for a in jump.stance(start[0], start[1], cfg.height))
        ctrl = np.asarray(jump.targets(params.script, start[0], u, params.times))
    data = mujoco.MjData(mj_model)
    data.qpos[:], data.qvel[:] = qpos, qvel
    pitch = [qpos[jump.Q_PITCH]]
    for c in ctrl[:-1]:
        data.ctrl[:] = c
        mujoco.mj_step(mj_model, data)
        pitch.append(data.qpos[jump.Q_PITCH])
    mujoco.mj_kinematics(mj_model, data)  # the state the last step starts from
    foot = data.geom_xpos[mj_model.geom("front_foot").id][[0, 2]].copy()
    nose = data.geom_xpos[mj_model.geom("nose").id][[0, 2]].copy()
    data.ctrl[:] = ctrl[-1]
    mujoco.mj_step(mj_model, data)
    pitch.append(data.qpos[jump.Q_PITCH])
    np.testing.assert_allclose(result.qpos[-1], data.qpos, atol=1e-9)
    np.testing.assert_allclose(result.peak, max(pitch), atol=1e-9)
    np.testing.assert_allclose(result.foot, foot, atol=1e-9)
    np.testing.assert_allclose(result.nose, nose, atol=1e-9)
    g = mj_model.geom("step").id
    riser = mj_model.geom_pos[g][0] - mj_model.geom_size[g][0]
    tread = mj_model.geom_pos[g][2] + mj_model.geom_size[g][2]
    expected = _outcome_by_hand(max(pitch), foot, nose, riser, tread, cfg.flip_pitch)
    assert int(result.outcome) == expected
    assert quadruped.build(cfg).task is quadruped.native_task(cfg)  # backend picks the task
