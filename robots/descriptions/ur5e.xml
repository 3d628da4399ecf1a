<!--
  UR5e stand-in: primitive geoms on the UR5e's published kinematics.

  Bodies follow UR's standard DH table (d1=0.1625, a2=-0.425, a3=-0.3922,
  d4=0.1333, d5=0.0997, d6=0.0996; alpha = pi/2, 0, 0, pi/2, -pi/2, 0), so the
  joint angles and the ee_site pose equal the controller's (base frame = DH
  frame 0; ee_site = the tool flange, DH frame 6). Each body sits at
  Frame_{i-1} * Tz(d_i); the next body is at Tx(a_i) Rx(alpha_i) Tz(d_{i+1}).
  Link masses and centres of mass are UR's published dynamics values (expressed
  in these body frames); link inertias are approximate. Armature is the rotor
  inertia reflected through the ~101:1 gearboxes (I_m * N^2).
  The position servos are idealised (no torque limit): about 100 rad/s
  bandwidth, critically damped, i.e. roughly 20 ms of lag on a ramp.
  Arm geoms collide with the floor but not with each other. The 2 ms physics
  step is the longest a simulated arm takes (SimRobot shortens it to divide its
  control period); the servos (~100 rad/s) make omega * dt ~ 0.2 there.
-->
<mujoco model="ur5e">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81"/>

  <default>
    <default class="arm">
      <geom type="capsule" contype="2" conaffinity="1" rgba="0.62 0.66 0.72 1" density="0"/>
      <default class="large">
        <joint damping="2" range="-6.283185307 6.283185307"/>
        <position ctrlrange="-6.283185307 6.283185307"/>
      </default>
      <default class="small">
        <joint damping="0.5" range="-6.283185307 6.283185307"/>
        <position kp="1300" kv="26" ctrlrange="-6.283185307 6.283185307"/>
      </default>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86" rgb2="0.72 0.74 0.77" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.05"/>
  </asset>

  <visual>
    <global offwidth="1280" offheight="720"/>
  </visual>

  <worldbody>
    <light name="key" pos="1 -1 2.5" dir="-0.4 0.4 -1" directional="true"/>
    <geom name="floor" type="plane" size="2 2 0.05" material="grid" contype="1" conaffinity="1"/>
    <geom name="pedestal" type="cylinder" fromto="0 0 0 0 0 0.09" size="0.075" rgba="0.3 0.32 0.35 1" contype="0" conaffinity="0"/>

    <body name="shoulder_link" pos="0 0 0.1625" childclass="arm">
      <joint name="shoulder_pan_joint" class="large" armature="0.67"/>
      <inertial pos="0 -0.00193 -0.02561" mass="3.761" diaginertia="0.0067 0.0067 0.0064"/>
      <geom fromto="0 0 -0.07 0 0 0.05" size="0.06"/>

      <body name="upper_arm_link" pos="0 0 0" quat="0.7071067811865476 0.7071067811865476 0 0">
        <joint name="shoulder_lift_joint" class="large" armature="0.47"/>
        <inertial pos="-0.2125 0 0.11336" mass="8.058" diaginertia="0.0149 0.3564 0.3553"/>
        <geom fromto="0 0 -0.06 0 0 0.14" size="0.06"/>
        <geom fromto="0 0 0.12 -0.425 0 0.12" size="0.05"/>

        <body name="forearm_link" pos="-0.425 0 0">
          <joint name="elbow_joint" class="large" armature="0.81" range="-3.141592654 3.141592654"/>
          <inertial pos="-0.2422 0 0.0265" mass="2.846" diaginertia="0.0025 0.0551 0.0546"/>
          <geom fromto="0 0 0 0 0 0.12" size="0.05"/>
          <geom fromto="0 0 0.02 -0.3922 0 0.02" size="0.038"/>

          <body name="wrist_1_link" pos="-0.3922 0 0.1333">
            <joint name="wrist_1_joint" class="small" armature="0.125"/>
            <inertial pos="0 -0.01634 -0.0018" mass="1.37" diaginertia="0.0012 0.0009 0.0012"/>
            <geom fromto="0 0 -0.11 0 0 0.04" size="0.04"/>

            <body name="wrist_2_link" pos="0 -0.0997 0" quat="0.7071067811865476 0.7071067811865476 0 0">
              <joint name="wrist_2_joint" class="small" armature="0.121"/>
              <inertial pos="0 0.01634 -0.0018" mass="1.3" diaginertia="0.0012 0.0009 0.0012"/>
              <geom fromto="0 0 -0.04 0 0 0.04" size="0.04"/>
              <geom fromto="0 0 0 0 0.06 0" size="0.038"/>

              <body name="wrist_3_link" pos="0 0.0996 0" quat="0.7071067811865476 -0.7071067811865476 0 0">
                <joint name="wrist_3_joint" class="small" armature="0.122"/>
                <inertial pos="0 0 -0.001159" mass="0.365" diaginertia="0.0002 0.0002 0.0003"/>
                <geom type="cylinder" fromto="0 0 -0.03 0 0 0" size="0.038" rgba="0.25 0.27 0.3 1"/>
                <site name="ee_site" pos="0 0 0" size="0.01" rgba="1 0.3 0.1 1"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="shoulder_pan" joint="shoulder_pan_joint" class="large" kp="17000" kv="340"/>
    <position name="shoulder_lift" joint="shoulder_lift_joint" class="large" kp="30000" kv="600"/>
    <position name="elbow" joint="elbow_joint" class="large" kp="17000" kv="340" ctrlrange="-3.141592654 3.141592654"/>
    <position name="wrist_1" joint="wrist_1_joint" class="small"/>
    <position name="wrist_2" joint="wrist_2_joint" class="small"/>
    <position name="wrist_3" joint="wrist_3_joint" class="small"/>
  </actuator>
</mujoco>
