<!-- A sagittal-plane LittleDog-like quadruped (about 30 cm body, 2.6 kg) in front of one step.
     The front and the hind "leg" each stand for a left-right pair of legs moving together.
     Only the feet and the torso's two ends (spheres) collide, with the floor (plane) and the
     step (box): sphere-plane and sphere-box pairs only, filtered by contype/conaffinity.
     The step's height and position, the servos, the joint drag and the solver iterations are
     set by envs/quadruped from its Config at build time. The friction cone is pyramidal: with
     the elliptic cone MJX's forward-mode tangents are NaN from the first step (feet resting
     on the floor), so the exact gradient could not be taken. -->
<mujoco model="sagittal_quadruped">
  <compiler angle="radian"/>
  <option timestep="0.005" integrator="implicitfast" gravity="0 0 -9.81" cone="pyramidal"
          iterations="4" ls_iterations="8"/>
  <default>
    <joint type="hinge" axis="0 -1 0" damping="0.18" armature="0.005"/>
    <geom contype="0" conaffinity="0" friction="1.0 0.005 0.0001" solref="0.005 1"/>
    <position ctrllimited="false" kp="80" kv="1.5" forcelimited="true" forcerange="-3.6 3.6"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="3 1 0.1" contype="2" conaffinity="0"/>
    <geom name="step" type="box" pos="0.53 0 0.04" size="0.25 0.15 0.04" contype="2"
          conaffinity="0"/>
    <body name="torso" pos="0 0 0">
      <joint name="rootx" type="slide" axis="1 0 0" damping="0" armature="0"/>
      <joint name="rootz" type="slide" axis="0 0 1" damping="0" armature="0"/>
      <joint name="pitch" type="hinge" axis="0 -1 0" damping="0" armature="0"/>
      <geom name="torso" type="box" size="0.15 0.06 0.025" mass="2.0"/>
      <geom name="rear" type="sphere" pos="-0.15 0 0" size="0.02" mass="0.001"
            contype="1" conaffinity="2"/>
      <geom name="nose" type="sphere" pos="0.15 0 0" size="0.02" mass="0.001"
            contype="1" conaffinity="2"/>
      <body name="hind_thigh" pos="-0.12 0 0">
        <joint name="hind_hip" range="-3 3"/>
        <geom name="hind_thigh" type="capsule" fromto="0 0 0 0 0 -0.09" size="0.012" mass="0.2"/>
        <body name="hind_shin" pos="0 0 -0.09">
          <joint name="hind_knee" range="-3 3"/>
          <geom name="hind_shin" type="capsule" fromto="0 0 0 0 0 -0.09" size="0.008" mass="0.1"/>
          <geom name="hind_foot" type="sphere" pos="0 0 -0.09" size="0.012" mass="0.001"
                contype="1" conaffinity="2"/>
        </body>
      </body>
      <body name="front_thigh" pos="0.12 0 0">
        <joint name="front_hip" range="-3 3"/>
        <geom name="front_thigh" type="capsule" fromto="0 0 0 0 0 -0.09" size="0.012" mass="0.2"/>
        <body name="front_shin" pos="0 0 -0.09">
          <joint name="front_knee" range="-3 3"/>
          <geom name="front_shin" type="capsule" fromto="0 0 0 0 0 -0.09" size="0.008" mass="0.1"/>
          <geom name="front_foot" type="sphere" pos="0 0 -0.09" size="0.012" mass="0.001"
                contype="1" conaffinity="2"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="hind_hip" joint="hind_hip"/>
    <position name="hind_knee" joint="hind_knee"/>
    <position name="front_hip" joint="front_hip"/>
    <position name="front_knee" joint="front_knee"/>
  </actuator>
</mujoco>
