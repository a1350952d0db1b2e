<!--
  Operating table for the lab experiment, authored for regassist from primitive geoms
  (Menagerie style).

  Numbers (all CHOSEN for this testbed, from the project brief, not a product datasheet):
  - top 0.5 m (x) × 1.2 m (y) × 0.05 m, upper surface at z = 0.78 m (a typical operating-table
    working height); four 0.05 m square legs inset 0.05 m from the corners of the top.
  - The table has no joint, so it is welded to its parent and its mass and inertia have no effect
    on the simulation; the inertial is nevertheless explicit: 50 kg (chosen), inertia of a solid
    box of the top's size, I = m/12 (b² + c²) etc.

  Frame: body `table` has its origin on the floor under the centre of the top, z up. Site
  `bone_mount` is at the centre of the top surface, (0, 0, 0.78), z up: the knee phantom is placed
  there.
-->
<mujoco model="table">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="table">
      <default class="visual">
        <geom group="2" contype="0" conaffinity="0" density="0" material="table_steel"/>
        <default class="visual_pad">
          <geom material="table_pad"/>
        </default>
      </default>
      <default class="collision">
        <geom group="3" density="0" rgba="0.4 0.4 0.4 0.4"/>
      </default>
      <site group="4" rgba="0 1 0 1" size="0.01"/>
    </default>
  </default>

  <asset>
    <material name="table_steel" rgba="0.75 0.77 0.8 1"/>
    <material name="table_pad" rgba="0.15 0.35 0.45 1"/>
  </asset>

  <worldbody>
    <body name="table" childclass="table">
      <inertial pos="0 0 0.755" mass="50" diaginertia="6.01 1.052 7.042"/>
      <!-- Top: centre 0.025 m below the 0.78 m surface. -->
      <geom name="top" class="visual_pad" type="box" size="0.25 0.6 0.025" pos="0 0 0.755"/>
      <geom class="collision" type="box" size="0.25 0.6 0.025" pos="0 0 0.755"/>
      <!-- Legs: floor to the underside of the top (0.73 m), centres 0.025 m + 0.05 m inset from
           the edges, i.e. x = ±0.175 m, y = ±0.525 m. -->
      <geom class="visual" type="box" size="0.025 0.025 0.365" pos="0.175 0.525 0.365"/>
      <geom class="visual" type="box" size="0.025 0.025 0.365" pos="-0.175 0.525 0.365"/>
      <geom class="visual" type="box" size="0.025 0.025 0.365" pos="0.175 -0.525 0.365"/>
      <geom class="visual" type="box" size="0.025 0.025 0.365" pos="-0.175 -0.525 0.365"/>
      <geom class="collision" type="box" size="0.025 0.025 0.365" pos="0.175 0.525 0.365"/>
      <geom class="collision" type="box" size="0.025 0.025 0.365" pos="-0.175 0.525 0.365"/>
      <geom class="collision" type="box" size="0.025 0.025 0.365" pos="0.175 -0.525 0.365"/>
      <geom class="collision" type="box" size="0.025 0.025 0.365" pos="-0.175 -0.525 0.365"/>
      <site name="bone_mount" pos="0 0 0.78"/>
    </body>
  </worldbody>
</mujoco>
