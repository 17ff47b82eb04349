<!--
  LIBERO-PRO-style multi-object tabletop for saps-mjx, written from primitive geoms (no meshes).
  The arm, hand, mocap weld, finger actuators and tcp site are copied unchanged from pick_place.xml,
  so the pick scene's controller and command() apply as they are.

  Contents: nine graspable objects (soup can, cream cheese, butter, chocolate pudding, orange juice,
  a white and a yellow mug, two bowls) that start parked at the back of the table (x = 0.86); each
  variant moves the ones it uses to their start positions at reset. Fixed targets: two plates, a
  basket, a low box and a taller cabinet (bowl supports) and a drawer on a slide joint with a
  handle bar. Every collider is a box or a capsule (cheap and supported everywhere in MJX); cans,
  mugs and bowls are drawn as cylinders around a box collider that is 5.0-5.6 cm across the fingers.

  Speed: as in the pick scene, only the pairs in <contact> collide (each object vs the table, both
  finger pads and the targets it can be placed on; the handle vs the pads). The pad pairs use
  condim 6 with rolling friction (0.05): with condim 4, objects carried across the table slowly
  yawed and slid out of the capsule pads (seen with the square soup can and bowls). There are no
  object-object pairs: objects of an unused task may overlap visually without cost. Basket walls,
  drawer walls and the drawer housing are drawn only.
-->
<mujoco model="saps_libero_pro">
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

    <body name="soup" pos="0.86 -0.36 0.03">
      <freejoint name="soup"/>
      <geom name="soup" type="box" size="0.025 0.03 0.03" mass="0.1" rgba="0.8 0.2 0.15 1" friction="2 0.02 0.001" group="3"/>
      <geom type="cylinder" size="0.027000000000000003 0.03" rgba="0.8 0.2 0.15 1"/>
    </body>
    <body name="cream_cheese" pos="0.86 -0.27 0.02">
      <freejoint name="cream_cheese"/>
      <geom name="cream_cheese" type="box" size="0.025 0.035 0.02" mass="0.1" rgba="0.95 0.92 0.75 1" friction="2 0.02 0.001"/>
    </body>
    <body name="butter" pos="0.86 -0.18 0.016">
      <freejoint name="butter"/>
      <geom name="butter" type="box" size="0.025 0.03 0.016" mass="0.1" rgba="0.98 0.85 0.3 1" friction="2 0.02 0.001"/>
    </body>
    <body name="chocolate_pudding" pos="0.86 -0.09 0.022">
      <freejoint name="chocolate_pudding"/>
      <geom name="chocolate_pudding" type="box" size="0.025 0.035 0.022" mass="0.1" rgba="0.4 0.25 0.15 1" friction="2 0.02 0.001"/>
    </body>
    <body name="orange_juice" pos="0.86 0.00 0.045">
      <freejoint name="orange_juice"/>
      <geom name="orange_juice" type="box" size="0.025 0.025 0.045" mass="0.1" rgba="1.0 0.6 0.1 1" friction="2 0.02 0.001"/>
    </body>
    <body name="white_mug" pos="0.86 0.09 0.035">
      <freejoint name="white_mug"/>
      <geom name="white_mug" type="box" size="0.027 0.027 0.035" mass="0.1" rgba="0.95 0.95 0.95 1" friction="2 0.02 0.001" group="3"/>
      <geom type="cylinder" size="0.027 0.035" rgba="0.95 0.95 0.95 1"/>
      <geom type="box" size="0.006 0.012 0.018" pos="0 0.037 0.0" rgba="0.95 0.95 0.95 1"/>
    </body>
    <body name="yellow_mug" pos="0.86 0.18 0.035">
      <freejoint name="yellow_mug"/>
      <geom name="yellow_mug" type="box" size="0.027 0.027 0.035" mass="0.1" rgba="0.95 0.85 0.1 1" friction="2 0.02 0.001" group="3"/>
      <geom type="cylinder" size="0.027 0.035" rgba="0.95 0.85 0.1 1"/>
      <geom type="box" size="0.006 0.012 0.018" pos="0 0.037 0.0" rgba="0.95 0.85 0.1 1"/>
    </body>
    <body name="bowl_a" pos="0.86 0.27 0.02">
      <freejoint name="bowl_a"/>
      <geom name="bowl_a" type="box" size="0.028 0.028 0.02" mass="0.1" rgba="0.15 0.15 0.15 1" friction="2 0.02 0.001" group="3"/>
      <geom type="cylinder" size="0.03 0.02" rgba="0.15 0.15 0.15 1"/>
    </body>
    <body name="bowl_b" pos="0.86 0.36 0.02">
      <freejoint name="bowl_b"/>
      <geom name="bowl_b" type="box" size="0.028 0.028 0.02" mass="0.1" rgba="0.35 0.3 0.6 1" friction="2 0.02 0.001" group="3"/>
      <geom type="cylinder" size="0.03 0.02" rgba="0.35 0.3 0.6 1"/>
    </body>

    <!-- Plates: low disks drawn, square colliders (top at z = 0.01). -->
    <body name="plate_left" pos="0.56 0.14 0">
      <geom name="plate_left" type="box" size="0.075 0.075 0.005" pos="0 0 0.005" group="3"/>
      <geom type="cylinder" size="0.075 0.005" pos="0 0 0.005" rgba="0.92 0.92 0.88 1"/>
    </body>
    <body name="plate_right" pos="0.56 -0.06 0">
      <geom name="plate_right" type="box" size="0.075 0.075 0.005" pos="0 0 0.005" group="3"/>
      <geom type="cylinder" size="0.075 0.005" pos="0 0 0.005" rgba="0.85 0.9 0.95 1"/>
    </body>
    <!-- Basket: a raised floor (top at z = 0.01) and drawn walls. -->
    <body name="basket" pos="0.56 0.31 0">
      <geom name="basket_floor" type="box" size="0.065 0.055 0.005" pos="0 0 0.005" rgba="0.55 0.35 0.15 1"/>
      <geom type="box" size="0.065 0.004 0.035" pos="0 0.055 0.035" rgba="0.55 0.35 0.15 1"/>
      <geom type="box" size="0.065 0.004 0.035" pos="0 -0.055 0.035" rgba="0.55 0.35 0.15 1"/>
      <geom type="box" size="0.004 0.055 0.035" pos="0.065 0 0.035" rgba="0.55 0.35 0.15 1"/>
      <geom type="box" size="0.004 0.055 0.035" pos="-0.065 0 0.035" rgba="0.55 0.35 0.15 1"/>
    </body>
    <!-- Bowl supports: a low (cookie) box, top at z = 0.04, and a cabinet, top at z = 0.08. -->
    <body name="box" pos="0.36 0.24 0">
      <geom name="box_top" type="box" size="0.045 0.045 0.02" pos="0 0 0.02" rgba="0.7 0.3 0.3 1"/>
    </body>
    <body name="cabinet" pos="0.36 -0.26 0">
      <geom name="cabinet_top" type="box" size="0.045 0.045 0.04" pos="0 0 0.04" rgba="0.45 0.3 0.2 1"/>
    </body>
    <!-- Drawer: a tray sliding out of a low housing toward the robot (-x). Its floor (top at z = 0.02)
         is a place target; the handle bar stands 5.5 cm in front of the tray's front wall, so closed
         fingers fit behind it and pull. Only the floor and the handle collide. -->
    <body name="drawer_housing" pos="0.68 -0.26 0">
      <geom type="box" size="0.08 0.08 0.005" pos="0 0 0.085" rgba="0.6 0.5 0.4 1"/>
      <geom type="box" size="0.08 0.005 0.045" pos="0 0.078 0.045" rgba="0.6 0.5 0.4 1"/>
      <geom type="box" size="0.08 0.005 0.045" pos="0 -0.078 0.045" rgba="0.6 0.5 0.4 1"/>
      <geom type="box" size="0.005 0.08 0.045" pos="0.078 0 0.045" rgba="0.6 0.5 0.4 1"/>
    </body>
    <body name="drawer" pos="0.67 -0.26 0">
      <inertial pos="0 0 0.03" mass="0.5" diaginertia="0.002 0.002 0.002"/>
      <joint name="drawer" type="slide" axis="-1 0 0" range="0 0.15" damping="8" armature="0.05"/>
      <geom name="drawer_floor" type="box" size="0.07 0.07 0.005" pos="0 0 0.015" rgba="0.75 0.6 0.45 1"/>
      <geom type="box" size="0.004 0.07 0.03" pos="-0.07 0 0.045" rgba="0.8 0.65 0.5 1"/>
      <geom type="box" size="0.004 0.07 0.025" pos="0.07 0 0.045" rgba="0.75 0.6 0.45 1"/>
      <geom type="box" size="0.07 0.004 0.025" pos="0 0.07 0.045" rgba="0.75 0.6 0.45 1"/>
      <geom type="box" size="0.07 0.004 0.025" pos="0 -0.07 0.045" rgba="0.75 0.6 0.45 1"/>
      <geom type="box" size="0.0275 0.004 0.004" pos="-0.0975 0.035 0.05" rgba="0.3 0.3 0.3 1"/>
      <geom type="box" size="0.0275 0.004 0.004" pos="-0.0975 -0.035 0.05" rgba="0.3 0.3 0.3 1"/>
      <geom name="drawer_handle" type="capsule" size="0.008 0.045" pos="-0.125 0 0.05" quat="0.7071068 0.7071068 0 0"
            rgba="0.3 0.3 0.3 1"/>
      <site name="drawer_handle" pos="-0.125 0 0.05" size="0.005"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="soup" geom2="table"/>
    <pair geom1="soup" geom2="plate_left"/>
    <pair geom1="soup" geom2="pad_left" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="soup" geom2="pad_right" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="cream_cheese" geom2="table"/>
    <pair geom1="cream_cheese" geom2="plate_left"/>
    <pair geom1="cream_cheese" geom2="drawer_floor"/>
    <pair geom1="cream_cheese" geom2="pad_left" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="cream_cheese" geom2="pad_right" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="butter" geom2="table"/>
    <pair geom1="butter" geom2="plate_left"/>
    <pair geom1="butter" geom2="pad_left" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="butter" geom2="pad_right" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="chocolate_pudding" geom2="table"/>
    <pair geom1="chocolate_pudding" geom2="basket_floor"/>
    <pair geom1="chocolate_pudding" geom2="pad_left" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="chocolate_pudding" geom2="pad_right" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="orange_juice" geom2="table"/>
    <pair geom1="orange_juice" geom2="basket_floor"/>
    <pair geom1="orange_juice" geom2="pad_left" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="orange_juice" geom2="pad_right" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="white_mug" geom2="table"/>
    <pair geom1="white_mug" geom2="plate_left"/>
    <pair geom1="white_mug" geom2="plate_right"/>
    <pair geom1="white_mug" geom2="pad_left" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="white_mug" geom2="pad_right" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="yellow_mug" geom2="table"/>
    <pair geom1="yellow_mug" geom2="plate_left"/>
    <pair geom1="yellow_mug" geom2="plate_right"/>
    <pair geom1="yellow_mug" geom2="pad_left" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="yellow_mug" geom2="pad_right" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="bowl_a" geom2="table"/>
    <pair geom1="bowl_a" geom2="box_top"/>
    <pair geom1="bowl_a" geom2="cabinet_top"/>
    <pair geom1="bowl_a" geom2="plate_right"/>
    <pair geom1="bowl_a" geom2="drawer_floor"/>
    <pair geom1="bowl_a" geom2="pad_left" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="bowl_a" geom2="pad_right" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="bowl_b" geom2="table"/>
    <pair geom1="bowl_b" geom2="box_top"/>
    <pair geom1="bowl_b" geom2="cabinet_top"/>
    <pair geom1="bowl_b" geom2="plate_right"/>
    <pair geom1="bowl_b" geom2="drawer_floor"/>
    <pair geom1="bowl_b" geom2="pad_left" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="bowl_b" geom2="pad_right" condim="6" friction="2 2 0.05 0.05 0.05" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="drawer_handle" geom2="pad_left" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
    <pair geom1="drawer_handle" geom2="pad_right" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
  </contact>

  <equality>
    <weld name="hand_to_mocap" body1="mocap" body2="hand" relpose="0 0 0 1 0 0 0" solref="0.01 1"/>
  </equality>

  <actuator>
    <position name="finger_left" joint="finger_left" kp="200" kv="10" ctrlrange="0 0.04" forcerange="-10 10"/>
    <position name="finger_right" joint="finger_right" kp="200" kv="10" ctrlrange="0 0.04" forcerange="-10 10"/>
  </actuator>

  <sensor>
    <framepos name="tcp_pos" objtype="site" objname="tcp"/>
    <framequat name="tcp_quat" objtype="site" objname="tcp"/>
    <jointpos name="finger_left" joint="finger_left"/>
    <jointpos name="finger_right" joint="finger_right"/>
    <framepos name="soup_pos" objtype="body" objname="soup"/>
    <framelinvel name="soup_linvel" objtype="body" objname="soup"/>
    <framepos name="cream_cheese_pos" objtype="body" objname="cream_cheese"/>
    <framelinvel name="cream_cheese_linvel" objtype="body" objname="cream_cheese"/>
    <framepos name="butter_pos" objtype="body" objname="butter"/>
    <framelinvel name="butter_linvel" objtype="body" objname="butter"/>
    <framepos name="chocolate_pudding_pos" objtype="body" objname="chocolate_pudding"/>
    <framelinvel name="chocolate_pudding_linvel" objtype="body" objname="chocolate_pudding"/>
    <framepos name="orange_juice_pos" objtype="body" objname="orange_juice"/>
    <framelinvel name="orange_juice_linvel" objtype="body" objname="orange_juice"/>
    <framepos name="white_mug_pos" objtype="body" objname="white_mug"/>
    <framelinvel name="white_mug_linvel" objtype="body" objname="white_mug"/>
    <framepos name="yellow_mug_pos" objtype="body" objname="yellow_mug"/>
    <framelinvel name="yellow_mug_linvel" objtype="body" objname="yellow_mug"/>
    <framepos name="bowl_a_pos" objtype="body" objname="bowl_a"/>
    <framelinvel name="bowl_a_linvel" objtype="body" objname="bowl_a"/>
    <framepos name="bowl_b_pos" objtype="body" objname="bowl_b"/>
    <framelinvel name="bowl_b_linvel" objtype="body" objname="bowl_b"/>
    <framepos name="drawer_handle_pos" objtype="site" objname="drawer_handle"/>
    <framelinvel name="drawer_handle_linvel" objtype="site" objname="drawer_handle"/>
    <jointpos name="drawer" joint="drawer"/>
  </sensor>
</mujoco>
