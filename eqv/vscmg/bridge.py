"""The MuJoCo side of the VSCMG spacecraft: :class:`SpacecraftVSCMG`, a bridge built on a :class:`~eqv.system.System`.

The bridge reads the effective parameters back from a compiled ``spacecraft_vscmg`` model
(:func:`params_from_model`, see :mod:`eqv.spacecraft` for the names it relies on), maps MuJoCo states
to the dissertation's (sigma, omega, gamma, gamma-dot, Omega) and back, solves the mixed
forward/inverse dynamics (commanded gimbal and wheel accelerations in, motor torques out, hub free)
with MuJoCo's own M and bias, and gives MuJoCo's inertial angular momentum and kinetic energy.

Every physics query goes through the System (its private data, :meth:`~eqv.system.System.evaluate`,
:meth:`~eqv.system.System.mass_matrix`, :meth:`~eqv.system.System.kinetic_energy`,
:meth:`~eqv.system.System.subtree_angular_momentum`); none of them runs ``mj_forward``, so the bridge
is safe inside the control callback of :func:`eqv.sim.simulate` and in its signal functions.

Example
-------
>>> from eqv import models
>>> from eqv.system import System
>>> from eqv.vscmg import SpacecraftVSCMG, omega_dot
>>> sc = SpacecraftVSCMG(System("spacecraft_vscmg"))
>>> q, v = models.initial_state(sc.model)
>>> st = sc.read_state(q, v)                      # sigma, omega, gamma, gamma_dot, Omega
>>> mx = sc.mixed_dynamics(q, v, gamma_ddot=[0.0] * 4, Omega_dot=[0.1] * 4)
>>> tau = mx.qfrc                                 # -> qfrc_applied (controller of eqv.sim.simulate)
>>> wd = omega_dot(sc.params, st.omega, st.gamma, st.gamma_dot, st.Omega, [0.0] * 4, [0.1] * 4)
>>> bool(abs(wd - mx.omega_dot).max() < 1e-12)    # (4.38) == MuJoCo
True
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from eqv.errors import InputError, InputTypeError
from eqv.system import System
from eqv.vscmg import kernels
from eqv.vscmg.model import VSCMGParams, VSCMGState, _vec3

__all__ = [
    "HUB_BODY",
    "ROOT_JOINT",
    "gimbal_name",
    "wheel_name",
    "params_from_model",
    "MixedDynamics",
    "SpacecraftVSCMG",
]

#: Names used by :mod:`eqv.spacecraft` and read by the bridge.
HUB_BODY = "hub"
ROOT_JOINT = "root"


def gimbal_name(i: int) -> str:
    """Body and hinge-joint name of gimbal ``i`` (0-based)."""
    return f"gimbal{i}"


def wheel_name(i: int) -> str:
    """Body and hinge-joint name of wheel ``i`` (0-based)."""
    return f"wheel{i}"


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, float))
    return R.reshape(3, 3)


def params_from_model(model: mujoco.MjModel) -> VSCMGParams:
    """The effective :class:`VSCMGParams` of a compiled ``spacecraft_vscmg``-style model.

    Reads the hub inertia, the gimbal axes (gimbal hinge axes), the gamma = 0 spin axes (wheel hinge
    axes at qpos0 = 0 of the gimbal) and the inertias ``J_s = I_Gs + I_Ws``, ``J_t = I_Gt + I_Wt``,
    ``J_g = I_Gg + I_Wt``, ``I_Ws`` from the bodies, so the analytic model is the MuJoCo model.

    Raises
    ------
    ValueError
        The model does not have the expected structure (hub with a free joint, gimbal{i} children
        with one hinge each, a wheel{i} in each), the bodies' centres of mass do not all coincide
        with the hub's, a gimbal frame is not principal along (g_s, g_t, g_g), or a wheel is not
        axisymmetric about its spin axis.
    """
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, HUB_BODY)
    jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, ROOT_JOINT)
    if bid < 0 or jid < 0 or model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_FREE or model.jnt_bodyid[jid] != bid:
        raise InputError(f"expected a body {HUB_BODY!r} with a free joint {ROOT_JOINT!r} (see eqv.spacecraft)")

    def body_inertia(b: int, R_hb: np.ndarray) -> np.ndarray:
        Ri = _quat_to_mat(model.body_iquat[b])
        return R_hb @ Ri @ np.diag(model.body_inertia[b]) @ Ri.T @ R_hb.T

    def check_com(b: int, R_hb: np.ndarray, p_hb: np.ndarray, what: str) -> None:
        com = p_hb + R_hb @ model.body_ipos[b]
        if np.linalg.norm(com - model.body_ipos[bid]) > 1e-12:
            raise InputError(
                f"{what} centre of mass {com.tolist()} is not at the hub's {model.body_ipos[bid].tolist()}; "
                "the analytic model (4.36) needs every VSCMG body at the system centre of mass"
            )

    I_s = body_inertia(bid, np.eye(3))
    g_g, g_s0, Js, Jt, Jg, Iws = [], [], [], [], [], []
    i = 0
    while (gb := mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, gimbal_name(i))) >= 0:
        wb = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, wheel_name(i))
        gj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, gimbal_name(i))
        wj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, wheel_name(i))
        if (
            wb < 0
            or gj < 0
            or wj < 0
            or model.body_parentid[gb] != bid
            or model.body_parentid[wb] != gb
            or model.jnt_bodyid[gj] != gb
            or model.jnt_bodyid[wj] != wb
            or model.jnt_type[gj] != mujoco.mjtJoint.mjJNT_HINGE
            or model.jnt_type[wj] != mujoco.mjtJoint.mjJNT_HINGE
            or model.body_jntnum[gb] != 1
            or model.body_jntnum[wb] != 1
        ):
            raise InputError(f"VSCMG {i}: expected hub > {gimbal_name(i)} (one hinge) > {wheel_name(i)} (one hinge)")
        if model.qpos0[model.jnt_qposadr[gj]] != 0:
            raise InputError(f"VSCMG {i}: the gimbal joint's reference angle must be 0 (gamma is measured from qpos 0)")
        R_hg = _quat_to_mat(model.body_quat[gb])
        p_hg = model.body_pos[gb]
        R_hw = R_hg @ _quat_to_mat(model.body_quat[wb])
        p_hw = p_hg + R_hg @ model.body_pos[wb]
        check_com(gb, R_hg, p_hg, gimbal_name(i))
        check_com(wb, R_hw, p_hw, wheel_name(i))
        gg = R_hg @ model.jnt_axis[gj]
        gs = R_hw @ model.jnt_axis[wj]
        gg, gs = gg / np.linalg.norm(gg), gs / np.linalg.norm(gs)
        gt = np.cross(gg, gs)
        F = np.column_stack([gs, gt, gg])
        IG = F.T @ body_inertia(gb, R_hg) @ F
        IW = F.T @ body_inertia(wb, R_hw) @ F
        scale = max(1.0, float(np.abs(IW).max()))
        if np.abs(IG - np.diag(np.diag(IG))).max() > 1e-12 * scale:
            raise InputError(f"VSCMG {i}: gimbal frame inertia is not principal along (g_s, g_t, g_g): {IG.tolist()}")
        if np.abs(IW - np.diag(np.diag(IW))).max() > 1e-12 * scale or abs(IW[1, 1] - IW[2, 2]) > 1e-12 * scale:
            raise InputError(
                f"VSCMG {i}: wheel inertia must be diag(I_Ws, I_Wt, I_Wt) in the gimbal frame, got {IW.tolist()}"
            )
        g_g.append(gg)
        g_s0.append(gs)
        Js.append(IG[0, 0] + IW[0, 0])
        Jt.append(IG[1, 1] + IW[1, 1])
        Jg.append(IG[2, 2] + IW[2, 2])
        Iws.append(IW[0, 0])
        i += 1
    if i < 2:
        raise InputError(f"expected at least 2 VSCMGs named {gimbal_name(0)}, {gimbal_name(1)}, ..., found {i}")
    return VSCMGParams(
        I_s=I_s,
        g_g=np.array(g_g),
        g_s0=np.array(g_s0),
        J_s=np.array(Js),
        J_t=np.array(Jt),
        J_g=np.array(Jg),
        I_Ws=np.array(Iws),
    )


@dataclass(frozen=True)
class MixedDynamics:
    """Result of :meth:`SpacecraftVSCMG.mixed_dynamics`.

    Attributes
    ----------
    u_g, u_s : (N,)
        Gimbal and wheel motor torques that realise the commanded accelerations.
    omega_dot : (3,)
        The hub's resulting angular acceleration (body frame).
    qacc : (nv,)
        All generalised accelerations.
    qfrc : (nv,)
        Generalised force to apply (``qfrc_applied``): the motor torques on the gimbal and wheel
        dofs, the external torque L on the hub's rotational dofs, zero elsewhere.
    """

    u_g: np.ndarray
    u_s: np.ndarray
    omega_dot: np.ndarray
    qacc: np.ndarray
    qfrc: np.ndarray


class SpacecraftVSCMG:
    """Bridge between a spacecraft-with-VSCMGs :class:`~eqv.system.System` and the analytic model.

    Parameters
    ----------
    system : System or MjModel
        A System of a model built by :func:`eqv.spacecraft.spacecraft_vscmg` (or any model with the
        same names: body ``hub`` with free joint ``root``, children ``gimbal{i}`` / ``wheel{i}`` with
        hinge joints of the same names), in MuJoCo's velocity coordinates (``coords="q"``). A compiled
        ``MjModel`` is wrapped in a new System (which works on its own copy of the model).

    Attributes
    ----------
    system : System
        The bridge's only access to MuJoCo.
    model : MjModel
        ``system.model``.
    params : VSCMGParams
        The model's effective parameters (:func:`params_from_model`).
    N : int
    hub_dofs : (6,) int
        Free-joint dofs 0-5: world linear velocity of the hub origin (0:3), body angular velocity (3:6).
    joint_dofs : (2N,) int
        Dofs 6..nv-1 (gimbal and wheel hinges in MuJoCo order).
    gimbal_dofs, wheel_dofs, gimbal_qpos, wheel_qpos : (N,) int
        MuJoCo dof / qpos addresses of gamma_i and the wheel angles (MuJoCo orders the dofs depth
        first: gimbal0, wheel0, gimbal1, wheel1, ...).
    """

    def __init__(self, system: System | mujoco.MjModel) -> None:
        if isinstance(system, mujoco.MjModel):
            system = System(system)
        if not isinstance(system, System):
            raise InputTypeError(
                f"system must be an eqv.system.System or a compiled mujoco.MjModel, got {type(system).__name__}"
            )
        if not system.identity:
            raise InputError("the bridge needs a System in MuJoCo's velocity coordinates (coords='q')")
        self.system = system
        model = system.model
        self.params = params_from_model(model)
        self.N = self.params.N
        j = model.joint(ROOT_JOINT)
        self.hub_body = int(model.body(HUB_BODY).id)
        self.root_qpos = int(j.qposadr[0])
        self.hub_dofs = np.arange(int(j.dofadr[0]), int(j.dofadr[0]) + 6)
        # int64 indices (kernels.mixed_qfrc passes them to the faces' kernel as floats, as the faces' rows hold them)
        self.gimbal_dofs = np.array([model.joint(gimbal_name(i)).dofadr[0] for i in range(self.N)], dtype=np.int64)
        self.wheel_dofs = np.array([model.joint(wheel_name(i)).dofadr[0] for i in range(self.N)], dtype=np.int64)
        self.gimbal_qpos = np.array([model.joint(gimbal_name(i)).qposadr[0] for i in range(self.N)])
        self.wheel_qpos = np.array([model.joint(wheel_name(i)).qposadr[0] for i in range(self.N)])
        if self.hub_dofs[0] != 0 or self.root_qpos != 0:
            raise InputError("the hub's free joint must be the model's first joint (dofs 0-5)")
        self.joint_dofs = np.arange(6, model.nv)  # gimbal and wheel dofs in MuJoCo order
        if model.nv != 6 + 2 * self.N:
            raise InputError(f"expected nv = 6 + 2N = {6 + 2 * self.N}, got {model.nv}")

    @property
    def model(self) -> mujoco.MjModel:
        """The System's (private copy of the) model."""
        return self.system.model

    # ---------------------------------------------------------------- state maps
    def read_state(self, qpos: npt.ArrayLike, qvel: npt.ArrayLike) -> VSCMGState:
        """The dissertation's state of a MuJoCo state.

        Parameters
        ----------
        qpos, qvel : array_like, (nq,), (nv,)

        Returns
        -------
        VSCMGState
            sigma (the short MRP set of the hub quaternion qpos[3:7]), omega (body), gamma, gamma-dot, Omega.
        """
        q, v = self.system.check_state(qpos, qvel)
        return self.state_of(q, v)

    def state_of(self, q: np.ndarray, v: np.ndarray) -> VSCMGState:
        """:meth:`read_state` without its checks, for the float (nq,), (nv,) states the loop produces."""
        sigma, omega = kernels.hub_state(q, v)  # the short MRP set (|sigma| <= 1) of qpos[3:7], (2.27)
        return VSCMGState(
            sigma=sigma, omega=omega, gamma=q[self.gimbal_qpos], gamma_dot=v[self.gimbal_dofs], Omega=v[self.wheel_dofs]
        )

    def states_of(self, q: np.ndarray, v: np.ndarray) -> VSCMGState:
        """:meth:`state_of` of k rows q (k, nq), v (k, nv): a VSCMGState of k rows (leading axis = run)."""
        sigma, omega = kernels.hub_states(q, v)  # the short MRP set of each row's qpos[3:7], (2.31)
        c = np.ascontiguousarray  # the columns in C order whatever k (numpy's fancy index gives F for k > 1):
        # one compiled variant of the rows kernels, not a second for the layout
        return VSCMGState(sigma, omega, c(q[:, self.gimbal_qpos]), c(v[:, self.gimbal_dofs]), c(v[:, self.wheel_dofs]))

    def state_to_mujoco(
        self,
        sigma: npt.ArrayLike,
        omega: npt.ArrayLike,
        gamma: npt.ArrayLike,
        gamma_dot: npt.ArrayLike,
        Omega: npt.ArrayLike,
        *,
        wheel_angles: npt.ArrayLike | None = None,
        position: npt.ArrayLike = (0.0, 0.0, 0.0),
        velocity: npt.ArrayLike = (0.0, 0.0, 0.0),
    ) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) from the dissertation's state.

        Parameters
        ----------
        sigma, omega : array_like, (3,)
            Hub MRP sigma_BN and body angular velocity.
        gamma, gamma_dot, Omega : array_like, (N,)
        wheel_angles : array_like, (N,), optional
            Wheel rotation angles (default 0).
        position, velocity : array_like, (3,)
            Hub origin position and world-frame velocity (default at rest at the origin).
        """
        from eqv.attitude import quat_from_mrp

        n = self.N
        q, v = np.zeros(self.model.nq), np.zeros(self.model.nv)
        q[self.root_qpos : self.root_qpos + 3] = np.asarray(position, float)
        q[self.root_qpos + 3 : self.root_qpos + 7] = quat_from_mrp(np.asarray(sigma, float))
        v[self.hub_dofs[:3]] = np.asarray(velocity, float)
        v[self.hub_dofs[3:]] = _vec3("omega", omega)
        for name, x, idx, arr in (
            ("gamma", gamma, self.gimbal_qpos, q),
            ("gamma_dot", gamma_dot, self.gimbal_dofs, v),
            ("Omega", Omega, self.wheel_dofs, v),
            ("wheel_angles", np.zeros(n) if wheel_angles is None else wheel_angles, self.wheel_qpos, q),
        ):
            a = np.asarray(x, float)
            if a.shape != (n,):
                raise InputError(f"{name} must have shape ({n},), got {a.shape}")
            arr[idx] = a
        return q, v

    # ---------------------------------------------------------------- dynamics through the System
    def mixed_dynamics(
        self,
        qpos: npt.ArrayLike,
        qvel: npt.ArrayLike,
        gamma_ddot: npt.ArrayLike,
        Omega_dot: npt.ArrayLike,
        *,
        L: npt.ArrayLike | None = None,
    ) -> MixedDynamics:
        """Motor torques that realise commanded gimbal and wheel accelerations, hub free (MuJoCo's M, bias).

        Partition the dofs into hub (h, free: its generalised force is the external load) and joints
        (j, accelerations prescribed). With ``M qacc + bias = passive + f``:
        ``qacc_h = M_hh^-1 (f_h + passive_h - bias_h - M_hj qacc_j)`` and
        ``f_j = M_jh qacc_h + M_jj qacc_j + bias_j - passive_j``; ``f_j`` are u_g, u_s (= (4.29), (4.26)).

        Parameters
        ----------
        qpos, qvel : array_like
            MuJoCo state.
        gamma_ddot, Omega_dot : array_like, (N,)
            Commanded gimbal and wheel (relative) accelerations.
        L : array_like, (3,), optional
            External torque on the hub, body frame (default 0); no external force.

        Returns
        -------
        MixedDynamics
        """
        n = self.N
        gdd, Omd = np.asarray(gamma_ddot, float), np.asarray(Omega_dot, float)
        if gdd.shape != (n,) or Omd.shape != (n,):
            raise InputError(f"gamma_ddot and Omega_dot must have shape ({n},), got {gdd.shape}, {Omd.shape}")
        q, v = self.system.check_state(qpos, qvel)
        f, a = self.motor_forces(q, v, gdd, Omd, None if L is None else _vec3("L", L))
        return MixedDynamics(u_g=f[self.gimbal_dofs], u_s=f[self.wheel_dofs], omega_dot=a[3:6].copy(), qacc=a, qfrc=f)

    def motor_forces(
        self, q: np.ndarray, v: np.ndarray, gdd: np.ndarray, Omd: np.ndarray, L: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(qfrc, qacc)`` of :meth:`mixed_dynamics` without its checks, for the loop's float states and
        (N,) accelerations (``L`` a (3,) float array or None)."""
        ev = self.system._evaluate(q, v, need_mass=True)  # position/velocity stages, no mj_forward; unchecked
        net = ev["passive"] - ev["bias"]
        if L is not None:
            net[3:6] += L  # free-joint rotational generalised force = body-frame torque
        # hub dofs 0:6 free, joint dofs 6:nv prescribed
        f, a = kernels.mixed_qfrc(ev["M"], net, self.gimbal_dofs, self.wheel_dofs, gdd, Omd)
        if L is not None:
            f[3:6] = L
        return f, a

    def joint_force(self, u_g: npt.ArrayLike, u_s: npt.ArrayLike, *, L: npt.ArrayLike | None = None) -> np.ndarray:
        """The (nv,) generalised force (for ``qfrc_applied``) of motor torques u_g, u_s and hub torque L (body)."""
        n = self.N
        ug, us = np.asarray(u_g, float), np.asarray(u_s, float)
        if ug.shape != (n,) or us.shape != (n,):
            raise InputError(f"u_g and u_s must have shape ({n},), got {ug.shape}, {us.shape}")
        f = np.zeros(self.model.nv)
        f[self.gimbal_dofs], f[self.wheel_dofs] = ug, us
        f[self.hub_dofs[3:]] = _vec3("L", L)
        return f

    def forward(self, qpos: npt.ArrayLike, qvel: npt.ArrayLike, qfrc: npt.ArrayLike) -> np.ndarray:
        """MuJoCo's qacc = M^-1 (qfrc + passive - bias) for the applied generalised force ``qfrc`` (nv,).

        :meth:`System.evaluate` (no ``mj_forward``, so it is safe inside a control callback; the model
        has no constraints) and a dense solve with its M.
        """
        f = np.asarray(qfrc, float)
        if f.shape != (self.model.nv,):
            raise InputError(f"qfrc must have shape ({self.model.nv},), got {f.shape}")
        q, v = self.system.check_state(qpos, qvel)
        ev = self.system.evaluate(q, v, f, need_mass=True)
        return np.linalg.solve(ev["M"], ev["f"])

    def mass_matrix(self, qpos: npt.ArrayLike) -> np.ndarray:
        """MuJoCo's dense M (nv, nv) at ``qpos``."""
        return self.system.mass_matrix(np.asarray(qpos, dtype=float))

    def angular_momentum(self, qpos: npt.ArrayLike, qvel: npt.ArrayLike) -> np.ndarray:
        """MuJoCo's inertial angular momentum about the system centre of mass, world frame: H_N (mj_subtreeVel)."""
        return self.system.subtree_angular_momentum(self.hub_body, np.asarray(qpos, float), np.asarray(qvel, float))

    def hub_dcm_NB(self, qpos: npt.ArrayLike) -> np.ndarray:
        """[NB] of the hub (body to world) from qpos."""
        q = np.asarray(qpos, float)
        quat = q[self.root_qpos + 3 : self.root_qpos + 7]
        return _quat_to_mat(quat / np.linalg.norm(quat))

    def momentum_and_energy(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`angular_momentum` (k, 3) and :meth:`kinetic_energy` (k,) of k rows q (k, nq), v (k, nv) in one
        pass over the rows (:meth:`eqv.system.System.momentum_and_energy_rows`; no checks)."""
        return self.system.momentum_and_energy_rows(self.hub_body, q, v)

    def kinetic_energy(self, qpos: npt.ArrayLike, qvel: npt.ArrayLike) -> float:
        """MuJoCo's kinetic energy (mj_energyVel), translation of the hub included."""
        return self.system.kinetic_energy(np.asarray(qpos, float), np.asarray(qvel, float))
