"""The generic MJCF task: structural S, bad models, the arm through the generic path, and the
exact gradient against float64 central differences."""

from __future__ import annotations

import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import central_difference_gradient

import pgsd_jax.envs.arm as arm
import pgsd_jax.envs.mjcf as mjcf
from pgsd_jax import cli
from pgsd_jax.core.rollout import rollout
from pgsd_jax.envs import _mjx
from pgsd_jax.estimators.exact import exact_gradient
from pgsd_jax.experiments import config as experiment_config
from pgsd_jax.experiments import experiment, runtime
from pgsd_jax.experiments.sweeps import spec

THREE = """<mujoco>
  <option timestep="0.01" integrator="Euler"><flag contact="disable"/></option>
  <worldbody>
    <body name="a"><joint name="j0" type="hinge" axis="0 1 0"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.02" mass="1"/>
      <body name="b" pos="0 0 -0.3"><joint name="j1" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.02" mass="0.5"/>
        <body name="c" pos="0 0 -0.3"><joint name="j2" type="slide" axis="0 0 1"/>
          <geom type="sphere" size="0.03" mass="0.2"/><site name="tip"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="m2" joint="j2" gear="3"/>
    <motor name="m0" joint="j0" gear="-2"/>
    <position name="p1" joint="j1" kp="5"/>
  </actuator>
</mujoco>"""


def _write(tmp_path, text, name="model.xml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_structural_S_reads_gear_and_gain_signs(tmp_path):
    mj_model = mjcf.load_mujoco(_write(tmp_path, THREE))
    st = mjcf.structure(mj_model)
    assert st.names == ("j0", "j1", "j2")
    # actuators m2 -> j2 (gear +3), m0 -> j0 (gear -2), p1 -> j1 (gain kp = +5)
    expected = np.array(
        [[0, -1, 0], [0, 0, 1], [1, 0, 0], [0, -1, 0], [0, 0, 1], [1, 0, 0]], np.float32
    )
    np.testing.assert_array_equal(mjcf.structural_S(st), expected)
    np.testing.assert_array_equal(st.G, [3.0, -2.0, 5.0])


def test_pd_start_follows_the_inertia_rule(tmp_path):
    """Every PD entry of theta0 from the rule, with the inertia computed here: MuJoCo's mass
    matrix at the reference's start (mj_fullM), inverted in the test, I_j = 1 / (M^-1)_jj;
    Kp = I w^2, Kd = 2 zeta I w; column c (gain G_c) drives its joint's row r with -Kp_r a_q_r /
    G_c on the angle feature and -Kd_r a_v_r / G_c on the velocity feature, and nothing on the
    other joints' rows."""
    cfg = mjcf.Config(
        xml=_write(
            tmp_path,
            THREE.replace('<position name="p1" joint="j1" kp="5"/>', '<motor joint="j1"/>'),
        ),
        gravity_compensation="off",
    )
    sp = mjcf.spec(cfg)
    qpos = sp.qpos0.copy()
    qpos[sp.st.qadr] = sp.ref_q[0]
    data = mujoco.MjData(sp.mj_model)
    data.qpos[:] = qpos
    mujoco.mj_forward(sp.mj_model, data)
    M = np.zeros((sp.mj_model.nv, sp.mj_model.nv))
    mujoco.mj_fullM(sp.mj_model, data, M)
    inertia = 1.0 / np.diag(np.linalg.inv(M))[sp.st.dadr]
    w = 2 * np.pi * cfg.pd_frequency
    Kp, Kd = inertia * w**2, 2 * cfg.pd_damping * inertia * w
    nj = len(sp.st.joints)
    assert sorted(sp.st.act_joint.tolist()) == list(range(nj))  # one motor per joint
    for c, (r, G) in enumerate(zip(sp.st.act_joint, sp.st.G, strict=True)):
        expected_q = np.zeros(nj)
        expected_q[r] = -Kp[r] * sp.scale[0, r] / G
        expected_v = np.zeros(nj)
        expected_v[r] = -Kd[r] * sp.scale[1, r] / G
        np.testing.assert_allclose(sp.theta0[:nj, c], expected_q, rtol=1e-6, atol=1e-12)
        np.testing.assert_allclose(sp.theta0[nj : 2 * nj, c], expected_v, rtol=1e-6, atol=1e-12)
    assert np.isfinite(mjcf.pd_start_cost(sp, cfg))


@pytest.mark.parametrize(
    "text, match",
    [
        (
            "<mujoco><worldbody><body><joint/><geom size='.1'/></body></worldbody></mujoco>",
            "no actuators",
        ),
        (
            """<mujoco><worldbody><body><joint name='h'/><geom size='.1'/><site name='s'/></body>
            </worldbody><actuator><general site='s' gear='0 0 1 0 0 0'/></actuator></mujoco>""",
            "transmits through a site",
        ),
        (
            """<mujoco><worldbody><body><freejoint name='f'/><geom size='.1'/></body></worldbody>
            <actuator><motor name='push' joint='f'/></actuator></mujoco>""",
            "actuator 'push' drives joint 'f', a free joint",
        ),
        (
            """<mujoco><worldbody><body><joint name='h'/><geom size='.1'/>
            <body pos='0 0 -1'><joint name='g'/><geom size='.1'/></body></body></worldbody>
            <tendon><fixed name='t'><joint joint='h' coef='1'/><joint joint='g' coef='1'/>
            </fixed></tendon><actuator><motor name='tm' tendon='t'/></actuator></mujoco>""",
            "actuator 'tm' transmits through a tendon",
        ),
        ("<mujoco><worldbody><body></mujoco>", "MuJoCo cannot load"),
        (
            THREE.replace('kp="5"', 'kp="0"'),
            r"actuator 'p1' is a servo \(biastype 'affine'\) without a gain",
        ),
        (
            THREE.replace(
                '<position name="p1" joint="j1" kp="5"/>',
                '<general name="p1" joint="j1" biastype="affine" biasprm="0 2 0"/>',
            ),
            r"actuator 'p1' is a position servo .* whose bias pushes away from its setpoint",
        ),
        (
            THREE.replace(
                '<motor name="m2" joint="j2" gear="3"/>',
                '<general name="m2" joint="j2" dyntype="integrator"/>',
            ),
            "actuator 'm2' is a motor with integrator dynamics",
        ),
        (
            THREE.replace('gear="3"/>', 'dyntype="user"/>').replace("<motor", "<general", 1),
            "actuator 'm2' has dyntype 'user'; expected 'none', 'filter'",
        ),
    ],
)
def test_bad_models_are_value_errors_naming_the_element(tmp_path, text, match):
    with pytest.raises(ValueError, match=match):
        mjcf.build(mjcf.Config(xml=_write(tmp_path, text)))


def test_bad_paths_and_joints(tmp_path):
    with pytest.raises(ValueError, match="env.xml: no such file .*nowhere.xml"):
        mjcf.Config(xml=str(tmp_path / "nowhere.xml"))
    with pytest.raises(ValueError, match="no installed package 'no_such_pkg_xyz'"):
        mjcf.Config(xml="no_such_pkg_xyz:model.xml")
    path = _write(tmp_path, THREE.replace('<motor name="m2" joint="j2" gear="3"/>', ""))
    with pytest.raises(ValueError, match="joint 'j2' has no actuator; a tracked joint needs one"):
        mjcf.build(mjcf.Config(xml=path, joints=("j0", "j1", "j2")))
    with pytest.raises(ValueError, match="actuator 'm2' drives joint 'j2', which is not tracked"):
        mjcf.build(mjcf.Config(xml=_write(tmp_path, THREE), joints=("j0", "j1")))
    with pytest.raises(ValueError, match="no joint named 'elbow'"):
        mjcf.build(mjcf.Config(xml=path, joints=("elbow",)))


def test_bad_references_and_an_mjx_unsupported_model(tmp_path):
    path = _write(tmp_path, THREE.replace('<position name="p1" joint="j1" kp="5"/>', ""))
    ref = tmp_path / "q.npy"
    np.save(ref, np.zeros((10, 3)))  # three columns for the two tracked joints j0, j2
    with pytest.raises(ValueError, match=r"env.reference: expected a table .*nj=2.*\(10, 3\)"):
        mjcf.spec(mjcf.Config(xml=path, reference=str(ref)))
    limited = path.replace("model.xml", "limited.xml")
    text = THREE.replace('type="slide" axis="0 0 1"', 'type="slide" axis="0 0 1" range="-0.1 0.1"')
    _write(tmp_path, text.replace('<position name="p1" joint="j1" kp="5"/>', ""), "limited.xml")
    q = np.zeros((10, 2))
    q[7, 1] = 0.25  # j2 (slide, range +-0.1) at 0.25 m in row 7
    np.save(ref, q)
    with pytest.raises(ValueError, match=r"row 7 puts joint 'j2' at 0.25, outside its range"):
        mjcf.spec(mjcf.Config(xml=limited, reference=str(ref)))
    # the PGS solver is MuJoCo C's only: MJX refuses it when the model is put on the device
    text = Path(path).read_text().replace("integrator=", 'solver="PGS" integrator=')
    pgs = _write(tmp_path, text)
    with pytest.raises(ValueError, match=r"MJX does not support .*mjSOL_PGS.*backend = 'native'"):
        mjcf.build(mjcf.Config(xml=pgs))


def test_a_pd_start_that_does_not_track_is_an_error_with_its_gains(tmp_path):
    path = _write(tmp_path, THREE.replace('<position name="p1" joint="j1" kp="5"/>', ""))
    # negative damping is refused by the config; a 1000 Hz PD start on a 100 Hz model explodes
    with pytest.raises(
        ValueError,
        match=r"env.pd_frequency: the PD start does not track.*"
        r"joint-space gains: j0 Kp [0-9.e+]+ Kd [0-9.e+]+, j2 Kp",
    ):
        mjcf.build(mjcf.Config(xml=path, pd_frequency=1000.0))


def test_relative_paths_in_a_config_are_relative_to_its_folder(tmp_path, monkeypatch):
    folder = tmp_path / "robot"
    folder.mkdir()
    _write(folder, THREE.replace('<position name="p1" joint="j1" kp="5"/>', ""))
    np.save(folder / "q.npy", np.zeros((8, 2)))
    (folder / "exp.toml").write_text(
        'task = "mjcf"\nmethods = ["pgsd"]\n[env]\nxml = "model.xml"\nreference = "q.npy"\n'
        "[method.pgsd]\nalpha = 0.01\n"
    )
    monkeypatch.chdir(tmp_path)  # neither file is in the working directory
    cfg = experiment_config.load("robot/exp.toml")
    assert cfg.env.xml == str(folder.resolve() / "model.xml")
    assert cfg.env.reference == str(folder.resolve() / "q.npy")
    # --set values are command-line paths: relative to the working directory
    with pytest.raises(ValueError, match="env.xml: no such file 'model.xml'"):
        experiment_config.load("robot/exp.toml", ("env.xml=model.xml",))
    # PKG:REL paths stay as they are
    cfg = experiment_config.load("robot/exp.toml", ('env.xml="pgsd_jax.envs:arm/arm.xml"',))
    assert cfg.env.xml == "pgsd_jax.envs:arm/arm.xml"
    # A sweep: its base config's paths relative to that config, axis paths to the sweep's folder
    (folder / "other").mkdir()
    _write(folder / "other", THREE.replace('<position name="p1" joint="j1" kp="5"/>', ""))
    (tmp_path / "spec.toml").write_text(
        'base = "robot/exp.toml"\n[axes]\nmethod = ["pgsd"]\n'
        '"env.xml" = ["robot/model.xml", "robot/other/model.xml"]\n'
    )
    monkeypatch.chdir(folder)
    cells = spec.load(tmp_path / "spec.toml").cells
    got = sorted(c.config.env.xml for c in cells)
    assert got == [str(folder.resolve() / "model.xml"), str(folder.resolve() / "other/model.xml")]
    assert all(c.config.env.reference == str(folder.resolve() / "q.npy") for c in cells)


def _chain(n: int) -> str:
    bodies = "".join(
        f"<body pos='0 0 -0.2'><joint name='j{i}' axis='0 1 0'/>"
        "<geom type='capsule' fromto='0 0 0 0 0 -0.2' size='0.02' mass='0.1'/>"
        for i in range(n)
    )
    motors = "".join(f"<motor joint='j{i}'/>" for i in range(n))
    return (
        "<mujoco><option><flag contact='disable'/></option><worldbody>"
        f"{bodies}{'</body>' * n}</worldbody><actuator>{motors}</actuator></mujoco>"
    )


def test_deep_trees_ask_for_the_xla_flag_and_the_command_sets_it(tmp_path, monkeypatch):
    shallow, deep = _write(tmp_path, THREE), _write(tmp_path, _chain(7), "chain.xml")
    assert _mjx.tree_depth(mjcf.load_native(mjcf.Config(xml=shallow))) == 3
    assert _mjx.tree_depth(mjcf.load_native(mjcf.Config(xml=deep))) == 7
    flag = "--xla_cpu_use_fusion_emitters=false"
    assert mjcf.xla_flags(mjcf.Config(xml=shallow)) == ()
    assert mjcf.xla_flags(mjcf.Config(xml=deep)) == (flag,)
    assert mjcf.xla_flags(mjcf.Config(xml=deep, backend="native")) == ()
    # the pgsd command reads it from the config before JAX starts
    (tmp_path / "deep.toml").write_text(
        'task = "mjcf"\nmethods = ["pgsd"]\n[env]\nxml = "chain.xml"\n[method.pgsd]\nalpha = 1\n'
    )
    args = cli.build_parser().parse_args(["run", str(tmp_path / "deep.toml")])
    assert cli.task_xla_flags(args) == (flag,)
    args = cli.build_parser().parse_args(
        ["run", str(experiment_config.repo_root() / "configs/arm.toml")]
    )
    assert cli.task_xla_flags(args) == ()
    # ... and adds it to XLA_FLAGS unless the user named it
    assert runtime.merged_flags("--a=1", (flag,)) == f"--a=1 {flag}"
    mine = "--xla_cpu_use_fusion_emitters=true"
    assert runtime.merged_flags(mine, (flag, flag)) == mine
    # building the problem without the flag warns (JAX may have started already)
    monkeypatch.setenv("XLA_FLAGS", "")
    with pytest.warns(UserWarning, match="7 bodies deep.*fusion_emitters=false"):
        mjcf.build(mjcf.Config(xml=deep))
    monkeypatch.setenv("XLA_FLAGS", flag)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mjcf.build(mjcf.Config(xml=deep))


@pytest.mark.parametrize(
    "name",
    [
        "mjcf_reacher",
        "mjcf_pusher",
        "mjcf_arm",
        "mjcf_servo_arm",
        "mjcf_manipulator",
        "mjcf_finger",
        "mjcf_shadow_hand",
    ],
)
def test_shipped_configs_load(name):
    cfg = experiment_config.load(experiment_config.repo_root() / "configs" / f"{name}.toml")
    assert cfg.task == "mjcf"
    with warnings.catch_warnings():
        # the servo arm's reference is shrunk to its servos' torque (env.feasible = "scale")
        warnings.filterwarnings("ignore", "(?s).*servo_arm.xml: env.feasible = 'scale' shrank")
        sp = mjcf.spec(cfg.env)  # NumPy only: structure, reference, S, theta0
    assert sp.S.shape == (2 * len(sp.st.joints), sp.mj_model.nu - len(sp.st.held))
    lo, hi = sp.mj_model.jnt_range[sp.st.joints].T
    limited = sp.mj_model.jnt_limited[sp.st.joints].astype(bool)
    inside = (sp.ref_q >= lo) & (sp.ref_q <= hi)
    assert inside[:, limited].all()
    if cfg.env.feasible != "off":  # the reference fits what the actuators give
        assert sp.ref.fit.fits


def _arm_through_mjcf(tmp_path, **changes):
    acfg = arm.Config()
    P = acfg.period
    q = arm.inverse_kinematics(arm.hand_path(acfg, np.arange(P) / P)).T  # (P, 2) float64
    np.save(tmp_path / "arm_q.npy", q)
    cfg = mjcf.Config(
        xml="pgsd_jax.envs:arm/arm.xml",
        reference=str(tmp_path / "arm_q.npy"),
        feature_scale=acfg.feature_scale,
        constant_feature=False,
        pd_gains=(acfg.kp, acfg.kd),
        noise_std=acfg.noise_std,
        normalize_cost=False,
        s_scale="sign",
        diverge_cost=10.0,
        gravity_compensation=False,  # the arm task has no feedforward
        **changes,
    )
    return arm.build(acfg), mjcf.build(cfg)


@pytest.mark.slow
def test_the_arm_through_the_generic_path_equals_the_arm_task(tmp_path, arm_pgsd):
    a, g = _arm_through_mjcf(tmp_path)
    for field in ("S", "theta0", "mask", "noise_std", "diverge_cost"):
        np.testing.assert_array_equal(getattr(a, field), getattr(g, field), err_msg=field)
    for key in ("Q", "R"):
        np.testing.assert_array_equal(a.cost_params[key], g.cost_params[key])
    assert (a.task.n, a.task.m, a.task.k, a.H) == (g.task.n, g.task.m, g.task.k, g.H)

    def window(problem):
        x0 = problem.task.init(problem.params, None)
        zero = jnp.zeros(problem.task.m)
        trace, _ = rollout(
            problem, problem.theta0, x0, jnp.int32(0), zero, jax.random.PRNGKey(3), 300
        )
        return trace

    ta, tg = (jax.jit(window)(p) for p in (a, g))
    # Two programs of the same float32 physics: rounding over 300 steps (measured at most
    # 1.2e-6 in a feature with the tests' XLA flags), against features of order 0.01-1.
    for field in ("s", "ref", "phi", "u"):
        np.testing.assert_allclose(
            getattr(ta, field), getattr(tg, field), rtol=1e-5, atol=2e-6, err_msg=field
        )
    # PGSD learning: the generic task on native MuJoCo C (env.backend = "native") against the
    # arm task's MJX learner (conftest's arm_pgsd: configs/arm.toml's step size, 4 seeds, 300
    # steps) from the same keys. The windows above are the same and the physics agree with MJX
    # to ~1e-6, so the curves match step by step (as tests/test_native.py for the arm task).
    cfg, _, mjx = arm_pgsd
    native = experiment.build_problem(cfg, _arm_through_mjcf(tmp_path, backend="native")[1])
    rn, _ = experiment.learn(native, cfg.method["pgsd"], experiment.seed_keys(cfg), cfg.steps)
    moved = np.abs(np.asarray(mjx.theta) - np.asarray(a.theta0)).max()
    assert moved > 0.05  # the updates moved theta, so matching parameters is not trivial
    np.testing.assert_allclose(rn.cost, mjx.cost, rtol=5e-3, atol=1e-8)
    np.testing.assert_allclose(rn.theta, mjx.theta, atol=2e-3 * moved)


@pytest.mark.slow
def test_exact_gradient_matches_float64_central_differences(tmp_path):
    """MJX forward mode in float64 against central differences of the window's cost replayed on
    MuJoCo C (the native backend: independent of MJX, and it compiles no physics)."""
    path = _write(
        tmp_path,
        THREE.replace('<position name="p1" joint="j1" kp="5"/>', '<motor name="m1" joint="j1"/>'),
    )
    with jax.enable_x64(True):
        problem = mjcf.build(mjcf.Config(xml=path, H=3))
        native = mjcf.build(mjcf.Config(xml=path, H=3, backend="native"))
        assert problem.params.model.body_mass.dtype == jnp.float64
        theta = problem.theta0 * 1.3
        x0 = native.task.init(native.params, None)
        zero = jnp.zeros(problem.task.m, theta.dtype)
        run = jax.jit(rollout, static_argnums=6)
        _, x = run(native, theta, x0, jnp.int32(0), zero, jax.random.PRNGKey(1), 17)
        trace, _ = run(native, theta, x, jnp.int32(17), zero, jax.random.PRNGKey(2), native.H)
        assert trace.s.dtype == jnp.float64
        fd = central_difference_gradient(native, theta, trace)
        assert np.abs(fd).max() > 0
        g = np.asarray(jax.jit(exact_gradient, static_argnums=3)(problem, theta, trace, "per_step"))
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-9 * np.abs(fd).max())
