"""VSCMG steering laws closed around the MuJoCo spacecraft (Schaub 1998, 4.2-4.3).

A *steering law* is the law interface of the loop (:class:`eqv.sim.Law`) for the VSCMGs: ``law(t, st)``
maps times ``t`` (k,) and the dissertation's states of k runs (:class:`~eqv.vscmg.model.VSCMGState`,
leading axis = run) to a :class:`Command` of k rows: wheel accelerations ``Omega_dot`` and either
gimbal accelerations ``gamma_ddot`` (acceleration law (4.83)) or gimbal rates ``gamma_dot`` (velocity
laws (4.69), (4.92), null motions (4.91)). The law factories take the analytic parameters and explicit
gains; the same law drives the MuJoCo spacecraft (:class:`SteeringLoop`, :func:`run_mujoco`) and the
velocity-level model of 4.3.1 (:mod:`eqv.vscmg.velocity_level`), and a user's numpy law of the same
shape runs in both.

On MuJoCo a commanded gimbal rate is realised by a gimbal-rate servo
``gamma_ddot = k_servo (gamma_dot_cmd - gamma_dot)``; the motor torques that realise the commanded
accelerations with the hub free come from :meth:`SpacecraftVSCMG.mixed_dynamics` (MuJoCo's M and
bias; they equal (4.26)/(4.29)). The law is evaluated at every RK4 stage (:func:`eqv.sim.simulate`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence, cast

import numpy as np
import numpy.typing as npt

from controllers import vscmg as laws
from eqv import attitude as att
from eqv.errors import InputError
from eqv.sim import Sink, State, Trajectory, simulate, simulate_batch
from eqv.system import System
from eqv.trajectories import relative_tracking_state
from eqv.vscmg import kernels
from eqv.vscmg.bridge import SpacecraftVSCMG
from eqv.vscmg.model import VSCMGParams, VSCMGState, gimbal_frames, total_inertia

__all__ = [
    "Plant",
    "make_plant",
    "Command",
    "Law",
    "velocity_law",
    "acceleration_law",
    "cmg_law",
    "null_law",
    "TrackingLaw",
    "NULL_MOTION_KINDS",
    "start_state",
    "servo_gamma_ddot",
    "run_mujoco",
    "run_mujoco_batch",
    "SteeringLaw",
    "SteeringLoop",
    "VelocitySteeringLoop",
]

#: Null-motion laws of :func:`null_law`.
NULL_MOTION_KINDS = ("vscmg", "cmg", "rw")


# ----------------------------------------------------------------------------- the plant
@dataclass(frozen=True)
class Plant:
    """The MuJoCo spacecraft: its bridge (built on the one :class:`~eqv.system.System`) and parameters.

    Attributes
    ----------
    sc : SpacecraftVSCMG
        The bridge; ``system`` and ``params`` are its System and effective parameters.
    """

    sc: SpacecraftVSCMG

    @property
    def system(self) -> System:
        """The System that :func:`eqv.sim.simulate` steps (and the bridge queries)."""
        return self.sc.system

    @property
    def params(self) -> VSCMGParams:
        """The effective parameters of the built model (:func:`~eqv.vscmg.bridge.params_from_model`)."""
        return self.sc.params


def make_plant(model_params: dict[str, Any] | None = None) -> Plant:
    """Compile the built-in ``spacecraft_vscmg`` (optionally with builder parameters) and wrap it.

    Parameters
    ----------
    model_params : dict, optional
        Parameters of :func:`eqv.spacecraft.spacecraft_vscmg` (e.g. ``gimbal_axes``, ``spin_axes``).
    """
    return Plant(SpacecraftVSCMG(System("spacecraft_vscmg", **(model_params or {}))))


# ----------------------------------------------------------------------------- laws as state -> command
@dataclass
class Command:
    """What a law asks of the VSCMGs at k states (leading axis = run), with the quantities the studies record.

    Attributes
    ----------
    Omega_dot : (k, N)
        Commanded wheel accelerations.
    L_r, L_a : (k, 3)
        Required torque and the torque the command realises in the sense of the constraint.
    delta, O : (k,)
        Singularity index (4.70) and orthogonality index (4.73).
    gamma_dot, gamma_ddot : (k, N) or None
        Commanded gimbal rates (velocity-type laws) or accelerations (acceleration law).
    extra : dict
        Law-specific signals to record, leading axis k.

    The factories' per-state kernels fill one state's command (no leading axis); :func:`_stack` puts
    rows together and :meth:`row` takes one out.
    """

    Omega_dot: np.ndarray
    L_r: np.ndarray
    L_a: np.ndarray
    delta: np.ndarray | float
    O: np.ndarray | float  # noqa: E741  (the dissertation's orthogonality index O, 4.73)
    gamma_dot: np.ndarray | None = None  # commanded gimbal rates (velocity-type laws)
    gamma_ddot: np.ndarray | None = None  # commanded gimbal accelerations (acceleration law)
    extra: dict[str, Any] = field(default_factory=dict)

    def row(self, i: int) -> "Command":
        """The command of run i (fields without the leading axis)."""
        return Command(
            self.Omega_dot[i],
            self.L_r[i],
            self.L_a[i],
            np.asarray(self.delta)[i],
            np.asarray(self.O)[i],
            None if self.gamma_dot is None else self.gamma_dot[i],
            None if self.gamma_ddot is None else self.gamma_ddot[i],
            {k: np.asarray(x)[i] for k, x in self.extra.items()},
        )


def _stack(cmds: Sequence[Command]) -> Command:
    """One command of k rows from k one-state commands."""

    def rows(xs: Sequence[Any]) -> Any:
        if xs[0] is None:
            return None
        if len(xs) == 1:  # one run (the single runs' hot path): a copy with a leading axis, as np.stack gives
            return np.array(xs[0], dtype=float)[None]
        return np.stack([np.asarray(x, dtype=float) for x in xs])

    c0 = cmds[0]
    return Command(
        rows([c.Omega_dot for c in cmds]),
        rows([c.L_r for c in cmds]),
        rows([c.L_a for c in cmds]),
        rows([c.delta for c in cmds]),
        rows([c.O for c in cmds]),
        rows([c.gamma_dot for c in cmds]),
        rows([c.gamma_ddot for c in cmds]),
        {k: rows([c.extra[k] for c in cmds]) for k in c0.extra},
    )


def states_of(st: VSCMGState) -> list[VSCMGState]:
    """The one-state VSCMGStates of a state of k rows."""
    return [
        VSCMGState(st.sigma[r], st.omega[r], st.gamma[r], st.gamma_dot[r], st.Omega[r]) for r in range(len(st.sigma))
    ]


def rows_of(*states: VSCMGState) -> VSCMGState:
    """One VSCMGState of k rows from k one-state VSCMGStates."""
    if len(states) == 1:  # one run (the single runs' hot path): copies with a leading axis, as np.stack gives
        one = states[0]
        return VSCMGState(*(np.array(getattr(one, f))[None] for f in VSCMGState.__dataclass_fields__))
    return VSCMGState(*(np.stack([getattr(x, f) for x in states]) for f in VSCMGState.__dataclass_fields__))


#: A steering law ``law(t, st) -> Command`` of k runs (leading axis = run; see the module docstring).
Law = Callable[[np.ndarray, VSCMGState], Command]


def command_at(law: Law, t: float, st: VSCMGState) -> Command:
    """The command of ``law`` at one state (fields without a leading axis) at time ``t``.

    A law of this module answers from its per-state method (``at_state``) directly; any other law is
    called with one row and its row taken out: the same numbers either way.
    """
    one = getattr(law, "at_state", None)
    if one is not None:
        return cast(Command, one(t, st))
    return law(np.array([float(t)]), rows_of(st)).row(0)


class SteeringLaw:
    """A law of the factories below: ``law(t, st) -> Command`` of k runs, all rows in one call of the law's
    compiled row kernel (each row the per-state kernel's, bit for bit), with its parameters also packed for
    the compiled variant of the closed loop (:func:`eqv.vscmg.kernels.steering_face`, through
    :class:`SteeringLoop`).

    Parameters
    ----------
    command : callable VSCMGState -> Command
        The command at one state (fields without a leading axis).
    kind : str
        One of :data:`eqv.vscmg.kernels.FACE_KINDS`.
    params : sequence of float or array
        The law's parameters in the face's order (frames g_s0, g_t0, J_s first).
    null_code : int
        The null-motion kind (``kernels.NULL_KINDS`` index) of a ``"null"`` law.
    rows : callable VSCMGState -> Command
        The command at k states (leading axis = run); the law's compiled row kernel.
    """

    def __init__(
        self,
        command: Callable[[VSCMGState], Command],
        kind: str,
        params: Sequence[Any],
        null_code: int = 0,
        *,
        rows: Callable[[VSCMGState], Command],
    ):
        self.command, self.rows = command, rows
        self.kind, self.null_code = kernels.FACE_KINDS.index(kind), int(null_code)
        self.params = np.concatenate([np.asarray(p, dtype=float).ravel() for p in params])

    def at_state(self, t: float, st: VSCMGState) -> Command:
        """The command at one state (fields without a leading axis); these laws do not depend on t."""
        return self.command(st)

    def __call__(self, t: np.ndarray, st: VSCMGState) -> Command:
        if np.ndim(st.sigma) != 2:
            raise InputError(f"a steering law takes states of k runs, sigma (k, 3); got shape {np.shape(st.sigma)}")
        return self.rows(st)


def _own(*arrays: Any) -> tuple[np.ndarray, ...]:
    """Writable C-contiguous float copies of the (read-only) parameter arrays a law's kernels take: the
    compiled face passes writable arrays, so the kernels then compile for one signature, not two."""
    return tuple(np.array(a, dtype=float, order="C") for a in arrays)


def velocity_law(
    params: VSCMGParams,
    *,
    K: float,
    P: npt.ArrayLike,
    Ws0: npt.ArrayLike,
    Wg: npt.ArrayLike,
    mu: float,
    h_bar: float = 1.0,
) -> Law:
    """VSCMG velocity steering (4.69) for the regulator L_r = K sigma + [P] omega (4.61).

    Parameters
    ----------
    params : VSCMGParams
    K : float
        Attitude gain.
    P : array_like, (3,)
        Diagonal of the rate gain [P].
    Ws0, Wg : float or (N,)
        Wheel-mode and gimbal-mode weights of [W] (4.72).
    mu : float
        Weight decay W_s = W_s0 exp(-mu delta) (4.72).
    h_bar : float
        Momentum scale of delta (4.71) and O (4.74); 1 gives the dimensional indices.
    """
    n, (Js, gs0, gt0) = params.N, _own(params.J_s, params.g_s0, params.g_t0)
    K, Pm, w0, wg, mu_, hb = _steering_gains(n, K, P, Ws0, Wg, mu, h_bar)

    consts = (gs0, gt0, Js, K, Pm, w0, wg, mu_, hb)

    def cmd(Od: Any, gd: Any, L_r: Any, L_a: Any, delta: Any, O: Any, W_s: Any) -> Command:  # noqa: E741
        return Command(Od, L_r, L_a, delta, O, gamma_dot=gd, extra={"W_s": W_s})

    def law(st: VSCMGState) -> Command:
        # the compiled face of laws.regulator_required_torque and laws.velocity_steering (4.61), (4.69)
        return cmd(*kernels.velocity_command(*consts, st.sigma, st.omega, st.gamma, st.Omega))

    def rows(st: VSCMGState) -> Command:
        return cmd(*kernels.velocity_rows(*consts, st.sigma, st.omega, st.gamma, st.Omega))

    return SteeringLaw(law, "velocity", consts, rows=rows)


def _steering_gains(
    n: int, K: float, P: npt.ArrayLike, Ws0: npt.ArrayLike, Wg: npt.ArrayLike, mu: float, h_bar: float
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, float, float]:
    """The steering laws' gains, validated once: K, the (3, 3) [P], W_s0 and W_g (N,), mu, h_bar."""
    if not mu >= 0:
        raise InputError(f"mu must be non-negative, got {mu}")
    if not (float(h_bar) > 0 and math.isfinite(float(h_bar))):
        raise InputError(f"h_bar must be a positive number, got {h_bar}")
    w0 = laws._per_vscmg(Ws0, "Ws0", n, nonneg=True)
    wg = laws._per_vscmg(Wg, "Wg", n, nonneg=True)
    return float(K), np.ascontiguousarray(laws._gain3(P), dtype=float), w0, wg, float(mu), float(h_bar)


def acceleration_law(
    params: VSCMGParams,
    *,
    K: float,
    P: npt.ArrayLike,
    K_gd: float,
    Ws0: npt.ArrayLike,
    Wg: npt.ArrayLike,
    mu: float,
    h_bar: float = 1.0,
) -> Law:
    """VSCMG acceleration steering (4.83) with the full inertias J_s, J_t, J_g.

    Parameters
    ----------
    params : VSCMGParams
    K, P, Ws0, Wg, mu, h_bar
        As in :func:`velocity_law`.
    K_gd : float
        Gimbal-rate tracking gain of (4.83).
    """
    n, (Js, Jt, Jg) = params.N, _own(params.J_s, params.J_t, params.J_g)
    gs0, gt0, gg = _own(params.g_s0, params.g_t0, params.g_g)
    K, Pm, w0, wg, mu_, hb = _steering_gains(n, K, P, Ws0, Wg, mu, h_bar)
    if not K_gd > 0:
        raise InputError(f"K_gd must be positive, got {K_gd}")
    kgd = float(K_gd)

    consts = (gs0, gt0, gg, Js, Jt, Jg, K, Pm, kgd, w0, wg, mu_, hb)

    def cmd(Od: Any, gdd: Any, L_r: Any, L_a: Any, delta: Any, O: Any, gd_d: Any) -> Command:  # noqa: E741
        return Command(Od, L_r, L_a, delta, O, gamma_ddot=gdd, extra={"gamma_dot_d": gd_d})

    def law(st: VSCMGState) -> Command:
        # the compiled face of laws.acceleration_steering (4.83); L_a is the realised torque of the
        # constraint (4.75) with the actual gimbal rates ([B] gamma_ddot included)
        return cmd(*kernels.acceleration_command(*consts, st.sigma, st.omega, st.gamma, st.gamma_dot, st.Omega))

    def rows(st: VSCMGState) -> Command:
        return cmd(*kernels.acceleration_rows(*consts, st.sigma, st.omega, st.gamma, st.gamma_dot, st.Omega))

    return SteeringLaw(law, "acceleration", (gs0, gt0, Js, gg, Jt, Jg, K, Pm, kgd, w0, wg, mu_, hb), rows=rows)


def cmg_law(
    params: VSCMGParams, *, K: float, P: npt.ArrayLike, alpha0: float, O0: float, dP0: float, h_bar: float = 1.0
) -> Law:
    """Classical single-gimbal CMG: modified SRSL (4.92)-(4.95), wheel speeds held constant.

    Parameters
    ----------
    params : VSCMGParams
    K, P, h_bar
        As in :func:`velocity_law`.
    alpha0 : float
        SR parameter scale, alpha = alpha0 exp(-delta) (4.93).
    O0, dP0 : float
        Orthogonality threshold and skew gain of the variable rate gain (4.94)-(4.95).
    """
    Js, gs0, gt0 = _own(params.J_s, params.g_s0, params.g_t0)
    Pd = np.asarray(P, float)
    if Pd.shape != (3,):
        raise InputError(f"P must be the (3,) diagonal of the nominal gain, got shape {Pd.shape}")
    if not (O0 > 0 and alpha0 >= 0 and float(h_bar) > 0):
        raise InputError(f"O0 and h_bar must be positive and alpha0 non-negative, got {O0}, {h_bar}, {alpha0}")
    K, a0, o0, dp0, hb = float(K), float(alpha0), float(O0), float(dP0), float(h_bar)

    consts = (gs0, gt0, Js, K, Pd, a0, o0, dp0, hb)

    def cmd(gd: Any, L_r: Any, L_a: Any, delta: Any, O: Any, alpha: Any, dP: Any) -> Command:  # noqa: E741
        return Command(np.zeros(np.shape(gd)), L_r, L_a, delta, O, gamma_dot=gd, extra={"alpha": alpha, "dP": dP})

    def law(st: VSCMGState) -> Command:
        # the compiled face of cmg_laws.cmg_steering (4.92)-(4.95)
        return cmd(*kernels.cmg_command(*consts, st.sigma, st.omega, st.gamma, st.Omega))

    def rows(st: VSCMGState) -> Command:
        return cmd(*kernels.cmg_rows(*consts, st.sigma, st.omega, st.gamma, st.Omega))

    return SteeringLaw(law, "cmg", consts, rows=rows)


class TrackingLaw:
    """The tracking stability constraint (4.53) met exactly, a steering law ``law(t, st) -> Command`` of k runs.

    At each state: the errors relative to ``reference`` (sigma_B/R, omega_r and its body-frame derivative,
    (4.41)-(4.44)), the required torque (4.54) and the matrices (4.52) with [D] = D1 - D2 + D3 + D4; the
    gimbals are steered toward the velocity law's rates (4.69) (gamma_ddot = K_gd (gamma_dot_d - gamma_dot),
    the preference x0 with the velocity law's Omega_dot), and the commanded accelerations are the ones
    nearest to x0 in the metric diag(1 per wheel, ``gimbal_weight`` per gimbal) that satisfy
    [D0] Omega_dot + [B] gamma_ddot = L_r - [D] gamma_dot (4.53) exactly. The dissertation's velocity and
    acceleration laws drop [B] gamma_ddot (and the servo's lag); this one keeps it, so the hub follows the
    error dynamics (4.50) up to the integration error. Ours: the text states the constraint, not a law.
    """

    def __init__(
        self,
        params: VSCMGParams,
        reference: Any,
        *,
        K: float,
        P: npt.ArrayLike,
        K_gd: float,
        Ws0: npt.ArrayLike,
        Wg: npt.ArrayLike,
        mu: float,
        gimbal_weight: float = 1e-2,
    ) -> None:
        n = params.N
        self.params, self.reference = params, reference
        self.K, self.P, w0, wg, self.mu, _ = _steering_gains(n, K, P, Ws0, Wg, mu, 1.0)
        self.Ws0, self.Wg = w0, wg
        if not (K_gd > 0 and gimbal_weight > 0):
            raise InputError(f"K_gd and gimbal_weight must be positive, got {K_gd}, {gimbal_weight}")
        self.K_gd = float(K_gd)
        self.metric = np.r_[np.ones(n), np.full(n, float(gimbal_weight))]

    def command(self, t: float, st: VSCMGState) -> Command:
        """The command at one state (fields without a leading axis)."""
        p, n = self.params, self.params.N
        gs, gt, gg = gimbal_frames(p, st.gamma)
        q = att.quat_from_mrp(st.sigma)[None]
        s, w_r, wd_r, dw = (x[0] for x in relative_tracking_state(q, st.omega[None], self.reference, np.array([t])))
        I_tot = total_inertia(p, st.gamma)
        L_r = laws.tracking_required_torque(
            s, st.omega, w_r, wd_r, I_tot, gs, gt, gg, p.J_s, st.Omega, K=self.K, P=self.P
        )
        m = laws.tracking_matrices(gs, gt, gg, p.J_s, p.J_t, p.J_g, st.Omega, st.omega, w_r)  # (4.52)
        vel = laws.velocity_steering(gs, gt, gg, p.J_s, st.Omega, st.omega, L_r, Ws0=self.Ws0, Wg=self.Wg, mu=self.mu)
        x0 = np.concatenate([vel.Omega_dot, self.K_gd * (vel.gamma_dot - st.gamma_dot)])
        A = np.hstack([m.D0, m.B])
        b = L_r - m.D @ st.gamma_dot  # (4.53)
        x = x0 + self.metric * (A.T @ np.linalg.solve((A * self.metric) @ A.T, b - A @ x0))
        L_a = m.D0 @ x[:n] + m.B @ x[n:] + m.D @ st.gamma_dot
        extra = {"sigma_BR": s, "delta_omega": dw, "omega_r": w_r, "omega_r_dot": wd_r}
        return Command(x[:n], L_r, L_a, vel.delta, vel.O, gamma_ddot=x[n:], extra=extra)

    def at_state(self, t: float, st: VSCMGState) -> Command:
        """The command at one state (fields without a leading axis) at time t."""
        return self.command(float(t), st)

    def __call__(self, t: np.ndarray, st: VSCMGState) -> Command:
        ts = np.broadcast_to(np.asarray(t, float), (len(st.sigma),))
        return _stack([self.command(float(tt), one) for tt, one in zip(ts, states_of(st))])


def null_law(
    params: VSCMGParams,
    *,
    kind: str,
    Omega_f: npt.ArrayLike,
    gamma_f: npt.ArrayLike,
    Ws: float,
    Wg: float,
    k_e: float,
    a_RW: float,
    a_CMG: float,
    alpha0: float,
    h_bar: float = 1.0,
) -> Law:
    """Null motions with the simplified [Q] = [D0 D1] (J_t, J_g neglected), constant [W]; no attitude feedback.

    Parameters
    ----------
    params : VSCMGParams
    kind : {"vscmg", "cmg", "rw"}
        ``"vscmg"``: the VSCMG null motion (4.91); ``"cmg"``: the classical CMG null motion (SR
        inverse, wheels constant); ``"rw"``: the pure reaction-wheel null motion (gimbals held; Fig
        4.12 dashed).
    Omega_f, gamma_f : array_like, (N,)
        Preferred wheel speeds and gimbal angles (4.85).
    Ws, Wg : float
        Constant wheel-mode and gimbal-mode weights of [W].
    k_e : float
        Null-motion gain (4.91).
    a_RW, a_CMG : {0, 1}
        Select the preferred wheel speeds / gimbal angles (4.86).
    alpha0 : float
        SR parameter scale of the CMG null motion, alpha = alpha0 exp(-delta) (4.93).
    h_bar : float
        Momentum scale of the recorded delta (4.71).
    """
    if kind not in NULL_MOTION_KINDS:
        raise InputError(f"null-motion kind must be 'vscmg', 'cmg' or 'rw', got {kind!r}")
    for name, a in (("a_RW", a_RW), ("a_CMG", a_CMG)):
        if a not in (0, 1):
            raise InputError(f"{name} must be 0 or 1, got {a!r}")
    if not k_e > 0:
        raise InputError(f"k_e must be positive, got {k_e}")
    n, (Js, gs0, gt0) = params.N, _own(params.J_s, params.g_s0, params.g_t0)
    code = kernels.NULL_KINDS.index(kind)
    Om_f = laws._per_vscmg(Omega_f, "Omega_f", n)
    g_f = laws._per_vscmg(gamma_f, "gamma_f", n)
    w = np.concatenate([np.full(n, float(Ws)), np.full(n, float(Wg))])
    consts = (float(k_e), float(a_RW), float(a_CMG), float(alpha0), float(h_bar))
    zero3 = np.zeros(3)
    args = (code, gs0, gt0, Js, w, Om_f, g_f, *consts)

    def law(st: VSCMGState) -> Command:
        # the compiled face of laws.null_motion (4.91), cmg_laws.cmg_null_motion and laws.rw_null_motion
        Od, gd, L_a, delta, residual = kernels.null_command(*args, st.omega, st.gamma, st.Omega)
        return Command(Od, zero3, L_a, delta, 0.0, gamma_dot=gd, extra={"null_residual": residual})

    def rows(st: VSCMGState) -> Command:
        Od, gd, L_a, delta, residual = kernels.null_rows(*args, st.omega, st.gamma, st.Omega)
        k = len(delta)
        return Command(Od, np.zeros((k, 3)), L_a, delta, np.zeros(k), gamma_dot=gd, extra={"null_residual": residual})

    return SteeringLaw(law, "null", (gs0, gt0, Js, w, Om_f, g_f, *consts), null_code=code, rows=rows)


# ----------------------------------------------------------------------------- running a law on MuJoCo
def start_state(
    plant: Plant,
    law: Law,
    *,
    sigma0: npt.ArrayLike,
    omega0: npt.ArrayLike,
    gamma0: npt.ArrayLike,
    Omega0: npt.ArrayLike,
) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo initial state whose gimbal rates equal the law's commanded rates there (velocity-type laws).

    The velocity-level simulation imposes the gimbal rates; starting the servo at them removes a
    start-up transient that is an artefact of the servo, not of the law. For a law without commanded
    rates (the acceleration law) the gimbals start at rest.

    Returns
    -------
    qpos, qvel : ndarray
    """
    sc, n = plant.sc, plant.params.N
    s0, w0 = np.asarray(sigma0, float), np.asarray(omega0, float)
    q, v = sc.state_to_mujoco(s0, w0, gamma0, np.zeros(n), Omega0)
    gd = law(np.zeros(1), rows_of(sc.read_state(q, v))).gamma_dot
    return sc.state_to_mujoco(s0, w0, gamma0, np.zeros(n) if gd is None else gd[0], Omega0)


def servo_gamma_ddot(cmd: Command, st: VSCMGState, servo_gain: float) -> np.ndarray:
    """Gimbal accelerations of a command: its own (acceleration law) or the gimbal-rate servo's.

    ``gamma_ddot = k_servo (gamma_dot_cmd - gamma_dot)`` for commanded gimbal rates.
    """
    if cmd.gamma_ddot is not None:
        return cmd.gamma_ddot
    return servo_gain * (cmd.gamma_dot - st.gamma_dot)  # gimbal-rate servo


def _signal_rows(plant: Plant, law: Law) -> Callable[..., dict[str, Any]]:
    """The recorded signals of k runs at one sample, ``rows(t, q, v, tau, qacc)`` (MuJoCo's states (k, nq),
    (k, nv), the motor forces and MuJoCo's qacc there, leading axis = run), each signal (k, ...): the
    states, the law's command for the k rows in one call, what the constraint and (4.38) say the VSCMGs
    produce, the work rate (4.96) and MuJoCo's momentum and energy (see :func:`run_mujoco`). Each row is
    the same numbers as the run alone (a run alone is k = 1)."""
    sc, par = plant.sc, plant.params
    frames = (
        np.ascontiguousarray(par.I_s, dtype=float),
        par.g_s0,
        par.g_t0,
        np.ascontiguousarray(par.g_g, dtype=float),
        par.J_s,
        par.J_t,
        par.J_g,
        par.I_Ws,
    )

    def rows(t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, qacc: np.ndarray) -> dict[str, Any]:
        st = sc.states_of(q, v)
        cmd = law(np.full(len(q), float(t)), st)
        u_s, u_g = tau[:, sc.wheel_dofs], tau[:, sc.gimbal_dofs]
        # with the *actual* gimbal rates: the torque the VSCMGs produce in the sense of the constraint;
        # the momentum split of the null-motion bound; [I] omega_dot + omega x [I] omega of (4.38) with
        # MuJoCo's omega_dot (the compiled face of regulator_matrices, gimbal_frames and total_inertia)
        L_act, h_spin, h_gimbal, hub_torque = kernels.recorded_rows(
            *frames, st.omega, st.gamma, st.gamma_dot, st.Omega, cmd.Omega_dot, np.ascontiguousarray(qacc[:, 3:6])
        )
        H_N, T = sc.momentum_and_energy(q, v)
        out = {
            "sigma": st.sigma,
            "omega": st.omega,
            "gamma": st.gamma,
            "gamma_dot": st.gamma_dot,
            "Omega": st.Omega,
            "L_r": cmd.L_r,
            "L_a": cmd.L_a,
            "u_s": u_s,
            "u_g": u_g,
            "delta": cmd.delta,
            "O": cmd.O,
            "Omega_dot": cmd.Omega_dot,
            "gamma_dot_cmd": cmd.gamma_dot if cmd.gamma_dot is not None else st.gamma_dot,
            "L_a_actual": L_act,
            "work_rate_abs": laws.absolute_work_rate(st.Omega, st.gamma_dot, u_s, u_g),  # (4.96)
            "H_N": H_N,
            "T": T,
            "h_spin": h_spin,
            "h_gimbal": h_gimbal,
            "hub_torque": hub_torque,
        }
        out.update(cmd.extra)
        return out

    return rows


def run_mujoco(
    plant: Plant,
    law: Law,
    q0: np.ndarray,
    v0: np.ndarray,
    *,
    t_final: float,
    dt: float,
    record_every: int,
    servo_gain: float,
    sinks: Sequence[Sink] = (),
    progress: bool = False,
    label: str = "mujoco",
) -> dict[str, np.ndarray]:
    """Run ``law`` on the MuJoCo spacecraft with :func:`eqv.sim.simulate`; returns the recorded signals.

    Parameters
    ----------
    plant : Plant
    law : Law
    q0, v0 : ndarray
        Initial MuJoCo state (e.g. :func:`start_state`).
    t_final, dt : float
        End time and RK4 step (s).
    record_every : int
        Record every k-th step.
    servo_gain : float
        Gimbal-rate servo bandwidth k_servo (1/s) for velocity-type laws.
    sinks : sequence of Sink
        Live consumers of the recorded rows.
    progress : bool
        Show a progress bar.
    label : str
        The run's name.

    Returns
    -------
    dict of str -> ndarray
        ``t`` and the signals: ``sigma, omega, gamma, gamma_dot, Omega`` (state), ``L_r, L_a, delta, O,
        Omega_dot, gamma_dot_cmd`` (the command), ``u_s, u_g`` (motor torques), ``L_a_actual``
        ([D0] Omega_dot + [D1] gamma_dot with the actual rates), ``work_rate_abs`` (4.96), ``H_N``
        (inertial angular momentum, world frame), ``T`` (kinetic energy), ``h_spin``, ``h_gimbal``
        (VSCMG momentum split, body frame), ``hub_torque`` ([I] omega_dot + omega x [I] omega of (4.38)
        with MuJoCo's omega_dot) and the law's ``extra`` signals.
    """
    controller = SteeringLoop(plant, law, float(servo_gain))
    rows = _signal_rows(plant, law)

    def signals(t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, data: Any) -> dict[str, Any]:
        one = rows(t, q[None], v[None], tau[None], np.asarray(data.qacc)[None])  # the batch's function, k = 1
        return {name: np.asarray(x, dtype=float)[0] for name, x in one.items()}

    traj = simulate(
        plant.system,
        controller,
        t_final=float(t_final),
        q0=q0,
        v0=v0,
        dt=float(dt),
        record_every=int(record_every),
        signals=signals,
        sinks=sinks,
        progress=progress,
        label=label,
    )
    return _signals_of(traj)


def run_mujoco_batch(
    plant: Plant,
    law: Law,
    q0: np.ndarray,
    v0: np.ndarray,
    *,
    t_final: float,
    dt: float,
    record_every: int,
    servo_gain: float,
) -> list[dict[str, np.ndarray] | Trajectory]:
    """:func:`run_mujoco` for B initial states at once (:func:`eqv.sim.simulate_batch`, the law's compiled
    face): each run's recorded signals as :func:`run_mujoco` gives them (the same run alone to rounding),
    or, for a run that failed, its partial :class:`~eqv.sim.Trajectory` (``complete`` False, ``error``).

    Parameters
    ----------
    q0, v0 : ndarray (B, nq), (B, nv)
        The runs' initial MuJoCo states.
    plant, law, t_final, dt, record_every, servo_gain
        As in :func:`run_mujoco`.
    """
    rows = _signal_rows(plant, law)

    def signals(t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, fields: Any) -> dict[str, Any]:
        return rows(t, q, v, tau, fields.qacc)

    trajs = simulate_batch(
        plant.system,
        SteeringLoop(plant, law, float(servo_gain)),
        t_final=float(t_final),
        q0=np.asarray(q0, dtype=float),
        v0=np.asarray(v0, dtype=float),
        dt=float(dt),
        record_every=int(record_every),
        signals=signals,
    )
    return [_signals_of(tr) if tr.complete else tr for tr in trajs]


def _signals_of(traj: Trajectory) -> dict[str, np.ndarray]:
    """A run's recorded signals and ``t`` (the loop's own q, v and tau left out)."""
    return {k: v for k, v in traj.arrays().items() if k not in ("q", "v", "tau")}


# ----------------------------------------------------------------------------- laws as MuJoCo controllers
class SteeringLoop:
    """A steering law closed around the MuJoCo spacecraft, a law ``loop(t, s)`` of the MuJoCo plant
    (:class:`eqv.sim.Law`): each run's dissertation state, the steering law's command for the k runs at
    once, the gimbal-rate servo (:func:`servo_gamma_ddot`) and the motor torques of the mixed dynamics
    (:meth:`SpacecraftVSCMG.motor_forces`), at each RK4 stage. A :class:`SteeringLaw` has a compiled
    variant (:meth:`compiled_batch`: the same arithmetic in one C function, with M, qfrc_bias and
    qfrc_passive from the kernel), which steps and records single runs and batches alike.

    Parameters
    ----------
    plant : Plant
    law : Law
    servo_gain : float
        k_servo (1/s).
    """

    needs: tuple[str, ...] = ()
    #: The compiled face reads M, qfrc_bias and qfrc_passive (:data:`eqv.sim.kernel.READS_DYNAMICS`).
    face_reads_dynamics = True

    def __init__(self, plant: Plant, law: Law, servo_gain: float) -> None:
        self.sc, self.law, self.k_servo = plant.sc, law, float(servo_gain)
        self._n = 1

    def __call__(self, t: np.ndarray, s: State) -> np.ndarray:
        q, v, sc = s.q, s.v, self.sc
        ones = [sc.state_of(q[r], v[r]) for r in range(len(q))]  # finite float states (a non-finite force fails)
        cmd = self.law(t, rows_of(*ones))
        gdd = servo_gamma_ddot(cmd, rows_of(*ones), self.k_servo)
        return np.stack([sc.motor_forces(q[r], v[r], gdd[r], cmd.Omega_dot[r])[0] for r in range(len(q))])

    def start(self, n: int) -> None:
        self._n = int(n)

    def compiled_batch(self) -> tuple[Any, Any, Any, np.ndarray] | None:
        """``(force, switch, select, rows)`` for :func:`eqv.sim.kernel.fused_batch_kernel`: the C function
        :func:`eqv.vscmg.kernels.steering_face` (no switches) and the runs' rows
        (:func:`eqv.vscmg.kernels.face_row`); None for a law that is not a :class:`SteeringLaw`."""
        from eqv.sim.kernel import no_switches

        law = self.law
        if not isinstance(law, SteeringLaw):
            return None
        face, none = kernels.steering_face(kernels.FACE_KINDS[law.kind]), no_switches()
        if face is None or none is None:
            return None
        sc = self.sc
        row = kernels.face_row(
            law.kind,
            law.null_code,
            law.params,
            self.k_servo,
            (sc.gimbal_qpos, sc.gimbal_dofs, sc.wheel_dofs),
            sc.system.nv,
        )
        return (face, *none, np.tile(row, (self._n, 1)))

    def face_failure(self, row: np.ndarray) -> str | None:
        """Why the compiled face failed for a run (its row), or None."""
        return kernels.face_failure(row)


# ----------------------------------------------------------------------------- batched velocity steering
class VelocitySteeringLoop(SteeringLoop):
    """VSCMG velocity steering (4.69) with the gimbal-rate servo written out in numpy over the runs, a law
    ``loop(t, s)`` (:class:`eqv.sim.Law`) that reads MuJoCo's M, bias and passive forces (``needs``).

    At each stage, for every run: the dissertation's state from MuJoCo's (short MRP set of the hub
    quaternion), the regulator's required torque (4.61), [Q] = [D0 D1] (4.62), the singularity index
    (4.70) and weights (4.72), the weighted minimum-norm command (4.69), the servo
    ``gamma_ddot = k (gamma_dot_cmd - gamma_dot)``, and the motor torques that realise the commanded
    accelerations with the hub free, from MuJoCo's M, bias and passive forces at the same state (the
    mixed dynamics of :meth:`SpacecraftVSCMG.mixed_dynamics`), all as numpy over the run axis (one
    batched 3x3 and one 6x6 solve per stage). Where numba is present the runs are stepped by the compiled
    face of :class:`SteeringLoop` instead (the per-state kernels' arithmetic); ``__call__`` is the numpy path.

    Parameters
    ----------
    plant : Plant
    K, P, Ws0, Wg, mu, h_bar
        As in :func:`velocity_law`.
    servo_gain : float
        k_servo (1/s).
    """

    needs = ("M", "qfrc_bias", "qfrc_passive")  # the numpy batch; the compiled face reads the same

    def __init__(
        self,
        plant: Plant,
        *,
        K: float,
        P: npt.ArrayLike,
        Ws0: npt.ArrayLike,
        Wg: npt.ArrayLike,
        mu: float,
        servo_gain: float,
        h_bar: float = 1.0,
    ) -> None:
        par = plant.params
        super().__init__(plant, velocity_law(par, K=K, P=P, Ws0=Ws0, Wg=Wg, mu=mu, h_bar=h_bar), servo_gain)
        self.params, self.n = par, par.N
        self.K, self.P = float(K), np.broadcast_to(np.asarray(P, float), (3,)).copy()
        self.Ws0 = np.broadcast_to(np.asarray(Ws0, float), (self.n,)).copy()
        self.Wg = np.broadcast_to(np.asarray(Wg, float), (self.n,)).copy()
        self.mu, self.h_bar = float(mu), float(h_bar)

    def __call__(self, t: np.ndarray, s: State) -> np.ndarray:
        sc, par, N = self.sc, self.params, self.n
        q, v, ids, data = s.q, s.v, s.ids, s
        beta = q[:, 3:7] / np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
        beta = np.where(beta[:, :1] < 0, -beta, beta)  # the short MRP set, |sigma| <= 1
        sigma = beta[:, 1:] / (1.0 + beta[:, :1])  # (2.31)
        omega = v[:, 3:6]
        gamma, gamma_dot, Omega = q[:, sc.gimbal_qpos], v[:, sc.gimbal_dofs], v[:, sc.wheel_dofs]
        gs, gt, _ = gimbal_frames(par, gamma)  # (k, N, 3)
        L_r = self.K * sigma + self.P * omega  # (4.61)
        ws = np.einsum("kij,kj->ki", gs, omega)  # (4.18)
        D0 = np.swapaxes(gs, 1, 2) * par.J_s  # (4.62a)
        D1 = np.swapaxes(gt, 1, 2) * (par.J_s * (Omega + ws))[:, None, :]  # (4.62b)
        Q = np.concatenate([D0, D1], axis=2)  # (4.66)
        delta = np.linalg.det(D1 @ np.swapaxes(D1, 1, 2)) / self.h_bar**2  # (4.70), (4.71)
        w = np.concatenate([self.Ws0 * np.exp(-self.mu * delta)[:, None], np.broadcast_to(self.Wg, (len(ids), N))], 1)
        A = (Q * w[:, None, :]) @ np.swapaxes(Q, 1, 2)
        eta = w * np.einsum("kji,kj->ki", Q, np.linalg.solve(A, L_r[:, :, None])[:, :, 0])  # (4.69)
        Omega_dot, gd_cmd = eta[:, :N], eta[:, N:]
        gamma_ddot = self.k_servo * (gd_cmd - gamma_dot)  # gimbal-rate servo
        # mixed dynamics with MuJoCo's M, bias, passive: hub (0:6) free, gimbal/wheel accelerations prescribed
        M = data.M
        a = np.zeros_like(v)
        a[:, sc.gimbal_dofs], a[:, sc.wheel_dofs] = gamma_ddot, Omega_dot
        net = data.qfrc_passive - data.qfrc_bias
        rhs = net[:, :6] - np.einsum("kij,kj->ki", M[:, :6, 6:], a[:, 6:])
        a[:, :6] = np.linalg.solve(M[:, :6, :6], rhs[:, :, None])[:, :, 0]
        f = np.zeros_like(v)
        f[:, 6:] = np.einsum("kij,kj->ki", M[:, 6:, :], a) - net[:, 6:]
        return f
