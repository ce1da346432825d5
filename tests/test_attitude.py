"""Tests of :mod:`eqv.attitude` (Schaub 1998, Chapter II) against identities, scipy and
finite differences.

Tolerances
----------
* ``TOL = 1e-12``: algebraic identities on O(1) quantities (unit quaternions, DCM entries,
  short MRPs, penalty values).  Each formula is a few dozen flops with condition number O(1),
  so the errors are a few ulps (~1e-15); 1e-12 leaves a margin of ~1000 while still catching
  any wrong sign, factor or transposition (which gives O(1) errors).
* Where a coordinate grows like ``1/d`` near its singular set (distance ``d``), samples with
  ``d < 1e-2`` are excluded and the comparison is made relative (``RTOL = 1e-12``): the
  rounding error of the subtraction that forms ``d`` is ``eps/d <= 2e-14``.
* Finite differences use the 4th-order central stencil with ``h = 1e-3`` on unit-size rates:
  truncation ``~h^4/30 |f^(5)| ~ 1e-13`` and round-off ``~eps/h ~ 2e-13`` for unit-size
  rates (the shadow set's grow like ``1/|sigma|^2``); ``FD_TOL = 1e-9``, relative to
  ``max(1, |rate|)``.
* Extended Cayley transforms of random n x n matrices: ``CAYLEY_TOL = 1e-10`` (the brief's
  tolerance; Schur + solves of well-conditioned matrices give ~1e-15).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from scipy.stats import special_ortho_group

from eqv import attitude as A

TOL = 1e-12
RTOL = 1e-12
FD_TOL = 1e-9
CAYLEY_TOL = 1e-10
N = 1000
SEED = 1998

HYP = settings(max_examples=150, deadline=None, derandomize=True)  # reproducible in CI


# ----------------------------------------------------------------------------------------
# helpers and fixtures
# ----------------------------------------------------------------------------------------
def random_quats(n: int, seed: int) -> np.ndarray:
    """Uniform on S^3, both signs of beta_0 (so long and short rotations)."""
    q = np.random.default_rng(seed).standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def canon(q: np.ndarray) -> np.ndarray:
    return np.where(q[..., :1] < 0, -q, q)


def to_xyzw(q: np.ndarray) -> np.ndarray:
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def close(a, b, atol=TOL):
    np.testing.assert_allclose(a, b, rtol=0, atol=atol)


def rel_close(a, b, rtol=RTOL):
    a, b = np.asarray(a), np.asarray(b)
    scale = np.maximum(1.0, np.linalg.norm(b, axis=-1, keepdims=True))
    np.testing.assert_array_less(np.abs(a - b) / scale, rtol)


def fd4(f, h=1e-3):
    """4th-order central difference of t -> f(t) at t = 0."""
    return (-f(2 * h) + 8 * f(h) - 8 * f(-h) + f(-2 * h)) / (12 * h)


def flow(q0: np.ndarray, omega: np.ndarray, t: float) -> np.ndarray:
    """Exact attitude after time t at constant body rate omega: C(t) = exp(-[w~] t) C(0)."""
    wn = np.linalg.norm(omega, axis=-1, keepdims=True)
    dq = np.concatenate([np.cos(wn * t / 2), omega / wn * np.sin(wn * t / 2)], axis=-1)
    return A.quat_multiply(dq, q0)


def rot_about(axis: int, phi: float) -> np.ndarray:
    q = np.zeros(4)
    q[0] = np.cos(phi / 2)
    q[axis] = np.sin(phi / 2)
    return q


@pytest.fixture(scope="module")
def quats() -> np.ndarray:
    return random_quats(N, SEED)


@pytest.fixture(scope="module")
def omegas() -> np.ndarray:
    return np.random.default_rng(SEED + 1).standard_normal((N, 3))


unit_quat = (
    st.tuples(*[st.floats(-1, 1, allow_nan=False) for _ in range(4)])
    .map(np.array)
    .filter(lambda v: np.linalg.norm(v) > 0.1)
    .map(lambda v: v / np.linalg.norm(v))
)
vec3 = st.tuples(*[st.floats(-5, 5, allow_nan=False) for _ in range(3)]).map(np.array)
proj_a = st.one_of(st.sampled_from([-1.0, 0.0, 1.0]), st.floats(-1, 1, allow_nan=False))


# ----------------------------------------------------------------------------------------
# quaternion / DCM helpers
# ----------------------------------------------------------------------------------------
def test_dcm_proper_orthogonal(quats):
    for C in (
        A.dcm_from_quat(quats),
        A.dcm_from_mrp(A.mrp_from_quat(quats, short=False)),
        A.dcm_from_crp(A.crp_from_quat(quats[np.abs(quats[:, 0]) > 1e-2])),
    ):
        close(np.swapaxes(C, -1, -2) @ C - np.eye(3), 0.0)
        close(np.linalg.det(C), 1.0)


def test_dcm_vs_scipy(quats):
    # scipy: scalar last, as_matrix() = [NB] = C^T
    close(A.dcm_from_quat(quats), Rotation.from_quat(to_xyzw(quats)).as_matrix().transpose(0, 2, 1))
    # small-angle sense: C ~ I - Phi [e~] (C maps inertial into body components)
    e, phi = np.array([0.0, 0.6, 0.8]), 1e-7
    q = np.concatenate([[np.cos(phi / 2)], e * np.sin(phi / 2)])
    close(A.dcm_from_quat(q), np.eye(3) - phi * A.skew(e), atol=1e-13)


def test_quat_dcm_roundtrip(quats):
    q = A.quat_from_dcm(A.dcm_from_quat(quats))
    assert np.all(q[:, 0] >= 0)
    close(q, canon(quats))


def test_quat_multiply_composes_in_dcm_order(quats):
    q1, q2 = quats[:500], quats[500:]
    close(A.dcm_from_quat(A.quat_multiply(q1, q2)), A.dcm_from_quat(q1) @ A.dcm_from_quat(q2))
    close(A.quat_multiply(q1, A.quat_conjugate(q1)), np.broadcast_to([1.0, 0, 0, 0], q1.shape))


def test_quat_rate_is_2_11(quats, omegas):
    b0, b1, b2, b3 = quats.T
    # (2.11) typed in from the print
    Bq = 0.5 * np.stack(
        [
            np.stack([b0, -b1, -b2, -b3], -1),
            np.stack([b1, b0, -b3, b2], -1),
            np.stack([b2, b3, b0, -b1], -1),
            np.stack([b3, -b2, b1, b0], -1),
        ],
        -2,
    )
    w4 = np.concatenate([np.zeros((N, 1)), omegas], axis=-1)
    expect = np.einsum("nij,nj->ni", Bq, w4)
    close(A.quat_rate(quats, omegas), expect)
    close(A.quat_rate(quats, omegas), 0.5 * A.quat_multiply(w4, quats))
    # and the exact constant-rate flow satisfies it (FD, see module docstring)
    rel_close(fd4(lambda t: flow(quats, omegas, t)), expect, rtol=FD_TOL)


def test_principal_and_error_angle(quats):
    phi = A.principal_angle(quats)
    assert np.all((phi >= 0) & (phi <= np.pi))
    close(phi, Rotation.from_quat(to_xyzw(quats)).magnitude())
    close(A.principal_angle(-quats), phi)
    q1, q2 = quats[:500], quats[500:]
    err = A.attitude_error_angle(q1, q2)
    C = A.dcm_from_quat(q1) @ np.swapaxes(A.dcm_from_quat(q2), -1, -2)
    close(np.cos(err), (np.trace(C, axis1=-2, axis2=-1) - 1) / 2)
    close(err, A.attitude_error_angle(q2, q1))
    close(A.attitude_error_angle(q1, -q1), 0.0, atol=1e-7)  # acos-like: sqrt(eps)


def test_degenerate_attitudes():
    ident = np.array([1.0, 0, 0, 0])
    close(A.mrp_from_quat(ident), 0.0)
    close(A.mrp_from_dcm(np.eye(3)), 0.0)
    close(A.crp_from_dcm(np.eye(3)), 0.0)
    close(A.penalty_g(np.eye(3), "dcm"), 0.0)
    # Phi = 180 deg: |sigma| = 1, sigma^S = -sigma, g = 1, CRPs singular
    q180 = rot_about(2, np.pi)
    s = A.mrp_from_quat(q180)
    close(np.linalg.norm(s), 1.0)
    close(A.mrp_shadow(s), -s)
    close(A.mrp_switch(s), s)
    close(A.penalty_g(q180, "quat"), 1.0)
    close(A.mrp_from_dcm(A.dcm_from_quat(q180)) ** 2, s**2)  # sign is a tie at 180 deg
    with pytest.raises(A.SingularityError):
        A.crp_from_quat(np.array([0.0, 0, 1, 0]))
    with pytest.raises(A.SingularityError):
        A.crp_from_dcm(np.diag([-1.0, -1.0, 1.0]))
    # Phi near 180 deg from either side: the short set stays |sigma| <= 1 and flips sign
    for d in (1e-9, -1e-9):
        sd = A.mrp_from_quat(rot_about(1, np.pi + d))
        assert np.linalg.norm(sd) <= 1.0
        assert np.sign(sd[0]) == -np.sign(d)
    # Phi near 360 deg: long set huge but finite, short set tiny, same attitude
    d = 1e-6  # Phi = 360 deg - d about b3; beta written with the small angle to keep ulps
    q = np.array([-np.cos(d / 2), 0.0, 0.0, np.sin(d / 2)])
    s_long = A.mrp_from_quat(q, short=False)
    assert 1e6 < np.linalg.norm(s_long) < 1e7  # (1 + beta_0 = 1.25e-13: only ~3 digits)
    s_long = np.array([0.0, 0.0, 1 / np.tan(d / 4)])  # (2.29): tan(Phi/4) = cot(d/4)
    s_short = np.array([0.0, 0.0, -np.tan(d / 4)])  # (2.38)
    rel_close(A.mrp_switch(s_long) / s_short[2], np.array([0, 0, 1.0]))
    rel_close(A.mrp_from_quat(q) / s_short[2], np.array([0, 0, 1.0]))
    close(A.dcm_from_mrp(s_long), A.dcm_from_quat(q))
    # exactly 360 deg: the long set is singular
    with pytest.raises(A.SingularityError):
        A.mrp_from_quat(np.array([-1.0, 0, 0, 0]), short=False)
    close(A.mrp_from_quat(np.array([-1.0, 0, 0, 0])), 0.0)


# ----------------------------------------------------------------------------------------
# MRPs
# ----------------------------------------------------------------------------------------
def test_mrp_vs_scipy(quats):
    # scipy's as_mrp is the short set e tan(Phi/4) of its active matrix [NB] = C^T: identical
    ref = Rotation.from_quat(to_xyzw(quats)).as_mrp()
    close(A.mrp_from_quat(quats), ref)
    close(A.mrp_from_dcm(A.dcm_from_quat(quats)), ref)
    close(A.mrp_from_dcm(Rotation.from_quat(to_xyzw(quats)).as_matrix().transpose(0, 2, 1)), ref)


def test_mrp_short_and_long(quats):
    s = A.mrp_from_quat(quats)
    assert np.all(np.linalg.norm(s, axis=-1) <= 1.0)
    sl = A.mrp_from_quat(-canon(quats), short=False)
    assert np.all(np.linalg.norm(sl, axis=-1) >= 1.0)
    # (2.29), (2.38): sigma = tan(Phi/4) e, sigma^S = tan((Phi - 2 pi)/4) e
    phi = A.principal_angle(quats)
    cq = canon(quats)
    e = cq[:, 1:] / np.linalg.norm(cq[:, 1:], axis=-1, keepdims=True)
    close(s, np.tan(phi / 4)[:, None] * e)
    m = phi > 1e-2
    rel_close(sl[m], (np.tan((phi - 2 * np.pi) / 4)[:, None] * e)[m])


def test_quat_mrp_roundtrip(quats):
    close(A.quat_from_mrp(A.mrp_from_quat(quats)), canon(quats))
    m = quats[:, 0] > -1 + 1e-2  # long set grows like 1/(1 + beta_0)
    close(A.quat_from_mrp(A.mrp_from_quat(quats[m], short=False)), quats[m])


def test_mrp_dcm_roundtrip(quats):
    s = A.mrp_from_quat(quats, short=False)
    close(A.dcm_from_mrp(s), A.dcm_from_quat(quats))
    close(A.mrp_from_dcm(A.dcm_from_mrp(s)), A.mrp_switch(s))


def test_dcm_from_mrp_matches_2_34(quats):
    s = A.mrp_from_quat(quats)
    s1, s2, s3 = s.T
    S = 1 - (s * s).sum(-1)
    # (2.34) as printed (the "..." columns filled in from the third column)
    M = (
        np.stack(
            [
                np.stack([4 * (s1**2 - s2**2 - s3**2) + S**2, 8 * s1 * s2 + 4 * s3 * S, 8 * s1 * s3 - 4 * s2 * S], -1),
                np.stack(
                    [8 * s2 * s1 - 4 * s3 * S, 4 * (-(s1**2) + s2**2 - s3**2) + S**2, 8 * s2 * s3 + 4 * s1 * S], -1
                ),
                np.stack(
                    [8 * s3 * s1 + 4 * s2 * S, 8 * s3 * s2 - 4 * s1 * S, 4 * (-(s1**2) - s2**2 + s3**2) + S**2], -1
                ),
            ],
            -2,
        )
        / ((1 + (s * s).sum(-1)) ** 2)[:, None, None]
    )
    close(A.dcm_from_mrp(s), M)


def test_mrp_shadow_identities(quats):
    s = A.mrp_from_quat(quats, short=False)
    m = np.abs(1 + quats[:, 0]) > 1e-2
    m &= np.linalg.norm(s, axis=-1) > 1e-2
    s = s[m]
    sS = A.mrp_shadow(s)
    # (2.36): shadow = projection of -beta, same attitude, involution
    rel_close(sS, A.mrp_from_quat(-quats[m], short=False))
    close(A.dcm_from_mrp(sS), A.dcm_from_quat(quats[m]))
    rel_close(A.mrp_shadow(sS), s)
    close(np.linalg.norm(s, axis=-1) * np.linalg.norm(sS, axis=-1), 1.0)
    # switching gives the short set of the same attitude
    sw = A.mrp_switch(np.concatenate([s, sS]))
    assert np.all(np.linalg.norm(sw, axis=-1) <= 1.0)
    close(sw[: len(s)], sw[len(s) :])
    with pytest.raises(A.SingularityError):
        A.mrp_shadow(np.zeros((2, 3)))


def test_mrp_B_matrix(quats):
    s = A.mrp_from_quat(quats, short=False)[np.abs(1 + quats[:, 0]) > 0.2]
    B = A.mrp_B(s)
    s1, s2, s3 = s.T
    q = (s * s).sum(-1)
    # (2.40) typed in (times 4)
    B240 = np.stack(
        [
            np.stack([1 - q + 2 * s1**2, 2 * (s1 * s2 - s3), 2 * (s1 * s3 + s2)], -1),
            np.stack([2 * (s2 * s1 + s3), 1 - q + 2 * s2**2, 2 * (s2 * s3 - s1)], -1),
            np.stack([2 * (s3 * s1 - s2), 2 * (s3 * s2 + s1), 1 - q + 2 * s3**2], -1),
        ],
        -2,
    )
    scale = (1 + q) ** 2
    close(B / scale[:, None, None], B240 / scale[:, None, None])
    # (2.46) with the 1/4 taken out of B: B B^T = (1 + s^2)^2 I; (2.43): B^-1 = B^T/(1+s^2)^2
    close(B @ np.swapaxes(B, -1, -2) / scale[:, None, None], np.broadcast_to(np.eye(3), B.shape))
    close(np.swapaxes(B, -1, -2) @ B / scale[:, None, None], np.broadcast_to(np.eye(3), B.shape))


def test_mrp_rate_inverse_2_47(quats, omegas):
    s = A.mrp_from_quat(quats)
    close(A.omega_from_mrp_rate(s, A.mrp_rate(s, omegas)), omegas)
    sd = np.random.default_rng(5).standard_normal((N, 3))
    close(A.mrp_rate(s, A.omega_from_mrp_rate(s, sd)), sd)


def test_mrp_rate_vs_quaternion_kinematics(quats, omegas):
    # sigma(t) from the exact quaternion flow (which obeys (2.11)); FD_TOL, see module doc.
    # Both the original and the shadow set obey the same equation (2.41).
    q = quats[np.abs(A.mrp_from_quat(quats, short=False)).max(-1) < 1.5]
    w = omegas[: len(q)]
    s = A.mrp_from_quat(q, short=False)
    fd = fd4(lambda t: A.mrp_from_quat(flow(q, w, t), short=False))
    rel_close(fd, A.mrp_rate(s, w), rtol=FD_TOL)
    # directional derivative of beta -> sigma along (2.11)
    bd = A.quat_rate(q, w)
    # (2.27) extended off the sphere; beta_dot is tangent to it, so this is d sigma/dt
    fd_chain = fd4(lambda t: (q + t * bd)[:, 1:] / (1 + (q + t * bd)[:, :1]))
    rel_close(fd_chain, A.mrp_rate(s, w), rtol=FD_TOL)
    # shadow set (|sigma^S| <= 5 here)
    m = np.linalg.norm(s, axis=-1) > 0.2
    fdS = fd4(lambda t: A.mrp_shadow(A.mrp_from_quat(flow(q[m], w[m], t), short=False)))
    rel_close(fdS, A.mrp_rate(A.mrp_shadow(s[m]), w[m]), rtol=FD_TOL)
    # (2.42): shadow rate from the original set
    rel_close(A.mrp_shadow_rate(s[m], w[m]), fdS, rtol=FD_TOL)
    rel_close(A.mrp_shadow_rate(s[m], w[m]), A.mrp_rate(A.mrp_shadow(s[m]), w[m]))
    with pytest.raises(A.SingularityError):
        A.mrp_shadow_rate(np.zeros(3), np.ones(3))


# ----------------------------------------------------------------------------------------
# CRPs
# ----------------------------------------------------------------------------------------
def test_crp(quats):
    q = quats[np.abs(quats[:, 0]) > 1e-2]
    g = A.crp_from_quat(q)
    close(A.crp_from_quat(-q), g)  # (2.26): CRP shadow set is identical
    rel_close(A.quat_from_crp(g), canon(q))
    C = A.dcm_from_quat(q)
    close(A.dcm_from_crp(g), C)
    eye = np.eye(3)
    gt = A.skew(g)
    close(A.dcm_from_crp(g), (eye - gt) @ np.linalg.inv(eye + gt))  # (2.23)
    rel_close(A.crp_from_dcm(C), g, rtol=1e-10)  # (2.24): cond(I + C) <= 1/beta_0^2 <= 1e4
    # (2.31)/(2.32) CRP <-> MRP
    s = A.mrp_from_quat(q)
    rel_close(g, 2 * s / (1 - (s * s).sum(-1, keepdims=True)), rtol=1e-10)
    close(s, g / (1 + np.sqrt(1 + (g * g).sum(-1, keepdims=True))))


# ----------------------------------------------------------------------------------------
# general stereographic parameters
# ----------------------------------------------------------------------------------------
A_VALUES = [-1.0, -0.7, -0.3, 0.0, 0.4, 0.9, 1.0]


@pytest.mark.parametrize("a", A_VALUES)
def test_sp_roundtrip_and_shadow(quats, a):
    q = quats[(np.abs(quats[:, 0] - a) > 1e-2) & (np.abs(quats[:, 0] + a) > 1e-2)]
    xi = A.sp_from_quat(q, a)
    close(xi, q[:, 1:] / (q[:, :1] - a))  # (2.5)
    low = q[:, 0] < a
    back = np.where(low[:, None], A.quat_from_sp(xi, a, lower=True), A.quat_from_sp(xi, a))
    close(back, q)
    assert np.all(A.quat_from_sp(xi, a)[:, 0] >= a - TOL)
    # (2.8)/(2.9): the shadow set is the projection of -beta and describes the same attitude
    xiS = np.where(low[:, None], A.sp_shadow(xi, a, lower=True), A.sp_shadow(xi, a))
    rel_close(xiS, A.sp_from_quat(-q, a))
    rel_close(xiS, q[:, 1:] / (q[:, :1] + a))
    lowS = -q[:, 0] < a
    backS = np.where(lowS[:, None], A.quat_from_sp(xiS, a, lower=True), A.quat_from_sp(xiS, a))
    close(backS, -q)
    close(A.dcm_from_quat(backS), A.dcm_from_quat(q))


def test_sp_special_cases(quats):
    q = quats[np.abs(quats[:, 0]) > 1e-2]
    close(A.sp_from_quat(q, 0.0), A.crp_from_quat(q))  # a = 0: CRP (2.15)
    qm = quats[quats[:, 0] > -1 + 1e-2]
    close(A.sp_from_quat(qm, -1.0), A.mrp_from_quat(qm, short=False))  # a = -1: MRP (2.27)
    close(A.quat_from_sp(A.mrp_from_quat(quats), -1.0), A.quat_from_mrp(A.mrp_from_quat(quats)))
    qs = quats[quats[:, 0] < 1 - 1e-2]
    rel_close(A.sp_from_quat(qs, 1.0), A.mrp_shadow(A.mrp_from_quat(qs, short=False)))  # a = +1
    # (2.9) with a = -1 reduces to (2.36)
    s = A.mrp_from_quat(quats)
    s = s[np.linalg.norm(s, axis=-1) > 1e-2]
    rel_close(A.sp_shadow(s, -1.0), A.mrp_shadow(s))


SP_SINGULAR = [  # exactly representable unit quaternions with beta_0 = a
    (-1.0, [-1.0, 0, 0, 0]),
    (0.0, [0.0, 1, 0, 0]),
    (0.0, [0.0, 0.6, 0, -0.8]),
    (0.5, [0.5, 0.5, 0.5, 0.5]),
    (0.5, [0.5, -0.5, 0.5, -0.5]),
    (-0.5, [-0.5, 0.5, -0.5, 0.5]),
    (0.6, [0.6, 0, 0.8, 0]),
    (1.0, [1.0, 0, 0, 0]),
]


@pytest.mark.parametrize("a, q", SP_SINGULAR)
def test_sp_singularity_2_6(a, q):
    # (2.6): beta_0 = a is singular for every axis e; raising is the documented behaviour
    with pytest.raises(A.SingularityError, match=r"2\.6"):
        A.sp_from_quat(np.array(q), a)
    good = [0.0, 1.0, 0, 0] if a == 1.0 else [1.0, 0, 0, 0]
    if a != 1.0:
        assert np.all(np.isfinite(A.sp_from_quat(np.array(good), a)))
    with pytest.raises(A.SingularityError):  # one singular member spoils the batch
        A.sp_from_quat(np.array([good, q]), a)
    # approaching it, the parameters blow up like 1/(beta_0 - a) but stay finite
    phi_s = 2 * np.arccos(a)  # (2.4)
    if 0 < phi_s:
        near = A.sp_from_quat(rot_about(2, phi_s - 1e-6), a)
        assert np.all(np.isfinite(near)) and np.linalg.norm(near) > 1e5


@pytest.mark.parametrize("axis", [0, 1, 2, 3])
@pytest.mark.parametrize("a", A_VALUES)
def test_asp_roundtrip_and_shadow(quats, axis, a):
    b = quats[:, axis]
    q = quats[(np.abs(b - a) > 1e-2) & (np.abs(b + a) > 1e-2)]
    b = q[:, axis]
    rest = [j for j in range(4) if j != axis]
    xi = A.asp_from_quat(q, axis, a)
    close(xi, q[:, rest] / (b[:, None] - a))
    low = b < a
    back = np.where(low[:, None], A.quat_from_asp(xi, axis, a, lower=True), A.quat_from_asp(xi, axis, a))
    close(back, q)
    xiS = np.where(low[:, None], A.asp_shadow(xi, axis, a, lower=True), A.asp_shadow(xi, axis, a))
    rel_close(xiS, A.asp_from_quat(-q, axis, a))
    lowS = -b < a
    backS = np.where(lowS[:, None], A.quat_from_asp(xiS, axis, a, lower=True), A.quat_from_asp(xiS, axis, a))
    close(A.dcm_from_quat(backS), A.dcm_from_quat(q))
    if axis == 0:
        close(xi, A.sp_from_quat(q, a))


def test_asp_eta_2_137(quats):
    q = quats[quats[:, 1] > -1 + 1e-2]
    eta = A.asp_from_quat(q, 1, -1.0)
    close(eta, q[:, [0, 2, 3]] / (q[:, 1:2] + 1))  # (2.137)
    m = np.linalg.norm(eta, axis=-1) > 1e-2
    rel_close(A.asp_shadow(eta[m], 1, -1.0), -eta[m] / (eta[m] ** 2).sum(-1, keepdims=True))  # (2.139)
    # Phi = -180 deg about b1 is singular (2.138); +180 deg is the same attitude and is not
    with pytest.raises(A.SingularityError, match=r"2\.14"):
        A.asp_from_quat(np.array([0.0, -1.0, 0, 0]), 1, -1.0)
    close(A.asp_from_quat(np.array([0.0, 1.0, 0, 0]), 1, -1.0), 0.0)
    # a = -1 on the sphere: singular only for rotations about b1; never for the random sweep
    assert np.all(np.isfinite(A.asp_from_quat(quats[quats[:, 1] > -1 + 1e-12], 1, -1.0)))


@pytest.mark.parametrize("axis", [1, 2, 3])
@pytest.mark.parametrize("a", [-1.0, -0.5, 0.0, 0.5, 0.6, 1.0])
def test_asp_singularity_2_14(axis, a):
    # (2.14): e_i sin(Phi/2) = a.  Build exact unit quaternions with beta_axis = a.
    c = {(-1.0): 0.0, (-0.5): None, 0.0: 1.0, 0.5: None, 0.6: 0.8, 1.0: 0.0}[a]
    q = np.zeros(4)
    if c is None:  # |a| = 0.5: all four components +-0.5
        q[:] = [0.5, 0.5, -0.5, 0.5]
        q[axis] = a
    else:
        q[axis] = a
        q[0 if axis != 0 else 1] = c
    assert np.linalg.norm(q) == 1.0
    with pytest.raises(A.SingularityError, match=r"2\.14"):
        A.asp_from_quat(q, axis, a)
    # (2.12) erratum: about body axis i the singular angle is Phi_s1 = 2 asin(a) (not acos),
    # (2.13): Phi_s2 = 2 pi - Phi_s1 is the other one
    phi1 = 2 * np.arcsin(a)
    for phi in (phi1, 2 * np.pi - phi1):
        near = A.asp_from_quat(rot_about(axis, phi + 1e-7), axis, a)
        assert np.linalg.norm(near) > 1e6
    if 0 < abs(a) < 1:
        # (2.14) needs |e_i| >= |a|: an axis with |e_i| < |a| is never singular at any angle
        e = np.zeros(3)
        e[axis - 1] = 0.99 * abs(a)
        e[axis % 3] = np.sqrt(1 - e[axis - 1] ** 2)
        phis = np.linspace(-4 * np.pi, 4 * np.pi, 2001)
        qq = np.concatenate([np.cos(phis / 2)[:, None], np.sin(phis / 2)[:, None] * e], -1)
        xi = A.asp_from_quat(qq, axis, a)
        assert np.max(np.linalg.norm(xi, axis=-1)) < 1e3


# ----------------------------------------------------------------------------------------
# extended Cayley transform (higher-dimensional MRPs)
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_extended_cayley_roundtrip(n):
    C = special_ortho_group.rvs(n, size=40, random_state=SEED + n)
    S = A.mrp_matrix_from_dcm(C)
    close(S, -np.swapaxes(S, -1, -2), atol=0)
    close(A.dcm_from_mrp_matrix(S), C, atol=CAYLEY_TOL)
    # short set: eigenvalues +-i mu with |mu| <= 1
    assert np.all(np.abs(np.linalg.eigvals(S)) <= 1 + 1e-12)
    eye = np.eye(n)
    # (2.49)/(2.55): both orderings; (2.53): W orthogonal with W W = C
    IpS, ImS = eye + S, eye - S
    inv2 = np.linalg.inv(IpS @ IpS)
    close(ImS @ ImS @ inv2, C, atol=CAYLEY_TOL)
    close(inv2 @ ImS @ ImS, C, atol=CAYLEY_TOL)
    W = ImS @ np.linalg.inv(IpS)
    close(np.swapaxes(W, -1, -2) @ W, np.broadcast_to(eye, W.shape), atol=CAYLEY_TOL)
    close(W @ W, C, atol=CAYLEY_TOL)
    # S -> C -> S for any skew S in the short set (spectral radius < 1)
    M = np.random.default_rng(n).standard_normal((40, n, n))
    K = M - np.swapaxes(M, -1, -2)
    K *= 0.95 / np.abs(np.linalg.eigvals(K)).max(-1)[:, None, None]
    close(A.mrp_matrix_from_dcm(A.dcm_from_mrp_matrix(K)), K, atol=CAYLEY_TOL)


def test_extended_cayley_n3_is_mrp(quats):
    # for 3x3 and C = [BN]: [S] = [sigma~] of the short-set MRP, no sign change
    C = A.dcm_from_quat(quats)
    close(A.mrp_matrix_from_dcm(C), A.skew(A.mrp_from_quat(quats)))
    s_long = A.mrp_from_quat(quats, short=False)[np.abs(1 + quats[:, 0]) > 1e-2]
    close(A.dcm_from_mrp_matrix(A.skew(s_long)), A.dcm_from_mrp(s_long))


def test_extended_cayley_degenerate():
    for n in (3, 4, 6):
        close(A.mrp_matrix_from_dcm(np.eye(n)), 0.0)
    for d in ([-1.0, -1, 1, 1], [-1.0, -1, -1, -1], [-1.0, -1, 1]):
        C = np.diag(d)
        S = A.mrp_matrix_from_dcm(C)
        close(A.dcm_from_mrp_matrix(S), C)
        mu = np.sort(np.abs(np.linalg.eigvals(S)))
        close(mu, np.sort((np.array(d) < 0).astype(float)))  # -1 pairs -> |mu| = 1 (|sigma| = 1)
    with pytest.raises(ValueError, match="proper"):
        A.mrp_matrix_from_dcm(np.diag([-1.0, 1, 1, 1]))
    with pytest.raises(ValueError, match="skew"):
        A.dcm_from_mrp_matrix(np.eye(4))


# ----------------------------------------------------------------------------------------
# penalty functions
# ----------------------------------------------------------------------------------------
def test_penalty_g_every_set(quats):
    q = quats[(np.abs(quats[:, 0]) > 1e-2) & (quats[:, 0] > -1 + 1e-2)]
    C = A.dcm_from_quat(q)
    g = (3 - np.trace(C, axis1=-2, axis2=-1)) / 4  # (2.91)
    s = A.mrp_from_quat(q, short=False)
    for x, kind in [
        (C, "dcm"),
        (q, "quat"),
        (-q, "quat"),
        (A.crp_from_quat(q), "crp"),
        (s, "mrp"),
        (A.mrp_from_quat(q), "mrp"),
        (A.mrp_shadow(s), "mrp_shadow"),
        (A.principal_angle(q), "angle"),
    ]:
        close(A.penalty_g(x, kind), g)
    close(g, 1 - q[:, 0] ** 2)
    assert np.all((g >= 0) & (g <= 1 + TOL))
    # (2.94)/(2.95): G = sigma^T sigma = tan^2(Phi/4) for the short set
    ss = A.mrp_from_quat(q)
    close(A.penalty_G(ss), np.tan(A.principal_angle(q) / 4) ** 2)
    assert np.all(A.penalty_G(ss) <= 1 + TOL)


# ----------------------------------------------------------------------------------------
# batch shapes
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("lead", [(), (1,), (7,), (2, 3), (0,)])
def test_batch_shapes(lead):
    n = int(np.prod(lead)) if lead else 1
    q = random_quats(max(n, 1), 3)[:n].reshape(lead + (4,))
    q = canon(q)
    w = np.ones(lead + (3,))
    s = A.mrp_from_quat(q)
    C = A.dcm_from_quat(q)
    assert s.shape == lead + (3,)
    assert C.shape == lead + (3, 3)
    assert A.quat_from_dcm(C).shape == lead + (4,)
    assert A.mrp_from_dcm(C).shape == lead + (3,)
    assert A.quat_from_mrp(s).shape == lead + (4,)
    assert A.mrp_B(s).shape == lead + (3, 3)
    assert A.mrp_rate(s, w).shape == lead + (3,)
    assert A.mrp_rate(s, np.ones(3)).shape == lead + (3,)  # broadcasting
    assert A.omega_from_mrp_rate(s, w).shape == lead + (3,)
    assert A.mrp_switch(s + 2.0).shape == lead + (3,)
    assert A.mrp_shadow_rate(s + 0.1, w).shape == lead + (3,)
    assert A.mrp_shadow(s + 0.1).shape == lead + (3,)
    assert A.crp_from_quat(q).shape == lead + (3,)
    assert A.quat_from_crp(s).shape == lead + (4,)
    assert A.dcm_from_crp(s).shape == lead + (3, 3)
    assert A.crp_from_dcm(C).shape == lead + (3,)
    assert A.sp_from_quat(q, -0.5).shape == lead + (3,)
    assert A.quat_from_sp(s, -0.5).shape == lead + (4,)
    assert A.sp_shadow(s + 0.1, -0.5).shape == lead + (3,)
    for axis in range(4):
        assert A.asp_from_quat(q, axis, -1.0).shape == lead + (3,)
        assert A.quat_from_asp(s, axis, -1.0).shape == lead + (4,)
        assert A.asp_shadow(s + 0.1, axis, -1.0).shape == lead + (3,)
    assert A.mrp_matrix_from_dcm(C).shape == lead + (3, 3)
    assert A.dcm_from_mrp_matrix(A.skew(s)).shape == lead + (3, 3)
    assert A.penalty_g(C, "dcm").shape == lead
    assert A.penalty_g(q, "quat").shape == lead
    assert A.penalty_g(s, "mrp").shape == lead
    assert A.penalty_G(s).shape == lead
    assert A.principal_angle(q).shape == lead
    assert A.attitude_error_angle(q, q).shape == lead
    assert A.quat_multiply(q, q).shape == lead + (4,)
    assert A.quat_rate(q, w).shape == lead + (4,)
    if n:
        flat = q.reshape(-1, 4)
        close(A.mrp_from_quat(q).reshape(-1, 3), A.mrp_from_quat(flat))


# ----------------------------------------------------------------------------------------
# bad input
# ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: A.mrp_from_quat(np.ones(3)), r"q must have shape \(\.\.\., 4\)"),
        (lambda: A.mrp_from_quat(np.ones((2, 5))), r"q must have shape \(\.\.\., 4\)"),
        (lambda: A.dcm_from_mrp(np.ones(4)), r"sigma must have shape \(\.\.\., 3\)"),
        (lambda: A.mrp_from_dcm(np.eye(4)), r"C must have shape \(\.\.\., 3, 3\)"),
        (lambda: A.mrp_from_dcm(np.ones(3)), r"C must have shape"),
        (lambda: A.mrp_rate(np.zeros(3), np.zeros(4)), r"omega must have shape"),
        (lambda: A.omega_from_mrp_rate(np.zeros(3), np.zeros(2)), r"sigma_dot must have shape"),
        (lambda: A.quat_from_sp(np.zeros(4), 0.0), r"xi must have shape"),
        (lambda: A.mrp_matrix_from_dcm(np.ones((3, 4))), r"C must have shape \(\.\.\., n, n\)"),
        (lambda: A.dcm_from_mrp_matrix(np.ones(3)), r"S must have shape"),
        (lambda: A.penalty_g(np.ones(3), "quat"), r"x must have shape \(\.\.\., 4\)"),
        (lambda: A.mrp_from_quat([np.nan, 0, 0, 1]), "non-finite"),
        (lambda: A.dcm_from_mrp([0, np.inf, 0]), "non-finite"),
        (lambda: A.mrp_rate([0, 0, 0], [np.nan, 0, 0]), "non-finite"),
        (lambda: A.mrp_from_dcm(np.full((3, 3), np.nan)), "non-finite"),
        (lambda: A.mrp_matrix_from_dcm(np.full((4, 4), np.nan)), "non-finite"),
        (lambda: A.mrp_from_quat([1.0, 1, 0, 0]), "unit quaternion"),
        (lambda: A.mrp_from_dcm(2 * np.eye(3)), "orthogonal"),
        (lambda: A.mrp_from_dcm(-np.eye(3)), "proper"),
        (lambda: A.sp_from_quat([1.0, 0, 0, 0], 1.5), r"\[-1, 1\]"),
        (lambda: A.sp_from_quat([1.0, 0, 0, 0], np.nan), "finite"),
        (lambda: A.asp_from_quat([1.0, 0, 0, 0], 4, 0.0), "axis"),
        (lambda: A.penalty_g(np.eye(3), "euler"), "kind"),
    ],
)
def test_bad_input_value_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()


@pytest.mark.parametrize(
    "call",
    [
        lambda: A.mrp_from_quat(["a", "b", "c", "d"]),
        lambda: A.dcm_from_mrp(np.array([1j, 0, 0])),
        lambda: A.sp_from_quat([1.0, 0, 0, 0], "0"),
        lambda: A.asp_from_quat([1.0, 0, 0, 0], 1.0, 0.0),
        lambda: A.penalty_g(np.eye(3), 3),
    ],
)
def test_bad_input_type_error(call):
    with pytest.raises(TypeError):
        call()


# ----------------------------------------------------------------------------------------
# hypothesis properties
# ----------------------------------------------------------------------------------------
@HYP
@given(unit_quat)
def test_prop_quat_mrp_dcm(q):
    s = A.mrp_from_quat(q)
    C = A.dcm_from_quat(q)
    close(A.quat_from_mrp(s), canon(q))
    close(A.dcm_from_mrp(s), C)
    close(C.T @ C, np.eye(3))
    close(np.linalg.det(C), 1.0)
    if abs(q[0]) > 1e-6:  # at Phi = 180 deg the short set is a sign tie
        close(A.mrp_from_dcm(C), s)
        close(s, Rotation.from_quat(to_xyzw(q)).as_mrp())
    close(A.penalty_g(q, "quat"), A.penalty_g(C, "dcm"))
    close(A.penalty_g(s, "mrp"), A.penalty_g(C, "dcm"))


@HYP
@given(vec3)
def test_prop_mrp_any_vector(s):
    # every vector is an MRP set (original or shadow) of a unique attitude
    C = A.dcm_from_mrp(s)
    close(C.T @ C, np.eye(3))
    close(A.dcm_from_quat(A.quat_from_mrp(s)), C)
    sw = A.mrp_switch(s)
    assert np.linalg.norm(sw) <= 1.0
    close(A.dcm_from_mrp(sw), C)
    close(A.omega_from_mrp_rate(s, A.mrp_rate(s, np.array([0.3, -1.0, 2.0]))), [0.3, -1.0, 2.0], atol=1e-11)
    assume(np.linalg.norm(s) > 1e-3)
    close(A.dcm_from_mrp(A.mrp_shadow(s)), C)
    close(A.penalty_g(A.mrp_shadow(s), "mrp_shadow"), A.penalty_g(C, "dcm"))


@HYP
@given(unit_quat, proj_a)
def test_prop_sp_roundtrip(q, a):
    assume(abs(q[0] - a) > 1e-6)
    xi = A.sp_from_quat(q, a)
    close(A.quat_from_sp(xi, a, lower=bool(q[0] < a)), q)


@HYP
@given(unit_quat, st.integers(0, 3), proj_a)
def test_prop_asp_roundtrip(q, axis, a):
    assume(abs(q[axis] - a) > 1e-6)
    xi = A.asp_from_quat(q, axis, a)
    low = bool(q[axis] < a)
    close(A.quat_from_asp(xi, axis, a, lower=low), q)
    assume(abs(q[axis] + a) > 1e-2 and abs(q[axis] - a) > 1e-2)
    xiS = A.asp_shadow(xi, axis, a, lower=low)
    rel_close(xiS, A.asp_from_quat(-q, axis, a))
    back = A.quat_from_asp(xiS, axis, a, lower=bool(-q[axis] < a))
    close(A.dcm_from_quat(back), A.dcm_from_quat(q))


@HYP
@given(unit_quat)
def test_prop_crp(q):
    assume(abs(q[0]) > 1e-2)
    g = A.crp_from_quat(q)
    close(A.quat_from_crp(g), canon(q))
    close(A.dcm_from_crp(g), A.dcm_from_quat(q))
    close(A.penalty_g(g, "crp"), A.penalty_g(q, "quat"))
