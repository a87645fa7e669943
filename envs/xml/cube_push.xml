<!-- cube_push: push a 5 cm cube along +y into a U-shaped slot open towards the robot's -y side. -->
<mujoco model="cube_push">
  <include file="scene.xml"/>
  <worldbody>
    <body name="cube" pos="0.45 -0.08 0.025">
      <freejoint name="cube_free"/>
      <geom name="cube_geom" class="object" type="box" size="0.025 0.025 0.025" mass="0.12" rgba="0.85 0.15 0.12 1"/>
    </body>
    <!-- Slot: inner width 7 cm (x), depth 7 cm (y), entrance at y = 0.09. -->
    <body name="target" pos="0.45 0.125 0">
      <geom name="slot_floor" class="decal" type="box" size="0.035 0.035 0.001" pos="0 0 0.001" rgba="0.2 0.35 0.8 1"/>
      <geom name="slot_wall_px" class="fixture" type="box" size="0.006 0.041 0.02" pos="0.041 0.006 0.02" rgba="0.15 0.25 0.65 1"/>
      <geom name="slot_wall_nx" class="fixture" type="box" size="0.006 0.041 0.02" pos="-0.041 0.006 0.02" rgba="0.15 0.25 0.65 1"/>
      <geom name="slot_back" class="fixture" type="box" size="0.047 0.006 0.02" pos="0 0.041 0.02" rgba="0.15 0.25 0.65 1"/>
    </body>
  </worldbody>
</mujoco>
