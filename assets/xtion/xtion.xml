<!--
  ASUS Xtion PRO LIVE depth camera with its mounting bracket, authored for regassist from
  primitive geoms (Menagerie style).

  Sources of the numbers:
  - [ASUS] ASUS Xtion PRO LIVE specification as restated in /work/shared/DESIGN.md §5 (and in the
    project brief): FOV 58° H × 45° V; depth 640×480 at 30 Hz, 320×240 at 60 Hz; working range
    0.8–3.5 m; structured light with a ~75 mm projector–camera baseline; housing about
    180 × 35 × 50 mm (W × D × H, approximate); mass about 0.17 kg (approximate). The numbers the
    software uses (modes, rate, range, baseline) live in sim/robots.py (XTION); only the
    geometry and the vertical FOV are here.
  - [BRKT] Bracket: a 60 × 50 × 25 mm aluminium block of 0.05 kg (CHOSEN, plausible for a
    machined adapter), so the body weighs 0.22 kg.
  - [BOX] Inertia ESTIMATED from two solid boxes (housing 0.17 kg, bracket 0.05 kg), each
    I = m/12 (b² + c²) etc., combined about the joint centre of mass with the parallel-axis rule.
  - [CAM] Camera pose CHOSEN: the depth (IR) camera sits 0.05 m along mount x from the housing
    centre (inside the 75 mm baseline to the projector, which is on the other side) and on the
    housing's front face, 0.06 m along mount z. This makes the hand-eye transform T_E_C a
    non-trivial, known ground truth.

  Frames: the body `xtion` frame is the mounting frame. It is meant to be attached at the iiwa
  `flange` site, so +z points out of the flange, toward the scene. MuJoCo cameras look along their
  own -z with +y up in the image, so the camera `depth` is the mount frame turned 180° about x
  (quat 0 1 0 0): optical axis = mount +z, image x = mount +x, image up = mount -y.
  fovy = 45° is the vertical FOV [ASUS]; at 640×480 it gives a horizontal FOV of
  2 atan(4/3 tan 22.5°) = 57.8° ≈ 58° [ASUS].
  gravcomp="1": the camera's weight is entered in the robot controller's load data, as one does
  for a real iiwa tool, so once attached it is compensated through the arm's actuators.
-->
<mujoco model="xtion">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="xtion">
      <default class="visual">
        <geom group="2" contype="0" conaffinity="0" density="0" material="xtion_black"/>
        <default class="visual_bracket">
          <geom material="xtion_aluminium"/>
        </default>
        <default class="visual_lens">
          <geom material="xtion_lens"/>
        </default>
      </default>
      <default class="collision">
        <geom group="3" density="0" rgba="0.5 0.5 0.5 0.4"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="xtion_black" rgba="0.08 0.08 0.08 1"/>
    <material name="xtion_aluminium" rgba="0.7 0.7 0.72 1"/>
    <material name="xtion_lens" rgba="0.15 0.15 0.3 1"/>
  </asset>

  <worldbody>
    <body name="xtion" childclass="xtion" gravcomp="1">
      <!-- [BOX]: 0.22 kg, centre of mass 0.0357 m along mount z. -->
      <inertial pos="0 0 0.03568" mass="0.22" diaginertia="0.0001006 0.0005287 0.0005198"/>
      <!-- Bracket [BRKT], z 0 … 0.025 m. -->
      <geom name="bracket" class="visual_bracket" type="box" size="0.03 0.025 0.0125"
        pos="0 0 0.0125"/>
      <geom class="collision" type="box" size="0.03 0.025 0.0125" pos="0 0 0.0125"/>
      <!-- Housing [ASUS] 180 (x) × 50 (y, height) × 35 (z, depth) mm, z 0.025 … 0.06 m. -->
      <geom name="housing" class="visual" type="box" size="0.09 0.025 0.0175" pos="0 0 0.0425"/>
      <geom class="collision" type="box" size="0.09 0.025 0.0175" pos="0 0 0.0425"/>
      <!-- Lens windows on the front face: IR camera (+x) and projector (75 mm away [ASUS]). -->
      <geom class="visual_lens" type="cylinder" size="0.006 0.001" pos="0.05 0 0.0595"/>
      <geom class="visual_lens" type="cylinder" size="0.006 0.001" pos="-0.025 0 0.0595"/>
      <!-- Depth camera [CAM]: optical axis (camera -z) along mount +z. -->
      <camera name="depth" pos="0.05 0 0.06" quat="0 1 0 0" fovy="45" resolution="640 480"/>
    </body>
  </worldbody>
</mujoco>
