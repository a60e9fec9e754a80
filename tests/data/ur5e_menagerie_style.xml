<!--
  A UR5e-like arm named as in the MuJoCo Menagerie's universal_robots_ur5e model, for the tests of
  usvs.sim.world.ArmConfig: joints shoulder_pan_joint .. wrist_3_joint, the flange site
  `attachment_site` (its quaternion left unnormalised, as in the Menagerie), NO probe site (the tests
  add it with ArmConfig.probe_offset), a keyframe named `ready` (not `home`), and `general`
  actuators named after the joints' short names (not the joints), listed from the wrist to the base.

  Same kinematics, masses and servo gains as usvs/models/arm.xml (written for this project, not a
  copy of a vendor model), without the probe body: with the probe calibration of arm.xml
  (eMs = Rx(90°), 15 cm along the flange z) the probe poses are those of the default arm.
-->
<mujoco model="ur5e_menagerie_style">
  <compiler angle="radian" autolimits="true"/>
  <option integrator="implicitfast"/>

  <default>
    <geom contype="0" conaffinity="0" group="1" density="0" rgba="0.70 0.74 0.78 1"/>
    <joint axis="0 1 0" damping="1.0"/>
    <general gaintype="fixed" biastype="affine"/>
    <default class="size3">
      <joint armature="0.1" range="-6.283185307 6.283185307"/>
      <general gainprm="5000" biasprm="0 -5000 -150" forcerange="-150 150" ctrlrange="-6.2831 6.2831"/>
      <default class="size3_limited">
        <joint range="-3.1415 3.1415"/>
        <general ctrlrange="-3.1415 3.1415"/>
      </default>
    </default>
    <default class="size1">
      <joint armature="0.05" range="-6.283185307 6.283185307"/>
      <general gainprm="1000" biasprm="0 -1000 -15" forcerange="-28 28" ctrlrange="-6.2831 6.2831"/>
    </default>
  </default>

  <worldbody>
    <body name="base">
      <inertial pos="0 0 0.04" mass="4.0" diaginertia="0.0044 0.0044 0.0072"/>
      <geom type="cylinder" size="0.075 0.04" pos="0 0 0.04"/>
      <body name="shoulder_link" pos="0 0 0.1625" gravcomp="1">
        <inertial pos="0 0 0" mass="3.761" diaginertia="0.0104 0.0104 0.0068"/>
        <joint name="shoulder_pan_joint" class="size3" axis="0 0 1"/>
        <geom type="cylinder" size="0.06 0.07" pos="0 0 -0.05"/>
        <body name="upper_arm_link" pos="0 0.138 0" gravcomp="1">
          <inertial pos="0.2125 0 0" mass="8.058" diaginertia="0.0101 0.1263 0.1263"/>
          <joint name="shoulder_lift_joint" class="size3"/>
          <geom type="capsule" size="0.05" fromto="0 0 0 0.425 0 0"/>
          <body name="forearm_link" pos="0.425 -0.131 0" gravcomp="1">
            <inertial pos="0.196 0 0" mass="2.846" diaginertia="0.0023 0.0376 0.0376"/>
            <joint name="elbow_joint" class="size3_limited"/>
            <geom type="capsule" size="0.038" fromto="0 0 0 0.3922 0 0"/>
            <body name="wrist_1_link" pos="0.3922 0 0" gravcomp="1">
              <inertial pos="0 0.08 0" mass="1.37" diaginertia="0.0021 0.0011 0.0021"/>
              <joint name="wrist_1_joint" class="size1"/>
              <geom type="cylinder" size="0.04 0.065" pos="0 0.06 0" quat="1 1 0 0"/>
              <body name="wrist_2_link" pos="0 0.1263 0" gravcomp="1">
                <inertial pos="0 0 -0.05" mass="1.3" diaginertia="0.0020 0.0020 0.0010"/>
                <joint name="wrist_2_joint" class="size1" axis="0 0 1"/>
                <geom type="cylinder" size="0.04 0.05" pos="0 0 -0.05"/>
                <body name="wrist_3_link" pos="0 0 -0.0997" gravcomp="1">
                  <inertial pos="0 0.075 0" mass="0.365" diaginertia="0.0002 0.0002 0.0002"/>
                  <joint name="wrist_3_joint" class="size1"/>
                  <geom type="cylinder" size="0.04 0.045" pos="0 0.05 0" quat="1 1 0 0"/>
                  <site name="attachment_site" pos="0 0.0996 0" quat="-1 1 0 0"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general class="size1" name="wrist_3" joint="wrist_3_joint"/>
    <general class="size1" name="wrist_2" joint="wrist_2_joint"/>
    <general class="size1" name="wrist_1" joint="wrist_1_joint"/>
    <general class="size3_limited" name="elbow" joint="elbow_joint"/>
    <general class="size3" name="shoulder_lift" joint="shoulder_lift_joint"/>
    <general class="size3" name="shoulder_pan" joint="shoulder_pan_joint"/>
  </actuator>

  <keyframe>
    <!-- The home of usvs/models/arm.xml: with its probe calibration, the probe face at (0.45, 0, 0.30) m
         pointing down. -->
    <key name="ready" qpos="-0.300734919 -1.241112981 1.279397665 1.532511644 -1.570796327 -0.300734919"
         ctrl="-0.300734919 -1.241112981 1.279397665 1.532511644 -1.570796327 -0.300734919"/>
  </keyframe>
</mujoco>
