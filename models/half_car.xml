<!--
  The half car (4 degrees of freedom: heave, pitch and two wheels) of tsfnn.

  Every joint is a child of the world or of the chassis at its centre of gravity (CG), and qpos = 0 is the static
  equilibrium under gravity (tsfnn.vehicles sets the spring rest lengths), as in models/quarter_car.xml:
    chassis  z (slide, +z up), theta (hinge about +y: pitch, nose down for theta > 0)
             at the CG; the chassis point at x from the CG moves z - x theta at small angles
    wheel_c  z_u_c (slide) under corner c, unsprung mass m_us_c
    road_c   z_r_c (slide): driven, its qpos and qvel written before every physics step; heavy and
             gravity-compensated so that it does not move inside an RK4 step except as written
  Joint order (so qpos = [chassis, wheels, roads] and the state is qpos[:n], qvel[:n]): chassis, wheels, roads.

  Per corner c at (x_c, y_c) two fixed tendons whose coefficients are the small-angle lever arms:
    suspension_c  L_a_c = z - x_c theta - z_u_c   stiffness K_a, damping C_a; the motor u_c acts on it
    tire_c        L_t_c = z_u_c - z_r_c                 stiffness K_t, damping C_t
  The lengths are exactly linear in the joint coordinates. tsfnn.vehicles writes the lever arms (the configured
  a, b), the masses and inertias, stiffness, damping, rest lengths and force limits into
  the compiled model; the numbers here are placeholders of the right size (the default [vehicle] values).
-->
<mujoco model="half_car">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0005" integrator="RK4" gravity="0 0 -9.81"/>
  <default>
    <default class="half_car">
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
    <body name="chassis" childclass="half_car" pos="0 0 0.75">
      <joint name="chassis_z"/>
      <joint name="chassis_pitch" type="hinge" axis="0 1 0"/>
      <inertial pos="0 0 0" mass="1460" diaginertia="460 2460 2460"/>
      <geom name="chassis_box" type="box" size="1.60 0.12 0.15" pos="-0.40 0 0.10" material="body_mat"/>
      <site name="chassis_cg" pos="0 0 0"/>
      <site name="mount_f" pos="1.011 0.0 -0.05"/>
      <site name="mount_r" pos="-1.803 0.0 -0.05"/>
    </body>
    <body name="wheel_f" childclass="half_car" pos="1.011 0.0 0.30">
      <joint name="wheel_f_z"/>
      <inertial pos="0 0 0" mass="40" diaginertia="0.8 1.2 0.8"/>
      <geom name="tire_f" type="cylinder" size="0.30 0.10" euler="1.5707963 0 0" material="tire_mat"/>
      <site name="hub_f" pos="0 0 0"/>
    </body>
    <body name="wheel_r" childclass="half_car" pos="-1.803 0.0 0.30">
      <joint name="wheel_r_z"/>
      <inertial pos="0 0 0" mass="35.5" diaginertia="0.8 1.2 0.8"/>
      <geom name="tire_r" type="cylinder" size="0.30 0.10" euler="1.5707963 0 0" material="tire_mat"/>
      <site name="hub_r" pos="0 0 0"/>
    </body>
    <body name="road_f" childclass="half_car" pos="1.011 0.0 0" gravcomp="1">
      <joint name="road_f_z"/>
      <inertial pos="0 0 0" mass="1e9" diaginertia="1e9 1e9 1e9"/>
      <geom name="road_strip_f" type="box" size="0.40 0.15 0.02" pos="0 0 -0.02" material="road_mat"/>
    </body>
    <body name="road_r" childclass="half_car" pos="-1.803 0.0 0" gravcomp="1">
      <joint name="road_r_z"/>
      <inertial pos="0 0 0" mass="1e9" diaginertia="1e9 1e9 1e9"/>
      <geom name="road_strip_r" type="box" size="0.40 0.15 0.02" pos="0 0 -0.02" material="road_mat"/>
    </body>
  </worldbody>
  <tendon>
    <fixed name="suspension_f" stiffness="19960" damping="1290" springlength="0.2">
      <joint joint="chassis_z" coef="1"/>
      <joint joint="chassis_pitch" coef="-1.011"/>
      <joint joint="wheel_f_z" coef="-1"/>
    </fixed>
    <fixed name="suspension_r" stiffness="17500" damping="1690" springlength="0.2">
      <joint joint="chassis_z" coef="1"/>
      <joint joint="chassis_pitch" coef="1.803"/>
      <joint joint="wheel_r_z" coef="-1"/>
    </fixed>
    <fixed name="tire_f" stiffness="175500" damping="0" springlength="0.025">
      <joint joint="wheel_f_z" coef="1"/>
      <joint joint="road_f_z" coef="-1"/>
    </fixed>
    <fixed name="tire_r" stiffness="175500" damping="0" springlength="0.025">
      <joint joint="wheel_r_z" coef="1"/>
      <joint joint="road_r_z" coef="-1"/>
    </fixed>
  </tendon>
  <actuator>
    <motor name="active_force_f" tendon="suspension_f" gear="1" ctrlrange="-3000 3000"/>
    <motor name="active_force_r" tendon="suspension_r" gear="1" ctrlrange="-3000 3000"/>
  </actuator>
  <sensor>
    <!-- the CG's acceleration (world frame; + g at rest, as an accelerometer) and the chassis' angular
         acceleration (world frame), evaluated at the start of each step -->
    <framelinacc name="chassis_linacc" objtype="site" objname="chassis_cg"/>
    <frameangacc name="chassis_angacc" objtype="site" objname="chassis_cg"/>
  </sensor>
</mujoco>
