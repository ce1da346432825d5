"""Chapter IV's parameters as frozen dataclasses whose fields carry units, meaning and the dissertation's
value: Table 4.1 (4.3.1), the classical CMG baseline (4.92)-(4.95), the numerics the chapter's runs share
(ours), and the null motions of 4.3.2. The studies compose them (:class:`Section431Params` for
``vscmg-velocity`` and ``vscmg-acceleration``, :class:`NullParams` for ``vscmg-null-<k>``);
:mod:`eqv.lab.studies.chapter4` keeps their defaults as dicts (``TABLE_4_1``, ``CMG_BASELINE``, ``NUMERICS``).
"""

from __future__ import annotations

from dataclasses import dataclass

from eqv.lab.studies.registry import param


@dataclass(frozen=True)
class Table41Params:
    """Table 4.1 (4.3.1): the hub's initial state, the gimbals' and wheels', and the gains of the laws."""

    sigma0: list = param([0.414, 0.3, 0.2], "initial MRP attitude sigma(0) (2.31)", dissertation=[0.414, 0.3, 0.2])
    omega0: list = param(
        [0.01, 0.05, -0.01], "rad/s: initial hub angular velocity omega(0)", dissertation=[0.01, 0.05, -0.01]
    )
    gamma0_deg: list = param(
        [0.0, 0.0, 90.0, -90.0],
        "deg: initial gimbal angles gamma(0) (delta (4.70) = 0 there)",
        dissertation=[0.0, 0.0, 90.0, -90.0],
    )
    gamma_dot0: list = param(
        [0.0, 0.0, 0.0, 0.0],
        "rad/s: initial gimbal rates of the acceleration law (4.83) (the velocity laws start at their own)",
        dissertation=[0.0, 0.0, 0.0, 0.0],
    )
    Omega0: float = param(14.4, "rad/s: initial wheel speed Omega(0) (every wheel)", dissertation=14.4)
    P: list = param(
        [13.13, 13.04, 15.08], "N m s: rate gains [P] (diagonal) of L_r (4.61)", dissertation=[13.13, 13.04, 15.08]
    )
    K: float = param(1.70, "N m: MRP attitude gain K of L_r (4.61)", dissertation=1.70)
    K_gd: float = param(1.0, "1/s: gimbal-rate gain K_gammadot of the acceleration law (4.83)", dissertation=1.0)
    Ws0: float = param(2.0, "weight W_s0 of the RW modes (4.72)", dissertation=2.0)
    Wg: float = param(1.0, "weight W_g of the gimbals (4.72)", dissertation=1.0)
    mu: float = param(1e-9, "RW-mode weight decay mu of (4.72)", dissertation=1e-9)


@dataclass(frozen=True)
class CMGBaselineParams:
    """The classical CMG steering of 4.3.1 (Oh and Vadali's SRSL (4.92) with the gain dither (4.94)-(4.95))."""

    alpha0: float = param(0.01, "SR-inverse gain alpha_0 of (4.93) (not given in the text: ours, a sensitivity)")
    O0: float = param(0.01, "orthogonality threshold O_0 of (4.95)", dissertation=0.01)
    dP0: float = param(0.1, "N m s: dither amplitude delta P_0 of the gains (4.94)-(4.95)", dissertation=0.1)


@dataclass(frozen=True)
class Chapter4Numerics:
    """Numerical settings shared by the chapter's runs (not the dissertation's; chosen and checked here)."""

    dt: float = param(
        0.05,
        "s: fixed RK4 step (vs dt = 0.01 over 30 s of vscmg-velocity: |d sigma| 2e-7, |d gamma| 1e-4 rad, "
        "|d Omega| 3e-4 rad/s)",
    )
    record_every: int = param(2, "steps between recorded states (one row per 0.1 s)")
    servo_gain: float = param(
        20.0, "1/s: gimbal-rate servo bandwidth on MuJoCo (k dt = 1, inside RK4's stability region (2.78))"
    )
    h_bar: float = param(1.0, "N m s: momentum scale of delta (4.70) and O (4.73) (1: dimensional, as in Fig 4.4)")
    wheel_speed_limit: float = param(30.0, "rad/s: wheel-speed limit (reported as saturation, never clipped)")
    delta_tol: float = param(1e-3, "delta counts as ~0 below delta_tol (J_s Omega0)^6 (the scale of (4.70))")
    pyramid: str = param(
        "axis-lh-++++",
        "reading of the missing Fig 4.3: <skew>-<sense>-<spin signs> (eqv.vscmg.pyramid), or reference, mirrored, "
        "wie; the default scores best against 4.3.1-4.3.2 (vscmg-pyramid-score, docs/pyramid.md)",
    )


@dataclass(frozen=True)
class Section431Params(Chapter4Numerics, CMGBaselineParams, Table41Params):
    """The 4.3.1 maneuver (``vscmg-velocity``, ``vscmg-acceleration``): Table 4.1, the CMG baseline, the numerics."""

    t_final: float = param(500.0, "s: simulated time (the maneuver's duration in 4.3.1)", dissertation=500.0)


@dataclass(frozen=True)
class NullMotionParams:
    """A null motion (4.91) of 4.3.2 from rest with the station keeping off; the defaults are no. 1's (each
    case's start, weights and targets: :func:`eqv.lab.studies.vscmg_null.case_params`)."""

    sigma0: list = param([0.0, 0.0, 0.0], "initial MRP attitude sigma(0) (2.31) (the text gives none: at rest)")
    omega0: list = param([0.0, 0.0, 0.0], "rad/s: initial hub angular velocity omega(0)")
    gamma0_deg: list = param([0, 0, 0, 0], "deg: initial gimbal angles gamma(0)")
    gamma_f_deg: list = param(
        [45.0, 45.0, -45.0, -45.0],
        "deg: preferred gimbal angles gamma_f of (4.91)",
        dissertation=[45.0, 45.0, -45.0, -45.0],
    )
    Omega0: float = param(14.4, "rad/s: initial wheel speed Omega(0) (every wheel; Table 4.1's)", dissertation=14.4)
    Omega_f_factor: float = param(1.0, "preferred wheel speeds Omega_f of (4.91) as a multiple of Omega0")
    a_RW: float = param(0, "weight a_RW of the wheel-speed target of (4.91)")
    a_CMG: float = param(1, "weight a_CMG of the gimbal-angle target of (4.91)")
    k_e: float = param(0.1, "1/s: null-motion gain k_e of (4.91)", dissertation=0.1)
    Ws: float = param(2.0, "weight W_s of the RW modes, held constant in the null motions", dissertation=2.0)
    Wg: float = param(1.0, "weight W_g of the gimbals (Table 4.1's)", dissertation=1.0)
    K: float = param(0.0, "N m: MRP attitude gain K of L_r (4.61) (0: no station keeping)", dissertation=0.0)
    P: list = param([0.0, 0.0, 0.0], "N m s: rate gains [P] of L_r (4.61) (0: no station keeping)", dissertation=0.0)


@dataclass(frozen=True)
class NullParams(Chapter4Numerics, CMGBaselineParams, NullMotionParams):
    """A null-motion study (``vscmg-null-<k>``): the null motion, the CMG baseline's, the numerics."""

    t_final: float = param(60.0, "s: simulated time")
