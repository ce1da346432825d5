"""Reference attitude trajectories for tracking laws: sigma_r(t), omega_r(t), omega_r-dot(t) in closed form.

A reference frame R moves relative to the inertial frame N. Its attitude is an MRP curve sigma_r(t)
(``sigma_{R/N}``) given in closed form with its first two time derivatives; its angular velocity follows
from the inverse MRP kinematics (2.47)/(2.48), and the derivative of omega_r from differentiating (2.48)
once more. Everything is vectorised over a time axis; the generator's parameters are plain arrays, so a
sweep can vary them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controllers.mrp import cross3
from eqv import attitude as att
from eqv.errors import InputError


def _axis_triple(name: str, x: object) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape == ():
        a = np.full(3, float(a))
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be a finite number or 3 finite numbers, got {np.asarray(x).tolist()!r}")
    return a


def omega_from_mrp_rates(sigma: np.ndarray, sigma_dot: np.ndarray, sigma_ddot: np.ndarray) -> tuple[np.ndarray, ...]:
    """Angular velocity and its derivative from an MRP curve and its first two derivatives.

    Parameters
    ----------
    sigma, sigma_dot, sigma_ddot : (..., 3)
        MRPs of the frame, and their first and second time derivatives.

    Returns
    -------
    omega, omega_dot : (..., 3)
        The frame's angular velocity in its own components (2.48) and the time derivative of those
        components (the derivative of (2.48): with A = (1 - s^2) I - 2 [s~] + 2 s s^T one has
        A-dot sigma-dot = 2 |sigma-dot|^2 sigma).
    """
    s, sd, sdd = (np.asarray(a, float) for a in (sigma, sigma_dot, sigma_ddot))
    s2 = np.sum(s * s, -1)[..., None]
    s_sd = np.sum(s * sd, -1)[..., None]
    sd2 = np.sum(sd * sd, -1)[..., None]

    def A(x: np.ndarray) -> np.ndarray:  # (2.48): [(1 - s^2) I - 2 [s~] + 2 s s^T] x
        return (1.0 - s2) * x - 2.0 * cross3(s, x) + 2.0 * s * np.sum(s * x, -1)[..., None]

    A_sd = A(sd)
    omega = 4.0 / (1.0 + s2) ** 2 * A_sd  # (2.48)
    omega_dot = -16.0 * s_sd / (1.0 + s2) ** 3 * A_sd + 4.0 / (1.0 + s2) ** 2 * (2.0 * sd2 * s + A(sdd))  # d/dt (2.48)
    return omega, omega_dot


@dataclass(frozen=True)
class SlewingReference:
    """A slewing reference attitude: each MRP of ``sigma_{R/N}`` a sinusoid about an offset,

    sigma_r,i(t) = offset_i + amplitude_i sin(frequency_i t + phase_i),

    with omega_r and omega_r-dot in closed form (:func:`omega_from_mrp_rates`). A constant reference has
    zero amplitudes; a single-axis slew has one non-zero amplitude.

    Parameters
    ----------
    amplitude : float or (3,)
        Amplitudes of the MRP components (dimensionless).
    frequency : float or (3,)
        rad/s: angular frequencies.
    phase : float or (3,)
        rad: phases.
    offset : float or (3,)
        Offsets of the MRP components.
    """

    amplitude: np.ndarray = field(default_factory=lambda: np.zeros(3))
    frequency: np.ndarray = field(default_factory=lambda: np.zeros(3))
    phase: np.ndarray = field(default_factory=lambda: np.zeros(3))
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name in ("amplitude", "frequency", "phase", "offset"):
            object.__setattr__(self, name, _axis_triple(name, getattr(self, name)))

    def _times(self, t: object) -> np.ndarray:
        tt = np.asarray(t, dtype=float)
        if not np.all(np.isfinite(tt)):
            raise InputError(f"reference times must be finite, got {tt.tolist()!r}")
        return tt[..., None]

    def sigma(self, t: object) -> np.ndarray:
        """MRPs sigma_r(t) of the reference, (..., 3) for times (...)."""
        return self.offset + self.amplitude * np.sin(self.frequency * self._times(t) + self.phase)

    def sigma_rates(self, t: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """sigma_r, sigma_r-dot and sigma_r-ddot at times t, each (..., 3)."""
        arg = self.frequency * self._times(t) + self.phase
        a, w = self.amplitude, self.frequency
        return self.offset + a * np.sin(arg), a * w * np.cos(arg), -a * w**2 * np.sin(arg)

    def omega(self, t: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """sigma_r, omega_r and omega_r-dot at times t (R-frame components; omega_r-dot the derivative of
        those components), each (..., 3)."""
        s, sd, sdd = self.sigma_rates(t)
        w, wd = omega_from_mrp_rates(s, sd, sdd)
        return s, w, wd

    def quat(self, t: object) -> np.ndarray:
        """Euler parameters beta_{R/N}(t) (scalar first, beta_0 >= 0), (..., 4)."""
        q = att.quat_from_mrp(self.sigma(t))
        return np.where(q[..., :1] < 0, -q, q)

    def dcm(self, t: object) -> np.ndarray:
        """[RN](t), (..., 3, 3) (2.35)."""
        return att.dcm_from_mrp(self.sigma(t))


def relative_quat(q_BN: np.ndarray, reference: SlewingReference, t: np.ndarray) -> np.ndarray:
    """Euler parameters beta_{B/R} of [BR] = [BN][NR] at times t, (k, 4) (the sign that follows from
    beta_{B/N} and the reference's beta_0 >= 0)."""
    return att.quat_multiply(q_BN, att.quat_conjugate(att.quat_from_mrp(reference.sigma(t))))


def relative_tracking_state(
    q_BN: np.ndarray,
    omega: np.ndarray,
    reference: SlewingReference,
    t: np.ndarray,
    sign: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The body's tracking errors relative to the reference at times t (rows of k runs or samples).

    Parameters
    ----------
    q_BN : (k, 4)
        The body's Euler parameters beta_{B/N} (MuJoCo's free-joint quaternion).
    omega : (k, 3)
        Body angular velocity omega_{B/N}, body components.
    reference : SlewingReference
    t : (k,)
        Times.
    sign : (k, 1), optional
        The MRP set of each row: +1 the original set beta_i / (1 + beta_0) (2.27), -1 the shadow set
        -beta_i / (1 - beta_0) (2.35) of beta_{B/R}; default the short set (|sigma| <= 1).

    Returns
    -------
    sigma, omega_r, omega_r_dot, delta_omega : (k, 3)
        The MRP sigma_{B/R} on the chosen set, the reference rate in body components [BR] omega_r,
        its body-frame derivative [BR] omega_r-dot^R - omega x omega_r^B (the omega_r-dot of (2.70)), and
        delta omega (2.60).
    """
    s_R, w_R, wd_R = reference.omega(t)
    q_BR = att.quat_multiply(q_BN, att.quat_conjugate(att.quat_from_mrp(s_R)))  # [BR] = [BN][NR]
    if sign is None:
        sign = np.where(q_BR[..., :1] < 0, -1.0, 1.0)  # the short set, |sigma| <= 1 (2.37)
    sigma = sign * q_BR[..., 1:] / (1.0 + sign * q_BR[..., :1])  # (2.27) / (2.35)
    BR = att.dcm_from_quat(q_BR)
    w_r = np.einsum("...ij,...j->...i", BR, w_R)
    wd_r = np.einsum("...ij,...j->...i", BR, wd_R) - cross3(omega, w_r)  # body-frame derivative of [BR] omega_r
    return sigma, w_r, wd_r, omega - w_r  # (2.60)
