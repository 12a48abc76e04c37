<!--
  sb3-cem quadruped: the robot of McAteer & Mason (ICCRE 2026), Section "Robot Platform".
  Rigid rectangular torso 40 x 20 x 6 cm, 4 legs x (hip pitch, knee pitch) = 8 actuated DOF,
  position actuators capped at +/-5 N*m, targets in [-0.7, 0.7] rad, total mass 5.0 kg
  (torso 4.0 kg + 4 legs x (thigh 0.15 + shin 0.08 + foot 0.02) kg).
  At zero joint angles each leg stands in a crouch: the thigh leans 0.4 rad forward, the shin
  0.4 rad back, so the foot is under the hip and the knee is bent (a straight knee cannot push).
  The ground (plane or height field) is added by quadruped_env.terrain at load time.
-->
<mujoco model="sb3_cem_quadruped">
  <compiler angle="radian" autolimits="true"/>
  <!-- 200 Hz physics x frame_skip 4 = 50 Hz control; implicitfast integrates the actuator damping (kv). -->
  <option timestep="0.005" integrator="implicitfast"/>
  <size memory="2M"/>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <!-- Robot geoms collide with the ground (conaffinity 1) but not with each other. -->
    <geom contype="1" conaffinity="0" condim="3" friction="1.0 0.02 0.01" rgba="0.8 0.6 0.4 1"/>
    <joint type="hinge" axis="0 1 0" damping="0.05" armature="0.01" range="-1.2 1.2"/>
    <position kp="20" kv="0.5" ctrlrange="-0.7 0.7" forcerange="-5 5"/>
  </default>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.4 0.6 0.8" rgb2="0 0 0" width="512" height="512"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.3 0.4 0.5" width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0.1"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <body name="torso" pos="0 0 0.3">
      <camera name="track" mode="trackcom" pos="0.3 -1.4 0.5" xyaxes="1 0 0 0 0.34 1"/>
      <freejoint name="root"/>
      <geom name="torso" type="box" size="0.2 0.1 0.03" mass="4.0" rgba="0.3 0.5 0.8 1"/>

      <body name="fl_thigh" pos="0.16 0.13 0">
        <joint name="fl_hip"/>
        <geom name="fl_thigh" type="capsule" size="0.018" fromto="0 0 0 0.05841 0 -0.13816" mass="0.15"/>
        <body name="fl_shin" pos="0.05841 0 -0.13816">
          <joint name="fl_knee"/>
          <geom name="fl_shin" type="capsule" size="0.014" fromto="0 0 0 -0.05841 0 -0.13816" mass="0.08"/>
          <geom name="fl_foot" type="sphere" size="0.02" pos="-0.05841 0 -0.13816" mass="0.02" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
      <body name="fr_thigh" pos="0.16 -0.13 0">
        <joint name="fr_hip"/>
        <geom name="fr_thigh" type="capsule" size="0.018" fromto="0 0 0 0.05841 0 -0.13816" mass="0.15"/>
        <body name="fr_shin" pos="0.05841 0 -0.13816">
          <joint name="fr_knee"/>
          <geom name="fr_shin" type="capsule" size="0.014" fromto="0 0 0 -0.05841 0 -0.13816" mass="0.08"/>
          <geom name="fr_foot" type="sphere" size="0.02" pos="-0.05841 0 -0.13816" mass="0.02" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
      <body name="rl_thigh" pos="-0.16 0.13 0">
        <joint name="rl_hip"/>
        <geom name="rl_thigh" type="capsule" size="0.018" fromto="0 0 0 0.05841 0 -0.13816" mass="0.15"/>
        <body name="rl_shin" pos="0.05841 0 -0.13816">
          <joint name="rl_knee"/>
          <geom name="rl_shin" type="capsule" size="0.014" fromto="0 0 0 -0.05841 0 -0.13816" mass="0.08"/>
          <geom name="rl_foot" type="sphere" size="0.02" pos="-0.05841 0 -0.13816" mass="0.02" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
      <body name="rr_thigh" pos="-0.16 -0.13 0">
        <joint name="rr_hip"/>
        <geom name="rr_thigh" type="capsule" size="0.018" fromto="0 0 0 0.05841 0 -0.13816" mass="0.15"/>
        <body name="rr_shin" pos="0.05841 0 -0.13816">
          <joint name="rr_knee"/>
          <geom name="rr_shin" type="capsule" size="0.014" fromto="0 0 0 -0.05841 0 -0.13816" mass="0.08"/>
          <geom name="rr_foot" type="sphere" size="0.02" pos="-0.05841 0 -0.13816" mass="0.02" rgba="0.2 0.2 0.2 1"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="fl_hip" joint="fl_hip"/>
    <position name="fl_knee" joint="fl_knee"/>
    <position name="fr_hip" joint="fr_hip"/>
    <position name="fr_knee" joint="fr_knee"/>
    <position name="rl_hip" joint="rl_hip"/>
    <position name="rl_knee" joint="rl_knee"/>
    <position name="rr_hip" joint="rr_hip"/>
    <position name="rr_knee" joint="rr_knee"/>
  </actuator>
</mujoco>
