<mujoco model="spacecraft_vscmg">
  <compiler angle="radian"/>

  <option timestep="0.01" gravity="0 0 0" integrator="RK4">
    <flag energy="enable"/>
  </option>

  <size nkey="1"/>

  <worldbody>
    <body name="hub">
      <inertial pos="0 0 0" mass="100" diaginertia="86.215 85.07 113.565"/>
      <joint name="root" type="free"/>
      <geom size="0.649288 0.655868 0.465242" type="box" contype="0" conaffinity="0" rgba="0.75 0.75 0.8 0.35"/>
      <body name="gimbal0" quat="0.673914 0.214102 0.214102 0.673914">
        <inertial pos="0 0 0" mass="1" diaginertia="1.00001e-12 0.001 0.001"/>
        <joint name="gimbal0"/>
        <geom size="0.00787041 0.393521" pos="0 0 0.393521" quat="0 1 0 0" type="capsule" contype="0" conaffinity="0" rgba="0.85 0.33 0.1 1"/>
        <geom size="0.19676 0.0236112" pos="0 0 0.787041" quat="0.707107 0 0.707107 0" type="cylinder" contype="0" conaffinity="0" rgba="0.85 0.33 0.1 1"/>
        <body name="wheel0">
          <inertial pos="0 0 0" mass="2" diaginertia="0.13 0.065 0.065"/>
          <joint name="wheel0" axis="1 0 0"/>
          <geom size="0.00393521 0.157408 0.00787041" type="box" contype="0" conaffinity="0" rgba="0.85 0.33 0.1 1"/>
        </body>
      </body>
      <body name="gimbal1" quat="0.673914 0.214102 -0.214102 -0.673914">
        <inertial pos="0 0 0" mass="1" diaginertia="1.00001e-12 0.001 0.001"/>
        <joint name="gimbal1"/>
        <geom size="0.00787041 0.393521" pos="0 0 0.393521" quat="0 1 0 0" type="capsule" contype="0" conaffinity="0" rgba="0 0.45 0.74 1"/>
        <geom size="0.19676 0.0236112" pos="0 0 0.787041" quat="0.707107 0 0.707107 0" type="cylinder" contype="0" conaffinity="0" rgba="0 0.45 0.74 1"/>
        <body name="wheel1">
          <inertial pos="0 0 0" mass="2" diaginertia="0.13 0.065 0.065"/>
          <joint name="wheel1" axis="1 0 0"/>
          <geom size="0.00393521 0.157408 0.00787041" type="box" contype="0" conaffinity="0" rgba="0 0.45 0.74 1"/>
        </body>
      </body>
      <body name="gimbal2" quat="0 0 0.302786 0.953059">
        <inertial pos="0 0 0" mass="1" diaginertia="1.00001e-12 0.001 0.001"/>
        <joint name="gimbal2"/>
        <geom size="0.00787041 0.393521" pos="0 0 0.393521" quat="0 1 0 0" type="capsule" contype="0" conaffinity="0" rgba="0.47 0.67 0.19 1"/>
        <geom size="0.19676 0.0236112" pos="0 0 0.787041" quat="0.707107 0 0.707107 0" type="cylinder" contype="0" conaffinity="0" rgba="0.47 0.67 0.19 1"/>
        <body name="wheel2">
          <inertial pos="0 0 0" mass="2" diaginertia="0.13 0.065 0.065"/>
          <joint name="wheel2" axis="1 0 0"/>
          <geom size="0.00393521 0.157408 0.00787041" type="box" contype="0" conaffinity="0" rgba="0.47 0.67 0.19 1"/>
        </body>
      </body>
      <body name="gimbal3" quat="0.953059 0.302786 0 0">
        <inertial pos="0 0 0" mass="1" diaginertia="1.00001e-12 0.001 0.001"/>
        <joint name="gimbal3"/>
        <geom size="0.00787041 0.393521" pos="0 0 0.393521" quat="0 1 0 0" type="capsule" contype="0" conaffinity="0" rgba="0.49 0.18 0.56 1"/>
        <geom size="0.19676 0.0236112" pos="0 0 0.787041" quat="0.707107 0 0.707107 0" type="cylinder" contype="0" conaffinity="0" rgba="0.49 0.18 0.56 1"/>
        <body name="wheel3">
          <inertial pos="0 0 0" mass="2" diaginertia="0.13 0.065 0.065"/>
          <joint name="wheel3" axis="1 0 0"/>
          <geom size="0.00393521 0.157408 0.00787041" type="box" contype="0" conaffinity="0" rgba="0.49 0.18 0.56 1"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general name="gimbal0_motor" joint="gimbal0"/>
    <general name="gimbal1_motor" joint="gimbal1"/>
    <general name="gimbal2_motor" joint="gimbal2"/>
    <general name="gimbal3_motor" joint="gimbal3"/>
    <general name="wheel0_motor" joint="wheel0"/>
    <general name="wheel1_motor" joint="wheel1"/>
    <general name="wheel2_motor" joint="wheel2"/>
    <general name="wheel3_motor" joint="wheel3"/>
  </actuator>

  <keyframe>
    <key name="initial" qpos="0 0 0 0.536811 0.63624 0.461043 0.307362 0 0 0 0 1.5708 0 -1.5708 0" qvel="0 0 0 0.01 0.05 -0.01 0 14.4 0 14.4 0 14.4 0 14.4"/>
  </keyframe>
</mujoco>
