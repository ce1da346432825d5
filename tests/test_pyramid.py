"""The pyramid readings (eqv.vscmg.pyramid), the statements of 4.3.1-4.3.2 (eqv.lab.studies.chapter4_text)
measured on synthetic runs (each can fail), their coverage by the Chapter IV studies, and the physical
equivalence the score study relies on (short MuJoCo runs)."""

from __future__ import annotations

import numpy as np
import pytest

from eqv.errors import InputError
from eqv.lab.studies import chapter4 as ch4
from eqv.lab.studies import chapter4_claims as claims4
from eqv.lab.studies import chapter4_text as text
from eqv.lab.studies.registry import REGISTRY, Context
from eqv.vscmg import gimbal_frames, make_plant, pyramid_geometry
from eqv.vscmg.pyramid import ALIASES, PyramidReading, all_readings, physical_key, reading

CTX = Context(progress=False)


def test_readings_enumerate_every_convention_once() -> None:
    rs = all_readings()
    assert len(rs) == 64 and len({r.name for r in rs}) == 64
    assert [r.name for r in rs[: len(ALIASES)]] == list(ALIASES.values())
    for alias, name in ALIASES.items():
        assert reading(alias) == reading(name) and reading(name).name == name
    g, s = reading("reference").geometry()
    g0, s0 = pyramid_geometry()
    assert np.array_equal(g, g0) and np.array_equal(s, s0)  # REFERENCE.md's pyramid
    ga, _ = reading("axis-rh-++++").geometry()
    assert np.allclose(ga[:, 2], np.cos(np.radians(54.75)))  # theta from the pyramid axis
    gl, sl = reading("axis-lh-+-+-").geometry()
    assert np.array_equal(gl, -ga) and np.array_equal(sl[1], -s0[1]) and np.array_equal(sl[0], s0[0])


@pytest.mark.parametrize(
    "name,match",
    [("pyramid", "skew"), ("side-rh-++++", "skew"), ("axis-up-++++", "sense"), ("axis-rh-+++", "four"), (3, "reading")],
)
def test_bad_reading_names(name: object, match: str) -> None:
    with pytest.raises(InputError, match=match):
        reading(name)  # type: ignore[arg-type]
    with pytest.raises(InputError):
        PyramidReading("base", "rh", (1, 1, 0, 1))  # type: ignore[arg-type]


def test_every_reading_is_singular_at_gamma0_and_the_key_separates_configurations() -> None:
    gamma0 = np.radians([0.0, 0.0, 90.0, -90.0])
    keys = set()
    for r in all_readings():
        p = make_plant(r.model_params()).params
        gs, gt, _ = gimbal_frames(p, gamma0)
        assert abs(np.linalg.det(gt.T @ gt)) < 1e-14  # the four transverse axes in one plane
        keys.add(physical_key(p.g_g, gs))
    assert len(keys) == 32  # the sense of gamma at gamma0 is a spin-sign flip of wheels 3 and 4


def test_readings_with_one_physical_start_make_one_physical_run() -> None:
    # left-handed gamma with the reference spin axes starts where the right-handed reading with wheels 3, 4
    # reversed starts: the laws are written in the frames, so the runs agree (round-off), angles aside
    a, b = (ch4.TextRuns(n, CTX, t_final_scale=0.01) for n in ("base-lh-++++", "base-rh-++--"))
    ka, kb = (pytest.importorskip("eqv.lab.studies.pyramid_score")._key_431(t) for t in (a, b))
    assert ka == kb
    for run in ("vel", "cmg"):
        ra, rb = a.get(run), b.get(run)
        for k in ("sigma", "omega", "Omega", "L_r", "u_s"):
            assert np.max(np.abs(ra[k] - rb[k])) <= 1e-9 * max(1.0, np.max(np.abs(rb[k]))), (run, k)
        assert np.max(np.abs(ra["delta"] - rb["delta"])) <= 1e-9 * np.max(rb["delta"])
        assert np.max(np.abs(np.abs(ra["gamma_dot"]) - np.abs(rb["gamma_dot"]))) <= 1e-9


# ----------------------------------------------------------------------------- statements on synthetic runs
def _runs(**runs: dict[str, np.ndarray]) -> text.Runs:
    p = make_plant().params
    R = text.Runs(params=p, Omega0=14.4, delta_tol=1e-3, runs=runs)
    R.gamma0["vel"] = np.radians([0.0, 0.0, 90.0, -90.0])
    return R


def _t(tf: float, dt: float = 0.1) -> np.ndarray:
    return np.arange(0.0, tf + dt / 2, dt)


def test_null_1_delta_statement_reads_the_time_of_the_first_zero() -> None:
    st, t = text.statement("null-1-delta-zero-11s"), _t(60.0)
    scale = (0.13 * 14.4) ** 6
    for t_zero, holds in ((11.0, True), (8.0, True), (20.4, False)):
        delta = scale * (1e-4 + 0.01 * np.abs(t - t_zero))  # one dip to delta ~ 0 at t_zero
        out = text.evaluate(st, _runs(null1={"t": t, "delta": delta}))
        assert out is not None and out[0] is holds, (t_zero, out)
    assert text.evaluate(st, _runs()) is None  # not evaluable without the run


def test_narrative_statements_can_fail() -> None:
    t, scale = _t(60.0), (0.13 * 14.4) ** 6
    twice = np.where((t <= 0.4) | ((t >= 10.9) & (t <= 19.8)), 0.0, scale)
    once = np.where(t <= 0.4, 0.0, scale)
    st = text.statement("vscmg-delta-zero-until-18s")
    assert text.evaluate(st, _runs(vel={"t": t, "delta": twice}))[0]  # type: ignore[index]
    assert not text.evaluate(st, _runs(vel={"t": t, "delta": once}))[0]  # type: ignore[index]
    trapped = np.where((t <= 0.4) | (t >= 4.1), 0.0, scale)
    free = np.where((t <= 0.1) | ((t >= 11.4) & (t <= 23.6)), 0.0, scale)
    st = text.statement("cmg-delta-zero-from-5s")
    assert text.evaluate(st, _runs(cmg={"t": t, "delta": trapped}))[0]  # type: ignore[index]
    assert not text.evaluate(st, _runs(cmg={"t": t, "delta": free}))[0]  # type: ignore[index]


def test_null_6_end_angles_and_torque_statements_can_fail() -> None:
    t = _t(1.0)
    st = text.statement("null-6-end-angles")
    for end, holds in (
        ([-16.4, -10.5, -193.1, 185.3], True),
        ([0.0, 0.0, 0.0, 20.0], False),
        ([5, 170, -175, 90], False),
    ):
        g = np.radians(np.tile(end, (len(t), 1)))
        assert text.evaluate(st, _runs(null6={"t": t, "gamma": g}))[0] is holds, end  # type: ignore[index]
    st = text.statement("null-2-torques-cmg-level")
    u = np.full((len(t), 4), 0.01)
    assert text.evaluate(st, _runs(null2={"t": t, "u_s": u}, cmg={"t": t, "u_s": u}))[0]  # type: ignore[index]
    assert not text.evaluate(st, _runs(null2={"t": t, "u_s": 11 * u}, cmg={"t": t, "u_s": u}))[0]  # type: ignore[index]


def test_geometric_statements_tell_the_readings_apart() -> None:
    for name, holds in (("reference", True), ("mirrored", False), ("axis-lh-++++", True)):
        tr = ch4.TextRuns(name, CTX)
        R = tr.bundle([])
        assert text.evaluate(text.statement("momentum-zero-null-1"), R)[0] is holds, name  # type: ignore[index]
        assert text.evaluate(text.statement("delta-zero-at-gamma0"), R)[0]  # type: ignore[index]


def test_every_statement_is_one_studys_claim() -> None:
    claimed = list(claims4.VELOCITY_CLAIMS) + list(claims4.ACCELERATION_CLAIMS)
    for keys in claims4.NULL_CLAIMS.values():
        claimed += list(keys)
    assert sorted(claimed) == sorted(s.key for s in text.STATEMENTS)
    assert set(claims4.NOT_REPRODUCED) <= set(claimed)
    assert {"vscmg-velocity", "vscmg-acceleration", "vscmg-pyramid-score"} <= set(REGISTRY)


def test_numbered_around_the_pyramid_gamma0_is_not_singular() -> None:
    # why the readings keep gimbals (1, 2) and (3, 4) on opposite faces: numbered around the pyramid
    # (+x, +y, -x, -y), no sign or sense makes gamma0 = (0, 0, 90, -90) deg singular (4.3.1)
    import itertools

    from eqv.vscmg import VSCMGParams

    gamma0 = np.radians([0.0, 0.0, 90.0, -90.0])
    for r in (reading("base-rh-++++"), reading("axis-rh-++++")):
        g, s = r.geometry()
        order = [0, 2, 1, 3]
        for signs, sense in itertools.product(itertools.product((1, -1), repeat=4), (1, -1)):
            p = VSCMGParams(
                I_s=np.eye(3), g_g=sense * g[order], g_s0=s[order] * np.array(signs)[:, None], J_s=1.0, J_t=0.0, J_g=0.0
            )
            _, gt, _ = gimbal_frames(p, gamma0)
            assert np.linalg.det(gt.T @ gt) > 0.1
