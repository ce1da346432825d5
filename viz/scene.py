"""MuJoCo geoms as Rerun primitives.

Entity scheme (shared by :mod:`viz.rerun_sink` and the blueprints)::

    /world/<label>/<body>           Transform3D: the body frame's world pose at each recorded step
    /world/<label>/<body>/<geom>    static Transform3D (the geom's pose in the body frame) and the
                                    shape (box, ellipsoid, capsule, cylinder, mesh) at its origin
    /world/<label>/<body>/<site>    static: a site as a small sphere (e.g. the spring's anchor)
    /world/<label>/_tendons/<name>  LineStrips3D per recorded step: a spatial tendon through sites

Bodies sit side by side under ``/world/<label>`` (not nested as in the kinematic tree), because the
recorder gives world-frame poses (``d.xpos``, ``d.xquat``).

Why not ``rerun.mjcf`` (Rerun 0.47's MJCF loader, ``MjcfTree``): checked on rerun-sdk 0.47.0,

* it loads a file (``MjcfTree.from_file_path``), and a sink gets an ``MjModel`` (``RunInfo.model``)
  that the built-in models compile from ``MjSpec`` builders with the study's parameters (the drawn
  sizes of the rigid body and the spacecraft follow the study's inertias). MuJoCo cannot write an
  ``MjModel`` back to MJCF: ``mj_saveLastXML`` raises "No XML model loaded" for a spec-compiled
  model, and "incompatible models in CopyBack" once some other XML was loaded; ``MjSpec.to_xml``
  needs the spec, which neither ``RunInfo`` nor ``System`` keeps;
* it poses bodies from joint values through its own kinematics, in float32 (the values of
  ``MjcfJoint.compute_transform`` are float32-rounded): chained in float64, its transforms are
  1.7e-8 to 1.2e-7 from MuJoCo's ``xpos`` / ``xmat`` on the five shipped models at random states,
  while the recorder hands MuJoCo's own poses (held to ``d.xpos`` / ``d.xquat`` at 1e-12 by
  ``tests/test_scene_poses.py``). Its batch face ``compute_joint_transform_batches`` takes one value
  per joint, so not the free and ball joints (the rigid body, the spacecraft's hub);
* it draws geoms only, in named transform frames (``CoordinateFrame`` and ``/tf_static``,
  experimental in 0.47), not the sites and tendons drawn here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
import rerun as rr

_G = mujoco.mjtGeom
_PLANE_HALF = 5.0  # half-size (m) drawn for an infinite MuJoCo plane (size 0)


def entity_part(name: str) -> str:
    """One entity-path segment for a MuJoCo name (slashes and spaces escaped)."""
    return rr.escape_entity_path_part(name)


def body_names(model: mujoco.MjModel) -> tuple[str, ...]:
    """Body names as :func:`eqv.sim.simulate` reports them (``body{i}`` for unnamed bodies)."""
    return tuple(model.body(i).name or f"body{i}" for i in range(model.nbody))


def geom_names(model: mujoco.MjModel) -> tuple[str, ...]:
    """Geom names, ``geom{i}`` for unnamed geoms."""
    return tuple(model.geom(i).name or f"geom{i}" for i in range(model.ngeom))


def xyzw(quat_wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo's scalar-first quaternions (..., 4) as Rerun's scalar-last ones."""
    q = np.asarray(quat_wxyz, dtype=float)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternions must have shape (..., 4), got {q.shape}")
    return q[..., [1, 2, 3, 0]]


def geom_rgba(model: mujoco.MjModel, g: int) -> np.ndarray:
    """The geom's colour (its material's when it has one and no own colour), as uint8 RGBA."""
    rgba = np.asarray(model.geom_rgba[g], dtype=float)
    mat = int(model.geom_matid[g])
    if mat >= 0 and np.allclose(rgba, [0.5, 0.5, 0.5, 1.0]):  # MuJoCo's default: the material decides
        rgba = np.asarray(model.mat_rgba[mat], dtype=float)
    return np.clip(np.round(rgba * 255), 0, 255).astype(np.uint8)


def geom_archetype(model: mujoco.MjModel, g: int) -> Any | None:
    """The Rerun archetype drawing geom ``g`` in its own frame, or None for types not drawn (hfield, sdf)."""
    kind = int(model.geom_type[g])
    size = np.asarray(model.geom_size[g], dtype=float)
    color = geom_rgba(model, g)
    solid = rr.components.FillMode.Solid
    if kind == _G.mjGEOM_BOX:
        return rr.Boxes3D(half_sizes=[size], colors=[color], fill_mode=solid)
    if kind == _G.mjGEOM_SPHERE:
        return rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=[color], fill_mode=solid)
    if kind == _G.mjGEOM_ELLIPSOID:
        return rr.Ellipsoids3D(half_sizes=[size], colors=[color], fill_mode=solid)
    if kind == _G.mjGEOM_CAPSULE:
        # a Rerun capsule runs from its translation along +z for `length`; MuJoCo's is centred
        return rr.Capsules3D(
            lengths=[2 * size[1]], radii=[size[0]], translations=[[0.0, 0.0, -size[1]]], colors=[color]
        )
    if kind == _G.mjGEOM_CYLINDER:
        return rr.Cylinders3D(
            lengths=[2 * size[1]], radii=[size[0]], centers=[[0.0, 0.0, 0.0]], colors=[color], fill_mode=solid
        )
    if kind == _G.mjGEOM_PLANE:
        hx = size[0] if size[0] > 0 else _PLANE_HALF
        hy = size[1] if size[1] > 0 else _PLANE_HALF
        return rr.Boxes3D(half_sizes=[[hx, hy, 1e-3]], centers=[[0.0, 0.0, -1e-3]], colors=[color], fill_mode=solid)
    if kind == _G.mjGEOM_MESH:
        mesh = int(model.geom_dataid[g])
        va, vn = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
        fa, fn = int(model.mesh_faceadr[mesh]), int(model.mesh_facenum[mesh])
        return rr.Mesh3D(
            vertex_positions=np.asarray(model.mesh_vert[va : va + vn]),
            triangle_indices=np.asarray(model.mesh_face[fa : fa + fn]),
            albedo_factor=color,
        )
    return None


@dataclass(frozen=True)
class StaticPart:
    """A geom or site as the scene draws it, before it is logged.

    Attributes
    ----------
    path : str
        Entity path below the run's root: ``<body>/<geom>`` or ``<body>/<site>``.
    body : int
        MuJoCo id of the body it is attached to (the parent entity ``<body>`` moves with it).
    translation : ndarray (3,)
        Its position in the body frame (``geom_pos`` / ``site_pos``), float64.
    quaternion_xyzw : ndarray (4,)
        Its orientation in the body frame (``geom_quat`` / ``site_quat``), scalar last, float64.
    shape : rerun archetype
        What is drawn in its own frame.

    Rerun stores ``translation`` and ``quaternion_xyzw`` as float32; these are the float64 values
    the scene hands to it.
    """

    path: str
    body: int
    translation: np.ndarray
    quaternion_xyzw: np.ndarray
    shape: Any


def geom_parts(model: mujoco.MjModel) -> list[StaticPart]:
    """Every visible geom of ``model`` (nonzero alpha, a type :func:`geom_archetype` draws)."""
    bnames, gnames = body_names(model), geom_names(model)
    parts = []
    for g in range(model.ngeom):
        if model.geom_rgba[g][3] <= 0:
            continue
        arch = geom_archetype(model, g)
        if arch is None:
            continue
        b = int(model.geom_bodyid[g])
        parts.append(
            StaticPart(
                f"{entity_part(bnames[b])}/{entity_part(gnames[g])}",
                b,
                np.array(model.geom_pos[g], dtype=float),
                xyzw(model.geom_quat[g]),
                arch,
            )
        )
    return parts


def site_parts(model: mujoco.MjModel) -> list[StaticPart]:
    """Every visible site of ``model`` (nonzero alpha), as a small sphere of the site's size."""
    bnames = body_names(model)
    parts = []
    for i in range(model.nsite):
        rgba = model.site_rgba[i]
        if rgba[3] <= 0:
            continue
        b = int(model.site_bodyid[i])
        shape = rr.Ellipsoids3D(
            half_sizes=[[model.site_size[i][0]] * 3],
            colors=[np.clip(np.round(rgba * 255), 0, 255).astype(np.uint8)],
            fill_mode=rr.components.FillMode.Solid,
        )
        path = f"{entity_part(bnames[b])}/{entity_part(model.site(i).name or f'site{i}')}"
        parts.append(StaticPart(path, b, np.array(model.site_pos[i], dtype=float), xyzw(model.site_quat[i]), shape))
    return parts


def log_static(rec: rr.RecordingStream, parts: list[StaticPart], root: str) -> int:
    """Log ``parts`` once (static) under ``root``: each one's pose in its body frame and its shape.

    Returns the number of parts logged.
    """
    for part in parts:
        path = f"{root}/{part.path}"
        rec.log(
            path,
            rr.Transform3D(translation=part.translation, quaternion=rr.Quaternion(xyzw=part.quaternion_xyzw)),
            static=True,
        )
        rec.log(path, part.shape, static=True)
    return len(parts)


def log_static_scene(rec: rr.RecordingStream, model: mujoco.MjModel, root: str) -> int:
    """Log every visible geom of ``model`` once (static) under ``root`` (e.g. ``/world/mujoco``).

    Returns the number of geoms logged. Geoms with zero alpha are skipped.
    """
    return log_static(rec, geom_parts(model), root)


def log_static_sites(rec: rr.RecordingStream, model: mujoco.MjModel, root: str) -> int:
    """Log every visible site of ``model`` once (static) as a small sphere under its body."""
    return log_static(rec, site_parts(model), root)


def body_transforms(xpos: np.ndarray, xquat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The body poses as the scene logs them: translations (k, nbody, 3) and xyzw quaternions (k, nbody, 4).

    Parameters
    ----------
    xpos, xquat : array_like (k, nbody, 3), (k, nbody, 4)
        World positions of the body frames and body-to-world quaternions, scalar first (MuJoCo's
        ``d.xpos``, ``d.xquat``), one row per recorded step.

    Returns
    -------
    translation, quaternion_xyzw : ndarray
        float64, for ``rr.Transform3D.columns`` of entity ``<root>/<body>`` (Rerun stores them as float32).
    """
    p, q = np.asarray(xpos, dtype=float), np.asarray(xquat, dtype=float)
    if p.ndim != 3 or p.shape[2] != 3 or q.shape != p.shape[:2] + (4,):
        raise ValueError(f"expected poses (k, nbody, 3) and (k, nbody, 4), got {p.shape} and {q.shape}")
    return p, xyzw(q)


def rotate(quat_wxyz: np.ndarray, vec: np.ndarray) -> np.ndarray:
    """Rotate ``vec`` (3,) or (..., 3) by unit quaternions (..., 4), scalar first (body to world)."""
    q = np.asarray(quat_wxyz, dtype=float)
    w, u = q[..., :1], q[..., 1:]
    v = np.broadcast_to(np.asarray(vec, dtype=float), u.shape)
    c = np.cross(u, v)
    return v + 2.0 * w * c + 2.0 * np.cross(u, c)


class TendonPaths:
    """Spatial tendons that pass through sites only, drawn as poly-lines from the body poses."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.tendons: list[tuple[str, np.ndarray, np.ndarray, np.ndarray, float]] = []
        for t in range(model.ntendon):
            adr, num = int(model.tendon_adr[t]), int(model.tendon_num[t])
            kinds = model.wrap_type[adr : adr + num]
            if num < 2 or np.any(kinds != mujoco.mjtWrap.mjWRAP_SITE):
                continue
            sites = model.wrap_objid[adr : adr + num]
            rgba = np.clip(np.round(model.tendon_rgba[t] * 255), 0, 255).astype(np.uint8)
            self.tendons.append(
                (
                    entity_part(model.tendon(t).name or f"tendon{t}"),
                    model.site_bodyid[sites].copy(),
                    model.site_pos[sites].copy(),
                    rgba,
                    float(model.tendon_width[t]),
                )
            )

    def points(self, xpos: np.ndarray, xquat: np.ndarray) -> dict[str, np.ndarray]:
        """name -> (k, n_sites, 3) world points of each tendon, from body poses (k, nbody, 3|4)."""
        return {name: xpos[:, bodies] + rotate(xquat[:, bodies], local) for name, bodies, local, _, _ in self.tendons}

    def log(
        self, rec: rr.RecordingStream, root: str, time: list, xpos: np.ndarray, xquat: np.ndarray, styled: set[str]
    ) -> None:
        """Log one chunk of tendon lines under ``root/_tendons`` (style static once per entity)."""
        k = len(xpos)
        for (name, _, _, rgba, width), pts in zip(self.tendons, self.points(xpos, xquat).values()):
            path = f"{root}/_tendons/{name}"
            if path not in styled:
                rec.log(path, rr.LineStrips3D.from_fields(colors=[rgba], radii=[width]), static=True)
                styled.add(path)
            rec.send_columns(
                path, indexes=time, columns=rr.LineStrips3D.columns(strips=list(pts)).partition(np.ones(k, dtype=int))
            )
