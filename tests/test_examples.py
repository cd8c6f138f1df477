"""The worked examples in examples/ run, with small settings, as a user runs them (a process of
their own: `python examples/X.py ARGS`), beside the other tests (tests/conftest.py's background
lane); each test checks what its example claims from the files it writes, and rechecks one of
its numbers independently. Every example has a test: a new one without is a failure here."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import JOBS, background

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
REACHER_ARGS = ["--seeds", "2", "--episodes", "20", "--eval-episodes", "5"]


def _example_job(name: str, args: list[str]):
    """The background job that runs examples/NAME with ``args`` and --out in its directory."""

    def make(directory: Path):
        env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
        argv = [sys.executable, str(EXAMPLES / name), *args, "--out", str(directory / "out")]
        return [(argv, {"cwd": ROOT, "env": env})]

    return make


JOBS_BY_NAME = {
    "gym_reacher.py": _example_job("gym_reacher.py", REACHER_ARGS),
    "own_task.py": _example_job("own_task.py", ["--seeds", "2", "--steps", "500"]),
}


def _start(items):
    for name, make in JOBS_BY_NAME.items():
        JOBS.submit(("example", name), make)


def _run(name: str) -> Path:
    (proc,) = JOBS.result(("example", name), JOBS_BY_NAME[name], timeout=900)
    assert proc.returncode == 0, (
        f"examples/{name} failed\n{proc.stdout[-2000:]}{proc.stderr[-4000:]}"
    )
    return JOBS.dir(("example", name)) / "out"


def test_every_example_has_a_test():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(JOBS_BY_NAME)


@pytest.mark.slow  # trains: 2 seeds x 20 episodes of Reacher-v5 (1000 steps each), about 15 s
@background(_start)
def test_gym_reacher_learns_on_every_seed_and_scores_as_gymnasium_does():
    """What examples/gym_reacher.py claims: on the same held-out evaluation episodes, every
    seed's learned theta has a lower PGSD cost than the initial PD controller's and a higher
    Gymnasium return. Then the last seed's learned theta, replayed here in a hand-written loop
    on Reacher-v5 (its own reset and reward), gives the return the example reported."""
    gym = pytest.importorskip("gymnasium")
    out = _run("gym_reacher.py")
    summary = json.loads((out / "summary.json").read_text())
    per_seed = {k: np.asarray(v) for k, v in summary["per_seed"].items()}
    assert summary["seeds"] == 2 and per_seed["eval_cost_initial"].shape == (2,)
    assert np.all(per_seed["eval_cost_learned"] < per_seed["eval_cost_initial"])
    assert np.all(per_seed["eval_return_learned"] > per_seed["eval_return_initial"])
    mean, lo, hi = summary["eval_cost_ratio_learned_over_initial_mean_ci"]
    assert mean < 1 and lo <= mean <= hi
    assert summary["provenance"]["config"]["eval_episodes"] == 5

    sys.path.insert(0, str(EXAMPLES))  # the example's own state and feature maps
    try:
        import gym_reacher as example
    finally:
        sys.path.remove(str(EXAMPLES))
    theta = np.asarray(summary["learned_theta_last_seed"])
    env = gym.make("Reacher-v5")
    returns = []
    for seed in example.EVAL_SEED + np.arange(5):
        obs, _ = env.reset(seed=int(seed))
        ret, done = 0.0, False
        while not done:
            u = example.features(example.state(obs), 0) @ theta
            obs, reward, terminated, truncated, _ = env.step(np.clip(u, -1, 1).astype(np.float32))
            ret, done = ret + float(reward), terminated or truncated
        returns.append(ret)
    # theta went through JSON (float64 repr of float32 values): the return to float tolerance
    np.testing.assert_allclose(np.mean(returns), per_seed["eval_return_learned"][-1], rtol=1e-4)


@pytest.mark.slow  # `pgsd run` of a registered task: compiles and learns, about 40 s
@background(_start)
def test_own_task_learns_through_pgsd_run_and_steps_as_its_docstring_says():
    """What examples/own_task.py claims: `pgsd run` on the task it registers lowers the
    evaluation cost below theta0's on every seed. Then its dynamics, stepped by the Problem it
    builds, against the docstring's equations in NumPy."""
    out = _run("own_task.py")
    results = np.load(out / "results.npz")
    assert results["pgsd_cost"].shape == (2, 500) and not results["pgsd_diverged"].any()
    assert np.all(results["pgsd_eval_cost"] < results["pd_eval_cost"])
    meta = json.loads((out / "meta.json").read_text())
    assert meta["config"]["task"] == "mass" and meta["git_commit"]

    sys.path.insert(0, str(EXAMPLES))
    try:
        import own_task
    finally:
        sys.path.remove(str(EXAMPLES))
    problem = own_task.build(own_task.Config(damping=0.9))
    x, u = np.array([0.3, -0.2]), np.array([0.7])
    step = np.asarray(problem.task.step(problem.params, x, u))
    np.testing.assert_allclose(step, [0.3 + 0.05 * -0.2, 0.9 * -0.2 + 0.05 * 0.7], rtol=1e-6)
    phi = np.asarray(problem.task.features(problem.params, x, 40))
    np.testing.assert_allclose(phi, [0.3 - np.sin(2.0), -0.2, np.cos(2.0)], rtol=1e-6)
