<!-- The shared workspace: table, lights, the two cameras and the robot. Task files include it. -->
<mujoco model="rgbs_scene">
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <global offwidth="640" offheight="640"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <default>
    <default class="object">
      <geom contype="1" conaffinity="7" group="2" friction="1.0 0.02 0.001" solref="0.01 1"
            solimp="0.9 0.95 0.001"/>
    </default>
    <default class="fixture">
      <geom contype="1" conaffinity="3" group="2" friction="0.6 0.02 0.001" density="0"/>
    </default>
    <default class="decal">
      <geom contype="0" conaffinity="0" group="2" density="0"/>
    </default>
  </default>

  <include file="xarm6_leap.xml"/>

  <worldbody>
    <light name="key" pos="0.6 -0.4 1.6" dir="-0.1 0.25 -1" diffuse="0.55 0.55 0.55" castshadow="false"/>
    <light name="fill" pos="0.2 0.6 1.4" dir="0.15 -0.4 -1" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <!-- Table top at z = 0: the robot stands on it. -->
    <geom name="table" class="fixture" type="box" size="0.7 0.6 0.02" pos="0.45 0 -0.02" rgba="0.62 0.58 0.52 1"/>
    <!-- Calibration fiducial: a yellow sphere at a known world point, seen by both cameras; the
         tests check that its projection through the exposed K, R, t lands on its rendered pixels. -->
    <geom name="fiducial" class="decal" type="sphere" size="0.012" pos="0.62 -0.20 0.012" rgba="1 0.9 0 1"/>
    <geom name="floor" class="decal" type="plane" size="3 3 0.1" pos="0 0 -0.75" rgba="0.3 0.32 0.35 1"/>
    <!-- Square 224 x 224 views with a 42 deg vertical field of view: a RealSense D435 colour
         stream (69 x 42 deg) centre-cropped to a square. MuJoCo cameras look along -z, +y up. -->
    <camera name="front" pos="1.15 0 0.62" xyaxes="0 1 0 -0.61080 0 0.79178" fovy="42" resolution="224 224"/>
    <camera name="side" pos="0.45 -0.80 0.55" xyaxes="1 0 0 0 0.50655 0.86221" fovy="42" resolution="224 224"/>
  </worldbody>
</mujoco>
