<mujoco model="rigid_body">
  <compiler angle="radian"/>

  <option timestep="0.01" gravity="0 0 0" integrator="RK4">
    <flag energy="enable"/>
  </option>

  <size nkey="1"/>

  <worldbody>
    <body name="body">
      <inertial pos="0 0 0" mass="1" diaginertia="140 100 80"/>
      <joint name="root" type="free"/>
      <geom size="0.774597 1.34164 1.54919" type="box" contype="0" conaffinity="0" rgba="0.7 0.7 0.75 1"/>
      <geom size="0.0309839 1.23935" pos="1.23935 0 0" quat="0.707107 0 -0.707107 0" type="capsule" contype="0" conaffinity="0" rgba="1 0 0 1"/>
      <geom size="0.0309839 1.23935" pos="0 1.23935 0" quat="0.707107 0.707107 0 0" type="capsule" contype="0" conaffinity="0" rgba="0 1 0 1"/>
      <geom size="0.0309839 1.23935" pos="0 0 1.23935" quat="0 1 0 0" type="capsule" contype="0" conaffinity="0" rgba="0 0 1 1"/>
    </body>
  </worldbody>

  <keyframe>
    <key name="initial" qpos="0 0 0 0.282051 0.769231 -0.512821 0.25641" qvel="0 0 0 0.7 0.2 -0.15"/>
  </keyframe>
</mujoco>
