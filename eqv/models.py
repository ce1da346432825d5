"""The dissertation's systems as MJCF models: find, build, parameterise and load them.

Every built-in model is built by a function from keyword parameters whose defaults are the
dissertation's tables, so studies can sweep lengths, masses, inertias, spring constants and
initial states without editing XML. ``models/*.xml`` are those builders' output at the defaults
(``python -m eqv.models --write`` regenerates them; a test keeps them in sync), so a person can
open them in any MJCF tool.

Conventions shared by the chain models
--------------------------------------
* Planar chains move in the x-y plane, hinge axes along z, no gravity.
* Each link's mass is a point mass at its tip: ``<inertial mass=m diaginertia="e e e">`` with the
  inertia floor ``e = 1e-12`` (MuJoCo rejects zero inertia); MuJoCo's M then differs from the
  dissertation's point-mass M by exactly ``e`` on the rotational diagonal.
* MuJoCo's hinge angles are relative; the dissertation's are absolute ("inertial polar angles").
  The map ``theta = T q`` is stored in the model as the custom numeric ``eqv_theta_map`` (row-major,
  n x nv) and read by :func:`theta_map`.
* A Pfaffian (velocity) constraint the EQV layer should enforce is declared as the custom text
  ``eqv_pfaffian`` with entries ``site=NAME axis=x|y|z`` separated by ``;`` (read by
  :func:`pfaffian_rows`). MuJoCo itself does not enforce it.
* The initial state of the study is the keyframe ``initial``.
"""

from __future__ import annotations

import argparse
import math
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Sequence

import mujoco
import numpy as np

from eqv import validate as V
from eqv.errors import InputError

INERTIA_FLOOR = 1e-12
THETA_MAP = "eqv_theta_map"
PFAFFIAN = "eqv_pfaffian"

_J = mujoco.mjtJoint
_G = mujoco.mjtGeom
_COLORS = ([0.85, 0.33, 0.10, 1], [0.00, 0.45, 0.74, 1], [0.47, 0.67, 0.19, 1], [0.49, 0.18, 0.56, 1])


# ----------------------------------------------------------------------------- spec helpers
def new_spec(model_name: str, *, timestep: float = 0.01) -> mujoco.MjSpec:
    """An empty spec with the testbed's options: radians, RK4, no gravity, energy enabled."""
    spec = mujoco.MjSpec()
    spec.modelname = model_name
    return _set_options(spec, timestep)


def _set_options(spec: mujoco.MjSpec, timestep: float) -> mujoco.MjSpec:
    if not (isinstance(timestep, (int, float)) and math.isfinite(timestep) and timestep > 0):
        raise InputError(f"timestep must be a positive finite number of seconds, got {timestep!r}")
    spec.compiler.degree = False
    spec.option.gravity = [0.0, 0.0, 0.0]
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    spec.option.timestep = timestep
    spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    return spec


def _point_mass(body: mujoco.MjsBody, pos: Sequence[float], mass: float, inertia: float = INERTIA_FLOOR) -> None:
    body.mass = float(mass)
    body.ipos = list(map(float, pos))
    body.inertia = [float(inertia)] * 3
    body.explicitinertial = True


def _rod(body: mujoco.MjsBody, tip: Sequence[float], color: Sequence[float], radius: float = 0.03) -> None:
    body.add_geom(
        type=_G.mjGEOM_CAPSULE,
        fromto=[0, 0, 0, *map(float, tip)],
        size=[radius, 0, 0],
        contype=0,
        conaffinity=0,
        rgba=list(color),
    )
    body.add_geom(
        type=_G.mjGEOM_SPHERE,
        pos=list(map(float, tip)),
        size=[2 * radius, 0, 0],
        contype=0,
        conaffinity=0,
        rgba=list(color),
    )


def _hand_spring(spec: mujoco.MjSpec, K: float, anchor: Sequence[float], hand: str = "hand") -> None:
    """Zero-length linear spring from the site ``hand`` to the world point ``anchor`` (3.57)."""
    if len(anchor) != 2 or not all(math.isfinite(float(a)) for a in anchor):
        raise InputError(f"anchor must be two finite coordinates (x, y), got {list(anchor)!r}")
    spec.worldbody.add_site(
        name="anchor", pos=[float(anchor[0]), float(anchor[1]), 0.0], size=[0.05, 0, 0], rgba=[0.2, 0.2, 0.2, 1]
    )
    tendon = spec.add_tendon(
        name="hand_spring", stiffness=float(K), springlength=[0.0, 0.0], rgba=[0.5, 0.5, 0.5, 1], width=0.01
    )
    tendon.wrap_site(hand)
    tendon.wrap_site("anchor")


def _keyframe(spec: mujoco.MjSpec, qpos: Sequence[float] | np.ndarray, qvel: Sequence[float] | np.ndarray) -> None:
    spec.add_key(name="initial", qpos=list(map(float, qpos)), qvel=list(map(float, qvel)))


def _theta_map_numeric(spec: mujoco.MjSpec, T: np.ndarray) -> None:
    spec.add_numeric(name=THETA_MAP, data=list(map(float, np.asarray(T, float).ravel())))


# ----------------------------------------------------------------------------- builders
def planar_chain(
    lengths: Sequence[float],
    masses: Sequence[float] | None = None,
    *,
    K: float = 0.0,
    anchor: Sequence[float] = (0.0, 4.0),
    theta0: Sequence[float] | None = None,
    thetadot0: Sequence[float] | None = None,
    joint: str = "hinge",
    link_inertia: float = INERTIA_FLOOR,
    timestep: float = 0.01,
    name: str = "planar_chain",
) -> mujoco.MjSpec:
    """A serial chain of point masses on massless rods, shoulder fixed at the origin.

    Parameters
    ----------
    lengths, masses : sequence of float
        Link lengths l_i and tip masses m_i (default 1).
    K : float
        Stiffness of a zero-length spring from the hand (last tip) to ``anchor``; 0 for none.
    theta0, thetadot0 : sequence of float, optional
        Initial absolute link angles and rates (radians), stored as keyframe ``initial``.
    joint : {"hinge", "ball"}
        Hinge joints about z (planar, the dissertation's chains) or ball joints (a 3-D chain used
        to test the EQV layer on quaternion coordinates).
    link_inertia : float
        Central moment of inertia of each tip mass (all axes). The default is MuJoCo's floor, which
        makes the point masses of the dissertation; a 3-D ball chain needs a real value, since a
        point mass has no inertia about its own link and M would be singular to 1e-12.
    """
    lengths = [V.positive(l, f"parameter 'lengths[{i}]'") for i, l in enumerate(lengths)]
    n = len(lengths)
    if n < 1:
        raise InputError("a chain needs at least one link")
    masses = [1.0] * n if masses is None else [V.positive(m, f"parameter 'masses[{i}]'") for i, m in enumerate(masses)]
    if len(masses) != n:
        raise InputError(f"masses must have {n} entries (one per link), got {len(masses)}")
    if joint not in ("hinge", "ball"):
        raise InputError(f"joint must be 'hinge' or 'ball', got {joint!r}")
    spec = new_spec(name, timestep=timestep)
    parent = spec.worldbody
    for i, (l, m) in enumerate(zip(lengths, masses)):
        body = parent.add_body(name=f"link{i + 1}", pos=[lengths[i - 1], 0, 0] if i else [0, 0, 0])
        if joint == "hinge":
            body.add_joint(name=f"j{i + 1}", type=_J.mjJNT_HINGE, axis=[0, 0, 1])
        else:
            body.add_joint(name=f"j{i + 1}", type=_J.mjJNT_BALL)
        _point_mass(body, [l, 0, 0], m, V.positive(link_inertia, "parameter 'link_inertia'"))
        _rod(body, [l, 0, 0], _COLORS[i % len(_COLORS)])
        parent = body
    parent.add_site(name="hand", pos=[lengths[-1], 0, 0], size=[0.04, 0, 0])
    if K > 0:
        _hand_spring(spec, V.positive(K, "parameter 'K'"), anchor)
    if joint == "hinge":
        T = np.tril(np.ones((n, n)))  # absolute angles: theta_i = q_1 + ... + q_i
        _theta_map_numeric(spec, T)
        th0 = np.zeros(n) if theta0 is None else V.vector(theta0, "parameter 'theta0'", n)
        thd0 = np.zeros(n) if thetadot0 is None else V.vector(thetadot0, "parameter 'thetadot0'", n)
        Tinv = np.linalg.inv(T)
        _keyframe(spec, Tinv @ th0, Tinv @ thd0)
    return spec


def two_link(
    *,
    l1: float = 0.5,
    l2: float = 1 / math.sqrt(2),
    m1: float = 1.0,
    m2: float = 1.0,
    K: float = 1.0,
    anchor: Sequence[float] = (0.0, 4.0),
    theta0: Sequence[float] = (0.0, math.radians(60.0)),
    thetadot0: Sequence[float] = (0.0, 0.0),
    timestep: float = 0.01,
) -> mujoco.MjSpec:
    """Two-link manipulator of 3.5.1 (Table 3.1), hand spring to (0, 4); M is (3.59)."""
    return planar_chain(
        [l1, l2],
        [m1, m2],
        K=V.nonnegative(K, "parameter 'K'"),
        anchor=anchor,
        theta0=theta0,
        thetadot0=thetadot0,
        timestep=timestep,
        name="two_link",
    )


def three_link(
    *,
    l1: float = 1.0,
    l2: float = 1.0,
    l3: float = 1.0,
    m1: float = 1.0,
    m2: float = 1.0,
    m3: float = 1.0,
    K: float = 0.2,
    anchor: Sequence[float] = (0.0, 4.0),
    theta0: Sequence[float] = (math.radians(-90.0), math.radians(-30.0), 0.0),
    thetadot0: Sequence[float] = (0.0, 0.0, 0.0),
    timestep: float = 0.005,
) -> mujoco.MjSpec:
    """Three-link manipulator of Fig 3.1/3.8 (Table 3.3); M is (3.109).

    The Fig 3.1 spring (K = 0.2) is attached as in the two-link (hand to (0, 4) by a zero-length
    spring; the figure is missing from the text, see the errata in docs/reference.md). ``K=0`` removes it, as in
    the feedback studies of 3.6.3.
    """
    return planar_chain(
        [l1, l2, l3],
        [m1, m2, m3],
        K=V.nonnegative(K, "parameter 'K'"),
        anchor=anchor,
        theta0=theta0,
        thetadot0=thetadot0,
        timestep=timestep,
        name="three_link",
    )


def forked_chain(
    *,
    l1: float = 0.5,
    l2: float = 1 / math.sqrt(2),
    l3: float = 1.5,
    m1: float = 1.0,
    m2: float = 1.0,
    m3: float = 1.0,
    K1: float = 1.0,
    K2: float = 1.0,
    K3: float = 0.5,
    anchor: Sequence[float] = (0.0, 4.0),
    theta0: Sequence[float] = (math.radians(30.0), math.radians(60.0), 0.0, math.radians(135.0)),
    thetadot0: Sequence[float] = (0.0, 0.0, 0.0, 0.0),
    timestep: float = 0.01,
) -> mujoco.MjSpec:
    """Semi-flexible forked chain of 3.5.2 (Fig 3.5, Table 3.2); M is (3.67).

    Coordinates theta = (theta_1, theta_2, theta_3, theta_4): absolute angle of the stretching first
    link, absolute angle of the elbow link, stretch of the first link (m), absolute angle of the third
    link that forks at the shoulder. Springs (3.65): K1 on the stretch (slide-joint stiffness), K2 from
    the hand to ``anchor`` (zero length), K3 torsional on theta_4 - theta_1 - pi/2 (a fixed tendon).
    The hand's horizontal-motion constraint y-dot = 0 (3.68) is declared as ``eqv_pfaffian``.
    """
    l1, l2, l3 = (V.positive(v, f"parameter {k!r}") for k, v in (("l1", l1), ("l2", l2), ("l3", l3)))
    m1, m2, m3 = (V.positive(v, f"parameter {k!r}") for k, v in (("m1", m1), ("m2", m2), ("m3", m3)))
    K1, K2, K3 = (V.nonnegative(v, f"parameter {k!r}") for k, v in (("K1", K1), ("K2", K2), ("K3", K3)))
    spec = new_spec("forked_chain", timestep=timestep)
    link1 = spec.worldbody.add_body(name="link1")
    link1.add_joint(name="j1", type=_J.mjJNT_HINGE, axis=[0, 0, 1])
    _point_mass(link1, [0, 0, 0], INERTIA_FLOOR)  # the rod is massless; MuJoCo needs mass > 0
    link1.add_geom(
        type=_G.mjGEOM_CAPSULE, fromto=[0, 0, 0, l1, 0, 0], size=[0.03, 0, 0], contype=0, conaffinity=0, rgba=_COLORS[0]
    )
    slider = link1.add_body(name="stretch", pos=[l1, 0, 0])
    slider.add_joint(name="s1", type=_J.mjJNT_SLIDE, axis=[1, 0, 0], stiffness=K1, springref=0.0)
    _point_mass(slider, [0, 0, 0], m1)
    slider.add_geom(type=_G.mjGEOM_BOX, size=[0.06, 0.04, 0.04], contype=0, conaffinity=0, rgba=_COLORS[0])
    link2 = slider.add_body(name="link2")
    link2.add_joint(name="j2", type=_J.mjJNT_HINGE, axis=[0, 0, 1])
    _point_mass(link2, [l2, 0, 0], m2)
    _rod(link2, [l2, 0, 0], _COLORS[1])
    link2.add_site(name="hand", pos=[l2, 0, 0], size=[0.04, 0, 0])
    link3 = spec.worldbody.add_body(name="link3")
    link3.add_joint(name="j4", type=_J.mjJNT_HINGE, axis=[0, 0, 1])
    _point_mass(link3, [l3, 0, 0], m3)
    _rod(link3, [l3, 0, 0], _COLORS[2])
    if K2 > 0:
        _hand_spring(spec, K2, anchor)
    if K3 > 0:
        t = spec.add_tendon(name="fork_spring", stiffness=K3, springlength=[math.pi / 2, math.pi / 2])
        t.wrap_joint("j1", -1.0)
        t.wrap_joint("j4", 1.0)
    # MuJoCo dofs q = (j1, s1, j2, j4); theta = T q
    T = np.array([[1, 0, 0, 0], [1, 0, 1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], float)
    _theta_map_numeric(spec, T)
    spec.add_text(name=PFAFFIAN, data="site=hand axis=y")
    th0, thd0 = V.vector(theta0, "parameter 'theta0'", 4), V.vector(thetadot0, "parameter 'thetadot0'", 4)
    Tinv = np.linalg.inv(T)
    _keyframe(spec, Tinv @ th0, Tinv @ thd0)
    return spec


def rigid_body(
    *,
    inertia: Sequence[float] | Sequence[Sequence[float]] = (140.0, 100.0, 80.0),
    mass: float = 1.0,
    sigma0: Sequence[float] = (0.6, -0.4, 0.2),
    omega0: Sequence[float] = (0.7, 0.2, -0.15),
    timestep: float = 0.01,
) -> mujoco.MjSpec:
    """Free-floating rigid body (Table 2.1 inertia by default; a full 3x3 inertia for Table 3.5).

    ``sigma0`` is the initial MRP attitude sigma_BN, ``omega0`` the body rates (rad/s, body frame),
    stored as keyframe ``initial``. The body frame is the frame the inertia is given in; for a full
    inertia MuJoCo stores principal moments plus ``body_iquat``, and M is the full matrix again.
    """
    I = np.asarray(inertia, dtype=float)
    if I.shape == (3,):
        I = np.diag(I)
    if I.shape != (3, 3) or not np.allclose(I, I.T, rtol=0, atol=1e-12 * max(1.0, np.abs(I).max())):
        raise InputError(
            f"inertia must be 3 principal moments or a symmetric 3x3 matrix, got {np.asarray(inertia).tolist()}"
        )
    ev = np.linalg.eigvalsh(I)
    if ev[0] <= 0 or ev[0] + ev[1] < ev[2] * (1 - 1e-12):
        raise InputError(
            f"inertia must be positive definite and satisfy the triangle inequality, eigenvalues {ev.tolist()}"
        )
    mass = V.positive(mass, "parameter 'mass'")
    s0, w0 = V.vector(sigma0, "parameter 'sigma0'", 3), V.vector(omega0, "parameter 'omega0'", 3)
    # The inertial element is parsed from MJCF text: MuJoCo 4.0.1 drops ``iquat`` and
    # ``fullinertia`` set on an MjsBody programmatically (body_iquat compiles to identity).
    full = " ".join(repr(float(x)) for x in (I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]))
    spec = mujoco.MjSpec.from_string(
        '<mujoco model="rigid_body"><worldbody><body name="body"><freejoint name="root" align="false"/>'
        f'<inertial pos="0 0 0" mass="{mass!r}" fullinertia="{full}"/></body></worldbody></mujoco>'
    )
    _set_options(spec, timestep)
    body = spec.body("body")
    # a box whose uniform-density inertia ratios resemble I (visual only)
    half = np.sqrt(np.maximum(np.diag(I).sum() / 2 - np.diag(I), 1e-6) * 3 / mass) / 10
    body.add_geom(type=_G.mjGEOM_BOX, size=half.tolist(), contype=0, conaffinity=0, rgba=[0.7, 0.7, 0.75, 1])
    for axis, color in enumerate(([1, 0, 0, 1], [0, 1, 0, 1], [0, 0, 1, 1])):
        tip = [0.0, 0.0, 0.0]
        tip[axis] = 1.6 * float(half.max())
        body.add_geom(
            type=_G.mjGEOM_CAPSULE,
            fromto=[0, 0, 0, *tip],
            size=[0.02 * float(half.max()), 0, 0],
            contype=0,
            conaffinity=0,
            rgba=color,
        )
    from eqv.attitude import quat_from_mrp

    _keyframe(spec, np.r_[0.0, 0.0, 0.0, quat_from_mrp(s0)], np.r_[0.0, 0.0, 0.0, w0])
    return spec


# ----------------------------------------------------------------------------- registry
@dataclass(frozen=True)
class ModelEntry:
    """A built-in model: its builder (keyword parameters, dissertation defaults) and a description."""

    name: str
    builder: Callable[..., mujoco.MjSpec]
    description: str

    @property
    def filename(self) -> str:
        return f"{self.name}.xml"


MODELS: dict[str, ModelEntry] = {}


def register_model(name: str, builder: Callable[..., mujoco.MjSpec], description: str) -> None:
    """Add a built-in model (used by modules that define their own, e.g. the VSCMG spacecraft)."""
    MODELS[name] = ModelEntry(name, builder, description)


register_model("rigid_body", rigid_body, "free-floating rigid body, Table 2.1 inertia")
register_model("two_link", two_link, "two-link manipulator with hand spring, Table 3.1")
register_model("three_link", three_link, "three-link manipulator, Fig 3.1 / Table 3.3")
register_model("forked_chain", forked_chain, "semi-flexible forked chain with hand constraint, Table 3.2")


def _load_extra_models() -> None:
    # modules that register more built-in models on import
    import importlib

    for mod in ("eqv.spacecraft",):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                raise


def models_dir() -> Path:
    """The folder holding the shipped ``*.xml`` (installed package data or the source tree)."""
    try:
        path = Path(str(resources.files("eqv.models_data")))
        if path.is_dir():
            return path
    except ModuleNotFoundError:
        pass
    return Path(__file__).resolve().parent.parent / "models"


def model_path(name: str) -> Path:
    """Path of the shipped MJCF file of the built-in model ``name``."""
    entry = _entry(name)
    return models_dir() / entry.filename


def _entry(name: str) -> ModelEntry:
    _load_extra_models()
    if name not in MODELS:
        raise InputError(
            f"unknown model {name!r}; expected one of: {', '.join(sorted(MODELS))} or a path to an MJCF .xml file"
        )
    return MODELS[name]


def parameters(name: str) -> dict[str, Any]:
    """The settable parameters of a built-in model and their defaults."""
    import inspect

    sig = inspect.signature(_entry(name).builder)
    return {k: p.default for k, p in sig.parameters.items() if p.kind is p.KEYWORD_ONLY}


def spec(name: str, **params: Any) -> mujoco.MjSpec:
    """The :class:`mujoco.MjSpec` of a built-in model with ``params`` overriding its defaults."""
    entry = _entry(name)
    allowed = parameters(name)
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise InputError(
            f"model {name!r} has no parameter {', '.join(map(repr, unknown))}; expected some of: {', '.join(allowed)}"
        )
    return entry.builder(**params)


def load(name_or_path: str | os.PathLike, **params: Any) -> mujoco.MjModel:
    """Compile a built-in model (with parameters) or an MJCF file.

    Parameters
    ----------
    name_or_path : str or path
        A built-in name (see :data:`MODELS`) or a path to an ``.xml`` file.
    **params
        Built-in models only: overrides of the builder's defaults (see :func:`parameters`).

    Raises
    ------
    ValueError
        Unknown name or parameter, missing file, or an MJCF that MuJoCo cannot compile (the
        message carries MuJoCo's own).
    """
    text = os.fspath(name_or_path)
    if text.endswith(".xml") or os.sep in text or Path(text).exists():
        if params:
            raise InputError("parameters can only be set on built-in models, not on an MJCF file")
        path = Path(text)
        if not path.is_file():
            raise InputError(f"model file {text!r} does not exist; expected a path to an MJCF .xml file")
        try:
            return mujoco.MjModel.from_xml_path(str(path))
        except Exception as exc:  # MuJoCo raises ValueError with the parser's message
            raise InputError(f"cannot load MJCF {text!r}: {str(exc).strip()}") from None
    s = spec(text, **params)
    try:
        return s.compile()
    except Exception as exc:
        raise InputError(f"model {text!r} with {params} does not compile: {str(exc).strip()}") from None


def initial_state(model: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) of the keyframe ``initial`` if the model has one, else qpos0 and zeros."""
    kid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "initial")
    if kid < 0:
        return model.qpos0.copy(), np.zeros(model.nv)
    return model.key_qpos[kid].copy(), model.key_qvel[kid].copy()


def theta_map(model: mujoco.MjModel) -> np.ndarray:
    """The matrix T with theta = T q (dissertation coordinates from MuJoCo's), identity if undeclared.

    Only meaningful for models whose qpos and qvel have the same size (hinge/slide joints); for
    others it is the identity on velocities.
    """
    nid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, THETA_MAP)
    if nid < 0:
        return np.eye(model.nv)
    adr, size = model.numeric_adr[nid], model.numeric_size[nid]
    data = np.array(model.numeric_data[adr : adr + size])
    if size % model.nv:
        raise InputError(f"custom numeric {THETA_MAP!r} has {size} entries, expected a multiple of nv={model.nv}")
    return data.reshape(-1, model.nv)


def pfaffian_rows(model: mujoco.MjModel) -> list[tuple[str, int]]:
    """Declared Pfaffian constraints: (site name, world axis index) pairs, [] if none."""
    tid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXT, PFAFFIAN)
    if tid < 0:
        return []
    adr, size = model.text_adr[tid], model.text_size[tid]
    raw = bytes(model.text_data[adr : adr + size]).split(b"\0")[0].decode()
    rows = []
    for item in filter(None, (s.strip() for s in raw.split(";"))):
        fields = dict(kv.split("=", 1) for kv in item.split())
        try:
            site, axis = fields["site"], "xyz".index(fields["axis"])
        except (KeyError, ValueError):
            raise InputError(f"malformed {PFAFFIAN!r} entry {item!r}; expected 'site=NAME axis=x|y|z'") from None
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site) < 0:
            raise InputError(f"{PFAFFIAN!r} names site {site!r}, which the model does not have")
        rows.append((site, axis))
    return rows


def write_xml(directory: str | os.PathLike | None = None) -> list[Path]:
    """Write every built-in model at its defaults to ``directory`` (default: the models folder)."""
    _load_extra_models()
    out = Path(directory) if directory is not None else models_dir()
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, entry in sorted(MODELS.items()):
        s = entry.builder()
        s.compile()
        path = out / entry.filename
        path.write_text(s.to_xml())
        paths.append(path)
    return paths


def _main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m eqv.models", description="write the built-in MJCF models")
    p.add_argument("--write", metavar="DIR", nargs="?", const="", help="write models/*.xml (default folder)")
    a = p.parse_args(argv)
    if a.write is not None:
        from eqv import (
            models as registry,  # not __main__: other modules register into eqv.models
        )

        for path in registry.write_xml(a.write or None):
            print(path)


if __name__ == "__main__":
    _main()
