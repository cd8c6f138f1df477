"""The quadruped jump: the outcome labels, pitch growing with the shift, the paper's sign update
as PGSD with H = 1 and the l1 cost, bad input, and the climb counting of the summary."""

from __future__ import annotations

import copy

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import pgsd_jax.envs.quadruped as quadruped
from pgsd_jax import estimators
from pgsd_jax.core import costs
from pgsd_jax.core.rollout import Trace
from pgsd_jax.envs.quadruped import jump, report
from pgsd_jax.experiments import config

START = (0.12, 0.1)  # torso centre 12 cm ahead of the hind foot, 0.1 m/s forward
U_GRID = np.linspace(0.0, 0.11, 12)


@pytest.fixture(scope="module")
def problem():
    return quadruped.build(quadruped.Config())


@pytest.fixture(scope="module")
def sweep(problem):
    """Jumps from START for every u of U_GRID (one compile of the MJX jump), with their
    trajectories: (outcome, peak, foot, bumpers, qpos (12, T, 7))."""
    sim = jax.jit(jax.vmap(lambda s, u: quadruped.simulate(problem.params, s, u, True), (None, 0)))
    out = sim(jnp.asarray(START), jnp.asarray(U_GRID, jnp.float32))
    return jax.tree.map(np.asarray, out)


def _native_label(model, qpos, pitch_max, flip):
    """The outcome from native MuJoCo's own collision detection, not from the code under test:
    the model's foot and torso spheres get a contact margin of CONTACT_TOL, so mj_forward lists
    a contact for a sphere within that distance of a surface. Success: a contact of the front
    foot with the step's top face (normal vertical), no deeper than CONTACT_TOL, and none of the
    nose or rear sphere with the step. Also returns (foot, nose) centres (x, z)."""
    import mujoco

    model = copy.deepcopy(model)
    for name in ("front_foot", "nose", "rear"):
        model.geom_margin[model.geom(name).id] = jump.CONTACT_TOL
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    step = model.geom("step").id
    foot_id, torso = model.geom("front_foot").id, {model.geom(n).id for n in ("nose", "rear")}
    foot_on = torso_on = False
    for c in data.contact[: data.ncon]:
        pair = {int(c.geom1), int(c.geom2)}
        if step not in pair:
            continue
        if foot_id in pair and abs(c.frame[2]) > 0.9 and c.dist >= -jump.CONTACT_TOL:
            foot_on = True
        torso_on |= bool(pair & torso)
    foot = data.geom_xpos[foot_id][[0, 2]].copy()
    nose = data.geom_xpos[model.geom("nose").id][[0, 2]].copy()
    if pitch_max > flip:
        return jump.FLIPPED, foot, nose
    return (jump.SUCCESS if foot_on and not torso_on else jump.NOT_CLEARED), foot, nose


@pytest.mark.slow
def test_the_outcomes_follow_from_native_contacts_and_the_pitch_of_each_trajectory(sweep):
    """Each jump's label from its own trajectory, without the code under test: the pitch read
    off the recorded qpos, the contacts found by native MuJoCo's collision detection at the
    state the last step starts from (where MJX's last step reads the geometry)."""
    outcome, peak, foot, bumpers, qpos = sweep
    cfg = quadruped.Config()
    model = quadruped.load_native(cfg)
    start_pitch = 0.0  # the stance is level
    for i, u in enumerate(U_GRID):
        pitch_max = max(start_pitch, qpos[i, :, jump.Q_PITCH].max())
        np.testing.assert_allclose(peak[i], pitch_max, rtol=0, atol=1e-6, err_msg=u)
        expected, foot_i, nose_i = _native_label(model, qpos[i, -2], pitch_max, cfg.flip_pitch)
        np.testing.assert_allclose(foot[i], foot_i, atol=1e-5, err_msg=u)
        np.testing.assert_allclose(bumpers[i, 0], nose_i, atol=1e-5, err_msg=u)
        assert int(outcome[i]) == expected, (u, int(outcome[i]), expected, foot_i, nose_i)
    assert {int(o) for o in outcome} == {jump.SUCCESS, jump.NOT_CLEARED, jump.FLIPPED}


@pytest.mark.slow
def test_a_success_ends_with_the_front_foot_standing_on_the_tread(sweep):
    """The documented success: the front foot ends on the tread, its centre one radius above
    the tread surface (within the solver's resting penetration), the nose clear of it."""
    outcome, foot, bumpers = sweep[0], sweep[2], sweep[3]
    cfg = quadruped.Config()
    tread = cfg.step_height
    ok = np.flatnonzero(outcome == jump.SUCCESS)
    assert ok.size
    for i in ok:
        assert abs(foot[i, 1] - (tread + jump.FOOT_R)) < 0.003, (U_GRID[i], foot[i])
        assert bumpers[i, 0, 1] - jump.BUMPER_R > tread + 0.01, (U_GRID[i], bumpers[i])


def _pose(pitch, body=None, nose=None, foot=None, hind_foot=(0.0, jump.FOOT_R)):
    """qpos (7,) with the torso at ``body`` (or its nose sphere's centre at ``nose``) pitched by
    ``pitch``, the front foot's centre at ``foot`` and the hind foot's at ``hind_foot`` (x, z),
    placed by the legs' inverse kinematics."""
    d = np.array([np.cos(pitch), np.sin(pitch)])
    body = np.asarray(body, float) if body is not None else np.asarray(nose) - 0.15 * d
    legs = []
    for hip_x, target, sign in ((-jump.HIP_X, hind_foot, -1.0), (jump.HIP_X, foot, 1.0)):
        hip = body + hip_x * d
        rel = np.asarray(jump.rot(-pitch, jnp.asarray(np.asarray(target) - hip)))
        legs.extend(float(a) for a in jump.leg_ik(jnp.asarray(rel), sign))
    return np.array([body[0], body[1], pitch, *legs])


def test_classify_against_native_contacts_on_hand_built_end_states():
    """End states built by hand (inverse kinematics of the legs), each labelled by native
    MuJoCo's collision detection (_native_label) and by classify from the same geometry; they
    must agree and give the expected outcome. Among them the state the old rule passed: the
    front foot hovering 6.5 cm above the tread and the nose resting on it."""
    cfg = quadruped.Config()
    model = quadruped.load_native(cfg)
    riser, tread, r = jump.STANCE + cfg.step_gap, cfg.step_height, jump.FOOT_R
    rest = tread + r - 0.0005  # resting: half a millimetre of penetration
    cases = {
        "foot on the tread": (_pose(0.45, body=(0.25, 0.2), foot=(0.38, rest)), jump.SUCCESS),
        "foot on the tread, small pitch": (
            _pose(0.1, body=(0.27, 0.19), foot=(0.36, rest), hind_foot=(0.16, r)),
            jump.SUCCESS,
        ),
        "foot hovering, nose resting": (
            _pose(-0.12, nose=(0.35, tread + jump.BUMPER_R - 0.0005), foot=(0.47, rest + 0.065)),
            jump.NOT_CLEARED,
        ),
        "foot and nose on the tread": (
            _pose(-0.05, nose=(0.33, tread + jump.BUMPER_R - 0.0005), foot=(0.43, rest)),
            jump.NOT_CLEARED,
        ),
        "foot 1 cm above the tread": (
            _pose(0.45, body=(0.25, 0.2), foot=(0.38, rest + 0.01)),
            jump.NOT_CLEARED,
        ),
        "foot on the floor before the riser": (
            _pose(-0.2, body=(0.12, 0.13), foot=(0.25, r - 0.0005)),
            jump.NOT_CLEARED,
        ),
        "foot against the riser": (
            _pose(0.2, body=(0.17, 0.16), foot=(riser - r + 0.0005, 0.06)),
            jump.NOT_CLEARED,
        ),
    }
    geoms = [model.geom(n).id for n in ("front_foot", "nose", "rear")]
    import mujoco

    data = mujoco.MjData(model)
    for name, (q, expected) in cases.items():
        label, foot, _ = _native_label(model, q, 0.3, cfg.flip_pitch)
        assert label == expected, name
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        foot_g, nose_g, rear_g = (data.geom_xpos[g][[0, 2]] for g in geoms)
        np.testing.assert_allclose(foot_g, foot, atol=1e-9)
        got = jump.classify(0.3, foot_g, np.stack([nose_g, rear_g]), riser, tread, cfg.flip_pitch)
        assert int(got) == expected, name
        # Any pitch beyond the threshold is a flip, wherever the foot ends.
        assert int(jump.classify(1.5, foot_g, np.stack([nose_g, rear_g]), riser, tread, 1.2)) == 2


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


@pytest.mark.slow  # a native jump in float64
def test_the_native_backend_jumps_as_mj_step_does_and_is_read_like_mjx():
    """simulate_native is one native rollout of the scripted jump: its peak pitch is the
    highest pitch of an mj_step loop with the same targets, its feet those of the kinematics
    before the last step (where MJX's last step reads them), and its outcome follows; the
    start's features are the robot's centre of mass and its velocity (float64 central
    differences of MuJoCo C's centre of mass along the stance's velocity: every joint is a
    hinge or a slide, so qpos moves along qvel)."""
    import mujoco

    from pgsd_jax.interop.native import native_rollout

    cfg = quadruped.Config(backend="native")
    with jax.enable_x64(True):
        params = quadruped.make_params(cfg)
        mj_model = quadruped.load_native(cfg)
        run, read = native_rollout(mj_model, record=True), quadruped.native_readout(mj_model)
        start, u = jnp.asarray(START), jnp.asarray(0.05)

        # The jump and the stance and targets the hand loop below starts from, in one program:
        # separately compiled, XLA rounds the stance and targets differently in the last bits,
        # which this contact-rich jump grows to 1e-3 in qpos (measured).
        @jax.jit
        def jump_and_inputs(params, start, u):
            result = quadruped.simulate_native(params, start, u, run, read, record=True)
            feat = quadruped.start_features_native(params, start, read)
            qpos, qvel = jump.stance(start[0], start[1], cfg.height)
            return result, feat, qpos, qvel, jump.targets(params.script, start[0], u, params.times)

        result, feat, *inputs = jump_and_inputs(params, start, u)
        qpos, qvel, ctrl = (np.asarray(a) for a in inputs)
    assert mj_model.nq == mj_model.nv and set(mj_model.jnt_type) <= {2, 3}  # slides, hinges
    data = mujoco.MjData(mj_model)

    def com_x(q):
        data.qpos[:] = q
        mujoco.mj_kinematics(mj_model, data)
        mujoco.mj_comPos(mj_model, data)
        return data.subtree_com[1, 0]  # body 1: the whole robot

    h = 1e-6
    dcom = (com_x(qpos + h * qvel) - com_x(qpos - h * qvel)) / (2 * h)
    np.testing.assert_allclose(feat, [com_x(qpos), dcom], rtol=0, atol=1e-8)
    assert 0.05 < feat[0] < 0.2 and feat[1] > 0.05  # ahead of the hind foot, moving forward
    data = mujoco.MjData(mj_model)
    data.qpos[:], data.qvel[:] = qpos, qvel
    pitch = [qpos[jump.Q_PITCH]]
    for c in ctrl[:-1]:
        data.ctrl[:] = c
        mujoco.mj_step(mj_model, data)
        pitch.append(data.qpos[jump.Q_PITCH])
    before_last = data.qpos.copy()  # the state the last step starts from
    data.ctrl[:] = ctrl[-1]
    mujoco.mj_step(mj_model, data)
    pitch.append(data.qpos[jump.Q_PITCH])
    np.testing.assert_allclose(result.qpos[-1], data.qpos, atol=1e-9)
    np.testing.assert_allclose(result.peak, max(pitch), atol=1e-9)
    expected, foot, nose = _native_label(mj_model, before_last, max(pitch), cfg.flip_pitch)
    np.testing.assert_allclose(result.foot, foot, atol=1e-9)
    np.testing.assert_allclose(result.bumpers[0], nose, atol=1e-9)
    assert int(result.outcome) == expected
    assert quadruped.build(cfg).task is quadruped.native_task(cfg)  # backend picks the task
