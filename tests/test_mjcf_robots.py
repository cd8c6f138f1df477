"""The generic MJCF task on robot descriptions: servos (position, affine general, velocity,
integrator and filtered ones), held actuators (a tendon gripper), sensors, the reference's
feasibility against the actuators' limits and the gravity feedforward. Each against an
independent computation: native mj_step loops fed controls written here from the XML's numbers,
mj_inverse and qfrc_bias called here, finite differences of native MuJoCo."""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import central_difference_gradient

import pgsd_jax.envs.mjcf as mjcf
from pgsd_jax import cli
from pgsd_jax.core.rollout import rollout
from pgsd_jax.envs import _mjx

# Six joints, one actuator kind each; no gravity, so every start is the actuator's alone.
SERVOS = """<mujoco model="servos">
  <compiler angle="radian"/>
  <option timestep="0.005" integrator="Euler" gravity="0 0 0"><flag contact="disable"/></option>
  <default><joint axis="0 1 0" damping="0.05"/><geom type="capsule" size="0.02"/></default>
  <worldbody>
    <body name="b0"><joint name="j0" range="-1.5 1.5"/>
      <geom fromto="0 0 0 0.3 0 0" mass="1"/>
      <body name="b1" pos="0.3 0 0"><joint name="j1" range="-2 2"/>
        <geom fromto="0 0 0 0.25 0 0" mass="0.5"/>
      </body>
    </body>
    <body name="b2" pos="0 1 0"><joint name="j2" type="slide" axis="1 0 0" range="-0.2 0.2"/>
      <geom type="sphere" size="0.05" mass="0.8"/>
    </body>
    <body name="b3" pos="0 2 0"><joint name="j3" range="-1 1"/>
      <geom fromto="0 0 0 0.2 0 0" mass="0.3"/>
    </body>
    <body name="b4" pos="0 3 0"><joint name="j4" range="-1 1"/>
      <geom fromto="0 0 0 0.2 0 0" mass="0.3"/>
    </body>
    <body name="b5" pos="0 4 0"><joint name="j5" range="-1 1"/>
      <geom fromto="0 0 0 0.2 0 0" mass="0.3"/>
    </body>
  </worldbody>
  <actuator>
    <position name="pos" joint="j0" kp="60" kv="4"/>
    <general name="aff" joint="j1" gear="2" gainprm="5" biastype="affine" biasprm="0.5 -5 -0.2"/>
    <velocity name="vel" joint="j2" kv="20"/>
    <intvelocity name="int" joint="j3" kp="4" actrange="-3 3"/>
    <position name="lag" joint="j4" kp="5" kv="0.2" timeconst="0.02"/>
    <general name="flt" joint="j5" dyntype="filter" dynprm="0.03" gainprm="1"/>
  </actuator>
</mujoco>"""

# A planar two-link arm with a two-finger gripper driven through a tendon (held: env.hold).
GRIPPER = """<mujoco model="gripper">
  <option timestep="0.005" integrator="Euler"><flag contact="disable"/></option>
  <default><joint axis="0 0 1" damping="0.05"/><geom type="capsule" size="0.02"/></default>
  <worldbody>
    <body name="l1"><joint name="s"/><geom fromto="0 0 0 0.3 0 0" mass="0.6"/>
      <body name="l2" pos="0.3 0 0"><joint name="e"/><geom fromto="0 0 0 0.25 0 0" mass="0.4"/>
        <body name="palm" pos="0.25 0 0">
          <body name="fl"><joint name="fl" type="slide" axis="0 1 0" range="0 0.04"/>
            <geom type="box" size="0.01 0.005 0.02" pos="0.02 0.01 0" mass="0.02"/></body>
          <body name="fr"><joint name="fr" type="slide" axis="0 -1 0" range="0 0.04"/>
            <geom type="box" size="0.01 0.005 0.02" pos="0.02 -0.01 0" mass="0.02"/></body>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="grip"><joint joint="fl" coef="1"/><joint joint="fr" coef="1"/></fixed>
  </tendon>
  <actuator>
    <motor name="ms" joint="s" ctrlrange="-5 5"/>
    <motor name="me" joint="e" ctrlrange="-3 3"/>
    <general name="grasp" tendon="grip" gainprm="2" ctrlrange="0 1"/>
  </actuator>
  <sensor><tendonpos tendon="grip"/><jointlimitfrc joint="fl"/><actuatorfrc actuator="grasp"/>
  </sensor>
</mujoco>"""

# A vertical two-link arm under gravity on torque motors: 3 kg links, gear 10, ctrl +-0.8.
HEAVY = """<mujoco model="heavy">
  <compiler angle="radian"/>
  <option timestep="0.005" integrator="Euler"><flag contact="disable"/></option>
  <default><joint axis="0 1 0" damping="0.2" range="-2.5 2.5"/>
    <geom type="capsule" size="0.03"/></default>
  <worldbody>
    <body name="u"><joint name="sh"/><geom fromto="0 0 0 0 0 -0.5" mass="3"/>
      <body name="f" pos="0 0 -0.5"><joint name="el"/><geom fromto="0 0 0 0 0 -0.5" mass="3"/>
      </body>
    </body>
  </worldbody>
  <keyframe><key name="up" qpos="1.2 0"/></keyframe>
  <actuator>
    <motor name="msh" joint="sh" gear="10" ctrlrange="-0.8 0.8"/>
    <motor name="mel" joint="el" gear="10" ctrlrange="-0.8 0.8"/>
  </actuator>
</mujoco>"""


def _write(tmp_path, text, name="model.xml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def _rollout_native(cfg, steps):
    """The task's own rollout of theta0 on native MuJoCo in float64, noise off: its states."""
    with jax.enable_x64(True):
        problem = mjcf.build(cfg)
        x0 = problem.task.init(problem.params, None)
        zero = jnp.zeros(problem.task.m)
        run = jax.jit(rollout, static_argnums=6)
        trace, _ = run(problem, problem.theta0, x0, jnp.int32(0), zero, jax.random.PRNGKey(0), 1)
        xs, x = [], x0
        for t in range(steps):  # one step at a time: every state, in order
            trace, x = run(problem, problem.theta0, x, jnp.int32(t), zero, jax.random.PRNGKey(0), 1)
            xs.append([np.asarray(a) for a in x])
    return problem, xs


def test_each_actuator_kind_is_read_from_its_parameters(tmp_path):
    mj_model = mjcf.load_mujoco(_write(tmp_path, SERVOS))
    st = mjcf.structure(mj_model)
    got = [(a.kind, a.dyn, a.kappa, a.offset) for a in st.info]
    # setpoint w = kappa y* + offset where the servo's force kp w + b0 + b1 gear q vanishes
    assert got == [
        ("position", "none", 1.0, 0.0),  # <position kp=60>: w = q*
        ("position", "none", 2.0, -0.5 / 5),  # 5 w + 0.5 - 5 (2 q) = 0
        ("velocity", "none", 1.0, 0.0),  # <velocity kv=20>: w = dq*
        ("position", "integrator", 1.0, 0.0),  # <intvelocity>: act = q*, ctrl its rate
        ("position", "filter", 1.0, 0.0),  # timeconst: filterexact
        ("motor", "filter", 0.0, 0.0),
    ]
    np.testing.assert_array_equal(st.G, [60.0, 10.0, 20.0, 4.0, 5.0, 1.0])
    assert mj_model.na == 3  # int, lag, flt


def test_the_servo_start_is_the_servo_fed_the_reference(tmp_path):
    """theta0 on the servo model, rolled out by the task itself (native MuJoCo, float64, no
    noise), against an mj_step loop fed, from the XML's numbers, each servo's setpoint: q*,
    2 q* - 0.5/5, dq*, the rate dq* (activation from q*(0)), q* through its filter, and for
    the filtered motor a PD written here with the configured gains."""
    cfg = mjcf.Config(
        xml=_write(tmp_path, SERVOS), backend="native", noise_std=0.0, pd_gains=(0.5, 0.05)
    )
    sp = mjcf.spec(cfg)
    T = 120
    problem, xs = _rollout_native(cfg, T)
    assert problem.task.m == 6 and problem.theta0.shape == (3 * 6 + 2 + 5, 6)
    assert sp.columns == ("q*:j0", "q*:j1", "q*:j4", "dq*:j2", "dq*:j3")
    m = sp.mj_model
    data = mujoco.MjData(m)
    q, v = sp.ref_q, sp.ref_v
    data.qpos[:], data.qvel[:] = q[0], v[0]
    data.act[:] = [q[0, 3], q[0, 4], 0.0]  # int: setpoint q*(0); lag: its ctrl q*(0); flt: PD 0
    for t in range(T):
        pd = -0.5 * (data.qpos[5] - q[t, 5]) - 0.05 * (data.qvel[5] - v[t, 5])
        data.ctrl[:] = [q[t, 0], 2 * q[t, 1] - 0.5 / 5, v[t, 2], v[t, 3], q[t, 4], pd]
        mujoco.mj_step(m, data)
        qpos, qvel, act = xs[t]
        # theta0 is float32 (as every task's): controls agree to ~1e-7, states to ~1e-7
        np.testing.assert_allclose(qpos, data.qpos, rtol=0, atol=1e-6, err_msg=f"step {t}")
        np.testing.assert_allclose(qvel, data.qvel, rtol=0, atol=1e-5, err_msg=f"step {t}")
        np.testing.assert_allclose(act, data.act, rtol=0, atol=1e-6, err_msg=f"step {t}")
    assert np.abs(data.qpos - q[T % q.shape[0]]).max() < 0.1  # and the servos do track


def test_S_has_the_signs_of_native_finite_differences(tmp_path):
    """For every driven actuator, a small change of its control moves its own joint's angle and
    velocity, three steps later (a filtered one acts a step late), with the sign S gives."""
    sp = mjcf.spec(mjcf.Config(xml=_write(tmp_path, SERVOS)))
    m, st = sp.mj_model, sp.st
    nj = len(st.joints)

    def after(ctrl, steps=3):
        data = mujoco.MjData(m)
        data.qpos[:], data.qvel[:], data.act[:] = sp.ref_q[40], sp.ref_v[40], sp.act0
        data.ctrl[:] = ctrl
        mujoco.mj_step(m, data, nstep=steps)
        return data.qpos[st.qadr].copy(), data.qvel[st.dadr].copy()

    base = np.array([sp.ref_q[40, 0], 2 * sp.ref_q[40, 1], 0, 0, sp.ref_q[40, 4], 0])
    q0, v0 = after(base)
    for a in range(len(st.actuators)):
        q1, v1 = after(base + 1e-4 * np.eye(len(base))[a])
        j = st.act_joint[a]
        assert np.sign(q1[j] - q0[j]) == sp.S[j, a] != 0, a
        assert np.sign(v1[j] - v0[j]) == sp.S[nj + j, a], a


def test_a_held_tendon_gripper_is_no_part_of_the_task(tmp_path):
    """env.hold keeps the tendon-driven gripper at 0.5: u, S and theta are the arm's two motors,
    the fingers are not tracked, and the task's rollout (native, float64) is an mj_step loop with
    ctrl = (PD, PD, 0.5) written here; the held force closes the fingers to their limit."""
    path = _write(tmp_path, GRIPPER)
    with pytest.raises(ValueError, match="actuator 'grasp' transmits through a tendon.*env.hold"):
        mjcf.spec(mjcf.Config(xml=path))
    cfg = mjcf.Config(
        xml=path, hold={"grasp": 0.5}, backend="native", noise_std=0.0, pd_gains=(8.0, 0.5)
    )
    assert cfg.hold == (("grasp", 0.5),) and hash(cfg)
    sp = mjcf.spec(cfg)
    assert sp.st.names == ("s", "e") and sp.S.shape == (4, 2) and sp.theta0.shape[1] == 2
    T = 100
    _, xs = _rollout_native(cfg, T)
    m, data = sp.mj_model, mujoco.MjData(sp.mj_model)
    q, v = sp.ref_q, sp.ref_v
    data.qpos[:2], data.qvel[:2] = q[0], v[0]
    for t in range(T):
        pd = -8.0 * (data.qpos[:2] - q[t]) - 0.5 * (data.qvel[:2] - v[t])
        data.ctrl[:] = [*pd, 0.5]
        mujoco.mj_step(m, data)
        np.testing.assert_allclose(xs[t][0], data.qpos, rtol=0, atol=1e-8, err_msg=f"step {t}")
    assert data.qpos[2] > 0.039 and data.qpos[3] > 0.039  # both fingers at their 0.04 limit


def test_bad_holds_name_the_field(tmp_path):
    path = _write(tmp_path, GRIPPER)
    with pytest.raises(ValueError, match=r"env.hold: no actuator named 'nope' .*'grasp'"):
        mjcf.spec(mjcf.Config(xml=path, hold={"nope": 0.0}))
    with pytest.raises(ValueError, match="env.hold: holds every actuator"):
        mjcf.spec(mjcf.Config(xml=path, hold={"grasp": 0.0, "ms": 0.0, "me": 0.0}))
    with pytest.raises(ValueError, match=r"env.hold.grasp: expected a control inside .*\[0, 1\]"):
        mjcf.spec(mjcf.Config(xml=path, hold={"grasp": 2.0}))
    with pytest.raises(ValueError, match="env.hold.grasp: expected a finite number"):
        mjcf.Config(xml=path, hold={"grasp": "open"})
    with pytest.raises(ValueError, match="env.joints: joint 'e' has no actuator the task drives"):
        mjcf.spec(mjcf.Config(xml=path, hold={"grasp": 0.0, "me": 0.0}, joints=("s", "e")))
    # pairs (as a config's JSON gives them back) are the same config as a table
    same = mjcf.Config(xml=path, hold=(("grasp", 0.5), ("me", 0)))
    assert same == mjcf.Config(xml=path, hold={"me": 0.0, "grasp": 0.5})


def _inverse(mj_model, qpos0, ref_q, ref_v, ref_a):
    """mj_inverse along a reference of every joint, here: (P, nv)."""
    data = mujoco.MjData(mj_model)
    out = []
    for t in range(ref_q.shape[0]):
        data.qpos[:], data.qvel[:], data.qacc[:] = ref_q[t], ref_v[t], ref_a[t]
        mujoco.mj_inverse(mj_model, data)
        out.append(data.qfrc_inverse.copy())
    return np.array(out)


def test_the_reference_is_checked_and_scaled_against_the_actuator_limits(tmp_path):
    path = _write(tmp_path, HEAVY)
    nominal = mjcf.spec(mjcf.Config(xml=path, feasible="off", gravity_compensation="off"))
    m = nominal.mj_model
    tau = _inverse(m, nominal.qpos0, nominal.ref_q, nominal.ref_v, nominal.ref_a)
    t, j = np.unravel_index(np.abs(tau).argmax(), tau.shape)
    assert abs(tau[t, j]) > 9.0  # more than gear 10 x ctrl 0.8 can give
    with pytest.raises(ValueError) as info:
        mjcf.spec(mjcf.Config(xml=path, feasible="check"))
    text = str(info.value)
    assert text.startswith("env.feasible: the generated reference of")
    name = ("sh", "el")[j]
    assert f"asks joint '{name}' for {tau[t, j]:.4g} N m at step {t}," in text
    sign = "-" if tau[t, j] < 0 else ""
    assert f"give at {'least' if sign else 'most'} {sign}8 N m" in text
    assert f"leaves {sign}6.4 N m to the reference" in text
    # 'scale': the largest amplitude whose inverse dynamics fit 0.8 x 8 N m (checked here)
    with pytest.warns(UserWarning, match=r"shrank the generated reference to 0\.\d+ of its"):
        sp = mjcf.spec(mjcf.Config(xml=path, gravity_compensation="off"))
    s = sp.ref.scale
    centre = nominal.ref.centre
    np.testing.assert_allclose(sp.ref_q - centre, s * (nominal.ref_q - centre), atol=1e-12)
    peak = np.abs(_inverse(m, sp.qpos0, sp.ref_q, sp.ref_v, sp.ref_a)).max()
    assert 6.4 * (1 - 1e-4) < peak <= 6.4
    # a centre pose that gravity alone makes infeasible: nothing to scale
    with pytest.raises(ValueError, match="env.feasible: not even the reference's centre pose"):
        mjcf.spec(mjcf.Config(xml=path, keyframe="up"))
    # a recorded table is checked, never rescaled
    table = tmp_path / "q.npy"
    np.save(table, nominal.ref_q)
    with pytest.raises(ValueError, match="reference table .* does not fit.*not rescaled"):
        mjcf.spec(mjcf.Config(xml=path, reference=str(table)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mjcf.spec(mjcf.Config(xml=path, reference=str(table), feasible="off"))


def test_servo_setpoints_and_force_limits_are_checked(tmp_path):
    # a position servo whose ctrlrange (its setpoint's range) is narrower than the motion
    narrow = SERVOS.replace('kp="60" kv="4"', 'kp="60" kv="4" ctrlrange="-0.1 0.1"')
    with pytest.raises(ValueError, match=r"servo 'pos' would need the setpoint .* \[-0.1, 0.1\]"):
        mjcf.spec(mjcf.Config(xml=_write(tmp_path, narrow), feasible="check"))
    with pytest.warns(UserWarning, match="shrank"):
        sp = mjcf.spec(mjcf.Config(xml=_write(tmp_path, narrow)))
    assert np.abs(sp.ref_q[:, 0]).max() <= 0.1 + 1e-12
    # a servo limited by its forcerange: gear x forcerange is all it gives
    weak = HEAVY.replace(
        '<motor name="msh" joint="sh" gear="10" ctrlrange="-0.8 0.8"/>',
        '<position name="msh" joint="sh" kp="300" kv="20" forcerange="-5 5"/>',
    )
    with pytest.raises(ValueError, match=r"joint 'sh' for .* give at (most 5|least -5) N m"):
        mjcf.spec(mjcf.Config(xml=_write(tmp_path, weak), feasible="check"))


def test_gravity_compensation_is_qfrc_bias_along_the_reference(tmp_path):
    strong = HEAVY.replace('ctrlrange="-0.8 0.8"', 'ctrlrange="-10 10"')
    path = _write(tmp_path, strong)
    on = mjcf.spec(mjcf.Config(xml=path, gravity_compensation="on", keyframe="up"))
    assert on.columns == ("bias:sh", "bias:el")
    m, data = on.mj_model, mujoco.MjData(on.mj_model)
    nj, rows = 2, slice(-2, None)
    for t in range(0, on.ref_q.shape[0], 37):
        data.qpos[:], data.qvel[:] = on.ref_q[t], on.ref_v[t]
        mujoco.mj_forward(m, data)
        ff = on.ref_f[t] @ on.theta0[rows].astype(np.float64)  # ctrl from the bias features
        np.testing.assert_allclose(ff * 10.0, data.qfrc_bias, rtol=1e-6, atol=1e-6)
    # it holds the heavy arm up (centred 1.2 rad from hanging): the start costs less with it,
    # and 'auto' keeps it
    off = mjcf.spec(mjcf.Config(xml=path, gravity_compensation="off", keyframe="up"))
    cfg = mjcf.Config(xml=path, keyframe="up")
    c_on = mjcf.pd_start_cost(on, cfg)
    c_off = mjcf.pd_start_cost(off, cfg)
    assert c_on < 0.5 * c_off
    auto = mjcf.spec(cfg)
    assert auto.columns == on.columns and auto.start_cost == c_on
    assert off.theta0.shape[0] == 3 * nj + 2
    # no gravity along a horizontal-plane model's joints: no feature, even when asked for
    assert mjcf.spec(mjcf.Config(xml=_write(tmp_path, GRIPPER), hold={"grasp": 0})).columns == ()


def test_sensors_run_on_the_native_backend(tmp_path):
    """The gripper's sensors (one of a type MJX has not implemented) do not reach the native
    callbacks: the task's native rollout equals an mj_step loop (the held test above), and the
    MJX model is put without them."""
    path = _write(tmp_path, GRIPPER)
    cfg = mjcf.Config(xml=path, hold={"grasp": 0.5}, backend="native")
    assert mjcf.load_native(cfg).nsensor == 3
    mjcf.build(cfg)  # the native step's probe ran the model
    plain = mjcf.load_mujoco(path, sensors=False)
    assert plain.nsensor == 0 and plain.nv == mjcf.load_native(cfg).nv


def _cli_error(capsys, argv) -> str:
    rc = cli.main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.startswith("pgsd: error: ") and "Traceback" not in err
    return err


def test_bad_input_is_a_pgsd_error_before_anything_compiles(tmp_path, monkeypatch, capsys):
    def no_mjx():
        raise AssertionError("MJX was reached")

    monkeypatch.setattr(_mjx, "mjx", no_mjx)
    cases = [
        (SERVOS.replace('kp="60" kv="4"', 'kp="0" kv="4"'), "", "actuator 'pos' is a servo"),
        (GRIPPER, "hold = { nope = 0.0 }", "env.hold: no actuator named 'nope'"),
        (GRIPPER, "hold = { grasp = 0, ms = 0, me = 0 }", "env.hold: holds every actuator"),
        (HEAVY, 'feasible = "check"', "env.feasible: the generated reference"),
    ]
    for i, (xml, extra, message) in enumerate(cases):
        _write(tmp_path, xml, f"m{i}.xml")
        config = tmp_path / f"c{i}.toml"
        config.write_text(
            f'task = "mjcf"\nmethods = ["pgsd"]\nsteps = 10\n[env]\nxml = "m{i}.xml"\n{extra}\n'
            "H = 5\n[method.pgsd]\nalpha = 0.01\n"
        )
        for command in (
            ["run", str(config), "--seeds", "1"],
            ["tune", str(config), "--method", "pgsd"],
        ):
            assert message in _cli_error(capsys, command)


@pytest.mark.slow
def test_the_exact_gradient_differentiates_through_servos_and_activations(tmp_path):
    """MJX forward mode through position, velocity, integrator and filtered servos (the state
    (qpos, qvel, act)) against float64 central differences of the window's cost replayed on
    MuJoCo C (the native backend: independent of MJX, and it compiles no physics); and native
    MuJoCo's finite differences give the same gradient on the same trace, by its Jacobians
    (per_step) and by the window's tangents carried forward (forward, the default there)."""
    from pgsd_jax.estimators.exact import exact_gradient

    path = _write(tmp_path, SERVOS)
    with jax.enable_x64(True):
        problem = mjcf.build(mjcf.Config(xml=path, H=3, pd_gains=(0.5, 0.05)))
        native = mjcf.build(mjcf.Config(xml=path, H=3, pd_gains=(0.5, 0.05), backend="native"))
        theta = problem.theta0 * 1.2
        x0 = native.task.init(native.params, None)
        assert len(x0) == 3 and x0[2].shape == (3,)
        zero = jnp.zeros(problem.task.m, theta.dtype)
        run = jax.jit(rollout, static_argnums=6)
        _, x = run(native, theta, x0, jnp.int32(0), zero, jax.random.PRNGKey(1), 23)
        trace, _ = run(native, theta, x, jnp.int32(23), zero, jax.random.PRNGKey(2), native.H)
        fd = central_difference_gradient(native, theta, trace)
        assert np.abs(fd).max() > 0
        grad = jax.jit(exact_gradient, static_argnums=3)
        g = np.asarray(grad(problem, theta, trace, "per_step"))
        np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8 * np.abs(fd).max())
        for mode in ("per_step", "forward"):
            g_native = np.asarray(grad(native, theta, trace, mode))
            assert np.linalg.norm(g_native - g) < 1e-4 * np.linalg.norm(g), mode


@pytest.mark.slow
def test_mjx_and_native_agree_on_servos_held_actuators_and_sensors(tmp_path):
    """The same task on both backends: the servo model (activations) and the held gripper
    whose sensors MJX does not implement (jointlimitfrc: put without its sensors)."""
    for xml, extra in ((SERVOS, {"pd_gains": (0.5, 0.05)}), (GRIPPER, {"hold": {"grasp": 0.5}})):
        path = _write(tmp_path, xml)
        with pytest.raises(NotImplementedError) if "jointlimitfrc" in xml else _nothing():
            _mjx.mjx().put_model(mjcf.load_mujoco(path))
        states = []
        for backend in ("mjx", "native"):
            problem = mjcf.build(mjcf.Config(xml=path, backend=backend, **extra))
            x0 = problem.task.init(problem.params, None)
            zero = jnp.zeros(problem.task.m)
            trace, _ = jax.jit(rollout, static_argnums=6)(
                problem, problem.theta0, x0, jnp.int32(0), zero, jax.random.PRNGKey(4), 200
            )
            states.append(np.asarray(trace.s))
        assert np.abs(states[0]).max() > 0.05  # it moved
        np.testing.assert_allclose(states[0], states[1], rtol=0, atol=2e-4)


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


@pytest.mark.slow
def test_a_failing_native_callback_is_a_pgsd_error_in_the_command(tmp_path, monkeypatch, capsys):
    """`pgsd run` on the native backend where mujoco.rollout fails inside the jitted learner:
    one `pgsd: error:` line naming the model and the failure, exit status 2, no traceback."""
    from pgsd_jax.interop import native

    _write(tmp_path, GRIPPER)
    config = tmp_path / "c.toml"
    config.write_text(
        'task = "mjcf"\nmethods = ["pgsd"]\nsteps = 10\n[env]\nxml = "model.xml"\n'
        'hold = { grasp = 0.5 }\nbackend = "native"\nH = 5\n[method.pgsd]\nalpha = 0.01\n'
    )
    mjcf.build(experiment_config(config).env)  # builds: the model runs natively

    def broken(*args, **kwargs):
        raise RuntimeError("simulated rollout failure")

    monkeypatch.setattr(native._Pool, "probe", lambda self, label: None)
    monkeypatch.setattr(native._Pool, "_run", broken)
    mjcf.task._native.cache_clear()
    err = _cli_error(capsys, ["run", str(config), "--seeds", "2", "--out", str(tmp_path / "o")])
    assert "native MuJoCo: mujoco.rollout on " in err and "model.xml failed inside" in err
    assert err.rstrip().endswith("RuntimeError: simulated rollout failure")


def experiment_config(path):
    from pgsd_jax.experiments import config

    return config.load(path)
