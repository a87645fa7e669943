<!-- rotate_cross: turn a valve-like cross about its vertical hinge through sustained contact.
     The valve's base is a mocap body, so each world places it at its own initial position. -->
<mujoco model="rotate_cross">
  <include file="scene.xml"/>
  <worldbody>
    <body name="valve_base" mocap="true" pos="0.45 0 0">
      <geom name="valve_post" class="fixture" type="cylinder" size="0.015 0.03" pos="0 0 0.03" rgba="0.35 0.35 0.38 1"/>
      <body name="cross" pos="0 0 0.075">
        <joint name="cross_hinge" type="hinge" axis="0 0 1" damping="0.02" frictionloss="0.01" armature="0.0005"/>
        <geom name="cross_hub" class="object" type="cylinder" size="0.02 0.015" mass="0.05" rgba="0.95 0.55 0.1 1"/>
        <geom name="cross_bar_x" class="object" type="box" size="0.08 0.012 0.012" mass="0.05" rgba="0.95 0.55 0.1 1"/>
        <geom name="cross_bar_y" class="object" type="box" size="0.012 0.08 0.012" mass="0.05" rgba="0.95 0.55 0.1 1"/>
      </body>
    </body>
  </worldbody>
</mujoco>
