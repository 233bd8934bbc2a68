<!--
  Unitree Go2, collision and inertia model for warl (rapier3d-mjcf; also loads in MuJoCo).
  Written for this project from the published figures; no file was copied.
  Sources:
    [1] unitree_ros, robots/go2_description/urdf/go2_description.urdf (BSD-3-Clause):
        link masses (trunk 6.921 kg, hip 0.678 kg, thigh 1.152 kg, calf+foot ~0.24 kg), COM
        offsets and principal inertias, joint origins (hip +-0.1934, +-0.0465; thigh 0.0955;
        calf 0.213), joint limits, foot radius 0.022 m.
    [2] Unitree Go2 datasheet: thigh and calf length 0.213 m, body 0.70 m long, ~15 kg.
  Simplifications (ours): trunk is one box of the body's outer size; each thigh is a box and
  each calf a capsule along the link; the foot is a sphere. Joint damping, armature and
  friction are not modelled here: actuation (PD gains, torque and speed limits) lives in
  go2.toml, the project's single source for it.
-->
<mujoco model="go2">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" gravity="0 0 -9.81"/>
  <default>
    <default class="go2">
      <geom friction="0.8" contype="1" conaffinity="1"/>
      <joint type="hinge" axis="0 1 0"/>
      <default class="hip"><joint axis="1 0 0" range="-1.0472 1.0472"/></default>
      <default class="thigh_front"><joint range="-1.5708 3.4907"/></default>
      <default class="thigh_rear"><joint range="-0.5236 4.5379"/></default>
      <default class="calf"><joint range="-2.7227 -0.83776"/></default>
      <default class="thigh_geom"><geom type="box" size="0.017 0.0123 0.1065" pos="0 0 -0.1065"/></default>
      <default class="calf_geom"><geom type="capsule" size="0.012" fromto="0 0 -0.02 0 0 -0.19"/></default>
      <default class="foot"><geom type="sphere" size="0.022" pos="0 0 -0.213"/></default>
    </default>
  </default>
  <worldbody>
    <body name="base" pos="0 0 0.35" childclass="go2">
      <inertial pos="0.021112 0 -0.005366" mass="6.921" diaginertia="0.02448 0.098077 0.107"/>
      <freejoint name="root"/>
      <geom name="trunk" type="box" size="0.1881 0.04675 0.057"/>
      <body name="FL_hip" pos="0.1934 0.0465 0">
        <inertial pos="-0.0054 0.00194 -0.000105" mass="0.678" diaginertia="0.00048 0.000884 0.000596"/>
        <joint name="FL_hip_joint" class="hip"/>
        <body name="FL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" mass="1.152" diaginertia="0.00584 0.0058 0.00103"/>
          <joint name="FL_thigh_joint" class="thigh_front"/>
          <geom name="FL_thigh" class="thigh_geom"/>
          <body name="FL_calf" pos="0 0 -0.213">
            <inertial pos="0.00548 -0.000975 -0.115" mass="0.241" diaginertia="0.00145 0.00146 0.0000354"/>
            <joint name="FL_calf_joint" class="calf"/>
            <geom name="FL_calf" class="calf_geom"/>
            <geom name="FL_foot" class="foot"/>
          </body>
        </body>
      </body>
      <body name="FR_hip" pos="0.1934 -0.0465 0">
        <inertial pos="-0.0054 -0.00194 -0.000105" mass="0.678" diaginertia="0.00048 0.000884 0.000596"/>
        <joint name="FR_hip_joint" class="hip"/>
        <body name="FR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" mass="1.152" diaginertia="0.00584 0.0058 0.00103"/>
          <joint name="FR_thigh_joint" class="thigh_front"/>
          <geom name="FR_thigh" class="thigh_geom"/>
          <body name="FR_calf" pos="0 0 -0.213">
            <inertial pos="0.00548 0.000975 -0.115" mass="0.241" diaginertia="0.00145 0.00146 0.0000354"/>
            <joint name="FR_calf_joint" class="calf"/>
            <geom name="FR_calf" class="calf_geom"/>
            <geom name="FR_foot" class="foot"/>
          </body>
        </body>
      </body>
      <body name="RL_hip" pos="-0.1934 0.0465 0">
        <inertial pos="0.0054 0.00194 -0.000105" mass="0.678" diaginertia="0.00048 0.000884 0.000596"/>
        <joint name="RL_hip_joint" class="hip"/>
        <body name="RL_thigh" pos="0 0.0955 0">
          <inertial pos="-0.00374 -0.0223 -0.0327" mass="1.152" diaginertia="0.00584 0.0058 0.00103"/>
          <joint name="RL_thigh_joint" class="thigh_rear"/>
          <geom name="RL_thigh" class="thigh_geom"/>
          <body name="RL_calf" pos="0 0 -0.213">
            <inertial pos="0.00548 -0.000975 -0.115" mass="0.241" diaginertia="0.00145 0.00146 0.0000354"/>
            <joint name="RL_calf_joint" class="calf"/>
            <geom name="RL_calf" class="calf_geom"/>
            <geom name="RL_foot" class="foot"/>
          </body>
        </body>
      </body>
      <body name="RR_hip" pos="-0.1934 -0.0465 0">
        <inertial pos="0.0054 -0.00194 -0.000105" mass="0.678" diaginertia="0.00048 0.000884 0.000596"/>
        <joint name="RR_hip_joint" class="hip"/>
        <body name="RR_thigh" pos="0 -0.0955 0">
          <inertial pos="-0.00374 0.0223 -0.0327" mass="1.152" diaginertia="0.00584 0.0058 0.00103"/>
          <joint name="RR_thigh_joint" class="thigh_rear"/>
          <geom name="RR_thigh" class="thigh_geom"/>
          <body name="RR_calf" pos="0 0 -0.213">
            <inertial pos="0.00548 0.000975 -0.115" mass="0.241" diaginertia="0.00145 0.00146 0.0000354"/>
            <joint name="RR_calf_joint" class="calf"/>
            <geom name="RR_calf" class="calf_geom"/>
            <geom name="RR_foot" class="foot"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
