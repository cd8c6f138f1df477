"""`pgsd s-robustness`, `pgsd varied-systems` and `pgsd native-vs-mjx` (`pgsd theorem1` is in
tests/test_compare.py, beside the compare it reads): the numbers each writes, against
independent computations (separate learner runs on hand-built systems, Student-t intervals by
hand, native MuJoCo's own steps), and bad arguments stopped before anything compiles."""

from __future__ import annotations

import json
import re

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from scipy import stats as scipy_stats

from pgsd_jax import cli, estimators, files
from pgsd_jax.experiments import config, experiment
from pgsd_jax.learning import evaluation
from pgsd_jax.learning.learn import make_learner

S = [[1.0, 0.0], [0.0, -1.0]]
B = [[0.3, 0.0], [0.0, -0.2]]  # diag(0.3, 0.2) S: S has the true signs


def _write(tmp_path, name="lin.toml", seeds=3, steps=200, features="tracking", alpha=0.5):
    """A linear-system config: A = I, B = diag(0.3, 0.2) S; the cost weighs state 0 only."""
    path = tmp_path / name
    path.write_text(
        f'task = "linear"\nseeds = {seeds}\nsteps = {steps}\nmethods = ["pgsd"]\n'
        f'[env]\nA = [[1.0, 0.0], [0.0, 1.0]]\nB = {B}\nfeatures = "{features}"\n'
        f"noise_std = 0.1\n[problem]\nS = {S}\nQ = [1.0, 0.0]\nR = [0.0, 0.0]\n"
        f"[method.pgsd]\nalpha = {alpha}\n[method.exact]\nalpha = {alpha}\n"
    )
    return path


def _ci(x):
    """Mean and 95% Student-t interval of a sample, by hand."""
    x = np.asarray(x, np.float64)
    half = scipy_stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x))
    return [x.mean(), x.mean() - half, x.mean() + half]


@pytest.mark.slow  # 15 variants of S x 3 seeds learn in one compiled call, then one more run
def test_s_robustness_command_flipped_sign_diverges_and_the_record_matches_the_arrays(tmp_path):
    path, out = _write(tmp_path), tmp_path / "rob"
    assert (
        cli.main(["s-robustness", str(path), "--seeds", "3", "--draws", "2", "--out", str(out)])
        == 0
    )
    a = files.load_npz(out / "s_robustness.npz")
    r = json.loads((out / "s_robustness.json").read_text())
    # Only the weighed row 0 varies (2 entries): 1 original + 2 + 2 single changes + 2 x 2 random
    assert a["final"].shape == (9, 3) and r["n_cells"] == 2 and r["variants"] == 9
    assert np.all(a["S_stack"][:, 1] == S[1])
    single = {v["entry"]: v for v in r["one_at_a_time"]}
    assert set(single) == {"S[0,0] +1 -> -1", "S[0,0] +1 -> +0", "S[0,1] 0 -> +1", "S[0,1] 0 -> -1"}
    # The weighed state's sign flipped: PGSD learns the wrong way on every seed, to divergence.
    assert single["S[0,0] +1 -> -1"] == {
        "entry": "S[0,0] +1 -> -1", "kind": "flip", "final_mean": None, "diverged": 3
    }  # fmt: skip
    original = r["original"]["final_mean_ci"]
    assert r["original"]["diverged"] == 0
    assert single["S[0,0] +1 -> +0"]["final_mean"] > original[0]  # no sign: state 0 not learned
    np.testing.assert_allclose(original, _ci(a["final"][0]), rtol=1e-10)
    # The original S's final cost is that of PGSD learned alone with the config (one run, the
    # same seeds), over its last pass (the linear task's period, 100 steps).
    cfg = config.load(path, ("seeds=3",))
    problem = experiment.build_problem(cfg)
    alone, _ = experiment.learn(problem, cfg.method["pgsd"], experiment.seed_keys(cfg), cfg.steps)
    np.testing.assert_allclose(a["final"][0], np.asarray(alone.cost)[:, -100:].mean(1), rtol=1e-5)
    assert r["last_steps"] == 100
    # Per number of wrong entries, the median over the random variants of their seeds' mean.
    for row in r["random"]:
        sel = (a["kind"] == "random") & (a["n_wrong"] == row["n_wrong"])
        per_variant = [
            np.mean(f[np.isfinite(f)]) if np.isfinite(f).any() else np.nan for f in a["final"][sel]
        ]
        want = np.nanmedian(per_variant) if np.isfinite(per_variant).any() else None
        assert row["median_final"] == pytest.approx(want, rel=1e-10)
        assert row["diverged_fraction"] == pytest.approx(a["diverged"][sel].mean())
    assert r["provenance"]["config"]["seeds"] == 3 and r["provenance"]["command"]
    assert (out / "s_robustness.png").stat().st_size > 0


@pytest.mark.slow  # three methods learn on three seeds' own systems, and the hand-built runs
def test_varied_systems_command_learns_each_seed_on_its_own_system(tmp_path):
    path, out = _write(tmp_path, steps=100, alpha=0.2), tmp_path / "var"
    argv = ["varied-systems", str(path), "--seeds", "3", "--vary", "A=0.9,1.1"]
    argv += ["--vary", "B=0.5,2.0", "--methods", "pgsd,model,exact", "--out", str(out), "--quiet"]
    assert cli.main(argv) == 0
    a = files.load_npz(out / "varied_systems.npz")
    r = json.loads((out / "varied_systems.json").read_text())
    assert a["methods"].tolist() == ["pgsd", "model", "exact"] and a["final"].shape == (3, 3)
    fa, fb = a["factor_A"], a["factor_B"]
    assert np.all((fa >= 0.9) & (fa <= 1.1)) and np.all((fb >= 0.5) & (fb <= 2.0))
    assert r["ranges"] == {"A": [0.9, 1.1], "B": [0.5, 2.0]}
    # Seed by seed, built by hand: the seed's system (A, B times its factors) in a fresh problem;
    # the exact gradient differentiates it, the model gradient the nominal system (told by the
    # inverse factors), PGSD neither. Final cost: the mean over the last pass (100 steps).
    cfg = config.load(path, ("seeds=3",))
    problem = experiment.build_problem(cfg)
    keys = experiment.seed_keys(cfg)
    n_updates = cfg.steps // problem.H
    learn = {  # compiled once each: the system's A and B are traced parameters
        name: jax.jit(make_learner(estimators.make(name), optax.sgd(0.2), n_updates).run)
        for name in ("pgsd", "exact")
    }
    theta0 = jax.tree.map(lambda x: x[None], problem.theta0)
    for i in range(3):
        params = problem.params._replace(A=problem.params.A * fa[i], B=problem.params.B * fb[i])
        own = problem.replace(params=params)
        nominal = estimators.make("model", scale={"A": 1 / fa[i], "B": 1 / fb[i]})
        learn["model"] = jax.jit(make_learner(nominal, optax.sgd(0.2), n_updates).run)
        for j, name in enumerate(("pgsd", "model", "exact")):
            want = learn[name](keys[i], own).cost
            np.testing.assert_allclose(a["final"][j, i], np.mean(want[-100:]), rtol=2e-4)
        pd = evaluation.evaluate_steps(own, theta0, keys[i : i + 1], 100)[0]
        np.testing.assert_allclose(a["pd"][i], np.mean(pd), rtol=1e-5)
    for name, final in (
        *zip(["pgsd", "model", "exact"], a["final"], strict=True),
        ("PD start", a["pd"]),
    ):
        row = r["rows"][name]
        np.testing.assert_allclose(row["mean_ci"], _ci(final), rtol=1e-10)
        assert row["min"] == pytest.approx(final.min()) and row["diverged"] == 0
    assert r["rows"]["model"]["alpha"] == 0.2  # [method.model] borrowed [method.exact]'s
    assert r["provenance"]["config_hash"] == r["provenance"]["config_hash"].strip()


@pytest.mark.slow  # the JAX arm's PGSD learner compiles; native MuJoCo steps in a Python loop
def test_native_vs_mjx_command_agrees_with_native_mujoco_on_the_jax_arm(tmp_path, capsys):
    """The jitted learner on the arm written in JAX (checked against MJX in tests/test_arm.py)
    against native MuJoCo C through the trace API: the same seeds and noise, so each seed's
    one-step costs agree step by step; the summary's numbers are recomputed from its arrays."""
    out = tmp_path / "nat"
    argv = ["native-vs-mjx", "--seeds", "3", "--steps", "200", "--bin", "50"]
    assert cli.main(argv + ["--set", "env.backend=jax", "--out", str(out)]) == 0
    a = files.load_npz(out / "results.npz")
    r = json.loads((out / "summary.json").read_text())
    assert r["sides"] == ["jax", "native"] and a["jax_cost"].shape == (3, 200)
    jitted, native = np.asarray(a["jax_cost"], np.float64), a["native_cost"]
    assert not a["jax_diverged"].any() and not a["native_diverged"].any()
    np.testing.assert_allclose(native, jitted, rtol=5e-3, atol=1e-8)
    import pgsd_jax.envs.arm as arm

    moved = np.abs(a["jax_theta"] - np.asarray(arm.build(arm.Config(backend="jax")).theta0)).max()
    assert moved > 0.05  # it learned, so equal parameters are not trivial
    assert r["max_abs_diff_theta"] == pytest.approx(
        np.abs(a["jax_theta"] - a["native_theta"]).max()
    )
    assert r["max_abs_diff_theta"] < 2e-3 * moved
    rel = np.abs(jitted - native) / np.abs(jitted)
    assert r["median_rel_diff_per_step"] == pytest.approx(np.median(rel), rel=1e-6)
    assert r["a_in_b_ci"] == [4, 4] and r["b_in_a_ci"] == [4, 4]  # 200 steps in bins of 50
    np.testing.assert_allclose(r["mean_cost_last"]["native"], _ci(native[:, -200:].mean(1)))
    assert r["provenance"]["config"]["env"]["backend"] == "jax"
    assert "jax mean inside the native 95% CI in 4/4 bins of 50" in capsys.readouterr().out
    assert (out / "curves.png").stat().st_size > 0


def test_bad_arguments_are_reported_before_anything_compiles(tmp_path, capsys):
    path = _write(tmp_path)
    cases = [
        (["theorem1", str(path), "--compare", str(tmp_path)], "--compare: no compare.npz in"),
        (["s-robustness", str(path), "--method", "nope"], "--method: expected a method with"),
        (["s-robustness", str(path), "--draws", "-1"], "--draws: expected a number of random"),
        (["varied-systems", str(path), "--vary", "A=0.9"], "--vary: expected FIELD=LO,HI"),
        (["varied-systems", str(path), "--vary", "C=0.9,1.1"], "systems.C: not a field"),
        (["varied-systems", str(path), "--vary", "A=1.2,1.1"], "systems.A: expected finite 0 <="),
        (["varied-systems", str(path), "--methods", "pgsd,nope"], "--methods: no [method.nope]"),
        (["native-vs-mjx", "--set", "env.backend=native"], "env.backend: expected the jitted"),
        (["native-vs-mjx", "--steps", "100", "--bin", "0"], "--bin: expected 1..100 steps"),
        (["native-vs-mjx", str(path)], "task: 'linear' has no native MuJoCo model"),
    ]
    for argv, message in cases:
        out = ["--out", str(tmp_path / "never")]
        assert cli.main(argv + out) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith("pgsd: error: ") and message in err, (argv, err)
    assert not (tmp_path / "never").exists()
    (tmp_path / "file").write_text("")
    assert cli.main(["s-robustness", str(path), "--out", str(tmp_path / "file")]) == 2
    assert "--out: " in capsys.readouterr().err


def test_the_d_scaled_exact_gradient_is_pgsd_when_the_jacobians_are_d_s():
    """`pgsd theorem1`'s estimator on one window of the linear system with B = D S: PGSD's
    estimate (Theorem 1 with E = 0), and the exact gradient of a problem whose Q was divided
    by D by hand; the learner's fused window gives the same trace and gradient."""
    from pgsd_jax.analysis import theorem1
    from pgsd_jax.core.rollout import rollout
    from pgsd_jax.estimators.exact import exact_gradient
    from pgsd_jax.estimators.pgsd import pgsd_gradient

    raw = {"task": "linear", "seeds": 1, "steps": 10, "methods": ["pgsd"]}
    raw["env"] = {"A": [[1.0, 0.0], [0.0, 1.0]], "B": B, "features": "time"}
    raw["problem"] = {"S": S, "Q": [1.0, 0.5], "R": [0.01, 0.01]}
    problem = experiment.build_problem(config.from_dict(raw | {"method": {"pgsd": {"alpha": 0.1}}}))
    D = np.array([0.3, 0.2])  # B = diag(D) S
    x0 = jnp.array([0.4, -0.3])
    args = (jnp.zeros((), jnp.int32), jnp.zeros(2), jax.random.PRNGKey(3), problem.H)
    trace, _ = rollout(problem, problem.theta0, x0, *args)
    est = theorem1.scaled_cost_exact(D)
    g = est.gradient(problem, problem.theta0, trace, jax.random.PRNGKey(4))
    by_hand = problem.replace(
        cost_params={**problem.cost_params, "Q": jnp.array([1 / 0.3, 0.5 / 0.2])}
    )
    np.testing.assert_allclose(g, exact_gradient(by_hand, problem.theta0, trace), rtol=1e-6)
    np.testing.assert_allclose(
        g, pgsd_gradient(problem.S, problem.cost, problem.cost_params, trace), rtol=1e-5, atol=1e-7
    )
    assert not np.allclose(g, exact_gradient(problem, problem.theta0, trace), rtol=1e-2)
    trace_w, _, g_w = est.window(problem, problem.theta0, x0, *args[:3], problem.H, 0.0)
    np.testing.assert_allclose(trace_w.s, trace.s, rtol=1e-6)
    np.testing.assert_allclose(g_w, g, rtol=1e-5, atol=1e-8)
    for bad, message in (
        ([0.3], "shape (2,)"),
        ([0.3, -1.0], "finite positive"),
        ([0.3, np.nan], "finite positive"),
    ):
        with pytest.raises(ValueError, match=r"D: expected .*" + re.escape(message)):
            theorem1.check_D(bad, 2)


def test_json_safe_writes_nan_and_inf_as_null():
    record = {"a": [1.0, np.nan, np.float32(np.inf)], "b": (np.int64(3), np.bool_(True)), "c": "x"}
    assert files.json_safe(record) == {"a": [1.0, None, None], "b": [3, True], "c": "x"}
    assert json.loads(json.dumps(files.json_safe({"m": np.array([[np.nan, 2.0]])}))) == {
        "m": [[None, 2.0]]
    }
