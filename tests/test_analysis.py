"""Theorem 1's decomposition, sign agreement and suggest-s, against closed forms on linear systems.

With state-free ("time") features the linear system's closed-loop Jacobians are open-loop:
d s_t'/d u_t = A^(t'-t-1) B, so D, E and epsilon have closed forms.
"""

from __future__ import annotations

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pgsd_jax.envs.linear as linear
from pgsd_jax import estimators
from pgsd_jax.analysis import theorem1 as analysis
from pgsd_jax.core.costs import window_grads
from pgsd_jax.core.rollout import rollout
from pgsd_jax.estimators.exact import closed_loop_jacobians, exact_gradient


def _system(A, B, S=None, features="time"):
    cfg = linear.Config(
        A=tuple(map(tuple, np.asarray(A))),
        B=tuple(map(tuple, np.asarray(B))),
        features=features,
        noise_std=0.1,
    )
    problem = linear.build(cfg)
    if S is not None:
        problem = problem.replace(S=jnp.asarray(S, problem.S.dtype))
    return problem


def _window(problem, seed=0):
    theta = jax.random.normal(jax.random.PRNGKey(seed), problem.theta0.shape)
    x0 = problem.task.init(problem.params, None)
    m = problem.task.m
    trace, _ = jax.jit(rollout, static_argnums=6)(
        problem, theta, x0, jnp.int32(3), jnp.zeros(m), jax.random.PRNGKey(seed + 1), problem.H
    )
    return theta, trace


closed_loop_jacobians = jax.jit(closed_loop_jacobians)


def test_on_jacobians_D_S_epsilon_is_zero_D_is_recovered_and_pgsd_is_the_D_scaled_gradient():
    D = np.array([0.3, 2.0, 0.7])
    S = np.array([[1.0, 0.0], [0.0, -1.0], [1.0, 0.0]])
    problem = _system(np.eye(3), np.diag(D) @ S, S)
    theta, trace = _window(problem)
    ds_du, du_du = closed_loop_jacobians(problem, theta, trace)

    dec = analysis.decompose(ds_du, S)
    np.testing.assert_allclose(dec.D, D, rtol=1e-6)
    assert list(dec.status) == ["ok"] * 3
    assert dec.eps < 1e-6 and dec.eps_cost < 1e-6
    np.testing.assert_allclose(dec.kappa, 2.0 / 0.3, rtol=1e-6)
    assert dec.E.shape == (15, 3, 2)
    assert dec.lag.tolist() == [lag for tp in range(1, 6) for lag in range(tp, 0, -1)]

    cp = problem.cost_params
    g_s, g_u = jax.jit(window_grads, static_argnums=0)(
        problem.cost, cp, trace.s, trace.ref, trace.u, trace.u_prev, trace.t
    )
    pgsd = jax.jit(estimators.make("pgsd").gradient)(problem, theta, trace, None)
    g_tilde = analysis.scaled_gradient(ds_du, du_du, g_s, g_u, trace.phi, 1.0 / dec.D)
    np.testing.assert_allclose(g_tilde, pgsd, rtol=1e-5, atol=1e-7)
    jitted = analysis.scaled_gradient_jax(ds_du, du_du, g_s, g_u, trace.phi, 1.0 / dec.D)
    np.testing.assert_allclose(jitted, g_tilde, rtol=1e-5, atol=1e-7)
    # The same number as the exact estimator on the cost with Q / D (same R).
    scaled = problem.replace(
        cost_params={"Q": cp["Q"] / jnp.asarray(D, cp["Q"].dtype), "R": cp["R"]}
    )
    exact = jax.jit(exact_gradient)(scaled, theta, trace)
    np.testing.assert_allclose(exact, pgsd, rtol=1e-5, atol=1e-7)
    # The paper's Q~ = D Q is not it: its gradient points elsewhere.
    paper = analysis.scaled_gradient(ds_du, du_du, g_s, g_u, trace.phi, dec.D)
    best = np.sum(paper * pgsd) / np.sum(paper * paper)  # even at its best scale
    assert np.linalg.norm(best * paper - pgsd) > 0.05 * np.linalg.norm(pgsd)


def test_known_cross_term_gives_its_analytic_epsilon():
    d1, d2, c = 0.5, 0.2, 0.15
    B = np.array([[d1, c], [0.0, d2]])
    problem = _system(np.eye(2), B, np.eye(2))
    theta, trace = _window(problem)
    ds_du, _ = closed_loop_jacobians(problem, theta, trace)
    dec = analysis.decompose(ds_du, np.eye(2))
    np.testing.assert_allclose(dec.D, [d1, d2], rtol=1e-6)
    np.testing.assert_allclose(dec.eps, c / d1, rtol=1e-5)  # ||[[0, c/d1], [0, 0]]||_2
    np.testing.assert_allclose(dec.eps_cross, c / d1, rtol=1e-5)
    assert np.max(dec.eps_scale) < 1e-6
    agree = analysis.sign_agreement(ds_du, np.eye(2))
    assert np.all(agree.agree == 1.0)
    np.testing.assert_allclose(agree.ratio[..., 0], c / d1, rtol=1e-5)


def test_time_varying_scale_gives_its_analytic_epsilon():
    """s' = a s + b u per state: J at lag L is a^(L-1) b; D is the pair-weighted mean."""
    a, b, H = np.array([0.9, 0.6]), np.array([0.4, -0.3]), 5
    problem = _system(np.diag(a), np.diag(b), np.diag(np.sign(b)))
    theta, trace = _window(problem)
    ds_du, _ = closed_loop_jacobians(problem, theta, trace)
    dec = analysis.decompose(ds_du, np.diag(np.sign(b)))
    lags = np.arange(1, H + 1)
    count = H + 1 - lags  # pairs with t' - t = L
    d = np.array(
        [
            np.sum(count * a_i ** (lags - 1) * abs(b_i)) / count.sum()
            for a_i, b_i in zip(a, b, strict=True)
        ]
    )
    np.testing.assert_allclose(dec.D, d, rtol=1e-5)
    expected = max(
        np.max(np.abs(a_i ** (lags - 1) * abs(b_i) / d_i - 1))
        for a_i, b_i, d_i in zip(a, b, d, strict=True)
    )
    np.testing.assert_allclose(dec.eps, expected, rtol=1e-5)
    assert np.max(dec.eps_cross) < 1e-6


def test_rows_that_cannot_be_fitted_are_flagged_and_measured_on_their_own_scale():
    J = np.zeros((2, 3, 2, 2))
    J[0, :, 0, :] = J[1, :, 0, :] = J[1, :, 1, :] = [[2.0, 0.0], [-1.0, 0.0], [0.0, 3.0]]
    S = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    dec = analysis.decompose(J, S)
    assert list(dec.status) == ["ok", "wrong_sign", "zero_row"]
    np.testing.assert_allclose(dec.D, [2.0, 1.0, 3.0])
    np.testing.assert_allclose(dec.E[0], [[0.0, 0.0], [-2.0, 0.0], [0.0, 1.0]])
    rows = np.array([True, False, False])
    assert analysis.decompose(J, S, rows).eps_cost == pytest.approx(0.0)
    with pytest.warns(UserWarning, match="row 2"):
        msgs = analysis.check_s_rows(S, np.array([True, True, True]))
    assert len(msgs) == 1
    assert analysis.check_s_rows(S, rows) == []


def test_sign_agreement_and_descent_margin_by_hand():
    # One pair (H = 1): shoulder-like row dominated by the other control with the other sign.
    J = np.array([[[[3.0, -4.0]], [[-4.0, 16.0]]]]).reshape(1, 2, 1, 2)
    S = np.eye(2)
    agree = analysis.sign_agreement(J, S)
    assert agree.dominant.tolist() == [[1, 1]]
    assert agree.agree.tolist() == [[0.0, 1.0]]
    assert agree.sign_match.tolist() == [[1.0, 1.0]]
    np.testing.assert_allclose(agree.ratio, [[0.75, 0.25]])
    # sym(S J^T) = [[3, -4], [-4, 16]]: lambda_min = (19 - sqrt(13^2 + 64)) / 2 > 0.
    lam = (19 - np.sqrt(169 + 64)) / 2
    margin = analysis.descent_margin(J, S)
    np.testing.assert_allclose(margin, [lam / np.linalg.norm([[3, -4], [-4, 16]], 2)])
    assert margin[0] > 0  # PGSD still descends although the row's dominant entry disagrees


def test_bad_jacobian_shapes_give_clear_messages():
    with pytest.raises(ValueError, match=r"ds_du: expected shape \(\.\.\., H, n=4, H, m=2\)"):
        analysis.decompose(np.zeros((5, 4, 5, 3)), np.ones((4, 2)))
    with pytest.raises(ValueError, match="ds_du: expected shape"):
        analysis.fit_D(np.zeros((5, 4, 2)), np.ones((4, 2)))
    with pytest.raises(ValueError, match="S: expected a matrix"):
        analysis.sign_agreement(np.zeros((1, 4, 1, 2)), np.ones(4))
    with pytest.raises(ValueError, match="finite"):
        analysis.decompose(np.full((1, 1, 1, 1), np.nan), np.ones((1, 1)))
    with pytest.raises(ValueError, match=r"rows: expected shape \(4,\)"):
        analysis.decompose(np.ones((1, 4, 1, 2)), np.ones((4, 2)), rows=np.ones(3, bool))


def test_suggest_s_recovers_known_signs_from_exact_and_perturbed_jacobians():
    B = np.array([[0.0, 0.3], [-0.2, 0.05], [0.1, -0.02]])
    S_true = np.array([[0.0, 1.0], [-1.0, 0.0], [1.0, 0.0]])
    problem = _system(np.eye(3), B, S_true)
    theta, trace = _window(problem)
    ds_du, _ = closed_loop_jacobians(problem, theta, trace)
    fd = jax.jit(analysis.perturbation_jacobians)(problem, theta, trace, 0.05)
    np.testing.assert_allclose(fd, ds_du, atol=1e-5)
    for jac in (ds_du, fd):
        sug = analysis.suggest_s(jac)
        np.testing.assert_array_equal(sug.S, S_true)
        np.testing.assert_allclose(sug.agreement, 1.0)
        np.testing.assert_allclose(sug.ratio, [0.0, 0.25, 0.2], atol=1e-4)
        assert sug.warnings == []


def test_suggest_s_with_one_control_takes_each_rows_sign():
    # one control (the quadruped's): no second control to compare, every driven row its sign
    B = np.array([[0.4], [-0.1], [0.0]])
    problem = _system(np.eye(3), B, np.array([[1.0], [-1.0], [0.0]]))
    theta, trace = _window(problem)
    ds_du, _ = closed_loop_jacobians(problem, theta, trace)
    sug = analysis.suggest_s(ds_du, rows=np.array([True, True, False]))
    np.testing.assert_array_equal(sug.S, [[1.0], [-1.0], [0.0]])
    np.testing.assert_array_equal(sug.ratio[:2], [0.0, 0.0])
    assert np.isnan(sug.ratio[2])


def test_suggest_s_warns_when_two_controls_are_equally_dominant_or_none_drives():
    B = np.array([[0.3, -0.3], [0.0, 0.2], [0.0, 0.0]])
    problem = _system(np.eye(3), B)
    theta, trace = _window(problem)
    ds_du, _ = closed_loop_jacobians(problem, theta, trace)
    with pytest.warns(UserWarning) as record:
        sug = analysis.suggest_s(
            ds_du, rows=np.array([True, True, True]), state_names=["x", "y", "z"]
        )
    text = [str(r.message) for r in record]
    assert any("x: two controls about equally dominant" in t for t in text)
    assert any("z: the cost weighs this state but no control drives it" in t for t in text)
    assert not any(t.startswith("y") for t in text)
    np.testing.assert_allclose(sug.ratio[0], 1.0, rtol=1e-5)
    assert sug.S[2].tolist() == [0.0, 0.0] and sug.S[1].tolist() == [0.0, 1.0]


ROBUST_S = np.array([[1.0, 0.0], [0.0, -1.0]])


def test_s_variants_change_only_cost_rows_and_count_their_wrong_entries():
    """The variants of S: the original first, each cost-row entry changed alone to each value it
    can take (named by its entry string), then random ones with k wrong entries per k."""
    from pgsd_jax.analysis import robustness

    S, rows, draws = ROBUST_S, np.array([True, False]), 2
    stack, kind, n_wrong, entry = robustness.s_variants(S, rows, jax.random.PRNGKey(0), draws)
    assert kind[0] == "original" and n_wrong[0] == 0 and np.array_equal(stack[0], S)
    assert np.all(stack[:, 1] == S[1])  # the ignored row is never changed
    assert np.all(np.isin(stack, [-1.0, 0.0, 1.0]))
    assert np.all(np.sum(stack != S, axis=(1, 2)) == n_wrong)
    # One at a time: each entry of the cost row changed alone, to each value it can take (a
    # nonzero one flipped or zeroed, a zero one set to +-1), named by its entry string.
    single = np.flatnonzero(kind != "random")[1:]
    changed = set()
    for v in single:
        ((i, j),) = np.argwhere(stack[v] != S)
        old, new = S[i, j], stack[v, i, j]
        assert kind[v] == ("add" if old == 0 else "flip" if new == -old else "zero"), v
        assert entry[v] == f"S[{i},{j}] {'0' if old == 0 else f'{old:+.0f}'} -> {new:+.0f}", v
        changed.add((int(i), int(j), float(new)))
    assert changed == {(0, 0, -1.0), (0, 0, 0.0), (0, 1, 1.0), (0, 1, -1.0)}
    assert len(single) == len(changed)
    # Random: `draws` variants with k wrong entries for each k = 1 .. the 2 cost-row entries,
    # drawn from the key (the same key, the same variants; another key, others).
    random = kind == "random"
    assert sorted(n_wrong[random].tolist()) == [1] * draws + [2] * draws
    assert np.all(entry[random] == "")
    again = robustness.s_variants(S, rows, jax.random.PRNGKey(0), draws)[0]
    np.testing.assert_array_equal(again, stack)
    others = [robustness.s_variants(S, rows, jax.random.PRNGKey(k), draws)[0] for k in range(1, 6)]
    assert all(np.array_equal(o[~random], stack[~random]) for o in others)
    assert any(not np.array_equal(o[random], stack[random]) for o in others)


@pytest.mark.slow
def test_learning_with_each_s_at_once_equals_separate_runs_and_a_flipped_sign_diverges():
    """A changed row the cost ignores changes nothing, the vmapped sweep equals separate runs,
    and a flipped sign on a weighted state hurts."""
    import optax

    from pgsd_jax.analysis import robustness
    from pgsd_jax.learning.learn import make_learner

    S = ROBUST_S
    problem = _system(np.eye(2), np.diag([0.3, 0.2]) @ S, S, features="tracking")
    problem = problem.replace(cost_params={"Q": jnp.array([1.0, 0.0]), "R": jnp.zeros(2)})
    est, opt = estimators.make("pgsd"), optax.sgd(0.5)
    keys = jax.random.split(jax.random.PRNGKey(1), 3)
    ignored = S.copy()
    ignored[1] = [1.0, 1.0]  # a row the cost does not weigh
    flip, zero = S.copy(), S.copy()
    flip[0, 0], zero[0, 0] = -1.0, 0.0  # the weighted state's sign flipped, or dropped
    variants = np.stack([S, flip, zero, ignored])  # original, flip, zero, ignored row
    final, diverged = robustness.learn_with_each_s(problem, est, opt, keys, variants, 200, 50)
    assert final.shape == (4, 3)
    assert diverged.tolist() == [[False] * 3, [True] * 3, [False] * 3, [False] * 3]
    assert np.all(np.isnan(final[1]))  # the flipped sign learns the wrong way, to divergence
    np.testing.assert_array_equal(final[3], final[0])
    run = jax.jit(jax.vmap(make_learner(est, opt, 40).run, in_axes=(0, None)))
    for v in (1, 2):
        alone = run(keys, problem.replace(S=jnp.asarray(variants[v], problem.S.dtype)))
        np.testing.assert_array_equal(np.asarray(alone.diverged), diverged[v])
    np.testing.assert_allclose(final[2], np.asarray(alone.cost)[:, -50:].mean(1), rtol=1e-5)
    assert np.all(final[2] > final[0])  # no sign for state 0: its cost is not learned


def test_suggest_s_warns_when_a_control_gets_no_cost_row():
    J = np.zeros((1, 2, 1, 2))
    J[0, :, 0, :] = [[0.1, 0.3], [0.0, 0.2]]  # both states driven mostly by u[1]
    with pytest.warns(UserWarning, match=r"u\[0\]: no state the cost weighs"):
        sug = analysis.suggest_s(J)
    assert sug.S.tolist() == [[0.0, 1.0], [0.0, 1.0]]


def test_cost_rows_reads_q_only_where_it_weighs_the_states():
    """Q of the state's size gives its positive rows; Q of another size weighs a function of
    s (Playground ReacherEasy's fingertip residual): every state counts."""

    def problem(Q):
        return SimpleNamespace(task=SimpleNamespace(n=6), cost_params={"Q": np.asarray(Q)})

    rows = analysis.cost_rows(problem([1.0, 0.0, 0.0, 2.0, 0.0, 0.0]))
    assert rows.tolist() == [True, False, False, True, False, False]
    assert analysis.cost_rows(problem([1.0, 1.0, 0.0, 0.0])).tolist() == [True] * 6
