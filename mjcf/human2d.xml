<!-- Song & Geyer (2015) human model, spec MODEL.md 1.1-1.3. Sagittal-plane variant: planar trunk (x, z, pitch), no hip roll (HAB/HAD inactive).
     Generated layout; every number is from spec Table 2 / 1.1 / 1.3.
     Hinge axes (1.2) make each generalised force equal the paper's extension/abduction torque:
       hip roll L +x, R -x (abduction > 0); hip pitch +y (extension > 0); knee -y (q = phi_k - pi);
       ankle +y (plantarflexion > 0). Soft joint limits (ankle 70..130 deg, knee <= 175 deg,
       hip pitch <= 230 deg, hip roll -15..50 deg) are applied as torques by reflexjax.body (spec 1.2 law).
     Only the eight foot spheres collide, and only with the ground (contype/conaffinity). -->
<mujoco model="human2d">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0005" integrator="Euler" solver="Newton" iterations="4" ls_iterations="8" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>
  <size memory="1M"/>
  <default>
    <joint armature="0" damping="0"/>
    <geom contype="0" conaffinity="0" friction="0.9 0.005 0.0001" solref="0.015 1" solimp="0.9 0.95 0.001"/>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0"/>
    </default>
    <default class="contact">
      <geom type="sphere" size="0.01" contype="1" conaffinity="0" condim="3" group="3" density="0" rgba="0.9 0.2 0.2 1"/>
    </default>
  </default>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.82 0.84 0.86" rgb2="0.72 0.74 0.76" width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true"/>
  </asset>
  <worldbody>
    <light name="sun" pos="0 0 5" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" contype="0" conaffinity="1" condim="3"/>
    <body name="trunk" pos="0 0 1.0">
      <camera name="track" mode="trackcom" pos="0.5 -3.2 0.2" xyaxes="1 0 0 0 0.2 1"/>
      <!-- Table 2 gives (4.0, 2.5, 1.0), which violates the triangle inequality A + B >= C that MuJoCo
           enforces for a rigid body; the yaw moment is raised to 1.5 (docs/body.md). -->
      <inertial pos="0 0 0.35" mass="53.5" diaginertia="4.0 2.5 1.5"/>
      <joint name="root_x" type="slide" axis="1 0 0" limited="false"/>
      <joint name="root_z" type="slide" axis="0 0 1" limited="false"/>
      <joint name="root_pitch" type="hinge" axis="0 1 0" limited="false"/>
      <geom name="trunk_vis" type="capsule" fromto="0 0 0.05 0 0 0.62" size="0.13" class="visual" rgba="0.4 0.5 0.7 1"/>
      <geom name="head_vis" type="sphere" pos="0 0 0.70" size="0.10" class="visual" rgba="0.8 0.6 0.5 1"/>
      <geom name="pelvis_vis" type="capsule" fromto="0 -0.1 0 0 0.1 0" size="0.06" class="visual" rgba="0.4 0.5 0.7 1"/>
      <site name="trunk_com" pos="0 0 0.35" size="0.02"/>

      <body name="thigh_L" pos="0 0.1 0">
        <inertial pos="0 0 -0.18" mass="8.5" diaginertia="0.15 0.15 0.03"/>
        
        <joint name="hip_L" type="hinge" axis="0 1 0" limited="false"/>
        <geom name="thigh_L_vis" type="capsule" fromto="0 0 -0.02 0 0 -0.44" size="0.06" class="visual" rgba="0.8 0.6 0.5 1"/>
        <site name="hip_L" pos="0 0 0" size="0.02"/>
        <body name="shank_L" pos="0 0 -0.46">
          <inertial pos="0 0 -0.18" mass="3.5" diaginertia="0.05 0.05 0.003"/>
          <joint name="knee_L" type="hinge" axis="0 -1 0" limited="false"/>
          <geom name="shank_L_vis" type="capsule" fromto="0 0 -0.02 0 0 -0.44" size="0.045" class="visual" rgba="0.8 0.6 0.5 1"/>
          <site name="knee_L" pos="0 0 0" size="0.02"/>
          <body name="foot_L" pos="0 0 -0.46">
            <inertial pos="0.02 0 -0.01" mass="1.25" diaginertia="0.0007 0.005 0.005"/>
            <joint name="ankle_L" type="hinge" axis="0 1 0" limited="false"/>
            <geom name="foot_L_vis" type="box" pos="0.06 0 -0.045" size="0.1 0.045 0.03" class="visual" rgba="0.3 0.3 0.35 1"/>
            <site name="ankle_L" pos="0 0 0" size="0.02"/>
            <site name="heel_L" pos="-0.04 0 -0.08" size="0.01"/>
            <site name="toe_L" pos="0.16 0 -0.08" size="0.01"/>
            <geom name="ball1_L" class="contact" pos="0.16 0.05 -0.07"/>
            <geom name="ball2_L" class="contact" pos="0.16 -0.05 -0.07"/>
            <geom name="heel1_L" class="contact" pos="-0.04 0.025 -0.07"/>
            <geom name="heel2_L" class="contact" pos="-0.04 -0.025 -0.07"/>
          </body>
        </body>
      </body>

      <body name="thigh_R" pos="0 -0.1 0">
        <inertial pos="0 0 -0.18" mass="8.5" diaginertia="0.15 0.15 0.03"/>
        
        <joint name="hip_R" type="hinge" axis="0 1 0" limited="false"/>
        <geom name="thigh_R_vis" type="capsule" fromto="0 0 -0.02 0 0 -0.44" size="0.06" class="visual" rgba="0.8 0.6 0.5 1"/>
        <site name="hip_R" pos="0 0 0" size="0.02"/>
        <body name="shank_R" pos="0 0 -0.46">
          <inertial pos="0 0 -0.18" mass="3.5" diaginertia="0.05 0.05 0.003"/>
          <joint name="knee_R" type="hinge" axis="0 -1 0" limited="false"/>
          <geom name="shank_R_vis" type="capsule" fromto="0 0 -0.02 0 0 -0.44" size="0.045" class="visual" rgba="0.8 0.6 0.5 1"/>
          <site name="knee_R" pos="0 0 0" size="0.02"/>
          <body name="foot_R" pos="0 0 -0.46">
            <inertial pos="0.02 0 -0.01" mass="1.25" diaginertia="0.0007 0.005 0.005"/>
            <joint name="ankle_R" type="hinge" axis="0 1 0" limited="false"/>
            <geom name="foot_R_vis" type="box" pos="0.06 0 -0.045" size="0.1 0.045 0.03" class="visual" rgba="0.3 0.3 0.35 1"/>
            <site name="ankle_R" pos="0 0 0" size="0.02"/>
            <site name="heel_R" pos="-0.04 0 -0.08" size="0.01"/>
            <site name="toe_R" pos="0.16 0 -0.08" size="0.01"/>
            <geom name="ball1_R" class="contact" pos="0.16 0.05 -0.07"/>
            <geom name="ball2_R" class="contact" pos="0.16 -0.05 -0.07"/>
            <geom name="heel1_R" class="contact" pos="-0.04 0.025 -0.07"/>
            <geom name="heel2_R" class="contact" pos="-0.04 -0.025 -0.07"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
