"""Built-in models reproduce the dissertation's mass matrices; parameters and bad input."""

import math

import mujoco
import numpy as np
import pytest

from eqv import models
from eqv.system import System

# MuJoCo needs a positive inertia on each point mass: M_abs - M_text = e * I exactly (docs/mujoco-facts.md, sec. 2),
# so after removing e the analytic and MuJoCo matrices agree to rounding (1e-12 absolute).
E = models.INERTIA_FLOOR
RNG = np.random.default_rng(7)


def _M_abs(system: System, q: np.ndarray) -> np.ndarray:
    return system.mass_matrix_theta(q)


def test_two_link_mass_matrix_3_59():
    l1, l2, m1, m2 = 0.5, 1 / math.sqrt(2), 1.0, 1.0
    s = System("two_link")
    for _ in range(100):
        q = RNG.uniform(-np.pi, np.pi, 2)
        th = s.to_theta(q)
        c = math.cos(th[0] - th[1])
        M = np.array([[(m1 + m2) * l1**2, m2 * l1 * l2 * c], [m2 * l1 * l2 * c, m2 * l2**2]])  # (3.59)
        assert np.abs(_M_abs(s, q) - M - E * np.eye(2)).max() < 1e-12


def test_three_link_mass_matrix_3_109():
    l, m = np.array([1.0, 1.3, 0.8]), np.array([1.0, 2.0, 0.5])
    s = System("three_link", l1=l[0], l2=l[1], l3=l[2], m1=m[0], m2=m[1], m3=m[2])
    for _ in range(100):
        q = RNG.uniform(-np.pi, np.pi, 3)
        th = s.to_theta(q)
        M = np.zeros((3, 3))
        for i in range(3):
            for j in range(3):
                M[i, j] = m[max(i, j) :].sum() * l[i] * l[j] * math.cos(th[i] - th[j])  # (3.109)
        assert np.abs(_M_abs(s, q) - M - E * np.eye(3)).max() < 1e-12


def test_forked_chain_mass_matrix_3_67():
    l1, l2, l3, m1, m2, m3 = 0.5, 1 / math.sqrt(2), 1.5, 1.0, 1.0, 1.0
    s = System("forked_chain")
    for _ in range(100):
        q = np.r_[RNG.uniform(-np.pi, np.pi), RNG.uniform(-0.3, 0.3), RNG.uniform(-np.pi, np.pi, 2)]
        th = s.to_theta(q)
        L1, c, sn = l1 + th[2], math.cos(th[0] - th[1]), math.sin(th[0] - th[1])
        M = np.array(
            [
                [(m1 + m2) * L1**2, m2 * L1 * l2 * c, 0, 0],
                [m2 * L1 * l2 * c, m2 * l2**2, m2 * l2 * sn, 0],
                [0, m2 * l2 * sn, m1 + m2, 0],
                [0, 0, 0, m3 * l3**2],
            ]
        )  # (3.67)
        # the stretch is a translation (no inertia floor); theta_1 turns two bodies (the massless
        # rod, floor mass e at the shoulder, and the stretching tip), theta_2 and theta_4 one each
        floor = E * np.diag([2.0, 1.0, 0.0, 1.0])
        assert np.abs(_M_abs(s, q) - M - floor).max() < 1e-12


def test_forked_chain_springs_3_65():
    s = System("forked_chain")
    q = np.array([0.3, 0.1, 0.5, 2.0])
    th = s.to_theta(q)
    hand = s.site_position("hand", q)
    V = (
        0.5 * 1.0 * th[2] ** 2
        + 0.5 * 1.0 * (hand[0] ** 2 + (4 - hand[1]) ** 2)
        + 0.5 * 0.5 * (th[3] - th[0] - math.pi / 2) ** 2
    )
    assert abs(s.energy(q, np.zeros(4))[0] - V) < 1e-12
    assert models.pfaffian_rows(s.model) == [("hand", 1)]
    # constraint row (3.68) in theta coordinates from the site Jacobian
    jacp, _ = s.site_jacobian("hand", q)
    A_theta = s.force_to_theta(jacp[1])
    L1 = 0.5 + th[2]
    assert np.allclose(
        A_theta, [L1 * math.cos(th[0]), math.sqrt(0.5) * math.cos(th[1]), math.sin(th[0]), 0], atol=1e-12
    )


def test_rigid_body_full_inertia_and_initial_state():
    I = np.array([[12.0, 1.5, -2.0], [1.5, 9.0, 0.5], [-2.0, 0.5, 7.0]])
    s = System("rigid_body", inertia=I.tolist(), sigma0=[0.1, 0.2, -0.3], omega0=[1, 2, 3])
    q, v = s.initial_state()
    M = s.mass_matrix(q)
    assert np.abs(M[3:, 3:] - I).max() < 1e-12 * np.abs(I).max() * 100  # eigen-decomposition round trip
    from eqv.attitude import mrp_from_quat

    assert np.allclose(mrp_from_quat(q[3:7]), [0.1, 0.2, -0.3], atol=1e-15)
    assert np.allclose(v[3:], [1, 2, 3])


def test_shipped_xml_in_sync():
    """models/*.xml are the builders' output at the defaults (regenerate: python -m eqv.models --write)."""
    for name, entry in models.MODELS.items():
        path = models.models_dir() / entry.filename
        assert path.is_file(), f"{path} missing"
        assert path.read_text() == entry.builder().to_xml(), f"{path.name} is stale"
        mujoco.MjModel.from_xml_path(str(path))


def test_parameters_listed_and_unknown_rejected():
    assert "K" in models.parameters("three_link")
    with pytest.raises(ValueError, match="no parameter 'Z'"):
        models.load("two_link", Z=1)
    with pytest.raises(ValueError, match="unknown model"):
        models.load("five_link")
    with pytest.raises(ValueError, match="positive"):
        models.load("two_link", l1=-1.0)
    with pytest.raises(ValueError, match="theta0"):
        models.load("two_link", theta0=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="triangle"):
        models.load("rigid_body", inertia=[1.0, 1.0, 5.0])


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        models.load(str(tmp_path / "nope.xml"))
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body><joint type='hinge'/></body></worldbody")
    with pytest.raises(ValueError, match="cannot load MJCF"):
        models.load(str(bad))
