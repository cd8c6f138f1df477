"""`pgsd suggest-s`: candidates from horizon-summed Jacobians (checked against closed forms of
linear systems), the arm's failure mode of the per-row rule, and validation by learning on the
linear system, where the candidate from the Jacobians is sign(B) and ranks first."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pgsd_jax import cli, stats
from pgsd_jax.analysis import sign_candidates


def open_loop_jacobians(A, B, H: int) -> np.ndarray:
    """ds_du (H, n, H, m) of s_{t+1} = A s_t + B u_t with state-free controls: d s_t'/d u_t =
    A^(t'-t-1) B for t' > t."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    n, m = B.shape
    J = np.zeros((H, n, H, m))
    for tp in range(1, H + 1):
        for t in range(tp):
            J[tp - 1, :, t, :] = np.linalg.matrix_power(A, tp - t - 1) @ B
    return J


def test_horizon_sum_not_the_one_step_jacobian_decides_the_sign():
    # s0 integrates s1 (A[0, 1] = 0.5) and u1 drives s1: over the horizon u1 moves s0 more
    # than u0 does, although B alone says u0 (0.1 > 0.09).
    A = [[1.0, 0.5], [0.0, 1.0]]
    B = [[0.1, 0.09], [0.0, 0.1]]
    H = 5
    J = open_loop_jacobians(A, B, H)
    summed = (
        sum(
            np.linalg.matrix_power(np.asarray(A), L - 1) @ np.asarray(B) * (H - L + 1)
            for L in range(1, H + 1)
        )
        / H
    )  # lag L occurs for H - L + 1 control times t
    np.testing.assert_allclose(sign_candidates.horizon_jacobians(J), summed, rtol=1e-12)
    # by hand: A^k B row 0 = [0.1, 0.09 + 0.05 k]; sum_L (H - L + 1) / H = 3, with k = L - 1: 4
    np.testing.assert_allclose(summed[0], [0.1 * 3, 0.09 * 3 + 0.05 * 4], rtol=1e-12)
    cands, _ = sign_candidates.jacobian_candidates(J, rows=[True, True])
    np.testing.assert_array_equal(cands["rows"], [[0, 1], [0, 1]])  # not sign-dominant of B
    np.testing.assert_array_equal(cands["assignment"], [[1, 0], [0, 1]])  # each control a row
    np.testing.assert_array_equal(cands["signs"], [[1, 1], [0, 1]])  # 0.1 / 0.19 >= 0.5


def test_arm_like_coupling_row_rule_leaves_a_control_out_and_goes_uphill():
    # The arm's horizon-summed Jacobian on the joint angles (pgsd suggest-s, configs/arm.toml):
    # the elbow torque moves the shoulder more (0.00073) than the shoulder torque (0.00067).
    M = np.array([[0.00067, -0.00073], [-0.001, 0.003]])
    J = np.zeros((1, 4, 1, 2))
    J[0, :2, 0] = M
    J[0, 2:, 0] = 30 * M  # velocity rows: not weighed
    rows = np.array([True, True, False, False])
    cands, msgs = sign_candidates.jacobian_candidates(J, rows)
    assert any(m.startswith("u[0]: no state the cost weighs has its sign") for m in msgs)
    np.testing.assert_array_equal(cands["rows"][:2], [[0, -1], [0, 1]])
    np.testing.assert_array_equal(cands["assignment"][:2], [[1, 0], [0, 1]])
    np.testing.assert_array_equal(cands["signs"][:2], [[1, -1], [0, 1]])
    # sym(S_C M^T) for the row rule: [[b, -(b+c)/2], [., c]], det = -(b - c)^2 / 4 < 0.
    assert sign_candidates.descent_fraction(J, cands["rows"], rows) == 0.0
    assert (
        sign_candidates.descent_fraction(J, cands["assignment"], rows) == 1.0
    )  # M^T's sym part is PD
    b, c = 0.00073, 0.003
    lam = np.linalg.eigvalsh([[b, -(b + c) / 2], [-(b + c) / 2, c]])
    assert lam[0] < 0 < lam[1]


def test_merge_and_rank_by_hand():
    a, b = np.eye(2), -np.eye(2)
    merged = sign_candidates.merge(
        [
            ("jacobian", "rows", a),
            ("probe", "rows", a),
            ("probe", "x", b),
            ("user", "given", np.zeros((2, 2))),
        ]
    )
    assert [c.sources for c in merged] == [("jacobian", "probe"), ("probe",)]
    T = 8  # final cost: mean of the last 2 steps
    cost = np.ones((2, 2, 3, T))
    cost[0, 0, :, -2:] = [[0.2, 0.4], [0.3, 0.5], [0.1, 0.3]]  # 0.3, 0.4, 0.2
    cost[0, 1, :, -2:] = 0.05
    diverged = np.zeros((2, 2, 3), bool)
    diverged[0, 1, 0] = True  # the larger step is faster but lost a seed
    cost[0, 1, 0] = np.nan
    diverged[1, :, 1] = True
    ranked, order = sign_candidates.rank(
        cost, diverged, np.array([1.0, 2.0]), baseline=np.full(3, 1.0)
    )
    assert ranked[0].alpha == 1.0 and ranked[0].diverged == 0 and ranked[0].learned
    np.testing.assert_allclose(ranked[0].cost, 0.3)
    np.testing.assert_allclose(ranked[0].ci, stats.mean_ci(np.array([0.3, 0.4, 0.2]))[1:])
    assert ranked[1].diverged == 1 and not ranked[1].learned
    assert order.tolist() == [0, 1]
    assert "diverged on 1/3 seeds" in sign_candidates.why_none_learned(ranked[1:], np.ones(3), 3)


def test_learned_candidates_tied_in_cost_go_by_descent():
    cost = np.ones((3, 1, 4, 4))
    cost[0, 0, :, -1] = [0.30, 0.32, 0.31, 0.29]  # cheapest, never a descent direction
    cost[1, 0, :, -1] = [0.31, 0.33, 0.32, 0.30]  # CI overlaps it, always descent
    cost[2, 0, :, -1] = [0.60, 0.61, 0.62, 0.60]  # learned, clearly dearer
    div = np.zeros((3, 1, 4), bool)
    ranked, order = sign_candidates.rank(cost, div, np.ones(1), np.ones(4), descent=[0.2, 1.0, 1.0])
    assert all(r.learned for r in ranked) and ranked[0].cost < ranked[1].cost
    assert order.tolist() == [1, 0, 2]
    assert sign_candidates.rank(cost, div, np.ones(1), np.ones(4))[1].tolist() == [0, 1, 2]


LINEAR = """\
task = "linear"
seeds = 1
steps = 100
methods = ["pgsd"]

[env]
A = [[0.0, 0.0], [0.0, 0.0]]
B = [[0.1, -0.02], [0.03, -0.1]]
features = "time"
noise_std = 0.05

[problem]
S = [[1, 1], [1, 1]]    # a poor S the suggestion has to beat
theta0 = [[0.0, 0.0], [0.0, 0.0], [0.4, 0.3]]

[method.pgsd]
alpha = 1.0
"""


@pytest.mark.slow  # Jacobians, probes and one validation run (3 compiles)
def test_suggest_s_on_the_linear_system_ranks_sign_b_first(tmp_path, capsys):
    path = tmp_path / "lin.toml"
    path.write_text(LINEAR)
    out = tmp_path / "s"
    args = ["suggest-s", str(path), "--windows", "2", "--tune-seeds", "3", "--out", str(out)]
    flipped = "[[-1, 0], [0, 1]]"
    assert cli.main(args + ["--candidate", flipped]) == 0
    r = json.loads((out / "suggest_s.json").read_text())
    B = np.array([[0.1, -0.02], [0.03, -0.1]])
    dominant = np.zeros_like(B)
    dominant[[0, 1], np.abs(B).argmax(1)] = np.sign(B[[0, 1], np.abs(B).argmax(1)])
    top = r["candidates"][0]
    np.testing.assert_array_equal(top["S"], dominant)  # [[1, 0], [0, -1]]
    assert set(top["sources"]) == {"jacobian", "probe"} and top["source"] == "jacobian"
    assert top["learned"] and top["diverged"] == 0 and top["ci"][0] <= top["cost"] <= top["ci"][1]
    costs = [c["cost"] for c in r["candidates"]]
    assert costs[0] < r["initial"]["cost"]
    assert top["cost"] < r["reference"]["cost"] or r["reference"]["diverged"] > 0
    worst = next(c for c in r["candidates"] if c["source"] == "user")  # the flipped signs
    assert worst["diverged"] > 0 or not worst["learned"]
    assert r["candidates"].index(worst) == len(r["candidates"]) - 1
    assert r["skipped"] == {"structure": "task 'linear' exposes no model structure"}
    printed = capsys.readouterr().out
    assert "suggested: S = [[1, 0], [0, -1]] (jacobian)" in printed


def test_suggest_s_rejects_bad_input_before_compiling(tmp_path, capsys):
    path = tmp_path / "lin.toml"
    path.write_text(LINEAR)
    rc = cli.main(["suggest-s", str(path), "--set", "problem.Q=[0.0, 0.0]"])
    assert rc == 2
    assert "problem.Q: no state is weighed by the cost" in capsys.readouterr().err
    rc = cli.main(["suggest-s", str(path), "--candidate", "[[1, 0, 0], [0, 1, 0]]"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "candidate 1: expected shape (n=2 states, m=2 controls), got shape (2, 3)" in err
    assert cli.main(["suggest-s", str(path), "--tune-seeds", "0"]) == 2
    assert "tune_seeds: expected a positive integer, got 0" in capsys.readouterr().err
    assert cli.main(["suggest-s", str(path), "--sources", "oracle"]) == 2
    assert "sources: unknown ['oracle']" in capsys.readouterr().err
