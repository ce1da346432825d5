"""Compiled stepping: the one compiled implementation of MuJoCo 4's RK4 for the MuJoCo plant, the stage
arithmetic :func:`_stage_step_py` with libmujoco's ``mj_integratePos`` through ctypes (:mod:`eqv.mjc`),
called for a single run and for the rows of a batch (:func:`stage_kernels`, used by
:mod:`eqv.sim.batch`), and with ``mj_forwardSkip`` before it in the steps of many runs with a law's
compiled variant (:func:`fused_batch_kernel`, :func:`forces_kernel`).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np

from eqv import mjc
from eqv.lie import _correct_into
from eqv.nbcopy import copy1
from eqv.rk4 import A_SUB as _RK4_A
from eqv.rk4 import B as _RK4_B
from eqv.rk4 import C as _RK4_C

# ----------------------------------------------------------------------------- single-run stage kernel


def _mujoco_functions(*ix: int) -> tuple[int, ...] | None:
    """The addresses of libmujoco functions (indices into :func:`eqv.mjc.table`), or None."""
    table = mjc.table()
    return None if table is None else tuple(int(table[i]) for i in ix)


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


def _stage_step_py(
    i: int,
    W: np.ndarray,
    qpos: np.ndarray,
    qvel: np.ndarray,
    qacc: np.ndarray,
    h: float,
    m: int,
    quat_dofs: np.ndarray,
    ipos: int,
) -> None:
    """Stage i (0..3) of MuJoCo 4's RK4 once F_i is in ``qacc``: the one compiled implementation of the
    MuJoCo plant's RK4 (every compiled path, single runs and batches, calls it). F_i is stored, the stage
    velocity just evaluated is corrected (``rkCorrectVel``, :func:`eqv.lie.rk_correct`'s arithmetic), and
    the next stage's state (i < 3), or the step's end (i = 3, the B weights and ``mj_advance``), is
    written into ``qpos`` / ``qvel``, positions by libmujoco's ``mj_integratePos`` (address ``ipos``,
    model address ``m``). The arithmetic is :meth:`eqv.sim.batch._OneRun.advance`'s (the numpy reference).

    ``W`` rows: 0 q0, 1 v0, 2-5 F0..F3, 6-8 the corrected stage velocities c1..c3, 9 the position
    increment rate dX of the next stage (or of the step), 10 the stage velocity; at i = 3 rows 0-1 become
    the step's end state.
    """
    b0, b1, b2, b3 = _RK4_B  # eqv.rk4's weights (compile-time constants)
    nq, nv = qpos.shape[0], qvel.shape[0]
    for j in range(nv):
        W[2 + i, j] = qacc[j]
    if i > 0:  # rkCorrectVel of the stage velocity just evaluated
        for j in range(nv):
            W[5 + i, j] = W[10, j]
        for k in range(quat_dofs.shape[0]):
            _correct(W[5 + i], W[10], W[9], quat_dofs[k], h)
    if i < 3:
        a = _RK4_A[i]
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
    mjc.call_pppd(ipos, m, qpos.ctypes.data, W[9].ctypes.data, h)
    if i == 3:
        for j in range(nq):
            W[0, j] = qpos[j]


def _stage_py(
    i: int,
    W: np.ndarray,
    qpos: np.ndarray,
    qvel: np.ndarray,
    qacc: np.ndarray,
    h: float,
    m: int,
    d: int,
    quat_dofs: np.ndarray,
    fwd: int,
    ipos: int,
    skip: int = 0,
) -> None:
    """Stage i of MuJoCo 4's RK4 on one MjData (addresses m, d): ``fwd`` = libmujoco's ``mj_forwardSkip``
    (its address, as ``ipos``) evaluates F_i (the law's force already in qfrc_applied; ``skip`` =
    mjSTAGE_POS when the position stage was just computed for the law), then :func:`_stage_step_py`."""
    mjc.call_ppii(fwd, m, d, skip, 1)  # F_i at the stage state, the law's force already in qfrc_applied
    _stage_step(i, W, qpos, qvel, qacc, h, m, quat_dofs, ipos)


def _rows_stage_py(
    i: int, W: np.ndarray, Q: np.ndarray, V: np.ndarray, F: np.ndarray, h: np.ndarray, m: int,
    quat_dofs: np.ndarray, ipos: int,
) -> None:  # fmt: skip
    """:func:`_stage_step_py` of k runs (rows of W (k, 11, n), Q (k, nq), V (k, nv), F (k, nv), h (k,)),
    for the batch engine's stages (:meth:`eqv.sim.batch.BatchPlant.rk4`): each run as it is stepped alone."""
    for r in range(Q.shape[0]):
        _stage_step(i, W[r], Q[r], V[r], F[r], h[r], m, quat_dofs, ipos)


try:  # libmujoco's functions are arguments (typed by signature), so the kernels are cached on disk
    import numba as _numba

    _correct = _numba.njit(cache=True, inline="always")(_correct_one)
    _stage_step: Any = _numba.njit(cache=True, nogil=True)(_stage_step_py)
    _stage: Any = _numba.njit(cache=True, nogil=True)(_stage_py)
    _rows_stage: Any = _numba.njit(cache=True, nogil=True)(_rows_stage_py)
except ImportError:  # pragma: no cover
    _numba = None  # type: ignore[assignment]
    _stage = _stage_step = _rows_stage = None


def stage_kernels() -> tuple[Any, Any, int] | None:
    """The compiled stage arithmetic ``step(i, W, qpos, qvel, qacc, h, m, quat_dofs, ipos)`` of one run
    (:func:`_stage_step_py`), ``rows(i, W, Q, V, F, h, m, quat_dofs, ipos)`` of k runs, and ``ipos``,
    the address of libmujoco's ``mj_integratePos`` they take (passed by the caller: a partial would
    cost a Python call per stage); None without numba or the C library (then the numpy reference)."""
    c = _mujoco_functions(mjc.INTEGRATE_POS)
    if _numba is None or c is None:  # pragma: no cover
        return None
    return _stage_step, _rows_stage, c[0]


# ----------------------------------------------------------------------------- a law's batch face
#: Most components a compiled switch function may have.
MAX_SWITCHES = 8

#: C signatures of a law's batch face (``numba.cfunc``; ``row`` points at run r's row of the law's
#: per-run parameters, float64, which ``select`` may write; q, v, out are float64 arrays of nq, nv):
#: ``force(row, t, nq, nv, q, v, M, out)`` writes the generalised force on the run's selected branches
#: (``M``: for a face that reads it, the dense mass matrix at q, nv x nv row-major, followed for a face
#: that reads the dynamics by MuJoCo's qfrc_bias and qfrc_passive there, nv each; else not to be read),
#: ``switch(row, nq, nv, q, v, out) -> m`` the m <= MAX_SWITCHES components of its switch function,
#: ``select(row, nq, nv, q, v)`` selects its branches at (q, v). The kernels call them by address
#: (:func:`eqv.mjc.call_force` and its siblings).
FACE_SIGNATURES = {
    "force": "void(voidptr, float64, int64, int64, voidptr, voidptr, voidptr, voidptr)",
    "switch": "int64(voidptr, int64, int64, voidptr, voidptr, voidptr)",
    "select": "void(voidptr, int64, int64, voidptr, voidptr)",
}


def _no_switch_py(row: Any, nq: int, nv: int, q: Any, v: Any, out: Any) -> int:
    """The switch function of a law without switches (never called: such a law is not ``switched``)."""
    return 0


def _no_select_py(row: Any, nq: int, nv: int, q: Any, v: Any) -> None:
    """The branch selection of a law without switches."""


@functools.lru_cache(maxsize=1)
def no_switches() -> tuple[Any, Any] | None:
    """(switch, select) C functions for a batch face without switches; None without numba."""
    if _numba is None:  # pragma: no cover
        return None
    switch = _numba.cfunc(FACE_SIGNATURES["switch"], cache=True)(_no_switch_py)
    select = _numba.cfunc(FACE_SIGNATURES["select"], cache=True)(_no_select_py)
    return switch.ctypes, select.ctypes


#: What a batch face reads besides (q, v) (``face_reads_M``, ``face_reads_dynamics`` of the law):
#: nothing, M, or M with MuJoCo's qfrc_bias and qfrc_passive.
READS_NOTHING, READS_M, READS_DYNAMICS = 0, 1, 2


def _face_inputs_py(mj: Any, m: int) -> int:
    """Evaluate what the face reads at the MjData's state into its buffer (mj[-4]): M (nv x nv, row-major;
    ``mj_fwdPosition``, ``mj_fullM``), then qfrc_bias and qfrc_passive (nv each; ``mj_fwdVelocity``) for
    READS_DYNAMICS. Returns the stage the step's ``mj_forwardSkip`` may skip (mjSTAGE_POS / mjSTAGE_VEL)."""
    d, reads, fwdpos, fullM, Mbuf, fwdvel, bias, passive = mj[0], mj[10], mj[11], mj[12], mj[13], mj[14], mj[15], mj[16]
    if reads == READS_NOTHING:
        return 0
    mjc.call_pp(fwdpos, m, d)
    mjc.call_ppp(fullM, m, d, Mbuf.ctypes.data)
    if reads == READS_M:
        return 1  # mjSTAGE_POS
    mjc.call_pp(fwdvel, m, d)
    nv = bias.shape[0]
    for j in range(nv):
        Mbuf[nv * nv + j] = bias[j]
        Mbuf[nv * nv + nv + j] = passive[j]
    return 2  # mjSTAGE_VEL


def _one_py(
    force: Any,
    row: int,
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
    qo: np.ndarray,
    vo: np.ndarray,
    fo: np.ndarray,
) -> int:
    """One RK4 step of run r from (q0, v0) into (qo, vo), the law's force (``force``, its parameter
    row at address ``row``) at the stages; returns -1, or the stage of a non-finite force (in fo)."""
    d, qpos, qvel, qacc, qfrc, qwarm, warmstart, warm, fwd, ipos = mj[:10]
    Mbuf = mj[13]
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
        skip = 0
        if i == 0 or not hold:
            t = t0 + _RK4_C[i] * h  # the stage's node (eqv.rk4)
            skip = _face_inputs(mj, m)  # M (bias, passive) for the law; the stage's forward skips their stages
            mjc.call_force(
                force, row, t, nq, nv, qpos.ctypes.data, qvel.ctypes.data, Mbuf.ctypes.data, qfrc.ctypes.data
            )
            s = 0.0
            for j in range(nv):
                s += qfrc[j]
            if not math.isfinite(s):
                out = i
                for j in range(nv):
                    fo[j] = qfrc[j]
                break
        _stage(i, W, qpos, qvel, qacc, h, m, d, quat_dofs, fwd, ipos, skip)
    for j in range(nq):
        qo[j] = W[0, j]
    for j in range(nv):
        vo[j] = W[1, j]
        if warm:
            warmstart[r, j] = W[5, j]  # MuJoCo 4 warm-starts the next step from the last stage
    return out


def _signs_py(f: np.ndarray, nf: int, out: np.ndarray) -> None:
    """out = np.sign(f) over the nf components."""
    for j in range(nf):
        x = f[j]
        out[j] = 1.0 if x > 0 else (-1.0 if x < 0 else (0.0 if x == 0 else math.nan))


def _same_signs_py(f: np.ndarray, s0: np.ndarray, nf: int) -> bool:
    """np.all(np.sign(f) == s0) over the nf components."""
    for j in range(nf):
        x = f[j]
        sg = 1.0 if x > 0 else (-1.0 if x < 0 else (0.0 if x == 0 else math.nan))
        if not sg == s0[j]:
            return False
    return True


def _min_product_py(s0: np.ndarray, f: np.ndarray, nf: int) -> float:
    """np.min(s0 * f) over the nf components (NaN if any product is NaN)."""
    g = math.inf
    for j in range(nf):
        p = s0[j] * f[j]
        if math.isnan(p):
            return math.nan
        if p < g:
            g = p
    return g


def _steps_py(
    force: Any,
    switch: Any,
    select: Any,
    params: np.ndarray,
    rows: np.ndarray,
    Q: np.ndarray,
    V: np.ndarray,
    step0: int,
    nsteps: int,
    dt: float,
    hold: bool,
    switched: bool,
    tol: float,
    models: np.ndarray,
    model_of: np.ndarray,
    mj: Any,
    W: np.ndarray,
    quat_dofs: np.ndarray,
    Qo: np.ndarray,
    Vo: np.ndarray,
    F: np.ndarray,
    bad: np.ndarray,
    evals: np.ndarray,
    done_steps: np.ndarray,
) -> None:
    """``nsteps`` RK4 steps of the runs ``rows`` from step ``step0`` (one MjData, ``mj``), each run's
    switches located as :meth:`eqv.sim.batch.BatchPlant._split` locates them; see
    :func:`fused_batch_kernel`."""
    nq, nv = Q.shape[1], V.shape[1]
    f0, f1, fs, fe = np.empty(MAX_SWITCHES), np.empty(MAX_SWITCHES), np.empty(MAX_SWITCHES), np.empty(MAX_SWITCHES)
    f, s0 = np.empty(MAX_SWITCHES), np.empty(MAX_SWITCHES)
    qc, vc, qa, va = np.empty(nq), np.empty(nv), np.empty(nq), np.empty(nv)
    for k in range(rows.shape[0]):
        r = rows[k]
        row = params[r].ctypes.data
        m = models[model_of[r]]
        copy1(qc, Q[k])
        copy1(vc, V[k])
        bad[k] = -1
        evals[k] = 0
        done_steps[k] = 0
        for n_step in range(nsteps):
            b, n_ev = _step(
                force, switch, select, row, r, qc, vc, dt, (step0 + n_step) * dt, hold, switched, tol, m, mj, W,
                quat_dofs, qa, va, F[k], f0, f1, fs, fe, f, s0,
            )  # fmt: skip
            evals[k] += n_ev
            copy1(qc, qa)
            copy1(vc, va)
            if b >= 0 or not math.isfinite(qa.sum() + va.sum()):
                bad[k] = b if b >= 0 else 4
                break
            done_steps[k] += 1
        copy1(Qo[k], qc)
        copy1(Vo[k], vc)


def _step_py(
    force: Any,
    switch: Any,
    select: Any,
    row: int,
    r: int,
    qc: np.ndarray,
    vc: np.ndarray,
    h: float,
    t0: float,
    hold: bool,
    switched: bool,
    tol: float,
    m: int,
    mj: Any,
    W: np.ndarray,
    quat_dofs: np.ndarray,
    qa: np.ndarray,
    va: np.ndarray,
    Fk: np.ndarray,
    f0: np.ndarray,
    f1: np.ndarray,
    fs: np.ndarray,
    fe: np.ndarray,
    f: np.ndarray,
    s0: np.ndarray,
) -> tuple[int, int]:
    """One step h of run r from (qc, vc) (overwritten along a split) into (qa, va), split at the law's
    switches with ``switched``: (-1 or the stage of a non-finite force, the law's evaluations)."""
    nq, nv = qc.shape[0], vc.shape[0]
    per = 1 if hold else 4
    if not switched:
        return _one(force, row, r, qc, vc, h, t0, hold, m, mj, W, quat_dofs, qa, va, Fk), per
    # BatchPlant._step_switched, for run r
    mjc.call_select(select, row, nq, nv, qc.ctypes.data, vc.ctypes.data)
    nf = mjc.call_switch(switch, row, nq, nv, qc.ctypes.data, vc.ctypes.data, f0.ctypes.data)
    _signs(f0, nf, s0)
    b = _one(force, row, r, qc, vc, h, t0, hold, m, mj, W, quat_dofs, qa, va, Fk)
    n_ev = per
    if b < 0:
        mjc.call_switch(switch, row, nq, nv, qa.ctypes.data, va.ctypes.data, f1.ctypes.data)
        if not _same_signs(f1, s0, nf) and math.isfinite(qa.sum() + va.sum()):
            # BatchPlant._split: bracket the earliest crossing, switch branch, take the rest
            done = 0.0
            copy1(fs[:nf], f0[:nf])
            copy1(fe[:nf], f1[:nf])
            while True:
                # BatchPlant._bracket on [0, dt - done] from t0 + done
                tb, hb = t0 + done, h - done
                lo, hi = 0.0, hb
                g_lo = _min_product(s0, fs, nf)
                g_hi = _min_product(s0, fe, nf)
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
                    b = _one(force, row, r, qc, vc, x, tb, hold, m, mj, W, quat_dofs, qa, va, Fk)
                    n_ev += per
                    mjc.call_switch(switch, row, nq, nv, qa.ctypes.data, va.ctypes.data, f.ctypes.data)
                    crossed = not _same_signs(f, s0, nf)
                    g = _min_product(s0, f, nf)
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
                b = _one(force, row, r, qc, vc, hi, tb, hold, m, mj, W, quat_dofs, qa, va, Fk)
                n_ev += per
                done += hi
                copy1(qc, qa)
                copy1(vc, va)
                if b >= 0:
                    break
                mjc.call_select(select, row, nq, nv, qc.ctypes.data, vc.ctypes.data)
                mjc.call_switch(switch, row, nq, nv, qc.ctypes.data, vc.ctypes.data, fs.ctypes.data)
                _signs(fs, nf, s0)
                hr = h - done
                b = _one(force, row, r, qc, vc, hr, t0 + done, hold, m, mj, W, quat_dofs, qa, va, Fk)
                n_ev += per
                if b >= 0:
                    break
                mjc.call_switch(switch, row, nq, nv, qa.ctypes.data, va.ctypes.data, fe.ctypes.data)
                if _same_signs(fe, s0, nf) or hr <= tol or not math.isfinite(qa.sum() + va.sum()):
                    break
    return b, n_ev


def _forces_py(
    force: Any,
    select: Any,
    params: np.ndarray,
    rows: np.ndarray,
    t: float,
    Q: np.ndarray,
    V: np.ndarray,
    switched: bool,
    models: np.ndarray,
    model_of: np.ndarray,
    mj: Any,
    out: np.ndarray,
) -> None:
    """The law's forces (out, (k, nv)) of the runs ``rows`` at (t, Q, V), on the branches selected there
    (with ``switched``): the evaluation of a recorded state, which continues each run's face state (e.g.
    warm-started factors) as the stages' evaluations do."""
    qpos, qvel, qfrc, Mbuf = mj[1], mj[2], mj[4], mj[13]
    nq, nv = qpos.shape[0], qvel.shape[0]
    for k in range(rows.shape[0]):
        r = rows[k]
        row = params[r].ctypes.data
        m = models[model_of[r]]
        for j in range(nq):
            qpos[j] = Q[k, j]
        for j in range(nv):
            qvel[j] = V[k, j]
        if switched:
            mjc.call_select(select, row, nq, nv, qpos.ctypes.data, qvel.ctypes.data)
        _face_inputs(mj, m)
        mjc.call_force(force, row, t, nq, nv, qpos.ctypes.data, qvel.ctypes.data, Mbuf.ctypes.data, qfrc.ctypes.data)
        for j in range(nv):
            out[k, j] = qfrc[j]


if _numba is not None:
    _kw: dict[str, Any] = dict(cache=True, nogil=True, error_model="numpy")
    _face_inputs = _numba.njit(**_kw)(_face_inputs_py)
    _one = _numba.njit(**_kw)(_one_py)
    _signs = _numba.njit(**_kw)(_signs_py)
    _same_signs = _numba.njit(**_kw)(_same_signs_py)
    _min_product = _numba.njit(**_kw)(_min_product_py)
    _step = _numba.njit(**_kw)(_step_py)
    _steps: Any = _numba.njit(**_kw)(_steps_py)
    forces_kernel: Any = _numba.njit(**_kw)(_forces_py)
else:  # pragma: no cover
    _steps = forces_kernel = None


def fused_batch_kernel() -> Any:
    """The RK4 steps of many runs in one compiled call, each run's switches located as
    :meth:`eqv.sim.batch.BatchPlant._split` locates them:
    ``steps(force, switch, select, params, rows, Q, V, H, T0, hold, switched, tol, models, model_of,
    mj, W, quat_dofs, Qo, Vo, F, bad, evals)``.

    ``force``, ``switch``, ``select`` are a law's batch face (ctypes functions of the
    :data:`FACE_SIGNATURES`), ``params`` (n, width) its per-run rows. For each run of ``rows`` the
    state is loaded into one MjData (``mj`` = its address, qpos, qvel, qacc, qfrc_applied,
    qacc_warmstart views, the runs' warm starts (n, nv), whether to use them, and libmujoco's
    ``mj_forwardSkip`` / ``mj_integratePos``, what the face reads (READS_*), ``mj_fwdPosition`` / ``mj_fullM``,
    a buffer of nv * nv + 2 nv for M, bias and passive forces, ``mj_fwdVelocity`` and the qfrc_bias and
    qfrc_passive views) and stepped by :func:`_stage_py`; with ``switched``, a step
    in which a switch component changes sign is split at the earliest crossing, bracketed to ``tol``
    by the same Illinois iteration as :meth:`~eqv.sim.batch.BatchPlant._bracket` (the same arithmetic,
    run by run). Each run has its step length and start time, and its model (``models[model_of[r]]``,
    libmujoco addresses of models of one size); its ``qacc_warmstart`` row is loaded before and stored
    after every (sub)step when warm starts are used. ``bad[k]`` is -1, or the stage whose force was
    non-finite (then ``F[k]`` is that force); ``evals[k]`` counts the law's evaluations.

    Everything it calls is an argument typed by its signature, so the kernel is compiled once and
    cached on disk. Returns ``(steps, (mj_forwardSkip, mj_integratePos, mj_fwdPosition, mj_fullM, mj_fwdVelocity))``,
    or None without numba or the C library.
    """
    fns = _mujoco_functions(mjc.FORWARD_SKIP, mjc.INTEGRATE_POS, mjc.FWD_POSITION, mjc.FULL_M, mjc.FWD_VELOCITY)
    if _steps is None or fns is None:  # pragma: no cover
        return None
    return _steps, fns
