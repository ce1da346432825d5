"""The claims of the Chapter IV studies: which statements of :mod:`eqv.lab.studies.chapter4_text` each
study declares, why some are not reproduced under the default pyramid, and their measurement as claims."""

from __future__ import annotations

from eqv.lab.studies import chapter4_text as text
from eqv.lab.studies.chapter4 import NUMERICS
from eqv.lab.studies.registry import Check, claim
from eqv.vscmg.pyramid import reading

# ----------------------------------------------------------------------------- claims: the text's statements
#: The statements of chapter4_text each study declares as its claims.
VELOCITY_CLAIMS = (
    "delta-zero-at-gamma0",
    "vscmg-delta-zero-until-18s",
    "rw-mode-twice",
    "wheels-constant-away",
    "cmg-delta-zero-from-5s",
    "cmg-O-zero-vscmg-O-not",
    "cmg-rates-zero-after-6s",
    "cmg-approaches-slowly",
    "vscmg-decays-as-designed",
    "cmg-torque-short",
    "vscmg-torque-equals-Lr",
)
ACCELERATION_CLAIMS = (
    "acc-rates-differ-initially",
    "acc-approaches-vel",
    "rw-energy-large-near-singular",
    "energy-comparable-to-cmg-away",
)
NULL_CLAIMS: dict[int, tuple[str, ...]] = {
    1: ("momentum-zero-null-1", "null-1-delta-zero-11s", "null-1-reaches", "null-1-identical-to-cmg"),
    2: (
        "momentum-nonzero-null-2",
        "null-2-close-cmg-short",
        "null-2-rates-small",
        "null-2-wheels-minimal",
        "null-2-torques-cmg-level",
    ),
    3: ("null-3-close-not-as-close", "null-3-wheels-return", "null-3-torques-same-order"),
    4: (
        "null-4-close-cmg-not",
        "null-4-rates-small",
        "null-4-wheels-more",
        "null-4-wheels-effective",
        "null-4-torques-cmg-level",
    ),
    5: ("momentum-change-null-5", "null-5-stall-far", "null-5-wheels-close"),
    6: (
        "null-6-reversed-60s",
        "null-6-rw-cannot",
        "null-6-end-angles",
        "null-6-rates-feasible",
        "null-6-torques-stronger",
    ),
}

#: Why a statement is not reproduced under the default pyramid (measured: vscmg-pyramid-score, docs/pyramid.md).
NOT_REPRODUCED: dict[str, str] = {
    "cmg-rates-zero-after-6s": "the CMG's gimbal rates stay below 0.03 rad/s (1 % of their 2.9 rad/s peak) from 6 to "
    "20 s and below 0.12 rad/s to 100 s, as the text says, but the SRSL with the variable [P] (4.94)-(4.95) makes "
    "bursts of up to 0.31 rad/s at 100-200 s of the 500 s run (alpha0 = 0.01; the text gives no alpha0 and no time "
    "axis for Fig 4.5)",
    "vscmg-torque-equals-Lr": "on MuJoCo the gimbal rates are the servo's (k = 20/s), which lag the commanded ones: "
    "the realised [D0] Omega_dot + [D1] gammadot is off L_r by 4.5 % of max |L_r| (2.3 % with k = 40/s, 0.95 % with "
    "k = 100/s and dt = 0.01 s); the text's velocity-level simulation imposes the rates, where L_a = L_r is the "
    "identity of the weighted pseudo-inverse (a verification here)",
    "energy-comparable-to-cmg-away": "mu delta < 1e-7 keeps W_s = W_s0 = 2 (4.72), so the RW modes keep working away "
    "from the singularity: from 16.6 to 100 s the acceleration law uses 9.7 J (9.6 J in the wheels) against the "
    "CMG's 0.30 J (32x); over 16.6-500 s the trapped CMG's gimbal bursts at 100-200 s (40 J) make the ratio 0.23",
    "null-4-close-cmg-not": "from gamma = (0, 0, 0, 20) deg with a_RW = 0 the VSCMG's gimbals end 12.2 deg from the "
    "target at 60 s (9.8 deg at 100 s, 8.7 deg at 200 s; the CMG 50.2 deg): closer than the CMG, as the text says, "
    "but not 'very close' (< 5 deg); the cause is not identified",
}


def needs(keys: tuple[str, ...]) -> list[str]:
    return sorted({k for key in keys for k in text.statement(key).needs})


def text_claims(keys: tuple[str, ...], R: text.Runs, pyramid: str) -> list[Check]:
    """The claims of the statements ``keys`` measured on ``R``; under the default pyramid a statement of
    :data:`NOT_REPRODUCED` is declared ``not reproduced`` with its reason."""
    out = []
    for key in keys:
        st = text.statement(key)
        res = text.evaluate(st, R)
        holds, detail = (None, f"not evaluable: needs runs {st.needs}") if res is None else res
        why = NOT_REPRODUCED.get(key, "") if reading(pyramid) == reading(NUMERICS["pyramid"]) else ""
        out.append(
            claim(
                f'"{st.quote}"',
                holds,
                f"{detail} [criterion: {st.criterion}]",
                ref=st.ref,
                expected="not reproduced" if why else "reproduced",
                why=why,
                evidence="docs/pyramid.md" if why else "",
            )
        )
    return out
