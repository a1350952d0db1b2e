<!--
  KUKA LBR iiwa 14 R820, authored for regassist from primitive geoms (Menagerie style).

  Sources of the numbers:
  - [D6] KUKA datasheet figures as restated in /work/shared/DESIGN.md §6: joint axes z,y,z,y,z,y,z;
    joint2 axis 0.36 m above the base, joint4 0.42 m above joint2, joint6 0.40 m above joint4,
    flange face 0.126 m above joint6; limits ±170/120/170/120/170/120/175 deg; max torques
    320/320/176/176/110/40/40 N·m; link masses 5.8/6.4/3.5/3.5/3.5/1.8/1.2 kg; home pose.
  - [SPLIT] Where along a link the next body frame starts does not change the kinematics (it is
    on the previous joint's axis). Chosen split 0.1575 + 0.2025 (base → joint2), 0.2045 + 0.2155
    (joint2 → joint4), 0.1845 + 0.2155 (joint4 → joint6), 0.081 + 0.045 (joint6 → flange), as in
    the widely used iiwa_stack / Menagerie descriptions (recalled, not checked against KUKA CAD).
  - [CYL] Inertias are ESTIMATED as solid cylinders about the centre of mass:
    Ixx = Iyy = m (3 r² + L²) / 12, Izz = m r² / 2, with the link's mass [D6] and the radius r and
    length L given per body. Centres of mass are placed on the link axis near mid-link (chosen).
  - [ARM] Armature is ESTIMATED as rotor inertia × gear ratio², assuming 160:1 harmonic drives and
    rotor inertias 1.5e-5 (joints 1–2), 1.2e-5 (3–4), 0.6e-5 (5), 0.4e-5 (6–7) kg·m².
    These are assumptions, not KUKA figures.
  - [FRIC] Viscous damping and Coulomb friction (frictionloss) are CHOSEN modest (a few tenths of a
    N·m) so the servos dominate; they are not identified values.
  - [SERVO] Position-servo gains are CHOSEN (see the actuator section) and checked by
    tests/test_assets.py: a 0.1 rad step overshoots < 10 % and a 0.5 rad/s ramp is tracked.
  - Base (link0) mass 4.2 kg is CHOSEN so the total is ≈ 29.9 kg, KUKA's quoted iiwa 14 weight
    (recalled, not in DESIGN.md, not checked); link0 is fixed, so its mass has no effect.

  Conventions: angles in radians (compiler angle="radian"). All body frames are identity-oriented
  at q = 0 (arm straight up), so every joint axis is a body-frame axis. Site `flange` sits on the
  flange face, z pointing out of the flange: at q = 0 it is at (0, 0, 1.306) with identity
  orientation. Gravity compensation (gravcomp="1" on link1..link7) is routed through the actuators
  (actuatorgravcomp="true"), as a real iiwa controller delivers it, so it shows in the actuator
  force and in the `torqueN` (jointactuatorfrc) sensors, and the joint-level actuatorfrcrange caps
  servo + gravity torque together at the KUKA limit. The scene sets the timestep (0.002 s,
  implicitfast); this file sets none.
-->
<mujoco model="iiwa14">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="iiwa14">
      <joint type="hinge" limited="true" actuatorgravcomp="true" actuatorfrclimited="true"/>
      <position ctrllimited="true" forcelimited="true"/>
      <site group="4" rgba="1 0 0 1" size="0.01"/>
      <default class="visual">
        <geom group="2" contype="0" conaffinity="0" density="0" material="iiwa_grey"/>
        <default class="visual_orange">
          <geom material="iiwa_orange"/>
        </default>
        <default class="visual_dark">
          <geom material="iiwa_dark"/>
        </default>
      </default>
      <default class="collision">
        <geom group="3" density="0" rgba="0.4 0.6 0.8 0.4"/>
      </default>
      <!-- Per-joint classes: range [D6], actuatorfrcrange = max torque [D6], armature [ARM],
           damping/frictionloss [FRIC]; the position servo of the same joint carries the same
           range as ctrlrange, the torque limit as forcerange, and kp/kv [SERVO]. -->
      <default class="j1">
        <joint axis="0 0 1" range="-2.967059728 2.967059728" actuatorfrcrange="-320 320"
          armature="0.38" damping="0.5" frictionloss="0.3"/>
        <position ctrlrange="-2.967059728 2.967059728" forcerange="-320 320" kp="16000" kv="451"/>
      </default>
      <default class="j2">
        <joint axis="0 1 0" range="-2.094395102 2.094395102" actuatorfrcrange="-320 320"
          armature="0.38" damping="0.5" frictionloss="0.3"/>
        <position ctrlrange="-2.094395102 2.094395102" forcerange="-320 320" kp="16000" kv="451"/>
      </default>
      <default class="j3">
        <joint axis="0 0 1" range="-2.967059728 2.967059728" actuatorfrcrange="-176 176"
          armature="0.31" damping="0.3" frictionloss="0.2"/>
        <position ctrlrange="-2.967059728 2.967059728" forcerange="-176 176" kp="4000" kv="108"/>
      </default>
      <default class="j4">
        <joint axis="0 1 0" range="-2.094395102 2.094395102" actuatorfrcrange="-176 176"
          armature="0.31" damping="0.3" frictionloss="0.2"/>
        <position ctrlrange="-2.094395102 2.094395102" forcerange="-176 176" kp="4000" kv="108"/>
      </default>
      <default class="j5">
        <joint axis="0 0 1" range="-2.967059728 2.967059728" actuatorfrcrange="-110 110"
          armature="0.15" damping="0.2" frictionloss="0.1"/>
        <position ctrlrange="-2.967059728 2.967059728" forcerange="-110 110" kp="600" kv="15.3"/>
      </default>
      <default class="j6">
        <joint axis="0 1 0" range="-2.094395102 2.094395102" actuatorfrcrange="-40 40"
          armature="0.10" damping="0.1" frictionloss="0.1"/>
        <position ctrlrange="-2.094395102 2.094395102" forcerange="-40 40" kp="400" kv="10.1"/>
      </default>
      <default class="j7">
        <joint axis="0 0 1" range="-3.054326191 3.054326191" actuatorfrcrange="-40 40"
          armature="0.10" damping="0.1" frictionloss="0.1"/>
        <position ctrlrange="-3.054326191 3.054326191" forcerange="-40 40" kp="300" kv="8.0"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="iiwa_grey" rgba="0.85 0.85 0.85 1"/>
    <material name="iiwa_orange" rgba="1.0 0.42 0.0 1"/>
    <material name="iiwa_dark" rgba="0.25 0.25 0.25 1"/>
  </asset>

  <worldbody>
    <!-- Base, fixed to its parent (world, or the attachment frame in a scene). -->
    <body name="link0" childclass="iiwa14">
      <!-- [CYL] r 0.09, L 0.1575, mass chosen (see header). -->
      <inertial pos="0 0 0.07" mass="4.2" diaginertia="0.01719 0.01719 0.01701"/>
      <geom class="visual_dark" type="cylinder" size="0.09 0.06" pos="0 0 0.06"/>
      <geom class="collision" type="cylinder" size="0.09 0.06" pos="0 0 0.06"/>

      <!-- link1: [SPLIT] 0.1575 m above the base; joint1 about z [D6]. -->
      <body name="link1" pos="0 0 0.1575" gravcomp="1">
        <!-- [D6] mass; [CYL] r 0.07, L 0.2025. -->
        <inertial pos="0 0 0.10" mass="5.8" diaginertia="0.02692 0.02692 0.01421"/>
        <joint name="joint1" class="j1"/>
        <geom class="visual" type="capsule" size="0.065" fromto="0 0 0.03 0 0 0.14"/>
        <geom class="visual_orange" type="cylinder" size="0.066 0.01" pos="0 0 0.0"/>
        <geom class="collision" type="capsule" size="0.065" fromto="0 0 0.03 0 0 0.14"/>

        <!-- link2: joint2 axis 0.36 m above the base [D6] (0.1575 + 0.2025); about y. -->
        <body name="link2" pos="0 0 0.2025" gravcomp="1">
          <!-- [D6] mass; [CYL] r 0.07, L 0.2045. -->
          <inertial pos="0 0 0.10" mass="6.4" diaginertia="0.03014 0.03014 0.01568"/>
          <joint name="joint2" class="j2"/>
          <geom class="visual_orange" type="cylinder" size="0.065 0.07" quat="0.7071068 0.7071068 0 0"/>
          <geom class="visual" type="capsule" size="0.065" fromto="0 0 0.03 0 0 0.15"/>
          <geom class="collision" type="capsule" size="0.065" fromto="0 0 0.03 0 0 0.15"/>

          <!-- link3: [SPLIT] 0.2045 m above joint2; joint3 about z. -->
          <body name="link3" pos="0 0 0.2045" gravcomp="1">
            <!-- [D6] mass; [CYL] r 0.065, L 0.2155. -->
            <inertial pos="0 0 0.11" mass="3.5" diaginertia="0.01724 0.01724 0.007394"/>
            <joint name="joint3" class="j3"/>
            <geom class="visual" type="capsule" size="0.06" fromto="0 0 0.04 0 0 0.17"/>
            <geom class="visual_orange" type="cylinder" size="0.061 0.01" pos="0 0 0.0"/>
            <geom class="collision" type="capsule" size="0.06" fromto="0 0 0.04 0 0 0.17"/>

            <!-- link4: joint4 axis 0.42 m above joint2 [D6] (0.2045 + 0.2155); about y. -->
            <body name="link4" pos="0 0 0.2155" gravcomp="1">
              <!-- [D6] mass; [CYL] r 0.065, L 0.1845. -->
              <inertial pos="0 0 0.09" mass="3.5" diaginertia="0.01363 0.01363 0.007394"/>
              <joint name="joint4" class="j4"/>
              <geom class="visual_orange" type="cylinder" size="0.06 0.065" quat="0.7071068 0.7071068 0 0"/>
              <geom class="visual" type="capsule" size="0.06" fromto="0 0 0.03 0 0 0.14"/>
              <geom class="collision" type="capsule" size="0.06" fromto="0 0 0.03 0 0 0.14"/>

              <!-- link5: [SPLIT] 0.1845 m above joint4; joint5 about z. -->
              <body name="link5" pos="0 0 0.1845" gravcomp="1">
                <!-- [D6] mass; [CYL] r 0.06, L 0.2155. -->
                <inertial pos="0 0 0.10" mass="3.5" diaginertia="0.0167 0.0167 0.0063"/>
                <joint name="joint5" class="j5"/>
                <geom class="visual" type="capsule" size="0.055" fromto="0 0 0.04 0 0 0.17"/>
                <geom class="visual_orange" type="cylinder" size="0.056 0.01" pos="0 0 0.0"/>
                <geom class="collision" type="capsule" size="0.055" fromto="0 0 0.04 0 0 0.17"/>

                <!-- link6: joint6 axis 0.40 m above joint4 [D6] (0.1845 + 0.2155); about y. -->
                <body name="link6" pos="0 0 0.2155" gravcomp="1">
                  <!-- [D6] mass; [CYL] r 0.06, L 0.12 (the wrist housing around joint6). -->
                  <inertial pos="0 0 0.01" mass="1.8" diaginertia="0.00378 0.00378 0.00324"/>
                  <joint name="joint6" class="j6"/>
                  <geom class="visual_orange" type="cylinder" size="0.06 0.06" quat="0.7071068 0.7071068 0 0"/>
                  <geom class="collision" type="sphere" size="0.065"/>

                  <!-- link7: [SPLIT] 0.081 m above joint6; joint7 about z. -->
                  <body name="link7" pos="0 0 0.081" gravcomp="1">
                    <!-- [D6] mass; [CYL] r 0.05, L 0.06. -->
                    <inertial pos="0 0 0.02" mass="1.2" diaginertia="0.00111 0.00111 0.0015"/>
                    <joint name="joint7" class="j7"/>
                    <geom class="visual_dark" type="cylinder" size="0.045 0.02" pos="0 0 0.025"/>
                    <geom class="collision" type="cylinder" size="0.045 0.02" pos="0 0 0.025"/>
                    <!-- Flange face 0.126 m above joint6 [D6] (0.081 + 0.045); z out of the flange. -->
                    <site name="flange" pos="0 0 0.045"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- link0 is welded to the world, and MuJoCo does not filter contacts between a child and a
       body welded to the world, so the base/link1 housings (which touch at the joint1 bearing)
       are excluded explicitly. -->
  <contact>
    <exclude body1="link0" body2="link1"/>
  </contact>

  <!-- Position servos, one per joint [SERVO]. ctrlrange = joint range and forcerange = KUKA max
       torque [D6] (in the joint classes above). Gains CHOSEN:
       - design inertia M_d = 6.5, 6.5, 1.5, 1.5, 0.2, 0.13, 0.11 kg·m²: the largest diagonal
         joint-space inertia M_jj found with mj_fullM over 2000 seeded random configurations
         (measured 5.79, 5.78, 1.27, 1.26, 0.174, 0.117, 0.102, armature included), rounded up
         10–20 % to cover the ~0.2 kg camera on the flange;
       - kp ≈ M_d × (50 rad/s)², rounded (natural frequencies 50–56 rad/s);
       - kv = 2 × 0.7 × sqrt(kp M_d): damping ratio >= 0.7 at the largest inertia (more elsewhere),
         so a step overshoots < 5 % and a ramp lags by v kv / kp ≈ 0.014 rad at 0.5 rad/s.
       tests/test_assets.py re-measures M_jj, the step and the ramp. -->
  <actuator>
    <position name="actuator1" joint="joint1" class="j1"/>
    <position name="actuator2" joint="joint2" class="j2"/>
    <position name="actuator3" joint="joint3" class="j3"/>
    <position name="actuator4" joint="joint4" class="j4"/>
    <position name="actuator5" joint="joint5" class="j5"/>
    <position name="actuator6" joint="joint6" class="j6"/>
    <position name="actuator7" joint="joint7" class="j7"/>
  </actuator>

  <!-- Joint torque sensors: actuator torque at each joint (servo + gravity compensation). -->
  <sensor>
    <jointactuatorfrc name="torque1" joint="joint1"/>
    <jointactuatorfrc name="torque2" joint="joint2"/>
    <jointactuatorfrc name="torque3" joint="joint3"/>
    <jointactuatorfrc name="torque4" joint="joint4"/>
    <jointactuatorfrc name="torque5" joint="joint5"/>
    <jointactuatorfrc name="torque6" joint="joint6"/>
    <jointactuatorfrc name="torque7" joint="joint7"/>
  </sensor>

  <!-- Home [D6]: q = [0, 45, 0, -90, 0, 0, 0] deg; servo targets equal to the pose. -->
  <keyframe>
    <key name="home" qpos="0 0.7853981634 0 -1.570796327 0 0 0"
      ctrl="0 0.7853981634 0 -1.570796327 0 0 0"/>
  </keyframe>
</mujoco>
