"""The compiled RK4 stage of a single run with ball/free joints: MuJoCo 4's RK4 tableau, libmujoco's
``mj_forwardSkip`` / ``mj_integratePos`` through ctypes and the numba kernel that calls them
(used by :class:`eqv.sim.batch._OneRun`).
"""

from __future__ import annotations

import os
from typing import Any

import mujoco
import numpy as np

from eqv.lie import _correct_into

# ----------------------------------------------------------------------------- single-run stage kernel
# MuJoCo 4's RK4 combination weights B (mj_RungeKutta; the stage nodes 0.5, 0.5, 1 are in the kernel).
_RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)


def _mujoco_c() -> Any:
    """libmujoco's ``mj_forwardSkip`` and ``mj_integratePos`` through ctypes (for a compiled stage
    kernel that calls MuJoCo without a Python round trip), or None where the library is not found."""
    import ctypes

    folder = os.path.dirname(mujoco.__file__)
    names = [n for n in os.listdir(folder) if n.startswith("libmujoco") and (".so" in n or n.endswith(".dylib"))]
    for name in sorted(names, key=len, reverse=True):
        try:
            lib = ctypes.CDLL(os.path.join(folder, name))
            fwd, ipos = lib.mj_forwardSkip, lib.mj_integratePos
        except (OSError, AttributeError):
            continue
        fwd.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
        fwd.restype = None
        ipos.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_double]
        ipos.restype = None
        return fwd, ipos
    return None


def _correct_one(out: np.ndarray, v: np.ndarray, dv: np.ndarray, va: int, h: float) -> None:
    """``rkCorrectVel`` of one joint on 1-D rows, with the arithmetic of :func:`eqv.lie.rk_correct`."""
    tmp = np.empty((3, v.shape[0]))
    for j in range(v.shape[0]):
        tmp[0, j] = out[j]
        tmp[1, j] = v[j]
        tmp[2, j] = dv[j]
    o = tmp[0:1]
    _correct_into(o, 0, va, tmp[1:2], tmp[2:3], h)
    for j in range(3):
        out[va + j] = o[0, va + j]


def _one_stage_kernel() -> Any:
    """The compiled RK4 stage of :class:`_OneRun` for models with ball/free joints: the arithmetic of
    :meth:`_OneRun.advance` and MuJoCo's own ``mj_forwardSkip`` / ``mj_integratePos`` (through
    ctypes, on this run's MjData) in one call, the law evaluated in Python between the calls. None
    without numba or the C library (then the numpy stage is used)."""
    try:
        import numba
    except ImportError:  # pragma: no cover
        return None
    c = _mujoco_c()
    if c is None:  # pragma: no cover
        return None
    mj_fwd, mj_ipos = c
    correct = numba.njit(inline="always")(_correct_one)
    b0, b1, b2, b3 = _RK4_B

    def stage(
        i: int,
        W: np.ndarray,
        qpos: np.ndarray,
        qvel: np.ndarray,
        qacc: np.ndarray,
        h: float,
        m: int,
        d: int,
        quat_dofs: np.ndarray,
    ) -> None:
        # W rows: 0 q0, 1 v0, 2-5 F0..F3, 6-8 corrected stage velocities c1..c3, 9 the position
        # increment rate dX of the next stage (or of the step), 10 the stage velocity
        nq, nv = qpos.shape[0], qvel.shape[0]
        mj_fwd(m, d, 0, 1)  # F_i at the stage state, the law's force already in qfrc_applied
        for j in range(nv):
            W[2 + i, j] = qacc[j]
        if i > 0:  # rkCorrectVel of the stage velocity just evaluated
            for j in range(nv):
                W[5 + i, j] = W[10, j]
            for k in range(quat_dofs.shape[0]):
                correct(W[5 + i], W[10], W[9], quat_dofs[k], h)
        if i < 3:
            a = 1.0 if i == 2 else 0.5
            src = 1 if i == 0 else 5 + i
            for j in range(nv):
                W[9, j] = a * W[src, j]
                vs = W[1, j] + (a * W[2 + i, j]) * h
                W[10, j] = vs
                qvel[j] = vs
        else:
            for j in range(nv):
                W[9, j] = W[1, j] * b0 + W[6, j] * b1 + W[7, j] * b2 + W[8, j] * b3
                v = W[1, j] + (W[2, j] * b0 + W[3, j] * b1 + W[4, j] * b2 + W[5, j] * b3) * h
                W[1, j] = v
                qvel[j] = v
        for j in range(nq):
            qpos[j] = W[0, j]
        mj_ipos(m, qpos.ctypes.data, W[9].ctypes.data, h)
        if i == 3:
            for j in range(nq):
                W[0, j] = qpos[j]

    return numba.njit(nogil=True)(stage)


# ----------------------------------------------------------------------------- a law's compiled face
_FUSED: dict[Any, Any] = {}


def fused_step_kernel(force: Any) -> Any:
    """One whole RK4 step of a single run with a law's compiled face ``force(args, t, qpos, qvel, qfrc)``
    (an ``njit`` function writing the generalised force into ``qfrc``) evaluated at the stages, and
    the stage arithmetic and MuJoCo calls of :func:`_one_stage_kernel`: one compiled call per step.
    Returns -1, or the stage whose force was non-finite. None without numba or the C library.
    Compiled once per face and process (the ctypes calls are not cacheable)."""
    if force in _FUSED:
        return _FUSED[force]
    stage = _one_stage_kernel()
    if stage is None:  # pragma: no cover
        _FUSED[force] = None
        return None
    import math

    import numba

    def step(
        W: np.ndarray,
        qpos: np.ndarray,
        qvel: np.ndarray,
        qacc: np.ndarray,
        qfrc: np.ndarray,
        h: float,
        t0: float,
        hold: bool,
        m: int,
        d: int,
        quat_dofs: np.ndarray,
        args: Any,
    ) -> int:
        hh = t0 + 0.5 * h
        for i in range(4):
            if i == 0 or not hold:
                force(args, t0 if i == 0 else (t0 + h if i == 3 else hh), qpos, qvel, qfrc)
                s = 0.0
                for j in range(qfrc.shape[0]):
                    s += qfrc[j]
                if not math.isfinite(s):
                    return i
            stage(i, W, qpos, qvel, qacc, h, m, d, quat_dofs)
        return -1

    kern = numba.njit(nogil=True)(step)
    _FUSED[force] = kern
    return kern
