<!-- A four-joint desktop arm driven by position servos (the way such arms are commanded: the
     control of each actuator is its joint's setpoint), written for the generic MJCF task's
     servo support (envs/mjcf; docs/tasks/mjcf.md). Not a model of a particular product: link
     lengths and masses of a small aluminium arm, servo stiffness kp (N m/rad), damping kv
     (N m s/rad) and torque limits (forcerange, N m) of hobby-grade smart servos. -->
<mujoco model="servo_arm">
  <compiler angle="degree"/>
  <option timestep="0.002" integrator="Euler"/>
  <default>
    <joint type="hinge" axis="0 1 0" damping="0.05" armature="0.002"/>
    <geom type="capsule" size="0.02" contype="0" conaffinity="0"/>
    <position kp="20" kv="0.8" forcerange="-6 6"/>
  </default>
  <worldbody>
    <geom name="base" type="cylinder" size="0.05 0.03" pos="0 0 0.03" mass="1"/>
    <body name="turret" pos="0 0 0.06">
      <joint name="base_yaw" axis="0 0 1" range="-170 170"/>
      <geom fromto="0 0 0 0 0 0.06" mass="0.3"/>
      <body name="upper" pos="0 0 0.06">
        <joint name="shoulder" range="-100 100"/>
        <geom fromto="0 0 0 0.25 0 0" mass="0.6"/>
        <body name="fore" pos="0.25 0 0">
          <joint name="elbow" range="-130 130"/>
          <geom fromto="0 0 0 0.2 0 0" mass="0.4"/>
          <body name="hand" pos="0.2 0 0">
            <joint name="wrist" range="-100 100"/>
            <geom fromto="0 0 0 0.1 0 0" size="0.015" mass="0.2"/>
            <site name="tool" pos="0.1 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <!-- ctrlrange (the setpoints' range) is in radians whatever the compiler's angle unit -->
    <position name="base_yaw" joint="base_yaw" ctrlrange="-2.967 2.967"/>
    <position name="shoulder" joint="shoulder" kp="30" kv="1.2" forcerange="-10 10"
              ctrlrange="-1.745 1.745"/>
    <position name="elbow" joint="elbow" ctrlrange="-2.269 2.269"/>
    <position name="wrist" joint="wrist" kp="8" kv="0.2" forcerange="-3 3"
              ctrlrange="-1.745 1.745"/>
  </actuator>
</mujoco>
