"""`pgsd tune`: one compiled learner over a grid of step sizes equals separate runs; the choice
is the lowest mean cost with no diverged seed, bracketed, and written back into the config."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from pgsd_jax import cli
from pgsd_jax.experiments import config, experiment, tune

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
    res = tune.tune(cfg, "pgsd", {}, seeds=2, factors=[-2, -1, 7, 8], extend=0, seed=5)
    rows = {alpha: (score, bad) for alpha, _, score, bad, _ in res["rows"]}
    assert rows[128.0][1] > 0 and rows[256.0][1] > 0 and not np.isfinite(rows[128.0][0])
    assert len(rows) == 8  # 4 step sizes, then 4 more in quarter octaves around the best
    keys = jax.random.split(jax.random.PRNGKey(5), 2)
    problem = experiment.build_problem(cfg)
    for alpha in (0.25, 0.5, res["alpha"]):
        method = config.MethodConfig("pgsd", alpha=alpha)
        result, _ = experiment.learn(problem, method, keys, cfg.steps)
        np.testing.assert_allclose(rows[alpha][0], result.cost.mean(), rtol=1e-5)
    # Refined around 0.5 (the best below the first divergence, 128); stable: below 128, less
    # the largest of those.
    for a in (0.5 * 2**0.375, 0.5 * 2**-0.375):  # 4 step sizes: offsets of 1/8 and 3/8 octave
        assert np.isclose(list(rows), a, rtol=1e-9).any()
    stable = sorted(a for a in rows if a < 128.0)[:-1]
    assert res["alpha"] == min(stable, key=lambda a: rows[a][0])


def test_stable_step_sizes_stay_a_grid_point_below_the_first_divergence():
    tried = {0.0: (1.0, 0.5, 0), 1.0: (2.0, 0.3, 0), 2.0: (4.0, 0.2, 1), 3.0: (8.0, 0.1, 0)}
    assert tune.pick(tried) == 0.0  # 2.0 diverged, 1.0 is next to it, 3.0 is above it
    tried[2.0] = (4.0, 0.2, 0)
    assert tune.pick(tried) == 3.0  # nothing diverged: the lowest score wins
    assert tune.pick({0.0: (1.0, np.inf, 2)}) is None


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
