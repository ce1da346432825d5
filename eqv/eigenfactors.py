"""Eigenfactors of a mass matrix, M = C^T S^2 C, and their time derivatives (dissertation 3.2-3.3, App. A).

Conventions (the dissertation's): the rows of ``C`` are the eigenvectors c_i^T (3.14), so
``M = C^T diag(lam) C`` and ``C C^T = I`` (3.15, see errata); ``S = sqrt(lam)`` (3.16).

Two ways to get the factors of M:

* from scratch (``previous=None``): LAPACK ``eigh``, eigenvalues ascending, each eigenvector's
  largest-magnitude component positive (the first one on ties). Deterministic, but not continuous
  along a trajectory (order and sign can jump when eigenvalues cross or near-miss).
* warm-started (``previous=...``): cyclic Jacobi sweeps (Appendix A) starting from the previous
  C. Every plane rotation takes the smaller of the two angles that zero the element, so the tracked
  order and signs stay continuous: eigenvalues that cross keep their labels and simply cross. One
  sweep is usually enough (quadratic convergence); the sweep count is reported. The sweep kernel is
  compiled with numba when available (it pays: a Python double loop costs ~50x more for n = 3).

Derivatives along a trajectory (with the errata): mu = C Mdot C^T (3.32); lamdot_i = mu_ii (3.34);
Sdot = 1/2 Gamma S^-1 (3.36); Omega_ij = mu_ij / (lam_j - lam_i) (3.33) so that Cdot = -Omega C
(3.31). When |lam_j - lam_i| is below ``eps`` the quotient is not formed and a fallback value (the
caller's linear extrapolation from the last accepted step, 3.33 second branch, or 0) is used.

Input checking: every public function refuses complex input (the factors are of real symmetric mass
matrices; a complex Hermitian M is never reduced to its real part) with
:class:`~eqv.validate.InputTypeError`, casts integer arrays to float, and refuses non-finite entries,
wrong shapes and malformed factors with :class:`~eqv.errors.InputError` naming the argument. The compiled
kernels and the EQV right-hand side's per-stage calls (``_velocity_from_eqv``) are not checked.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from eqv import validate as V
from eqv.errors import InputError

try:  # optional compiled kernel
    import numba as _numba
except ImportError:  # pragma: no cover - numba is in the venv; keep a pure-numpy fallback
    _numba = None  # type: ignore[assignment]

#: Off-diagonal level (relative to sqrt(Lambda_ii Lambda_jj)) below which a sweep has converged.
JACOBI_TOL = 1e-15
#: Sweeps allowed before a warm start is declared impossible.
MAX_SWEEPS = 30
#: Default near-equal threshold for (3.33), relative to the larger eigenvalue of the pair.
OMEGA_EPS = 1e-9
#: Symmetry tolerance for an input M (relative to max |M|).
SYM_TOL = 1e-10
#: Largest rotation (rad) of any eigenvector between ``previous`` and the new factors.
MAX_ROTATION = np.radians(60.0)
#: Above this size a warm start uses simultaneous rotations (:func:`rotation_sweeps`, seven BLAS
#: products for one iteration) instead of cyclic Jacobi sweeps, whose n^2 / 2 scalar rotations cost
#: O(n^3) each sweep (3.3x an RK4 mj_step at n = 64, against 1.4x for the whole warm-started control
#: update); if they do not converge, LAPACK's eigh re-labelled to the previous factors.
EIGH_ABOVE_N = 16
#: Relative eigenvalue gap below which the warm start stays with the Jacobi sweep.
NEAR_EQUAL_GAP = 1e-6


@dataclass(frozen=True)
class Eigenfactors:
    """Eigenfactors of a symmetric positive-definite M.

    Attributes
    ----------
    C : ndarray, (n, n)
        Rows are the eigenvectors c_i^T: M = C^T S^2 C, C C^T = I (3.14)-(3.15).
    S : ndarray, (n,)
        s_i = sqrt(lam_i) (3.16).
    lam : ndarray, (n,)
        Eigenvalues lam_i, in the tracked order.
    sweeps : int
        Jacobi sweeps used (0 for an ``eigh`` start).
    """

    C: np.ndarray
    S: np.ndarray
    lam: np.ndarray
    sweeps: int = 0

    @property
    def n(self) -> int:
        return self.lam.shape[0]

    def matrix(self) -> np.ndarray:
        """The reconstruction C^T S^2 C."""
        return (self.C.T * self.lam) @ self.C


# ----------------------------------------------------------------------------- validation
def check_spd(M: np.ndarray, name: str = "M") -> np.ndarray:
    """Return M as a float (n, n) array; raise InputError unless real, square, finite and symmetric."""
    A = _square(M, name)
    scale = np.abs(A).max()
    if np.abs(A - A.T).max() > SYM_TOL * max(scale, np.finfo(float).tiny):
        raise InputError(
            f"{name} must be symmetric (max |M - M^T| = {np.abs(A - A.T).max():.3g}, max |M| = {scale:.3g})"
        )
    return A


def _square(M: object, name: str, n: int | None = None) -> np.ndarray:
    """A real, finite, square (n, n) float array (no symmetry check)."""
    A = V.real_array(M, name)
    if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] == 0 or (n is not None and A.shape[0] != n):
        want = f"({n}, {n})" if n is not None else "square (n, n) matrix with n >= 1"
        raise InputError(f"{name} must be a {want}, got shape {A.shape}")
    if not V.finite(A):
        raise InputError(f"{name} must be finite, got non-finite entries")
    return A


def _check_factors(factors: object, name: str = "factors") -> "Eigenfactors":
    """An :class:`Eigenfactors` with real finite (n, n) C, positive finite (n,) S and lam."""
    if not isinstance(factors, Eigenfactors):
        raise V.InputTypeError(f"{name} must be an Eigenfactors, got {type(factors).__name__}")
    C, S, lam = factors.C, factors.S, factors.lam
    if (  # the fast path (about a microsecond): float64 arrays of the right shapes, Python sums and minima
        type(C) is np.ndarray
        and type(S) is np.ndarray
        and type(lam) is np.ndarray
        and C.dtype.char == "d"
        and S.dtype.char == "d"
        and lam.dtype.char == "d"
        and S.ndim == 1
        and 0 < S.shape[0] <= 8
        and C.shape == (S.shape[0], S.shape[0])
        and lam.shape == S.shape
    ):
        s, ll = S.tolist(), lam.tolist()
        if min(s) > 0.0 and min(ll) > 0.0 and math.isfinite(sum(s) + sum(ll) + sum(C.ravel().tolist())):
            return factors
    C = V.real_array(factors.C, f"{name}.C")
    S = V.real_array(factors.S, f"{name}.S")
    lam = V.real_array(factors.lam, f"{name}.lam")
    n = S.shape[0] if S.ndim == 1 else -1
    if n < 1 or C.shape != (n, n) or lam.shape != (n,):
        raise InputError(f"{name} must have C (n, n), S (n,) and lam (n,), got {C.shape}, {S.shape}, {lam.shape}")
    if not (V.finite(C) and V.finite(S) and V.finite(lam)):
        raise InputError(f"{name} must be finite (C, S and lam), got non-finite entries")
    if not ((S > 0).all() and (lam > 0).all()):
        raise InputError(f"{name} must have positive S and lam, got min S {S.min():.6g}")
    if C is factors.C and S is factors.S and lam is factors.lam:
        return factors
    return Eigenfactors(C=C, S=S, lam=lam, sweeps=factors.sweeps)


def _check_positive(lam: np.ndarray, name: str) -> None:
    if not np.isfinite(lam).all():
        raise InputError(f"{name}: the eigensolver overflowed (entries too large for float64); scale {name}")
    if not (lam > 0).all():
        raise InputError(f"{name} must be positive definite; smallest eigenvalue {lam.min():.6g}")


# ----------------------------------------------------------------------------- Jacobi kernel
def _jacobi_py(L: np.ndarray, C: np.ndarray, tol: float, max_sweeps: int) -> int:
    """Cyclic Jacobi on L (in place, symmetric) with rows of C rotated alongside; returns sweeps.

    Returns -1 if ``max_sweeps`` did not converge. Rotation (A.3)-(A.4) in the stable form
    t = sgn(x) / (|x| + sqrt(x^2 + 1)), x = (L_jj - L_ii) / (2 L_ij): the smaller angle, |angle| <= pi/4.
    """
    n = L.shape[0]
    for sweep in range(max_sweeps + 1):
        off = 0.0
        for i in range(n - 1):
            for j in range(i + 1, n):
                r = abs(L[i, j]) / np.sqrt(abs(L[i, i] * L[j, j]) + 1e-300)
                if r > off:
                    off = r
        if off <= tol:
            return sweep
        if sweep == max_sweeps:
            return -1
        for i in range(n - 1):
            for j in range(i + 1, n):
                a = L[i, j]
                if abs(a) <= max(tol * 1e-3, 1e-17) * np.sqrt(abs(L[i, i] * L[j, j]) + 1e-300):
                    continue
                x = (L[j, j] - L[i, i]) / (2.0 * a)
                t = (1.0 if x >= 0 else -1.0) / (abs(x) + np.sqrt(x * x + 1.0))
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                # L <- P^T L P with P the (i, j) plane rotation (A.6); rows of C: C <- P^T C (A.7)
                for k in range(n):
                    lki = L[k, i]
                    lkj = L[k, j]
                    L[k, i] = c * lki - s * lkj
                    L[k, j] = s * lki + c * lkj
                for k in range(n):
                    lik = L[i, k]
                    ljk = L[j, k]
                    L[i, k] = c * lik - s * ljk
                    L[j, k] = s * lik + c * ljk
                L[i, j] = 0.0
                L[j, i] = 0.0
                for k in range(n):
                    cik = C[i, k]
                    cjk = C[j, k]
                    C[i, k] = c * cik - s * cjk
                    C[j, k] = s * cik + c * cjk
    return -1


def _congruence_py(C: np.ndarray, A: np.ndarray) -> np.ndarray:
    """C A C^T by loops in a fixed order, its upper triangle mirrored (exactly symmetric): (A.5) and the
    mu of (3.32). A C^T first, each entry summed once (O(n^3))."""
    n = C.shape[0]
    AC = np.empty((n, n))
    for k in range(n):
        for j in range(n):
            acc = 0.0
            for l in range(n):
                acc += A[k, l] * C[j, l]
            AC[k, j] = acc
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for k in range(n):
                acc += C[i, k] * AC[k, j]
            L[i, j] = acc
            L[j, i] = acc
    return L


def _warm_py(M: np.ndarray, C0: np.ndarray, tol: float, max_sweeps: int) -> tuple[np.ndarray, np.ndarray, int]:
    """(A.5) then the sweeps: returns (C, lam, sweeps) without touching the inputs."""
    n = M.shape[0]
    C = C0.copy()
    L = _congruence(C, M)  # (A.5)
    sweeps = _jacobi_kernel(L, C, tol, max_sweeps)
    lam = np.empty(n)
    for i in range(n):
        lam[i] = L[i, i]
    return C, lam, sweeps


if _numba is not None:
    _congruence = _numba.njit(cache=True, nogil=True)(_congruence_py)
    _jacobi_kernel = _numba.njit(cache=True, nogil=True)(_jacobi_py)
    _warm_kernel = _numba.njit(cache=True, nogil=True)(_warm_py)
else:  # pragma: no cover
    _congruence, _jacobi_kernel, _warm_kernel = _congruence_py, _jacobi_py, _warm_py


def jacobi_sweeps(
    M: np.ndarray, C0: np.ndarray, *, tol: float = JACOBI_TOL, max_sweeps: int = MAX_SWEEPS
) -> tuple[np.ndarray, np.ndarray, int]:
    """Warm-started Jacobi (Appendix A): returns (C, lam, sweeps) from the estimate C0.

    Lambda_0 = C0 M C0^T (A.5), then cyclic sweeps of plane rotations (A.6)-(A.7) until every
    |Lambda_ij| <= tol sqrt(Lambda_ii Lambda_jj). M and C0 must be real, finite and (n, n) (no symmetry
    check, see :func:`eigenfactors`); raises InputError if ``max_sweeps`` sweeps do not converge.
    """
    A = _square(M, "M")
    return _jacobi_sweeps(A, _square(C0, "C0", A.shape[0]), tol=tol, max_sweeps=max_sweeps)


def _jacobi_sweeps(
    M: np.ndarray, C0: np.ndarray, *, tol: float = JACOBI_TOL, max_sweeps: int = MAX_SWEEPS
) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`jacobi_sweeps` on checked input."""
    C, lam, sweeps = _warm_kernel(
        np.ascontiguousarray(M, dtype=float), np.ascontiguousarray(C0, dtype=float), float(tol), int(max_sweeps)
    )  # (A.5)-(A.7)
    if sweeps < 0:
        raise InputError(
            f"Jacobi sweeps did not converge in {max_sweeps} sweeps; the eigenvectors cannot be "
            "continued from the previous factors"
        )
    return C, lam, int(sweeps)


def _half_angle(o: float, D: float) -> float:
    """One entry of the (A.3) angle matrix before antisymmetrisation: 1/2 atan2(2 o, D), the smaller
    angle (|x| <= pi/4 after the D < 0 correction). For |2 o| <= 1e-3 D (a warm start's near-diagonal
    pairs) the series z - z^3/3 + z^5/5 - z^7/7 of atan z, z = 2 o / D, whose remainder z^9/9 is below
    round-off, replaces the libm call (~30 ns each, n^2 of them per iteration)."""
    y = 2.0 * o
    if D > 0.0 and abs(y) <= 1e-3 * D:
        z = y / D
        z2 = z * z
        return 0.5 * (z * (1.0 - z2 * (1.0 / 3.0 - z2 * (0.2 - z2 / 7.0))))
    x = 0.5 * math.atan2(y, D)
    if D < 0.0 and abs(x) > 0.25 * math.pi:
        x -= math.copysign(0.5 * math.pi, x)
    return x


def _rotations_py(
    M: np.ndarray, C0: np.ndarray, limit: int, fixed: bool, tol: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """The iterations of :func:`rotation_sweeps`: (C, lam, iterations); iterations = -1 when a
    tolerance-driven run did not converge, or when the rotations turned too far to be made orthogonal."""
    n = C0.shape[0]
    C = C0.copy()
    X = np.zeros((n, n))
    count = 0
    while True:
        CM = np.dot(C, M)
        if count >= limit:
            break
        L = np.dot(CM, C.T)  # (A.5)
        step = 0.0
        for i in range(n):  # X = 1/2 (X - X^T) of the (A.3) angles, entry by entry
            for j in range(i + 1, n):
                o = 0.5 * (L[i, j] + L[j, i])
                D = L[j, j] - L[i, i]
                x = 0.5 * (_half_angle(o, D) - _half_angle(o, -D))
                X[i, j] = x
                X[j, i] = -x
                step = max(step, abs(x))
        if not fixed and step <= tol:
            break
        Y = np.dot(X, C)
        C = C - Y + 0.5 * np.dot(X, Y)  # R C with R = I - X + X^2 / 2, all pairs at once (A.7)
        E = np.dot(C, C.T)
        drift = 0.0  # ||C C^T - I||_F >= its 2-norm
        for i in range(n):
            for j in range(n):
                e = E[i, j] - (1.0 if i == j else 0.0)
                drift += e * e
        if not drift < 0.25:  # turns too large for the series (R^T R = I + X^4 / 4) to be orthogonalised
            return C0.copy(), np.zeros(n), -1
        C = 1.5 * C - 0.5 * np.dot(E, C)  # Newton-Schulz: C C^T = I to O(|X|^8)
        count += 1
    lam = np.empty(n)
    for i in range(n):  # diag(C M C^T) with the final C
        acc = 0.0
        for k in range(n):
            acc += CM[i, k] * C[i, k]
        lam[i] = acc
    return C, lam, count if fixed or count < limit else -1


def rotation_sweeps(
    M: np.ndarray, C0: np.ndarray, *, iterations: int | None = None, tol: float = 1e-13, max_iterations: int = 12
) -> tuple[np.ndarray, np.ndarray, int]:
    """Warm start by simultaneous plane rotations: all (A.3)-(A.4) angles of a sweep at once, in matrix form.

    Each iteration forms Lambda = C M C^T (A.5), the skew matrix X of the smaller angles
    X_ij = 1/2 atan(2 L_ij / (L_jj - L_ii)) (|X_ij| <= pi/4, = L_ij / (L_jj - L_ii) to first order), and
    C <- R C with R = I - X + X^2 / 2 (two products, X C and X (X C)), made orthogonal by one
    Newton-Schulz step on C, C (3 I - C^T C) / 2 (two more): with (A.5) and the final eigenvalues
    diag(C M C^T), seven BLAS products for one iteration instead of a sweep's n^2 / 2 scalar rotations,
    and, like a sweep from a near-diagonal start, quadratically convergent. Compiled (numba), so the
    products are the whole cost. ``iterations`` fixes the count (the dissertation's "one sweep" is
    ``iterations=1``); otherwise it runs until max |X| <= ``tol`` and raises ValueError after
    ``max_iterations``, or when one iteration's turns are too large for its orthogonalisation
    (||C C^T - I||_F >= 0.5 before the Newton-Schulz step, which then converges: the singular values
    of C lie in (0.7, 1.23)). Returns (C, lam, iterations). M and C0 must be real, finite and (n, n).
    """
    A = _square(M, "M")
    return _rotation_sweeps(
        A, _square(C0, "C0", A.shape[0]), iterations=iterations, tol=tol, max_iterations=max_iterations
    )


def _rotation_sweeps(
    M: np.ndarray, C0: np.ndarray, *, iterations: int | None = None, tol: float = 1e-13, max_iterations: int = 12
) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`rotation_sweeps` on checked input."""
    fixed = iterations is not None
    limit = int(iterations) if iterations is not None else int(max_iterations)
    C, lam, count = _rotations(
        np.ascontiguousarray(M, dtype=float), np.ascontiguousarray(C0, dtype=float), limit, fixed, float(tol)
    )
    if count < 0:
        raise InputError(
            f"simultaneous rotations did not converge in {limit} iterations (or turned too far to stay "
            "orthogonal); the eigenvectors cannot be continued from the previous factors"
        )
    return C, lam, int(count)


if _numba is not None:
    _half_angle = _numba.njit(cache=True, inline="always")(_half_angle)
    _rotations = _numba.njit(cache=True, nogil=True)(_rotations_py)
else:  # pragma: no cover
    _rotations = _rotations_py


# ----------------------------------------------------------------------------- factors
def _sign_convention(C: np.ndarray) -> np.ndarray:
    idx = np.argmax(np.abs(C), axis=1)
    sgn = np.sign(C[np.arange(C.shape[0]), idx])
    return C * sgn[:, None]


def eigenfactors(
    M: np.ndarray,
    previous: Eigenfactors | None = None,
    *,
    sweeps: int | None = None,
    max_rotation: float | None = MAX_ROTATION,
) -> Eigenfactors:
    """Eigenfactors M = C^T S^2 C (3.14)-(3.16), from scratch or warm-started from ``previous``.

    Parameters
    ----------
    M : array_like, (n, n)
        Symmetric positive-definite matrix.
    previous : Eigenfactors, optional
        Factors of a nearby M (the previous step). The new factors come from Jacobi sweeps started at
        ``previous.C`` (Appendix A) and keep its eigenvector order and signs (for n > ``EIGH_ABOVE_N``
        with well-separated eigenvalues: from ``eigh``, re-labelled to ``previous``; ``sweeps`` = 0).
    sweeps : int, optional
        With ``previous``: do exactly this many sweeps (e.g. 1, the dissertation's "one sweep") instead
        of sweeping to convergence; the result is then only as accurate as those sweeps make it.
    max_rotation : float or None
        With ``previous``: raise ValueError if any eigenvector turned by more than this angle (rad)
        from ``previous`` (the step is too large to continue the eigenvectors unambiguously).

    Returns
    -------
    Eigenfactors

    Raises
    ------
    ValueError
        M not square, not finite, not symmetric or not positive definite; ``previous`` of the wrong
        size; warm start not converging or turning too far.
    """
    A = check_spd(M)
    n = A.shape[0]
    if previous is None:
        lam, E = np.linalg.eigh(A)
        _check_positive(lam, "M")
        C = _sign_convention(np.ascontiguousarray(E.T))
        return Eigenfactors(C=C, S=np.sqrt(lam), lam=lam, sweeps=0)
    previous = _check_factors(previous, "previous")
    if previous.C.shape != (n, n):
        raise InputError(f"previous factors are {previous.C.shape[0]}x{previous.C.shape[0]}, M is {n}x{n}")
    if sweeps is None and n > EIGH_ABOVE_N:
        try:  # simultaneous rotations from previous.C: a few BLAS products (cheaper than eigh or a sweep)
            C, lam, _ = _rotation_sweeps(A, previous.C)
            used = 0
        except InputError:  # a large turn: eigh re-labelled, or sweeps where eigh's pair basis is arbitrary
            lam_e, E = np.linalg.eigh(A)
            if np.min(np.diff(lam_e) / lam_e[1:]) > NEAR_EQUAL_GAP:
                _check_positive(lam_e, "M")
                fresh = align(
                    Eigenfactors(C=np.ascontiguousarray(E.T), S=np.sqrt(np.abs(lam_e)), lam=lam_e, sweeps=0), previous
                )
                C, lam, used = fresh.C, fresh.lam, 0
            else:
                C, lam, used = _jacobi_sweeps(A, previous.C)
    elif sweeps is None:
        C, lam, used = _jacobi_sweeps(A, previous.C)
    else:
        if int(sweeps) < 1:
            raise InputError(f"sweeps must be a positive integer, got {sweeps}")
        C = np.array(previous.C, dtype=float, order="C")
        L = C @ A @ C.T
        L = 0.5 * (L + L.T)
        _jacobi_kernel(L, C, 0.0, int(sweeps))
        lam, used = np.diag(L).copy(), int(sweeps)
    _check_positive(lam, "M")
    if max_rotation is not None:
        cosines = np.abs(np.einsum("ij,ij->i", C, previous.C))
        worst = float(np.arccos(np.clip(cosines.min(), -1.0, 1.0)))
        if worst > max_rotation:
            raise InputError(
                f"eigenvectors cannot be continued: an eigenvector turned by {np.degrees(worst):.1f} deg "
                f"in one update (limit {np.degrees(max_rotation):.1f} deg); use a smaller step"
            )
    return Eigenfactors(C=C, S=np.sqrt(lam), lam=lam, sweeps=used)


def factor_residual(factors: Eigenfactors, M: np.ndarray) -> float:
    """How far integrated factors are from factoring M: the largest relative entry of C M C^T - Lambda.

    ``max(|L_ij| / sqrt(L_ii L_jj) (i != j), |L_ii - lam_i| / lam_i, |C C^T - I|)`` with L = C M C^T
    (A.5): the Jacobi convergence measure of a warm start from these factors, plus the diagonal and
    orthogonality drift. In the energy norm a residual r changes the velocity w = C^T S^-1 eta by a
    relative r at most (first order), so it bounds what integrating (3.31), (3.36) has lost.
    """
    factors = _check_factors(factors)
    M = _square(M, "M", factors.n)
    C, lam = factors.C, factors.lam
    L = C @ M @ C.T
    d = np.abs(np.diagonal(L))
    scale = np.sqrt(np.outer(d, d)) + np.finfo(float).tiny
    off = np.abs(L) / scale
    np.fill_diagonal(off, 0.0)
    diag = np.abs(np.diagonal(L) - lam) / np.abs(lam)
    orth = np.abs(C @ C.T - np.eye(C.shape[0])).max()
    out = max(float(off.max()), float(diag.max()), float(orth))
    return out if np.isfinite(out) else float("inf")


def min_gap(factors: Eigenfactors) -> float:
    """Smallest eigenvalue gap |lam_j - lam_i| / max(lam) of the factors (inf for n = 1)."""
    lam = np.sort(_check_factors(factors).lam)
    if lam.size < 2:
        return float("inf")
    return float(np.diff(lam).min() / lam[-1])


def refactor(M: np.ndarray, previous: Eigenfactors, *, eps: float = OMEGA_EPS) -> Eigenfactors:
    """Factors of M(q) continued from ``previous``: the same order and signs, degenerate blocks aligned.

    A warm start (Jacobi sweeps from ``previous.C``, :func:`eigenfactors`; for n > ``EIGH_ABOVE_N``
    ``eigh`` re-labelled by :func:`align`) keeps every eigenvector's label and sign. Inside a cluster of eigenvalues
    closer than ``eps`` (the near-equal pairs of 3.33; exactly repeated eigenvalues of
    symmetric bodies) any orthonormal basis factors M to within the gap (so "closer" is relative to the
    pair's own eigenvalue here: the rotation then costs at most a relative ``eps``), and a warm start may turn the
    basis by up to 45 deg from round-off alone; there the basis is rotated back to the one nearest to
    ``previous`` (orthogonal Procrustes), so the factors stay continuous in the cluster too.
    """
    M = check_spd(M)
    previous = _check_factors(previous, "previous")
    if M.shape[0] > EIGH_ABOVE_N:  # eigh re-labelled: the clusters are aligned below either way
        lam_e, E = np.linalg.eigh(M)
        _check_positive(lam_e, "M")
        G = align(Eigenfactors(C=np.ascontiguousarray(E.T), S=np.sqrt(lam_e), lam=lam_e), previous)
    else:
        G = eigenfactors(M, previous, max_rotation=None)
    lam = G.lam
    order = np.argsort(lam)
    C = G.C.copy()
    start = 0
    for k in range(1, order.size + 1):
        if k == order.size or lam[order[k]] - lam[order[k - 1]] >= eps * lam[order[k]]:
            if k - start > 1:
                idx = order[start:k]
                U, _, Vt = np.linalg.svd(previous.C[idx] @ C[idx].T)
                C[idx] = (U @ Vt) @ C[idx]  # nearest rotation of the cluster to the previous rows
            start = k
    if np.array_equal(C, G.C):
        return G
    L = C @ M @ C.T
    lam2 = np.diagonal(L).copy()
    return Eigenfactors(C=C, S=np.sqrt(lam2), lam=lam2, sweeps=G.sweeps)


def from_arrays(C: np.ndarray, S: np.ndarray, sweeps: int = 0) -> Eigenfactors:
    """Factors from an integrated state (C, S) (no decomposition; lam = S^2)."""
    C = V.real_array(C, "C")
    S = V.real_array(S, "S")
    if C.ndim != 2 or C.shape != (S.shape[0], S.shape[0]) or S.ndim != 1:
        raise InputError(f"C must be (n, n) and S (n,), got {C.shape} and {S.shape}")
    if not (np.isfinite(C).all() and np.isfinite(S).all()):
        raise InputError("C and S must be finite")
    if not (S > 0).all():
        raise InputError(f"S must be positive, got min {S.min():.6g}")
    return Eigenfactors(C=C, S=S, lam=S * S, sweeps=sweeps)


# ----------------------------------------------------------------------------- velocities
def _vec(x: np.ndarray, n: int, name: str) -> np.ndarray:
    return V.finite_array(x, name, last=n)


def eqv_velocity(factors: Eigenfactors, v: np.ndarray) -> np.ndarray:
    """Eigenfactor quasivelocities eta = S C v (3.18), (3.20); leading axes of v allowed."""
    factors = _check_factors(factors)
    v = _vec(v, factors.n, "v")
    return (v @ factors.C.T) * factors.S  # (3.20)


def velocity_from_eqv(factors: Eigenfactors, eta: np.ndarray) -> np.ndarray:
    """Velocities v = C^T S^-1 eta (3.21); leading axes of eta allowed."""
    factors = _check_factors(factors)
    return _velocity_from_eqv(factors, _vec(eta, factors.n, "eta"))


def _velocity_from_eqv(factors: Eigenfactors, eta: np.ndarray) -> np.ndarray:
    """:func:`velocity_from_eqv` unchecked (the EQV right-hand side's stages: their state is checked)."""
    return (eta / factors.S) @ factors.C  # (3.21)


# ----------------------------------------------------------------------------- derivatives
def mu_matrix(factors: Eigenfactors, Mdot: np.ndarray) -> np.ndarray:
    """mu = C Mdot C^T, mu_ij = c_i^T Mdot c_j (3.32 with the errata)."""
    factors = _check_factors(factors)
    Md = V.real_array(Mdot, "Mdot")
    if Md.shape != (factors.n, factors.n):
        raise InputError(f"Mdot must have shape ({factors.n}, {factors.n}), got {Md.shape}")
    if not V.finite(Md):
        raise InputError("Mdot must be finite, got non-finite entries")
    return factors.C @ Md @ factors.C.T  # (3.32)


def near_equal(factors: Eigenfactors, *, eps: float = OMEGA_EPS) -> np.ndarray:
    """Boolean (n, n) mask of off-diagonal pairs with |lam_j - lam_i| < eps max(lam_i, lam_j) (3.33 branch).

    Relative to the pair, not to max(lam): on dog.xml (cond(M) = 5e5) a max(lam)-relative threshold put
    pairs of small eigenvalues 1e-3 apart (relative to themselves) on the branch, and dropping their
    Omega_ij cost 8.5e-8 in the accelerations.
    """
    lam = _check_factors(factors).lam
    gap = np.abs(lam[None, :] - lam[:, None])
    mask = gap < eps * np.maximum(lam[None, :], lam[:, None])
    np.fill_diagonal(mask, False)
    return mask


def omega_matrix(
    factors: Eigenfactors, mu: np.ndarray, *, eps: float = OMEGA_EPS, fallback: np.ndarray | None = None
) -> np.ndarray:
    """Skew eigenvector rates Omega with Cdot = -Omega C (3.31), (3.33).

    Omega_ij = mu_ij / (lam_j - lam_i) where |lam_j - lam_i| >= eps max(lam_i, lam_j); on near-equal pairs the
    entry is taken from ``fallback`` (the caller's linear extrapolation, 3.33 second branch), or 0
    when no fallback is given (the value for eigenvalues that cross with mu_ij = 0, as observed in 3.3).
    """
    factors = _check_factors(factors)
    n = factors.n
    mu = _square(mu, "mu", n)
    fb = None if fallback is None else _square(fallback, "fallback", n)
    gap = factors.lam[None, :] - factors.lam[:, None]  # lam_j - lam_i
    mask = near_equal(factors, eps=eps)
    safe = np.where(mask | np.eye(n, dtype=bool), 1.0, gap)
    Om = mu / safe  # (3.33)
    np.fill_diagonal(Om, 0.0)
    if mask.any():
        if fb is None:
            Om[mask] = 0.0
        else:
            Om[mask] = fb[mask]
    return 0.5 * (Om - Om.T)


def lam_dot(mu: np.ndarray) -> np.ndarray:
    """lamdot_i = mu_ii (3.34)."""
    return np.diagonal(_square(mu, "mu")).copy()  # (3.34)


def sdot(factors: Eigenfactors, mu: np.ndarray) -> np.ndarray:
    """sdot_i = mu_ii / (2 s_i), i.e. [Sdot] = 1/2 [Gamma] [S]^-1 (3.35)-(3.36); returns the diagonal (n,)."""
    factors = _check_factors(factors)
    mu = _square(mu, "mu", factors.n)
    return 0.5 * np.diagonal(mu) / factors.S  # (3.36)


def cdot(factors: Eigenfactors, omega: np.ndarray) -> np.ndarray:
    """Cdot = -Omega C (3.31)."""
    factors = _check_factors(factors)
    return -_square(omega, "omega", factors.n) @ factors.C  # (3.31)


def align(factors: Eigenfactors, reference: Eigenfactors) -> Eigenfactors:
    """Reorder and re-sign ``factors`` to best match ``reference`` (largest |c_i . c_ref_j|).

    Used to compare factors from a fresh ``eigh`` with tracked ones ("up to order and sign").
    """
    factors = _check_factors(factors)
    reference = _check_factors(reference, "reference")
    if factors.C.shape != reference.C.shape:
        raise InputError("factors and reference must have the same size")
    from scipy.optimize import linear_sum_assignment

    O = reference.C @ factors.C.T
    perm = np.argmax(np.abs(O), axis=1)  # the usual case: each reference vector has one clear match
    if len(np.unique(perm)) != len(perm):
        rows, cols = linear_sum_assignment(-np.abs(O))
        perm = cols[np.argsort(rows)]
    sgn = np.sign(O[np.arange(len(perm)), perm])
    sgn[sgn == 0] = 1.0
    C = factors.C[perm] * sgn[:, None]
    return Eigenfactors(C=C, S=factors.S[perm], lam=factors.lam[perm], sweeps=factors.sweeps)
