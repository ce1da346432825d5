"""`eqv check` on built-in and unseen models (ball chain, free-floating branched tree), CLI behaviour."""

import argparse
import json

import mujoco
import numpy as np
import pytest

from eqv import models
from eqv.lab import check

TREE = """<mujoco><option gravity="0 0 -9.81"/><worldbody>
 <geom type="plane" size="5 5 .1"/>
 <body name="hub" pos="0 0 1"><freejoint/><geom type="box" size=".2 .1 .1" mass="3"/>
  <body name="a" pos="0.3 0 0"><joint type="hinge" axis="0 0 1" range="-1 1" limited="true"/>
   <geom type="capsule" fromto="0 0 0 .4 0 0" size=".03"/>
   <body name="a2" pos="0.4 0 0"><joint type="ball"/><geom type="sphere" size=".05" pos=".1 .1 0"/></body></body>
  <body name="b" pos="-0.3 0 0"><joint name="s" type="slide" axis="0 1 0"/><geom type="sphere" size=".06"/></body>
 </body></worldbody>
 <tendon><fixed name="t" stiffness="2"><joint joint="s" coef="1"/></fixed></tendon>
 <actuator><motor joint="s" gear="2"/></actuator></mujoco>"""


def _args(model, **kw):
    p = argparse.ArgumentParser()
    check.configure_parser(p)
    argv = (
        [model]
        + sum(([f"--{k.replace('_', '-')}", str(v)] for k, v in kw.items() if v is not True), [])
        + [f"--{k}" for k, v in kw.items() if v is True]
    )
    return p.parse_args(argv)


def _within(worst):
    return {k: worst[k] <= check.TOLERANCES[k] for k in worst}


@pytest.mark.parametrize("name", ["two_link", "three_link", "forked_chain", "rigid_body"])
def test_builtin_models_pass(name):
    worst = check.run_checks(models.load(name), states=4, seed=1, traj_time=0.2, traj_dt=1e-3)
    assert all(_within(worst).values()), worst


def test_unseen_models_pass(tmp_path):
    chain = models.planar_chain([0.3] * 20, joint="ball").compile()
    chain.body_inertia[1:] = [0.01, 0.02, 0.015]  # real link inertia (the 1e-12 floor makes M cond ~1e12)
    worst = check.run_checks(chain, states=3, seed=2, traj_time=0.05, traj_dt=1e-3)
    assert all(_within(worst).values()), worst
    # free-floating branched tree with contact, a joint limit, a tendon spring and an actuator, via the CLI path
    path = tmp_path / "tree.xml"
    path.write_text(TREE)
    assert check.run(_args(str(path), states=4, traj_time=0.2)) == 0


def test_json_output_and_exit_codes(capsys, tmp_path):
    path = tmp_path / "tree.xml"
    path.write_text(TREE)
    assert check.run(_args(str(path), states=2, traj_time=0.05, json=True)) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] and set(out["figures"]) == set(check.TOLERANCES) and out["nv"] == 11
    traj = out["trajectory"]  # item 6: smallest gap, branches / re-factorisations, observed order
    for key in ("min_gap", "branch_steps", "refactorisations", "velocity_steps", "order", "dt", "time"):
        assert key in traj, key
    # an impossible tolerance must fail with exit code 1
    assert check.run(_args(str(path), states=2, traj_time=0.05, tol_energy=0.0, json=True)) == 1
    assert json.loads(capsys.readouterr().out)["passed"]["energy"] is False


def test_bad_input(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        check.run(_args(str(tmp_path / "none.xml")))
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body><joint type='nonsense'/></body></worldbody></mujoco>")
    with pytest.raises(ValueError, match="cannot load"):
        check.run(_args(str(bad)))
    empty = tmp_path / "empty.xml"
    empty.write_text("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    with pytest.raises(ValueError, match="degrees of freedom"):
        check.run_checks(mujoco.MjModel.from_xml_path(str(empty)))
    with pytest.raises(ValueError, match="states"):
        check.run_checks(models.load("two_link"), states=0)


def test_a_model_without_dofs_is_reported_not_failed(capsys, tmp_path):
    empty = tmp_path / "empty.xml"
    empty.write_text("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    assert check.run(_args(str(empty))) == 0
    assert "no degrees of freedom (nv = 0); nothing to check" in capsys.readouterr().out
    assert check.run(_args(str(empty), json=True)) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] and out["nv"] == 0 and "nothing to check" in out["skipped"]


def test_non_working_floor_passes_constant_mass_matrices():
    # a pendulum about a fixed axis: M is constant, the three terms of H (3.71) are round-off, and their
    # ratio (1/3 before the floor) must not fail the check; a ball chain keeps the relative judgement
    pend = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><joint type='hinge' axis='0 1 0'/>"
        "<geom type='capsule' fromto='0 0 0 0 0 -.5' size='.05'/></body></worldbody></mujoco>"
    )
    worst = check.run_checks(pend, states=5, seed=3, traj_time=0.05)
    assert worst["non_working"] <= check.TOLERANCES["non_working"], worst


def test_help_shows_tolerance_defaults():
    p = argparse.ArgumentParser()
    check.configure_parser(p)
    h = p.format_help()
    assert "--tol-acceleration" in h and "1e-08" in h and "--states" in h


def test_a_diverging_mujoco_reference_keeps_the_other_figures(capsys, monkeypatch):
    """When MuJoCo's own reference run diverges, the check reports the state figures it computed and fails
    the trajectory figure naming why (it used to abort and lose them)."""
    from eqv.errors import SimulationError
    from eqv.system import System

    real = check.simulate

    def diverging(plant, *a, **k):
        if isinstance(plant, System):
            raise SimulationError("MuJoCo reported a non-finite or huge acceleration at t = 0.01")
        return real(plant, *a, **k)

    monkeypatch.setattr(check, "simulate", diverging)
    report = check.check_model(System("two_link").model, states=3, traj_time=0.05)
    figures, traj = report["figures"], report["trajectory"]
    assert figures["trajectory"] == float("inf") and "reference run failed" in traj["error"]
    assert all(np.isfinite(v) and v < check.TOLERANCES[k] for k, v in figures.items() if k != "trajectory")
    assert check.main(["two_link", "--states", "3", "--traj-time", "0.05"]) == 1
    out = capsys.readouterr().out
    assert "trajectory" in out and "FAIL" in out and "reference run failed" in out
