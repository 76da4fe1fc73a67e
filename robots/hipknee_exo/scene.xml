<mujoco model="hipknee_exo S1 scene">
  <!-- The treadmill rig of hipknee_exo.xml: belt and its servo, body-weight support (bws) -->
  <include file="hipknee_exo.xml"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81" cone="elliptic"/>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.25 0.25 0.25" rgb2="0.35 0.35 0.35" width="64" height="64"/>
    <material name="belt" texture="grid" texrepeat="100 2"/>
  </asset>
  <worldbody>
    <light pos="0 -2 3" dir="0 0.6 -0.8" directional="true"/>
    <camera name="side" pos="0.1 -1.7 0.450197277" xyaxes="1 0 0 0 0 1" fovy="45"/>
    <body name="belt" pos="0 0 -0.02">
      <joint name="belt" type="slide" axis="1 0 0"/>
      <inertial pos="0 0 0" mass="500" diaginertia="1e5 1e5 1e5"/>
      <geom name="belt" type="box" size="25 0.45 0.02" material="belt" contype="1" conaffinity="0" friction="1 0.005 0.0001" solref="0.005 1"/>
    </body>
  </worldbody>
  <actuator>
    <velocity name="belt" joint="belt" kv="200000"/>
    <general name="bws" joint="pelvis_z" ctrlrange="0 1" gainprm="161.163739" biastype="affine" biasprm="0 -3000 -50" forcerange="0 483.491218"/>
  </actuator>
</mujoco>
