<!--
  The full car (7 degrees of freedom: heave, pitch, roll and four wheels) of tsfnn.

  Every joint is a child of the world or of the chassis at its centre of gravity (CG), and qpos = 0 is the static
  equilibrium under gravity (tsfnn.vehicles sets the spring rest lengths), as in models/quarter_car.xml:
    chassis  z (slide, +z up), theta (hinge about +y: pitch, nose down for theta > 0), phi (hinge about +x: roll,
             left side up for phi > 0), nested in that order at the CG; the chassis point at (x, y) from the CG
             moves z - x theta + y phi at small angles
    wheel_c  z_u_c (slide) under corner c, unsprung mass m_us_c
    road_c   z_r_c (slide): driven, its qpos and qvel written before every physics step; heavy and
             gravity-compensated so that it does not move inside an RK4 step except as written
  Joint order (so qpos = [chassis, wheels, roads] and the state is qpos[:n], qvel[:n]): chassis, wheels, roads.

  Per corner c at (x_c, y_c) two fixed tendons whose coefficients are the small-angle lever arms:
    suspension_c  L_a_c = z - x_c theta + y_c phi - z_u_c   stiffness K_a, damping C_a; the motor u_c acts on it
    tire_c        L_t_c = z_u_c - z_r_c                 stiffness K_t, damping C_t
  The lengths are exactly linear in the joint coordinates. tsfnn.vehicles writes the lever arms (the configured
  a, b, track_front, track_rear), the masses and inertias, stiffness, damping, rest lengths and force limits into
  the compiled model; the numbers here are placeholders of the right size (the default [vehicle] values).
-->
<mujoco model="full_car">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0005" integrator="RK4" gravity="0 0 -9.81"/>
  <default>
    <default class="full_car">
      <joint type="slide" axis="0 0 1" damping="0" armature="0" limited="false"/>
      <geom contype="0" conaffinity="0" group="2"/>
    </default>
  </default>
  <asset>
    <material name="road_mat" rgba="0.30 0.30 0.32 1"/>
    <material name="tire_mat" rgba="0.10 0.10 0.10 1"/>
    <material name="body_mat" rgba="0.75 0.15 0.12 1"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 -4 5" dir="0 0.6 -1"/>
    <body name="chassis" childclass="full_car" pos="0 0 0.75">
      <joint name="chassis_z"/>
      <joint name="chassis_pitch" type="hinge" axis="0 1 0"/>
      <joint name="chassis_roll" type="hinge" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="1460" diaginertia="460 2460 2460"/>
      <geom name="chassis_box" type="box" size="1.60 0.8 0.15" pos="-0.40 0 0.10" material="body_mat"/>
      <site name="chassis_cg" pos="0 0 0"/>
      <site name="mount_fl" pos="1.011 0.755 -0.05"/>
      <site name="mount_fr" pos="1.011 -0.755 -0.05"/>
      <site name="mount_rl" pos="-1.803 0.755 -0.05"/>
      <site name="mount_rr" pos="-1.803 -0.755 -0.05"/>
    </body>
    <body name="wheel_fl" childclass="full_car" pos="1.011 0.755 0.30">
      <joint name="wheel_fl_z"/>
      <inertial pos="0 0 0" mass="40" diaginertia="0.8 1.2 0.8"/>
      <geom name="tire_fl" type="cylinder" size="0.30 0.10" euler="1.5707963 0 0" material="tire_mat"/>
      <site name="hub_fl" pos="0 0 0"/>
    </body>
    <body name="wheel_fr" childclass="full_car" pos="1.011 -0.755 0.30">
      <joint name="wheel_fr_z"/>
      <inertial pos="0 0 0" mass="40" diaginertia="0.8 1.2 0.8"/>
      <geom name="tire_fr" type="cylinder" size="0.30 0.10" euler="1.5707963 0 0" material="tire_mat"/>
      <site name="hub_fr" pos="0 0 0"/>
    </body>
    <body name="wheel_rl" childclass="full_car" pos="-1.803 0.755 0.30">
      <joint name="wheel_rl_z"/>
      <inertial pos="0 0 0" mass="35.5" diaginertia="0.8 1.2 0.8"/>
      <geom name="tire_rl" type="cylinder" size="0.30 0.10" euler="1.5707963 0 0" material="tire_mat"/>
      <site name="hub_rl" pos="0 0 0"/>
    </body>
    <body name="wheel_rr" childclass="full_car" pos="-1.803 -0.755 0.30">
      <joint name="wheel_rr_z"/>
      <inertial pos="0 0 0" mass="35.5" diaginertia="0.8 1.2 0.8"/>
      <geom name="tire_rr" type="cylinder" size="0.30 0.10" euler="1.5707963 0 0" material="tire_mat"/>
      <site name="hub_rr" pos="0 0 0"/>
    </body>
    <body name="road_fl" childclass="full_car" pos="1.011 0.755 0" gravcomp="1">
      <joint name="road_fl_z"/>
      <inertial pos="0 0 0" mass="1e9" diaginertia="1e9 1e9 1e9"/>
      <geom name="road_strip_fl" type="box" size="0.40 0.15 0.02" pos="0 0 -0.02" material="road_mat"/>
    </body>
    <body name="road_fr" childclass="full_car" pos="1.011 -0.755 0" gravcomp="1">
      <joint name="road_fr_z"/>
      <inertial pos="0 0 0" mass="1e9" diaginertia="1e9 1e9 1e9"/>
      <geom name="road_strip_fr" type="box" size="0.40 0.15 0.02" pos="0 0 -0.02" material="road_mat"/>
    </body>
    <body name="road_rl" childclass="full_car" pos="-1.803 0.755 0" gravcomp="1">
      <joint name="road_rl_z"/>
      <inertial pos="0 0 0" mass="1e9" diaginertia="1e9 1e9 1e9"/>
      <geom name="road_strip_rl" type="box" size="0.40 0.15 0.02" pos="0 0 -0.02" material="road_mat"/>
    </body>
    <body name="road_rr" childclass="full_car" pos="-1.803 -0.755 0" gravcomp="1">
      <joint name="road_rr_z"/>
      <inertial pos="0 0 0" mass="1e9" diaginertia="1e9 1e9 1e9"/>
      <geom name="road_strip_rr" type="box" size="0.40 0.15 0.02" pos="0 0 -0.02" material="road_mat"/>
    </body>
  </worldbody>
  <tendon>
    <fixed name="suspension_fl" stiffness="19960" damping="1290" springlength="0.2">
      <joint joint="chassis_z" coef="1"/>
      <joint joint="chassis_pitch" coef="-1.011"/>
      <joint joint="chassis_roll" coef="0.755"/>
      <joint joint="wheel_fl_z" coef="-1"/>
    </fixed>
    <fixed name="suspension_fr" stiffness="19960" damping="1290" springlength="0.2">
      <joint joint="chassis_z" coef="1"/>
      <joint joint="chassis_pitch" coef="-1.011"/>
      <joint joint="chassis_roll" coef="-0.755"/>
      <joint joint="wheel_fr_z" coef="-1"/>
    </fixed>
    <fixed name="suspension_rl" stiffness="17500" damping="1690" springlength="0.2">
      <joint joint="chassis_z" coef="1"/>
      <joint joint="chassis_pitch" coef="1.803"/>
      <joint joint="chassis_roll" coef="0.755"/>
      <joint joint="wheel_rl_z" coef="-1"/>
    </fixed>
    <fixed name="suspension_rr" stiffness="17500" damping="1690" springlength="0.2">
      <joint joint="chassis_z" coef="1"/>
      <joint joint="chassis_pitch" coef="1.803"/>
      <joint joint="chassis_roll" coef="-0.755"/>
      <joint joint="wheel_rr_z" coef="-1"/>
    </fixed>
    <fixed name="tire_fl" stiffness="175500" damping="0" springlength="0.025">
      <joint joint="wheel_fl_z" coef="1"/>
      <joint joint="road_fl_z" coef="-1"/>
    </fixed>
    <fixed name="tire_fr" stiffness="175500" damping="0" springlength="0.025">
      <joint joint="wheel_fr_z" coef="1"/>
      <joint joint="road_fr_z" coef="-1"/>
    </fixed>
    <fixed name="tire_rl" stiffness="175500" damping="0" springlength="0.025">
      <joint joint="wheel_rl_z" coef="1"/>
      <joint joint="road_rl_z" coef="-1"/>
    </fixed>
    <fixed name="tire_rr" stiffness="175500" damping="0" springlength="0.025">
      <joint joint="wheel_rr_z" coef="1"/>
      <joint joint="road_rr_z" coef="-1"/>
    </fixed>
  </tendon>
  <actuator>
    <motor name="active_force_fl" tendon="suspension_fl" gear="1" ctrlrange="-3000 3000"/>
    <motor name="active_force_fr" tendon="suspension_fr" gear="1" ctrlrange="-3000 3000"/>
    <motor name="active_force_rl" tendon="suspension_rl" gear="1" ctrlrange="-3000 3000"/>
    <motor name="active_force_rr" tendon="suspension_rr" gear="1" ctrlrange="-3000 3000"/>
  </actuator>
  <sensor>
    <!-- the CG's acceleration (world frame; + g at rest, as an accelerometer) and the chassis' angular
         acceleration (world frame), evaluated at the start of each step -->
    <framelinacc name="chassis_linacc" objtype="site" objname="chassis_cg"/>
    <frameangacc name="chassis_angacc" objtype="site" objname="chassis_cg"/>
  </sensor>
</mujoco>
