"""``pgsd peers`` and its procedure (pgsd_jax.experiments.procedures.peers, peers_brax): brax
trainers go through tune's search (checked with a stand-in trainer whose stability limit is
known in closed form), the helpers against hand computations, bad input before anything
compiles, and one tiny run of the command whose numbers are checked against the learner and
its evaluation run separately."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
import pytest

pytest.importorskip("brax")  # the [peers] extra (installed by [dev])

from pgsd_jax import cli, files
from pgsd_jax.envs.gym import score as gym_score
from pgsd_jax.experiments import config, experiment
from pgsd_jax.experiments.procedures import peers, peers_brax
from pgsd_jax.interop.brax import TrainerRun
from pgsd_jax.learning import evaluation

CONFIG = """\
task = "linear"
seeds = 2
steps = 100
methods = ["pgsd"]

[env]
period = 20

[method.pgsd]
alpha = 0.5

[method.reinforce]
alpha = 0.1
sigma = 0.1
K = 4

[method.lqr]
"""


@pytest.fixture
def cfg_path(tmp_path):
    path = tmp_path / "lin.toml"
    path.write_text(CONFIG)
    return path


def test_steady_wall_to_target_and_divergence_by_hand():
    # epochs of 10 steps: 5 s (compile + 1 s), then 1 s each: compile 4 s, 0.1 s per step
    wall, compile_s = peers_brax.steady_wall(np.array([0, 10, 20, 30]), np.array([0, 5, 6, 7.0]))
    assert compile_s == pytest.approx(4.0)
    np.testing.assert_allclose(wall, [0, 1, 2, 3])
    cost = np.array([[3.0, 2.0, 1.0, 0.5], [3.0, 2.0, 2.0, 0.5]])  # seed means 3, 2, 1.5, 0.5
    assert peers.to_target(np.array([0, 10, 20, 30]), cost, 1.5) == 20
    assert peers.to_target(np.array([0, 10, 20, 30]), cost, 0.1) is None
    assert not peers_brax.diverged([1.0, 0.5, 0.2], diverge_cost=10.0)
    assert peers_brax.diverged([1.0, 11.0, 0.2], diverge_cost=10.0)
    assert peers_brax.diverged([1.0, np.nan, 0.2], diverge_cost=10.0)
    assert not peers_brax.diverged([50.0, 40.0, 45.0], diverge_cost=10.0)  # a start above it
    assert peers_brax.diverged([50.0, 51.0, 45.0], diverge_cost=10.0)


def test_a_learners_budget_counts_its_simulated_steps(cfg_path):
    cfg = config.load(cfg_path)
    problem = experiment.build_problem(cfg)
    reinforce = cfg.method["reinforce"]
    # REINFORCE simulates K = 4 extra windows per update: 5 env steps per executed step
    assert peers.per_step(problem, reinforce) == 5.0
    assert peers.executed_steps(problem, reinforce, 1000, "budget") == 200
    assert peers.executed_steps(problem, reinforce, 1024, "budget") == 200  # whole updates
    assert peers.executed_steps(problem, cfg.method["pgsd"], 1000, "budget") == 1000
    with pytest.raises(ValueError, match="budget.reinforce: 20 environment steps is less"):
        peers.executed_steps(problem, reinforce, 20, "budget.reinforce")


def _stand_in(calls):
    """A brax trainer stand-in: stable for step sizes below 1, where its cost falls as
    exp(-4 alpha t) from 1 + seed / 100 (so a larger stable step is better); above, inf."""

    def train(problem, seed, steps, *, eval_keys, episode_length, num_evals, step_size, **kw):
        calls.append((seed, step_size, kw))
        t = np.linspace(0.0, 1.0, num_evals)
        start = 1.0 + seed / 100
        cost = (
            start * np.exp(-4 * step_size * t)
            if step_size < 1
            else np.r_[start, [np.inf] * (num_evals - 1)]
        )
        at = np.linspace(0, steps, num_evals).astype(int)
        return TrainerRun(at, cost, np.linspace(0, 1, num_evals), None, (), [], 1.0)

    return train


def test_brax_methods_are_tuned_by_tunes_search(cfg_path, monkeypatch):
    calls = []
    monkeypatch.setitem(peers_brax.TRAINERS, "ars", _stand_in(calls))
    cfg = config.load(cfg_path)
    problem = experiment.build_problem(cfg)
    grids = {"ars": {"exploration_noise_std": [0.05]}}
    s = peers.Settings(
        methods=("ars",),
        num_evals=4,
        tune_seeds=2,
        alpha0={"ars": 0.25},
        grids=grids,
        rule="octaves",
    )
    keys = jax.random.split(jax.random.PRNGKey(1), 2)
    # 960 steps: three ARS epochs of 2 x 8 directions x 20 steps, so four evaluations fit
    hyper, info, res = peers_brax.tune_method("ars", cfg, problem, s, 960, keys, 20, None)
    tried = [c for setting in res["cells"] for c in setting["cells"]]
    alphas = np.array([c["alpha"] for c in tried])
    unstable = np.array([c["unstable"] for c in tried])  # per tuning seed
    # the stand-in's closed form: every step size below 1 stable on both seeds, none above
    np.testing.assert_array_equal(unstable, np.stack([alphas >= 1] * 2, axis=1))
    assert alphas.max() >= 1 and alphas.min() < 1
    # the rule: at most half the largest stable step below the first unstable one; the score
    # falls with the step size, so the choice is the largest tried step allowed
    edge = alphas[alphas < 1].max()
    allowed = alphas[alphas <= edge / 2 * (1 + 1e-9)]
    assert hyper == {"step_size": allowed.max(), "exploration_noise_std": 0.05}
    assert res["edges"] == [({"exploration_noise_std": 0.05}, edge, alphas[alphas >= 1].min())]
    # alpha = 0 (no learning) is each seed's start held, and costs no run
    reference = res["cells"][0]["reference"]
    np.testing.assert_allclose(reference["mean"], [1.0 + seed / 100 for seed in (1000, 1001)])
    assert all(a > 0 for _, a, _ in calls)
    # tuning seeds 1000, 1001 (cfg.seed + 1000 + i); each cell one run per seed; brax's steps
    assert {seed for seed, _, _ in calls} == {1000, 1001}
    assert len(calls) == 2 * len(tried) == info["runs"]
    assert info["env_steps"] == len(calls) * 960 and info["steps_per_run"] == 960
    # the fixed settings and the option reach the trainer
    assert all(kw["number_of_directions"] == 8 and kw["exploration_noise_std"] == 0.05
               for _, _, kw in calls)  # fmt: skip


def test_bad_input_is_an_error_before_anything_compiles(cfg_path, capsys):
    base = ["peers", str(cfg_path)]
    for extra, message in (
        (["--methods", "pgsd,nope"], "methods: 'nope' is neither a brax trainer"),
        (["--methods", "lqr"], "methods: 'lqr' is neither"),
        (["--methods", "pgsd", "--budget", "ars=100"], "budget: ['ars'] not among the methods"),
        (["--methods", "ars", "--budget", "ars=1.5"], "--budget: ars: expected an integer"),
        (["--methods", "ars", "--budget", "ars"], "--budget: expected METHOD=VALUE"),
        (["--methods", "pgsd", "--budget", "pgsd=3"], "budget.pgsd: 3 environment steps is less"),
        (["--methods", "pgsd", "--option", "pgsd.x=1"], "option: pgsd is a learner"),
        (["--methods", "ars", "--grid", "noise=1,2"], "--grid: expected METHOD.NAME=VALUE"),
        (["--methods", "ars", "--option", "ars.top_directions=1,2"], "expected one value"),
        (["--methods", "ars", "--num-evals", "1"], "num_evals: expected at least 2"),
        (["--methods", "ars", "--tune-frac", "0"], "tune_frac: expected a fraction in (0, 1]"),
        (["--methods", "ars", "--factors", "0"], "factors: expected at least 2 distinct"),
        (["--methods", "ars", "--alpha0", "ars=-1"], "alpha0.ars: expected a positive step"),
        (["--methods", "ars", "--option", "ars.nope=1"], "ars: unknown setting(s) ['nope']"),
        (["--methods", "ars", "--grid", "ars.step_size=1,2"], "(the step size 'step_size' is"),
        (["--methods", "pgsd", "--grid", "pgsd.nope=1,2"], "unknown option(s) ['nope']"),
    ):
        assert cli.main(base + extra) == 2, extra
        assert message in capsys.readouterr().err, extra


@pytest.mark.slow  # trains brax's ARS on two seeds through MuJoCo C and scores it in Gymnasium
def test_an_episodic_task_is_scored_over_its_episode_and_by_gymnasium(tmp_path, capsys):
    """Gymnasium's InvertedPendulum (episodes cut to L = 100 steps here): brax's Evaluator of
    ARS's returned theta, over episodes that end at the pole's fall with the dead cost of the
    rest, equals the learner's evaluation of that theta over one episode (masked after the
    fall); and each final theta, and the start, is scored by Gymnasium itself
    (gym_scores.json beside peers.json, the seeds' env seeds as ``pgsd run``'s)."""
    path = Path(__file__).resolve().parents[1] / "configs" / "gym_inverted_pendulum_v5.toml"
    out = tmp_path / "peers"
    args = ["peers", str(path), "--methods", "ars", "--budget", "ars=400", "--seeds", "2",
            "--fixed", "ars", "--alpha0", "ars=0.05", "--eval-keys", "3", "--num-evals", "2",
            "--grid", "ars.exploration_noise_std=0.05", "--option", "ars.number_of_directions=2",
            "--option", "ars.top_directions=1", "--set", "env.episode_length=100",
            "--set", "env.score_episodes=2", "--out", str(out)]  # fmt: skip
    assert cli.main(args) == 0
    assert "gym_scores.json" in capsys.readouterr().out
    record = json.loads((out / "peers.json").read_text())
    arrays = files.load_npz(out / "peers.npz")
    cfg = config.load(path, ("env.episode_length=100", "env.score_episodes=2", "seeds=2"))
    problem = experiment.build_problem(cfg)
    assert record["episode"] == 100 == problem.task.episode.length
    eval_keys = jax.random.split(jax.random.PRNGKey(cfg.seed + 1), 3)
    thetas = arrays["ars_theta"]
    dead = 0
    for i in range(2):
        th = np.broadcast_to(thetas[i], (3, *thetas[i].shape))
        cost, _ = evaluation.evaluate_steps(problem, th, eval_keys, 100)
        dead += int(np.sum(np.asarray(cost) == cfg.env.dead_cost))
        want = float(np.mean(cost))
        np.testing.assert_allclose(record["methods"]["ars"]["final_cost_seeds"][i], want, rtol=1e-4)
    assert dead > 0  # the passes end at a fall: the Evaluator's dead cost is what is compared
    scores = json.loads((out / "gym_scores.json").read_text())
    assert scores == record["benchmark"]["scores"] and set(scores) == {"start", "ars"}
    for i in range(2):
        ret, _ = gym_score.returns(problem, cfg.env.id, thetas[i], 2, seed=i)
        assert scores["ars"]["seed_returns"][i] == pytest.approx(float(np.mean(ret)))
    ret, _ = gym_score.returns(problem, cfg.env.id, np.asarray(problem.theta0), 2, seed=0)
    assert scores["start"]["seed_returns"][0] == pytest.approx(float(np.mean(ret)))


@pytest.mark.slow  # learns (tuned) on the linear task and trains brax's ARS on two seeds
def test_the_command_writes_what_the_learner_and_its_evaluation_give(cfg_path, tmp_path, capsys):
    out = tmp_path / "peers"
    args = ["peers", str(cfg_path), "--methods", "pgsd,ars", "--budget", "pgsd=200,ars=640",
            "--eval-keys", "3", "--num-evals", "3", "--checkpoints", "4", "--factors=-1,1",
            "--extend", "0", "--fixed", "ars", "--alpha0", "ars=0.05", "--method-seeds", "pgsd=3",
            "--grid", "ars.exploration_noise_std=0.05", "--option", "ars.number_of_directions=2",
            "--option", "ars.top_directions=1", "--out", str(out)]  # fmt: skip
    assert cli.main(args) == 0
    printed = capsys.readouterr().out
    assert "wrote" in printed and (out / "peers.png").stat().st_size > 0
    record = json.loads((out / "peers.json").read_text())
    arrays = files.load_npz(out / "peers.npz")
    assert record["provenance"]["command"] and record["provenance"]["config"]["peers"]
    assert record["settings"]["methods"] == ["pgsd", "ars"]
    cfg = config.load(cfg_path)
    problem = experiment.build_problem(cfg)
    eval_keys = jax.random.split(jax.random.PRNGKey(cfg.seed + 1), 3)
    episode = experiment.eval_steps(cfg)
    assert episode == 20 and record["episode"] == 20

    def evaluated(theta):  # the learner's evaluation of one theta over the 3 keys
        th = np.broadcast_to(theta, (3, *np.shape(theta)))
        return float(np.mean(evaluation.evaluate(problem, th, eval_keys, episode)[0]))

    assert record["start_cost"] == pytest.approx(evaluated(problem.theta0), rel=1e-6)
    # PGSD: tuned by tune's procedure, then 3 seeds (its own count) of 200 steps at the
    # choice; its final costs are the learner run separately at that step size (the keys of
    # `pgsd run --seeds 3`), evaluated separately
    pgsd = record["methods"]["pgsd"]
    alpha = pgsd["hyperparameters"]["alpha"]
    assert pgsd["budget_env_steps"] == 200 and pgsd["tuning"]["env_steps"] > 0
    assert pgsd["tuning"]["wall_s"] > 0 and any(
        c["chosen"] for c in pgsd["tuning"]["cells"][0]["cells"]
    )
    keys = experiment.seed_keys(config.load(cfg_path, ("seeds=3",)))
    result, _ = experiment.learn(problem, config.MethodConfig("pgsd", alpha=alpha), keys, 200)
    want = [evaluated(result.theta[i]) for i in range(3)]
    assert pgsd["seeds"] == 3 and record["methods"]["ars"]["seeds"] == 2
    np.testing.assert_allclose(pgsd["final_cost_seeds"], want, rtol=1e-4)
    np.testing.assert_allclose(arrays["pgsd_cost"][:, 0], record["start_cost"], rtol=1e-6)
    assert pgsd["final_cost"]["lo"] < pgsd["final_cost"]["mean"] < pgsd["final_cost"]["hi"]
    # ARS: fixed (not tuned), 2 seeds; its final costs are brax's Evaluator of the returned
    # theta, which the learner's evaluation reproduces
    ars = record["methods"]["ars"]
    assert ars["tuning"] is None and ars["budget_env_steps"] >= 640
    assert ars["hyperparameters"] == {"step_size": 0.05, "exploration_noise_std": 0.05}
    for i in range(2):
        np.testing.assert_allclose(
            ars["final_cost_seeds"][i], evaluated(arrays["ars_theta"][i]), rtol=1e-4
        )
    np.testing.assert_allclose(arrays["ars_cost"][:, 0], record["start_cost"], rtol=1e-5)
    assert record["target"] == pgsd["final_cost"]["mean"]
    assert record["to_target"]["pgsd"] <= 200
