<!--
  usvs arm: a 6-DOF serial arm with UR5e-like kinematics, holding a linear ultrasound probe.

  Written for this project (not a copy of a vendor model). Kinematics follow the published UR5e
  DH parameters: d1 = 0.1625, a2 = 0.425, a3 = 0.3922, d4 = 0.1333 (= 0.138 - 0.131 + 0.1263,
  split over the shoulder, elbow and wrist-1 offsets), d5 = 0.0997, d6 = 0.0996 (metres). With all
  joints at zero the body frames are aligned with the world, the upper arm and forearm point along
  +x and the flange points along +y. Masses follow the UR5e data sheet; inertias are cylinders.

  Frames (see docs/design.md): site `flange` is {e} (z out of the tool flange); site `probe` is
  {s}, at the centre of the transducer face: x lateral (along the array) = flange x, y axial (out of
  the face, into the medium) = flange z, z = x × y (elevation) = -flange y.

  Nothing collides (contype = conaffinity = 0 everywhere): the probe images through water.
  Bodies have gravcomp="1", so the position actuators only track and do not fight gravity.
-->
<mujoco model="usvs_arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <default>
    <geom contype="0" conaffinity="0" group="1" density="0"/>
    <joint axis="0 1 0" damping="1.0"/>
    <default class="size3">
      <joint armature="0.1" range="-6.283185307 6.283185307"/>
      <position kp="5000" kv="150" forcerange="-150 150"/>
    </default>
    <default class="size3_elbow">
      <joint armature="0.1" range="-3.141592654 3.141592654"/>
      <position kp="5000" kv="150" forcerange="-150 150"/>
    </default>
    <default class="size1">
      <joint armature="0.05" range="-6.283185307 6.283185307"/>
      <position kp="1000" kv="15" forcerange="-28 28"/>
    </default>
    <default class="link">
      <geom rgba="0.70 0.74 0.78 1"/>
    </default>
    <default class="joint_cap">
      <geom rgba="0.15 0.35 0.65 1"/>
    </default>
    <default class="probe_housing">
      <geom rgba="0.92 0.92 0.90 1"/>
    </default>
  </default>

  <worldbody>
    <light name="top" pos="0.4 0 1.5" dir="0 0 -1" directional="true"/>
    <body name="base">
      <inertial pos="0 0 0.04" mass="4.0" diaginertia="0.0044 0.0044 0.0072"/>
      <geom class="joint_cap" type="cylinder" size="0.075 0.04" pos="0 0 0.04"/>
      <body name="shoulder_link" pos="0 0 0.1625" gravcomp="1">
        <inertial pos="0 0 0" mass="3.761" diaginertia="0.0104 0.0104 0.0068"/>
        <joint name="joint1" class="size3" axis="0 0 1"/>
        <geom class="joint_cap" type="cylinder" size="0.06 0.07" pos="0 0 -0.05"/>
        <geom class="joint_cap" type="cylinder" size="0.06 0.07" pos="0 0.07 0" quat="0.70710678 0.70710678 0 0"/>
        <body name="upper_arm_link" pos="0 0.138 0" gravcomp="1">
          <inertial pos="0.2125 0 0" mass="8.058" diaginertia="0.0101 0.1263 0.1263"/>
          <joint name="joint2" class="size3"/>
          <geom class="link" type="capsule" size="0.05" fromto="0.0 0 0 0.425 0 0"/>
          <body name="forearm_link" pos="0.425 -0.131 0" gravcomp="1">
            <inertial pos="0.196 0 0" mass="2.846" diaginertia="0.0023 0.0376 0.0376"/>
            <joint name="joint3" class="size3_elbow"/>
            <geom class="joint_cap" type="cylinder" size="0.05 0.06" pos="0 0.03 0" quat="0.70710678 0.70710678 0 0"/>
            <geom class="link" type="capsule" size="0.038" fromto="0.0 0 0 0.3922 0 0"/>
            <body name="wrist_1_link" pos="0.3922 0 0" gravcomp="1">
              <inertial pos="0 0.08 0" mass="1.37" diaginertia="0.0021 0.0011 0.0021"/>
              <joint name="joint4" class="size1"/>
              <geom class="joint_cap" type="cylinder" size="0.04 0.065" pos="0 0.06 0" quat="0.70710678 0.70710678 0 0"/>
              <body name="wrist_2_link" pos="0 0.1263 0" gravcomp="1">
                <inertial pos="0 0 -0.05" mass="1.3" diaginertia="0.0020 0.0020 0.0010"/>
                <joint name="joint5" class="size1" axis="0 0 1"/>
                <geom class="joint_cap" type="cylinder" size="0.04 0.05" pos="0 0 -0.05"/>
                <body name="wrist_3_link" pos="0 0 -0.0997" gravcomp="1">
                  <inertial pos="0 0.075 0" mass="0.365" diaginertia="0.0002 0.0002 0.0002"/>
                  <joint name="joint6" class="size1"/>
                  <geom class="link" type="cylinder" size="0.04 0.045" pos="0 0.05 0" quat="0.70710678 0.70710678 0 0"/>
                  <site name="flange" pos="0 0.0996 0" quat="0.70710678 -0.70710678 0 0" size="0.005"/>
                  <!-- Probe holder and linear probe, rigidly on the flange (body frame = {e}). -->
                  <body name="probe" pos="0 0.0996 0" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
                    <inertial pos="0 0 0.075" mass="0.2" diaginertia="0.00039 0.00042 0.000057"/>
                    <geom class="joint_cap" type="cylinder" size="0.032 0.01" pos="0 0 0.01"/>
                    <geom class="probe_housing" type="box" size="0.018 0.013 0.05" pos="0 0 0.07"/>
                    <geom class="probe_housing" type="box" size="0.028 0.011 0.014" pos="0 0 0.134"/>
                    <geom name="lens" type="box" size="0.024 0.006 0.001" pos="0 0 0.149" rgba="0.2 0.2 0.2 1"/>
                    <!-- {s}: x = flange x (array), y = flange z (into the medium), z = -flange y. -->
                    <site name="probe" pos="0 0 0.15" quat="0.70710678 0.70710678 0 0" size="0.003"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <!-- Probe face at (0.45, 0, 0.30) m, y_s = world -z (pointing down), x_s = world -y, z_s = world +x.
         Elbow up, wrist 2 at -pi/2 (far from the wrist singularity at 0 / pi). -->
    <key name="home" qpos="-0.300734919 -1.241112981 1.279397665 1.532511644 -1.570796327 -0.300734919" ctrl="-0.300734919 -1.241112981 1.279397665 1.532511644 -1.570796327 -0.300734919"/>
  </keyframe>

  <actuator>
    <position name="joint1" joint="joint1" class="size3"/>
    <position name="joint2" joint="joint2" class="size3"/>
    <position name="joint3" joint="joint3" class="size3_elbow"/>
    <position name="joint4" joint="joint4" class="size1"/>
    <position name="joint5" joint="joint5" class="size1"/>
    <position name="joint6" joint="joint6" class="size1"/>
  </actuator>
</mujoco>
