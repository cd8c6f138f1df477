<!-- An RC car close to a Tamiya TRF415: 0.40 x 0.20 m chassis, wheelbase 0.26 m, about 1.5 kg.
     Wheels are spheres (MJX has sphere-plane contact; cylinder-box it lacks). Only wheel-floor
     pairs collide (contype 1 / conaffinity 1); the chassis collides with nothing. Elliptic cone:
     MJX and native MuJoCo then agree to rounding. The rear wheels are driven through an open
     differential (a fixed tendon) by a DC-motor-like actuator, torque = Tmax (u - w / w_max);
     both front wheels steer by a position servo. -->
<mujoco model="rc_car">
  <option timestep="0.01" integrator="Euler" cone="elliptic" solver="Newton"
          iterations="6" ls_iterations="10" gravity="0 0 -9.81"/>
  <default>
    <geom contype="0" conaffinity="0" friction="1.0 0.005 0.0001"/>
    <default class="wheel">
      <geom type="sphere" size="0.045" mass="0.06" contype="1" conaffinity="0" condim="3"
            solref="0.05 1"/>
    </default>
    <default class="spin">
      <joint type="hinge" axis="0 1 0" damping="0.0002"/>
    </default>
    <default class="steer">
      <joint type="hinge" axis="0 0 1" damping="0.04" armature="0.001"/>
    </default>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1" contype="0" conaffinity="1" condim="3"/>
    <body name="chassis" pos="0 0 0.045">
      <freejoint name="chassis"/>
      <geom name="chassis" type="box" size="0.2 0.1 0.02" pos="0 0 0.025" mass="1.26"/>
      <body name="front_left" pos="0.13 0.085 0">
        <joint name="steer_fl" class="steer"/>
        <joint name="spin_fl" class="spin"/>
        <geom name="wheel_fl" class="wheel"/>
      </body>
      <body name="front_right" pos="0.13 -0.085 0">
        <joint name="steer_fr" class="steer"/>
        <joint name="spin_fr" class="spin"/>
        <geom name="wheel_fr" class="wheel"/>
      </body>
      <body name="rear_left" pos="-0.13 0.085 0">
        <joint name="spin_rl" class="spin"/>
        <geom name="wheel_rl" class="wheel"/>
      </body>
      <body name="rear_right" pos="-0.13 -0.085 0">
        <joint name="spin_rr" class="spin"/>
        <geom name="wheel_rr" class="wheel"/>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="rear_axle">
      <joint joint="spin_rl" coef="0.5"/>
      <joint joint="spin_rr" coef="0.5"/>
    </fixed>
  </tendon>
  <actuator>
    <!-- throttle u in [-1, 1]: force on the axle tendon 0.34 (u - w / 89) N m; top speed
         89 rad/s x 0.045 m = 4 m/s -->
    <general name="throttle" tendon="rear_axle" ctrllimited="true" ctrlrange="-1 1"
             gainprm="0.34" biastype="affine" biasprm="0 0 -0.00382"/>
    <position name="steer_fl" joint="steer_fl" kp="0.3" ctrllimited="true" ctrlrange="-0.5 0.5"/>
    <position name="steer_fr" joint="steer_fr" kp="0.3" ctrllimited="true" ctrlrange="-0.5 0.5"/>
  </actuator>
</mujoco>
