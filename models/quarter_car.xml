<!--
  Quarter car of Chen, Wang, Su and Chien, "Robust T-S fuzzy-neural control of uncertain active suspension
  systems", eq. (1) and Table 1.

  Three bodies on vertical slide joints, each a child of the world so that every joint coordinate is an absolute
  vertical displacement from static equilibrium (qpos = 0), as the states of eq. (4):
    road     z_r   driven: its qpos and qvel are written before every physics step (the tire damper sees dz_r)
    wheel    z_u   unsprung mass m_us
    chassis  z_s   sprung mass m_s
  Two fixed tendons carry the springs and dampers; their lengths are exactly linear in the joint coordinates:
    suspension  L_a = z_s - z_u   stiffness K_a, damping C_a
    tire        L_t = z_u - z_r   stiffness K_t, damping C_t
  The motor on the suspension tendon pushes the chassis up and the wheel down with the force u of eq. (1).

  Non-ideal plant (docs/fidelity.md), each off here and switched on by tsfnn.plant through mujoco.MjSpec
  before compiling: a first-order actuator lag (the motor becomes a `general` actuator with dyntype="filter"), an
  actuator dead time (MuJoCo's actuator `delay` history buffer), a unilateral contact tire (the collision geoms of
  class "collision" get contype/conaffinity 1 and the tire tendon loses its spring and damper) and bump stops
  (a range on the suspension tendon, and a `tendonlimitfrc` sensor "bump_stop_force", which MuJoCo allows only on a
  limited tendon). The force sensors read those forces at the start of each step, as the accelerometer does.

  The numbers here are placeholders of the right size: tsfnn.plant writes the configured masses, stiffness,
  damping, rest lengths (so that qpos = 0 is the static equilibrium under gravity) and force limit into the
  compiled model. The configuration is the single source of truth.
-->
<mujoco model="quarter_car">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.0005" integrator="RK4" gravity="0 0 -9.81"/>

  <default>
    <default class="quarter_car">
      <joint type="slide" axis="0 0 1" damping="0" armature="0" limited="false"/>
      <geom contype="0" conaffinity="0" group="1"/>
      <default class="visual">
        <geom group="2"/>
      </default>
      <!-- The contact tire: frictionless normal contact only, the wheel's solref/solimp win (priority).
           Disabled (contype = conaffinity = 0) unless [tire] model = "contact". -->
      <default class="collision">
        <geom group="3" condim="1" friction="0 0 0" priority="1" solimp="0.0001 0.0001 0.001 0.5 2"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="road_mat" rgba="0.30 0.30 0.32 1"/>
    <material name="tire_mat" rgba="0.10 0.10 0.10 1"/>
    <material name="body_mat" rgba="0.75 0.15 0.12 1"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 -2 3" dir="0 0.5 -1"/>
    <!-- The road is a body so that its velocity enters the tire damper; very heavy and gravity-compensated so
         that it does not move inside an RK4 step except as written. -->
    <body name="road" childclass="quarter_car" gravcomp="1">
      <joint name="road_z"/>
      <inertial pos="0 0 0" mass="1e9" diaginertia="1e9 1e9 1e9"/>
      <geom name="road_strip" class="visual" type="box" size="2.0 0.25 0.02" pos="0 0 -0.02" material="road_mat"/>
      <geom name="road_surface" class="collision" type="box" size="2.0 0.25 0.02" pos="0 0 -0.02" priority="0"/>
      <site name="road_contact" pos="0 0 0"/>
    </body>
    <body name="wheel" childclass="quarter_car" pos="0 0 0.30">
      <joint name="wheel_z"/>
      <inertial pos="0 0 0" mass="40" diaginertia="0.8 1.2 0.8"/>
      <geom name="wheel_tire" class="visual" type="cylinder" size="0.30 0.10" euler="1.5707963 0 0" material="tire_mat"/>
      <geom name="wheel_contact" class="collision" type="sphere" size="0.30"/>
      <site name="wheel_hub" pos="0 0 0"/>
      <site name="tire_patch" type="sphere" size="0.12" pos="0 0 -0.30"/>
    </body>
    <body name="chassis" childclass="quarter_car" pos="0 0 0.75">
      <joint name="chassis_z"/>
      <inertial pos="0 0 0" mass="400" diaginertia="40 60 40"/>
      <geom name="chassis_box" class="visual" type="box" size="0.60 0.40 0.12" material="body_mat"/>
      <site name="chassis_mount" pos="0 0 -0.12"/>
      <site name="chassis_imu" pos="0 0 0"/>
    </body>
  </worldbody>

  <tendon>
    <fixed name="suspension" stiffness="19960" damping="1050" springlength="0.1966">
      <joint joint="chassis_z" coef="1"/>
      <joint joint="wheel_z" coef="-1"/>
    </fixed>
    <fixed name="tire" stiffness="175500" damping="1500" springlength="0.0246">
      <joint joint="wheel_z" coef="1"/>
      <joint joint="road_z" coef="-1"/>
    </fixed>
  </tendon>

  <actuator>
    <motor name="active_force" tendon="suspension" gear="1" ctrlrange="-3000 3000"/>
  </actuator>

  <sensor>
    <jointpos name="chassis_pos" joint="chassis_z"/>
    <jointvel name="chassis_vel" joint="chassis_z"/>
    <jointpos name="wheel_pos" joint="wheel_z"/>
    <jointvel name="wheel_vel" joint="wheel_z"/>
    <accelerometer name="chassis_acc" site="chassis_imu"/>
    <actuatorfrc name="active_force_applied" actuator="active_force"/>
    <touch name="tire_load" site="tire_patch"/>
  </sensor>

  <keyframe>
    <!-- The paper's initial state: z_s = dz_s = z_u = dz_u = 0.02 (m, m/s); the road at rest. -->
    <key name="paper_initial" qpos="0 0.02 0.02" qvel="0 0.02 0.02"/>
  </keyframe>
</mujoco>
