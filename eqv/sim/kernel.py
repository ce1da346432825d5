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


_FUSED_RUNS: dict[Any, Any] = {}
#: Most components a compiled switch function may have.
MAX_SWITCHES = 8


def fused_batch_kernel(force: Any, switch: Any, select: Any) -> Any:
    """The RK4 steps of many runs in one compiled call, each run's switches located as
    :meth:`eqv.sim.batch.BatchPlant._split` locates them.

    A law's batch face: ``force(args, r, t, qpos, qvel, qfrc)`` writes run r's force on its selected
    branches into ``qfrc``; ``switch(args, r, q, v, out)`` writes run r's switch function into ``out``
    and returns its length; ``select(args, r, q, v)`` selects run r's branches at (q, v) (in ``args``'
    live arrays). For each run of ``rows`` the state is loaded into one MjData and stepped by the
    stages of :func:`fused_step_kernel`; with ``switched``, a step in which a switch component
    changes sign is split at the earliest crossing, bracketed to ``tol`` by the same Illinois
    iteration as :meth:`~eqv.sim.batch.BatchPlant._bracket` (the same arithmetic, run by run).
    Each run has its step length and start time, and its model (``models[model_of[r]]``, libmujoco
    addresses of models of one size); its ``qacc_warmstart`` row is loaded before and stored after
    every (sub)step where ``warm``. ``bad[k]`` is -1, or the stage whose force was non-finite (then
    ``F[k]`` is that force); ``evals[k]`` counts the law's evaluations. None without numba or the C
    library. Compiled once per face and process (the ctypes calls are not cacheable).
    """
    key = (force, switch, select)
    if key in _FUSED_RUNS:
        return _FUSED_RUNS[key]
    stage = _one_stage_kernel()
    if stage is None:  # pragma: no cover
        _FUSED_RUNS[key] = None
        return None
    import math

    import numba

    jit = numba.njit(nogil=True, error_model="numpy")

    @jit
    def one(
        r: int,
        q0: np.ndarray,
        v0: np.ndarray,
        h: float,
        t0: float,
        hold: bool,
        m: int,
        mj: Any,
        W: np.ndarray,
        quat_dofs: np.ndarray,
        args: Any,
        qo: np.ndarray,
        vo: np.ndarray,
        fo: np.ndarray,
    ) -> int:
        """One RK4 step of run r from (q0, v0): (qo, vo); -1 or the stage of a non-finite force."""
        d, qpos, qvel, qacc, qfrc, qwarm, warmstart, warm = mj
        nq, nv = qpos.shape[0], qvel.shape[0]
        for j in range(nq):
            W[0, j] = q0[j]
            qpos[j] = q0[j]
        for j in range(nv):
            W[1, j] = v0[j]
            qvel[j] = v0[j]
            if warm:
                qwarm[j] = warmstart[r, j]
        out = -1
        for i in range(4):
            if i == 0 or not hold:
                force(args, r, t0 if i == 0 else (t0 + h if i == 3 else t0 + 0.5 * h), qpos, qvel, qfrc)
                s = 0.0
                for j in range(nv):
                    s += qfrc[j]
                if not math.isfinite(s):
                    out = i
                    for j in range(nv):
                        fo[j] = qfrc[j]
                    break
            stage(i, W, qpos, qvel, qacc, h, m, d, quat_dofs)
        for j in range(nq):
            qo[j] = W[0, j]
        for j in range(nv):
            vo[j] = W[1, j]
            if warm:
                warmstart[r, j] = W[5, j]  # MuJoCo 4 warm-starts the next step from the last stage
        return out

    @jit
    def same_signs(f: np.ndarray, s0: np.ndarray, nf: int) -> bool:
        """np.all(np.sign(f) == s0) over the nf components."""
        for j in range(nf):
            x = f[j]
            sg = 1.0 if x > 0 else (-1.0 if x < 0 else (0.0 if x == 0 else math.nan))
            if not sg == s0[j]:
                return False
        return True

    @jit
    def min_product(s0: np.ndarray, f: np.ndarray, nf: int) -> float:
        """np.min(s0 * f) over the nf components (NaN if any product is NaN)."""
        g = math.inf
        for j in range(nf):
            p = s0[j] * f[j]
            if math.isnan(p):
                return math.nan
            if p < g:
                g = p
        return g

    @jit
    def finite_state(q: np.ndarray, v: np.ndarray) -> bool:
        return math.isfinite(q.sum() + v.sum())

    def steps(
        rows: np.ndarray,
        Q: np.ndarray,
        V: np.ndarray,
        H: np.ndarray,
        T0: np.ndarray,
        hold: bool,
        switched: bool,
        tol: float,
        models: np.ndarray,
        model_of: np.ndarray,
        mj: Any,
        W: np.ndarray,
        quat_dofs: np.ndarray,
        args: Any,
        Qo: np.ndarray,
        Vo: np.ndarray,
        F: np.ndarray,
        bad: np.ndarray,
        evals: np.ndarray,
    ) -> None:
        nq, nv = Q.shape[1], V.shape[1]
        per = 1 if hold else 4
        f0, f1, fs, fe = np.empty(MAX_SWITCHES), np.empty(MAX_SWITCHES), np.empty(MAX_SWITCHES), np.empty(MAX_SWITCHES)
        f, s0 = np.empty(MAX_SWITCHES), np.empty(MAX_SWITCHES)
        qc, vc, qa, va = np.empty(nq), np.empty(nv), np.empty(nq), np.empty(nv)
        for k in range(rows.shape[0]):
            r = rows[k]
            h, t0 = H[k], T0[k]
            m = models[model_of[r]]
            if not switched:
                bad[k] = one(r, Q[k], V[k], h, t0, hold, m, mj, W, quat_dofs, args, Qo[k], Vo[k], F[k])
                evals[k] = per
                continue
            # BatchPlant._step_switched, for run r
            qc[:] = Q[k]
            vc[:] = V[k]
            select(args, r, qc, vc)
            nf = switch(args, r, qc, vc, f0)
            for j in range(nf):
                x = f0[j]
                s0[j] = 1.0 if x > 0 else (-1.0 if x < 0 else (0.0 if x == 0 else math.nan))
            b = one(r, qc, vc, h, t0, hold, m, mj, W, quat_dofs, args, qa, va, F[k])
            n_ev = per
            if b < 0:
                switch(args, r, qa, va, f1)
                if not same_signs(f1, s0, nf) and finite_state(qa, va):
                    # BatchPlant._split: bracket the earliest crossing, switch branch, take the rest
                    done = 0.0
                    fs[:nf] = f0[:nf]
                    fe[:nf] = f1[:nf]
                    while True:
                        # BatchPlant._bracket on [0, dt - done] from t0 + done
                        tb, hb = t0 + done, h - done
                        lo, hi = 0.0, hb
                        g_lo = min_product(s0, fs, nf)
                        g_hi = min_product(s0, fe, nf)
                        secant = g_lo > 0 and math.isfinite(g_hi)
                        for j in range(nf):
                            secant = secant and s0[j] != 0
                        side, slow, last = 0.0, 0, math.nan
                        while hi - lo > tol and b < 0:
                            a, bb, ga, gb = lo, hi, g_lo, g_hi
                            mid = 0.5 * (a + bb)
                            x = (a * gb - bb * ga) / (gb - ga)
                            ok = secant and slow < 2 and math.isfinite(x)
                            if ok and abs(x - last) < 0.5 * tol:  # converged onto one end: step past it
                                x = last - 0.9 * tol if side < 0 else last + 0.9 * tol
                            x = min(max(x, a + 0.05 * tol), bb - 0.05 * tol) if ok else mid
                            last = x
                            b = one(r, qc, vc, x, tb, hold, m, mj, W, quat_dofs, args, qa, va, F[k])
                            n_ev += per
                            switch(args, r, qa, va, f)
                            crossed = not same_signs(f, s0, nf)
                            g = min_product(s0, f, nf)
                            if crossed:
                                hi, g_hi = x, g
                                g_lo = 0.5 * ga if side < 0 else ga  # Illinois: halve the kept end
                            else:
                                lo, g_lo = x, g
                                g_hi = 0.5 * gb if side > 0 else gb
                            side = -1.0 if crossed else 1.0
                            if (hi - lo) <= 0.5 * (bb - a):
                                slow = 0
                            else:
                                slow = slow + 1 if ok else 0
                        if b >= 0:
                            break
                        b = one(r, qc, vc, hi, tb, hold, m, mj, W, quat_dofs, args, qa, va, F[k])
                        n_ev += per
                        done += hi
                        qc[:] = qa
                        vc[:] = va
                        if b >= 0:
                            break
                        select(args, r, qc, vc)
                        switch(args, r, qc, vc, fs)
                        for j in range(nf):
                            x = fs[j]
                            s0[j] = 1.0 if x > 0 else (-1.0 if x < 0 else (0.0 if x == 0 else math.nan))
                        hr = h - done
                        b = one(r, qc, vc, hr, t0 + done, hold, m, mj, W, quat_dofs, args, qa, va, F[k])
                        n_ev += per
                        if b >= 0:
                            break
                        switch(args, r, qa, va, fe)
                        if same_signs(fe, s0, nf) or hr <= tol or not finite_state(qa, va):
                            break
            bad[k] = b
            evals[k] = n_ev
            Qo[k] = qa
            Vo[k] = va

    kern = numba.njit(nogil=True, error_model="numpy")(steps)
    _FUSED_RUNS[key] = kern
    return kern
