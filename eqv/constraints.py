"""Pfaffian constraints A(q) w = 0 on the EQV equations (3.38)-(3.56), and the brute-force DAE baseline.

Constraint rows are world-axis components of site velocities, A_q = rows of ``mj_jacSite``'s jacp,
so ``A_q v`` is the constrained site velocity (for the forked chain, the hand's y-velocity, (3.68)).
In the velocity coordinates w = T v of :class:`eqv.dynamics.System`, A_x = A_q T^-1. The time
derivative ``A-dot`` comes from ``mj_jacDot`` (verified against a central difference of A along v in
the tests). The constraints are scleronomic (b = 0).

EQV form (x coordinates): B = A_x C^T S^-1 (3.29), Bdot = (Adot_x C^T + A_x Cdot^T - B Sdot) S^-1
(3.41), a1 = the unconstrained eta-dot (3.43a), a2 = -Bdot eta (3.43b), Delta = B B^T (3.44),
lambda = Delta^-1 (B a1 - a2) (3.47) and eta-dot = a1 - B^T lambda (3.46). Delta^-1 is either taken
directly (an m x m solve; "direct") or from eigenfactors of Delta carried as extra states (C_Delta,
S_Delta) with beta = C_Delta Deltadot C_Delta^T (3.51 with errata), Deltadot = Bdot B^T + B Bdot^T
(3.52), (3.53)-(3.56) ("eigen"), so that Delta^-1 = C_Delta^T S_Delta^-2 C_Delta (3.49)-(3.50).

Drift: the constraint is enforced at acceleration level, so A w and the site position drift with
the integration error. Optional Baumgarte stabilisation adds ``-2 alpha (A w) - beta^2 g(q)`` to a2,
where g is the site-coordinate error from its initial value (these rows are holonomic: a site
coordinate held fixed); the default is none (alpha = beta = 0), and the studies report the drift.

The DAE baseline integrates (q, v) with ``[[M_x, A_x^T], [A_x, 0]] [w-dot; lambda] = [f_x; -Adot_x w]``
solved by LU at every evaluation.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Sequence

import mujoco
import numpy as np

from eqv import eigenfactors as ef
from eqv import mjc, rk23
from eqv import models as _models
from eqv.dynamics import Controller, EQVModel, EQVState, _core, _terms, eqv_rates
from eqv.errors import InputError, RunInterrupted, SimulationError
from eqv.nbcopy import copy1, copy2
from eqv.rk4 import B as _RK4_B
from eqv.rk4 import C as _RK4_C
from eqv.system import MDOT_STEP, System, _forces_kernel, _site_rows_kernel, _unpack_context

#: Delta = B B^T is declared singular (linearly dependent constraints) below this reciprocal condition.
DEPENDENCE_TOL = 1e-12


class Pfaffian:
    """Site-velocity constraint rows of a model, in a :class:`System`' velocity coordinates.

    Parameters
    ----------
    system : System
    rows : sequence of (site name, axis index), optional
        Default: the model's declared rows (:func:`eqv.models.pfaffian_rows`).
    """

    def __init__(self, system: System, rows: Sequence[tuple[str, int]] | None = None) -> None:
        self.system = system
        m = system.model
        rows = list(_models.pfaffian_rows(m) if rows is None else rows)
        if not rows:
            raise InputError("no Pfaffian constraint rows: the model declares none and none were given")
        self.rows: list[tuple[int, int]] = []
        for site, axis in rows:
            sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site) if isinstance(site, str) else int(site)
            if sid < 0 or sid >= m.nsite:
                raise InputError(f"unknown site {site!r}")
            if axis not in (0, 1, 2):
                raise InputError(f"axis must be 0, 1 or 2 (x, y, z), got {axis!r}")
            self.rows.append((sid, int(axis)))
        self.m = len(self.rows)
        self.p0: np.ndarray | None = None
        self._kernel_rows: tuple[tuple[tuple[int, int], ...], np.ndarray] | None = None

    def evaluate(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A_x, Adot_x, g) at (q, v): rows (m, nv), their time derivative, site coordinates (m,)."""
        A, Ad, g = self.system.site_rows(self.rows, q, v)
        if not self.system.identity:
            A, Ad = A @ self.system.Xi, Ad @ self.system.Xi
        return A, Ad, g

    def error(self, q: np.ndarray) -> np.ndarray:
        """Site-coordinate error g(q) - g(q0) (after :meth:`set_reference`)."""
        _, _, g = self.evaluate(q, np.zeros(self.system.nv))
        return g - (self.p0 if self.p0 is not None else 0.0)

    def set_reference(self, q0: np.ndarray) -> None:
        _, _, self.p0 = self.evaluate(q0, np.zeros(self.system.nv))

    def kernel_rows(self) -> np.ndarray:
        """The rows for the compiled kernels: (m, 3) int64 of (site id, axis, site's body id), built once
        per set of rows (the compiled steps ask at every step)."""
        key = tuple(self.rows)
        if self._kernel_rows is None or self._kernel_rows[0] != key:
            bodies = self.system.model.site_bodyid
            rows = np.array([(sid, axis, bodies[sid]) for sid, axis in key], dtype=np.int64).reshape(-1, 3)
            self._kernel_rows = (key, rows)
        return self._kernel_rows[1]


def _compiled_context(system: System, controller: Any, con: Pfaffian) -> tuple[Any, ...] | None:
    """(context, X, Xi, identity, rows, p0) for the compiled steps, or None where they do not apply: a
    controller (a Python call per stage), ball/free joints (rk4_step's other schemes), no reference yet."""
    ctx = system.kernel_context()
    if ctx is None or controller is not None or system.quaternion_addresses or con.p0 is None:
        return None
    return ctx, system.X, system.Xi, system.identity, con.kernel_rows(), con.p0


def check_independent(Delta: np.ndarray) -> None:
    """Raise ValueError if Delta = B B^T (or A M^-1 A^T) is singular: linearly dependent constraints."""
    lam = np.linalg.eigvalsh(Delta)
    if lam.min() <= DEPENDENCE_TOL * max(lam.max(), np.finfo(float).tiny):
        raise InputError(f"the constraints are linearly dependent (eigenvalues of Delta = B B^T: {lam.tolist()})")


@dataclass(frozen=True)
class ConstrainedRates:
    """Constrained EQV right-hand side at one state."""

    v: np.ndarray
    eta_dot: np.ndarray
    C_dot: np.ndarray
    S_dot: np.ndarray
    lam: np.ndarray  # (3.47)
    B: np.ndarray  # (3.29)
    B_dot: np.ndarray  # (3.41)
    Delta_dot: np.ndarray  # (3.52)
    omega: np.ndarray
    near_equal: bool


def constrained_rates(
    system: System,
    con: Pfaffian,
    q: np.ndarray,
    eta: np.ndarray,
    factors: ef.Eigenfactors,
    tau: np.ndarray | None = None,
    *,
    delta_inv: np.ndarray | None = None,
    alpha: float = 0.0,
    beta: float = 0.0,
    eps: float = ef.OMEGA_EPS,
    fallback: np.ndarray | None = None,
) -> ConstrainedRates:
    """Constrained eta-dot (3.46) and multipliers (3.47).

    ``delta_inv`` is Delta^-1 from integrated eigenfactors (3.49); None takes it directly (m x m solve).
    """
    r = eqv_rates(system, q, eta, factors, tau, eps=eps, fallback=fallback)
    A, Ad, g = con.evaluate(q, r.v)
    S, C = factors.S, factors.C
    B = (A @ C.T) / S  # (3.29)
    Bd = (Ad @ C.T + A @ r.C_dot.T - B * r.S_dot) / S  # (3.41)
    a1 = r.eta_dot  # (3.43a)
    a2 = -Bd @ eta  # (3.43b)
    if alpha or beta:
        err = g - (con.p0 if con.p0 is not None else g)
        a2 = a2 - 2.0 * alpha * (B @ eta) - beta * beta * err  # Baumgarte
    Delta = B @ B.T  # (3.44)
    rhs = B @ a1 - a2
    if delta_inv is None:
        check_independent(Delta)
        lam = np.linalg.solve(Delta, rhs)  # (3.47), Delta^-1 directly
    else:
        lam = delta_inv @ rhs  # (3.47) with (3.49)
    eta_dot = a1 - B.T @ lam  # (3.46) / (3.50)
    return ConstrainedRates(
        v=r.v,
        eta_dot=eta_dot,
        C_dot=r.C_dot,
        S_dot=r.S_dot,
        lam=lam,
        B=B,
        B_dot=Bd,
        Delta_dot=Bd @ B.T + B @ Bd.T,
        omega=r.omega,
        near_equal=r.near_equal,
    )  # (3.52)


def _constrained_py(
    C: np.ndarray,
    S: np.ndarray,
    eta: np.ndarray,
    Md: np.ndarray,
    f: np.ndarray,
    A: np.ndarray,
    Ad: np.ndarray,
    err: np.ndarray,
    alpha: float,
    beta: float,
    CD: np.ndarray,
    SD: np.ndarray,
    eps: float,
    fallback: np.ndarray,
    has_fallback: bool,
):
    """Fused (3.21), (3.31)-(3.37) and (3.29), (3.41)-(3.56) after the MuJoCo evaluations: the
    compiled face of :func:`constrained_rates` (with Delta's eigenfactors ``CD``, ``SD``; ``SD`` of
    size 0 takes Delta^-1 by a solve). Returns ``(w, eta_dot, C_dot, S_dot, Omega, near, lam, B, B_dot,
    Delta_dot, CD_dot, SD_dot, dependent)``."""
    n, mc = S.shape[0], A.shape[0]
    w, a1, Cd, Sd, Om, _, near = _core(C, S, Md, f, eta, eps, fallback, has_fallback)
    B, Bd = np.empty((mc, n)), np.empty((mc, n))
    for r in range(mc):  # (3.29), (3.41)
        for i in range(n):
            ac, adc, acd = 0.0, 0.0, 0.0
            for k in range(n):
                ac += A[r, k] * C[i, k]
                adc += Ad[r, k] * C[i, k]
                acd += A[r, k] * Cd[i, k]
            B[r, i] = ac / S[i]
            Bd[r, i] = (adc + acd - B[r, i] * Sd[i]) / S[i]
    rhs = np.empty(mc)
    for r in range(mc):
        b1, bde, be = 0.0, 0.0, 0.0
        for i in range(n):
            b1 += B[r, i] * a1[i]
            bde += Bd[r, i] * eta[i]
            be += B[r, i] * eta[i]
        a2 = -bde  # (3.43b)
        if alpha != 0.0 or beta != 0.0:
            a2 = a2 - 2.0 * alpha * be - beta * beta * err[r]  # Baumgarte
        rhs[r] = b1 - a2
    Delta, Dd = np.empty((mc, mc)), np.empty((mc, mc))
    for r in range(mc):  # (3.44), (3.52)
        for c in range(mc):
            dd, ddot = 0.0, 0.0
            for i in range(n):
                dd += B[r, i] * B[c, i]
                ddot += Bd[r, i] * B[c, i] + B[r, i] * Bd[c, i]
            Delta[r, c] = dd
            Dd[r, c] = ddot
    dependent = False
    md = SD.shape[0]
    CDd, SDd = np.zeros((md, md)), np.zeros(md)
    if md == 0:
        ev = np.linalg.eigvalsh(Delta)
        dependent = ev[0] <= DEPENDENCE_TOL * max(ev[-1], 2.2250738585072014e-308)
        lam = np.linalg.solve(Delta, rhs) if not dependent else np.zeros(mc)  # (3.47)
    else:
        lam = np.zeros(mc)
        for r in range(mc):  # (3.47) with Delta^-1 = C_D^T S_D^-2 C_D (3.49)
            acc = 0.0
            for c in range(mc):
                dinv = 0.0
                for k in range(md):
                    dinv += CD[k, r] / (SD[k] * SD[k]) * CD[k, c]
                acc += dinv * rhs[c]
            lam[r] = acc
        bm = CD @ Dd @ CD.T  # (3.51) with errata
        OmD = np.zeros((md, md))
        for i in range(md):  # (3.53)-(3.54), 0 on near-equal pairs
            for j in range(i + 1, md):
                li, lj = SD[i] * SD[i], SD[j] * SD[j]
                gap = lj - li
                if abs(gap) < eps * max(li, lj):
                    continue
                oij, oji = bm[i, j] / gap, bm[j, i] / (li - lj)
                OmD[i, j] = 0.5 * (oij - oji)
                OmD[j, i] = 0.5 * (oji - oij)
        CDd = -OmD @ CD  # (3.56)
        for i in range(md):
            SDd[i] = 0.5 * bm[i, i] / SD[i]  # (3.55)
    eta_dot = np.empty(n)
    for i in range(n):  # (3.46) / (3.50)
        acc = a1[i]
        for r in range(mc):
            acc -= B[r, i] * lam[r]
        eta_dot[i] = acc
    return w, eta_dot, Cd, Sd, Om, near, lam, B, Bd, Dd, CDd, SDd, dependent


try:
    import numba as _numba

    _constrained = _numba.njit(cache=True, nogil=True)(_constrained_py)
except ImportError:  # pragma: no cover
    _constrained = _constrained_py  # type: ignore[assignment]


# ----------------------------------------------------------------------------- compiled RK4 steps
# The fixed RK4 step of :func:`eqv.sim.rk4_step` (hinge/slide models) with the right-hand sides of
# ConstrainedEQVModel and DAEModel, MuJoCo's evaluations included, in one compiled call per step
# (System.kernel_context). The products are numpy's (np.dot: the same BLAS routines), so a step is
# the Python path's step to round-off (tested to 1e-13; the same bits on the development machine, where
# numba's OpenBLAS, scipy's, rounds as numpy's does). Error codes: 1 S_Delta lost positivity, 2 the EQV
# state non-finite or S lost positivity, 3 linearly dependent constraints.
_SD_LOST, _S_LOST, _DEPENDENT = 1, 2, 3

try:
    _jit: Any = _numba.njit(cache=True, nogil=True)
except NameError:  # pragma: no cover  (no numba: the Python functions, never called by the models)
    _jit = lambda fn: fn  # noqa: E731


@_jit
def _mv(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """numpy's ``A @ x``: its matmul takes one dot product for a single row, gemv otherwise (they round
    differently; np.dot of a matrix always takes gemv)."""
    if A.shape[0] == 1:
        out = np.empty(1)
        out[0] = np.dot(A[0].copy(), x)
        return out
    return np.dot(A, x)


@_jit
def _rows(ctx: Any, q: np.ndarray, v: np.ndarray, Xi: np.ndarray, ident: bool, sites: np.ndarray, jp: np.ndarray):
    """Pfaffian.evaluate compiled: (A_x, Adot_x, g) at (q, v) on the scratch data (System.site_rows'
    MuJoCo calls: mj_fwdPosition, mj_fwdVelocity, then mj_jacSite / mj_jacDot per row)."""
    mc, nv = sites.shape[0], v.shape[0]
    A, Ad, g = np.empty((mc, nv)), np.empty((mc, nv)), np.empty(mc)
    m, _, s, _, sv, fns = _unpack_context(ctx)
    _site_rows_kernel(m, s, sv, fns, q, v, sites, jp, A, Ad, g)
    if not ident:
        A, Ad = np.dot(A, Xi), np.dot(Ad, Xi)
    return A, Ad, g


@_jit
def _crates(
    ctx: Any, t: float, q: np.ndarray, y: np.ndarray, n: int, md: int, Xi: np.ndarray, ident: bool,
    sites: np.ndarray, p0: np.ndarray, alpha: float, beta: float, eps: float, Oh: np.ndarray, th: np.ndarray,
    nh: int, hdot: float, jp: np.ndarray,
):  # fmt: skip
    """ConstrainedEQVModel.crates compiled (no controller): (v, y-dot, Omega, near, error code)."""
    nb = n * (n + 2)
    none = (np.zeros(n), np.zeros(y.shape[0]), np.zeros((n, n)), False)
    CD, SD = np.zeros((0, 0)), np.zeros(0)
    if md > 0:
        CD = y[nb : nb + md * md].copy().reshape(md, md)
        SD = y[nb + md * md :].copy()
        for i in range(md):
            if not SD[i] > 0:
                return none[0], none[1], none[2], False, _SD_LOST
    for i in range(nb):
        if not np.isfinite(y[i]):
            return none[0], none[1], none[2], False, _S_LOST
    eta = y[:n].copy()
    C = y[n : n + n * n].copy().reshape(n, n)
    S = y[n + n * n : nb].copy()
    for i in range(n):
        if not S[i] > 0:
            return none[0], none[1], none[2], False, _S_LOST
    v, Md, f = _terms(ctx, q, eta, C, S, np.zeros(n), Xi, ident, hdot)  # (3.21), Mdot_x, f_x
    A, Ad, g = _rows(ctx, q, v, Xi, ident, sites, jp)
    err = g - p0
    fb = np.zeros((n, n))  # EQVModel._fallback(t)
    if nh == 1:
        fb = Oh[1].copy()
    elif nh == 2:
        t0, t1 = th[0], th[1]
        fb = Oh[1].copy() if t1 == t0 else Oh[1] + (Oh[1] - Oh[0]) / (t1 - t0) * (t - t1)
    w, eta_dot, Cd, Sd, Om, near, lam, B, Bd, Dd, CDd, SDd, dependent = _constrained(
        C, S, eta, Md, f, A, Ad, err, alpha, beta, CD, SD, eps, fb, nh > 0
    )
    yd = np.empty(y.shape[0])
    copy1(yd[:n], eta_dot)
    copy1(yd[n : n + n * n], Cd.ravel())
    copy1(yd[n + n * n : nb], Sd)
    if md > 0:
        copy1(yd[nb : nb + md * md], CDd.ravel())
        copy1(yd[nb + md * md :], SDd)
    return v, yd, Om, near, _DEPENDENT if dependent else 0


@_jit
def _dae_rhs(
    ctx: Any, q: np.ndarray, v: np.ndarray, X: np.ndarray, Xi: np.ndarray, ident: bool, sites: np.ndarray,
    p0: np.ndarray, alpha: float, beta: float, jp: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """DAEModel.solve compiled (no controller): v-dot of [[M_x, A_x^T], [A_x, 0]] [w-dot; lambda] = [f_x; -Adot_x w]."""
    m, d, s, dv, sv, fns = _unpack_context(ctx)
    n, mm = v.shape[0], sites.shape[0]
    M, f = np.empty((n, n)), np.empty(n)
    _forces_kernel(m, d, dv, fns, q, v, np.zeros(n), np.bool_(True), M, f)  # (not a literal: one compile)
    w = v
    if not ident:
        M = np.dot(np.dot(Xi.T, M), Xi)
        f = np.dot(Xi.T, f)
        w = np.dot(X, v)
    A, Ad, g = _rows(ctx, q, v, Xi, ident, sites, jp)
    K = np.zeros((n + mm, n + mm))
    copy2(K[:n, :n], M)
    copy2(K[:n, n:], A.T)
    copy2(K[n:, :n], A)
    rhs2 = _mv(-Ad, w)
    if alpha != 0.0 or beta != 0.0:
        rhs2 = rhs2 - 2 * alpha * _mv(A, w) - beta**2 * (g - p0)
    b = np.empty(n + mm)
    copy1(b[:n], f)
    copy1(b[n:], rhs2)
    sol = np.linalg.solve(K, b)  # LU
    return np.dot(Xi, sol[:n].copy()) if not ident else sol[:n].copy()


# ----------------------------------------------------------------------------- compiled integrations
# The constrained models' fixed RK4 steps and their adaptive RK23 (3.5: the dissertation's variable-step
# RK3/4) in compiled chunks around one right-hand side (_zdot) of z = (q, y), hinge/slide q-dot = v (for
# which mj_integratePos(q, v, h) is q + v h: rk4_step's stage positions and combination, the same bits).
# The integrators call the right-hand side by its address (a C function, as the batch kernel calls a law's
# face), not as a numba function: numba links a callee's whole compiled tree into each caller, and LLVM
# optimises and generates it again at every level (docs/architecture.md, *Compilation*), so both
# integrators linking it took about 7 CPU-s of a cold forked-chain.
_EQV, _DAE = 0, 1
_TOO_SMALL = -1  # scipy's "Required step size is less than spacing between numbers."
_RAISED = 4  # the right-hand side raised (a C function cannot): the Python path takes the step again
_NEAR = 8  # added to _zdot's code where the near-equal branch was taken

#: The right-hand side's C signature: ``zdot(block, t, z, out, nh) -> code (+ _NEAR)`` (block:
#: :func:`_zdot_block`; z, out: float64 arrays of the state's size; nh: the (3.33) history's length).
ZDOT_SIGNATURE = "int64(voidptr, float64, voidptr, voidptr, int64)"
#: Slots of the right-hand side's block (int64; the floats' bits from slot 20).
_BLOCK = 24


def _zdot_block(
    kind: int, fixed: tuple[Any, ...], extra: tuple[Any, ...], nz: int
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, ...]]:
    """The right-hand side's block for a state of size ``nz`` (``fixed``: the model's (ctx, X, Xi,
    identity, rows, p0); ``extra``: its (alpha, beta, md, eps, Oh, th, nh, hdot)): kind, nq, nz, identity,
    md, then (address, shape) of the context, X, Xi, the rows, p0, Oh (2, nq, nq), th, jp (3, nq) and om
    (nq, nq) (Oh, th: the caller's, read and written in place; jp, om: work arrays made here), then alpha,
    beta, eps, hdot as float64 bits. Returns the block, om (each evaluation's Omega) and the arrays the
    block points into, which the caller keeps alive while the block is used."""
    ctx, X, Xi, ident, rows, p0 = fixed
    alpha, beta, md, eps, Oh, th, _, hdot = extra
    nq = int(ctx[3])
    ctx, X, Xi = np.ascontiguousarray(ctx, np.int64), np.ascontiguousarray(X, float), np.ascontiguousarray(Xi, float)
    rows, p0 = np.ascontiguousarray(rows, np.int64), np.ascontiguousarray(p0, float)
    jp, om = np.zeros((3, nq)), np.empty((nq, nq))
    for a, shape in ((Oh, (2, nq, nq)), (th, (2,))):
        if a.shape != shape or a.dtype != np.float64 or not a.flags.c_contiguous:
            raise ValueError(f"the right-hand side's arrays must be C float64 {shape}, got {a.dtype} {a.shape}")
    block = np.zeros(_BLOCK, np.int64)
    block[:5] = kind, nq, nz, bool(ident), md
    block[5:20] = (
        ctx.ctypes.data, ctx.shape[0], X.ctypes.data, *X.shape, Xi.ctypes.data, *Xi.shape, rows.ctypes.data,
        rows.shape[0], p0.ctypes.data, Oh.ctypes.data, th.ctypes.data, jp.ctypes.data, om.ctypes.data,
    )  # fmt: skip
    block.view(np.float64)[20:] = alpha, beta, eps, hdot
    return block, om, (ctx, X, Xi, rows, p0, Oh, th, jp, om)


def _zdot_py(block_p: Any, t: float, z_p: Any, out_p: Any, nh: int) -> int:
    """z-dot of ConstrainedEQVModel (kind 0, ``_crates``; its Omega into ``om``) or DAEModel (kind 1,
    ``_dae_rhs``) at (t, z) into ``out``, as their ``rhs`` gives it (the model's arrays: the block,
    :func:`_zdot_block`); returns the error code, plus _NEAR where the near-equal branch was taken."""
    b = _numba.carray(block_p, (_BLOCK,), np.int64)
    f = b.view(np.float64)
    kind, nq, nz, ident, md = b[0], b[1], b[2], b[3] != 0, b[4]
    z, out = _numba.carray(z_p, (nz,), np.float64), _numba.carray(out_p, (nz,), np.float64)
    ctx = _numba.carray(mjc.i64_pointer(b[5]), (b[6],))
    X, Xi = _numba.carray(mjc.f64_pointer(b[7]), (b[8], b[9])), _numba.carray(mjc.f64_pointer(b[10]), (b[11], b[12]))
    sites, p0 = _numba.carray(mjc.i64_pointer(b[13]), (b[14], 3)), _numba.carray(mjc.f64_pointer(b[15]), (b[14],))
    Oh, th = _numba.carray(mjc.f64_pointer(b[16]), (2, nq, nq)), _numba.carray(mjc.f64_pointer(b[17]), (2,))
    jp, om = _numba.carray(mjc.f64_pointer(b[18]), (3, nq)), _numba.carray(mjc.f64_pointer(b[19]), (nq, nq))
    alpha, beta, eps, hdot = f[20], f[21], f[22], f[23]
    q, y = z[:nq].copy(), z[nq:].copy()
    try:
        if kind == _EQV:
            v, yd, Om, near, code = _crates_in(
                ctx, t, q, y, nq, md, Xi, ident, sites, p0, alpha, beta, eps, Oh, th, nh, hdot, jp
            )
            if code != 0:
                return code + (_NEAR if near else 0)
            copy2(om, Om)
            copy1(out[:nq], v)
            copy1(out[nq:], yd)
            return _NEAR if near else 0
        copy1(out[:nq], y)
        copy1(out[nq:], _dae_rhs_in(ctx, q, y, X, Xi, ident, sites, p0, alpha, beta, jp))
    except Exception:  # (a singular or non-finite matrix in a solve)
        return _RAISED
    return 0


try:  # (its callees, numba-inlined into it: compiled once as one tree, not also on their own and linked)
    _crates_in = _numba.njit(cache=True, inline="always")(_crates.py_func)
    _dae_rhs_in = _numba.njit(cache=True, inline="always")(_dae_rhs.py_func)
except NameError:  # pragma: no cover  (no numba)
    _crates_in, _dae_rhs_in = _crates, _dae_rhs


@functools.lru_cache(maxsize=1)
def _zdot_c() -> Any:
    """The right-hand side as a C function (compiled on first use, cached on disk)."""
    return _numba.cfunc(ZDOT_SIGNATURE, cache=True)(_zdot_py)


@_jit
def _finite(x: np.ndarray) -> bool:
    for i in range(x.shape[0]):
        if not np.isfinite(x[i]):
            return False
    return True


@_jit
def _rk4_steps(
    zdot: int, block: np.ndarray, kind: int, ts: np.ndarray, h: float, z: np.ndarray, nq: int, md: int,
    Oh: np.ndarray, th: np.ndarray, nh: int, om: np.ndarray,
) -> tuple[int, int, bool]:  # fmt: skip
    """Fixed RK4 steps h of the right-hand side at address ``zdot`` (:func:`_zdot_py`, its ``block``) from
    the times ``ts`` (rk4_step's stages and combination, eqv.rk4), z = (q, y) and, for ConstrainedEQVModel,
    the (3.33) extrapolation's last ``nh`` accepted (t, Omega) in the last rows of (Oh, th) (the block's)
    advanced in place: each step's stage-0 Omega (``om``, the block's) joins them. Ends early after a step
    that took the near-equal branch (its re-sweep is Python's ``after_step``) and before a step that fails
    (an error code, a non-finite state or S_Delta <= 0: the Python step takes it again and raises).
    Returns (steps taken, nh, whether the last step took the near-equal branch)."""
    n = z.shape[0]
    Z, zs, z1 = np.empty((4, n)), np.empty(n), np.empty(n)
    Oh0, th0 = Oh.copy(), th.copy()
    sd = nq + nq * (nq + 2) + md * md  # where S_Delta starts in z
    b0, b1, b2, b3 = _RK4_B
    bp = block.ctypes.data
    for i in range(ts.shape[0]):
        t, nh0, near_any, code = ts[i], nh, False, 0
        copy2(Oh0[0], Oh[0])
        copy2(Oh0[1], Oh[1])
        copy1(th0, th)
        for st in range(4):
            c = _RK4_C[st] * h  # the stage's node (c_i = a_{i,i-1}, so also its increment)
            for j in range(n):
                zs[j] = z[j] if st == 0 else z[j] + c * Z[st - 1, j]
            r = mjc.call_pdppl(zdot, bp, t + c, zs.ctypes.data, Z[st].ctypes.data, nh)
            code, near_any = r % _NEAR, near_any or r >= _NEAR
            if code != 0:
                break
            if st == 0 and kind == _EQV:  # the accepted state: its Omega joins the extrapolation
                copy2(Oh[0], Oh[1])
                th[0] = th[1]
                copy2(Oh[1], om)
                th[1] = t
                nh = min(nh + 1, 2)
        for j in range(n):
            z1[j] = z[j] + (Z[0, j] * b0 + Z[1, j] * b1 + Z[2, j] * b2 + Z[3, j] * b3) * h
        ok = code == 0 and _finite(z1)
        for j in range(sd, sd + md if kind == _EQV else sd):
            ok = ok and z1[j] > 0
        if not ok:  # the history as before the step
            copy2(Oh[0], Oh0[0])
            copy2(Oh[1], Oh0[1])
            copy1(th, th0)
            return i, nh0, False
        copy1(z, z1)
        if near_any:
            return i + 1, nh, True
    return ts.shape[0], nh, False


@_jit
def _rk23_steps(
    zdot: int, block: np.ndarray, nh: int, t: float, z: np.ndarray, f: np.ndarray, h_abs: float,
    t_bound: float, rtol: float, atol: float, max_step: float, t_eval: np.ndarray, k: int, rows: np.ndarray,
    max_steps: int,
) -> tuple[float, float, int, int, int, int, bool]:  # fmt: skip
    """Up to ``max_steps`` accepted RK23 steps (scipy's ``_step_impl``, eqv.rk23) of the right-hand side at
    address ``zdot`` (:func:`_zdot_py`, its ``block``; the history's length ``nh``) from (t, z) with z-dot
    ``f`` (both advanced in place), the rows at the ``t_eval`` points from index k that the steps cover
    written to ``rows`` (scipy's dense output). Returns (t, h_abs, steps, evaluations, k, error code,
    near-equal branch taken)."""
    n = z.shape[0]
    K, K3 = np.empty((4, n)), np.empty((3, n))
    ys, y_new, y_old, f_new = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    steps, nfev, near_any = 0, 0, False
    bp = block.ctypes.data
    while steps < max_steps and t < t_bound:
        min_step = 10.0 * abs(np.nextafter(t, np.inf) - t)
        h_abs = max_step if h_abs > max_step else (min_step if h_abs < min_step else h_abs)
        accepted, rejected, h, t_new = False, False, 0.0, t
        while not accepted:
            if h_abs < min_step:
                return t, h_abs, steps, nfev, k, _TOO_SMALL, near_any
            t_new = min(t + h_abs, t_bound)
            h = t_new - t
            h_abs = abs(h)
            copy1(K[0], f)
            for s in range(1, 4):  # rk_step: the stages y + (sum_j K_j a_sj) h, whose single non-zero a_sj is
                if s < 3:  # exact, then y_new and its rate (FSAL)
                    for i in range(n):
                        ys[i] = z[i] + (K[s - 1, i] * rk23.A[s, s - 1]) * h
                else:
                    rk23.combine(K, z, h, K3, y_new)
                    copy1(ys, y_new)
                r = mjc.call_pdppl(
                    zdot, bp, t + (rk23.C[s] if s < 3 else 1.0) * h, ys.ctypes.data, K[s].ctypes.data, nh
                )
                code, near_any = r % _NEAR, near_any or r >= _NEAR
                if code != 0:
                    return t, h_abs, steps, nfev, k, code, near_any
            nfev += 3
            copy1(f_new, K[3])
            norm = rk23.error_norm(K, h, z, y_new, rtol, atol)
            accepted = norm < 1.0
            h_abs *= rk23.factor(norm, rejected)
            rejected = not accepted
        t_old = t
        copy1(y_old, z)
        t = t_new
        copy1(z, y_new)
        copy1(f, f_new)
        steps += 1
        while k < t_eval.shape[0] and t_eval[k] <= t:  # the t_eval points the step covers
            rk23.dense(K, y_old, t_old, h, t_eval[k], rows[k])
            k += 1
    return t, h_abs, steps, nfev, k, 0, near_any


def _compiled_rk4(
    kind: int, fixed: tuple[Any, ...], extra: tuple[Any, ...], ts: np.ndarray, h: float, q: np.ndarray,
    y: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, int, int, bool]:  # fmt: skip
    """:func:`_rk4_steps` of a constrained model from (q, y) at the step times ts: (q, y, steps taken, the
    history's length, whether the last step took the near-equal branch); ``extra`` as in :func:`_solve_rk23`
    (its Oh, th advanced in place)."""
    nq = q.shape[0]
    z = np.concatenate([q, y]).astype(float)
    _, _, md, _, Oh, th, nh, _ = extra
    block, om, keep = _zdot_block(kind, fixed, extra, z.size)
    taken, nh, near = _rk4_steps(
        _zdot_c().address, block, kind, np.ascontiguousarray(ts, float), float(h), z, nq, md, Oh, th, nh, om
    )
    del keep
    return z[:nq].copy(), z[nq:].copy(), int(taken), int(nh), bool(near)


def _solve_rk23(
    kind: int, fixed: tuple[Any, ...], eqv_args: tuple[Any, ...], z0: np.ndarray, t_final: float,
    t_eval: np.ndarray, *, rtol: float, atol: float, max_step: float = np.inf, request: Any = None,
    label: str = "run",
) -> tuple[list[tuple[float, np.ndarray]], int, int, bool] | None:  # fmt: skip
    """scipy's ``solve_ivp(..., method="RK23", t_eval=t_eval)`` of a constrained model in compiled chunks
    (:func:`_rk23_steps`): (rows at t_eval, accepted steps, evaluations, near-equal branch taken), or None
    where the compiled right-hand side refuses a state (the caller integrates with scipy, whose Python
    right-hand side raises the model's error) or the tolerances are outside what scipy takes unchanged.
    ``eqv_args``: the model's (alpha, beta, md, eps, Oh, th, nh, hdot)."""
    if not (rtol >= 100 * np.finfo(float).eps and atol >= 0.0):
        return None
    nh = eqv_args[6]
    z = np.array(z0, dtype=float)
    block, _, keep = _zdot_block(kind, fixed, eqv_args, z.size)
    zdot_c = _zdot_c()
    zdot, bp = zdot_c.address, block.ctypes.data
    calls, near = 0, False

    def fun(t: float, z: np.ndarray) -> np.ndarray:
        nonlocal calls, near
        zc, out = np.ascontiguousarray(z, dtype=float), np.empty(z.shape[0])
        r = zdot_c.ctypes(bp, float(t), zc.ctypes.data, out.ctypes.data, nh)
        calls += 1
        if r % _NEAR != 0:
            raise _Refused
        near = near or r >= _NEAR
        return out

    try:
        f = fun(0.0, z)
        h_abs = rk23.initial_step(fun, 0.0, z, f, t_final, max_step, rtol, atol)
    except _Refused:
        return None
    rows = np.empty((len(t_eval), z.size))
    t, k, steps, nfev = 0.0, 0, 0, calls
    t_eval = np.ascontiguousarray(t_eval, dtype=float)
    while t < t_final:
        if request is not None and request.is_set():
            raise RunInterrupted(f"{label} run interrupted at t = {t:.6g} s", None, request.signum)
        t, h_abs, s, e, k, code, nr = _rk23_steps(
            zdot, block, nh, t, z, f, h_abs, t_final, rtol, atol, max_step, t_eval, k, rows, _RK23_CHUNK
        )
        steps, nfev, near = steps + s, nfev + e, near or nr
        if code == _TOO_SMALL:
            raise SimulationError(
                f"RK23 failed at t = {t:.6g}: Required step size is less than spacing between numbers."
            )
        if code != 0:
            return None
    del keep
    return list(zip(t_eval[:k].tolist(), rows[:k])), steps, nfev, near


class _Refused(Exception):
    """The compiled right-hand side refused a state (:func:`_solve_rk23` hands the run back to scipy)."""


#: Accepted steps per compiled call of an RK23 run (a stop request is seen between calls: ~0.1 s apart).
_RK23_CHUNK = 1024


class ConstrainedEQVModel(EQVModel):
    """EQV with Pfaffian constraints; state y = [eta, C, S] (+ [C_Delta, S_Delta] for ``delta="eigen"``).

    Parameters
    ----------
    system, controller, eps, resweep : see :class:`eqv.dynamics.EQVModel`
    con : Pfaffian
    delta : {"direct", "eigen"}
        Delta^-1 by an m x m solve (3.46), or from eigenfactors of Delta integrated by (3.51)-(3.56).
    alpha, beta : float
        Baumgarte gains (default none).
    """

    def __init__(
        self,
        system: System,
        con: Pfaffian,
        controller: Controller | None = None,
        *,
        delta: str = "direct",
        alpha: float = 0.0,
        beta: float = 0.0,
        eps: float = ef.OMEGA_EPS,
        resweep: bool = True,
    ) -> None:
        super().__init__(system, controller, eps=eps, resweep=resweep, guard=False)  # y carries Delta's factors too
        if delta not in ("direct", "eigen"):
            raise InputError(f"delta must be 'direct' or 'eigen', got {delta!r}")
        self.con, self.delta, self.alpha, self.beta = con, delta, float(alpha), float(beta)
        self.dlayout = EQVState(con.m)
        self._nbase = system.nv * (system.nv + 2)
        self._no_delta, self._no_delta_s = np.zeros((0, 0)), np.zeros(0)  # "direct": no factors of Delta
        self._no_fallback = np.zeros((system.nv, system.nv))

    def initial(self, q: np.ndarray, v: np.ndarray, previous: ef.Eigenfactors | None = None) -> np.ndarray:
        y = super().initial(q, v, previous)
        self.con.set_reference(q)
        A, _, _ = self.con.evaluate(q, v)
        if np.abs(A @ self.system.to_x(v)).max() > 1e-9 * max(1.0, np.abs(v).max()):
            raise InputError(
                f"the initial velocity violates the constraints: A w = {(A @ self.system.to_x(v)).tolist()}"
            )
        if self.delta == "direct":
            return y
        eta, F = self.layout.unpack(y)
        B = (A @ F.C.T) / F.S
        Delta = B @ B.T
        check_independent(Delta)
        return np.concatenate([y, self.dlayout.pack(np.zeros(self.con.m), ef.eigenfactors(Delta))[self.con.m :]])

    def split(self, y: np.ndarray) -> tuple[np.ndarray, ef.Eigenfactors | None]:
        if self.delta == "direct":
            return y, None
        md = self.con.m
        rest = y[self._nbase :]
        CD = rest[: md * md].reshape(md, md)
        SD = rest[md * md :]
        if not np.all(SD > 0):
            raise SimulationError("S_Delta lost positivity: the constraints became linearly dependent")
        return y[: self._nbase], ef.Eigenfactors(C=CD, S=SD, lam=SD * SD)

    def crates(
        self, t: float, q: np.ndarray, y: np.ndarray, *, accepted: bool = False
    ) -> tuple[ConstrainedRates, np.ndarray]:
        """The constrained rates at (q, y) and y-dot: MuJoCo's Mdot_x, f_x, A_x, Adot_x, then the algebra
        of :func:`constrained_rates` and (3.51)-(3.56) in one compiled call (``_constrained``)."""
        base, DF = self.split(y)
        eta, F = self.layout.unpack(base)
        system, con = self.system, self.con
        C = np.ascontiguousarray(F.C)
        v = system.from_x((eta / F.S) @ C)  # (3.21)
        Md = system._mass_dot_x(q, v)  # a stage's state: unchecked (a blow-up is the loop's SimulationError)
        f = system._evaluate(q, v, self.tau(t, q, v))["f"]
        A, Ad, g = con.evaluate(q, v)
        err = g - (con.p0 if con.p0 is not None else g)
        fb = self._fallback(t)
        CD, SD = (self._no_delta, self._no_delta_s) if DF is None else (np.ascontiguousarray(DF.C), DF.S)
        w, eta_dot, Cd, Sd, Om, near, lam, B, Bd, Dd, CDd, SDd, dependent = _constrained(
            C,
            np.ascontiguousarray(F.S),
            np.ascontiguousarray(eta),
            Md,
            f,
            A,
            Ad,
            err,
            self.alpha,
            self.beta,
            CD,
            np.ascontiguousarray(SD),
            float(self.eps),
            self._no_fallback if fb is None else np.ascontiguousarray(fb, dtype=float),
            fb is not None,
        )
        if dependent:
            check_independent(B @ B.T)  # raises, with Delta's eigenvalues
        r = ConstrainedRates(
            v=v, eta_dot=eta_dot, C_dot=Cd, S_dot=Sd, lam=lam, B=B, B_dot=Bd, Delta_dot=Dd, omega=Om, near_equal=near
        )
        if r.near_equal:
            self._branch_in_step = True
        if accepted:
            self._hist = (self._hist + [(t, r.omega)])[-2:]
        parts = [eta_dot, Cd.ravel(), Sd]
        if DF is not None:
            parts += [CDd.ravel(), SDd]
        return r, np.concatenate(parts)

    def rhs(self, t: float, q: np.ndarray, y: np.ndarray, stage: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(v, y-dot) at (q, y); ``stage`` 0 is an accepted state (its Omega joins the (3.33) extrapolation).
        An adaptive integration's evaluation (``stage`` -1) takes one compiled call (``_crates``, the Python
        path to round-off) where it applies; anything the kernel refuses is evaluated again in Python."""
        fixed = _compiled_context(self.system, self.controller, self.con) if stage == -1 else None
        if fixed is not None:
            ctx, _, Xi, ident, rows, p0 = fixed
            n, md = self.system.nv, self._md()
            Oh, th = self._extrapolation()
            q, y = np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(y, dtype=float)
            v, yd, _, near, code = _crates(
                ctx, float(t), q, y, n, md, Xi, ident, rows, p0, self.alpha, self.beta, self.eps, Oh, th,
                len(self._hist), MDOT_STEP, np.zeros((3, q.shape[0])),
            )  # fmt: skip
            if code == 0:
                self._branch_in_step = self._branch_in_step or near
                return v, yd
        r, yd = self.crates(t, q, y, accepted=stage == 0)
        return r.v, yd

    def step(self, t: float, q: np.ndarray, y: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        """One fixed RK4 step, then :meth:`after_step`: compiled (:meth:`steps`' kernel, the Python path's
        step to round-off) where it applies (:func:`_compiled_context`). A step the kernel cannot finish is
        taken again by the Python path, which raises its error."""
        q1, y1, taken = self._fixed_rk4(np.array([float(t)]), h, q, y)
        return (q1, y1) if taken else super().step(t, q, y, h)

    def steps(self, step0: int, dt: float, q: np.ndarray, y: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, int]:
        """Up to k fixed RK4 steps dt from t = step0 dt in one compiled call (``_rk4_steps``), the same as k
        calls of :meth:`step`; returns (q, y, steps taken >= 1)."""
        ts = np.arange(step0, step0 + (1 if self._branch_in_step else k)) * dt
        q1, y1, taken = self._fixed_rk4(ts, dt, q, y)
        return (q1, y1, taken) if taken else (*self.step(step0 * dt, q, y, dt), 1)

    def _fixed_rk4(self, ts: np.ndarray, h: float, q: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """``_rk4_steps`` from the times ts, the (3.33) history carried, then :meth:`after_step` of the last
        step (the re-sweep of a step that took the near-equal branch): (q, y, steps taken; 0: none)."""
        fixed = _compiled_context(self.system, self.controller, self.con)
        if fixed is None:
            return q, y, 0
        extra = self._kernel_args()
        q1, y1, taken, nh, near = _compiled_rk4(_EQV, fixed, extra, ts, h, q, y)
        if taken:
            Oh, th = extra[4], extra[5]  # advanced by the kernel
            self._hist = [(float(th[i]), Oh[i].copy()) for i in range(2 - nh, 2)]
            self._branch_in_step = self._branch_in_step or near
            y1 = self.after_step(float(ts[taken - 1]) + h, q1, y1)
        return q1, y1, taken

    def solve_rk23(
        self, z0: np.ndarray, t_final: float, t_eval: np.ndarray, **options: Any
    ) -> tuple[list[tuple[float, np.ndarray]], int, int] | None:
        """``solve_ivp(..., method="RK23")`` of z = (q, y) from z0 in compiled chunks (scipy's steps, :mod:`eqv.rk23`):
        (rows at t_eval, accepted steps, evaluations), or None where it does not apply (then scipy integrates).
        ``options``: rtol, atol, max_step, request (a stop request), label. The (3.33) extrapolation stays as
        at the start, as in scipy's integration of :meth:`rhs`."""
        fixed = _compiled_context(self.system, self.controller, self.con)
        if fixed is None:
            return None
        out = _solve_rk23(_EQV, fixed, self._kernel_args(), z0, t_final, t_eval, **options)
        if out is None:
            return None
        self._branch_in_step = self._branch_in_step or out[3]
        return out[:3]

    def _kernel_args(self) -> tuple[Any, ...]:
        """The compiled integrations' model arguments (alpha, beta, md, eps, Oh, th, nh, hdot): the Baumgarte
        gains, Delta's factors, the near-equal tolerance and the (3.33) history (:meth:`_extrapolation`)."""
        Oh, th = self._extrapolation()
        return self.alpha, self.beta, self._md(), float(self.eps), Oh, th, len(self._hist), MDOT_STEP

    def _md(self) -> int:
        """The size of Delta's eigenfactors in the state (0 for ``delta="direct"``)."""
        return 0 if self.delta == "direct" else self.con.m

    def _extrapolation(self) -> tuple[np.ndarray, np.ndarray]:
        """The (3.33) extrapolation's last accepted (t, Omega) for the kernels: (Oh (2, n, n), th (2,)), the
        history in the last rows."""
        n, h = self.system.nv, self._hist[-2:]
        Oh, th = np.zeros((2, n, n)), np.zeros(2)
        for i, (ti, Oi) in enumerate(h):
            Oh[2 - len(h) + i], th[2 - len(h) + i] = Oi, ti
        return Oh, th

    def after_step(self, t: float, q: np.ndarray, y: np.ndarray) -> np.ndarray:
        base, DF = self.split(y)
        nb = super().after_step(t, q, base)
        return nb if DF is None else np.concatenate([nb, y[self._nbase :]])

    def velocity(self, y: np.ndarray) -> np.ndarray:
        return super().velocity(y[: self._nbase])

    def kinetic(self, y: np.ndarray) -> float:
        return super().kinetic(y[: self._nbase])

    def delta_factors(self, y: np.ndarray) -> ef.Eigenfactors | None:
        return self.split(y)[1]


class DAEModel:
    """Brute-force constrained baseline: (q, v) with the augmented system solved by LU per evaluation."""

    def __init__(
        self,
        system: System,
        con: Pfaffian,
        controller: Controller | None = None,
        *,
        alpha: float = 0.0,
        beta: float = 0.0,
    ) -> None:
        self.system, self.con, self.controller = system, con, controller
        self.alpha, self.beta = float(alpha), float(beta)

    def initial(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        q, v = self.system.check_state(q, v)
        self.con.set_reference(q)
        return np.array(v, dtype=float)

    def solve(self, t: float, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(v-dot, lambda) from [[M_x, A_x^T], [A_x, 0]] [w-dot; lambda] = [f_x; -Adot_x w]."""
        tau = None if self.controller is None else np.asarray(self.controller(t, q, v), dtype=float)
        e = self.system._evaluate(q, v, tau, need_mass=True)  # a stage's state: unchecked
        A, Ad, g = self.con.evaluate(q, v)
        w = self.system.to_x(v)
        n, mm = self.system.nv, self.con.m
        K = np.zeros((n + mm, n + mm))
        K[:n, :n] = e["M"]
        K[:n, n:] = A.T
        K[n:, :n] = A
        rhs2 = -Ad @ w
        if self.alpha or self.beta:
            rhs2 = rhs2 - 2 * self.alpha * (A @ w) - self.beta**2 * (g - self.con.p0)
        sol = np.linalg.solve(K, np.concatenate([e["f"], rhs2]))  # LU
        return self.system.from_x(sol[:n]), sol[n:]

    def rhs(self, t: float, q: np.ndarray, y: np.ndarray, stage: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(v, v-dot) at (q, v): an adaptive integration's evaluation (``stage`` -1) in one compiled call
        (``_dae_rhs``, :meth:`solve` to round-off) where it applies."""
        fixed = _compiled_context(self.system, self.controller, self.con) if stage == -1 else None
        if fixed is not None:
            ctx, X, Xi, ident, rows, p0 = fixed
            q, y = np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(y, dtype=float)
            return y, _dae_rhs(ctx, q, y, X, Xi, ident, rows, p0, self.alpha, self.beta, np.zeros((3, q.shape[0])))
        return y, self.solve(t, q, y)[0]

    def solve_rk23(
        self, z0: np.ndarray, t_final: float, t_eval: np.ndarray, **options: Any
    ) -> tuple[list[tuple[float, np.ndarray]], int, int] | None:
        """``solve_ivp(..., method="RK23")`` of z = (q, v) in compiled chunks: see
        :meth:`ConstrainedEQVModel.solve_rk23`."""
        fixed = _compiled_context(self.system, self.controller, self.con)
        if fixed is None:
            return None
        out = _solve_rk23(_DAE, fixed, self._kernel_args(), z0, t_final, t_eval, **options)
        return None if out is None else out[:3]

    def step(self, t: float, q: np.ndarray, y: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        """One fixed RK4 step (:func:`eqv.sim.rk4_step`): compiled (:meth:`steps`' kernel, the Python path's
        step to round-off) where it applies (:func:`_compiled_context`)."""
        q1, y1, taken = self._fixed_rk4(np.array([float(t)]), h, q, y)
        if taken:
            return q1, y1
        from eqv.sim import rk4_step

        return rk4_step(self, t, q, y, h)

    def steps(self, step0: int, dt: float, q: np.ndarray, y: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, int]:
        """Up to k fixed RK4 steps dt from t = step0 dt in one compiled call: see
        :meth:`ConstrainedEQVModel.steps`."""
        q1, y1, taken = self._fixed_rk4(np.arange(step0, step0 + k) * dt, dt, q, y)
        return (q1, y1, taken) if taken else (*self.step(step0 * dt, q, y, dt), 1)

    def _fixed_rk4(self, ts: np.ndarray, h: float, q: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        fixed = _compiled_context(self.system, self.controller, self.con)
        if fixed is None:
            return q, y, 0
        q1, y1, taken, _, _ = _compiled_rk4(_DAE, fixed, self._kernel_args(), ts, h, q, y)
        return q1, y1, taken

    def _kernel_args(self) -> tuple[Any, ...]:
        """The compiled integrations' model arguments: the Baumgarte gains, and placeholders for EQV's."""
        n = self.system.nv
        return self.alpha, self.beta, 0, 0.0, np.zeros((2, n, n)), np.zeros(2), 0, 0.0

    def after_step(self, t: float, q: np.ndarray, y: np.ndarray) -> np.ndarray:
        return y

    def velocity(self, y: np.ndarray) -> np.ndarray:
        return y
