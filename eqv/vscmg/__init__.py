"""Rigid spacecraft with N variable-speed control moment gyroscopes (Schaub 1998, chapter IV).

Modules
-------
:mod:`eqv.vscmg.model`
    The analytic model, numpy only: :class:`VSCMGParams`, :func:`pyramid_geometry`,
    :func:`gimbal_frames` (rows ``(..., N, 3)``), (4.1)-(4.40), :func:`mass_matrix`, kinetic energy,
    angular momentum and the signed power :func:`power` (4.40).
:mod:`eqv.vscmg.bridge`
    :class:`SpacecraftVSCMG`, the bridge to a compiled ``spacecraft_vscmg`` model, built on a
    :class:`~eqv.system.System`, and :func:`params_from_model`.
:mod:`eqv.vscmg.closed_loop`
    :class:`Plant`, :class:`Command`, the law factories :func:`velocity_law`,
    :func:`acceleration_law`, :func:`cmg_law`, :func:`null_law`, :func:`start_state` and the MuJoCo
    runner :func:`run_mujoco`.
:mod:`eqv.vscmg.velocity_level`
    The velocity-level model of 4.3.1 (J_t = J_g = 0) as an ODE model of :func:`eqv.sim.simulate`.
:mod:`eqv.vscmg.pyramid`
    The readings of the missing pyramid figure (Fig 4.3): :class:`PyramidReading`, :func:`reading`,
    :func:`all_readings`, :func:`physical_key`.

Gimbal frames are rows everywhere, as in :mod:`controllers.vscmg`: ``gs, gt, gg`` of shape
``(..., N, 3)``, row i the body-frame unit vector of VSCMG i. The work rate (4.96) of the steering
comparisons is :func:`controllers.vscmg.absolute_work_rate`; (4.40) is :func:`power`.
"""

from eqv.vscmg.bridge import (
    HUB_BODY,
    ROOT_JOINT,
    MixedDynamics,
    SpacecraftVSCMG,
    gimbal_name,
    params_from_model,
    wheel_name,
)
from eqv.vscmg.closed_loop import (
    NULL_MOTION_KINDS,
    Command,
    Law,
    Plant,
    acceleration_law,
    cmg_law,
    make_plant,
    null_law,
    run_mujoco,
    run_mujoco_batch,
    servo_gamma_ddot,
    start_state,
    velocity_law,
)
from eqv.vscmg.model import (
    VSCMGParams,
    VSCMGState,
    angular_momentum,
    effective_torques,
    forward_dynamics,
    frame_rates,
    gimbal_frames,
    kinetic_energy,
    mass_matrix,
    motor_torques,
    omega_dot,
    power,
    pyramid_geometry,
    total_inertia,
)
from eqv.vscmg.pyramid import PyramidReading, all_readings, physical_key, reading
from eqv.vscmg.velocity_level import (
    VelocityLevelModel,
    run_velocity_level,
    velocity_level_rhs,
)

__all__ = [
    # model
    "VSCMGParams",
    "VSCMGState",
    "pyramid_geometry",
    "gimbal_frames",
    "frame_rates",
    "total_inertia",
    "effective_torques",
    "omega_dot",
    "motor_torques",
    "forward_dynamics",
    "angular_momentum",
    "kinetic_energy",
    "power",
    "mass_matrix",
    # bridge
    "HUB_BODY",
    "ROOT_JOINT",
    "gimbal_name",
    "wheel_name",
    "params_from_model",
    "MixedDynamics",
    "SpacecraftVSCMG",
    # closed loop
    "Plant",
    "make_plant",
    "Command",
    "Law",
    "velocity_law",
    "acceleration_law",
    "cmg_law",
    "null_law",
    "NULL_MOTION_KINDS",
    "start_state",
    "servo_gamma_ddot",
    "run_mujoco",
    "run_mujoco_batch",
    # pyramid readings
    "PyramidReading",
    "all_readings",
    "reading",
    "physical_key",
    # velocity-level model
    "velocity_level_rhs",
    "VelocityLevelModel",
    "run_velocity_level",
]
