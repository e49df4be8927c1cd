<!-- A three-joint finger pressing a free box on a plane, for MuJoCo: record.py records it through vtp's
     DatasetWriter. The finger hangs from a fixed base and swings in the x-z plane; each hinge is driven by a
     torque motor whose control is a normalised torque in [-1, 1]. A touch sensor on each link reads the normal
     force of the contacts inside its site (N), and a fixed camera looks at the plane of motion from the side.
     Hanging straight, the finger would reach below the floor: at rest it lies bent on it. -->
<mujoco model="mujoco finger">
  <compiler angle="radian" autolimits="true"/>
  <!-- physics at 500 Hz; record.py steps it 10 times per action (50 Hz control) -->
  <option timestep="0.002" integrator="implicitfast"/>

  <!-- offscreen rendering at the camera's 64x64: a larger buffer only costs time -->
  <visual>
    <global offwidth="64" offheight="64"/>
    <quality shadowsize="0"/>
  </visual>

  <default>
    <joint type="hinge" axis="0 1 0" range="-1.8 1.8" damping="0.01" armature="0.0005"/>
    <geom friction="0.8 0.01 0.001" condim="3"/>
    <!-- a touch sensor sums the normal forces of the contacts inside its site: a capsule wider than the link -->
    <site type="capsule" size="0.017" rgba="0 0 0 0"/>
    <motor ctrlrange="-1 1"/>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="64" height="64"
             rgb1="0.75 0.75 0.72" rgb2="0.55 0.55 0.52"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <light pos="0 -0.6 0.8" dir="0 0.6 -0.8" directional="true"/>
    <geom name="floor" type="plane" size="0.6 0.6 0.01" material="floor"/>
    <geom name="base" type="box" pos="0 0 0.212" size="0.02 0.02 0.012" rgba="0.3 0.3 0.3 1"
          contype="0" conaffinity="0"/>

    <body name="link1" pos="0 0 0.2">
      <joint name="j1"/>
      <geom name="link1" type="capsule" fromto="0 0 0 0 0 -0.09" size="0.012" rgba="0.9 0.55 0.2 1"/>
      <site name="link1" fromto="0 0 0 0 0 -0.09"/>
      <body name="link2" pos="0 0 -0.09">
        <joint name="j2"/>
        <geom name="link2" type="capsule" fromto="0 0 0 0 0 -0.09" size="0.012" rgba="0.95 0.7 0.3 1"/>
        <site name="link2" fromto="0 0 0 0 0 -0.09"/>
        <body name="link3" pos="0 0 -0.09">
          <joint name="j3"/>
          <geom name="link3" type="capsule" fromto="0 0 0 0 0 -0.08" size="0.012" rgba="1 0.85 0.45 1"/>
          <site name="link3" fromto="0 0 0 0 0 -0.08"/>
        </body>
      </body>
    </body>

    <!-- record.py places the box at the start of each episode -->
    <body name="box" pos="0.1 0 0.035">
      <freejoint name="box"/>
      <geom name="box" type="box" size="0.035 0.035 0.035" mass="0.2" rgba="0.2 0.4 0.9 1"/>
    </body>

    <camera name="side" pos="0 -0.5 0.15" xyaxes="1 0 0 0 0.2 1" fovy="50"/>
  </worldbody>

  <actuator>
    <motor name="motor1" joint="j1" gear="0.25"/>
    <motor name="motor2" joint="j2" gear="0.12"/>
    <motor name="motor3" joint="j3" gear="0.05"/>
  </actuator>

  <sensor>
    <touch name="touch1" site="link1"/>
    <touch name="touch2" site="link2"/>
    <touch name="touch3" site="link3"/>
  </sensor>
</mujoco>
