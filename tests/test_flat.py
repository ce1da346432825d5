"""The flat names of a study's runs (eqv.lab.flat): the one rule that names the arrays of
trajectory.npz and the columns of a sweep's Parquet trajectories, and Trajectory.of."""

from __future__ import annotations

import numpy as np
import pytest

from eqv.errors import InputError
from eqv.lab.flat import flat_arrays, flat_columns
from eqv.lab.studies import StudyResult
from eqv.sim import Trajectory

T = np.linspace(0.0, 1.0, 5)


def test_runs_without_a_main_run_are_all_prefixed_and_share_t():
    runs = {"eqv": Trajectory.of("eqv", T, T=T**2, eta=np.ones((5, 3))), "xdot": Trajectory.of("xdot", T, T=-T)}
    flat = flat_arrays(runs)
    assert list(flat) == ["t", "eqv_T", "eqv_eta", "xdot_T"]
    np.testing.assert_array_equal(flat["xdot_T"], -T)
    assert flat["t"] is runs["eqv"].t


def test_the_main_run_keeps_its_names_and_a_run_on_its_own_grid_writes_its_time():
    t2 = np.linspace(0.0, 1.0, 3)
    runs = {
        "vscmg": Trajectory.of("vscmg", T, sigma=np.zeros((5, 3))),
        "cmg": Trajectory.of("cmg", T.copy(), sigma=np.ones((5, 3))),  # equal grid: no cmg_t
        "ideal": Trajectory.of("ideal", t2, sigma=np.ones((3, 3))),  # a grid of its own: ideal_t
    }
    flat = flat_arrays(runs, main="vscmg")
    assert set(flat) == {"t", "sigma", "cmg_sigma", "ideal_t", "ideal_sigma"}
    np.testing.assert_array_equal(flat["ideal_t"], t2)


def test_a_name_written_twice_or_an_unknown_main_run_is_refused():
    runs = {"a": Trajectory.of("a", T, b_x=T), "a_b": Trajectory.of("a_b", T, x=T)}
    with pytest.raises(InputError, match="'a_b_x', a name another run already has"):
        flat_arrays(runs)
    with pytest.raises(InputError, match="main run 'z' is not one of the runs"):
        flat_arrays(runs, main="z")


def test_flat_columns_split_components_and_keep_row_signals_only():
    flat = flat_arrays({"r": Trajectory.of("r", T, w=np.arange(10.0).reshape(5, 2), s=T)})
    cols = flat_columns({**flat, "run_id": np.array(3)})
    assert list(cols) == ["t", "r_w[0]", "r_w[1]", "r_s"]
    np.testing.assert_array_equal(cols["r_w[1]"], np.arange(1.0, 10.0, 2))


def test_trajectory_of_checks_its_rows():
    tr = Trajectory.of("ode", T, V=T)
    assert tr.xpos.shape == (5, 0, 3) and tr.body_names == () and tr.complete and tr.steps == 4
    with pytest.raises(InputError, match="every signal needs len\\(t\\) = 5 rows"):
        Trajectory.of("ode", T, V=T[:3])
    with pytest.raises(InputError, match="t must be a 1-d array"):
        Trajectory.of("ode", np.zeros((2, 2)))


def test_a_study_result_holds_trajectories():
    res = StudyResult({}, {}, [], {"m": Trajectory.of("m", T, V=T)}, main="m")
    assert set(flat_arrays(res.runs, res.main)) == {"t", "V"}
    with pytest.raises(InputError, match="must be Trajectory objects"):
        StudyResult({}, {}, [], {"m": {"t": T}})  # type: ignore[dict-item]
