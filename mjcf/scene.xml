<mujoco model="formation">
  <!--
    The formation scene.  MuJoCo's world frame is the Hill (local-vertical local-horizontal)
    frame of the reference orbit; the Hill-frame gravity-gradient and Coriolis terms and the
    disturbances are applied as external forces by dacdr, so gravity is off.  Spacecraft are
    attached to this scene by dacdr.testbed.scene with dm_control.mjcf, one per agent.
  -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="RK4" gravity="0 0 0">
    <flag contact="disable" gravity="disable"/>
  </option>

  <visual>
    <global offwidth="1280" offheight="720"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
    <quality shadowsize="0"/>
  </visual>

  <asset>
    <texture name="space" type="skybox" builtin="gradient" rgb1="0.02 0.03 0.08" rgb2="0 0 0" width="256" height="256"/>
  </asset>

  <worldbody>
    <light name="sun" directional="true" pos="0 0 100" dir="-0.3 0.2 -1" diffuse="0.9 0.9 0.85"/>
    <camera name="overview" mode="fixed" pos="0 -60 35" xyaxes="1 0 0 0 0.5 0.866"/>
  </worldbody>
</mujoco>
