"""Fault injection into the library's numeric functions: the attitude maps, the eigenfactors, the EQV
right-hand side and the System queries keep their promise, no nan or inf returned silently.

Each family is driven with the inputs that used to slip through: huge and tiny magnitudes (1e200,
5e-324), nan and inf entries, complex arrays (a Hermitian matrix, a vector with zero imaginary part),
strings, and integer arrays. Every call either returns the finite, correct value (checked against
scipy's ``Rotation`` or an 800-digit ``decimal`` evaluation of the same formula) or raises
:class:`~eqv.errors.InputError` whose message names the argument; complex input raises
:class:`~eqv.validate.InputTypeError` (an ``InputError`` that is also a ``TypeError``).
"""

from __future__ import annotations

import math
from decimal import Decimal, localcontext

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from eqv import attitude as A
from eqv import dynamics as dy
from eqv import eigenfactors as ef
from eqv.errors import InputError
from eqv.system import System
from eqv.validate import InputTypeError

HYP = settings(max_examples=200, deadline=None, derandomize=True)
TOL = 1e-12

S3 = [0.1, -0.2, 0.3]
Q1 = [1.0, 0.0, 0.0, 0.0]


# ----------------------------------------------------------------------------------------- references
def rotation_of_mrp(sigma: np.ndarray) -> np.ndarray:
    """[BN] of an MRP from scipy: rotation by 4 atan|sigma| about sigma / |sigma| (|sigma| by hypot)."""
    n = math.hypot(*sigma)
    e = np.asarray(sigma) / n if n > 0 else np.zeros(3)
    if not np.all(np.isfinite(e)):  # |sigma| overflows: scale first
        m = np.max(np.abs(sigma))
        e = (np.asarray(sigma) / m) / math.hypot(*(np.asarray(sigma) / m))
    return Rotation.from_rotvec(e * 4.0 * math.atan(n)).as_matrix().T


def rotation_of_crp(q: np.ndarray) -> np.ndarray:
    """[BN] of a CRP from scipy: rotation by 2 atan|q| about q / |q|."""
    m = np.max(np.abs(q))
    e = (np.asarray(q) / m) / math.hypot(*(np.asarray(q) / m))
    return Rotation.from_rotvec(e * 2.0 * math.atan(math.hypot(*q))).as_matrix().T


def _sp_decimal(xi: list[float], a: float, lower: bool) -> tuple[list[Decimal], Decimal, Decimal, Decimal, int]:
    """(xi, a, xi^2, sqrt(1 + xi^2 (1 - a^2)), the branch sign) as decimals (call in an 800-digit context)."""
    x = [Decimal(v) for v in xi]
    ad = Decimal(a)
    x2 = sum(v * v for v in x)
    return x, ad, x2, (1 + x2 * (1 - ad * ad)).sqrt(), -1 if lower else 1


def sp_inverse_decimal(xi: list[float], a: float, lower: bool) -> np.ndarray:
    """(2.7) in 800-digit decimal arithmetic (1 + xi^2 exact for |xi| in 1e-300..1e300)."""
    with localcontext() as ctx:
        ctx.prec = 800
        x, ad, x2, r, sgn = _sp_decimal(xi, a, lower)
        b0 = (ad * x2 + sgn * r) / (1 + x2)
        rest = [v * (sgn * r - ad) / (1 + x2) for v in x]
        return np.array([float(b0)] + [float(v) for v in rest])


def sp_shadow_decimal(xi: list[float], a: float, lower: bool) -> np.ndarray:
    """(2.9) in 800-digit decimal arithmetic."""
    with localcontext() as ctx:
        ctx.prec = 800
        x, ad, x2, r, sgn = _sp_decimal(xi, a, lower)
        den = ad + 2 * ad * x2 + sgn * r
        return np.array([float(v * (sgn * r - ad) / den) for v in x])


def mrp_shadow_decimal(s: list[float]) -> np.ndarray:
    """(2.36) in decimal arithmetic."""
    with localcontext() as ctx:
        ctx.prec = 800
        x = [Decimal(v) for v in s]
        s2 = sum(v * v for v in x)
        return np.array([float(-v / s2) for v in x])


def direction(seed: int) -> np.ndarray:
    e = np.random.default_rng(seed).normal(size=3)
    return e / np.linalg.norm(e)


# ----------------------------------------------------------------------------------------- attitude
HUGE = [
    [1e200, 0.0, 0.0],
    [1e200, -3e200, 2e200],
    [2e154, 0.0, 0.0],  # sigma^2 overflows just here
    [1.7e308, 1.7e308, 0.0],  # |sigma| itself overflows
    [-1e30, 2e30, 5e29],
]


@pytest.mark.parametrize("sigma", HUGE + [[1e-200, 2e-200, 0.0], [5e-324, 0.0, 0.0], [0.3, -0.4, 2.0]])
def test_dcm_from_mrp_of_any_finite_mrp_is_the_rotation(sigma):
    """dcm_from_mrp([1e200, 0, 0]) was nan; the module promises a finite answer for the original and
    the shadow set: evaluated from the shadow set where |sigma| > 1, it is scipy's rotation to 1e-12."""
    C = A.dcm_from_mrp(sigma)
    np.testing.assert_allclose(C, rotation_of_mrp(np.array(sigma)), rtol=0, atol=TOL)
    np.testing.assert_allclose(A.dcm_from_quat(A.quat_from_mrp(sigma)), C, rtol=0, atol=TOL)
    np.testing.assert_allclose(A.dcm_from_mrp(A.mrp_switch(sigma)), C, rtol=0, atol=TOL)


@HYP
@given(st.integers(0, 10_000), st.floats(-300.0, 300.0))
def test_bounded_attitude_maps_are_exact_at_every_magnitude(seed, k):
    """DCMs, quaternions and penalties of MRPs/CRPs/stereographic parameters of size 10^k (|k| <= 300)."""
    x = direction(seed) * 10.0**k
    np.testing.assert_allclose(A.dcm_from_mrp(x), rotation_of_mrp(x), rtol=0, atol=TOL)
    np.testing.assert_allclose(A.dcm_from_crp(x), rotation_of_crp(x), rtol=0, atol=TOL)
    np.testing.assert_allclose(A.dcm_from_quat(A.quat_from_crp(x)), rotation_of_crp(x), rtol=0, atol=TOL)
    n = math.hypot(*x)
    assert abs(A.penalty_g(x, "mrp") - math.sin(2.0 * math.atan(n)) ** 2) < TOL
    assert abs(A.penalty_g(x, "crp") - math.sin(math.atan(n)) ** 2) < TOL
    for a, lower in [(-1.0, False), (-0.3, False), (0.0, False), (0.5, True), (1.0, True)]:
        np.testing.assert_allclose(A.quat_from_sp(x, a, lower=lower), sp_inverse_decimal(list(x), a, lower), atol=TOL)
        try:
            ref = sp_shadow_decimal(list(x), a, lower)
        except ZeroDivisionError:  # the shadow set's own singularity (beta_0 = -a)
            continue
        if np.all(np.isfinite(ref)) and np.max(np.abs(ref)) < 1e300:
            got = A.sp_shadow(x, a, lower=lower)
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-300)


@HYP
@given(st.integers(0, 10_000), st.floats(-300.0, 300.0), st.floats(-300.0, 300.0))
def test_mrp_rates_and_shadows_are_finite_and_right_or_refused(seed, k, j):
    """The MRP rates and shadows of sigma = e 10^k, omega = e' 10^j: the right value, or InputError
    (a SingularityError where the shadow set is at infinity, an overflow where the value exceeds float64)."""
    s = direction(seed) * 10.0**k
    w = direction(seed + 1) * 10.0**j
    for f in (A.mrp_shadow, A.mrp_switch, A.mrp_B, A.penalty_G, lambda x: A.mrp_rate(x, w)):
        try:
            out = f(s)
        except InputError:
            continue
        assert np.all(np.isfinite(out))
    try:
        shadow = A.mrp_shadow(s)
    except InputError:  # only where -sigma / sigma^2 overflows
        assert math.hypot(*s) < 1e-307
    else:
        np.testing.assert_allclose(shadow, mrp_shadow_decimal(list(s)), rtol=1e-14, atol=1e-320)
    try:
        rate = A.mrp_shadow_rate(s, w)
    except InputError:
        pass
    else:
        assert np.all(np.isfinite(rate))
        if abs(k) < 100 and abs(j) < 100:  # (2.42) equals the kinematics (2.41) of the shadow set
            ref = A.mrp_rate(A.mrp_shadow(s), w)
            np.testing.assert_allclose(rate, ref, rtol=1e-9, atol=1e-12 * np.max(np.abs(ref)))
    if abs(k) < 100 and abs(j) < 100:
        try:
            sd = A.mrp_rate(s, w)
        except InputError:
            return
        np.testing.assert_allclose(A.omega_from_mrp_rate(s, sd), w, rtol=1e-9, atol=1e-9 * np.max(np.abs(w)))


VEC3_CALLS = [
    ("skew", lambda x: A.skew(x), "v"),
    ("quat_from_mrp", lambda x: A.quat_from_mrp(x), "sigma"),
    ("mrp_shadow", lambda x: A.mrp_shadow(x), "sigma"),
    ("mrp_switch", lambda x: A.mrp_switch(x), "sigma"),
    ("dcm_from_mrp", lambda x: A.dcm_from_mrp(x), "sigma"),
    ("mrp_B", lambda x: A.mrp_B(x), "sigma"),
    ("mrp_rate.sigma", lambda x: A.mrp_rate(x, S3), "sigma"),
    ("mrp_rate.omega", lambda x: A.mrp_rate(S3, x), "omega"),
    ("omega_from_mrp_rate.sigma", lambda x: A.omega_from_mrp_rate(x, S3), "sigma"),
    ("omega_from_mrp_rate.sigma_dot", lambda x: A.omega_from_mrp_rate(S3, x), "sigma_dot"),
    ("mrp_shadow_rate.sigma", lambda x: A.mrp_shadow_rate(x, S3), "sigma"),
    ("mrp_shadow_rate.omega", lambda x: A.mrp_shadow_rate(S3, x), "omega"),
    ("quat_from_crp", lambda x: A.quat_from_crp(x), "crp"),
    ("dcm_from_crp", lambda x: A.dcm_from_crp(x), "crp"),
    ("quat_from_sp", lambda x: A.quat_from_sp(x, 0.3), "xi"),
    ("sp_shadow", lambda x: A.sp_shadow(x, -0.4), "xi"),
    ("quat_from_asp", lambda x: A.quat_from_asp(x, 2, 0.3), "xi"),
    ("asp_shadow", lambda x: A.asp_shadow(x, 1, 0.3), "xi"),
    ("penalty_g.crp", lambda x: A.penalty_g(x, "crp"), "x"),
    ("penalty_g.mrp", lambda x: A.penalty_g(x, "mrp"), "x"),
    ("penalty_G", lambda x: A.penalty_G(x), "sigma"),
    ("quat_rate.omega", lambda x: A.quat_rate(Q1, x), "omega"),
]
QUAT_CALLS = [
    ("quat_conjugate", lambda x: A.quat_conjugate(x), "q"),
    ("quat_multiply.q1", lambda x: A.quat_multiply(x, Q1), "q1"),
    ("quat_multiply.q2", lambda x: A.quat_multiply(Q1, x), "q2"),
    ("quat_rate.q", lambda x: A.quat_rate(x, S3), "q"),
    ("dcm_from_quat", lambda x: A.dcm_from_quat(x), "q"),
    ("principal_angle", lambda x: A.principal_angle(x), "q"),
    ("attitude_error_angle.q1", lambda x: A.attitude_error_angle(x, Q1), "q1"),
    ("attitude_error_angle.q2", lambda x: A.attitude_error_angle(Q1, x), "q2"),
    ("mrp_from_quat", lambda x: A.mrp_from_quat(x), "q"),
    ("crp_from_quat", lambda x: A.crp_from_quat(x), "q"),
    ("sp_from_quat", lambda x: A.sp_from_quat(x, 0.3), "q"),
    ("asp_from_quat", lambda x: A.asp_from_quat(x, 1, 0.3), "q"),
    ("penalty_g.quat", lambda x: A.penalty_g(x, "quat"), "x"),
]
DCM_CALLS = [
    ("quat_from_dcm", lambda x: A.quat_from_dcm(x), "C"),
    ("mrp_from_dcm", lambda x: A.mrp_from_dcm(x), "C"),
    ("crp_from_dcm", lambda x: A.crp_from_dcm(x), "C"),
    ("mrp_matrix_from_dcm", lambda x: A.mrp_matrix_from_dcm(x), "C"),
    ("penalty_g.dcm", lambda x: A.penalty_g(x, "dcm"), "x"),
    ("dcm_from_mrp_matrix", lambda x: A.dcm_from_mrp_matrix(x), "S"),
]
SCALAR_CALLS = [
    ("sp_from_quat.a", lambda x: A.sp_from_quat(Q1, x), "a"),
    ("quat_from_sp.a", lambda x: A.quat_from_sp(S3, x), "a"),
    ("sp_shadow.a", lambda x: A.sp_shadow(S3, x), "a"),
    ("asp_from_quat.a", lambda x: A.asp_from_quat(Q1, 1, x), "a"),
    ("penalty_g.angle", lambda x: A.penalty_g(x, "angle"), "x"),
]


def _bad(n: int, shape: tuple[int, ...] | None = None) -> list[tuple[str, object, type]]:
    base = np.zeros(shape or (n,))
    if shape is not None:
        base = np.eye(shape[0])
    nan, inf, cplx = base.copy(), base.copy(), base.astype(complex)
    nan.flat[0], inf.flat[1] = np.nan, -np.inf
    cplx.flat[1] = 1j
    return [
        ("nan", nan, InputError),
        ("inf", inf, InputError),
        ("complex", cplx, InputTypeError),
        ("complex, zero imaginary part", base.astype(complex), InputTypeError),
        ("python complex", [complex(v) for v in base.ravel()] if shape is None else cplx.tolist(), InputTypeError),
        ("strings", np.full(shape or (n,), "1"), InputTypeError),
    ]


ATT_BAD = (
    [(c, b) for c in VEC3_CALLS for b in _bad(3)]
    + [(c, b) for c in QUAT_CALLS for b in _bad(4)]
    + [(c, b) for c in DCM_CALLS for b in _bad(3, (3, 3))]
    + [(c, b) for c in SCALAR_CALLS for b in [("nan", float("nan"), InputError), ("complex", 0.5j, InputTypeError)]]
)


@pytest.mark.parametrize("call, bad", ATT_BAD, ids=[f"{c[0]}-{b[0]}" for c, b in ATT_BAD])
def test_attitude_refuses_bad_input_naming_the_argument(call, bad):
    _, f, name = call
    _, value, err = bad
    with pytest.raises(err) as info:
        f(value)
    assert isinstance(info.value, InputError) and name in str(info.value)
    if err is InputTypeError:
        assert isinstance(info.value, TypeError)  # the promise of the module docstring holds too


EXTREME3 = [[1e200, 0.0, 0.0], [1e200, -3e200, 2e200], [1.7e308, 1.7e308, 0.0], [1e-200, 0.0, 0.0], [5e-324, 0.0, 0.0]]


@pytest.mark.parametrize("call", VEC3_CALLS, ids=[c[0] for c in VEC3_CALLS])
@pytest.mark.parametrize("x", EXTREME3)
def test_attitude_extreme_vectors_give_finite_values_or_input_error(call, x):
    try:
        out = call[1](x)
    except InputError as exc:  # the value does not exist in float64
        assert isinstance(exc, A.SingularityError) or "overflows" in str(exc)
        return
    assert np.all(np.isfinite(out))


@HYP
@given(st.integers(0, 10_000), st.floats(-320.0, 308.0), st.sampled_from([c[0] for c in VEC3_CALLS]))
def test_attitude_vectors_of_any_magnitude_never_give_nan_or_inf(seed, k, cid):
    """Every vector-taking function at 10^k (|k| up to 320, subnormal to max float): finite, or InputError."""
    f = dict((c[0], c[1]) for c in VEC3_CALLS)[cid]
    try:
        out = f(direction(seed) * 10.0**k)
    except InputError as exc:
        assert isinstance(exc, A.SingularityError) or "overflows" in str(exc)
        return
    assert np.all(np.isfinite(out))


@pytest.mark.parametrize("call", VEC3_CALLS + QUAT_CALLS, ids=[c[0] for c in VEC3_CALLS + QUAT_CALLS])
def test_attitude_integer_input_is_cast(call):
    f = call[1]
    x = np.array([1, 0, 0, 0]) if call in QUAT_CALLS else np.array([1, -2, 3])
    try:
        want = f(x.astype(float))
    except InputError:
        with pytest.raises(InputError):
            f(x)
        return
    np.testing.assert_array_equal(f(x), want)


# ----------------------------------------------------------------------------------------- eigenfactors
M2 = np.array([[2.0, 0.5], [0.5, 3.0]])
HERMITIAN = np.array([[2.0, 0.5 + 1j], [0.5 - 1j, 3.0]])


def _factors() -> ef.Eigenfactors:
    return ef.eigenfactors(M2)


EF_CALLS = [  # (id, call with the bad array, argument name, kind of the bad array)
    ("check_spd", lambda x: ef.check_spd(x), "M", "M"),
    ("eigenfactors", lambda x: ef.eigenfactors(x), "M", "M"),
    ("eigenfactors.warm", lambda x: ef.eigenfactors(x, _factors()), "M", "M"),
    ("jacobi_sweeps.M", lambda x: ef.jacobi_sweeps(x, _factors().C), "M", "M"),
    ("jacobi_sweeps.C0", lambda x: ef.jacobi_sweeps(M2, x), "C0", "M"),
    ("rotation_sweeps.M", lambda x: ef.rotation_sweeps(x, _factors().C), "M", "M"),
    ("rotation_sweeps.C0", lambda x: ef.rotation_sweeps(M2, x), "C0", "M"),
    ("factor_residual", lambda x: ef.factor_residual(_factors(), x), "M", "M"),
    ("refactor", lambda x: ef.refactor(x, _factors()), "M", "M"),
    ("from_arrays.C", lambda x: ef.from_arrays(x, np.ones(2)), "C", "M"),
    ("from_arrays.S", lambda x: ef.from_arrays(np.eye(2), x), "S", "v"),
    ("eqv_velocity", lambda x: ef.eqv_velocity(_factors(), x), "v", "v"),
    ("velocity_from_eqv", lambda x: ef.velocity_from_eqv(_factors(), x), "eta", "v"),
    ("mu_matrix", lambda x: ef.mu_matrix(_factors(), x), "Mdot", "M"),
    ("omega_matrix.mu", lambda x: ef.omega_matrix(_factors(), x), "mu", "M"),
    ("omega_matrix.fallback", lambda x: ef.omega_matrix(_factors(), M2, fallback=x), "fallback", "M"),
    ("lam_dot", lambda x: ef.lam_dot(x), "mu", "M"),
    ("sdot", lambda x: ef.sdot(_factors(), x), "mu", "M"),
    ("cdot", lambda x: ef.cdot(_factors(), x), "omega", "M"),
    ("min_gap", lambda x: ef.min_gap(ef.Eigenfactors(C=x, S=np.ones(2), lam=np.ones(2))), "factors.C", "M"),
    ("near_equal", lambda x: ef.near_equal(ef.Eigenfactors(C=np.eye(2), S=x, lam=np.ones(2))), "factors.S", "v"),
    ("align", lambda x: ef.align(_factors(), ef.Eigenfactors(C=x, S=np.ones(2), lam=np.ones(2))), "reference", "M"),
    ("eqv_velocity.factors", lambda x: ef.eqv_velocity(ef.Eigenfactors(C=x, S=np.ones(2), lam=np.ones(2)), [1, 2]),
     "factors", "M"),
]  # fmt: skip


def _ef_bad(kind: str) -> list[tuple[str, object, type]]:
    if kind == "M":
        nan = M2.copy()
        nan[0, 0] = np.nan
        inf = M2.copy()
        inf[1, 1] = np.inf
        return [
            ("hermitian", HERMITIAN, InputTypeError),
            ("complex, zero imaginary part", M2.astype(complex), InputTypeError),
            ("nan", nan, InputError),
            ("inf", inf, InputError),
        ]
    return [
        ("complex", np.array([1.0 + 1j, 2.0]), InputTypeError),
        ("nan", np.array([np.nan, 1.0]), InputError),
        ("inf", np.array([1.0, np.inf]), InputError),
    ]


EF_BAD = [(c, b) for c in EF_CALLS for b in _ef_bad(c[3])]


@pytest.mark.parametrize("call, bad", EF_BAD, ids=[f"{c[0]}-{b[0]}" for c, b in EF_BAD])
def test_eigenfactors_refuse_complex_and_non_finite_input(call, bad):
    """A complex Hermitian M was silently reduced to its real part (a ComplexWarning at most)."""
    _, f, name, _ = call
    _, value, err = bad
    with pytest.raises(err) as info:
        f(value)
    assert name.split(".")[0] in str(info.value)


def test_eigenfactors_accept_integer_arrays():
    Mi = np.array([[2, 1], [1, 3]])
    F, Fi = ef.eigenfactors(Mi.astype(float)), ef.eigenfactors(Mi)
    np.testing.assert_array_equal(Fi.C, F.C)
    np.testing.assert_array_equal(Fi.lam, F.lam)
    np.testing.assert_array_equal(ef.check_spd(Mi), Mi.astype(float))
    np.testing.assert_array_equal(ef.eqv_velocity(F, np.array([1, 2])), ef.eqv_velocity(F, np.array([1.0, 2.0])))
    np.testing.assert_array_equal(ef.velocity_from_eqv(F, [1, 2]), ef.velocity_from_eqv(F, [1.0, 2.0]))
    np.testing.assert_array_equal(ef.mu_matrix(F, Mi), ef.mu_matrix(F, Mi.astype(float)))
    np.testing.assert_array_equal(ef.lam_dot(Mi), [2.0, 3.0])
    np.testing.assert_array_equal(ef.jacobi_sweeps(Mi, F.C)[0], ef.jacobi_sweeps(Mi.astype(float), F.C)[0])
    G = ef.from_arrays(np.eye(2, dtype=int), np.array([1, 2]))
    assert G.C.dtype == float and G.S.dtype == float


def test_eigenfactors_of_overflowing_matrix_are_refused():
    """eigh of huge entries gives nan eigenvalues: refused as an overflow, not as "smallest eigenvalue nan"."""
    with pytest.raises(InputError, match="overflow"):
        ef.eigenfactors(np.array([[1e308, 1e308], [1e308, 1e308]]) * 1.7)


# ----------------------------------------------------------------------------------------- System and EQV
@pytest.fixture(scope="module")
def two_link():
    return System("two_link")


@pytest.fixture(scope="module")
def rigid():
    return System("rigid_body")


SYSTEM_QUERIES = [  # (id, call(system, q, v, tau))
    ("mass_matrix", lambda s, q, v, t: s.mass_matrix(q)),
    ("mass", lambda s, q, v, t: s.mass(q)),
    ("mass_matrix_dot", lambda s, q, v, t: s.mass_matrix_dot(q, v)),
    ("mass_dot", lambda s, q, v, t: s.mass_dot(q, v)),
    ("evaluate", lambda s, q, v, t: s.evaluate(q, v, t)),
    ("dynamics", lambda s, q, v, t: s.dynamics(q, v, t)),
    ("set_state", lambda s, q, v, t: s.set_state(q, v)),
    ("bias", lambda s, q, v, t: s.bias(q, v)),
    ("passive", lambda s, q, v, t: s.passive(q, v)),
    ("energy", lambda s, q, v, t: s.energy(q, v)),
    ("kinetic_energy", lambda s, q, v, t: s.kinetic_energy(q, v)),
    ("potential_energy", lambda s, q, v, t: s.potential_energy(q)),
    ("spring_gradient", lambda s, q, v, t: s.spring_gradient(q, v)),
    ("site_jacobian", lambda s, q, v, t: s.site_jacobian("hand", q)),
    ("site_position", lambda s, q, v, t: s.site_position("hand", q)),
    ("site_rows", lambda s, q, v, t: s.site_rows([(1, 0)], q, v)),
    ("subtree_angular_momentum", lambda s, q, v, t: s.subtree_angular_momentum(1, q, v)),
    ("mass_matrix_theta", lambda s, q, v, t: s.mass_matrix_theta(q)),
    ("to_theta", lambda s, q, v, t: s.to_theta(q)),
]
OK = np.array([0.3, -0.2])


def _state_faults() -> list[tuple[str, dict, type, str]]:
    nan, inf = np.array([np.nan, 0.1]), np.array([0.1, np.inf])
    return [
        ("q nan", {"q": nan}, InputError, "q"),
        ("q complex", {"q": OK.astype(complex)}, InputTypeError, "q"),
        ("q strings", {"q": np.array(["1", "2"])}, InputTypeError, "q"),
        ("v inf", {"v": inf}, InputError, "v"),
        ("v complex", {"v": OK + 1j}, InputTypeError, "v"),
        ("tau nan", {"tau": nan}, InputError, "tau"),
        ("tau complex", {"tau": OK + 0j}, InputTypeError, "tau"),
    ]


_Q_ONLY = {"mass_matrix", "mass", "potential_energy", "site_jacobian", "site_position", "mass_matrix_theta", "to_theta"}
_TAU = {"evaluate", "dynamics"}


def _applies(qid: str, arg: str) -> bool:
    return arg == "q" or (arg == "v" and qid not in _Q_ONLY) or (arg == "tau" and qid in _TAU)


SYS_BAD = [(c, f) for c in SYSTEM_QUERIES for f in _state_faults() if _applies(c[0], next(iter(f[1])))]


@pytest.mark.parametrize("query, fault", SYS_BAD, ids=[f"{c[0]}-{f[0]}" for c, f in SYS_BAD])
def test_system_queries_refuse_non_finite_and_complex_states(two_link, query, fault):
    """System.mass(nan) returned a nan matrix; every public query now names the bad argument."""
    _, call = query
    _, change, err, name = fault
    args = {"q": OK, "v": OK, "tau": None} | change
    with pytest.raises(err) as info:
        call(two_link, args["q"], args["v"], args["tau"])
    assert str(info.value).startswith(name) or f"{name} " in str(info.value)


def test_system_queries_accept_integer_states(two_link):
    qi = np.array([1, 0])
    np.testing.assert_array_equal(two_link.mass(qi), two_link.mass(qi.astype(float)))
    np.testing.assert_array_equal(
        two_link.evaluate(qi, qi, qi)["f"], two_link.evaluate(1.0 * qi, 1.0 * qi, 1.0 * qi)["f"]
    )


def test_ball_joint_state_faults(rigid):
    q, v = rigid.initial_state()
    bad = q.copy()
    bad[3] = np.nan
    with pytest.raises(InputError, match="q must be finite"):
        rigid.mass(bad)
    zero = q.copy()
    zero[3:7] = 0.0
    with pytest.raises(InputError, match="quaternion of norm"):
        rigid.mass_dot(zero, v)


def _eqv_args(s: System) -> tuple[np.ndarray, np.ndarray, ef.Eigenfactors]:
    F = ef.eigenfactors(s.mass(OK))
    return OK, ef.eqv_velocity(F, OK), F


EQV_CALLS = [
    ("eqv_rates", lambda s, q, e, F, t, fb: dy.eqv_rates(s, q, e, F, t, fallback=fb)),
    ("eqv_rates_reference", lambda s, q, e, F, t, fb: dy.eqv_rates_reference(s, q, e, F, t, fallback=fb)),
    ("coriolis_H", lambda s, q, e, F, t, fb: dy.coriolis_H(s, q, e, F)),
    ("generalized_force_eqv", lambda s, q, e, F, t, fb: dy.generalized_force_eqv(s, q, e, F, t)),
]


def _eqv_faults() -> list[tuple[str, dict, type, str]]:
    nanF = ef.Eigenfactors(C=np.eye(2), S=np.array([1.0, np.nan]), lam=np.array([1.0, np.nan]))
    cplxF = ef.Eigenfactors(C=np.eye(2) + 0j, S=np.ones(2), lam=np.ones(2))
    return [
        ("q nan", {"q": np.array([np.nan, 0.0])}, InputError, "q"),
        ("q complex", {"q": OK + 1j}, InputTypeError, "q"),
        ("eta inf", {"e": np.array([np.inf, 0.0])}, InputError, "eta"),
        ("eta complex", {"e": OK + 0j}, InputTypeError, "eta"),
        ("tau nan", {"t": np.array([0.0, np.nan])}, InputError, "tau"),
        ("factors nan", {"F": nanF}, InputError, "factors"),
        ("factors complex", {"F": cplxF}, InputTypeError, "factors"),
        ("factors not factors", {"F": np.eye(2)}, InputTypeError, "factors"),
        ("fallback nan", {"fb": np.full((2, 2), np.nan)}, InputError, "fallback"),
    ]


def _eqv_applies(cid: str, key: str) -> bool:
    return not (key == "t" and cid == "coriolis_H") and not (
        key == "fb" and cid in ("coriolis_H", "generalized_force_eqv")
    )


EQV_BAD = [(c, f) for c in EQV_CALLS for f in _eqv_faults() if _eqv_applies(c[0], next(iter(f[1])))]


@pytest.mark.parametrize("call, fault", EQV_BAD, ids=[f"{c[0]}-{f[0]}" for c, f in EQV_BAD])
def test_eqv_functions_refuse_bad_input_naming_the_argument(two_link, call, fault):
    """eqv_rates(nan q) returned nan rates; the public EQV functions now refuse, naming the argument."""
    q, e, F = _eqv_args(two_link)
    args = {"q": q, "e": e, "F": F, "t": None, "fb": None} | fault[1]
    with pytest.raises(fault[2]) as info:
        call[1](two_link, args["q"], args["e"], args["F"], args["t"], args["fb"])
    assert fault[3] in str(info.value)


def test_eqv_checked_and_unchecked_rates_agree(two_link):
    """The check changes nothing for good input: the public call and the stages' unchecked one agree."""
    q, e, F = _eqv_args(two_link)
    a, b = dy.eqv_rates(two_link, q, e, F), dy._eqv_rates(two_link, q, e, F)
    for x, y in zip(a[:-1], b[:-1]):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize(
    "make, args",
    [
        (lambda s: dy.EQVModel(s), (np.array([np.nan, 0.0]), OK)),
        (lambda s: dy.EQVModel(s), (OK, OK + 1j)),
        (lambda s: dy.BaselineModel(s, "lu"), (OK, np.array([np.inf, 0.0]))),
        (lambda s: dy.EulerEquations(np.eye(3), lambda w: 0 * w), (None, [np.nan, 0.0, 0.0])),
    ],
)
def test_models_refuse_bad_initial_states(two_link, make, args):
    with pytest.raises(InputError):
        make(two_link).initial(*args)
