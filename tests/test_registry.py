"""The public extension points (envs.register, pgsd_jax.estimators.register) and the deprecated
0.1 module paths."""

from __future__ import annotations

import importlib
import importlib.util

import jax
import numpy as np
import pytest

import pgsd_jax
import pgsd_jax.envs.linear as linear
from pgsd_jax import envs, estimators
from pgsd_jax.core.rollout import rollout
from pgsd_jax.estimators import pgsd as pgsd_module
from pgsd_jax.experiments import config, experiment


def test_a_registered_estimator_is_built_by_name_with_checked_options(linear_problem):
    def halved(scale: float = 0.5):
        base = pgsd_module.pgsd()
        return base._replace(
            name="halved", gradient=lambda *a: scale * base.gradient(*a), window=None
        )

    estimators.register("halved_test", halved)
    try:
        assert "halved_test" in estimators.names()
        est = estimators.make("halved_test", scale=0.25)
        p = linear_problem
        trace, _ = rollout(p, p.theta0, p.task.init(p.params, jax.random.PRNGKey(0)), 0,
                           np.zeros(p.task.m), jax.random.PRNGKey(1), p.H)  # fmt: skip
        g = est.gradient(p, p.theta0, trace, jax.random.PRNGKey(2))
        ref = pgsd_module.pgsd().gradient(p, p.theta0, trace, jax.random.PRNGKey(2))
        np.testing.assert_allclose(g, 0.25 * np.asarray(ref), rtol=1e-6)
        with pytest.raises(ValueError, match=r"unknown option\(s\) \['sigma'\]"):
            estimators.make("halved_test", sigma=1.0)
        with pytest.raises(ValueError, match="already registered; pass replace=True"):
            estimators.register("halved_test", halved)
        estimators.register("halved_test", halved, replace=True)
        # configs name it like a built-in estimator
        cfg = config.from_dict(
            {
                "task": "linear",
                "methods": ["halved_test"],
                "method": {"halved_test": {"alpha": 0.1}},
            }
        )
        assert cfg.methods == ("halved_test",)
    finally:
        estimators.registry._added.pop("halved_test", None)
    with pytest.raises(ValueError, match="'pgsd' is already registered"):
        estimators.register("pgsd", halved, replace=True)
    with pytest.raises(ValueError, match="expected a callable factory"):
        estimators.register("x", 3)


def test_replacing_a_registered_estimator_recompiles_the_learner(linear_problem):
    # experiment.learn caches compiled learners by method; a name registered again with
    # replace=True must run the new factory, not the learner compiled for the old one
    def scaled(c):
        base = pgsd_module.pgsd()
        return lambda: base._replace(gradient=lambda *a: c * base.gradient(*a), window=None)

    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    method = config.MethodConfig("scaled_test", alpha=0.05)
    try:
        estimators.register("scaled_test", scaled(1.0))
        one, _ = experiment.learn(linear_problem, method, keys, 40)
        estimators.register("scaled_test", scaled(0.0), replace=True)  # never moves theta
        zero, _ = experiment.learn(linear_problem, method, keys, 40)
    finally:
        estimators.registry._added.pop("scaled_test", None)
    theta0 = np.broadcast_to(linear_problem.theta0, zero.theta.shape)
    np.testing.assert_array_equal(zero.theta, theta0)
    assert np.abs(one.theta - theta0).max() > 1e-3


def test_a_registered_task_is_loaded_by_name_and_checked():
    envs.register("linear_copy_test", linear)
    try:
        assert "linear_copy_test" in envs.names()
        assert envs.load("linear_copy_test") is linear
        cfg = config.from_dict({"task": "linear_copy_test", "methods": ["lqr"]})
        assert cfg.env == linear.Config()
        envs.register("dotted_test", "pgsd_jax.envs.linear")  # imported on first load
        assert envs.load("dotted_test") is linear
    finally:
        envs._added.pop("linear_copy_test", None)
        envs._added.pop("dotted_test", None)
    with pytest.raises(ValueError, match="'arm' is already registered"):
        envs.register("arm", linear)
    with pytest.raises(ValueError, match="has no Config or build"):
        envs.register("empty_test", object())
    with pytest.raises(ValueError, match="unknown task 'nope'"):
        envs.load("nope")


@pytest.mark.parametrize(
    "old", ["pgsd_jax.learn", "pgsd_jax.brax_env", "pgsd_jax.costs", "pgsd_jax.native", "envs"]
)
def test_the_old_module_paths_are_gone(old):
    """The 0.1 aliases went in 0.3 (CHANGELOG.md), and the tasks are pgsd_jax.envs, not a
    top-level envs (outside the repository: tests/test_layers.py)."""
    if old == "envs" and importlib.util.find_spec("envs") is not None:
        pytest.skip("the repository root is on sys.path: its envs/ folder is importable here")
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module(old)


def test_the_public_face_lists_what_it_exports():
    assert pgsd_jax.__version__ and pgsd_jax.__version__ != "0+unknown"
    for name in pgsd_jax.__all__:
        assert hasattr(pgsd_jax, name), name
    factories = ("pgsd", "exact", "model", "reinforce", "reinforce_noreset", "finite_diff")
    needed = {"Task", "Problem", "make_problem", "Cost", "costs", "Trace", "rollout", "replay",
              "Estimator", "estimators", "make_learner", "Learner", "TraceUpdater", "AskTell",
              *factories}  # fmt: skip
    assert needed <= set(pgsd_jax.__all__)
    # The estimators are their factories, the same as by name; Algorithm 1's internals and the
    # second names of 0.2 are not part of the face.
    for name in factories:
        assert getattr(pgsd_jax, name) is estimators.factory(name)
    for internal in ("signed_control_gradients", "policy_gradient", "pgsd_gradient",
                     "exact_gradient", "make_estimator", "register_estimator", "init_state",
                     "update"):  # fmt: skip
        assert not hasattr(pgsd_jax, internal), internal
    assert pgsd_jax.costs is importlib.import_module("pgsd_jax.core.costs")
