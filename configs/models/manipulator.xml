<!-- A planar manipulator in the vertical plane with a two-finger gripper driven through a
     tendon, in the style of dm_control's manipulator (written for this project, not a copy):
     torque motors on the root, shoulder, elbow and wrist, one tendon actuator closing both
     fingers. The task tracks the arm's joints and holds the gripper (env.hold). -->
<mujoco model="planar_manipulator">
  <compiler angle="degree"/>
  <option timestep="0.005" integrator="Euler"/>
  <default>
    <joint type="hinge" axis="0 -1 0" damping="0.2" armature="0.01"/>
    <geom type="capsule" size="0.02" contype="0" conaffinity="0"/>
    <motor ctrlrange="-1 1"/>
  </default>
  <worldbody>
    <body name="upper_arm" pos="0 0 0.4">
      <joint name="arm_root" range="-160 160"/>
      <geom fromto="0 0 0 0 0 0.12" size="0.03" mass="0.5"/>
      <body name="middle_arm" pos="0 0 0.12">
        <joint name="arm_shoulder" range="-160 160"/>
        <geom fromto="0 0 0 0 0 0.12" mass="0.3"/>
        <body name="lower_arm" pos="0 0 0.12">
          <joint name="arm_elbow" range="-160 160"/>
          <geom fromto="0 0 0 0 0 0.1" mass="0.2"/>
          <body name="hand" pos="0 0 0.1">
            <joint name="arm_wrist" range="-140 140"/>
            <geom name="palm" type="box" size="0.03 0.01 0.01" pos="0 0 0.01" mass="0.1"/>
            <body name="thumb" pos="0.02 0 0.02">
              <joint name="thumb" range="-10 60" axis="0 1 0" damping="0.05"/>
              <geom fromto="0 0 0 0 0 0.05" size="0.008" mass="0.02"/>
            </body>
            <body name="finger" pos="-0.02 0 0.02">
              <joint name="finger" range="-10 60" axis="0 -1 0" damping="0.05"/>
              <geom fromto="0 0 0 0 0 0.05" size="0.008" mass="0.02"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="grasp">
      <joint joint="thumb" coef="0.5"/>
      <joint joint="finger" coef="0.5"/>
    </fixed>
  </tendon>
  <actuator>
    <motor name="root" joint="arm_root" gear="12"/>
    <motor name="shoulder" joint="arm_shoulder" gear="8"/>
    <motor name="elbow" joint="arm_elbow" gear="4"/>
    <motor name="wrist" joint="arm_wrist" gear="2"/>
    <motor name="grasp" tendon="grasp" gear="0.5" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
