<!-- pick_place: grasp a 5 cm cube, lift it and drop it into the target bin. -->
<mujoco model="pick_place">
  <include file="scene.xml"/>
  <worldbody>
    <body name="cube" pos="0.45 0 0.025">
      <freejoint name="cube_free"/>
      <geom name="cube_geom" class="object" type="box" size="0.025 0.025 0.025" mass="0.08" rgba="0.85 0.15 0.12 1"/>
    </body>
    <!-- Target bin: 14 x 14 cm floor, 3 cm walls. -->
    <body name="target" pos="0.45 0.26 0">
      <geom name="target_floor" class="decal" type="box" size="0.07 0.07 0.001" pos="0 0 0.001" rgba="0.2 0.7 0.3 1"/>
      <geom name="target_wall_px" class="fixture" type="box" size="0.004 0.074 0.015" pos="0.074 0 0.015" rgba="0.15 0.5 0.2 1"/>
      <geom name="target_wall_nx" class="fixture" type="box" size="0.004 0.074 0.015" pos="-0.074 0 0.015" rgba="0.15 0.5 0.2 1"/>
      <geom name="target_wall_py" class="fixture" type="box" size="0.07 0.004 0.015" pos="0 0.074 0.015" rgba="0.15 0.5 0.2 1"/>
      <geom name="target_wall_ny" class="fixture" type="box" size="0.07 0.004 0.015" pos="0 -0.074 0.015" rgba="0.15 0.5 0.2 1"/>
    </body>
  </worldbody>
</mujoco>
