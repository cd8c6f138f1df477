"""`pgsd compare` / `pgsd suggest-s` on the linear system: same windows as the learner, common
noise, any estimator list, Theorem 1's identity end to end."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pgsd_jax import cli, estimators, files
from pgsd_jax.analysis import compare_report, gradient_error
from pgsd_jax.estimators import Estimator
from pgsd_jax.experiments import config, experiment
from pgsd_jax.experiments.procedures.compare import make_estimators

D = (0.3, 2.0)
S = ((1.0, 0.0), (0.0, -1.0))
B = tuple(tuple(d * s for s in row) for d, row in zip(D, S, strict=True))  # B = D S


def _cfg(policy=None, **env):
    raw = {
        "task": "linear",
        "seeds": 3,
        "steps": 60,
        "methods": ["pgsd"],
        "env": {
            "A": [[1.0, 0.0], [0.0, 1.0]],
            "B": [list(r) for r in B],
            "features": "time",
            **env,
        },
        "method": {"pgsd": {"alpha": 0.05}, "exact": {"alpha": 0.05}},
    }
    if policy is not None:
        raw["policy"] = policy
    return config.from_dict(raw)


def _probe(sigma):
    """A stand-in estimator: returns the window's control noise w (and a sigma > 0 policy)."""

    def gradient(problem, theta, trace, key):
        g = jnp.zeros(theta.shape).at[0].set(trace.w.sum(0)).at[1].set(trace.w[0])
        return g.at[2, 0].set(jnp.abs(trace.eps).sum())

    return Estimator("probe", gradient, sigma=sigma)


@pytest.fixture(scope="module")
def measured():
    cfg = _cfg()
    problem = experiment.build_problem(cfg)
    est, opt = cfg.method["pgsd"].make()
    every = 2
    states, run_cost = gradient_error.capture_states(
        problem, est, opt, experiment.seed_keys(cfg), 12, every
    )
    ests = dict(make_estimators(cfg, ["pgsd", "exact"]), probe=_probe(0.3))
    q = gradient_error.measure(problem, ests, states)
    return cfg, problem, states, run_cost, every, ests, q


@pytest.mark.slow
def test_windows_are_the_ones_the_learner_executed_with_common_noise(measured):
    cfg, problem, states, run_cost, every, ests, q = measured
    H = problem.H
    executed = run_cost.reshape(cfg.seeds, -1, every, H)[:, :, 0].sum(-1)
    np.testing.assert_allclose(q["cost"], executed, rtol=1e-5)
    # The probe ran with parameter noise (sigma > 0) yet saw the same control noise w as the
    # deterministic window: the learner's own key split.
    k_roll = jax.vmap(jax.vmap(lambda k: jax.random.split(k, 3)[1]))(states.key)
    w = jax.vmap(
        jax.vmap(
            lambda k: (
                problem.noise_std * jax.random.normal(jax.random.split(k)[0], (H, problem.task.m))
            )
        )
    )(k_roll)
    probe = q["grads"][:, :, list(ests).index("probe")]
    np.testing.assert_allclose(probe[:, :, 0], w.sum(2), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(probe[:, :, 1], w[:, :, 0], rtol=1e-6)
    assert np.abs(w).max() > 0 and np.all(probe[:, :, 2, 0] > 0)  # it did get parameter noise


def test_theorem1_identity_end_to_end_and_any_estimator_list(measured):
    cfg, problem, states, run_cost, every, ests, q = measured
    r = gradient_error.analyse(problem, list(ests), q, np.asarray(states.diverged), every, run_cost)
    np.testing.assert_allclose(r["D"], D, rtol=1e-5)
    assert np.nanmax(r["eps_window"]) < 1e-5
    np.testing.assert_allclose(r["cos_pgsd_tilde"], 1.0, atol=1e-5)
    assert np.nanmax(r["relerr_pgsd_tilde"]) < 1e-4
    np.testing.assert_allclose(r["cos_exact"], 1.0, atol=1e-5)  # registry exact = Jacobians
    assert np.nanmax(r["relerr_exact"]) < 1e-4
    assert np.nanmax(r["cos_pgsd"]) < 0.999  # D far from identity: PGSD is not the gradient
    assert r["cos_probe"].shape == (cfg.seeds, 6)
    assert np.all(r["agree"][np.isfinite(r["agree"])] == 1.0)
    text = compare_report.report(r)
    for name in ("pgsd", "exact", "probe"):
        assert f"| start | {name} |" in text
    assert "| middle | pgsd vs D-scaled g~ (Q/D) | 1.000" in text


@pytest.mark.slow  # a learning run, then every registered estimator compiled on its windows
def test_compare_and_suggest_s_commands(tmp_path, capsys):
    path = tmp_path / "lin.toml"
    path.write_text(
        'task = "linear"\nseeds = 2\nsteps = 40\nmethods = ["pgsd"]\n'
        f'[env]\nA = [[1.0, 0.0], [0.0, 1.0]]\nB = {[list(r) for r in B]}\nfeatures = "time"\n'
        "[method.pgsd]\nalpha = 0.05\n[method.exact]\nalpha = 0.05\n"
    )
    out = tmp_path / "cmp"
    rc = cli.main(["compare", str(path), "--out", str(out), "--every", "2", "--quiet"])
    assert rc == 0
    r = files.load_npz(out / "compare.npz")
    assert set(estimators.names()) <= {str(x) for x in r["names"]}
    assert (out / "compare.md").read_text().startswith("# compare: linear")
    assert (out / "jacobians.png").stat().st_size > 0 and (out / "cosine.png").stat().st_size > 0
    np.testing.assert_allclose(r["D"], D, rtol=1e-4)  # J = D S exactly here

    # `pgsd theorem1` on that compare: with B = D S the exact gradient of the Q/D cost is
    # PGSD's estimate, so its learner at PGSD's step retraces PGSD's curve, step by step and
    # seed by seed, and at other steps not; it registers nothing
    names = estimators.names()
    assert cli.main(["theorem1", str(path), "--compare", str(out), "--scales", "1,2"]) == 0
    assert estimators.names() == names
    record = json.loads((out / "theorem1.json").read_text())
    runs = record["runs"]
    same, other = runs["exact_QoverD_a0.05"], runs["exact_QoverD_a0.1"]
    cost = runs["pgsd"]["mean_cost_all_steps"][0]
    np.testing.assert_allclose(same["mean_cost_all_steps"][0], cost, rtol=1e-5)
    assert abs(other["mean_cost_all_steps"][0] - cost) > 1e-3 * cost
    curves = files.load_npz(out / "theorem1_results.npz")
    np.testing.assert_allclose(curves["exact_QoverD_a0.05_cost"], curves["pgsd_cost"], rtol=1e-4)
    np.testing.assert_allclose(record["D"], D, rtol=1e-4)
    assert record["provenance"]["config"]["steps"] == 40 and record["provenance"]["config_hash"]
    assert (out / "theorem1.md").read_text().startswith("# Theorem 1, second half: linear")
    assert (out / "theorem1.png").stat().st_size > 0
    capsys.readouterr()
    assert cli.main(["theorem1", str(path), "--compare", str(tmp_path)]) == 2
    assert "--compare: no compare.npz in" in capsys.readouterr().err
    assert cli.main(["theorem1", str(path), "--compare", str(out), "--scales", "1,-2"]) == 2
    assert "--scales: expected positive factors" in capsys.readouterr().err

    capsys.readouterr()
    for extra in ([], ["--perturb", "0.05"]):
        assert cli.main(["suggest-s", str(path), "--windows", "3"] + extra) == 0
        printed = capsys.readouterr()
        assert "S = [[1, 0], [0, -1]]" in printed.out
        assert "warning" not in printed.err

    assert cli.main(["compare", str(path), "--learner", "nope", "--out", str(out)]) == 2
    assert "--learner: no [method.nope] section" in capsys.readouterr().err
    assert cli.main(["compare", str(path), "--every", "0", "--out", str(out)]) == 2
    assert "--every: expected 1..8 updates, got 0" in capsys.readouterr().err


@pytest.mark.slow
def test_suggest_s_command_warns_on_equal_controls(tmp_path, capsys):
    path = tmp_path / "eq.toml"
    path.write_text(
        'task = "linear"\nseeds = 1\nsteps = 20\nmethods = ["pgsd"]\n'
        '[env]\nA = [[1.0, 0.0], [0.0, 1.0]]\nB = [[0.2, 0.2], [0.0, 0.1]]\nfeatures = "time"\n'
        "[method.pgsd]\nalpha = 0.05\n"
    )
    assert cli.main(["suggest-s", str(path), "--windows", "2"]) == 0
    err = capsys.readouterr().err
    assert "pgsd: warning: s[0]: two controls about equally dominant" in err


@pytest.mark.slow
def test_a_residual_mlp_policy_is_compared_on_its_flattened_gradients():
    """With a pytree policy the gradients are compared flattened, and Theorem 1's reweighted
    gradient g~ (state costs times weights) is the exact gradient of the reweighted cost: checked
    against the exact estimator on a problem whose Q is multiplied by the weights."""
    from jax.flatten_util import ravel_pytree

    cfg = _cfg({"kind": "residual_mlp", "hidden": [8]}, features="tracking")
    problem = experiment.build_problem(cfg)
    est, opt = cfg.method["pgsd"].make()
    states, run_cost = gradient_error.capture_states(
        problem, est, opt, experiment.seed_keys(cfg), 6, 3
    )
    ests = make_estimators(cfg, ["pgsd", "exact"])
    q = gradient_error.measure(problem, ests, states)
    P = ravel_pytree(problem.theta0)[0].size
    assert q["exact"].shape == (3, 2, P, 1) and q["grads"].shape == (3, 2, 2, P, 1)
    np.testing.assert_allclose(q["grads"][:, :, 1], q["exact"], rtol=1e-5, atol=1e-8)

    w = np.array([0.25, 3.0])  # g~(w) from the parts, against the exact gradient of Q * w
    parts = q["g_parts"][0, 1]
    g_w = np.einsum("i,ipl->pl", w, parts[:2]) + parts[2]
    state = jax.tree.map(lambda a: a[0, 1], states)
    _, k_roll, k_est = jax.random.split(state.key, 3)
    cp = dict(problem.cost_params, Q=problem.cost_params["Q"] * w)
    reweighted = problem.replace(cost_params=cp)
    trace, _ = gradient_error.rollout(
        reweighted, state.theta, state.x, state.t, state.u_prev, k_roll, problem.H
    )
    want = estimators.make("exact").gradient(reweighted, state.theta, trace, k_est)
    np.testing.assert_allclose(g_w[:, 0], ravel_pytree(want)[0], rtol=1e-4, atol=1e-7)

    r = gradient_error.analyse(problem, list(ests), q, np.asarray(states.diverged), 3, run_cost)
    assert np.all(np.isfinite(r["cos_pgsd"])) and np.all(np.abs(r["cos_pgsd"]) <= 1 + 1e-6)
    np.testing.assert_allclose(r["cos_exact"], 1.0, atol=1e-5)
    assert np.all(np.isfinite(r["cos_pgsd_tilde"]))


def test_a_stage_whose_windows_all_diverged_is_reported_as_nan(measured):
    cfg, problem, states, run_cost, every, ests, q = measured
    diverged = np.asarray(states.diverged).copy()
    end = gradient_error.stage_slices(diverged.shape[1], every)["end"]
    diverged[:, end] = True  # as if every seed had diverged before the last stage
    r = gradient_error.analyse(problem, list(ests), q, diverged, every, run_cost)
    assert np.all(np.isnan(r["D_end"])) and np.isnan(r["eps_end"])
    np.testing.assert_allclose(r["D_start"], D, rtol=1e-5)  # the other stages as before
    assert "| end |" in compare_report.report(r)
