<mujoco model="forked_chain">
  <compiler angle="radian"/>

  <option timestep="0.01" gravity="0 0 0" integrator="RK4">
    <flag energy="enable"/>
  </option>

  <size nkey="1"/>

  <worldbody>
    <site name="anchor" size="0.05" pos="0 4 0" rgba="0.2 0.2 0.2 1"/>
    <body name="link1">
      <inertial pos="0 0 0" mass="1e-12" diaginertia="1e-12 1e-12 1e-12"/>
      <joint name="j1"/>
      <geom size="0.03 0.25" pos="0.25 0 0" quat="0.707107 0 -0.707107 0" type="capsule" contype="0" conaffinity="0" rgba="0.85 0.33 0.1 1"/>
      <body name="stretch" pos="0.5 0 0">
        <inertial pos="0 0 0" mass="1" diaginertia="1e-12 1e-12 1e-12"/>
        <joint name="s1" type="slide" stiffness="1" axis="1 0 0"/>
        <geom size="0.06 0.04 0.04" type="box" contype="0" conaffinity="0" rgba="0.85 0.33 0.1 1"/>
        <body name="link2">
          <inertial pos="0.707107 0 0" mass="1" diaginertia="1e-12 1e-12 1e-12"/>
          <joint name="j2"/>
          <geom size="0.03 0.353553" pos="0.353553 0 0" quat="0.707107 0 -0.707107 0" type="capsule" contype="0" conaffinity="0" rgba="0 0.45 0.74 1"/>
          <geom size="0.06" pos="0.707107 0 0" contype="0" conaffinity="0" rgba="0 0.45 0.74 1"/>
          <site name="hand" size="0.04" pos="0.707107 0 0"/>
        </body>
      </body>
    </body>
    <body name="link3">
      <inertial pos="1.5 0 0" mass="1" diaginertia="1e-12 1e-12 1e-12"/>
      <joint name="j4"/>
      <geom size="0.03 0.75" pos="0.75 0 0" quat="0.707107 0 -0.707107 0" type="capsule" contype="0" conaffinity="0" rgba="0.47 0.67 0.19 1"/>
      <geom size="0.06" pos="1.5 0 0" contype="0" conaffinity="0" rgba="0.47 0.67 0.19 1"/>
    </body>
  </worldbody>

  <tendon>
    <spatial name="hand_spring" width="0.01" stiffness="1" springlength="0">
      <site site="hand"/>
      <site site="anchor"/>
    </spatial>
    <fixed name="fork_spring" stiffness="0.5" springlength="1.5708">
      <joint joint="j1" coef="-1"/>
      <joint joint="j4" coef="1"/>
    </fixed>
  </tendon>

  <custom>
    <numeric name="eqv_theta_map" size="16" data="1 0 0 0 1 0 1 0 0 1 0 0 0 0 0 1"/>
    <text name="eqv_pfaffian" data="site=hand axis=y"/>
  </custom>

  <keyframe>
    <key name="initial" qpos="0.523599 0 0.523599 2.35619"/>
  </keyframe>
</mujoco>
