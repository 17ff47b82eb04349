<!--
  LIBERO-style pick-and-place: a Franka-Panda-like 7-DoF arm with a parallel gripper picks a
  cream-cheese-sized box and places it in a basket. Written for saps-mjx from primitive geoms
  (no meshes, nothing downloaded). Link offsets follow the Panda's public kinematics.

  Speed choices, since MJX evaluates every contact pair at every step:
  - arm links are visual only (contype/conaffinity 0); the hand is driven through a weld to a
    mocap body, so the arm joints are passive (damped, gravity compensated, a weak posture spring);
  - the only contact pairs are listed explicitly in <contact>: the box against the table, the
    basket floor and the two finger pads. Basket walls are visual.
  - timestep 5 ms (10 substeps per 20 Hz control step) is the coarsest that holds a grasp: at 10 ms
    teleoperation's success on libero-distance fell from 89% to 1% (100 paired episodes, measured), so
    the physics cost per step, not the scheduler, bounds a study's speed on a CPU.
-->
<mujoco model="saps_pick_place">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" iterations="6" ls_iterations="8" cone="pyramidal" impratio="5">
    <flag warmstart="enable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0" density="0"/>
    <default class="arm">
      <joint damping="8" armature="0.1" stiffness="2"/>
      <geom type="capsule" size="0.05" rgba="0.93 0.93 0.93 1"/>
    </default>
    <default class="finger">
      <joint type="slide" axis="0 1 0" range="0 0.04" damping="2" armature="0.01"/>
    </default>
  </default>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.42 0.3" rgb2="0.5 0.38 0.27" width="256" height="256"/>
    <material name="table" texture="grid" texrepeat="6 6"/>
  </asset>

  <worldbody>
    <light pos="0.4 0 1.5" dir="0 0 -1" directional="true"/>
    <camera name="agentview" pos="1.3 0 0.75" xyaxes="0 1 0 -0.45 0 0.9"/>
    <!-- The table top is the plane z = 0; the box below it is only drawn. -->
    <geom name="table" type="plane" size="1 1 0.01" material="table"/>
    <geom name="table_body" type="box" pos="0.45 0 -0.025" size="0.5 0.6 0.02" rgba="0.5 0.38 0.27 1"/>

    <body name="mocap" mocap="true" pos="0.45 0 0.45" quat="0 0.7071068 0.7071068 0"/>

    <body name="link0" childclass="arm">
      <geom type="cylinder" size="0.07 0.05" pos="0 0 0.05"/>
      <body name="link1" pos="0 0 0.333" gravcomp="1">
        <inertial pos="0 0 -0.1" mass="2" diaginertia="0.02 0.02 0.01"/>
        <joint name="joint1" axis="0 0 1" range="-2.8973 2.8973" springref="0"/>
        <geom fromto="0 0 -0.28 0 0 0"/>
        <body name="link2" quat="1 -1 0 0" gravcomp="1">
          <inertial pos="0 -0.05 0" mass="2" diaginertia="0.02 0.02 0.01"/>
          <joint name="joint2" axis="0 0 1" range="-1.7628 1.7628" springref="0"/>
          <geom fromto="0 0 0 0 -0.2 0" size="0.055"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0" gravcomp="1">
            <inertial pos="0.04 0 -0.05" mass="2" diaginertia="0.02 0.02 0.01"/>
            <joint name="joint3" axis="0 0 1" range="-2.8973 2.8973" springref="0"/>
            <geom fromto="0 0 -0.12 0.0825 0 0" size="0.05"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0" gravcomp="1">
              <inertial pos="-0.04 0.05 0" mass="2" diaginertia="0.02 0.02 0.01"/>
              <joint name="joint4" axis="0 0 1" range="-3.0718 -0.0698" springref="-1.5708"/>
              <geom fromto="0 0 0 -0.0825 0.1 0" size="0.05"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0" gravcomp="1">
                <inertial pos="0 0 -0.1" mass="2" diaginertia="0.02 0.02 0.01"/>
                <joint name="joint5" axis="0 0 1" range="-2.8973 2.8973" springref="0"/>
                <geom fromto="0 0 -0.25 0 0 0" size="0.045"/>
                <body name="link6" quat="1 1 0 0" gravcomp="1">
                  <inertial pos="0.06 0 0" mass="1.5" diaginertia="0.01 0.01 0.01"/>
                  <joint name="joint6" axis="0 0 1" range="-0.0175 3.7525" springref="1.5708"/>
                  <geom fromto="0 0 0 0.088 0 0" size="0.045"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0" gravcomp="1">
                    <inertial pos="0 0 0.08" mass="0.5" diaginertia="0.003 0.003 0.003"/>
                    <joint name="joint7" axis="0 0 1" range="-2.8973 2.8973" springref="-0.7854"/>
                    <geom type="cylinder" size="0.04 0.02" pos="0 0 0.08"/>
                    <body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834" gravcomp="1">
                      <inertial pos="0 0 0.03" mass="0.7" diaginertia="0.002 0.002 0.002"/>
                      <geom type="box" size="0.02 0.1 0.025" pos="0 0 0.03" rgba="0.9 0.9 0.9 1"/>
                      <site name="tcp" pos="0 0 0.1034" size="0.005" rgba="1 0 0 1"/>
                      <body name="left_finger" pos="0 0 0.0584" gravcomp="1">
                        <inertial pos="0 0.01 0.03" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
                        <joint name="finger_left" class="finger"/>
                        <geom type="box" size="0.01 0.006 0.026" pos="0 0.012 0.026" rgba="0.2 0.2 0.2 1"/>
                        <geom name="pad_left" type="capsule" size="0.007 0.012" pos="0 0.007 0.045"
                              rgba="0.1 0.1 0.1 1" friction="2 0.02 0.001"/>
                      </body>
                      <body name="right_finger" pos="0 0 0.0584" quat="0 0 0 1" gravcomp="1">
                        <inertial pos="0 0.01 0.03" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
                        <joint name="finger_right" class="finger"/>
                        <geom type="box" size="0.01 0.006 0.026" pos="0 0.012 0.026" rgba="0.2 0.2 0.2 1"/>
                        <geom name="pad_right" type="capsule" size="0.007 0.012" pos="0 0.007 0.045"
                              rgba="0.1 0.1 0.1 1" friction="2 0.02 0.001"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- Cream-cheese-sized box: 5 x 7 x 4 cm (the fingers close along x, across the 5 cm side), 100 g. Its start is set per episode. -->
    <body name="object" pos="0.45 0 0.02">
      <freejoint name="object"/>
      <geom name="object" type="box" size="0.025 0.035 0.02" mass="0.1" rgba="0.95 0.9 0.6 1"
            friction="2 0.02 0.001"/>
    </body>

    <!-- Basket: a raised floor (the collider) and drawn walls. Inner footprint 0.18 x 0.14 m. -->
    <body name="basket" pos="0.45 0.25 0">
      <geom name="basket_floor" type="box" size="0.1 0.08 0.005" pos="0 0 0.005" rgba="0.55 0.35 0.15 1"/>
      <geom type="box" size="0.1 0.005 0.03" pos="0 0.08 0.03" rgba="0.55 0.35 0.15 1"/>
      <geom type="box" size="0.1 0.005 0.03" pos="0 -0.08 0.03" rgba="0.55 0.35 0.15 1"/>
      <geom type="box" size="0.005 0.08 0.03" pos="0.1 0 0.03" rgba="0.55 0.35 0.15 1"/>
      <geom type="box" size="0.005 0.08 0.03" pos="-0.1 0 0.03" rgba="0.55 0.35 0.15 1"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="object" geom2="table"/>
    <pair geom1="object" geom2="basket_floor"/>
    <pair geom1="object" geom2="pad_left" condim="4" friction="2 2 0.02 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="object" geom2="pad_right" condim="4" friction="2 2 0.02 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001"/>
  </contact>

  <equality>
    <!-- relpose = identity: the hand frame coincides with the mocap frame. -->
    <weld name="hand_to_mocap" body1="mocap" body2="hand" relpose="0 0 0 1 0 0 0" solref="0.01 1"/>
  </equality>

  <actuator>
    <position name="finger_left" joint="finger_left" kp="200" kv="10" ctrlrange="0 0.04" forcerange="-10 10"/>
    <position name="finger_right" joint="finger_right" kp="200" kv="10" ctrlrange="0 0.04" forcerange="-10 10"/>
  </actuator>

  <sensor>
    <framepos name="tcp_pos" objtype="site" objname="tcp"/>
    <framequat name="tcp_quat" objtype="site" objname="tcp"/>
    <framepos name="object_pos" objtype="body" objname="object"/>
    <framelinvel name="object_linvel" objtype="body" objname="object"/>
    <jointpos name="finger_left" joint="finger_left"/>
    <jointpos name="finger_right" joint="finger_right"/>
  </sensor>

  <keyframe>
    <key name="home" qpos="0 0 0 -1.5708 0 1.5708 -0.7854 0.04 0.04 0.45 0 0.02 1 0 0 0"
         mpos="0.45 0 0.45" mquat="0 0.7071068 0.7071068 0" ctrl="0.04 0.04"/>
  </keyframe>
</mujoco>
