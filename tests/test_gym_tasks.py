"""Gymnasium's Reacher-v5, InvertedPendulum-v5 and InvertedDoublePendulum-v5 as episodic tasks
(envs/gym): their checks, reset distributions, terminations and signs against MuJoCo C, the
surrogates against Gymnasium's own return or a hand computation, and `pgsd run`'s
gym_scores.json."""

import functools
import json
from pathlib import Path

import jax
import mujoco
import numpy as np
import pytest

from pgsd_jax.core import policy as P
from pgsd_jax.core.rollout import rollout, trace_costs
from pgsd_jax.envs.gym import common, pendulum, reacher, score
from pgsd_jax.envs.gym import double_pendulum as idp
from pgsd_jax.experiments import config as experiment_config
from pgsd_jax.experiments.config import from_dict
from pgsd_jax.experiments.experiment import build_problem, run_experiment

pytest.importorskip("gymnasium")


@pytest.fixture(scope="module")
def reacher_problem():
    return reacher.build(reacher.Config())


def test_bad_gym_input_names_the_field():
    with pytest.raises(ValueError, match="env.id: unknown Gymnasium id 'Reacher-v0'"):
        reacher.Config(id="Reacher-v0")
    with pytest.raises(ValueError, match="env.episode_length"):
        pendulum.Config(episode_length=0)
    with pytest.raises(ValueError, match="env.goal_radius"):
        reacher.build(reacher.Config(goal_radius=0.25))  # beyond the arm's 0.21 m reach
    with pytest.raises(ValueError, match="env.reset_noise"):
        pendulum.Config(reset_noise=0.3)  # starts past the termination angle


def test_reacher_reset_is_gymnasiums_distribution(reacher_problem):
    p = reacher_problem
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    qpos, qvel = jax.jit(jax.vmap(p.task.init, (None, 0)))(p.params, keys)
    qpos, qvel = np.asarray(qpos), np.asarray(qvel)
    r2 = np.sum(qpos[:, 2:] ** 2, 1)
    assert r2.max() < 0.2**2
    # uniform on the disc: E r^2 = R^2 / 2 (standard error of the mean about 1.5e-4)
    assert abs(r2.mean() - 0.02) < 1e-3
    assert np.abs(qpos[:, :2]).max() <= 0.1 and np.abs(qpos[:, :2]).max() > 0.09
    assert np.abs(qvel[:, :2]).max() <= 0.005 and np.all(qvel[:, 2:] == 0)


def test_signs_of_S_are_the_physics_of_one_push():
    # The paper's rule read off MuJoCo C: from the reset's centre, a small positive control on
    # each actuator for one control step; the sign of each state's change against no push.
    # (The pendulum's S is a closed-loop sign over its window: the next test.)
    cfg = reacher.Config()
    mj_model = common.load(cfg)[0]
    signs = np.zeros_like(reacher.S)
    for a in range(mj_model.nu):
        moved = []
        for push in (0.0, 0.1):
            data = mujoco.MjData(mj_model)
            data.ctrl[a] = push
            mujoco.mj_step(mj_model, data, nstep=cfg.frame_skip)
            moved.append(np.concatenate([data.qpos, data.qvel]))
        d = moved[1] - moved[0]
        d = np.concatenate([d[:2], d[4:6], [0, 0]])  # s = (q1, q2, dq1, dq2) of the arm (q* fixed)
        big = np.abs(d) > 1e-3 * np.abs(d).max()
        signs[:, a] = np.where(big, np.sign(d), 0)
    for row, want in zip(signs, reacher.S, strict=True):  # S's nonzero entries agree
        assert np.all((want == 0) | (row == want)), (signs, reacher.S)


def _mj_step(mj_model, frame_skip, s, u):
    """s = (qpos, qvel) after one control step of MuJoCo C at ctrl u, float64."""
    data = mujoco.MjData(mj_model)
    nq = mj_model.nq
    data.qpos[:], data.qvel[:], data.ctrl[:] = s[:nq], s[nq:], u
    mujoco.mj_step(mj_model, data, nstep=frame_skip)
    return np.concatenate([data.qpos, data.qvel])


def _closed_loop_window_sums(cfg, R, horizons):
    """The balancing tasks' rule for S, all in float64 MuJoCo C apart from the code under test:
    the linearisation at the upright (qpos0, at rest) by central differences, the LQR gain of the
    task's own cost Q with control weight R (scipy's Riccati solver), then pushed rollouts of that
    closed loop: d s_{t+j}/d u_t for j = 1..H by +-1e-4 on u_t, and the window's mean over t of
    sum_{t' = t+1..H}, as Algorithm 1 sums them. Returns (A, theta, {H: window sum (n,)}, the
    first push's d s_{t+1}/d u_t (n,))."""
    import scipy.linalg

    mj_model = common.load(cfg)[0]
    step = functools.partial(_mj_step, mj_model, cfg.frame_skip)
    n, eps = mj_model.nq + mj_model.nv, 1e-5
    zero = np.concatenate([mj_model.qpos0, np.zeros(mj_model.nv)])
    A = np.stack([(step(zero + e, 0) - step(zero - e, 0)) / (2 * eps) for e in eps * np.eye(n)], 1)
    B = ((step(zero, eps) - step(zero, -eps)) / (2 * eps))[:, None]
    P = scipy.linalg.solve_discrete_are(A, B, np.diag(cfg.Q), np.array([[R]]))
    theta = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A).ravel()  # u = theta . s
    assert np.abs(np.linalg.eigvals(A + B * theta)).max() < 1

    def pushed(du):
        s, out = zero.copy(), []
        for j in range(max(horizons)):
            s = step(s, theta @ (s - zero) + (du if j == 0 else 0.0))
            out.append(s)
        return np.array(out)

    J = (pushed(1e-4) - pushed(-1e-4)) / 2e-4  # J[j - 1] = d s_{t+j} / d u_t
    sums = {H: np.mean([J[: H - t].sum(0) for t in range(H)], 0) for H in horizons}
    return A, theta, sums, J[0]


def test_pendulum_S_is_the_closed_loop_sign_over_its_window():
    # pendulum's docstring: S is the sign of the window sum of d s_t'/d u_t with the policy
    # acting between t and t', under a balancing policy (_closed_loop_window_sums)
    cfg = pendulum.Config()
    for R in (0.1, 1.0, 10.0):  # stiff to gentle balancing gains
        A, theta, sums, push = _closed_loop_window_sums(cfg, R, (cfg.H, 10))
        assert np.abs(np.linalg.eigvals(A)).max() > 1.1  # upright, the pole falls without control
        assert theta[0] > 0  # LQR's cart gain: "push further away"
        long, short = sums[cfg.H], sums[10]
        assert np.all(np.sign(long[:3]) == pendulum.S[:3, 0]), (R, long)  # cart and angle
        # the pole's rate: the one push turns it back; after it the closed loop rings and the
        # window sum is about zero under the stiffest gain (negative, 0.3% of the largest row)
        assert np.all(np.sign(push) == [1, -1, 1, -1])
        assert push[3] < 0 and long[3] < 0.01 * np.abs(long).max(), (R, long)
        assert short[0] > 0, (R, short)  # over 0.4 s the push still leaves the cart ahead


ONE_PUSH_IDP = [1, -1, 1, 1, -1, 1]  # a push forward: the cart ahead, the poles bent back


def test_double_pendulum_S_is_the_closed_loop_sign_over_its_window():
    # double_pendulum's docstring: S is the sign of the closed-loop window sum over its H = 5
    # steps under every LQR gain tried; the sums ring with the window's length, so the signs of
    # a 25-step window (the pendulum's) differ, and the one push's differ from both
    cfg = idp.Config()
    for R in (0.1, 10.0, 1000.0):  # stiff to gentle balancing gains
        A, theta, sums, push = _closed_loop_window_sums(cfg, R, (cfg.H, 8, 10, 25))
        assert np.abs(np.linalg.eigvals(A)).max() > 1.5  # upright, the poles fall without control
        assert np.all(np.sign(push) == ONE_PUSH_IDP), (R, push)
        assert np.all(np.sign(sums[cfg.H]) == idp.S[:, 0]), (R, sums[cfg.H])
        for H in (8, 10):  # a longer window: the cart's, the first pole's and the rates' flip
            assert np.all(np.sign(sums[H]) == [-1, 1, 1, -1, 1, -1]), (R, H, sums[H])
        assert np.all(np.sign(sums[25][:4]) == [1, 1, -1, 1]), (R, sums[25])


def test_double_pendulum_start_is_a_fraction_of_lqr():
    # configs/gym_inverted_double_pendulum_v5.toml starts from 0.7 x the LQR gain of the task's
    # cost with R = 10 on MuJoCo's linearisation (printed to 4 decimals)
    cfg = experiment_config.load(
        Path(__file__).resolve().parents[1] / "configs" / "gym_inverted_double_pendulum_v5.toml"
    )
    theta = _closed_loop_window_sums(idp.Config(), 10.0, (1,))[1]
    assert np.allclose(np.ravel(cfg.problem.theta0), 0.7 * theta, atol=5e-5)


def test_double_pendulum_terminates_as_gymnasium():
    # the tip's height from the model's kinematics in MuJoCo C (site_xpos, as Gymnasium reads it)
    cfg = idp.Config()
    mj_model = common.load(cfg)[0]
    links = idp.links(mj_model)
    rng = np.random.default_rng(0)
    states = np.concatenate([rng.uniform(-1, 1, (200, 3)), np.zeros((200, 3))], 1)
    for s in states:
        data = mujoco.MjData(mj_model)
        data.qpos[:] = s[:3]
        mujoco.mj_kinematics(mj_model, data)
        x, _, y = data.site_xpos[0]
        assert np.allclose(idp.tip(links, s), [x, y], atol=1e-6)
        assert bool(idp.terminated(idp.Params(None, None, None, None, links), s)) == (y <= 1)
    nan = np.array([0, 0, 0, np.nan, 0, 0])
    assert bool(idp.terminated(idp.Params(None, None, None, None, links), nan))


def test_double_pendulum_reset_and_surrogate_by_hand():
    p = idp.build(idp.Config(R=0.5))
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    qpos, qvel = jax.jit(jax.vmap(p.task.init, (None, 0)))(p.params, keys)
    qpos, qvel = np.asarray(qpos), np.asarray(qvel)
    assert 0.099 < np.abs(qpos).max() <= 0.1 and abs(qpos.mean()) < 0.005  # U(-0.1, 0.1)
    assert np.allclose(qvel.std(0), 0.1, rtol=0.05) and abs(qvel.mean()) < 0.005  # 0.1 N(0, 1)
    # the pieces: 1/2 sum Q s^2 and 1/2 R u^2 (e = s: reference 0)
    s = np.array([0.3, -0.1, 0.2, 1.0, -2.0, 0.5], np.float32)
    u = np.array([0.4], np.float32)
    Q = np.array([1, 25, 25, 1, 1, 1])
    state = float(p.cost.state(p.cost_params, 0, s))
    control = float(p.cost.control(p.cost_params, 0, u, u))
    assert state == pytest.approx(0.5 * (0.09 + 25 * 0.01 + 25 * 0.04 + 1 + 4 + 0.25), rel=1e-6)
    assert control == pytest.approx(0.5 * 0.5 * 0.16, rel=1e-6)
    # a window of the learner (MuJoCo C through its callback) against MuJoCo C stepped by hand,
    # each step's cost c(s_{t+1}) + 1/2 R u_t^2 by hand
    theta = np.array([-0.05, -0.6, -3.0, -0.1, -0.4, -0.45], np.float32)[:, None]
    step = functools.partial(_mj_step, common.load(idp.Config())[0], 5)
    x0 = (np.array([0.05, 0.02, -0.03], np.float32), np.zeros(3, np.float32))
    trace, _ = jax.jit(rollout, static_argnums=6)(
        p, theta, x0, np.zeros((), np.int32), np.zeros(1, np.float32), jax.random.PRNGKey(0), p.H
    )
    s, want = np.concatenate(x0).astype(np.float64), []
    for _ in range(p.H):
        u = float(theta[:, 0] @ s)
        s = step(s, u)
        want.append(0.5 * np.sum(Q * s**2) + 0.5 * 0.5 * u**2)
    assert np.allclose(np.asarray(trace.s[-1]), s, atol=1e-5)
    assert np.allclose(np.asarray(trace_costs(p, trace)), want, rtol=1e-4)
    assert np.all(np.asarray(p.S) == idp.S) and p.H == 5


def test_bad_double_pendulum_input_names_the_field():
    with pytest.raises(ValueError, match=r"env.Q: expected 6 weights >= 0 \(x, angle1"):
        idp.Config(Q=(1.0, 25.0, 25.0, 1.0))
    with pytest.raises(ValueError, match="env.Q"):
        idp.Config(Q=(1.0, -1.0, 25.0, 1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="env.reset_noise"):
        idp.Config(reset_noise=0.5)  # a reset could start with the tip below 1 m
    with pytest.raises(ValueError, match="env.R"):
        idp.Config(R=-1.0)
    with pytest.raises(ValueError, match="env.dead_cost"):
        idp.Config(dead_cost=-1.0)
    with pytest.raises(ValueError, match=r"env.xml: expected InvertedDoublePendulum's model \(nq"):
        idp.build(idp.Config(xml=pendulum.Config.DEFAULT_XML))
    with pytest.raises(ValueError, match=r"env.xml: expected Reacher's model \(nq = 4, nv = 4"):
        reacher.build(reacher.Config(xml=pendulum.Config.DEFAULT_XML))
    with pytest.raises(ValueError, match="env.id: unknown Gymnasium id"):
        idp.Config(id="InvertedDoublePendulum-v0")


def test_reacher_surrogate_is_minus_gymnasiums_return(reacher_problem):
    # One episode of a fixed PD policy from Gymnasium's own reset state, in Gymnasium and in the
    # task (native MuJoCo C through the learner's rollout): the summed surrogate cost is minus
    # the return, up to the smoothing (eps = 1 mm per step, 50 steps) and float32.
    p = reacher_problem
    theta = np.array([[-0.3, 0], [0, -0.3], [-0.5, 0], [0, -0.5]], np.float32)
    env = common.gymnasium().make("Reacher-v5")
    env.reset(seed=7)
    data = env.unwrapped.data
    x0 = (np.asarray(data.qpos, np.float32), np.asarray(data.qvel, np.float32))
    ret, length = score.returns(p, "Reacher-v5", theta, 1, 7 - score.SEED0, [env])
    zero = np.zeros((), np.int32)
    trace, _ = jax.jit(rollout, static_argnums=6)(
        p, theta, x0, zero, np.zeros(2, np.float32), jax.random.PRNGKey(0), 50
    )
    assert np.abs(np.asarray(trace.u)).max() < 1  # never clipped: the same action in both
    cost = float(np.sum(trace_costs(p, trace)))
    assert length[0] == 50
    assert cost == pytest.approx(-ret[0], abs=50 * 1e-3 + 1e-3)


def test_pendulum_terminates_as_gymnasium():
    s = np.array([[0, 0.19, 0, 0], [0, -0.21, 0, 0], [0.5, 0, np.nan, 0]], np.float32)
    got = [bool(pendulum.terminated(None, row)) for row in s]
    assert got == [False, True, True]


def test_scores_are_gymnasiums_returns_with_a_ci(reacher_problem):
    theta = np.zeros((2, 4, 2), np.float32)
    out = score.score(reacher_problem, "Reacher-v5", {"pgsd": theta}, 3)["pgsd"]
    assert out["threshold"] == -3.75 and out["episodes"] == 3
    assert out["ci"][0] < out["return"] < out["ci"][1]
    assert out["return"] == pytest.approx(np.mean(out["seed_returns"]))
    assert out["mean_length"] == 50
    # theta = 0: no torque, so the arm's joints stay at their reset's |qpos| <= 0.1 (the
    # target's coordinates, qpos[2:], within its 0.2 disc)
    assert len(out["max_abs_qpos"]) == 4 and max(out["max_abs_qpos"][:2]) <= 0.1 + 1e-3
    assert np.allclose(np.max(out["seed_max_abs_qpos"], 0), out["max_abs_qpos"])


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["linear", "residual_mlp"])  # an array theta, a pytree
def test_pgsd_run_writes_gym_scores_beside_results(tmp_path, kind):
    cfg = from_dict(
        {
            "task": "gym_reacher",
            "seeds": 2,
            "steps": 100,
            "methods": ["pgsd"],
            "env": {"score_episodes": 2},
            "method": {"pgsd": {"alpha": 0.03}},
            "policy": {"kind": kind, "hidden": [4]},
        }
    )
    arrays = run_experiment(cfg, tmp_path)
    scores = json.loads((tmp_path / "gym_scores.json").read_text())
    assert set(scores) == {"start", "pgsd"}  # the start theta0 on the same episodes
    assert scores["pgsd"]["episodes"] == 2 and len(scores["pgsd"]["seed_returns"]) == 2
    # "start" is theta0 scored on the same episodes (score() itself is checked against
    # hand-looped Gymnasium episodes in test_steps_to_threshold_by_hand)
    problem = build_problem(cfg)
    start = score.score(problem, cfg.env.id, {"s": P.as_seeds(problem.theta0, 2)}, 2)["s"]
    assert scores["start"]["seed_returns"] == start["seed_returns"]
    assert scores["start"]["seed_returns"] != scores["pgsd"]["seed_returns"]  # theta moved
    assert (tmp_path / "results.npz").is_file()
    assert arrays["pgsd_episode_len"].shape == (2, 2)
    assert np.all(arrays["pgsd_episode_len"] == 50)


def test_steps_to_threshold_by_hand():
    # stays_from: the first point from which every later value is at or above the threshold
    assert score.stays_from([900, 960, 940, 955, 1000], 950) == 3
    assert score.stays_from([950, 1000], 950) == 0
    assert score.stays_from([1000, 900], 950) is None
    assert score.stays_from([1000, np.nan], 950) is None
    # The pendulum (features = s, so u = theta . (qpos, qvel)): three seeds' learning curves
    # of four updates (H = 25) with a gain that falls (zero) and one that balances (LQR-like),
    # scored every 2 updates (50 steps: after updates 1 and 3) on 2 episodes; the returns by a
    # hand loop in Gymnasium.
    cfg = pendulum.Config(score_every=50, score_every_episodes=2)
    problem = pendulum.build(cfg)
    good = np.array([[0.58], [8.14], [1.07], [1.39]], np.float32)
    bad = np.zeros((4, 1), np.float32)
    hist = np.stack([[bad, good, bad, bad], [good, bad, bad, good], [bad, good, bad, good]])
    gym = common.gymnasium()

    def by_hand(theta, env_seed):
        env = gym.make("InvertedPendulum-v5")
        env.reset(seed=env_seed)
        total, done = 0.0, False
        while not done:
            d = env.unwrapped.data
            u = np.clip(np.concatenate([d.qpos, d.qvel]) @ theta.astype(np.float64), -3, 3)
            _, r, term, trunc, _ = env.step(u.astype(np.float32))
            total, done = total + r, term or trunc
        return total

    final = [by_hand(bad, 5), by_hand(good, 5), by_hand(good, 5)]  # the final policies'
    out = score.steps_to_threshold(problem, "InvertedPendulum-v5", hist, final, 25, 50, 2)
    want = [[np.mean([by_hand(hist[i, u], score.SEED0 + i * 2 + j) for j in (0, 1)])
             for u in (1, 3)] for i in (0, 1, 2)]  # fmt: skip
    assert out["eval_steps"] == [50, 100]
    assert np.allclose(out["eval_returns"], want)
    assert want[0] == [1000, want[0][1]] and want[0][1] < 950 and final[0] < 950
    assert want[1][0] < 950 and want[1][1] == 1000 and final[1] == 1000
    # seed 0 falls again (never stays), seed 1 stays from step 100, seed 2 from step 50
    assert out["env_steps_to_threshold"] == [None, 100, 50]


def test_scores_and_curves_take_a_network_policy():
    # A residual MLP (a pytree theta, leaves (seeds, ...)) on the pendulum, scored by
    # Gymnasium: each seed's return is a hand loop's with the network written out in NumPy, and
    # a seed with a non-finite leaf is left out; the learning curve's points likewise.
    problem = pendulum.build(pendulum.Config()).replace(policy=P.residual_mlp(4, 1, (3,), "tanh"))
    rng = np.random.default_rng(0)
    good = np.array([[0.58], [8.14], [1.07], [1.39]], np.float32)

    def theta_of(*scales):  # seeds (, updates): the LQR-like gain plus a small network
        shape = np.shape(scales)
        lin = np.asarray(scales, np.float32)[..., None, None] * good
        mlp = [
            {"w": rng.normal(0, 0.3, (*shape, 4, 3)), "b": rng.normal(0, 0.1, (*shape, 3))},
            {"w": rng.normal(0, 0.3, (*shape, 3, 1)), "b": rng.normal(0, 0.1, (*shape, 1))},
        ]
        return {"linear": lin, "mlp": jax.tree.map(lambda a: a.astype(np.float32), mlp)}

    def by_hand(theta, i, env_seed):  # seed i's (and its update's) network, in float64
        th = jax.tree.map(lambda a: np.asarray(a, np.float64)[i], theta)
        env = common.gymnasium().make("InvertedPendulum-v5")
        env.reset(seed=env_seed)
        total, done = 0.0, False
        while not done:
            d = env.unwrapped.data
            s = np.concatenate([d.qpos, d.qvel])
            hidden = np.tanh(s @ th["mlp"][0]["w"] + th["mlp"][0]["b"])
            u = s @ th["linear"] + hidden @ th["mlp"][1]["w"] + th["mlp"][1]["b"]
            _, r, term, trunc, _ = env.step(np.clip(u, -3, 3).astype(np.float32))
            total, done = total + r, term or trunc
        return total

    final = theta_of(1.0, 0.5)
    final["mlp"][1]["b"][1] = np.nan  # seed 1 diverged
    out = score.score(problem, "InvertedPendulum-v5", {"net": final}, 2)["net"]
    want = np.mean([by_hand(final, 0, score.SEED0 + j) for j in (0, 1)])
    assert out["seed_returns"][0] == pytest.approx(want, rel=1e-4)
    assert np.isnan(out["seed_returns"][1]) and out["return"] == pytest.approx(want, rel=1e-4)
    hist = theta_of([0.0, 1.0], [1.0, 0.5])  # (seeds 2, updates 2): points after each update
    curve = score.steps_to_threshold(problem, "InvertedPendulum-v5", hist, [0, 0], 25, 25, 2)
    want = [[np.mean([by_hand(hist, (i, u), score.SEED0 + i * 2 + j) for j in (0, 1)])
             for u in (0, 1)] for i in (0, 1)]  # fmt: skip
    assert curve["eval_steps"] == [25, 50]
    np.testing.assert_allclose(curve["eval_returns"], want, rtol=1e-4)
