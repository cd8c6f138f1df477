"""MuJoCo Playground's control suite as tasks (pgsd_jax.envs.playground): the config's checks,
the learner's step against Playground's own, its Jacobians against float64 central
differences of MuJoCo C, and the score against a hand loop over Playground's env."""

import functools
import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from pgsd_jax.envs import playground
from pgsd_jax.envs.mjcf.model import ctrl_range
from pgsd_jax.envs.playground import score as pg_score
from pgsd_jax.envs.playground import task as pg_task


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"id": "CartpoleSwingup"}, "env.id: expected one of"),
        ({"Q": (1.0, 2.0)}, "env.Q: expected 4 weights"),
        ({"Q": (1.0, -2.0, 0.0, 0.0)}, "env.Q: expected 4 weights >= 0"),
        ({"episode_length": -1}, "env.episode_length: expected an integer >= 0"),
        ({"score_every": 150}, "env.score_every: expected a multiple of env.H = 100"),
        ({"H": 0, "id": "PointMass", "score_every": 30}, "env.score_every: expected a multiple"),
        ({"noise_std": -0.1}, "env.noise_std: expected >= 0"),
        ({"R": -1.0}, "env.R: expected a weight >= 0"),  # not read as "the spec's"
        ({"R": "0.1"}, "env.R: expected a weight >= 0"),
        # ReacherEasy's Q weighs its residual's 4 terms, not its 6 states
        ({"id": "ReacherEasy", "Q": (1.0,) * 6}, r"env.Q: expected 4 weights >= 0 \(tip_x"),
    ],
)
def test_config_refuses_bad_fields(fields, message):
    with pytest.raises(ValueError, match=message):
        playground.Config(**fields)


def test_config_takes_the_spec_defaults():
    cfg = playground.Config(id="PointMass")
    spec = playground.SPECS["PointMass"]
    assert (cfg.H, cfg.Q, cfg.R) == (spec.H, spec.Q, spec.R)
    assert playground.Config(id="PointMass", R=0.5, H=10).R == 0.5


@pytest.mark.slow  # loads Playground's PointMass (no compile)
def test_a_replaced_spec_rebuilds_the_task(monkeypatch):
    spec = playground.SPECS["PointMass"]
    monkeypatch.setitem(playground.SPECS, "PointMass", spec)  # restored after the test
    before = pg_task.make_task("PointMass", 10, 1.0)
    two = spec._replace(state=spec.state[:2], Q=spec.Q[:2], S=tuple(spec.S[:2]))
    playground.add_spec("PointMass", two, replace=True)
    try:
        after = pg_task.make_task("PointMass", 10, 1.0)
        assert (before.n, after.n) == (4, 2)
    finally:
        playground.SPECS["PointMass"] = spec
        pg_task.make_task.cache_clear()


def test_add_spec_checks_its_shapes():
    spec = playground.SPECS["PointMass"]
    with pytest.raises(ValueError, match="has a spec"):
        playground.add_spec("PointMass", spec)
    with pytest.raises(
        ValueError, match=r"expected Q \(4,\) for the cost's terms .* and S \(4, m\)"
    ):
        playground.add_spec("Mine", spec._replace(S=((1.0, 0.0),)))
    with pytest.raises(ValueError, match="a residual with its terms' names, or neither"):
        playground.add_spec("Mine", spec._replace(terms=("d",) * 4))
    assert "Mine" not in playground.SPECS


@functools.cache
def _jitted_step(env_id: str):
    """``jax.jit(env.step)`` of Playground's ``env_id``, shared by the tests (one compile)."""
    return jax.jit(playground.load_env(env_id).step)


def _hand_chain(env_id, env, key, actions):
    """Playground's own env.reset / env.step, one jitted call per step: (qpos, qvel) each."""
    state = pg_task.jitted_reset(env_id)(key)
    step = _jitted_step(env_id)
    low, high = ctrl_range(env.mj_model)
    out = []
    for u in actions:
        state = step(state, jnp.clip(u, low, high))
        out.append(np.concatenate([state.data.qpos, state.data.qvel]))
    return np.array(out), state


@pytest.mark.slow
def test_the_learner_steps_as_playground_does():
    """The task's x chain from task.init equals Playground's own State chain (same key, same
    actions, some beyond ctrlrange), to float32 rounding (PointMass's steps are checked against
    MuJoCo C in the Jacobians' test)."""
    env_id = "CartpoleBalance"
    problem = playground.build(playground.Config(id=env_id))
    env, task = playground.load_env(env_id), problem.task
    key = jax.random.PRNGKey(3)
    actions = 1.5 * jax.random.normal(jax.random.PRNGKey(4), (60, task.m))
    want, _ = _hand_chain(env_id, env, key, actions)

    def chain(x, u):
        x = task.step(problem.params, x, u)
        return x, jnp.concatenate([x[0], x[1]])

    _, got = jax.jit(lambda k, us: jax.lax.scan(chain, task.init(problem.params, k), us))(
        key, actions
    )
    np.testing.assert_allclose(np.asarray(got), want, rtol=0, atol=1e-6)


def _c_jacobians(mj_model, x, u, eps=1e-6):
    """(x', F_x, F_u): one MuJoCo C step (qpos, qvel, qacc_warmstart) -> same, and its float64
    central differences with respect to x (n_x,) and u (m,); Playground's model and solver."""
    nq, nv = mj_model.nq, mj_model.nv
    data = mujoco.MjData(mj_model)

    def f(z, c):
        data.qpos[:], data.qvel[:], data.qacc_warmstart[:] = z[:nq], z[nq : nq + nv], z[nq + nv :]
        data.ctrl[:] = c
        mujoco.mj_step(mj_model, data)
        return np.concatenate([data.qpos, data.qvel, data.qacc_warmstart])

    def diff(g, v):
        cols = []
        for i in range(len(v)):
            d = np.zeros_like(v)
            d[i] = eps
            cols.append((g(v + d) - g(v - d)) / (2 * eps))
        return np.stack(cols, 1)

    return f(x, u), diff(lambda z: f(z, u), x), diff(lambda c: f(x, c), u)


@pytest.mark.slow
def test_jacobians_match_mujoco_c_central_differences():
    """Forward mode through the task's step (the solver-safe tangents) against float64 central
    differences of MuJoCo C along a PointMass trajectory that presses a wall (the joint limit
    active: the solver's own tangent) and crosses free space (the solver-off tangent); the
    step's value against MuJoCo C's."""
    env_id = "PointMass"
    problem = playground.build(playground.Config(id=env_id))
    env, task = playground.load_env(env_id), problem.task
    nq, nv = env.mj_model.nq, env.mj_model.nv

    def flat_step(z, u):
        x = (z[:nq], z[nq : nq + nv], z[nq + nv :])
        return jnp.concatenate(task.step(problem.params, x, u))

    def with_value(z, u):
        y = flat_step(z, u)
        return y, y

    jac = jax.jit(jax.jacfwd(with_value, argnums=(0, 1), has_aux=True))  # F_x, F_u and the step
    z0 = jax.jit(task.init)(problem.params, jax.random.PRNGKey(0))  # eager MJX: 1000s of calls
    z = np.asarray(jnp.concatenate(z0), float)
    u = np.array([0.9, -0.6])  # towards +x and -y, inside ctrlrange: the mass reaches a wall
    walls = 0
    for t in range(80):  # the path by MuJoCo C; every 8th state checked: free space, then walls
        c_next, cx, cu = _c_jacobians(env.mj_model, z, u)
        if t % 8 == 0:
            (fx, fu), y = jax.tree.map(np.asarray, jac(jnp.asarray(z), u))
            assert np.all(np.isfinite(fx)) and np.all(np.isfinite(fu))
            np.testing.assert_allclose(fx, cx, rtol=0, atol=2e-3 * (1 + np.abs(cx).max()))
            np.testing.assert_allclose(fu, cu, rtol=0, atol=2e-3 * (1 + np.abs(cu).max()))
            np.testing.assert_allclose(y[: nq + nv], c_next[: nq + nv], rtol=0, atol=1e-5)
            walls += bool(np.max(np.abs(z[:nq])) > 0.29 - 1e-3)
        z = c_next
    assert walls >= 2  # the check covered the solver's own tangents too


@pytest.mark.slow
def test_score_equals_a_hand_loop_over_playground():
    """score.returns (one jitted, vmapped scan) against Playground's env stepped by hand from
    the same reset key with the same clipped linear policy: the sum of its rewards."""
    env_id = "CartpoleBalance"
    problem = playground.build(playground.Config(id=env_id))
    theta = np.array([[0.5], [6.0], [1.0], [0.8]], np.float32)  # a stabilising gain
    keys = pg_score.episode_keys(0, 2)
    length = 300
    got = np.asarray(pg_score.returns(problem, env_id, jnp.asarray([theta, theta]), keys, length))
    state = pg_task.jitted_reset(env_id)(keys[1])
    step = _jitted_step(env_id)
    total = 0.0
    for _ in range(length):
        s = np.concatenate([state.data.qpos, state.data.qvel])
        state = step(state, jnp.clip(jnp.asarray(s @ theta), -1, 1))
        total += float(state.reward)
    assert total > 0.9 * length  # the gain balances: the check is not of a fallen pole
    np.testing.assert_allclose(got[1], total, rtol=1e-5)
    assert abs(got[0] - got[1]) > 1e-3  # the two keys are two episodes


def test_scores_take_a_network_policys_pytree(monkeypatch):
    """The per-seed glue around score.returns with a pytree theta (leaves (seeds, ...)), the
    episodes' returns replaced by a known function of each episode's theta and key: a seed's
    return is the mean over its episodes, a seed with a non-finite leaf is NaN and left out,
    theta_mean is each leaf's mean over the finite seeds; the learning curve's points read the
    history's updates."""

    def fake_returns(problem, env_id, thetas, keys, length):
        leaves = jax.tree.leaves(thetas)
        assert all(len(a) == len(keys) for a in leaves)  # one theta per episode
        per_episode = sum(np.asarray(a).reshape(len(keys), -1).sum(1) for a in leaves)
        return per_episode + np.asarray(keys)[:, 1] % 7  # the key: episodes differ

    monkeypatch.setattr(pg_score, "returns", fake_returns)
    monkeypatch.setattr(pg_score.load, "episode_length", lambda env_id: 10)
    rng = np.random.default_rng(0)
    theta = {"linear": rng.normal(size=(3, 4, 1)), "mlp": [{"w": rng.normal(size=(3, 4, 2))}]}
    theta["mlp"][0]["w"][1, 0, 0] = np.nan  # seed 1 diverged
    problem = types.SimpleNamespace(H=5)
    out = pg_score.score(problem, "Any", {"net": theta}, episodes=2)["net"]

    def by_hand(i):
        total = theta["linear"][i].sum() + theta["mlp"][0]["w"][i].sum()
        keys = np.asarray(pg_score.episode_keys(i, 2))
        return np.mean(total + keys[:, 1] % 7)

    assert out["seed_returns"][1] is None
    np.testing.assert_allclose([out["seed_returns"][i] for i in (0, 2)], [by_hand(0), by_hand(2)])
    np.testing.assert_allclose(out["return"], (by_hand(0) + by_hand(2)) / 2)
    np.testing.assert_allclose(out["theta_mean"]["linear"], theta["linear"][[0, 2]].mean(0))
    np.testing.assert_allclose(
        out["theta_mean"]["mlp"][0]["w"], theta["mlp"][0]["w"][[0, 2]].mean(0)
    )
    hist = jax.tree.map(lambda a: np.stack([a, 2 * a], 1), theta)  # (seeds, 2 updates, ...)
    curve = pg_score.score(problem, "Any", {"net": theta}, 2, {"net": hist}, every=5)["net"]
    assert curve["eval_steps"] == [5, 10]
    np.testing.assert_allclose(
        np.asarray(curve["eval_returns"], float)[[0, 2], 0], [by_hand(0), by_hand(2)]
    )


@pytest.mark.slow
def test_reacher_steps_as_playground_does_and_its_surrogate_is_the_tip_distance():
    """ReacherEasy: the task's x chain (qpos, qvel, the carried mocap_pos) from task.init
    equals Playground's own reset and step chain (same key, same actions); the observed
    target is the one Playground's reset draws (its key split by hand, as reacher.reset
    does), and stays Playground's target (its observation's finger-to-target vector plus the
    finger); the surrogate's cost and the features against MuJoCo C's kinematics and
    Jacobian of the finger at the same qpos and mocap_pos."""
    env_id = "ReacherEasy"
    Qv, R = (0.3, 0.7), 0.2
    problem = playground.build(playground.Config(id=env_id, Q=(1.0, 1.0, *Qv), R=R))
    env, task = playground.load_env(env_id), problem.task
    key = jax.random.PRNGKey(5)
    actions = 1.5 * jax.random.normal(jax.random.PRNGKey(6), (12, task.m))
    low, high = ctrl_range(env.mj_model)

    @jax.jit
    def chains(key, us):
        def ours(x, u):
            x = task.step(problem.params, x, u)
            return x, x

        def theirs(state, u):
            state = env.step(state, jnp.clip(u, low, high))
            d = state.data
            return state, (d.qpos, d.qvel, d.mocap_pos, state.obs, d.geom_xpos)

        x0 = task.init(problem.params, key)
        return x0, jax.lax.scan(ours, x0, us)[1], jax.lax.scan(theirs, env.reset(key), us)[1]

    x0, xs, (qpos, qvel, mocap, obs, geom_xpos) = jax.tree.map(np.asarray, chains(key, actions))
    np.testing.assert_array_equal(xs[0], qpos)
    np.testing.assert_array_equal(xs[1], qvel)
    np.testing.assert_array_equal(xs[3], mocap)

    # the target reset draws: reacher.Reacher.reset's keys, angle and radius, by hand
    _, _, _, k_angle, k_radius = jax.random.split(key, 5)
    angle = 2 * np.pi * float(jax.random.uniform(k_angle, ()))
    radius = float(jax.random.uniform(k_radius, (), minval=0.05, maxval=0.2))
    drawn = radius * np.array([np.sin(angle), np.cos(angle)])
    finger = env.mj_model.geom("finger").id
    target = env.mj_model.geom("target").id
    states = [task.observe(problem.params, x0, 0)] + [
        task.observe(problem.params, jax.tree.map(lambda a, i=i: a[i], xs), i + 1)
        for i in range(len(actions))
    ]
    s = np.asarray(states)
    np.testing.assert_allclose(s[:, 4:6], np.broadcast_to(drawn, (len(s), 2)), atol=1e-7)
    seen = obs[:, 2:4] + geom_xpos[:, finger, :2]  # Playground's obs: target - finger
    np.testing.assert_allclose(s[1:, 4:6], seen, atol=1e-6)

    # the surrogate and the features by MuJoCo C at each state's qpos and target
    mj = env.mj_model
    data = mujoco.MjData(mj)
    jacp = np.zeros((3, mj.nv))
    for t, s_t in enumerate(s):
        data.qpos[:], data.qvel[:] = s_t[:2], s_t[2:4]
        data.mocap_pos[0, :2] = s_t[4:6]
        mujoco.mj_forward(mj, data)  # kinematics and the dofs mj_jac reads
        tip, goal = data.geom_xpos[finger], data.geom_xpos[target]
        want = 0.5 * (np.sum((tip[:2] - goal[:2]) ** 2) + Qv @ s_t[2:4] ** 2)
        got = problem.cost.state(problem.cost_params, t, jnp.asarray(s_t))
        np.testing.assert_allclose(float(got), want, rtol=1e-5, atol=1e-9)
        mujoco.mj_jac(mj, data, jacp, None, tip, mj.body("finger").id)
        L = 0.12 + 0.12  # the XML's link offsets: hand at 0.12 on the arm, finger on the hand
        phi = np.concatenate([jacp[:2].T @ (goal[:2] - tip[:2]) / L**2, 0.1 * s_t[2:4]])
        got = task.features(problem.params, jnp.asarray(s_t), t)
        np.testing.assert_allclose(np.asarray(got), phi, rtol=1e-4, atol=1e-7)
    u = np.array([0.4, -2.0])
    got = problem.cost.control(problem.cost_params, 0, jnp.asarray(u), jnp.zeros(2))
    np.testing.assert_allclose(float(got), 0.5 * R * u @ u, rtol=1e-6)
    assert np.ptp(s[:, 4:6], 0).max() == 0 and np.ptp(s[:, 0]) > 0.05  # the arm moved, not the goal
