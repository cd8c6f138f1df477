"""The approximate-model estimator: closed forms on a linear system, zero error == exact, errors.

The linear system s' = A s + B (u + w) with a model (A_m, B_m) != (A, B): the estimate must equal
the closed-loop gradient written out with plain float64 NumPy loops, with the model's matrices,
along the executed trace (at = "trace") or along the window replayed in the model (at = "model").
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from conftest import JOBS, background

import pgsd_jax.envs.arm as arm
from pgsd_jax import estimators
from pgsd_jax.core import mjx_model
from pgsd_jax.core.rollout import rollout
from pgsd_jax.estimators import model as model_estimator
from pgsd_jax.experiments import config as config_lib
from pgsd_jax.experiments.config import MethodConfig
from pgsd_jax.experiments.experiment import _method_key
from pgsd_jax.experiments.procedures import systems
from pgsd_jax.experiments.sweeps import spec
from pgsd_jax.learning.learn import make_learner

F_A = np.array([[1.3, 0.5], [1.0, 0.8]])  # the model's A = A * F_A (entrywise), B = B * F_B
F_B = np.array([[0.6, 2.0], [1.5, 1.2]])


def _trace(problem, theta, t0=7, key=3):
    key = jax.random.PRNGKey(key)
    x0 = problem.task.init(problem.params, key) + jnp.array([0.3, -0.2])
    return rollout(problem, theta, x0, jnp.int32(t0), jnp.zeros(problem.task.m), key, problem.H)[0]


def closed_form(A, B, theta, Q, R, s, ref, u, phi, n):
    """(1/H) sum_j phi_j grad_u_j^T for u = theta^T (s - s*, s*, 1) on s' = A s + B u, written as
    plain loops: grad_u_j = R u_j + sum_{t' > j} (d s_t'/d u_j)^T Q (s_t' - s*_t')
    + sum_{tau > j} (d u_tau/d u_j)^T R u_tau, with d s_t'/d u_j = (A + B K)^(t'-j-1) B and
    d u_tau/d u_j = K d s_tau/d u_j, K = theta[:n]^T."""
    H = u.shape[0]
    K = theta[:n].T
    Acl = A + B @ K
    grad_u = np.zeros_like(u)
    for j in range(H):
        g = R * u[j]
        P = B.copy()  # d s_{j+1} / d u_j
        for tp in range(j + 1, H + 1):
            g = g + P.T @ (Q * (s[tp] - ref[tp]))
            if tp < H:
                g = g + (K @ P).T @ (R * u[tp])
            P = Acl @ P
        grad_u[j] = g
    return phi.T @ grad_u / H


def model_replay_np(A, B, theta, s0, ref, w):
    """The window replayed in (A, B) from s0 with the recorded noise: (s (H+1, n), u, phi)."""
    s, us, phis = [s0], [], []
    for j in range(w.shape[0]):
        phi = np.concatenate([s[-1] - ref[j], ref[j], [1.0]])
        u = theta.T @ phi
        s.append(A @ s[-1] + B @ (u + w[j]))
        us.append(u)
        phis.append(phi)
    return np.array(s), np.array(us), np.array(phis)


@pytest.fixture(scope="module")
def linear_case(linear_problem):
    problem = linear_problem
    theta = np.asarray(problem.theta0) + 0.1 * np.random.default_rng(0).normal(
        size=problem.theta0.shape
    )
    theta = jnp.asarray(theta, problem.theta0.dtype)
    return problem, theta, _trace(problem, theta)


@pytest.mark.parametrize("at", ["trace", "model"])
def test_linear_model_matches_closed_form(linear_case, at):
    problem, theta, trace = linear_case
    est = estimators.make("model", at=at, scale={"A": F_A.tolist(), "B": F_B.tolist()})
    g = np.asarray(jax.jit(lambda p, tr: est.gradient(p, theta, tr, None))(problem, trace))
    A = np.asarray(problem.params.A, np.float64) * F_A
    B = np.asarray(problem.params.B, np.float64) * F_B
    Q = np.asarray(problem.cost_params["Q"], np.float64)
    R = np.asarray(problem.cost_params["R"], np.float64)
    th = np.asarray(theta, np.float64)
    ref = np.asarray(trace.ref, np.float64)
    if at == "trace":
        s, u, phi = (np.asarray(a, np.float64) for a in (trace.s, trace.u, trace.phi))
    else:
        s0, w = np.asarray(trace.s[0], np.float64), np.asarray(trace.w, np.float64)
        s, u, phi = model_replay_np(A, B, th, s0, ref, w)
        # the model replay really differs from the executed trace
        assert np.abs(s - np.asarray(trace.s)).max() > 1e-2
    want = closed_form(A, B, th, Q, R, s, ref, u, phi, problem.task.n)
    np.testing.assert_allclose(g, want, rtol=2e-4, atol=1e-6 * np.abs(want).max())
    # and it is not the true system's gradient
    true = closed_form(
        np.asarray(problem.params.A, np.float64),
        np.asarray(problem.params.B, np.float64),
        th,
        Q,
        R,
        *(np.asarray(a, np.float64) for a in (trace.s, trace.ref, trace.u, trace.phi)),
        problem.task.n,
    )
    assert np.abs(g - true).max() > 1e-2 * np.abs(true).max()


@pytest.mark.parametrize(
    "options", [{}, {"at": "model"}, {"kind": "linearized"}, {"kind": "linearized", "at": "model"}]
)
def test_zero_error_and_linearized_equal_exact_on_linear(linear_case, options):
    """The model is the system (no scale, no xml): exact's estimate; the linearisation of a linear
    system is the system, in both modes (the model replay then reproduces the trace)."""
    problem, theta, trace = linear_case
    est, ex = estimators.make("model", **options), estimators.make("exact")
    f = jax.jit(lambda p, tr: (est.gradient(p, theta, tr, None), ex.gradient(p, theta, tr, None)))
    g, g_ex = f(problem, trace)
    np.testing.assert_allclose(g, g_ex, rtol=2e-4, atol=1e-6 * float(jnp.abs(g_ex).max()))


@pytest.mark.slow
def test_window_equals_gradient_on_the_same_trace(linear_problem):
    problem = linear_problem
    key = jax.random.PRNGKey(5)
    x0 = problem.task.init(problem.params, key)
    for at in ("trace", "model"):
        est = estimators.make("model", at=at, scale={"B": 0.7})
        trace, _, g = est.window(
            problem, problem.theta0, x0, jnp.int32(2), jnp.zeros(2), key, problem.H, 0.0
        )
        np.testing.assert_allclose(
            g, est.gradient(problem, problem.theta0, trace, key), rtol=1e-5, atol=1e-7
        )


@pytest.mark.slow
def test_arm_zero_error_equals_exact_and_scale_changes_only_the_model(
    arm_problem, arm_jax_problem, tmp_path
):
    problem = arm_problem
    key = jax.random.PRNGKey(1)
    # the window is drawn on the arm written in JAX (the same state and dynamics to 1e-5, and it
    # compiles in a fraction of the time): both gradients below are taken on the MJX arm
    jx = arm_jax_problem
    x0 = jx.task.init(jx.params, key)
    run = jax.jit(rollout, static_argnums=6)
    trace = run(jx, jx.theta0, x0, jnp.int32(40), jnp.zeros(2), key, jx.H)[0]
    copy = tmp_path / "arm_copy.xml"
    copy.write_text(arm.XML.read_text())
    # the same MJCF under another name, every field scaled by 1: zero model error
    same = estimators.make("model", xml=str(copy), scale={"body_mass": 1.0, "dof_damping": 1.0})
    ex = estimators.make("exact")
    f = jax.jit(lambda p, tr: [e.gradient(p, p.theta0, tr, key) for e in (same, ex)])
    g_same, g_ex = f(problem, trace)
    np.testing.assert_allclose(g_same, g_ex, rtol=1e-5, atol=1e-6 * float(jnp.abs(g_ex).max()))
    # the MJCF was first put into MJX inside that trace; the cached model must be concrete
    # arrays (tracers there would leak into the next trace)
    np.asarray(model_estimator._load(str(copy.resolve()))[0].body_mass)

    params = problem.params
    mass, inertia = np.asarray(params.model.body_mass), np.asarray(params.model.body_inertia)
    factors = {"body_mass": [1.0, 2.0, 0.5], "body_inertia": 1.3}
    out = mjx_model.scaled(params, factors)
    np.testing.assert_allclose(out.model.body_mass, mass * np.array([1.0, 2.0, 0.5]), rtol=1e-6)
    np.testing.assert_allclose(out.model.body_inertia, inertia * 1.3, rtol=1e-6)
    np.testing.assert_array_equal(out.model.dof_damping, params.model.dof_damping)
    np.testing.assert_array_equal(params.model.body_mass, mass)  # the system is untouched
    np.testing.assert_array_equal(params.model.body_inertia, inertia)


ARM_THREE_JOINTS = """<mujoco><worldbody><body><joint name="shoulder" type="hinge"/>
<geom size="0.05" mass="1"/><body><joint name="elbow" type="hinge"/><geom size="0.05" mass="1"/>
<body><joint name="wrist" type="hinge"/><geom size="0.05" mass="1"/></body></body></body>
</worldbody><actuator><motor joint="shoulder"/><motor joint="elbow"/></actuator></mujoco>"""


@pytest.mark.slow
def test_errors_name_the_option(arm_problem, tmp_path):
    with pytest.raises(ValueError, match=r"method.model.at: expected one of"):
        estimators.make("model", at="future")
    with pytest.raises(ValueError, match=r"method.model.kind"):
        estimators.make("model", kind="")
    with pytest.raises(ValueError, match=r"method.model.xml: expected the path"):
        estimators.make("model", xml=str(tmp_path / "missing.xml"))
    with pytest.raises(ValueError, match=r"method.model.scale: expected a table"):
        estimators.make("model", scale=1.3)
    params = arm_problem.params
    with pytest.raises(ValueError, match=r"method.model.scale.body_mas: not a field"):
        mjx_model.scaled(params, {"body_mas": 1.2})
    with pytest.raises(ValueError, match=r"method.model.scale.body_mass: expected finite factors"):
        mjx_model.scaled(params, {"body_mass": -0.5})
    with pytest.raises(ValueError, match=r"method.model.scale.jnt_type: not a floating-point"):
        mjx_model.scaled(params, {"jnt_type": 2.0})
    with pytest.raises(ValueError, match=r"does not broadcast"):
        mjx_model.scaled(params, {"body_mass": [1.0, 2.0]})
    xml = tmp_path / "three.xml"
    xml.write_text(ARM_THREE_JOINTS)
    with pytest.raises(
        ValueError, match=r"method.model.xml: the model's nq differ.*expected 2, got 3"
    ):
        mjx_model.with_model(params, *mjx_model.load(xml)[1:])
    # a bad field fails while the learner is traced (shapes only), before anything compiles
    est = estimators.make("model", scale={"geom_frictions": 2.0})
    with pytest.raises(ValueError, match=r"method.model.scale.geom_frictions"):
        traced_window(est, arm_problem)


def traced_window(est, problem):
    """Trace (never compile) the estimator's window from the task's start state."""
    key = jax.random.PRNGKey(0)

    def window(p):
        x0 = p.task.init(p.params, key)
        return est.window(p, p.theta0, x0, jnp.int32(0), jnp.zeros(p.task.m), key, p.H, 0.0)

    return jax.eval_shape(window, problem)


def test_linearized_needs_full_state():
    import pgsd_jax.envs.car as car

    problem = car.build(car.Config())
    est = estimators.make("model", kind="linearized")
    with pytest.raises(ValueError, match=r"method.model.kind: 'linearized' needs a task whose"):
        traced_window(est, problem)


def test_config_table_and_relative_xml(tmp_path):
    (tmp_path / "models").mkdir()
    xml = tmp_path / "models" / "arm_copy.xml"
    xml.write_text(arm.XML.read_text())
    raw = {
        "task": "arm",
        "methods": ["model"],
        "method": {
            "model": {
                "alpha": 100.0,
                "at": "trace",
                "xml": "models/arm_copy.xml",
                "scale": {"body_mass": 1.2},
            }
        },
    }
    raw = config_lib.anchor_paths(raw, tmp_path)
    cfg = config_lib.from_dict(raw)
    method = cfg.method["model"]
    assert method.options["xml"] == str(tmp_path / "models" / "arm_copy.xml")
    assert method.options["scale"] == {"body_mass": 1.2}
    hash(_method_key(method))  # a table option still gives a hashable compile key
    name, _, _, options, _, _ = _method_key(method)
    estimators.make(name, **dict(options))  # the frozen pairs build the same estimator


@pytest.mark.slow
def test_seed_systems_draws_and_nominal_model(linear_problem):
    problem = linear_problem
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    ranges = systems.check_ranges(problem, {"A": [0.9, 1.1], "B": (0.5, 2.0)})
    f = systems.draw(keys, ranges)
    assert set(f) == {"A", "B"}
    for name, (lo, hi) in ranges.items():
        assert np.all((f[name] >= lo) & (f[name] <= hi)) and len(set(np.asarray(f[name]))) == 4
    assert not np.allclose(f["A"], (f["B"] - 0.5) / 1.5 * 0.2 + 0.9)  # independent draws
    np.testing.assert_array_equal(f["A"], systems.draw(keys, ranges)["A"])
    with pytest.raises(ValueError, match=r"systems.C: not a field"):
        systems.check_ranges(problem, {"C": [0.9, 1.1]})
    with pytest.raises(ValueError, match=r"systems.A: expected finite 0 <= lo <= hi"):
        systems.check_ranges(problem, {"A": [1.2, 1.1]})

    steps = 20
    got = {}
    for name in ("exact", "model"):
        method = MethodConfig(name, 0.05)
        got[name] = systems.learn(problem, method, keys, steps, f).cost
    # seed by seed, built independently: the system's A, B written into a fresh problem; the
    # model estimator told the nominal by the inverse factors
    for i in range(4):
        fa, fb = float(f["A"][i]), float(f["B"][i])
        params = problem.params._replace(A=problem.params.A * fa, B=problem.params.B * fb)
        own = problem.replace(params=params)
        for name, est in (
            ("exact", estimators.make("exact")),
            ("model", estimators.make("model", scale={"A": 1 / fa, "B": 1 / fb})),
        ):
            learner = make_learner(est, optax.sgd(0.05), steps // problem.H)
            want = jax.jit(learner.run)(keys[i], own).cost
            np.testing.assert_allclose(got[name][i], want, rtol=2e-4, atol=1e-7)
    assert not np.allclose(got["exact"], got["model"])  # the nominal model is not the system


def test_sweep_axis_of_a_file_option_is_relative_to_the_sweep(tmp_path):
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "arm_copy.xml").write_text(arm.XML.read_text())
    raw = {
        "base": {"task": "arm", "methods": ["model"], "method": {"model": {"alpha": 1.0}}},
        "grid": [{"method": ["model"], "method.model.xml": ["models/arm_copy.xml"]}],
    }
    (cell,) = spec.from_dict(raw, tmp_path).cells
    assert cell.config.method["model"].options["xml"] == str(
        tmp_path.resolve() / "models" / "arm_copy.xml"
    )


def test_a_model_the_task_ships_is_differentiated_by_name(linear_case, arm_problem):
    problem, theta, trace = linear_case

    def half_b(params, x, u, t):  # B halved: the same model as scale = {"B": 0.5}
        return params.A @ x + 0.5 * params.B @ u

    shipped = problem.replace(task=problem.task._replace(models=(("half_b", half_b),)))
    for at in ("trace", "model"):
        by_name = estimators.make("model", kind="half_b", at=at)
        by_scale = estimators.make("model", scale={"B": 0.5}, at=at)
        g1 = by_name.gradient(shipped, theta, trace, None)
        g2 = by_scale.gradient(problem, theta, trace, None)
        np.testing.assert_allclose(g1, g2, rtol=1e-5, atol=1e-7)
    est = estimators.make("model", kind="half_b")
    with pytest.raises(ValueError, match=r"task 'arm' ships \(it ships none\), got 'half_b'"):
        traced_window(est, arm_problem)


def test_car_bicycle_step_closed_form():
    from pgsd_jax.envs.car import bicycle
    from pgsd_jax.envs.car.pose import car_pose

    c = bicycle.CONSTANTS
    psi, v, dt = 0.7, 1.8, 0.02
    qpos = np.zeros(13)
    qpos[:3] = (1.0, -2.0, 0.045)
    qpos[3:7] = (np.cos(psi / 2), 0.0, 0.0, np.sin(psi / 2))
    qpos[7:] = np.arange(6) * 0.1  # wheel and steering joints: carried over
    qvel = np.zeros(12)
    qvel[:2] = v * np.cos(psi), v * np.sin(psi)
    qvel[6:] = np.arange(6) * -0.2
    u = np.array([0.6, 0.2])
    q2, v2 = bicycle.step((jnp.asarray(qpos), jnp.asarray(qvel)), jnp.asarray(u), dt)
    p, psi2, vw, w = (np.asarray(a, np.float64) for a in car_pose((q2, v2)))
    turn = np.tan(c.steer_gain * u[1]) / c.wheelbase
    v_next = v + dt / c.tau * (c.v_top * u[0] - v)
    np.testing.assert_allclose(
        p, [1.0 + dt * v * np.cos(psi), -2.0 + dt * v * np.sin(psi)], rtol=1e-5
    )
    np.testing.assert_allclose(psi2, psi + dt * v * turn, rtol=1e-5)
    np.testing.assert_allclose(vw, v_next * np.array([np.cos(psi2), np.sin(psi2)]), rtol=1e-5)
    np.testing.assert_allclose(w, v_next * turn, rtol=1e-5)
    np.testing.assert_allclose(q2[7:], qpos[7:], rtol=1e-6)
    np.testing.assert_allclose(v2[6:], qvel[6:], rtol=1e-6)
    np.testing.assert_allclose(q2[2], qpos[2])


NO_JAX_YET = (
    "import jax._src.xla_bridge as xb\n"
    "from pgsd_jax.experiments.sweeps import spec\n"
    "s = spec.load('configs/sweeps/model_error_arm.toml')\n"
    "assert any('xml' in c.config.method['model'].options for c in s.cells if "
    "c.method == 'model')\n"
    "assert not xb.backends_are_initialized()\n"
)


def _no_jax_yet(directory):
    return [([sys.executable, "-c", NO_JAX_YET], {"cwd": config_lib.repo_root()})]


@pytest.mark.slow  # a fresh interpreter (JAX and the library imported)
@background(lambda items: JOBS.submit("model xml without jax", _no_jax_yet))
def test_a_config_naming_a_model_xml_loads_without_starting_jax():
    """Config validation builds the estimator; the MJCF goes into MJX only when the learner is
    traced, so `pgsd` can still set JAX's runtime flags (device count, XLA flags) after it."""
    (proc,) = JOBS.result("model xml without jax", _no_jax_yet, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_the_panda_model_error_sweep_runs_the_model_gradient_at_the_exact_gradients_step():
    """configs/sweeps/model_error_panda.toml does not tune per cell: its model cells run at the
    exact gradient's tuned step, which it copies from configs/mjcf_panda.toml; a re-tune there
    (``pgsd tune --write``) must be copied here too, or the sweep compares other steps."""
    configs = Path(__file__).resolve().parents[1] / "configs"
    sweep = spec.load(configs / "sweeps" / "model_error_panda.toml")
    base = config_lib.load(configs / "mjcf_panda.toml")
    assert not sweep.options.tune
    exact = base.method["exact"].alpha
    alphas = {c.method: c.config.method[c.method].alpha for c in sweep.cells}
    assert alphas["model"] == exact and alphas["exact"] == exact
