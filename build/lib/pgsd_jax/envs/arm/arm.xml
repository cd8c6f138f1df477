<mujoco model="two_link_arm">
  <option timestep="0.01" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <default>
    <joint type="hinge" axis="0 -1 0" damping="0.0"/>
    <geom type="capsule" size="0.025" contype="0" conaffinity="0"/>
    <motor gear="1" ctrllimited="false"/>
  </default>
  <worldbody>
    <body name="upper" pos="0 0 0">
      <joint name="shoulder"/>
      <geom name="upper" fromto="0 0 0 0 0 -0.5" mass="1.0"/>
      <body name="fore" pos="0 0 -0.5">
        <joint name="elbow"/>
        <geom name="fore" fromto="0 0 0 0 0 -0.5" mass="1.0"/>
        <site name="hand" pos="0 0 -0.5"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder" joint="shoulder"/>
    <motor name="elbow" joint="elbow"/>
  </actuator>
</mujoco>
