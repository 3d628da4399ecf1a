<!--
  SO-101 stand-in: primitive geoms on the SO-101's published kinematics.

  Body positions, orientations, joint axes and ranges are TheRobotStudio
  SO-ARM100 "so101_new_calib" numbers (Simulation/SO101/so101_new_calib.urdf and
  its MJCF export): each joint's zero is the middle of its range. Masses and
  centres of mass are the published ones; inertias keep the diagonal of the
  published tensors. The STS3215 servo is modelled with the published joint
  damping 0.60, frictionloss 0.052 and armature 0.028. The position servos are
  idealised (no torque limit) and tuned to about 20 ms of lag on a ramp.
  ee_site is the published "gripperframe" (between the jaws).
  Arm geoms collide with the floor but not with each other. The 2 ms physics
  step is the longest a simulated arm takes (SimRobot shortens it to divide its
  control period); the servos (~100 rad/s) make omega * dt ~ 0.2 there.
-->
<mujoco model="so101">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81"/>

  <default>
    <default class="arm">
      <geom type="capsule" contype="2" conaffinity="1" rgba="1 0.82 0.12 1" density="0"/>
      <joint damping="0.60" frictionloss="0.052" armature="0.028"/>
      <position kp="300" kv="5.2"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86" rgb2="0.72 0.74 0.77" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="16 16" reflectance="0.05"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.5 -0.5 1.5" dir="-0.3 0.3 -1" directional="true"/>
    <geom name="floor" type="plane" size="1 1 0.05" material="grid" contype="1" conaffinity="1"/>

    <body name="base" childclass="arm">
      <inertial pos="0.0137179 -5.19711e-05 0.0334843" mass="0.147" diaginertia="0.000114686 0.000136117 0.000130364"/>
      <geom type="box" pos="0.01 0 0.025" size="0.045 0.04 0.025" contype="0" conaffinity="0"/>
      <geom type="cylinder" fromto="0.0388 0 0.05 0.0388 0 0.0624" size="0.025" contype="0" conaffinity="0"/>

      <body name="shoulder" pos="0.0388353 -8.97657e-09 0.0624" quat="3.56167e-16 1.22818e-15 -1 -4.14635e-16">
        <joint name="shoulder_pan" range="-1.91986 1.91986"/>
        <inertial pos="-0.0307604 -1.66727e-05 -0.0252713" mass="0.100006" diaginertia="8.3759e-05 8.10403e-05 2.39783e-05"/>
        <geom fromto="0 0 0 -0.0304 -0.0183 -0.0542" size="0.018"/>

        <body name="upper_arm" pos="-0.0303992 -0.0182778 -0.0542" quat="0.5 -0.5 -0.5 -0.5">
          <joint name="shoulder_lift" range="-1.74533 1.74533"/>
          <inertial pos="-0.0898471 -0.00838224 0.0184089" mass="0.103" diaginertia="4.08002e-05 0.000147318 0.000142487"/>
          <geom fromto="0 0 0.018 -0.11257 -0.028 0.018" size="0.016"/>

          <body name="lower_arm" pos="-0.11257 -0.028 1.73763e-16" quat="0.707107 -5.98613e-17 -2.58051e-17 0.707107">
            <joint name="elbow_flex" range="-1.69 1.69"/>
            <inertial pos="-0.0980701 0.00324376 0.0182831" mass="0.104" diaginertia="2.87438e-05 0.000159844 0.00014529"/>
            <geom fromto="0 0 0.018 -0.1349 0.0052 0.018" size="0.014"/>

            <body name="wrist" pos="-0.1349 0.0052 3.62355e-17" quat="0.707107 9.58722e-16 -7.51313e-16 -0.707107">
              <joint name="wrist_flex" range="-1.65806 1.65806"/>
              <inertial pos="-0.000103312 -0.0386143 0.0281156" mass="0.079" diaginertia="3.68263e-05 2.5391e-05 2.1e-05"/>
              <geom fromto="0 0 0.018 0 -0.0611 0.018" size="0.014"/>

              <body name="gripper" pos="5.55112e-17 -0.0611 0.0181" quat="0.0172091 -0.0172091 0.706897 0.706897">
                <joint name="wrist_roll" range="-2.74385 2.84121"/>
                <inertial pos="0.000213627 0.000245138 -0.025187" mass="0.087" diaginertia="2.75087e-05 4.33657e-05 3.45059e-05"/>
                <geom fromto="0 0 0 0 0 -0.045" size="0.018"/>
                <geom name="fixed_jaw" fromto="-0.008 0 -0.045 -0.008 0 -0.098" size="0.006"/>
                <site name="ee_site" pos="-0.0079 -0.000218121 -0.0981274" quat="0.707107 -0 0.707107 -2.37788e-17" size="0.005" rgba="1 0.3 0.1 1"/>

                <body name="moving_jaw" pos="0.0202 0.0188 -0.0234" quat="0.707107 0.707107 -1.85362e-08 1.85362e-08">
                  <joint name="gripper" range="-0.174533 1.74533"/>
                  <inertial pos="-0.00157495 -0.0300244 0.0192755" mass="0.012" diaginertia="6.61427e-06 1.89032e-06 5.28738e-06"/>
                  <geom fromto="0 0 0.019 -0.003 -0.06 0.019" size="0.005"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="shoulder_pan" joint="shoulder_pan" class="arm" ctrlrange="-1.91986 1.91986"/>
    <position name="shoulder_lift" joint="shoulder_lift" class="arm" ctrlrange="-1.74533 1.74533"/>
    <position name="elbow_flex" joint="elbow_flex" class="arm" ctrlrange="-1.69 1.69"/>
    <position name="wrist_flex" joint="wrist_flex" class="arm" ctrlrange="-1.65806 1.65806"/>
    <position name="wrist_roll" joint="wrist_roll" class="arm" ctrlrange="-2.74385 2.84121"/>
    <position name="gripper" joint="gripper" class="arm" ctrlrange="-0.174533 1.74533"/>
  </actuator>
</mujoco>
