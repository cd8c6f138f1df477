"""`pgsd tune`: one compiled learner over a grid of step sizes equals separate runs; the choice
is the lowest mean cost at least the stated margin below the edge of stability (checked against
the closed-form limit of a linear system), bracketed, and written back into the config."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from pgsd_jax import cli
from pgsd_jax.experiments import config, experiment
from pgsd_jax.experiments.procedures import step_choice, tune

CONFIG = """\
# a linear test experiment
task = "linear"
seeds = 3
steps = 100
methods = ["pgsd"]

[env]
noise_std = 0.05

[method.pgsd]   # the step size below is rewritten by the test
alpha = 1.0
optimizer = "sgd"

[method.exact]
alpha = 2.0
"""


@pytest.mark.slow  # learning runs over a grid of step sizes
def test_grid_scores_equal_separate_runs_and_diverged_cells_are_out(tmp_path):
    path = tmp_path / "lin.toml"
    path.write_text(CONFIG)
    cfg = config.load(path)
    # 1.0 * 2^j: 0.25 and 0.5 learn; 2^7 = 128 and 256 diverge on the linear system.
    res = tune.tune(cfg, "pgsd", {}, seeds=2, factors=[-2, -1, 7, 8], extend=0, seed=5, validate=0)
    rows = {alpha: (score, bad) for alpha, _, score, bad, _ in res["rows"]}
    assert rows[128.0][1] > 0 and rows[256.0][1] > 0 and not np.isfinite(rows[128.0][0])
    # 4 step sizes, 4 filling the gap -1..7 (1.6 octaves apart), 4 refined below the cap, one
    # of which (0.25) was tried already: 12 cells, 11 step sizes.
    assert len(rows) == 11 and res["cost"]["cells"] == 12 and res["cost"]["calls"] == 3
    assert res["cost"]["sim_steps"] == 12 * 2 * 100  # cells x seeds x steps
    for e in (0.6, 2.2, 3.8, 5.4):
        assert np.isclose(list(rows), 2.0**e, rtol=1e-9).any()
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    problem = experiment.build_problem(cfg)
    for alpha in (0.25, 0.5, res["alpha"]):
        method = config.MethodConfig("pgsd", alpha=alpha)
        result, _ = experiment.learn(problem, method, keys, cfg.steps)
        np.testing.assert_allclose(rows[alpha][0], result.cost.mean(), rtol=1e-5)
    # 2^0.6 does not diverge, but a seed ends worse off than without learning (alpha = 0, the
    # same noise): unstable too, from separate runs.
    wobbly = next(a for a in rows if np.isclose(a, 2.0**0.6))
    runs = [
        experiment.learn(problem, config.MethodConfig("pgsd", alpha=a), keys, cfg.steps)[0]
        for a in (wobbly, 0.0)
    ]
    assert not np.any(runs[0].diverged) and rows[wobbly][1] > 0
    assert np.any(np.mean(runs[0].cost, 1) > np.mean(runs[1].cost, 1))
    # The edge: the largest step size stable below the first diverged one; the choice is at
    # most half of it (margin 1 octave) and the lowest score there.
    ((_, edge, first_bad),) = res["edges"]
    assert rows[edge][1] == 0 and rows[first_bad][1] > 0
    assert not any(edge < a < first_bad for a in rows)
    stable = [a for a in rows if a <= edge / 2 * (1 + 1e-9)]
    assert res["alpha"] == min(stable, key=lambda a: rows[a][0])


def test_choice_rules_keep_their_stated_margin_below_the_first_divergence():
    tried = {0.0: (1.0, 0.5, 0), 1.0: (2.0, 0.3, 0), 2.0: (4.0, 0.2, 1), 3.0: (8.0, 0.1, 0)}
    assert step_choice.pick(tried, "next") == 0.0  # 2.0 diverged, 1.0 is next to it, 3.0 above it
    assert step_choice.pick(tried, "none") == 1.0
    assert step_choice.pick(tried, "octaves", 1.0) == 0.0  # edge 1.0: at most 2^-1 of it
    tried[0.5] = (2**0.5, 0.4, 0)
    assert step_choice.pick(tried, "octaves", 0.5) == 0.5
    assert step_choice.pick(tried, "octaves", 1.0) == 0.0
    assert step_choice.pick(tried, "octaves", 2.0) is None  # nothing 2 octaves below the edge
    assert step_choice.cap(tried, "octaves", 1.0) == 0.0 and step_choice.cap(tried, "next") == 0.5
    tried[2.0] = (4.0, 0.2, 0)
    assert step_choice.pick(tried) == 3.0  # nothing diverged: no edge, the lowest score wins
    assert step_choice.pick({0.0: (1.0, np.inf, 2)}) is None


def test_region_rule_keeps_the_margin_inside_each_stable_run():
    """The quadruped's pattern (measured, docs/usage/cli.md): a step too small to matter is
    unstable by noise, a band of unstable steps lies below a stable region, and the region ends
    in instability. "octaves" looks below the first unstable step only; "region" keeps the same
    margin below the top of every stable run."""
    bad_at = {-8.0, -3.0, -2.75, 1.5}
    score = {
        -8.0: 0.40,
        -7.0: 0.39,
        -6.0: 0.38,
        -5.0: 0.37,
        -4.0: 0.36,
        -3.0: 0.30,
        -2.75: 0.30,
        -2.0: 0.31,
        -1.0: 0.18,
        0.0: 0.22,
        1.0: 0.25,
        1.5: 0.9,
    }
    tried = {j: (2.0**j, sc, int(j in bad_at)) for j, sc in score.items()}
    assert step_choice.pick(tried, "octaves") is None  # the first step tried is unstable
    # runs: [-7..-4] (ended by -3: allows -7..-5), [-2..1] (ended by 1.5: allows -2..0)
    assert step_choice.allowed(tried, "region", 1.0) == [-7.0, -6.0, -5.0, -2.0, -1.0, 0.0]
    assert step_choice.pick(tried, "region", 1.0) == -1.0
    assert step_choice.pick(tried, "region", 2.5) == -2.0  # margin 2.5: -1 is too close to 1
    assert step_choice.cap(tried, "region", 1.0, at=-6.0) == -5.0
    assert step_choice.cap(tried, "region") == 0.0
    assert step_choice.edge(tried, "region", -1.0) == (1.0, 1.5)
    # where instability only grows with the step, "region" is "octaves"
    mono = {j: (2.0**j, 1.0 - 0.1 * j, int(j >= 2.0)) for j in np.arange(-3.0, 4.0)}
    for margin in (0.0, 1.0, 2.0):
        assert step_choice.pick(mono, "region", margin) == step_choice.pick(mono, "octaves", margin)
        assert step_choice.cap(mono, "region", margin) == step_choice.cap(mono, "octaves", margin)


def test_validation_backs_off_an_octave_until_every_fresh_seed_is_stable():
    """validated() on a stand-in learner: validation seed 2 diverges at alpha >= 1.5 and ends
    worse than alpha 0 at 0.75 <= alpha < 1.5, so from the choice 2.0 it backs off to the best
    allowed step at least an octave lower (1.0: still unstable), then to 0.5 (stable)."""

    def run(alphas, keys):
        a = np.asarray(alphas)[:, None, None] * np.ones((1, len(keys), 3))
        cost = 1.0 - 0.1 * a  # learning helps every seed ...
        cost[:, 2] += np.where((a[:, 2] >= 0.75) & (a[:, 2] < 1.5), 0.5, 0.0)  # ... but seed 2
        diverged = (np.asarray(alphas)[:, None] >= 1.5) & (np.arange(len(keys)) == 2)
        return cost, diverged

    tried = {j: (2.0**j, 1.0 - 0.1 * 2.0**j, 0) for j in (-2.0, -1.0, 0.0, 0.5, 1.0)}
    tried[2.0] = (4.0, np.inf, 3)
    keys = np.zeros((4, 2))
    best, checks = tune.validated(tried, 1.0, run, keys)
    assert best == -1.0
    assert [(a, b) for a, b, _ in checks] == [(2.0, 1), (1.0, 1), (0.5, 0)]
    assert checks[-1][2] == pytest.approx(1.0 - 0.05)
    with pytest.raises(ValueError, match="validate: no step size survived"):
        tune.validated({0.0: (1.0, 0.9, 0)}, 0.0, run, keys)
    with pytest.raises(ValueError, match="validate: expected a number of validation seeds"):
        tune.tune(None, "pgsd", {}, 5, [0, 1], 0, 0, validate=-1)


# s_{t+1} = B u_t (A = 0), open-loop features that are constant (period 1: phi = (0, 1, 1)),
# no noise: every window's states are B v with v = theta^T phi, and PGSD's update is
#   v <- v - alpha (phi^T phi) [c S^T Q (B v - s*) + R v],  c = (H + 1) / 2,
# a linear recurrence, stable iff |1 - alpha mu| < 1 for every eigenvalue mu of
# M = (phi^T phi) (c S^T Q B + R): alpha < 2 Re(mu) / |mu|^2.
LIMIT_CONFIG = """\
task = "linear"
seeds = 2
steps = 400
methods = ["pgsd"]

[env]
A = [[0.0, 0.0], [0.0, 0.0]]
B = [[0.1, -0.02], [0.03, -0.1]]
features = "time"
period = 1
noise_std = 0.0

[problem]
theta0 = [[0.0, 0.0], [0.5, -0.3], [0.5, 0.2]]
diverge_cost = 100.0

[method.pgsd]
alpha = 1.0
"""


def pgsd_stability_limit(B, S, Q, R, H: int, phi) -> float:
    """The closed form above, in NumPy."""
    B, S = np.asarray(B), np.asarray(S)
    M = float(np.dot(phi, phi)) * ((H + 1) / 2 * S.T @ np.diag(Q) @ B + np.diag(R))
    mu = np.linalg.eigvals(M)
    return float(np.min(2 * mu.real / np.abs(mu) ** 2))


@pytest.mark.slow  # a tuning run on the linear system
def test_tuned_step_is_the_stated_margin_below_the_closed_form_stability_limit(tmp_path):
    path = tmp_path / "limit.toml"
    path.write_text(LIMIT_CONFIG)
    cfg = config.load(path)
    problem = experiment.build_problem(cfg)
    S = np.asarray(problem.S)
    np.testing.assert_array_equal(S, [[1, 0], [0, -1]])  # the linear task's S: B's signs
    limit = pgsd_stability_limit(cfg.env.B, S, [1, 1], [0.01, 0.01], problem.H, [0, 1, 1])
    assert 2.5 < limit < 2.7  # about 2.61: the grid 2^j brackets it between 2 and 4
    res = tune.tune(cfg, "pgsd", {}, seeds=2, factors=range(-3, 4), extend=2, seed=0)
    ((_, edge, first_bad),) = res["edges"]
    # the tuner's divergences agree with the closed form, to the edge's 1/8 octave
    assert edge < limit < first_bad and first_bad / edge < 2**0.126
    # the choice: at most 2^-1 of the limit, and within the refinement's reach of it
    assert res["rule"] == "region" and res["margin"] == 1.0
    assert limit / 2 * 2**-0.25 < res["alpha"] <= limit / 2
    # validated on 20 fresh seeds (the default) without backing off: half the limit is stable
    ((alpha, unstable, _),) = res["validation"]
    assert alpha == res["alpha"] and unstable == 0 and res["cost"]["calls"] >= 4
    # the older rule ("next") would allow steps up to a grid point (here 1/8 octave) below it
    tried = {np.log2(a): (a, sc, bad) for a, _, sc, bad, _ in res["rows"]}
    assert 0.85 * limit < 2.0 ** step_choice.cap(tried, "next") < limit


@pytest.mark.slow  # learning runs over a grid of step sizes
def test_an_edge_optimum_extends_the_grid_and_the_choice_is_written(tmp_path, capsys):
    path = tmp_path / "lin.toml"
    path.write_text(CONFIG)
    # A grid far below the stable range: the best is at the top edge, so the grid grows upward.
    args = ["tune", str(path), "--method", "pgsd", "--seeds", "2", "--factors=-12,-11"]
    assert cli.main(args + ["--extend", "3", "--write"]) == 0
    out = capsys.readouterr().out
    assert "chosen for pgsd: alpha = " in out
    cfg = config.load(path)
    chosen = cfg.method["pgsd"].alpha
    assert chosen > 2.0**-11  # found beyond the first grid
    text = path.read_text()
    assert text.count("[method.pgsd]") == 1 and "# tune: `pgsd tune" in text
    assert cfg.method["pgsd"].optimizer == "sgd" and cfg.method["exact"].alpha == 2.0
    assert "# a linear test experiment" in text and "noise_std = 0.05" in text
    # Tuning again (around the new alpha) replaces the comment instead of stacking another.
    assert cli.main(args + ["--extend", "0", "--write"]) == 0
    assert path.read_text().count("# tune: `pgsd tune") == 1
    assert config.load(path).method["pgsd"].alpha < chosen  # the new grid is all below it


def test_tune_rejects_bad_input(tmp_path, capsys):
    path = tmp_path / "lin.toml"
    path.write_text(CONFIG)
    assert cli.main(["tune", str(path), "--method", "pgsd", "--grid", "sigma"]) == 2
    assert "--grid: expected NAME=V1,V2" in capsys.readouterr().err
    assert cli.main(["tune", str(path), "--method", "pgsd", "--grid", "sigma=0.1"]) == 2
    assert "unknown option(s) ['sigma']" in capsys.readouterr().err
    assert cli.main(["tune", str(path), "--method", "pgsd", "--factors", "0"]) == 2
    assert "--factors: expected at least 2 distinct exponents" in capsys.readouterr().err
    assert cli.main(["tune", str(path), "--method", "pgsd", "--seeds", "0"]) == 2
    assert "--seeds: expected a positive number of tuning seeds, got 0" in capsys.readouterr().err
    assert cli.main(["tune", str(path), "--method", "pgsd", "--margin", "-1"]) == 2
    assert "margin: expected a number of octaves >= 0, got -1.0" in capsys.readouterr().err
    cfg = config.load(path)
    with pytest.raises(ValueError, match=r"^factors: expected at least 2 distinct"):
        tune.tune(cfg, "pgsd", {}, seeds=2, factors=[1, 1], extend=0, seed=0)
    with pytest.raises(ValueError, match=r"^seeds: expected a positive number"):
        tune.tune(cfg, "pgsd", {}, seeds=0, factors=[0, 1], extend=0, seed=0)


def test_worse_than_alpha_zero_counts_beyond_the_tolerance_only():
    """scores(): two seeds, three step sizes; seed 1 ends 1%, 10% and 0% above its own cost
    without learning (the reference). At worse_tol 0 any excess is unstable; at 0.05 only the
    10% one; a diverged seed is unstable at any tolerance. Scores are means of the rest."""
    reference = np.array([[2.0, 2.0], [1.0, 1.0]])  # (seeds, T): means 2 and 1
    cost = np.array(
        [
            [[1.0, 1.0], [1.01, 1.01]],  # seed 1 1% worse than alpha 0
            [[1.0, 1.0], [1.1, 1.1]],  # 10% worse
            [[1.0, 1.0], [0.5, 0.5]],  # better
        ]
    )
    diverged = np.array([[False, False], [False, False], [True, False]])
    score, n_bad = tune.scores(cost, diverged, reference)
    assert n_bad.tolist() == [1, 1, 1] and np.all(np.isinf(score))
    score, n_bad = tune.scores(cost, diverged, reference, worse_tol=0.05)
    assert n_bad.tolist() == [0, 1, 1]
    assert score[0] == pytest.approx((1.0 + 1.01) / 2) and np.isinf(score[1:]).all()
    with pytest.raises(ValueError, match="worse_tol: expected a fraction >= 0"):
        tune.tune(None, "pgsd", {}, 5, [0, 1], 0, 0, worse_tol=-0.1)
