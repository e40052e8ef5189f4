<!--
  Docking scene of the Q-RAN paper (Section IV-A): a PeopleBot-sized base with a pan-tilt camera
  in front of a table with a red edge stripe and a green can. Frames follow docs/conventions.md
  (x forward towards the table, y left, z up; the can at the world origin).

  Cheap for MJX on purpose: planar base joints instead of wheels, no contacts, no constraint
  rows at all (the head's joint ranges are enforced by clamping the servo targets, which is how
  the paper "sets" them in software). Every number is derived in docs/simulation-mjx.md.
  Angles in radians (compiler angle="radian"), except camera fovy (always degrees in MJCF).
-->
<mujoco model="qran_docking">
  <compiler angle="radian" autolimits="true"/>

  <!-- 10 substeps per 0.1 s control period; semi-implicit Euler integrates the head joints'
       damping implicitly, and the velocity servos' explicit damping is stable at dt/tau <= 0.5.
       jacobian="sparse" makes MJX factor the 5 x 5 mass matrix by its own LDL over the joint
       tree (a few fused element-wise ops) instead of batched cuSolver Cholesky and triangular
       solves, two of each per substep on a GPU (an MJX step is 1.45x faster on a CPU, as fast
       on a GPU: docs/benchmarks.md); MuJoCo C factors it the same way whatever this says, and
       the scene has no constraint rows for the option to change. -->
  <option timestep="0.01" integrator="Euler" jacobian="sparse">
    <flag contact="disable" constraint="disable"/>
  </option>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <geom contype="0" conaffinity="0"/>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.55 0.55 0.55" rgb2="0.45 0.45 0.45"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="wood" rgba="0.72 0.58 0.42 1"/>
    <material name="robot" rgba="0.15 0.15 0.17 1"/>
    <material name="red" rgba="0.85 0.05 0.05 1"/>
    <material name="green" rgba="0.05 0.7 0.1 1"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="6 6 0.1" material="floor"/>

    <!-- Table: top surface at z = 0.72 m, edge along y at x = -0.06 (can_to_edge), 1.2 m wide. -->
    <geom name="table_top" type="box" pos="0.34 0 0.705" size="0.4 0.6 0.015" material="wood"/>
    <geom name="leg_fl" type="box" pos="-0.02 0.56 0.345" size="0.02 0.02 0.345" material="wood"/>
    <geom name="leg_fr" type="box" pos="-0.02 -0.56 0.345" size="0.02 0.02 0.345" material="wood"/>
    <geom name="leg_bl" type="box" pos="0.70 0.56 0.345" size="0.02 0.02 0.345" material="wood"/>
    <geom name="leg_br" type="box" pos="0.70 -0.56 0.345" size="0.02 0.02 0.345" material="wood"/>
    <!-- Red stripe on the top surface, its outer edge on the table edge x = -0.06. -->
    <geom name="edge_stripe" type="box" pos="-0.05 0 0.7205" size="0.01 0.6 0.0005" material="red"/>
    <!-- Green can: radius 0.033 m, height 0.122 m, centre z = 0.781 m (standing on the top). -->
    <geom name="can" type="cylinder" pos="0 0 0.781" size="0.033 0.061" material="green"/>

    <!-- Robot. The body frame is the drive axle's midpoint on the floor (the reference point). -->
    <body name="base" pos="0 0 0">
      <joint name="base_x" type="slide" axis="1 0 0"/>
      <joint name="base_y" type="slide" axis="0 1 0"/>
      <joint name="base_yaw" type="hinge" axis="0 0 1"/>
      <!-- 18.64 kg + 0.36 kg head = 19 kg (PeopleBot's published weight); inertia of a uniform
           0.47 x 0.38 x 1.1 m box centred over the axle (Izz = m (a^2 + b^2) / 12). -->
      <inertial pos="0 0 0.55" mass="18.64" diaginertia="2.1038 2.2226 0.5674"/>
      <site name="drive" pos="0 0 0" size="0.02"/>
      <geom name="chassis" type="box" pos="0 0 0.14" size="0.235 0.19 0.115" material="robot"/>
      <geom name="column" type="box" pos="-0.05 0 0.65" size="0.06 0.12 0.40" material="robot"/>
      <geom name="deck" type="box" pos="0 0 1.075" size="0.235 0.19 0.025" material="robot"/>

      <!-- Pan-tilt head (VC-C4): pan about the robot's z, tilt about the panned y axis; both axes
           pass through the optical centre at cam_x = 0.30 - (1.15 - 0.781) / tan(80 deg)
           = 0.234935 m ahead of the axle and cam_z = 1.15 m above the floor. -->
      <body name="pan_link" pos="0.234935 0 1.15">
        <joint name="pan" type="hinge" axis="0 0 1" range="-1.5707963 1.5707963"
               damping="0.025" armature="0.0002"/>
        <inertial pos="0 0 -0.035" mass="0.16" diaginertia="0.00012 0.00012 0.00012"/>
        <geom name="pan_housing" type="cylinder" pos="0 0 -0.035" size="0.045 0.012"
              material="robot"/>
        <body name="tilt_link">
          <!-- Positive tilt turns the forward axis down (right-hand rotation about +y). -->
          <joint name="tilt" type="hinge" axis="0 1 0" range="0.34906585 1.3962634"
                 damping="0.025" armature="0.0002"/>
          <inertial pos="0 0 0" mass="0.2" diaginertia="0.00018 0.00025 0.00027"/>
          <geom name="camera_body" type="box" size="0.05 0.04 0.035" material="robot"/>
          <!-- At tilt 0 the optical axis (-z) is the link's +x, image-up (+y) its +z, image-right
               (+x) its -y. Horizontal FOV 47.5 deg at 320x240:
               fovy = 2 atan(tan(23.75 deg) * 3/4). -->
          <camera name="head" pos="0 0 0" xyaxes="0 -1 0 0 0 1" fovy="36.5266"
                  resolution="320 240"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- Drive: velocity servos in the base frame (site transmission), so force limits and the
         non-holonomic lateral servo do not depend on the heading. tau = m / kv. -->
    <velocity name="drive_fwd" site="drive" gear="1 0 0 0 0 0" kv="95"
              ctrlrange="-2.2 2.2" forcerange="-5.7 5.7"/>
    <velocity name="drive_lat" site="drive" gear="0 1 0 0 0 0" kv="950"
              forcerange="-93 93"/>
    <velocity name="drive_rot" joint="base_yaw" kv="2.94"
              ctrlrange="-8.7266463 8.7266463" forcerange="-1.07 1.07"/>
    <!-- Head: position servos; ctrlrange = the paper's software ranges (Section IV-A). The torque
         limit over the joint damping sets the slew rate (90 deg/s pan, 70 deg/s tilt). -->
    <position name="pan_servo" joint="pan" kp="0.25" ctrlrange="-1.5707963 1.5707963"
              forcerange="-0.0393 0.0393"/>
    <position name="tilt_servo" joint="tilt" kp="0.25" ctrlrange="0.34906585 1.3962634"
              forcerange="-0.0305 0.0305"/>
  </actuator>
</mujoco>
