<mujoco model="spacecraft">
  <!--
    A small formation-flying spacecraft: a cubic bus, two solar panels and twelve
    cold-gas thrusters.  Units: m, kg, s, N (see README.md).  No compiler or option
    elements here: those live only in the scene.  The mass and inertia below are the
    defaults; an experiment's [spacecraft] table overrides them.

    Thruster sites: each site's z axis is the direction of the thrust it exerts on the
    body.  They come in pairs placed symmetrically about the centre of mass, so a pure
    translation command (both thrusters of a pair at the same level) gives no net torque.
  -->
  <default>
    <default class="spacecraft">
      <default class="visual">
        <geom contype="0" conaffinity="0" group="2" density="0"/>
      </default>
      <default class="thruster">
        <site type="cylinder" size="0.015 0.02" rgba="0.95 0.45 0.1 1" group="3"/>
      </default>
      <default class="sensor">
        <site type="sphere" size="0.01" rgba="0.1 0.9 0.1 1" group="4"/>
      </default>
    </default>
  </default>

  <asset>
    <material name="hull" rgba="0.78 0.8 0.84 1" specular="0.5" shininess="0.6"/>
    <material name="panel" rgba="0.12 0.22 0.55 1" specular="0.8" shininess="0.9"/>
    <material name="marker" rgba="0.2 0.75 0.3 1"/>
  </asset>

  <worldbody>
    <body name="bus" childclass="spacecraft">
      <inertial pos="0 0 0" mass="1" diaginertia="0.1 0.1 0.1"/>
      <geom name="hull" class="visual" type="box" size="0.15 0.15 0.15" material="hull"/>
      <geom name="panel_left" class="visual" type="box" pos="0 0.5 0" size="0.14 0.32 0.008" material="panel"/>
      <geom name="panel_right" class="visual" type="box" pos="0 -0.5 0" size="0.14 0.32 0.008" material="panel"/>
      <geom name="marker" class="visual" type="sphere" pos="0 0 0.2" size="0.06" material="marker"/>
      <site name="imu" class="sensor" pos="0 0 0"/>
      <!-- +x / -x thrust: pairs offset in y -->
      <site name="thruster_px_a" class="thruster" pos="-0.15 0.07 0" zaxis="1 0 0"/>
      <site name="thruster_px_b" class="thruster" pos="-0.15 -0.07 0" zaxis="1 0 0"/>
      <site name="thruster_nx_a" class="thruster" pos="0.15 0.07 0" zaxis="-1 0 0"/>
      <site name="thruster_nx_b" class="thruster" pos="0.15 -0.07 0" zaxis="-1 0 0"/>
      <!-- +y / -y thrust: pairs offset in z -->
      <site name="thruster_py_a" class="thruster" pos="0 -0.15 0.07" zaxis="0 1 0"/>
      <site name="thruster_py_b" class="thruster" pos="0 -0.15 -0.07" zaxis="0 1 0"/>
      <site name="thruster_ny_a" class="thruster" pos="0 0.15 0.07" zaxis="0 -1 0"/>
      <site name="thruster_ny_b" class="thruster" pos="0 0.15 -0.07" zaxis="0 -1 0"/>
      <!-- +z / -z thrust: pairs offset in x -->
      <site name="thruster_pz_a" class="thruster" pos="0.07 0 -0.15" zaxis="0 0 1"/>
      <site name="thruster_pz_b" class="thruster" pos="-0.07 0 -0.15" zaxis="0 0 1"/>
      <site name="thruster_nz_a" class="thruster" pos="0.07 0 0.15" zaxis="0 0 -1"/>
      <site name="thruster_nz_b" class="thruster" pos="-0.07 0 0.15" zaxis="0 0 -1"/>
    </body>
  </worldbody>

  <sensor>
    <framepos name="position" objtype="site" objname="imu"/>
    <framelinvel name="velocity" objtype="site" objname="imu"/>
    <framequat name="attitude" objtype="site" objname="imu"/>
    <gyro name="gyro" site="imu"/>
  </sensor>
</mujoco>
