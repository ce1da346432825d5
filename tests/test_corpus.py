"""`eqv check` on a corpus: every model of dm_control's ``suite/`` and of gymnasium's MuJoCo
environments, and generated families.

The collections are read from the packages' wheels (``EQV_DM_CONTROL``, ``EQV_GYMNASIUM``, set by
.ci/run after ``pip download --no-deps``) or installed distributions; without either a collection's
tests fail in CI and are skipped with their reason elsewhere (pytest ``-rs`` prints it). Tolerances are the CLI's; the test uses fewer states
and shorter trajectories than the CLI defaults (CI time): 3 states and 0.05 s (stiff models: the
check's own 1000-step cap, e.g. 1.4 ms on stacker.xml; 3 ms for nv > 60), against 20 states and 1 s.
"""

from __future__ import annotations

import argparse
import os

import mujoco
import pytest

from eqv import corpus
from eqv.lab import check

STATES, TRAJ_TIME = 3, 0.05


def _passes(model: mujoco.MjModel, traj_time: float = TRAJ_TIME, states: int = STATES) -> None:
    report = check.check_model(model, states=states, seed=0, traj_time=traj_time)
    worst = report["figures"]
    bad = {k: v for k, v in worst.items() if not v <= check.TOLERANCES[k]}
    assert not bad, f"{bad} (trajectory: {report['trajectory']})"


def _collection(name: str, tmp_path_factory) -> list:
    try:
        return corpus.collection_models(name, tmp_path_factory.mktemp(name))
    except ValueError as exc:
        if os.environ.get("CI") or os.environ.get(corpus.COLLECTIONS[name].env):  # asked for (as .ci/run does)
            pytest.fail(f"the corpus test could not read {name}'s models: {exc}")
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    return _collection("dm_control", tmp_path_factory)


@pytest.fixture(scope="module")
def gymnasium(tmp_path_factory):
    return _collection("gymnasium", tmp_path_factory)


SUITE = [
    "acrobot",
    "ball_in_cup",
    "cartpole",
    "cheetah",
    "dog",
    "finger",
    "fish",
    "hopper",
    "humanoid",
    "humanoid_CMU",
    "lqr",
    "manipulator",
    "pendulum",
    "point_mass",
    "quadruped",
    "reacher",
    "stacker",
    "swimmer",
    "walker",
]


def test_the_suite_is_complete(suite):
    # a model added to (or dropped from) dm_control's suite must show up here, not pass unseen
    assert sorted(p.stem for p in suite) == sorted(SUITE)


@pytest.mark.parametrize("name", SUITE)
def test_dm_control_suite_model_passes(suite, name):
    path = next(p for p in suite if p.stem == name)
    model = mujoco.MjModel.from_xml_path(str(path))
    if model.nv == 0:  # lqr.xml is a template: its bodies are added by dm_control at run time
        p = argparse.ArgumentParser()
        check.configure_parser(p)
        assert check.run(p.parse_args([str(path)])) == 0  # the CLI reports it and exits 0
        return
    _passes(model, traj_time=0.003 if model.nv > 60 else TRAJ_TIME)  # dog, humanoid_CMU: ~100 steps


GYMNASIUM = [
    "ant",
    "half_cheetah",
    "hopper",
    "humanoid",
    "humanoidstandup",
    "inverted_double_pendulum",
    "inverted_pendulum",
    "point",
    "pusher",
    "pusher_v5",
    "reacher",
    "swimmer",
    "walker2d",
    "walker2d_v5",
]


def test_the_gymnasium_models_are_complete(gymnasium):
    assert sorted(p.stem for p in gymnasium) == sorted(GYMNASIUM)


@pytest.mark.parametrize("name", GYMNASIUM)
def test_gymnasium_model_passes(gymnasium, name):
    path = next(p for p in gymnasium if p.stem == name)
    _passes(mujoco.MjModel.from_xml_path(str(path)))


@pytest.mark.parametrize("n", range(2, 21))
def test_capsule_ball_chains_pass(n):
    # axisymmetric links: eigenvalues of M nearly repeated everywhere (gaps ~1e-7 max(lam) at n = 12)
    _passes(mujoco.MjModel.from_xml_string(corpus.capsule_ball_chain(n)), states=2)


@pytest.mark.parametrize("name", [k for k in corpus.generated() if not k.startswith("capsule")])
def test_generated_trees_and_tendon_models_pass(name):
    _passes(mujoco.MjModel.from_xml_string(corpus.generated()[name]))


def test_twelve_link_chain_past_its_old_blow_up():
    # the case: 9e-7 after 0.01 s and non-finite after 0.3 s before (`eqv check` passes 1 s now)
    report = check.check_model(mujoco.MjModel.from_xml_string(corpus.capsule_ball_chain(12)), states=1, traj_time=0.4)
    assert report["figures"]["trajectory"] <= check.TOLERANCES["trajectory"], report["trajectory"]
    assert report["trajectory"]["min_gap"] < 1e-6  # it does meet nearly repeated eigenvalues
