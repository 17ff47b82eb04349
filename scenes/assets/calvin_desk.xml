<!--
  CALVIN-style desk: the Panda-like arm of pick_place.xml (same links, mocap weld, fingers, tcp site)
  in front of a desk with a drawer, a sliding door, a push button (green LED), a switch (lightbulb)
  and three blocks (red, pink, blue). Written for saps-mjx from primitive geoms.

  - Every fixture hangs under the "desk" body, which sits on two slide joints (desk_x, desk_y) that
    are so heavily damped that a whole five-subtask chain of pushes moves it by about 0.1 mm: that
    is how a variant shifts the whole desk (CALVIN's ABC -> D layout change) as data, in qpos, with
    one compiled model.
  - The mechanisms are contact-robust: the drawer is pulled by hooking the closed finger pads behind
    a handle bar that stands 6 cm off the drawer front and pushed closed against the same bar; the
    sliding door and the switch are pushed sideways at their knobs; the button is a spring-loaded
    vertical slide pressed from above. LED and lightbulb are logical states (the scene's task memo).
  - The fixture reference sites (*_ref) sit on the static desk at the moving part's joint-zero
    position, so a sensor reports where the desk is, not where the drawer currently is.
  - Arm links and all fixture bodies are visual only; the only contacts are the pairs in <contact>.
-->
<mujoco model="saps_calvin_desk">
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
    <default class="fixture">
      <joint type="slide" damping="5" frictionloss="0.3" armature="0.01"/>
    </default>
    <default class="block">
      <geom type="box" size="0.025 0.025 0.025" mass="0.1" friction="2 0.02 0.001"/>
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
    <!-- The desk top is the plane z = 0; the box below it is only drawn. -->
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


    <!-- The desk's fixtures; desk_x/desk_y shift them per variant (see the header). -->
    <body name="desk">
      <inertial pos="0.5 0 0.1" mass="5" diaginertia="0.1 0.1 0.1"/>
      <joint name="desk_x" type="slide" axis="1 0 0" damping="1000000" armature="10"/>
      <joint name="desk_y" type="slide" axis="0 1 0" damping="1000000" armature="10"/>

      <!-- Drawer: opens toward the robot (-x), 0.24 m of travel; handle bar 6 cm off the front. -->
      <geom type="box" pos="0.66 -0.30 0.05" size="0.09 0.09 0.05" rgba="0.45 0.3 0.2 0.4"/>
      <site name="drawer_ref" pos="0.50 -0.30 0.06" size="0.004" rgba="0 1 1 1"/>
      <body name="drawer">
        <inertial pos="0.64 -0.30 0.05" mass="0.5" diaginertia="0.005 0.005 0.005"/>
        <joint name="drawer" class="fixture" axis="-1 0 0" range="0 0.24"/>
        <geom type="box" pos="0.56 -0.30 0.05" size="0.005 0.085 0.045" rgba="0.6 0.4 0.25 1"/>
        <geom type="box" pos="0.64 -0.30 0.01" size="0.08 0.08 0.005" rgba="0.6 0.4 0.25 1"/>
        <geom type="cylinder" fromto="0.50 -0.34 0.06 0.555 -0.34 0.06" size="0.005" rgba="0.3 0.3 0.3 1"/>
        <geom type="cylinder" fromto="0.50 -0.26 0.06 0.555 -0.26 0.06" size="0.005" rgba="0.3 0.3 0.3 1"/>
        <geom name="drawer_handle" type="capsule" fromto="0.50 -0.35 0.06 0.50 -0.25 0.06" size="0.008"
              rgba="0.3 0.3 0.3 1"/>
      </body>

      <!-- Sliding door on a shelf rail at z = 0.2: slides along y, 0.56 m; its knob is pushed sideways. -->
      <geom type="box" pos="0.66 0 0.17" size="0.06 0.36 0.005" rgba="0.45 0.3 0.2 0.4"/>
      <site name="slider_ref" pos="0.60 -0.28 0.20" size="0.004" rgba="0 1 1 1"/>
      <body name="slider">
        <inertial pos="0.63 -0.28 0.22" mass="0.5" diaginertia="0.005 0.005 0.005"/>
        <joint name="slider" class="fixture" axis="0 1 0" range="0 0.56"/>
        <geom type="box" pos="0.63 -0.28 0.24" size="0.015 0.12 0.065" rgba="0.55 0.55 0.6 0.8"/>
        <geom name="slider_knob" type="cylinder" pos="0.60 -0.28 0.20" size="0.012 0.025" rgba="0.3 0.3 0.3 1"/>
      </body>

      <!-- Switch for the lightbulb: a knob sliding along x, 8 cm; the bulb is on past the midpoint. -->
      <geom type="box" pos="0.52 0.30 0.005" size="0.07 0.025 0.005" rgba="0.3 0.3 0.3 1"/>
      <geom name="lightbulb" type="sphere" pos="0.66 0.30 0.10" size="0.025" rgba="1 1 0.6 0.6"/>
      <site name="switch_ref" pos="0.48 0.30 0.04" size="0.004" rgba="0 1 1 1"/>
      <body name="switch">
        <inertial pos="0.48 0.30 0.04" mass="0.05" diaginertia="1e-4 1e-4 1e-4"/>
        <joint name="switch" class="fixture" axis="1 0 0" range="0 0.08"/>
        <geom name="switch_knob" type="box" pos="0.48 0.30 0.04" size="0.01 0.02 0.02" rgba="0.9 0.9 0.2 1"/>
        <geom type="cylinder" fromto="0.48 0.30 0.02 0.48 0.30 0.005" size="0.004" rgba="0.3 0.3 0.3 1"/>
      </body>

      <!-- Push button for the green LED: spring-loaded vertical slide, 1.5 cm of travel. -->
      <geom type="cylinder" pos="0.36 0.30 0.01" size="0.03 0.01" rgba="0.3 0.3 0.3 1"/>
      <geom name="led" type="sphere" pos="0.36 0.36 0.02" size="0.01" rgba="0.2 0.9 0.2 0.6"/>
      <site name="button_ref" pos="0.36 0.30 0.04" size="0.004" rgba="0 1 1 1"/>
      <body name="button">
        <inertial pos="0.36 0.30 0.03" mass="0.02" diaginertia="1e-5 1e-5 1e-5"/>
        <joint name="button" type="slide" axis="0 0 1" range="-0.015 0" stiffness="300" springref="0.01"
               damping="2" armature="0.01"/>
        <geom name="button_cap" type="cylinder" pos="0.36 0.30 0.03" size="0.022 0.01" rgba="0.1 0.6 0.1 1"/>
      </body>
    </body>

    <!-- Blocks, 5 cm cubes (the fingers close along x); their starts are set per episode. -->
    <body name="red_block" pos="0.42 0.02 0.025">
      <freejoint name="red_block"/>
      <geom name="red_block" class="block" rgba="0.85 0.1 0.1 1"/>
    </body>
    <body name="pink_block" pos="0.50 -0.12 0.025">
      <freejoint name="pink_block"/>
      <geom name="pink_block" class="block" rgba="1 0.55 0.75 1"/>
    </body>
    <body name="blue_block" pos="0.34 0.14 0.025">
      <freejoint name="blue_block"/>
      <geom name="blue_block" class="block" rgba="0.15 0.3 0.9 1"/>
    </body>
  </worldbody>

  <contact>
    <pair geom1="red_block" geom2="table"/>
    <pair geom1="red_block" geom2="pad_left" condim="4" friction="2 2 0.02 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="red_block" geom2="pad_right" condim="4" friction="2 2 0.02 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="pink_block" geom2="table"/>
    <pair geom1="pink_block" geom2="pad_left" condim="4" friction="2 2 0.02 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="pink_block" geom2="pad_right" condim="4" friction="2 2 0.02 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="blue_block" geom2="table"/>
    <pair geom1="blue_block" geom2="pad_left" condim="4" friction="2 2 0.02 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="blue_block" geom2="pad_right" condim="4" friction="2 2 0.02 0.0001 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <pair geom1="drawer_handle" geom2="pad_left" friction="0.3 0.3 0.005 0.0001 0.0001"/>
    <pair geom1="drawer_handle" geom2="pad_right" friction="0.3 0.3 0.005 0.0001 0.0001"/>
    <pair geom1="slider_knob" geom2="pad_left" friction="0.3 0.3 0.005 0.0001 0.0001"/>
    <pair geom1="slider_knob" geom2="pad_right" friction="0.3 0.3 0.005 0.0001 0.0001"/>
    <pair geom1="switch_knob" geom2="pad_left" friction="0.3 0.3 0.005 0.0001 0.0001"/>
    <pair geom1="switch_knob" geom2="pad_right" friction="0.3 0.3 0.005 0.0001 0.0001"/>
    <pair geom1="button_cap" geom2="pad_left" friction="0.3 0.3 0.005 0.0001 0.0001"/>
    <pair geom1="button_cap" geom2="pad_right" friction="0.3 0.3 0.005 0.0001 0.0001"/>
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
    <jointpos name="finger_left" joint="finger_left"/>
    <jointpos name="finger_right" joint="finger_right"/>
    <framepos name="red_pos" objtype="body" objname="red_block"/>
    <framepos name="pink_pos" objtype="body" objname="pink_block"/>
    <framepos name="blue_pos" objtype="body" objname="blue_block"/>
    <framepos name="drawer_ref" objtype="site" objname="drawer_ref"/>
    <framepos name="slider_ref" objtype="site" objname="slider_ref"/>
    <framepos name="button_ref" objtype="site" objname="button_ref"/>
    <framepos name="switch_ref" objtype="site" objname="switch_ref"/>
    <framelinvel name="red_vel" objtype="body" objname="red_block"/>
    <framelinvel name="pink_vel" objtype="body" objname="pink_block"/>
    <framelinvel name="blue_vel" objtype="body" objname="blue_block"/>
    <framelinvel name="drawer_vel" objtype="body" objname="drawer"/>
    <framelinvel name="slider_vel" objtype="body" objname="slider"/>
    <framelinvel name="button_vel" objtype="body" objname="button"/>
    <framelinvel name="switch_vel" objtype="body" objname="switch"/>
    <jointpos name="drawer" joint="drawer"/>
    <jointpos name="slider" joint="slider"/>
    <jointpos name="switch" joint="switch"/>
    <jointpos name="button" joint="button"/>
  </sensor>

  <keyframe>
    <!-- arm, fingers, desk_x, desk_y, drawer, slider, switch, button, three blocks -->
    <key name="home" qpos="0 0 0 -1.5708 0 1.5708 -0.7854 0.04 0.04  0 0  0 0.1 0.01 0
                           0.42 0.02 0.025 1 0 0 0  0.50 -0.12 0.025 1 0 0 0  0.34 0.14 0.025 1 0 0 0"
         mpos="0.45 0 0.45" mquat="0 0.7071068 0.7071068 0" ctrl="0.04 0.04"/>
  </keyframe>
</mujoco>
