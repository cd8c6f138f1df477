"""The baselines on the arm end to end: `pgsd run` with the exact gradient, REINFORCE, finite
differences and LQR writes the core's result keys, the paper's Fig. 4 and 5 and summary.md. (The
run is on the arm written in JAX, tests/conftest.py's ARM_CLI_BACKEND: the MJX arm's dynamics,
checked in tests/test_arm.py, compiled in a fraction of the time.)"""

from __future__ import annotations

import json

import matplotlib.pyplot as plt
import numpy as np
import pytest
from conftest import ARM_METHODS, ARM_SEEDS, ARM_STEPS, background, start_arm_cli

from pgsd_jax import files
from pgsd_jax.plotting import paper

METHODS = ARM_METHODS  # pgsd, exact, reinforce, reinforce_noreset, finite_diff, lqr


@pytest.mark.slow
@background(start_arm_cli)  # the run is a subprocess beside the other tests
def test_pgsd_run_with_the_baselines_writes_figures_and_summary(arm_cli_run):
    out, _ = arm_cli_run  # one `pgsd run` with every method (tests/conftest.py)
    seeds, steps = ARM_SEEDS, ARM_STEPS  # 4 seeds, 300 steps
    results = files.load_npz(out / "results.npz")
    meta = json.loads((out / "meta.json").read_text())
    for m in METHODS:
        assert results[f"{m}_cost"].shape == (seeds, steps)
        assert results[f"{m}_diverged"].shape == (seeds,)
        assert results[f"{m}_eval_cost"].shape == (seeds,)
        assert results[f"{m}_xy"].shape == (seeds, steps, 2)
        assert results[f"{m}_theta_hist"].shape[:1] == (seeds,)
    assert results["pgsd_theta"].shape == (seeds, 7, 2)
    T = 500  # the plan covers the run and the 500-step evaluation pass
    assert results["lqr_theta"].shape == (seeds, T, 4 + 1, 2)
    H = 5
    K = meta["config"]["method"]["reinforce"]["options"]["K"]
    assert meta["steps_per_update"] == {
        "pgsd": H,
        "reinforce": (1 + K) * H,
        "reinforce_noreset": H,
        "exact": H,
        "finite_diff": (1 + 2 * 14) * H,
        "lqr": H,
    }
    assert meta["n_params"] == {"pgsd": 14, "exact": 14, "reinforce": 14, "reinforce_noreset": 14,
                                "finite_diff": 14, "lqr": T * 2 * (4 + 1)}  # fmt: skip
    # LQR on the model it linearised: far below the initial PD controller (noise floor).
    assert np.all(results["lqr_eval_cost"] < 0.01 * results["pd_eval_cost"])
    assert not results["lqr_diverged"].any()
    # Every learner beats the PD start it began from (evaluation pass after learning, mean
    # over seeds), as LQR does; none diverged.
    pd = np.mean(results["pd_eval_cost"])
    for m in METHODS:
        assert not results[f"{m}_diverged"].any(), m
        assert np.mean(results[f"{m}_eval_cost"]) < pd, (m, np.mean(results[f"{m}_eval_cost"]), pd)
    # The figures draw results.npz: each curve is the seed mean of 20-step bin means, computed
    # here by hand, and the PD line is the evaluation's mean.
    for png, methods in (("fig4.png", paper.FIG4), ("fig5.png", paper.FIG5)):
        assert (out / png).stat().st_size > 10_000
        fig = paper.figure(results, methods, "")
        lines = {ln.get_label().split(" (")[0]: ln for ln in fig.axes[0].get_lines()}
        for m in methods:
            by_hand = results[f"{m}_cost"].reshape(seeds, -1, paper.BIN).mean(axis=2).mean(axis=0)
            np.testing.assert_allclose(lines[m].get_ydata(), by_hand, rtol=1e-6, err_msg=m)
            np.testing.assert_allclose(
                lines[m].get_xdata(), (np.arange(steps // paper.BIN) + 0.5) * paper.BIN
            )
        assert lines["initial PD"].get_ydata()[0] == pytest.approx(pd)
        plt.close(fig)
    summary = (out / "summary.md").read_text()
    for m in METHODS:
        assert f"| {m} |" in summary
