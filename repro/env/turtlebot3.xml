<mujoco model="turtlebot3_navigation">
  <!-- TurtleBot3 Burger-sized differential drive in the ROBOTIS stage-1 arena.
       Stage obstacles are appended by navigation.py at the OBSTACLES marker. -->
  <compiler angle="radian" autolimits="true"/>
  <!-- 10 ms steps: 20 substeps per 0.2 s control step. implicitfast treats the wheel
       servos' damping implicitly; impratio 10 stiffens friction so wheels do not creep
       sideways in turns (yaw rates track to <0.1%). -->
  <option timestep="0.01" integrator="implicitfast" impratio="10"/>

  <visual>
    <global offwidth="640" offheight="640"/>
    <quality shadowsize="0"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.80 0.80 0.80" rgb2="0.70 0.70 0.70"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="wall" rgba="0.45 0.45 0.50 1"/>
    <material name="obstacle" rgba="0.20 0.35 0.70 1"/>
    <material name="chassis" rgba="0.15 0.15 0.15 1"/>
    <material name="wheel" rgba="0.05 0.05 0.05 1"/>
  </asset>

  <default>
    <!-- Environment geoms (contype 1, conaffinity 0) never collide with each other;
         robot geoms (contype 0, conaffinity 1) collide only with the environment. -->
    <default class="env">
      <geom contype="1" conaffinity="0" condim="3" friction="1 0.005 0.0001"/>
    </default>
    <default class="robot">
      <geom contype="0" conaffinity="1" condim="3" friction="1 0.005 0.0001"/>
      <!-- Armature keeps random action switches from producing mjWARN_BADQACC. -->
      <joint armature="0.01" damping="0"/>
      <site type="sphere" size="0.004" rgba="1 0.2 0.2 0.5" group="4"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" pos="0 0 6" dir="0 0 -1" directional="true"/>
    <camera name="top" pos="0 0 5.6" xyaxes="1 0 0 0 1 0" fovy="45"/>
    <geom name="floor" class="env" type="plane" size="2.1 2.1 0.1" material="floor"/>
    <!-- Walls 0.15 m thick centred at +-1.925: free space is [-1.85, 1.85]^2. -->
    <geom name="wall_px" class="env" type="box" pos=" 1.925 0 0.25" size="0.075 2.0 0.25" material="wall"/>
    <geom name="wall_nx" class="env" type="box" pos="-1.925 0 0.25" size="0.075 2.0 0.25" material="wall"/>
    <geom name="wall_py" class="env" type="box" pos="0  1.925 0.25" size="2.0 0.075 0.25" material="wall"/>
    <geom name="wall_ny" class="env" type="box" pos="0 -1.925 0.25" size="2.0 0.075 0.25" material="wall"/>

    <!-- Goal marker: a site on a mocap body, so rangefinders never see it and its
         position is part of the integration state. -->
    <body name="goal" mocap="true" pos="0.6 0 0">
      <site name="goal" type="box" size="0.08 0.08 0.002" rgba="0.9 0.1 0.1 1"/>
    </body>

    <!-- The body frame sits on the wheel axle midpoint (ROS base_footprint in x, y). -->
    <body name="base" childclass="robot" pos="0 0 0.033">
      <freejoint name="root"/>
      <geom name="chassis" type="box" pos="-0.032 0 0.047" size="0.07 0.07 0.0715" mass="0.83"
            material="chassis"/>
      <geom name="lidar_head" type="cylinder" pos="-0.032 0 0.139" size="0.035 0.02" mass="0.114"
            contype="0" conaffinity="0" rgba="0.3 0.3 0.3 1"/>
      <!-- Frictionless ball caster: it only carries weight, so wheel speeds alone set motion. -->
      <!-- priority makes the caster's condim 1 win over the floor's condim 3. -->
      <geom name="caster" type="sphere" pos="-0.081 0 -0.023" size="0.01" mass="0.01" condim="1"
            priority="1" rgba="0.5 0.5 0.5 1"/>
      <body name="wheel_left" pos="0 0.08 0">
        <joint name="wheel_left" type="hinge" axis="0 1 0"/>
        <!-- A thin ellipsoid rather than a cylinder: one contact point on the wheel's
             mid-plane, so the track is exactly 0.160 m (cylinder edge contacts scrub). -->
        <geom name="wheel_left" type="ellipsoid" size="0.033 0.009 0.033" mass="0.0285"
              material="wheel"/>
      </body>
      <body name="wheel_right" pos="0 -0.08 0">
        <joint name="wheel_right" type="hinge" axis="0 1 0"/>
        <geom name="wheel_right" type="ellipsoid" size="0.033 0.009 0.033" mass="0.0285"
              material="wheel"/>
      </body>
      <!-- LDS-01 mount: x = -0.032, 0.182 m above ground. Beam k points k*15 deg CCW. -->
      <site name="lidar" pos="-0.032 0 0.149"/>
      <site name="lidar_00" pos="-0.032 0 0.149" zaxis="1.0 0.0 0"/>
      <site name="lidar_01" pos="-0.032 0 0.149" zaxis="0.9659258263 0.2588190451 0"/>
      <site name="lidar_02" pos="-0.032 0 0.149" zaxis="0.8660254038 0.5 0"/>
      <site name="lidar_03" pos="-0.032 0 0.149" zaxis="0.7071067812 0.7071067812 0"/>
      <site name="lidar_04" pos="-0.032 0 0.149" zaxis="0.5 0.8660254038 0"/>
      <site name="lidar_05" pos="-0.032 0 0.149" zaxis="0.2588190451 0.9659258263 0"/>
      <site name="lidar_06" pos="-0.032 0 0.149" zaxis="0.0 1.0 0"/>
      <site name="lidar_07" pos="-0.032 0 0.149" zaxis="-0.2588190451 0.9659258263 0"/>
      <site name="lidar_08" pos="-0.032 0 0.149" zaxis="-0.5 0.8660254038 0"/>
      <site name="lidar_09" pos="-0.032 0 0.149" zaxis="-0.7071067812 0.7071067812 0"/>
      <site name="lidar_10" pos="-0.032 0 0.149" zaxis="-0.8660254038 0.5 0"/>
      <site name="lidar_11" pos="-0.032 0 0.149" zaxis="-0.9659258263 0.2588190451 0"/>
      <site name="lidar_12" pos="-0.032 0 0.149" zaxis="-1.0 0.0 0"/>
      <site name="lidar_13" pos="-0.032 0 0.149" zaxis="-0.9659258263 -0.2588190451 0"/>
      <site name="lidar_14" pos="-0.032 0 0.149" zaxis="-0.8660254038 -0.5 0"/>
      <site name="lidar_15" pos="-0.032 0 0.149" zaxis="-0.7071067812 -0.7071067812 0"/>
      <site name="lidar_16" pos="-0.032 0 0.149" zaxis="-0.5 -0.8660254038 0"/>
      <site name="lidar_17" pos="-0.032 0 0.149" zaxis="-0.2588190451 -0.9659258263 0"/>
      <site name="lidar_18" pos="-0.032 0 0.149" zaxis="0.0 -1.0 0"/>
      <site name="lidar_19" pos="-0.032 0 0.149" zaxis="0.2588190451 -0.9659258263 0"/>
      <site name="lidar_20" pos="-0.032 0 0.149" zaxis="0.5 -0.8660254038 0"/>
      <site name="lidar_21" pos="-0.032 0 0.149" zaxis="0.7071067812 -0.7071067812 0"/>
      <site name="lidar_22" pos="-0.032 0 0.149" zaxis="0.8660254038 -0.5 0"/>
      <site name="lidar_23" pos="-0.032 0 0.149" zaxis="0.9659258263 -0.2588190451 0"/>
    </body>

    <!-- OBSTACLES -->
  </worldbody>

  <actuator>
    <!-- Wheel velocity servos (rad/s). With the 0.01 armature kv = 0.5 gives a ~20 ms
         response: fast enough that a new action takes >90% effect in its first 0.2 s,
         slow enough that the tyres rarely slip (odometry drift ~3 cm per 50 s of random
         switching; kv = 1 doubled it). -->
    <velocity name="wheel_left" joint="wheel_left" kv="0.5" ctrlrange="-12 12"/>
    <velocity name="wheel_right" joint="wheel_right" kv="0.5" ctrlrange="-12 12"/>
  </actuator>

  <sensor>
    <rangefinder name="lidar_00" site="lidar_00" cutoff="3.5"/>
    <rangefinder name="lidar_01" site="lidar_01" cutoff="3.5"/>
    <rangefinder name="lidar_02" site="lidar_02" cutoff="3.5"/>
    <rangefinder name="lidar_03" site="lidar_03" cutoff="3.5"/>
    <rangefinder name="lidar_04" site="lidar_04" cutoff="3.5"/>
    <rangefinder name="lidar_05" site="lidar_05" cutoff="3.5"/>
    <rangefinder name="lidar_06" site="lidar_06" cutoff="3.5"/>
    <rangefinder name="lidar_07" site="lidar_07" cutoff="3.5"/>
    <rangefinder name="lidar_08" site="lidar_08" cutoff="3.5"/>
    <rangefinder name="lidar_09" site="lidar_09" cutoff="3.5"/>
    <rangefinder name="lidar_10" site="lidar_10" cutoff="3.5"/>
    <rangefinder name="lidar_11" site="lidar_11" cutoff="3.5"/>
    <rangefinder name="lidar_12" site="lidar_12" cutoff="3.5"/>
    <rangefinder name="lidar_13" site="lidar_13" cutoff="3.5"/>
    <rangefinder name="lidar_14" site="lidar_14" cutoff="3.5"/>
    <rangefinder name="lidar_15" site="lidar_15" cutoff="3.5"/>
    <rangefinder name="lidar_16" site="lidar_16" cutoff="3.5"/>
    <rangefinder name="lidar_17" site="lidar_17" cutoff="3.5"/>
    <rangefinder name="lidar_18" site="lidar_18" cutoff="3.5"/>
    <rangefinder name="lidar_19" site="lidar_19" cutoff="3.5"/>
    <rangefinder name="lidar_20" site="lidar_20" cutoff="3.5"/>
    <rangefinder name="lidar_21" site="lidar_21" cutoff="3.5"/>
    <rangefinder name="lidar_22" site="lidar_22" cutoff="3.5"/>
    <rangefinder name="lidar_23" site="lidar_23" cutoff="3.5"/>
  </sensor>
</mujoco>
