"""The poses the Rerun scene logs, held to MuJoCo's kinematics at recorded states of shipped models.

Truth: ``mujoco.mj_kinematics`` on a fresh ``MjData`` of the model compiled anew by
:func:`eqv.models.load` (not the run's ``System`` or its data), at each state q the run recorded.
(Not the shipped ``models/NAME.xml``: it holds numbers to 6 significant digits, so its geom offsets
and sizes differ from the builders' by up to 4.7e-6 m and its gimbal orientations by 1.8e-7.)

Tolerances:

* 1e-12 on the float64 values the scene hands to Rerun: the body poses
  (:func:`viz.scene.body_transforms`), and the geoms' and sites' world frames composed as the
  viewer composes the entity path ``/world/<label>/<body>/<part>`` (body pose, then the part's static
  offset from :func:`viz.scene.geom_parts` / :func:`viz.scene.site_parts`), and the tendon points;
* exact equality between what the ``.rrd`` holds and those values rounded to float32 (Rerun's
  ``Transform3D`` translation and quaternion components are float32).

Together: the viewer is given MuJoCo's poses at the recorded states, to float32 rounding.
``rerun.mjcf`` is not used (see :mod:`viz.scene`): its own kinematics run in float32, so it could
not be held to 1e-12.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from eqv import models
from eqv.sim import simulate
from eqv.system import System
from viz import scene
from viz.rerun_sink import RerunSink, read_rrd

TOL = 1e-12


def _three_link_state(rng: np.random.Generator, m: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    return rng.uniform(-np.pi, np.pi, m.nq), rng.normal(0.0, 1.0, m.nv)


def _spacecraft_state(rng: np.random.Generator, m: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    q = rng.uniform(-np.pi, np.pi, m.nq)
    q[:3] = rng.normal(0.0, 0.5, 3)  # the hub's free joint: position, then a unit quaternion
    q[3:7] = rng.normal(size=4)
    q[3:7] /= np.linalg.norm(q[3:7])
    v = rng.normal(0.0, 0.3, m.nv)
    v[7::2] = 14.4  # the wheels spin (rad/s), as in Table 4.1
    return q, v


CASES = {
    # model: (initial state, law, t_final, record_every) -> 6 recorded states each
    "three_link": (_three_link_state, lambda t, q, v: np.array([np.sin(3 * t), -0.5 * v[1], 0.2]), 0.5, 20),
    "spacecraft_vscmg": (_spacecraft_state, lambda t, q, v: 0.01 * np.cos(t + np.arange(14)), 0.5, 10),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def logged(request, tmp_path_factory):
    """One run of the model logged by the Rerun sink: (model name, trajectory, read-back .rrd, the run's model)."""
    name = request.param
    state, law, t_final, every = CASES[name]
    system = System(name)
    q0, v0 = state(np.random.default_rng(7), system.model)
    sink = RerunSink(tmp_path_factory.mktemp(name) / "r.rrd", study=f"poses-{name}")
    traj = simulate(system, law, q0=q0, v0=v0, t_final=t_final, record_every=every, sinks=[sink], label="run")
    data = read_rrd(sink.finish())
    assert traj.complete and len(traj.t) == 6
    return name, traj, data, system.model


def _truth(name: str, traj) -> tuple[mujoco.MjModel, list[mujoco.MjData]]:
    """MuJoCo's kinematics of the built-in model, compiled anew, at every recorded state."""
    m = models.load(name)
    states = []
    for q in traj["q"]:
        d = mujoco.MjData(m)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        states.append(d)
    return m, states


def test_states_are_distinct_and_not_the_reference_pose(logged):
    """The check below is not made at one pose or at qpos0, where a frame mix-up could hide."""
    name, traj, _, m = logged
    q = traj["q"]
    assert np.all(np.abs(np.diff(q, axis=0)).max(axis=1) > 1e-3)
    assert np.all(np.abs(q - m.qpos0).max(axis=1) > 0.1)


def test_body_poses_equal_mujoco(logged):
    """Body frames: the float64 poses the scene logs equal ``d.xpos`` / ``d.xquat`` (xyzw) to 1e-12."""
    name, traj, _, _ = logged
    m, truth = _truth(name, traj)
    assert traj.body_names == scene.body_names(m)
    translation, quaternion = scene.body_transforms(traj.xpos, traj.xquat)
    for k, d in enumerate(truth):
        np.testing.assert_allclose(translation[k], d.xpos, rtol=0, atol=TOL)
        np.testing.assert_allclose(quaternion[k], d.xquat[:, [1, 2, 3, 0]], rtol=0, atol=TOL)


def test_recording_holds_the_body_poses_in_float32(logged):
    """The ``.rrd`` has, per body and recorded time, exactly the float32 rounding of those poses."""
    _, traj, data, _ = logged
    translation, quaternion = scene.body_transforms(traj.xpos, traj.xquat)
    t_ns = np.round(traj.t * 1e9).astype(np.int64)
    for b, body in enumerate(traj.body_names):
        ent = data[f"/world/run/{scene.entity_part(body)}"]
        order = np.argsort(ent["sim_time"], kind="stable")
        assert np.array_equal(ent["sim_time"][order], t_ns)
        f32 = np.float32
        assert np.array_equal(ent["Transform3D:translation"][order][:, 0], translation[:, b].astype(f32))
        assert np.array_equal(ent["Transform3D:quaternion"][order][:, 0], quaternion[:, b].astype(f32))


def _world(translation: np.ndarray, quaternion: np.ndarray, part: scene.StaticPart) -> tuple[np.ndarray, np.ndarray]:
    """A part's world frame (position, rotation matrix) as the viewer composes it: body pose, then offset."""
    rb = Rotation.from_quat(quaternion[part.body])
    rp = rb * Rotation.from_quat(part.quaternion_xyzw)
    return translation[part.body] + rb.apply(part.translation), rp.as_matrix()


def test_geom_and_site_frames_equal_mujoco(logged):
    """Every drawn geom and site: body pose composed with its static offset is ``geom_xpos``/``geom_xmat``
    (``site_xpos``/``site_xmat``) to 1e-12; the parts are all the visible geoms and sites."""
    name, traj, _, model = logged
    m, truth = _truth(name, traj)
    geoms, sites = scene.geom_parts(model), scene.site_parts(model)
    assert len(geoms) == int(np.sum(m.geom_rgba[:, 3] > 0)) and len(sites) == int(np.sum(m.site_rgba[:, 3] > 0))
    translation, quaternion = scene.body_transforms(traj.xpos, traj.xquat)
    for k, d in enumerate(truth):
        for parts, xpos, xmat, ids in (
            (geoms, d.geom_xpos, d.geom_xmat, [g for g in range(m.ngeom) if m.geom_rgba[g, 3] > 0]),
            (sites, d.site_xpos, d.site_xmat, [s for s in range(m.nsite) if m.site_rgba[s, 3] > 0]),
        ):
            for part, i in zip(parts, ids):
                p, r = _world(translation[k], quaternion[k], part)
                np.testing.assert_allclose(p, xpos[i], rtol=0, atol=TOL, err_msg=part.path)
                np.testing.assert_allclose(r, xmat[i].reshape(3, 3), rtol=0, atol=TOL, err_msg=part.path)


def test_recording_holds_the_static_offsets_in_float32(logged):
    """Each part's static Transform3D in the ``.rrd`` is exactly its float64 offset rounded to float32."""
    _, _, data, model = logged
    for part in scene.geom_parts(model) + scene.site_parts(model):
        ent = data[f"/world/run/{part.path}"]
        assert np.array_equal(ent["static:Transform3D:translation"][0, 0], part.translation.astype(np.float32))
        assert np.array_equal(ent["static:Transform3D:quaternion"][0, 0], part.quaternion_xyzw.astype(np.float32))


def test_tendon_points_equal_mujoco_site_positions(logged):
    """The hand spring's drawn end points are MuJoCo's ``site_xpos`` of its sites to 1e-12 (three-link)."""
    name, traj, _, model = logged
    if model.ntendon == 0:
        assert name == "spacecraft_vscmg" and scene.TendonPaths(model).tendons == []
        return
    m, truth = _truth(name, traj)
    points = scene.TendonPaths(model).points(np.asarray(traj.xpos), np.asarray(traj.xquat))["hand_spring"]
    sites = [m.site("hand").id, m.site("anchor").id]
    for k, d in enumerate(truth):
        np.testing.assert_allclose(points[k], d.site_xpos[sites], rtol=0, atol=TOL)


def test_body_transforms_rejects_misshapen_poses():
    with pytest.raises(ValueError, match="poses"):
        scene.body_transforms(np.zeros((2, 3)), np.zeros((2, 4)))
    with pytest.raises(ValueError, match="poses"):
        scene.body_transforms(np.zeros((2, 5, 3)), np.zeros((2, 4, 4)))
