"""The MuJoCo spacecraft of Chapter IV: a rigid hub with N variable-speed CMGs.

:func:`spacecraft_vscmg` builds it (registered as the built-in model ``spacecraft_vscmg``);
:class:`eqv.vscmg.SpacecraftVSCMG` is the bridge to the analytic model of :mod:`eqv.vscmg.model`, and
:func:`eqv.vscmg.params_from_model` reads the model's effective parameters back, so the analytic
model and MuJoCo always use the same J_s, J_t, J_g, I_Ws.

Structure (names are the contract with :mod:`eqv.vscmg.bridge`)
--------------------------------------------------------------
* body ``hub`` with free joint ``root``: qpos[0:3] position, qpos[3:7] the quaternion beta_BN
  (scalar first, body to world), qvel[0:3] the world-frame velocity of the hub origin, qvel[3:6]
  omega_B/N in **body** components.
* for each VSCMG i: body ``gimbal{i}`` (child of the hub, frame axes (g_s0, g_t0, g_g) at gamma = 0)
  with hinge ``gimbal{i}`` about its local z = g_g (qpos = gamma_i, positive right-handed about g_g),
  carrying body ``wheel{i}`` with hinge ``wheel{i}`` about its local x = g_s (qvel = Omega_i, the
  wheel rate relative to the gimbal frame). MuJoCo orders the dofs depth first: root (6),
  gimbal0, wheel0, gimbal1, wheel1, ...
* motors ``gimbal{i}_motor`` (u_g) and ``wheel{i}_motor`` (u_s), gear 1, unlimited; applying the
  torques as ``qfrc_applied`` on the same dofs is equivalent.
* keyframe ``initial``: sigma0, omega0, gamma0, gamma-dot0, Omega0, hub at rest at the origin.
"""

from __future__ import annotations

import math
from typing import Sequence

import mujoco
import numpy as np

from eqv import models as _models
from eqv import validate as V
from eqv.errors import InputError
from eqv.vscmg.bridge import HUB_BODY, ROOT_JOINT, gimbal_name, wheel_name
from eqv.vscmg.model import VSCMGParams, pyramid_geometry

__all__ = ["spacecraft_vscmg", "realisable_split", "GIMBAL_SPIN_INERTIA"]

#: The gimbal frame's inertia about g_s when J_s = I_Ws is asked for: MuJoCo rejects zero
#: inertia (mjMINVAL), so the frame gets this floor (eqv.models.INERTIA_FLOOR) and J_s = I_Ws + 1e-12.
GIMBAL_SPIN_INERTIA = _models.INERTIA_FLOOR

_J = mujoco.mjtJoint
_G = mujoco.mjtGeom


def realisable_split(
    J_s: float, J_t: float, J_g: float, I_Ws: float, I_Wt: float, *, index: int = 0
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Split VSCMG inertias into a rigid gimbal frame and a rigid, axisymmetric wheel.

    Gimbal frame ``(I_Gs, I_Gt, I_Gg) = (J_s - I_Ws, J_t - I_Wt, J_g - I_Wt)``, wheel
    ``(I_Ws, I_Wt, I_Wt)``; both must be valid rigid-body inertias (each moment positive, at least
    ``INERTIA_FLOOR``, and the triangle inequalities A + B >= C that MuJoCo enforces).

    Returns
    -------
    (gimbal, wheel) : principal moments about (g_s, g_t, g_g).

    Raises
    ------
    ValueError
        Naming the violated condition and the realisable range.
    """
    tag = f"VSCMG {index}: "
    floor = _models.INERTIA_FLOOR
    if I_Ws <= 0:
        raise InputError(tag + f"wheel spin inertia I_Ws must be positive, got {I_Ws!r}")
    if I_Wt < I_Ws / 2 * (1 - 1e-15):
        raise InputError(
            tag + f"a rigid wheel needs transverse inertia I_Wt >= I_Ws/2 = {I_Ws / 2:g} "
            f"(triangle inequality; a thin disk has equality), got I_Wt = {I_Wt!r}"
        )
    gimbal = (J_s - I_Ws, J_t - I_Wt, J_g - I_Wt)
    for name, val, need in (
        ("J_s - I_Ws (gimbal frame about g_s)", gimbal[0], f"J_s >= I_Ws + {floor:g}"),
        ("J_t - I_Wt (gimbal frame about g_t)", gimbal[1], f"J_t >= I_Wt + {floor:g} = {I_Wt + floor:g}"),
        ("J_g - I_Wt (gimbal frame about g_g)", gimbal[2], f"J_g >= I_Wt + {floor:g} = {I_Wt + floor:g}"),
    ):
        if not val >= floor * (1 - 1e-9):
            raise InputError(
                tag + f"unrealisable inertias: {name} = {val:.6g} must be >= {floor:g} (need {need}); "
                f"with I_Ws = {I_Ws:g} a rigid wheel has I_Wt >= {I_Ws / 2:g}, so J_t and J_g must "
                f"exceed {I_Ws / 2:g} (Table 4.1's J_t = 0.04, J_g = 0.03 with J_s = I_Ws = 0.13 "
                "cannot be built)"
            )
    a, b, c = gimbal
    tol = 1e-12 * max(a, b, c)
    if a + b < c - tol or a + c < b - tol or b + c < a - tol:
        raise InputError(
            tag + f"unrealisable gimbal frame inertia (I_Gs, I_Gt, I_Gg) = ({a:.6g}, {b:.6g}, {c:.6g}) "
            "violates the triangle inequality; in particular |J_t - J_g| must not exceed "
            f"J_s - I_Ws = {a:.6g} (lower I_Ws or make J_t, J_g closer)"
        )
    return gimbal, (I_Ws, I_Wt, I_Wt)


def _quat_from_frame(F: np.ndarray) -> list[float]:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(F).ravel())
    return q.tolist()


def spacecraft_vscmg(
    *,
    I_s: Sequence[float] | Sequence[Sequence[float]] = (86.215, 85.070, 113.565),
    theta: float = math.radians(54.75),
    gimbal_axes: Sequence[Sequence[float]] | None = None,
    spin_axes: Sequence[Sequence[float]] | None = None,
    J_s: float | Sequence[float] = 0.13,
    J_t: float | Sequence[float] = 0.066,
    J_g: float | Sequence[float] = 0.066,
    I_Ws: float | Sequence[float] | None = None,
    I_Wt: float | Sequence[float] | None = None,
    gamma0: Sequence[float] = (0.0, 0.0, math.pi / 2, -math.pi / 2),
    gamma_dot0: Sequence[float] | None = None,
    Omega0: float | Sequence[float] = 14.4,
    sigma0: Sequence[float] = (0.414, 0.3, 0.2),
    omega0: Sequence[float] = (0.01, 0.05, -0.01),
    masses: Sequence[float] = (100.0, 1.0, 2.0),
    timestep: float = 0.01,
) -> mujoco.MjSpec:
    """Rigid spacecraft with N VSCMGs (Table 4.1 pyramid by default), all at the hub's centre of mass.

    Parameters
    ----------
    I_s : 3 principal moments or symmetric 3x3, kg m^2
        Hub inertia. Table 4.1's I_s already contains the VSCMGs' parallel-axis terms (text after
        (4.11)); here every gimbal and wheel body has its centre of mass **at the hub's centre of
        mass**, so there are no parallel-axis terms and the hub body's own inertia is exactly I_s.
    theta : float, rad
        Pyramid skew angle (54.75 deg), used when ``gimbal_axes`` is None (:func:`eqv.vscmg.pyramid_geometry`).
    gimbal_axes, spin_axes : (N, 3), optional
        Any N >= 2 gimbal axes g_g and gamma = 0 spin axes g_s0 (unit, g_s0 perpendicular to g_g,
        body frame). ``spin_axes`` defaults to a unit vector perpendicular to each gimbal axis.
    J_s, J_t, J_g : float or (N,), kg m^2
        Effective VSCMG inertias (gimbal frame + wheel, (4.28)).
    I_Ws : float or (N,), optional
        Wheel spin inertia; default ``J_s - 1e-12`` (the J_s = I_Ws assumption after (4.33), up to
        the gimbal frame's inertia floor :data:`GIMBAL_SPIN_INERTIA`).
    I_Wt : float or (N,), optional
        Wheel transverse inertia; default ``I_Ws / 2`` (a thin disk).
    gamma0, gamma_dot0 : (N,), rad, rad/s
        Initial gimbal angles (Table 4.1: 0, 0, 90, -90 deg, which makes delta = det(D1 D1^T) = 0 at
        t = 0) and rates (default 0).
    Omega0 : float or (N,), rad/s
        Initial wheel speeds relative to the gimbals (14.4).
    sigma0, omega0 : (3,)
        Initial MRP sigma_BN and body rates omega_B/N (rad/s, body frame).
    masses : (hub, gimbal, wheel), kg
        Masses; they do not enter the rotational dynamics (all centres of mass coincide).
    timestep : float
        RK4 step.

    Deviation from Table 4.1 (physical realisability)
    -------------------------------------------------
    Table 4.1 gives J_s = 0.13, J_t = 0.04, J_g = 0.03 and the text assumes J_s = I_Ws. A rigid wheel
    with spin inertia I_Ws has transverse inertia I_Wt >= I_Ws/2 = 0.065 (triangle inequality, which
    MuJoCo enforces), and J_t, J_g >= I_Wt, so the table's J_t, J_g cannot be built. The defaults are
    the closest valid split with J_s = I_Ws: a thin-disk wheel (0.13, 0.065, 0.065) and a light
    gimbal frame (1e-12, 0.001, 0.001) about (g_s, g_t, g_g), i.e. **J_t = J_g = 0.066** and
    J_s = 0.13 (I_Ws = 0.13 - 1e-12; a rigid gimbal frame with I_Gs ~ 0 needs I_Gt = I_Gg, hence
    J_t = J_g). Unrealisable combinations raise ValueError (:func:`realisable_split`). The analytic
    model must use the model's values: :func:`eqv.vscmg.params_from_model`.

    Returns
    -------
    mujoco.MjSpec
    """
    I_hub = np.asarray(I_s, dtype=float)
    if I_hub.shape == (3,):
        I_hub = np.diag(I_hub)
    if gimbal_axes is None:
        if spin_axes is not None:
            raise InputError("spin_axes can only be given together with gimbal_axes")
        g_g, g_s0 = pyramid_geometry(theta)
    else:
        g_g = np.asarray(gimbal_axes, dtype=float)
        if g_g.ndim != 2 or g_g.shape[1] != 3:
            raise InputError(f"gimbal_axes must have shape (N, 3), got {g_g.shape}")
        if spin_axes is None:
            g_s0 = np.array([_perpendicular(a) for a in g_g])
        else:
            g_s0 = np.asarray(spin_axes, dtype=float)
    n = g_g.shape[0]
    if n < 2:
        raise InputError(f"a VSCMG cluster needs at least 2 VSCMGs, got N = {n}")
    Jsv = V.per_element(J_s, "J_s", n, what="VSCMG")
    Iws = Jsv - GIMBAL_SPIN_INERTIA if I_Ws is None else V.per_element(I_Ws, "I_Ws", n, what="VSCMG")
    Iwt = Iws / 2 if I_Wt is None else V.per_element(I_Wt, "I_Wt", n, what="VSCMG")
    # full validation of axes and inertias by the analytic parameter set (raises ValueError)
    params = VSCMGParams(I_s=I_hub, g_g=g_g, g_s0=g_s0, J_s=Jsv, J_t=J_t, J_g=J_g, I_Ws=Iws)  # type: ignore[arg-type]  # scalars broadcast in __post_init__
    splits = [
        realisable_split(
            float(params.J_s[i]), float(params.J_t[i]), float(params.J_g[i]), float(Iws[i]), float(Iwt[i]), index=i
        )
        for i in range(n)
    ]
    ev = np.linalg.eigvalsh(params.I_s)
    if ev[0] + ev[1] < ev[2] * (1 - 1e-12):
        raise InputError(f"I_s violates the triangle inequality of a rigid body, principal moments {ev.tolist()}")
    m_hub, m_gimbal, m_wheel = (
        V.positive(v, f"parameter {k!r}")
        for k, v in zip(("hub mass", "gimbal mass", "wheel mass"), V.vector(masses, "parameter 'masses'", 3))
    )
    gam0 = V.vector(gamma0, "parameter 'gamma0'", n)
    gd0 = np.zeros(n) if gamma_dot0 is None else V.vector(gamma_dot0, "parameter 'gamma_dot0'", n)
    Om0 = V.per_element(Omega0, "Omega0", n, positive=False, what="VSCMG")
    s0, w0 = V.vector(sigma0, "parameter 'sigma0'", 3), V.vector(omega0, "parameter 'omega0'", 3)
    timestep = V.positive(timestep, "parameter 'timestep'")

    # hub: parsed from text so a full 3x3 inertia keeps its principal frame (MuJoCo 4.0.1 drops
    # fullinertia/iquat set on an MjsBody programmatically, see eqv.models.rigid_body)
    Ih = params.I_s
    if np.count_nonzero(Ih - np.diag(np.diag(Ih))) == 0:  # keep the given axes order (no re-sorting)
        inertia = 'diaginertia="' + " ".join(repr(float(x)) for x in np.diag(Ih)) + '"'
    else:
        inertia = (
            'fullinertia="'
            + " ".join(repr(float(x)) for x in (Ih[0, 0], Ih[1, 1], Ih[2, 2], Ih[0, 1], Ih[0, 2], Ih[1, 2]))
            + '"'
        )
    spec = mujoco.MjSpec.from_string(
        f'<mujoco model="spacecraft_vscmg"><worldbody><body name="{HUB_BODY}">'
        f'<freejoint name="{ROOT_JOINT}" align="false"/>'
        f'<inertial pos="0 0 0" mass="{m_hub!r}" {inertia}/></body></worldbody></mujoco>'
    )
    _models._set_options(spec, timestep)
    hub = spec.body(HUB_BODY)
    size = 0.5 * np.sqrt(np.maximum(np.trace(Ih) / 2 - np.diag(Ih), 1e-6) * 3 / 100.0)  # visual only
    hub.add_geom(type=_G.mjGEOM_BOX, size=size.tolist(), contype=0, conaffinity=0, rgba=[0.75, 0.75, 0.8, 0.35])
    r_vis = 1.2 * float(size.max())
    g_t0 = params.g_t0
    for i in range(n):
        (IGs, IGt, IGg), (IWs, IWt, _) = splits[i]
        frame = np.column_stack([params.g_s0[i], g_t0[i], params.g_g[i]])
        gim = hub.add_body(name=gimbal_name(i), pos=[0, 0, 0], quat=_quat_from_frame(frame))
        gim.add_joint(name=gimbal_name(i), type=_J.mjJNT_HINGE, axis=[0, 0, 1])
        gim.mass, gim.ipos, gim.inertia, gim.explicitinertial = m_gimbal, [0, 0, 0], [IGs, IGt, IGg], True
        color = _models._COLORS[i % len(_models._COLORS)]
        # visual only (contype 0, explicit inertial): the gimbal axis and a disk on it at r_vis;
        # the disk is drawn on the gimbal (the wheel itself sits at the centre of mass)
        gim.add_geom(
            type=_G.mjGEOM_CAPSULE,
            fromto=[0, 0, 0, 0, 0, r_vis],
            size=[0.01 * r_vis, 0, 0],
            contype=0,
            conaffinity=0,
            rgba=color,
        )
        gim.add_geom(
            type=_G.mjGEOM_CYLINDER,
            pos=[0, 0, r_vis],
            quat=[math.sqrt(0.5), 0, math.sqrt(0.5), 0],
            size=[0.25 * r_vis, 0.03 * r_vis, 0],
            contype=0,
            conaffinity=0,
            rgba=color,
        )
        whl = gim.add_body(name=wheel_name(i), pos=[0, 0, 0])
        whl.add_joint(name=wheel_name(i), type=_J.mjJNT_HINGE, axis=[1, 0, 0])
        whl.mass, whl.ipos, whl.inertia, whl.explicitinertial = m_wheel, [0, 0, 0], [IWs, IWt, IWt], True
        whl.add_geom(
            type=_G.mjGEOM_BOX,
            pos=[0, 0, 0],
            size=[0.005 * r_vis, 0.2 * r_vis, 0.01 * r_vis],
            contype=0,
            conaffinity=0,
            rgba=color,
        )
    for i in range(n):
        spec.add_actuator(
            name=f"{gimbal_name(i)}_motor",
            target=gimbal_name(i),
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            gear=[1, 0, 0, 0, 0, 0],
        )
    for i in range(n):
        spec.add_actuator(
            name=f"{wheel_name(i)}_motor",
            target=wheel_name(i),
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            gear=[1, 0, 0, 0, 0, 0],
        )
    ss = float(s0 @ s0)
    quat = np.r_[(1 - ss) / (1 + ss), 2 * s0 / (1 + ss)]  # (2.28): beta from sigma
    qpos = [0.0, 0.0, 0.0, *quat]
    qvel = [0.0, 0.0, 0.0, *w0]
    for i in range(n):
        qpos += [float(gam0[i]), 0.0]
        qvel += [float(gd0[i]), float(Om0[i])]
    _models._keyframe(spec, qpos, qvel)
    return spec


def _perpendicular(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, float)
    nrm = np.linalg.norm(a)
    if not np.isfinite(nrm) or nrm == 0:
        raise InputError(f"gimbal axis must be a non-zero finite vector, got {a.tolist()}")
    e = np.eye(3)[int(np.argmin(np.abs(a)))]
    p = np.cross(a / nrm, e)
    return p / np.linalg.norm(p)


_models.register_model(
    "spacecraft_vscmg",
    spacecraft_vscmg,
    "rigid spacecraft with 4 VSCMGs in a pyramid, Table 4.1 (J_t = J_g = 0.066, see docstring)",
)
