<!-- A two-joint finger and a free spinner with touch and position sensors, in the style of
     dm_control's finger (written for this project, not a copy): torque motors on the finger's
     proximal and distal hinges, an unactuated spinner it may touch, and <sensor> elements
     (joint, frame and touch sensors) that nothing in the task reads. The task tracks the
     finger's joints; the spinner moves only as contacts push it. -->
<mujoco model="finger">
  <compiler angle="degree"/>
  <option timestep="0.01" iterations="20"/>
  <default>
    <joint type="hinge" axis="0 -1 0" damping="0.05" armature="0.001"/>
    <geom type="capsule" size="0.03" contype="1" conaffinity="1" friction="0.7"/>
    <motor ctrlrange="-1 1"/>
  </default>
  <worldbody>
    <geom name="ground" type="plane" size="0.6 0.2 0.1" contype="0" conaffinity="0"/>
    <body name="proximal" pos="-0.2 0 0.4">
      <joint name="proximal" range="-110 110" ref="-90"/>
      <geom name="proximal" fromto="0 0 0 0 0 -0.17" mass="0.1"/>
      <body name="distal" pos="0 0 -0.18">
        <joint name="distal" range="-110 110"/>
        <geom name="distal" fromto="0 0 0 0 0 -0.16" size="0.025" mass="0.05"/>
        <site name="touchtop" type="box" pos="0.01 0 -0.15" size="0.02 0.03 0.02"/>
        <site name="touchbottom" type="box" pos="-0.01 0 -0.15" size="0.02 0.03 0.02"/>
        <site name="fingertip" pos="0 0 -0.16"/>
      </body>
    </body>
    <body name="spinner" pos="0.2 0 0.4">
      <joint name="hinge" damping="0.5" frictionloss="0.1"/>
      <geom name="cap1" fromto="0 0 0 0 0 0.09" size="0.04" mass="0.05"/>
      <geom name="cap2" fromto="0 0 0 0 0 -0.09" size="0.04" mass="0.05"/>
      <site name="tip" pos="0 0 0.13"/>
    </body>
    <site name="target" pos="0.2 0 0.53" size="0.03"/>
  </worldbody>
  <actuator>
    <motor name="proximal" joint="proximal"/>
    <motor name="distal" joint="distal"/>
  </actuator>
  <sensor>
    <jointpos name="proximal" joint="proximal"/>
    <jointpos name="distal" joint="distal"/>
    <jointvel name="proximal_velocity" joint="proximal"/>
    <jointvel name="distal_velocity" joint="distal"/>
    <jointpos name="hinge" joint="hinge"/>
    <jointvel name="hinge_velocity" joint="hinge"/>
    <framepos name="tip" objtype="site" objname="tip"/>
    <framepos name="target" objtype="site" objname="target"/>
    <framepos name="spinner" objtype="xbody" objname="spinner"/>
    <touch name="touchtop" site="touchtop"/>
    <touch name="touchbottom" site="touchbottom"/>
    <framepos name="fingertip" objtype="site" objname="fingertip"/>
    <jointlimitfrc name="proximal_limit" joint="proximal"/>
  </sensor>
</mujoco>
