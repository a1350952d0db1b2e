<!--
  KUKA LWR4+, the obstacle arm of the lab experiment, authored for regassist from primitive geoms
  (Menagerie style).

  Sources of the numbers:
  - [D6] /work/shared/DESIGN.md §6: joint axes z,y,z,y,z,y,z; joint2 axis 0.31 m above the base,
    joint4 0.40 m above joint2, joint6 0.39 m above joint4, flange 0.078 m past joint6; limits
    ±170, ±120, ±170, ±120, ±170, ±120, ±170 deg.
  - [PUB] Max torques 176/176/100/100/100/38/38 N·m (and max speeds 110/110/128/128/204/184/184
    deg/s, which live in sim/robots.py): "KUKA LWR4+ public specification", recalled, NOT checked
    against a datasheet here.
  - [MASS] Link masses 2.7/2.7/2.5/2.4/1.7/1.8/0.3 kg (link1..link7) and base 1.9 kg are ESTIMATES
    in the range of community LWR4+ descriptions (recalled, not checked), chosen so base + links
    total 16.0 kg, the public LWR4+ weight figure (recalled, not checked); the 0.25 kg tool [TOOL]
    comes on top. link7 is only the flange disc, hence 0.3 kg.
  - [SPLIT] Where a body frame starts along a link does not change the kinematics. Chosen split:
    0.11 + 0.20 (base → joint2), 0.20 + 0.20 (joint2 → joint4), 0.20 + 0.19 (joint4 → joint6),
    0.04 + 0.038 (joint6 → flange).
  - [CYL] Inertias are ESTIMATED as solid cylinders about the centre of mass,
    Ixx = Iyy = m (3 r² + L²) / 12, Izz = m r² / 2, with r and L given per body; centres of mass
    on the link axis near mid-link (chosen).
  - [ARM] Armature ESTIMATED as rotor inertia × gear ratio², assuming 160:1 harmonic drives and
    rotor inertias 1.0e-5 (joints 1–2), 0.8e-5 (3–4), 0.5e-5 (5), 0.3e-5 (6–7) kg·m².
  - [FRIC] Viscous damping and frictionloss CHOSEN modest (tenths of N·m); not identified values.
  - [SERVO] Servo gains CHOSEN, checked by tests/test_assets.py (see the actuator section).
  - [TOOL] End-effector `ee`: a 0.015 m stem and a 0.04 m-radius sphere (chosen size of a
    hand-sized obstacle), 0.25 kg (ESTIMATE: ABS-like plastic, ~1000 kg/m³ × sphere volume
    0.268e-3 m³); inertia of a solid sphere 2/5 m r². Site `ee` at the sphere's far tip is the
    moving obstacle point.

  Conventions: angles in radians; all body frames identity-oriented at q = 0 (arm straight up);
  site `flange` on the flange face, z out of the flange, at (0, 0, 1.178) with identity orientation
  at q = 0. Gravity compensation through the actuators (gravcomp="1" on the moving bodies,
  actuatorgravcomp="true" on the joints), as on the iiwa. The scene sets the timestep.
-->
<mujoco model="lwr4">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="lwr4">
      <joint type="hinge" limited="true" actuatorgravcomp="true" actuatorfrclimited="true"/>
      <position ctrllimited="true" forcelimited="true"/>
      <site group="4" rgba="1 0 0 1" size="0.01"/>
      <default class="visual">
        <geom group="2" contype="0" conaffinity="0" density="0" material="lwr4_orange"/>
        <default class="visual_grey">
          <geom material="lwr4_grey"/>
        </default>
        <default class="visual_tool">
          <geom material="lwr4_tool"/>
        </default>
      </default>
      <default class="collision">
        <geom group="3" density="0" rgba="0.8 0.5 0.3 0.4"/>
      </default>
      <!-- Per-joint classes: range [D6], torque limit [PUB] as actuatorfrcrange and forcerange,
           armature [ARM], damping/frictionloss [FRIC], kp/kv [SERVO]. -->
      <default class="j1">
        <joint axis="0 0 1" range="-2.967059728 2.967059728" actuatorfrcrange="-176 176"
          armature="0.26" damping="0.3" frictionloss="0.2"/>
        <position ctrlrange="-2.967059728 2.967059728" forcerange="-176 176" kp="10000" kv="276"/>
      </default>
      <default class="j2">
        <joint axis="0 1 0" range="-2.094395102 2.094395102" actuatorfrcrange="-176 176"
          armature="0.26" damping="0.3" frictionloss="0.2"/>
        <position ctrlrange="-2.094395102 2.094395102" forcerange="-176 176" kp="10000" kv="276"/>
      </default>
      <default class="j3">
        <joint axis="0 0 1" range="-2.967059728 2.967059728" actuatorfrcrange="-100 100"
          armature="0.20" damping="0.2" frictionloss="0.15"/>
        <position ctrlrange="-2.967059728 2.967059728" forcerange="-100 100" kp="2300" kv="63.7"/>
      </default>
      <default class="j4">
        <joint axis="0 1 0" range="-2.094395102 2.094395102" actuatorfrcrange="-100 100"
          armature="0.20" damping="0.2" frictionloss="0.15"/>
        <position ctrlrange="-2.094395102 2.094395102" forcerange="-100 100" kp="2300" kv="63.7"/>
      </default>
      <default class="j5">
        <joint axis="0 0 1" range="-2.967059728 2.967059728" actuatorfrcrange="-100 100"
          armature="0.13" damping="0.1" frictionloss="0.1"/>
        <position ctrlrange="-2.967059728 2.967059728" forcerange="-100 100" kp="400" kv="11.2"/>
      </default>
      <default class="j6">
        <joint axis="0 1 0" range="-2.094395102 2.094395102" actuatorfrcrange="-38 38"
          armature="0.077" damping="0.1" frictionloss="0.05"/>
        <position ctrlrange="-2.094395102 2.094395102" forcerange="-38 38" kp="250" kv="7.0"/>
      </default>
      <default class="j7">
        <joint axis="0 0 1" range="-2.967059728 2.967059728" actuatorfrcrange="-38 38"
          armature="0.077" damping="0.1" frictionloss="0.05"/>
        <position ctrlrange="-2.967059728 2.967059728" forcerange="-38 38" kp="220" kv="6.04"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="lwr4_orange" rgba="0.95 0.45 0.05 1"/>
    <material name="lwr4_grey" rgba="0.3 0.3 0.3 1"/>
    <material name="lwr4_tool" rgba="0.2 0.6 0.9 1"/>
  </asset>

  <worldbody>
    <!-- Base, fixed to its parent (world, or the attachment frame in a scene). -->
    <body name="link0" childclass="lwr4">
      <!-- [MASS]; [CYL] r 0.07, L 0.11. -->
      <inertial pos="0 0 0.05" mass="1.9" diaginertia="0.004243 0.004243 0.004655"/>
      <geom class="visual_grey" type="cylinder" size="0.07 0.05" pos="0 0 0.05"/>
      <geom class="collision" type="cylinder" size="0.07 0.05" pos="0 0 0.05"/>

      <!-- link1: [SPLIT] 0.11 m above the base; joint1 about z. -->
      <body name="link1" pos="0 0 0.11" gravcomp="1">
        <!-- [MASS]; [CYL] r 0.06, L 0.20. -->
        <inertial pos="0 0 0.10" mass="2.7" diaginertia="0.01143 0.01143 0.00486"/>
        <joint name="joint1" class="j1"/>
        <geom class="visual" type="capsule" size="0.06" fromto="0 0 0.03 0 0 0.13"/>
        <geom class="collision" type="capsule" size="0.06" fromto="0 0 0.03 0 0 0.13"/>

        <!-- link2: joint2 axis 0.31 m above the base [D6] (0.11 + 0.20); about y. -->
        <body name="link2" pos="0 0 0.20" gravcomp="1">
          <!-- [MASS]; [CYL] r 0.06, L 0.20. -->
          <inertial pos="0 0 0.10" mass="2.7" diaginertia="0.01143 0.01143 0.00486"/>
          <joint name="joint2" class="j2"/>
          <geom class="visual_grey" type="cylinder" size="0.06 0.065" quat="0.7071068 0.7071068 0 0"/>
          <geom class="visual" type="capsule" size="0.06" fromto="0 0 0.03 0 0 0.14"/>
          <geom class="collision" type="capsule" size="0.06" fromto="0 0 0.03 0 0 0.14"/>

          <!-- link3: [SPLIT] 0.20 m above joint2; joint3 about z. -->
          <body name="link3" pos="0 0 0.20" gravcomp="1">
            <!-- [MASS]; [CYL] r 0.06, L 0.20. -->
            <inertial pos="0 0 0.10" mass="2.5" diaginertia="0.01058 0.01058 0.0045"/>
            <joint name="joint3" class="j3"/>
            <geom class="visual" type="capsule" size="0.06" fromto="0 0 0.04 0 0 0.16"/>
            <geom class="collision" type="capsule" size="0.06" fromto="0 0 0.04 0 0 0.16"/>

            <!-- link4: joint4 axis 0.40 m above joint2 [D6] (0.20 + 0.20); about y. -->
            <body name="link4" pos="0 0 0.20" gravcomp="1">
              <!-- [MASS]; [CYL] r 0.06, L 0.19. -->
              <inertial pos="0 0 0.09" mass="2.4" diaginertia="0.00938 0.00938 0.00432"/>
              <joint name="joint4" class="j4"/>
              <geom class="visual_grey" type="cylinder" size="0.055 0.06" quat="0.7071068 0.7071068 0 0"/>
              <geom class="visual" type="capsule" size="0.055" fromto="0 0 0.03 0 0 0.13"/>
              <geom class="collision" type="capsule" size="0.055" fromto="0 0 0.03 0 0 0.13"/>

              <!-- link5: [SPLIT] 0.20 m above joint4; joint5 about z. -->
              <body name="link5" pos="0 0 0.20" gravcomp="1">
                <!-- [MASS]; [CYL] r 0.055, L 0.19. -->
                <inertial pos="0 0 0.09" mass="1.7" diaginertia="0.0064 0.0064 0.002571"/>
                <joint name="joint5" class="j5"/>
                <geom class="visual" type="capsule" size="0.05" fromto="0 0 0.04 0 0 0.09"/>
                <geom class="collision" type="capsule" size="0.05" fromto="0 0 0.04 0 0 0.09"/>

                <!-- link6: joint6 axis 0.39 m above joint4 [D6] (0.20 + 0.19); about y. -->
                <body name="link6" pos="0 0 0.19" gravcomp="1">
                  <!-- [MASS]; [CYL] r 0.055, L 0.10 (wrist housing around joint6). -->
                  <inertial pos="0 0 0.0" mass="1.8" diaginertia="0.002861 0.002861 0.002723"/>
                  <joint name="joint6" class="j6"/>
                  <geom class="visual_grey" type="cylinder" size="0.055 0.05" quat="0.7071068 0.7071068 0 0"/>
                  <geom class="collision" type="sphere" size="0.055"/>

                  <!-- link7: [SPLIT] 0.04 m above joint6; joint7 about z. -->
                  <body name="link7" pos="0 0 0.04" gravcomp="1">
                    <!-- [MASS]; [CYL] r 0.04, L 0.04. -->
                    <inertial pos="0 0 0.02" mass="0.3" diaginertia="0.00016 0.00016 0.00024"/>
                    <joint name="joint7" class="j7"/>
                    <geom class="visual_grey" type="cylinder" size="0.035 0.015" pos="0 0 0.023"/>
                    <geom class="collision" type="cylinder" size="0.035 0.015" pos="0 0 0.023"/>
                    <!-- Flange 0.078 m past joint6 [D6] (0.04 + 0.038); z out of the flange. -->
                    <site name="flange" pos="0 0 0.038"/>

                    <!-- End-effector tool [TOOL], rigidly on the flange. -->
                    <body name="ee" pos="0 0 0.038" gravcomp="1">
                      <inertial pos="0 0 0.10" mass="0.25" diaginertia="0.00016 0.00016 0.00016"/>
                      <geom class="visual_tool" type="cylinder" size="0.015 0.03" pos="0 0 0.03"/>
                      <geom class="visual_tool" type="sphere" size="0.04" pos="0 0 0.10"/>
                      <geom class="collision" type="cylinder" size="0.015 0.03" pos="0 0 0.03"/>
                      <geom class="collision" type="sphere" size="0.04" pos="0 0 0.10"/>
                      <!-- Tip of the tool: sphere centre 0.10 m + radius 0.04 m. -->
                      <site name="ee" pos="0 0 0.14"/>
                    </body>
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

  <!-- Position servos [SERVO]: ctrlrange = joint range, forcerange = [PUB] torque limit (joint
       classes above). Gains CHOSEN as for the iiwa:
       - design inertia M_d = 3.9, 3.9, 0.9, 0.9, 0.16, 0.10, 0.085 kg·m²: the largest M_jj over
         2000 seeded random configurations (measured 3.52, 3.51, 0.80, 0.80, 0.145, 0.089, 0.077,
         armature and tool included) rounded up ~10 %;
       - kp ≈ M_d × (50 rad/s)², rounded; kv = 2 × 0.7 × sqrt(kp M_d).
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

  <sensor>
    <jointactuatorfrc name="torque1" joint="joint1"/>
    <jointactuatorfrc name="torque2" joint="joint2"/>
    <jointactuatorfrc name="torque3" joint="joint3"/>
    <jointactuatorfrc name="torque4" joint="joint4"/>
    <jointactuatorfrc name="torque5" joint="joint5"/>
    <jointactuatorfrc name="torque6" joint="joint6"/>
    <jointactuatorfrc name="torque7" joint="joint7"/>
  </sensor>

  <!-- Home (CHOSEN): q = [0, 45, 0, -45, 0, 90, 0] deg, elbow up, forearm vertical, tool
       horizontal along base +x, away from joint limits and singularities. -->
  <keyframe>
    <key name="home" qpos="0 0.7853981634 0 -0.7853981634 0 1.570796327 0"
      ctrl="0 0.7853981634 0 -0.7853981634 0 1.570796327 0"/>
  </keyframe>
</mujoco>
