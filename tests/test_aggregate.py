"""Aggregates over tasks and seeds (pgsd_jax.analysis.aggregate, rliable) against numbers
computed by hand, the speed columns of the run summary and of `pgsd table`, and the store-level
`pgsd table --aggregate` on a store written here (no learning runs)."""

from __future__ import annotations

import numpy as np
import pytest

from pgsd_jax import summaries
from pgsd_jax.analysis import aggregate as agg
from pgsd_jax.experiments.sweeps import over_tasks, table
from pgsd_jax.experiments.sweeps.store import Store, config_hash, done_record

# -- scores --------------------------------------------------------------------------------


def test_scores_run_from_the_pd_start_to_the_best_method_and_diverged_seeds_score_the_floor():
    pd, best = 1.0, 0.2
    final = np.array([0.2, 1.0, 0.6, 0.1, np.nan, 5.0, np.inf])
    x, diverged = agg.normalised_scores(final, pd, best)
    # (1 - c) / 0.8 by hand; 5.0 gives -5, clipped to the floor -1; NaN and inf diverged.
    np.testing.assert_allclose(x, [1.0, 0.0, 0.5, 1.125, -1.0, -1.0, -1.0])
    np.testing.assert_array_equal(diverged, [0, 0, 0, 0, 1, 0, 1])
    with pytest.raises(ValueError, match="best: expected the best method's final cost below"):
        agg.normalised_scores(final, 0.2, 0.3)


def test_scores_are_checked_and_nan_is_reported_as_diverged_not_dropped():
    ok = np.zeros((3, 2))
    nan = ok.copy()
    nan[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"scores\['b'\]: 1 NaN or infinite entries at "
                       r"\(seed, task\) \[\(1, 0\)\].*diverged"):  # fmt: skip
        agg.iqm_ci({"a": ok, "b": nan})
    with pytest.raises(ValueError, match="at least 2 method"):
        agg.improvement_table({"a": ok})
    with pytest.raises(ValueError, match="at least 1 method"):
        agg.iqm_ci({})
    with pytest.raises(ValueError, match=r"scores\['a'\]: expected shape \(seeds, tasks\)"):
        agg.iqm_ci({"a": np.zeros(3)})
    with pytest.raises(ValueError, match=r"scores\['a'\]: expected shape .* at least 2 seeds"):
        agg.iqm_ci({"a": np.zeros((1, 2))})  # one seed: no interval
    with pytest.raises(ValueError, match=r"scores\['b'\]: expected 2 tasks"):
        agg.iqm_ci({"a": ok, "b": np.zeros((3, 3))})
    with pytest.raises(ValueError, match="reps: expected a positive number"):
        agg.iqm_ci({"a": ok}, reps=0)


# -- IQM -----------------------------------------------------------------------------------

# 4 seeds x 3 tasks: 12 scores, so the IQM drops the 3 lowest and the 3 highest.
X = np.array(
    [
        [0.10, 0.90, 0.55],
        [-1.00, 0.80, 0.60],
        [0.40, 1.30, 0.20],
        [0.70, 0.35, 3.00],
    ]
)


def _stratified_bootstrap(x, stat, reps, rng):
    """Resample the seeds of each task (column) with replacement, independently per task."""
    n, m = x.shape
    out = np.empty(reps)
    for r in range(reps):
        idx = rng.integers(0, n, size=(n, m))
        out[r] = stat(np.take_along_axis(x, idx, axis=0))
    return out


def test_iqm_is_the_mean_of_the_middle_half_and_its_interval_is_the_stratified_bootstrap():
    middle = np.sort(X.ravel())[3:9]  # 0.35 0.40 0.55 0.60 0.70 0.80
    by_hand = middle.mean()
    assert by_hand == pytest.approx(3.40 / 6)
    assert agg.iqm(X) == pytest.approx(by_hand)
    point, lo, hi = agg.iqm_ci({"m": X}, reps=4000, seed=1)["m"]
    assert point == pytest.approx(by_hand)
    assert lo < by_hand < hi
    # The same interval from a bootstrap written here (another generator): the 2.5% and 97.5%
    # percentiles of the resampled IQM agree within Monte Carlo error (about 2% of the width).
    iqm = lambda x: np.mean(np.sort(x.ravel())[3:9])  # noqa: E731
    boot = _stratified_bootstrap(X, iqm, 4000, np.random.default_rng(7))
    ref_lo, ref_hi = np.percentile(boot, [2.5, 97.5])
    width = ref_hi - ref_lo
    assert abs(lo - ref_lo) < 0.1 * width and abs(hi - ref_hi) < 0.1 * width
    # Over seeds and tasks the interval is at least as wide here (three tasks resampled too).
    _, tlo, thi = agg.iqm_ci({"m": X}, reps=4000, seed=1, task_bootstrap=True)["m"]
    assert thi - tlo > 0.9 * (hi - lo)


def test_bootstrap_is_reproducible_and_leaves_numpys_global_generator_alone():
    np.random.seed(123)
    expected_next = np.random.random()
    np.random.seed(123)
    a = agg.iqm_ci({"m": X}, reps=300, seed=5)
    assert np.random.random() == expected_next  # the caller's global stream is untouched
    assert agg.iqm_ci({"m": X}, reps=300, seed=5) == a
    assert agg.iqm_ci({"m": X}, reps=300, seed=6) != a


# -- probability of improvement --------------------------------------------------------------


def test_probability_of_improvement_counts_pairs_of_seeds_by_hand():
    x = np.array([[0.1, 1.0], [0.5, 1.0], [0.9, 1.0]])  # 3 seeds x 2 tasks
    y = np.array([[0.2, 0.0], [0.5, 0.0], [0.6, 0.0], [1.0, 2.0]])  # 4 seeds
    # Task 0: 0.1 beats none; 0.5 beats 0.2 and ties 0.5 (1 + 0.5); 0.9 beats 0.2, 0.5, 0.6 (3):
    # 4.5 of 12 pairs. Task 1: each 1.0 beats the three 0.0: 9 of 12. Mean (0.375 + 0.75) / 2.
    assert agg.probability_of_improvement(x, y) == pytest.approx(0.5625)
    assert agg.probability_of_improvement(y, x) == pytest.approx(0.4375)
    assert agg.probability_of_improvement(x, x) == pytest.approx(0.5)
    table = agg.improvement_table({"x": x, "y": y}, reps=500, seed=0)
    p, lo, hi = table[("x", "y")]
    assert p == pytest.approx(0.5625) and lo <= p <= hi and lo < hi
    q, qlo, qhi = table[("y", "x")]
    assert (q, qlo, qhi) == pytest.approx((1 - p, 1 - hi, 1 - lo))


def test_the_bootstraps_pair_count_is_rliables_mann_whitney_metric():
    from rliable import metrics

    rng = np.random.default_rng(3)
    x = np.round(rng.normal(size=(7, 4)), 1)  # rounded: ties within and across methods
    y = np.round(rng.normal(0.3, 1.0, size=(5, 4)), 1)
    assert agg._improvement(x, y)[0] == pytest.approx(metrics.probability_of_improvement(x, y))


# -- performance profile ----------------------------------------------------------------------


def test_performance_profile_is_the_fraction_of_runs_above_each_threshold():
    taus = np.array([-2.0, 0.0, 0.5, 0.75, 3.0])
    t, profiles, bands = agg.performance_profile({"m": X, "n": X - 0.5}, taus, reps=300)
    np.testing.assert_array_equal(t, taus)
    # X's 12 entries above -2, 0, 0.5, 0.75, 3: 12, 11, 7, 4, 0 by counting.
    np.testing.assert_allclose(profiles["m"], np.array([12, 11, 7, 4, 0]) / 12)
    # X - 0.5 above them: X above -1.5, 0.5, 1, 1.25, 3.5: 12, 7, 2, 2, 0.
    np.testing.assert_allclose(profiles["n"], np.array([12, 7, 2, 2, 0]) / 12)
    assert bands["m"].shape == (2, 5)
    assert np.all(bands["m"][0] <= profiles["m"] + 1e-12)
    assert np.all(profiles["m"] <= bands["m"][1] + 1e-12)


# -- the run summary (pgsd run) ---------------------------------------------------------------


def _curve(bin_means, width=20):
    return np.repeat(np.asarray(bin_means, np.float64), width)


def test_run_summary_times_every_method_to_twice_the_best_final_cost():
    # Two seeds per method; last pass = the last 20 steps (one bin).
    pgsd = np.stack([_curve([4, 1, 0.3, 0.1, 0.1]), _curve([4, 2, 0.25, 0.1, 0.1])])
    exact = np.stack([_curve([4, 3, 1, 0.5, 0.3]), _curve([4, 4, 4, 4, 4])])
    results = {
        "pd_eval_cost": np.full(2, 4.0),
        "pgsd_cost": pgsd,
        "pgsd_diverged": np.zeros(2, bool),
        "exact_cost": exact,
        "exact_diverged": np.zeros(2, bool),
        "lqr_cost": np.full((2, 100), 1e-4),  # a controller: far below, from the first step
        "lqr_diverged": np.zeros(2, bool),
    }
    meta = {
        "config": {"methods": ["pgsd", "exact", "lqr"],
                   "method": {"pgsd": {"alpha": 1.0}, "exact": {"alpha": 1.0}, "lqr": {}}},
        "wall_time_s": {"pgsd": 1.0, "exact": 2.0, "lqr": 0.5},
    }  # fmt: skip
    # Best final: pgsd 0.1, so the target is 0.2. pgsd: both seeds below from bin 3 (bin 2 is
    # 0.3 and 0.25): step 60. exact never gets below 0.2 (its last bins are 0.3 and 4). lqr, a
    # controller, is timed (0) but does not set the target (2e-4 would leave every learner n/a).
    assert summaries.target_methods(meta) == ["pgsd", "exact"]
    assert summaries.run_target(results, ["pgsd", "exact"], 20) == pytest.approx(0.2)
    lines = summaries.summary_table(results, meta, 20)
    assert "steps to target 2.000e-01" in lines[0] and "mean cost over the run" in lines[0]
    pgsd_row, exact_row = lines[2].split(" | "), lines[3].split(" | ")
    assert pgsd_row[3] == "60 (60..60)"
    assert exact_row[3] == "n/a: 2 of 2"
    assert lines[4].split(" | ")[3] == "0 (0..0)"
    auc = (5.5 / 5 + 6.45 / 5) / 2  # the mean of each seed's bin means, then over seeds
    assert pgsd_row[4].startswith(f"{auc:.3e}")


# -- the store: pgsd table and pgsd table --aggregate -----------------------------------------


def _write_cell(store, name, task, method, cost, diverged=None, pd=None, alpha=1.0, axes=None):
    cost = np.asarray(cost, np.float64)
    seeds, steps = cost.shape
    diverged = np.zeros(seeds, bool) if diverged is None else np.asarray(diverged, bool)
    config = {
        "task": task,
        "seeds": seeds,
        "steps": steps,
        "seed": 0,
        "methods": [method],
        "method": {method: {"alpha": alpha, "optimizer": "sgd"}},
        "env": {"period": steps},
        "problem": {},
    }
    arrays = {f"{method}_cost": np.where(diverged[:, None], np.nan, cost),
              f"{method}_diverged": diverged}  # fmt: skip
    if pd is not None:
        arrays["pd_eval_cost"] = np.full(seeds, float(pd))
    h = config_hash(config)
    meta = {"config": config, "seeds": seeds, "diverged": int(diverged.sum()), "wall_s": 1.0}
    store.write(h, arrays, meta)
    store.log(done_record(h, name, axes or {"method": method, "task": task}, meta))
    return h


def _flat(values, steps=40):
    """Seeds whose every step costs ``values[i]``: final cost (period = steps) = values[i]."""
    return np.repeat(np.asarray(values, np.float64)[:, None], steps, axis=1)


@pytest.fixture()
def two_task_store(tmp_path):
    store = Store(tmp_path / "store")
    # Task a: PD 1.0; pgsd seeds 0.2, 0.4, 0.3 (mean 0.3, best), exact 0.65, 0.475, 1.0 + one
    # diverged seed. Task b: PD 2.0; exact best (mean 0.5), pgsd 1.25 for all.
    _write_cell(store, "pgsd a", "a", "pgsd", _flat([0.2, 0.4, 0.3, 0.3]), pd=1.0)
    _write_cell(store, "exact a", "a", "exact", _flat([0.65, 0.475, 1.0, 9.9]),
                diverged=[0, 0, 0, 1], pd=1.0)  # fmt: skip
    _write_cell(store, "pgsd b", "b", "pgsd", _flat([1.25] * 4), pd=2.0)
    _write_cell(store, "exact b", "b", "exact", _flat([0.5, 0.4, 0.6, 0.5]), pd=2.0)
    return store


def test_aggregate_scores_a_store_by_hand(two_task_store):
    a = over_tasks.aggregate(two_task_store.root, reps=200)
    assert a.tasks == ["a", "b"] and a.methods == ["pgsd", "exact"]
    assert a.pd == {"a": 1.0, "b": 2.0}
    assert a.best["a"] == ("pgsd", pytest.approx(0.3)) and a.best["b"] == ("exact", 0.5)
    # Task a: (1 - c) / 0.7; task b: (2 - c) / 1.5; the diverged seed scores -1.
    s = a.summary.scores
    np.testing.assert_allclose(s["pgsd"][:, 0], (1 - np.array([0.2, 0.4, 0.3, 0.3])) / 0.7)
    np.testing.assert_allclose(s["exact"][:, 0], [0.5, 0.75, 0.0, -1.0])
    np.testing.assert_allclose(s["pgsd"][:, 1], [0.5] * 4)
    np.testing.assert_allclose(s["exact"][:, 1], (2 - np.array([0.5, 0.4, 0.6, 0.5])) / 1.5)
    np.testing.assert_array_equal(a.summary.diverged["exact"], [1, 0])
    # exact's 8 scores sorted: -1, 0, [0.5, 0.75, 14/15, 1], 1, 16/15: the IQM is the mean of
    # the middle 4; pgsd's: 0.5 x 4, [6/7, 1, 1, 8/7].
    exact_iqm = np.mean([0.5, 0.75, 14 / 15, 1])
    assert a.summary.iqm["exact"][0] == pytest.approx(exact_iqm)
    assert a.summary.iqm["pgsd"][0] == pytest.approx(np.mean([0.5, 0.5, 6 / 7, 1]))
    # P(pgsd > exact): task a, pgsd's 8/7, 6/7, 1, 1 beat every one of exact's 0.5, 0.75, 0, -1
    # (1); task b, pgsd's 0.5 is below every one of exact's 1, 16/15, 14/15, 1 (0): mean 0.5.
    assert a.summary.improvement[("pgsd", "exact")][0] == pytest.approx(0.5)
    text = over_tasks.aggregate_text(a)
    assert f"exact   {exact_iqm:.3f}" in text
    assert "1/8" in text  # exact's diverged seed is shown, not dropped


def test_aggregate_refuses_what_it_cannot_compare(two_task_store, tmp_path):
    root = two_task_store.root
    with pytest.raises(ValueError, match="method: an aggregate compares methods.*'pgsd'"):
        over_tasks.aggregate(root, {"method": "pgsd"})
    _write_cell(two_task_store, "finite_diff a", "a", "finite_diff", _flat([0.5] * 4), pd=1.0)
    with pytest.raises(ValueError, match=r"task: 'b' has no cell of \['finite_diff'\]"):
        over_tasks.aggregate(root)
    other = Store(tmp_path / "no_pd")
    _write_cell(other, "pgsd a", "a", "pgsd", _flat([0.2, 0.3]))
    _write_cell(other, "exact a", "a", "exact", _flat([0.4, 0.3]))
    with pytest.raises(ValueError, match="task 'a': no cell holds pd_eval_cost"):
        over_tasks.aggregate(other.root)
    twice = Store(tmp_path / "twice")
    _write_cell(twice, "pgsd a", "a", "pgsd", _flat([0.2, 0.3]), pd=1.0)
    _write_cell(twice, "pgsd a alpha 2", "a", "pgsd", _flat([0.2, 0.3]), pd=1.0, alpha=2.0)
    _write_cell(twice, "exact a", "a", "exact", _flat([0.4, 0.3]), pd=1.0)
    with pytest.raises(ValueError, match=r"2 cells of 'pgsd'.*differing in \['alpha'\]"):
        over_tasks.aggregate(twice.root)
    single = Store(tmp_path / "single")
    _write_cell(single, "pgsd a", "a", "pgsd", _flat([0.2]), pd=1.0)
    _write_cell(single, "exact a", "a", "exact", _flat([0.4]), pd=1.0)
    with pytest.raises(ValueError, match="seeds: the aggregate's bootstrap needs at least 2"):
        over_tasks.aggregate(single.root)
    worse = Store(tmp_path / "worse")
    _write_cell(worse, "pgsd a", "a", "pgsd", _flat([1.2, 1.3]), pd=1.0)
    _write_cell(worse, "exact a", "a", "exact", _flat([1.4, 1.3]), pd=1.0)
    with pytest.raises(ValueError, match="task 'a': best: expected the best method's final"):
        over_tasks.aggregate(worse.root)


def test_aggregate_uses_the_fewest_seeds_of_any_cell_and_says_so(tmp_path):
    store = Store(tmp_path / "s")
    _write_cell(store, "pgsd a", "a", "pgsd", _flat([0.2, 0.4, 0.3, 0.3]), pd=1.0)
    _write_cell(store, "exact a", "a", "exact", _flat([0.5, 0.6, 0.7, 0.8]), pd=1.0)
    _write_cell(store, "pgsd b", "b", "pgsd", _flat([0.2, 0.4]), pd=1.0)
    _write_cell(store, "exact b", "b", "exact", _flat([0.5, 0.6]), pd=1.0)
    a = over_tasks.aggregate(store.root, reps=100)
    assert a.used == 2 and a.seeds == {"a": [4], "b": [2]}
    assert a.summary.scores["pgsd"].shape == (2, 2)
    # Task a's best uses all four seeds (0.3); the matrix keeps seeds 0 and 1.
    np.testing.assert_allclose(a.summary.scores["pgsd"][:, 0], [0.8 / 0.7, 0.6 / 0.7])
    assert "cells have [4]; first 2 used" in over_tasks.aggregate_text(a)


def test_table_times_each_cell_to_its_tasks_target(tmp_path):
    store = Store(tmp_path / "t")
    fast = np.stack([_curve([3, 0.5, 0.1, 0.1]), _curve([3, 3, 0.1, 0.1])])
    slow = np.stack([_curve([3, 3, 3, 0.15]), _curve([3, 0.15, 3, 3])])
    _write_cell(store, "fast", "a", "pgsd", fast, pd=3.0)
    _write_cell(store, "slow", "a", "exact", slow, pd=3.0)
    _write_cell(store, "lqr", "a", "lqr", _flat([0.01, 0.01], 80), pd=3.0, alpha=None)
    rows = {r["cell"]: r for r in table.table_rows(store.root)}
    # Best final cost (the whole 80-step run is the pass: period = steps): fast's mean
    # (0.925 + 1.55) / 2 = 1.2375; target 2.475. fast: below from bins 1 and 2 (steps 20, 40);
    # slow: seed 0 from bin 3 (60), seed 1 above again at the end: n/a.
    assert rows["fast"]["target"] == pytest.approx(2.475)
    assert rows["fast"]["to_target"] == pytest.approx(30.0) and rows["fast"]["never"] == 0
    assert rows["slow"]["to_target"] == pytest.approx(60.0) and rows["slow"]["never"] == 1
    assert rows["fast"]["auc"] == pytest.approx(fast.mean())
    assert rows["lqr"]["target"] == pytest.approx(2.475) and rows["lqr"]["to_target"] == 0.0
    text = table.table(store.root)
    assert "steps to target" in text and "1/2" in text and "a: 2.475e+00" in text


def test_the_table_command_with_aggregate(two_task_store, tmp_path, capsys):
    from pgsd_jax import cli

    figure = tmp_path / "profile.png"
    argv = ["table", str(two_task_store.root), "--aggregate", "--reps", "200", "--figure"]
    assert cli.main([*argv, str(figure)]) == 0
    out = capsys.readouterr().out
    assert "IQM" in out and "P(row > col)" in out and str(figure) in out
    assert figure.stat().st_size > 10_000
    assert cli.main([*argv, str(figure), "--where", "method=pgsd"]) == 2
    assert "an aggregate compares methods" in capsys.readouterr().err
