"""asp-spinning-body: the asymmetric stereographic parameters eta (2.137)-(2.141) of section 2.4 along
torque-free spinning motions on MuJoCo.

The text: eta = (beta_0, beta_2, beta_3) / (beta_1 + 1) is singular where e_1 sin(Phi/2) = -1 (2.138), "only
possible if the corresponding principal rotation axis e is along the first body axis", so eta "is able to
describe the orientation of a rotating body without having to resort to switching"; about b1 the singular
angles are Phi_s1 = -180 deg and Phi_s2 = +540 deg, "a positive principal rotation of 180 degrees would yield
an identical physical orientation, yet no singularity is encountered".

Three torque-free runs of the Table 2.1 body from the identity (the rates chosen by us; the section has no
example run): ``spin``, a spin mainly about b3 with a wobble, through more than 360 deg; ``b1_plus`` and
``b1_minus``, pure spins about +b1 and -b1 through 720 deg. eta is taken from MuJoCo's quaternion, which MuJoCo
integrates continuously (q -> -q after 360 deg), so eta follows the motion as the text's projection of
beta(t). Each run is also integrated independently (Euler's equations (2.59) with the eta kinematics (2.140)
written through the quaternion, switching to the shadow set (2.139) at |eta| = ``switch_norm``, 2, our choice;
``eqv.reference``). "Without switching" is measured as |eta| staying below that norm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.spatial.transform import Rotation

from eqv import attitude as att
from eqv.lab.studies.registry import (
    Check,
    Context,
    Row,
    Study,
    StudyResult,
    claim,
    param,
    register,
    require,
    runs_of,
    simulate_runs,
)
from eqv.metrics import shadow_switch_count
from eqv.reference import rigid_body_eta
from eqv.system import System
from viz.figures import FigureSpec, Panel

#: The runs: label -> how its initial body rates follow from the parameters.
RUNS = ("spin", "b1_plus", "b1_minus")
#: Identities of the coordinate maps along the motion (rounding of a few operations on O(1) numbers).
IDENTITY_TOL = 1e-10


@dataclass(frozen=True)
class Params:
    """asp-spinning-body's parameters (the runs are ours: section 2.4 has no example)."""

    inertia: list = param([140.0, 100.0, 80.0], "kg m^2: principal moments of the body (Table 2.1's)")
    sigma0: list = param([0.0, 0.0, 0.0], "initial MRP attitude sigma(0) (2.31) of every run")
    omega_spin: list = param([0.05, 0.1, 1.2], "rad/s: initial body rates of the torque-free spin off b1")
    omega_b1: float = param(1.0, "rad/s: spin rate of the torque-free runs about +b1 and -b1")
    dt: float = param(0.01, "s: fixed RK4 step")
    t_final: float = param(13.0, "s: simulated time (past the +540 deg singularity of the +b1 run)")
    record_every: int = param(1, "steps between recorded states")
    switch_norm: float = param(
        2.0, "|eta| at which the independent integration switches to the shadow set (2.139); 'no switching' below it"
    )
    independent_tolerance: float = param(1e-6, "rad/s, 1: agreement asked of MuJoCo against the eta integration")


def _omega0(params: dict[str, Any], label: str) -> list[float]:
    if label == "spin":
        return [float(x) for x in params["omega_spin"]]
    w = float(params["omega_b1"])
    return [w if label == "b1_plus" else -w, 0.0, 0.0]


def _signals(t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray, data: Any) -> dict[str, Any]:
    quat = q[:, 3:7]
    eta = att.asp_from_quat(quat, 1, -1.0)  # (2.137)
    return {
        "quat": quat,
        "omega": v[:, 3:6],
        "eta": eta,
        "eta_norm": np.linalg.norm(eta, axis=1),
        "sigma": att.mrp_from_quat(quat),
        "g": att.penalty_g(att.dcm_from_quat(quat), "dcm"),  # (2.91)
        "G": att.penalty_G(att.mrp_from_quat(quat)),  # (2.94), short-set MRPs
    }


def _simulate(params: dict[str, Any], ctx: Context) -> dict[str, dict[str, np.ndarray]]:
    """The three torque-free MuJoCo runs in one batch: recorded arrays per run."""
    systems = [
        System(
            "rigid_body",
            inertia=params["inertia"],
            sigma0=params["sigma0"],
            omega0=_omega0(params, k),
            timestep=params["dt"],
        )
        for k in RUNS
    ]
    states = [s.initial_state() for s in systems]
    results = simulate_runs(
        systems[0],
        None,
        np.array([q for q, _ in states]),
        np.array([v for _, v in states]),
        params,
        ctx,
        signals=_signals,
        keys=("quat", "omega", "eta", "eta_norm", "sigma", "g", "G"),
    )
    out: dict[str, dict[str, np.ndarray]] = {}
    for k, res in zip(RUNS, results):
        if isinstance(res, Exception):
            raise res
        out[k] = res[0]
    return out


def _identities(a: dict[str, np.ndarray]) -> dict[str, float]:
    """The coordinate maps along one run against scipy's Rotation and the quaternion: largest errors."""
    q, eta, w = a["quat"], a["eta"], a["omega"]
    C_scipy = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix().transpose(0, 2, 1)  # [BN] = [NB]^T
    scale = 1.0 + np.sum(eta * eta, axis=1)
    rate = att.eta_rate(eta, w)  # (2.140)
    chain = att.asp_rate(eta, w, 1, -1.0)  # (2.137) differentiated through (2.11)
    shadow = att.asp_shadow(eta, 1, -1.0)  # (2.139)
    return {
        "dcm_2_141_vs_scipy": float(np.abs(att.dcm_from_eta(eta) - C_scipy).max()),
        "rate_2_140_vs_chain_rule": float(
            np.max(np.linalg.norm(rate - chain, axis=1) / (scale * np.maximum(np.linalg.norm(w, axis=1), 1e-300)))
        ),
        "shadow_2_139_vs_negative_quaternion": float(np.abs(att.quat_from_asp(shadow, 1, -1.0) + q).max()),
        "shadow_dcm_2_141": float(np.abs(att.dcm_from_eta(shadow) - C_scipy).max()),
    }


def _independent(params: dict[str, Any], a: dict[str, np.ndarray]) -> dict[str, Any]:
    """MuJoCo's eta and omega against the independent integration (2.59) + (2.140) + (2.139)."""
    I = np.diag(np.asarray(params["inertia"], float))
    ind = rigid_body_eta(I, a["eta"][0], a["omega"][0], a["t"], switch_norm=float(params["switch_norm"]))
    eta_mj = att.asp_from_quat(ind["sign"][:, None] * a["quat"], 1, -1.0)  # the set the integration is on
    return {
        "eta": float(np.abs(eta_mj - ind["eta"]).max()),
        "omega": float(np.abs(a["omega"] - ind["omega"]).max()),
        "switches": int(len(ind["switch_times"])),
    }


def _spin_metrics(a: dict[str, np.ndarray]) -> dict[str, Any]:
    """Where the spinning body's rotation axis is relative to b1 (scipy's rotation vector of MuJoCo's
    attitude), how far it turns, and |eta| along it."""
    rv = Rotation.from_quat(a["quat"][:, [1, 2, 3, 0]]).as_rotvec()
    ang = np.linalg.norm(rv, axis=1)
    turning = ang > 1e-6
    e1 = np.abs(rv[turning, 0] / ang[turning])
    lhs = float(np.max(e1 * np.sin(ang[turning] / 2)))  # |e_1 sin(Phi/2)|, the left side of (2.138)
    turned = cumulative_trapezoid(np.linalg.norm(a["omega"], axis=1), a["t"], initial=0.0)
    return {
        "max_abs_e1_sin_half_phi": lhs,
        "max_abs_e1": float(e1.max()),
        "eta_norm_bound_2_138": float(np.sqrt((1.0 + lhs) / (1.0 - lhs))),
        "max_eta_norm": float(a["eta_norm"].max()),
        "min_eta_norm": float(a["eta_norm"].min()),
        "turned_deg": float(np.degrees(turned[-1])),
        "mrp_shadow_switches": shadow_switch_count(a["sigma"]),
    }


def _b1_metrics(a: dict[str, np.ndarray]) -> dict[str, Any]:
    """A spin about b1: the rotation angle (the integral of the recorded omega_1) where |eta| peaks, and the
    largest |eta| on the first turn."""
    phi = np.degrees(cumulative_trapezoid(a["omega"][:, 0], a["t"], initial=0.0))
    k = int(np.argmax(a["eta_norm"]))
    first = np.abs(phi) <= 360.0
    return {
        "phi_at_peak_deg": float(phi[k]),
        "peak_eta_norm": float(a["eta_norm"][k]),
        "sample_spacing_deg": float(np.max(np.abs(np.diff(phi)))),
        "max_eta_norm_first_turn": float(a["eta_norm"][first].max()),
        "eta_norm_at_180_deg": float(a["eta_norm"][int(np.argmin(np.abs(phi - 180.0)))]),
        "phi_final_deg": float(phi[-1]),
        "max_off_axis_rate": float(np.abs(a["omega"][:, 1:]).max()),
    }


def _penalties(a: dict[str, np.ndarray]) -> dict[str, float]:
    """Fig 2.7 along the +b1 spin: g (2.91) of MuJoCo's DCM and G (2.94) of the short-set MRPs against (2.93)
    sin^2(Phi/2) and (2.95) tan^2(Phi/4) at the rotation angle Phi = integral of the recorded omega_1 (wrapped
    to [-180, 180] deg for G, the short set)."""
    phi = cumulative_trapezoid(a["omega"][:, 0], a["t"], initial=0.0)
    wrapped = np.angle(np.exp(1j * phi))
    return {
        "g_2_91_vs_2_93": float(np.abs(a["g"] - np.sin(phi / 2) ** 2).max()),
        "G_2_94_vs_2_95": float(np.abs(a["G"] - np.tan(wrapped / 4) ** 2).max()),
        "max_g": float(a["g"].max()),
        "max_G": float(a["G"].max()),
    }


def _verifications(m: dict[str, Any], tol: float) -> list[Check]:
    ids, ind, pen = m["identities"], m["independent"], m["penalties_b1_plus"]
    worst = {k: max(r[k] for r in ids.values()) for k in next(iter(ids.values()))}
    return [
        Check(
            f"Fig 2.7: g (2.91) of MuJoCo's DCM is sin^2(Phi/2) (2.93) and G (2.94) of the short-set MRPs is "
            f"tan^2(Phi/4) (2.95) along the +b1 spin, Phi the integral of omega_1, to {IDENTITY_TOL:g}",
            pen["g_2_91_vs_2_93"] <= IDENTITY_TOL and pen["G_2_94_vs_2_95"] <= IDENTITY_TOL,
            f"g {pen['g_2_91_vs_2_93']:.1e}, G {pen['G_2_94_vs_2_95']:.1e}; both reach {pen['max_g']:.6f} / "
            f"{pen['max_G']:.6f} near 180 deg (sampled) and fall again: bounded by 1 (2.3.5)",
        ),
        Check(
            f"DCM (2.141) of MuJoCo's eta equals scipy's Rotation of MuJoCo's quaternion to {IDENTITY_TOL:g}",
            worst["dcm_2_141_vs_scipy"] <= IDENTITY_TOL,
            f"largest entry difference {worst['dcm_2_141_vs_scipy']:.1e} (all runs, every sample)",
        ),
        Check(
            f"eta kinematics (2.140) equal (2.137) differentiated through (2.11) to {IDENTITY_TOL:g}",
            worst["rate_2_140_vs_chain_rule"] <= IDENTITY_TOL,
            f"largest |difference| / ((1 + |eta|^2) |omega|) {worst['rate_2_140_vs_chain_rule']:.1e}",
        ),
        Check(
            f"shadow set (2.139) is the projection of -beta and has the same DCM to {IDENTITY_TOL:g}",
            worst["shadow_2_139_vs_negative_quaternion"] <= IDENTITY_TOL and worst["shadow_dcm_2_141"] <= IDENTITY_TOL,
            f"Euler parameters of eta^S (2.7) vs -q {worst['shadow_2_139_vs_negative_quaternion']:.1e}; "
            f"DCM {worst['shadow_dcm_2_141']:.1e}",
        ),
        Check(
            f"MuJoCo agrees with the independent integration (2.59) + (2.140) + (2.139) to {tol:g} in every run",
            all(r["eta"] <= tol and r["omega"] <= tol for r in ind.values()),
            "; ".join(
                f"{k}: eta {r['eta']:.1e}, omega {r['omega']:.1e}, {r['switches']} shadow switch(es)"
                for k, r in ind.items()
            ),
        ),
    ]


def _claims(m: dict[str, Any], switch_norm: float) -> list[Check]:
    s, p, n = m["spin"], m["b1_plus"], m["b1_minus"]
    return [
        claim(
            "eta describes a body spinning about an axis other than b1 without switching (never singular, (2.138))",
            s["max_abs_e1_sin_half_phi"] < 1.0
            and s["max_eta_norm"] <= s["eta_norm_bound_2_138"] * (1 + 1e-9)
            and s["max_eta_norm"] < switch_norm
            and s["turned_deg"] > 360.0,
            f"the body turns {s['turned_deg']:.0f} deg (integral of |omega|); along it |e_1 sin(Phi/2)| <= "
            f"{s['max_abs_e1_sin_half_phi']:.4f} (scipy's rotation vector of MuJoCo's attitude; |e_1| alone reaches "
            f"{s['max_abs_e1']:.3f}), so (2.138) is never met and |eta| <= "
            f"sqrt((1 + s) / (1 - s)) = {s['eta_norm_bound_2_138']:.4f}; measured |eta| in [{s['min_eta_norm']:.4f}, "
            f"{s['max_eta_norm']:.4f}], below the switching norm {switch_norm:g}, while the short-set MRPs switch {s['mrp_shadow_switches']} times",
            ref="2.4, (2.137), (2.138)",
        ),
        claim(
            "about +b1, eta is singular at Phi_s2 = +540 deg and not at +180 deg (the same orientation)",
            abs(p["phi_at_peak_deg"] - 540.0) <= p["sample_spacing_deg"] and p["max_eta_norm_first_turn"] <= 1.0 + 1e-9,
            f"|eta| peaks ({p['peak_eta_norm']:.3g}) at a rotation of {p['phi_at_peak_deg']:.2f} deg (integral of "
            f"the recorded omega_1, samples {p['sample_spacing_deg']:.2f} deg apart) over 0..{p['phi_final_deg']:.0f} "
            f"deg; largest |eta| on the first turn (through +180 deg) {p['max_eta_norm_first_turn']:.3f}, "
            f"|eta| at the sample nearest +180 deg {p['eta_norm_at_180_deg']:.1e}",
            ref="2.4, after (2.138), (2.12)-(2.13)",
        ),
        claim(
            "about -b1, eta is singular at Phi_s1 = -180 deg",
            abs(n["phi_at_peak_deg"] + 180.0) <= n["sample_spacing_deg"],
            f"|eta| peaks ({n['peak_eta_norm']:.3g}) at a rotation of {n['phi_at_peak_deg']:.2f} deg over "
            f"0..{n['phi_final_deg']:.0f} deg (samples {n['sample_spacing_deg']:.2f} deg apart)",
            ref="2.4, after (2.138)",
        ),
    ]


def run(params: dict[str, Any], ctx: Context) -> StudyResult:
    """asp-spinning-body: the three runs, their metrics, checks and rows."""
    runs = _simulate(params, ctx)
    m: dict[str, Any] = {
        "spin": _spin_metrics(runs["spin"]),
        "b1_plus": _b1_metrics(runs["b1_plus"]),
        "b1_minus": _b1_metrics(runs["b1_minus"]),
        "identities": {k: _identities(a) for k, a in runs.items()},
        "penalties_b1_plus": _penalties(runs["b1_plus"]),
        "independent": {k: _independent(params, a) for k, a in runs.items()},
    }
    checks = _verifications(m, float(params["independent_tolerance"])) + _claims(m, float(params["switch_norm"]))
    out = runs_of(runs, ("eta", "eta_norm", "sigma", "omega", "g", "G"))
    s, p, n = m["spin"], m["b1_plus"], m["b1_minus"]
    rows = [
        Row("spin: max |eta|", s["max_eta_norm"], f"<= {s['eta_norm_bound_2_138']:.3f} (2.138)"),
        Row("spin: MRP shadow switches", s["mrp_shadow_switches"], None, "eta needs none"),
        Row("spin: max |e_1 sin(Phi/2)| (2.138 needs 1)", s["max_abs_e1_sin_half_phi"], "< 1"),
        Row("+b1: rotation at the peak of |eta| (deg)", p["phi_at_peak_deg"], 540.0),
        Row("+b1: max |eta| through +180 deg", p["max_eta_norm_first_turn"], "<= 1"),
        Row("-b1: rotation at the peak of |eta| (deg)", n["phi_at_peak_deg"], -180.0),
    ]
    ref = {"Phi_s1_deg": -180.0, "Phi_s2_deg": 540.0, "singular_only_about": "b1"}
    return StudyResult(m, ref, checks, out, rows)


def _requires(params: dict[str, Any]) -> None:
    w = float(params["omega_b1"])
    require(w > 0, f"omega_b1 = {params['omega_b1']} must be > 0 (the +b1 and -b1 runs spin at +-omega_b1)")
    need = 3.0 * np.pi / w * 1.05
    require(
        float(params["t_final"]) >= need,
        f"t_final = {params['t_final']} must reach past the +540 deg singularity of the +b1 run "
        f"(3 pi / omega_b1 + 5 % = {need:.3g} s)",
    )
    require(
        float(params["switch_norm"]) > 1.0, f"switch_norm = {params['switch_norm']} must exceed 1 (|eta^S| = 1 / |eta|)"
    )
    spin = np.asarray(params["omega_spin"], float)
    require(
        spin.shape == (3,) and abs(spin[0]) < np.linalg.norm(spin),
        f"omega_spin = {params['omega_spin']} must be 3 rates with a component off b1 (the spin off b1)",
    )


FIGURES: tuple[FigureSpec, ...] = (
    FigureSpec(
        "asp-spinning",
        "Asymmetric stereographic parameters eta (2.137) of torque-free spins (no figure in the dissertation)",
        (
            Panel(
                "|eta| of each run (singular only about b1: +540 deg, -180 deg)",
                (("*", "eta_norm"),),
                "log10 |eta|",
                "log10",
            ),
            Panel("eta of the spin off b1 (no switch)", (("spin", "eta"),), "eta"),
            Panel("short-set MRPs of the same spin (switching at |sigma| = 1)", (("spin", "sigma"),), "sigma"),
            Panel("body angular velocity omega", (("*", "omega"),), "omega (rad/s)"),
        ),
    ),
)

FIGURES += (
    FigureSpec(
        "2.7",
        "Attitude penalty functions vs. the principal rotation angle, along the +b1 spin (Phi = omega_b1 t)",
        (
            Panel("g = (3 - tr C) / 4 (2.91) = sin^2(Phi/2) (2.93)", (("b1_plus", "g"),), "g"),
            Panel("G = sigma^T sigma (2.94) = tan^2(Phi/4) (2.95), short-set MRPs", (("b1_plus", "G"),), "G"),
        ),
    ),
)

register(
    Study(
        name="asp-spinning-body",
        cost=1.5,  # s on the 2-core development machine (scheduling only)
        quick={"t_final": 10.0, "omega_b1": 1.0},
        ref="2.4, (2.137)-(2.141)",
        summary="asymmetric SPs eta (2.137): singular only about b1 (+540 / -180 deg), no switching for a spin off b1",
        params=Params(),
        run=run,
        figures=FIGURES,
        requires=_requires,
    )
)
