"""The compiled fast path into libmujoco (:mod:`eqv.mjc`): it opens exactly the installed version's
library, checks every prototype it calls against the installed header at first use (and otherwise falls
back to the public Python API with one warning), calls MuJoCo's own composite functions, and gives the
public path's results bit for bit on every shipped model."""

import ctypes
import os
import shutil
import sys
import warnings

import mujoco
import numpy as np
import pytest

import eqv.sim.batch as sim_batch
import eqv.system as system_module
from eqv import dynamics as dy
from eqv import eigenfactors as ef
from eqv import mjc
from eqv import models as registry
from eqv.sim import State, simulate
from eqv.sim.kernel import FACE_SIGNATURES, no_switches
from eqv.system import System, _forces_kernel, _site_rows_kernel

numba = pytest.importorskip("numba")

SHIPPED = sorted(p.stem for p in registry.models_dir().glob("*.xml"))
LIBRARY = mjc.library_path()  # the installed library (before any test points mjc at another folder)


def test_the_shipped_models_are_the_registry():
    registry._load_extra_models()
    assert SHIPPED == sorted(registry.MODELS) and len(SHIPPED) >= 5


def _shipped(name: str, **kw) -> System:
    return System(str(registry.models_dir() / f"{name}.xml"), **kw)


def _states(s: System, rng: np.random.Generator, k: int):
    """k states around the model's initial state (quaternions moved on the manifold), a force, controls."""
    q0, _ = s.initial_state()
    for _ in range(k):
        q = q0.copy()
        mujoco.mj_integratePos(s.model, q, 0.4 * rng.standard_normal(s.nv), 1.0)
        yield q, rng.standard_normal(s.nv), rng.standard_normal(s.nv), rng.standard_normal(s.model.nu)


# ----------------------------------------------------------------------------- (a) the library file
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the Linux file name")
def test_opens_the_versioned_library_and_nothing_else():
    path = mjc.library_path()
    assert os.path.basename(path) == f"libmujoco.so.{mujoco.__version__}"
    assert os.path.dirname(path) == os.path.dirname(mujoco.__file__)
    assert mjc.table() is not None and mjc.unavailable() is None
    lib = mjc._library()[0]
    assert lib._name == path

    # every table entry is the named function of that very file (dladdr: file and symbol of an address)
    class DlInfo(ctypes.Structure):
        _fields_ = [("fname", ctypes.c_char_p), ("fbase", ctypes.c_void_p), ("sname", ctypes.c_char_p), ("saddr", ctypes.c_void_p)]  # fmt: skip

    dladdr = ctypes.CDLL(None).dladdr
    dladdr.argtypes = [ctypes.c_void_p, ctypes.POINTER(DlInfo)]
    for name, addr in zip(mjc.SIGNATURES, mjc.table()):
        info = DlInfo()
        assert dladdr(int(addr), ctypes.byref(info)) != 0
        assert os.path.realpath(info.fname.decode()) == os.path.realpath(path), name
        assert info.sname.decode() == name and info.saddr == int(addr)


def _fake_package(tmp_path, monkeypatch, *, library: str | None, edit=None):
    """A mujoco package folder in tmp_path: a copy of the installed headers (``edit(text)`` applied to
    mujoco.h) and, under the name ``library``, a link to the installed library; mjc reads it afresh."""
    inc = tmp_path / "include" / "mujoco"
    shutil.copytree(os.path.join(os.path.dirname(mujoco.__file__), "include", "mujoco"), inc)
    if edit is not None:
        h = inc / "mujoco.h"
        h.write_text(edit(h.read_text()))
    if library is not None:
        os.symlink(os.path.realpath(LIBRARY), tmp_path / library)
    monkeypatch.setattr(mjc, "package_folder", lambda: str(tmp_path))
    monkeypatch.setattr(sim_batch, "_STAGES", "unset")  # the stage kernels are chosen afresh, then restored
    mjc.reset()


@pytest.fixture
def fresh_check(monkeypatch):
    """Tests that make the first-use check read other files: it runs again afterwards on the real ones."""
    yield
    monkeypatch.undo()
    mjc.reset()
    assert mjc.table() is not None


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the Linux file name")
def test_another_library_in_the_folder_is_not_opened(tmp_path, monkeypatch, fresh_check):
    # only a differently named libmujoco (as 4.2's libmujoco_filament.so): no search, the fallback
    _fake_package(tmp_path, monkeypatch, library="libmujoco_filament.so")
    with pytest.warns(RuntimeWarning, match=rf"libmujoco\.so\.{mujoco.__version__} not found"):
        assert mjc.table() is None
    _fake_package(tmp_path / "b", monkeypatch, library=f"libmujoco.so.{mujoco.__version__}")
    assert mjc.table() is not None and mjc._library()[0]._name == str(
        tmp_path / "b" / f"libmujoco.so.{mujoco.__version__}"
    )


# ----------------------------------------------------------------------------- (b) the prototypes
def test_every_prototype_matches_the_installed_header():
    with open(mjc.header_path()) as f:
        found = mjc.prototypes(f.read())
    for name, args in mjc.SIGNATURES.items():
        assert mjc.signature(found[name]) == (None, args), name
    assert mjc.signature(found["mj_version"]) == (ctypes.c_int, [])


def test_prototype_parser():
    text = """
    // a comment with MJAPI void fake(int x);
    #define mjPRINTFLIKE(n, m)
    MJAPI void mj_jacDot(const mjModel* m, const mjData* d, mjtNum* jacp, mjtNum* jacr,
                         const mjtNum point[3], int body);
    MJAPI void mju_error(const char* msg, ...) mjPRINTFLIKE(1, 2);
    /* MJAPI int hidden(void); */
    MJAPI int mj_version(void);
    MJAPI mjtNum* mj_stackAllocNum(mjData* d, size_t size);
    MJAPI void mj_forwardSkip(const mjModel* m, mjData* d, mjtNum skipstage, int skipsensor);
    """
    found = mjc.prototypes(text)
    assert sorted(found) == ["mj_forwardSkip", "mj_jacDot", "mj_stackAllocNum", "mj_version", "mju_error"]
    P, I, D = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    assert mjc.signature(found["mj_jacDot"]) == (None, [P, P, P, P, P, I])
    assert mjc.signature(found["mju_error"]) == (None, [P, "..."])
    assert mjc.signature(found["mj_version"]) == (I, [])
    assert mjc.signature(found["mj_stackAllocNum"]) == (P, [P, ctypes.c_size_t])
    assert mjc.signature(found["mj_forwardSkip"]) != (None, mjc.SIGNATURES["mj_forwardSkip"])  # an mjtNum, not an int
    assert mjc.signature(found["mj_forwardSkip"])[1][2] is D


@pytest.mark.parametrize(
    "old, new, named",
    [
        (
            "mj_forwardSkip(const mjModel* m, mjData* d, int skipstage, int skipsensor);",
            "mj_forwardSkip(const mjModel* m, mjData* d, int skipstage);",
            "mj_forwardSkip",
        ),  # an argument fewer
        ("mjtNum* jacr, int site);", "mjtNum* jacr, mjtNum site);", "mj_jacSite"),  # an int became a double
        ("MJAPI void mj_fwdActuation(", "MJAPI int mj_fwdActuation(", "mj_fwdActuation"),  # a return value
        ("MJAPI void mj_fwdVelocity(const mjModel* m, mjData* d);", "", "mj_fwdVelocity"),  # gone
    ],
)
def test_a_changed_prototype_is_reported_and_the_public_path_taken(tmp_path, monkeypatch, fresh_check, old, new, named):
    def edit(text: str) -> str:
        assert text.count(old) == 1
        return text.replace(old, new)

    _fake_package(tmp_path, monkeypatch, library=os.path.basename(LIBRARY), edit=edit)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert mjc.table() is None and mjc.functions("mj_fullM") is None
        assert System("three_link").kernel_context() is None
        assert mjc.table() is None
    ours = [w for w in caught if "eqv.mjc" in str(w.message)]
    assert len(ours) == 1 and ours[0].category is RuntimeWarning  # one warning, one line, naming the function
    assert "\n" not in str(ours[0].message) and named in str(ours[0].message) and named in mjc.unavailable()
    with pytest.raises(RuntimeError, match="not used"):
        mjc.model_pointer(System("two_link").model)


def test_another_versions_header_is_refused(tmp_path, monkeypatch, fresh_check):
    stated = f"#define mjVERSION_HEADER {mujoco.mj_version()}"
    _fake_package(
        tmp_path, monkeypatch, library=os.path.basename(LIBRARY),
        edit=lambda t: t.replace(stated, f"#define mjVERSION_HEADER {mujoco.mj_version() + 1}"),
    )  # fmt: skip
    with pytest.warns(RuntimeWarning, match="not the header of the bindings"):
        assert mjc.table() is None


def test_a_missing_header_is_the_fallback(tmp_path, monkeypatch, fresh_check):
    _fake_package(tmp_path, monkeypatch, library=os.path.basename(LIBRARY))
    os.remove(tmp_path / "include" / "mujoco" / "mujoco.h")
    with pytest.warns(RuntimeWarning, match="cannot read"):
        assert mjc.table() is None


# ----------------------------------------------------------------------------- the pointers
def test_pointers_are_checked_and_reach_the_c_structs():
    s = System("spacecraft_vscmg")
    m, d = s.model, mujoco.MjData(s.model)
    with pytest.raises(TypeError):
        mjc.model_pointer(d)
    with pytest.raises(TypeError):
        mjc.data_pointer(m)
    fwd, full = mjc.functions("mj_fwdPosition", "mj_fullM")
    q, *_ = next(_states(s, np.random.default_rng(0), 1))
    d.qpos[:] = q
    M = np.zeros((s.nv, s.nv))
    fwd(mjc.model_pointer(m), mjc.data_pointer(d))
    full(mjc.model_pointer(m), mjc.data_pointer(d), M.ctypes.data)
    assert np.array_equal(M, s.mass_matrix(q)) and M[0, 0] > 0
    other = mujoco.MjData(m)
    assert mjc.data_pointer(other) != mjc.data_pointer(d)


# ----------------------------------------------------------------------------- (c), (d) bitwise, every model
def _public_forward(s: System, q, v, tau, ctrl):
    """MuJoCo's top composite at (q, v) on a fresh MjData: mj_forward, then mj_fullM."""
    d = mujoco.MjData(s.model)
    d.qpos[:], d.qvel[:], d.qfrc_applied[:], d.ctrl[:] = q, v, tau, ctrl
    mujoco.mj_forward(s.model, d)
    M = np.zeros((s.nv, s.nv))
    mujoco.mj_fullM(s.model, d, M)
    return d, M


@pytest.mark.parametrize("name", SHIPPED)
def test_compiled_queries_are_the_public_path_bitwise(name, monkeypatch):
    """M, the forces of System.evaluate, Mdot and the site rows from the compiled kernels (through
    System.kernel_context) against System's public-API path and against mj_forward on a fresh MjData."""
    s = _shipped(name)
    ctx = s.kernel_context()
    assert ctx is not None
    D, S = s.data, s._scratch
    dv = (D.qpos, D.qvel, D.qfrc_applied, D.qfrc_bias, D.qfrc_passive, D.qfrc_actuator)
    sv = (S.qpos, S.qvel, S.site_xpos.reshape(-1))
    assert list(ctx[6:15]) == [a.ctypes.data for a in (*dv, *sv)] and np.array_equal(ctx[15:], mjc.table())
    m, d, sc, fns = int(ctx[0]), int(ctx[1]), int(ctx[2]), mjc.table()
    sites = np.array([(i, i % 3, s.model.site_bodyid[i]) for i in range(s.model.nsite)], dtype=np.int64).reshape(-1, 3)
    for q, v, tau, ctrl in _states(s, np.random.default_rng(11), 4):
        D.ctrl[:] = ctrl
        M, f = np.zeros((s.nv, s.nv)), np.zeros(s.nv)
        _forces_kernel(m, d, dv, fns, q, v, tau, True, M, f)
        fast = {"bias": D.qfrc_bias.copy(), "passive": D.qfrc_passive.copy(), "actuator": D.qfrc_actuator.copy()}
        ref = s.evaluate(q, v, tau, need_mass=True)
        assert np.array_equal(M, ref["M"]) and np.array_equal(M, s.mass_matrix(q))
        assert np.array_equal(f, ref["f"])
        pub, M_fwd = _public_forward(s, q, v, tau, ctrl)
        assert np.array_equal(M, M_fwd)
        for key, field in (("bias", "qfrc_bias"), ("passive", "qfrc_passive"), ("actuator", "qfrc_actuator")):
            assert np.array_equal(fast[key], ref[key]) and np.array_equal(fast[key], getattr(pub, field)), key
        if s.model.nu:
            assert np.abs(fast["actuator"]).max() > 0  # the actuation stage ran
        Md = s.mass_matrix_dot(q, v)
        with monkeypatch.context() as mp:
            mp.setattr(system_module, "_mass_dot_kernel", None)
            assert np.array_equal(Md, s.mass_matrix_dot(q, v))
        if len(sites):
            A, Ad, g = np.empty((len(sites), s.nv)), np.empty((len(sites), s.nv)), np.empty(len(sites))
            _site_rows_kernel(m, sc, sv, fns, q, v, sites, np.zeros((3, s.nv)), A, Ad, g)
            rA, rAd, rg = s.site_rows([(int(i), int(a)) for i, a, _ in sites], q, v)
            assert np.array_equal(A, rA) and np.array_equal(Ad, rAd) and np.array_equal(g, rg)
            jp = np.zeros((3, s.nv))
            for r, (i, a, b) in enumerate(sites):
                mujoco.mj_jacSite(s.model, pub, jp, None, int(i))
                assert np.array_equal(A[r], jp[a])
                mujoco.mj_jacDot(s.model, pub, jp, None, pub.site_xpos[i], int(b))
                assert np.array_equal(Ad[r], jp[a]) and g[r] == pub.site_xpos[i, a]
    D.ctrl[:] = 0.0


def _probe_force_py(row_p, t, nq, nv, q_p, v_p, M_p, out_p):
    """A batch face reading the dynamics: out = -row[0] M v + row[1] (qfrc_passive - qfrc_bias) (M
    followed by qfrc_bias and qfrc_passive in the buffer, as the kernel lays them out)."""
    row = numba.carray(row_p, (2,), np.float64)
    v, out = numba.carray(v_p, (nv,), np.float64), numba.carray(out_p, (nv,), np.float64)
    buf = numba.carray(M_p, (nv * nv + 2 * nv,), np.float64)
    for i in range(nv):
        acc = 0.0
        for j in range(nv):
            acc += buf[i * nv + j] * v[j]
        out[i] = -row[0] * acc + row[1] * (buf[nv * nv + nv + i] - buf[nv * nv + i])


class _ProbeLaw:
    """A law with a compiled variant that reads M, qfrc_bias and qfrc_passive. Called as ``law(t, s)``
    (``face=False``: the variant disabled) it evaluates the same C function, row by row, on M from
    ``mj_fwdPosition`` / ``mj_fullM`` and the forces from ``mj_fwdVelocity`` through the Python bindings."""

    needs: tuple[str, ...] = ()
    face_reads_dynamics = True
    force = None

    def __init__(self, system: System, face: bool) -> None:
        if _ProbeLaw.force is None:
            _ProbeLaw.force = numba.cfunc(FACE_SIGNATURES["force"])(_probe_force_py).ctypes
        self.m, self.d, self.face, self.nv = system.model, mujoco.MjData(system.model), face, system.nv
        self.row = np.array([0.4, 0.3])
        self.buf = np.zeros(self.nv * (self.nv + 2))
        self.rows = self.row[None, :]

    def __call__(self, t: np.ndarray, s: State) -> np.ndarray:
        return np.array([self.one(float(t[i]), s.q[i], s.v[i]) for i in range(len(s.ids))])

    def one(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        m, d, nv = self.m, self.d, self.nv
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_fullM(m, d, self.buf[: nv * nv].reshape(nv, nv))
        mujoco.mj_fwdVelocity(m, d)
        self.buf[nv * nv : nv * nv + nv] = d.qfrc_bias
        self.buf[nv * nv + nv :] = d.qfrc_passive
        out = np.zeros(nv)
        q, v = np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(v, dtype=float)
        self.force(
            self.row.ctypes.data, t, len(q), nv, q.ctypes.data, v.ctypes.data, self.buf.ctypes.data, out.ctypes.data
        )
        return out

    def start(self, n: int) -> None:
        self.rows = np.tile(self.row, (n, 1))

    def compiled_batch(self):
        return (self.force, *no_switches(), self.rows) if self.face else None


@pytest.mark.parametrize("name", SHIPPED)
def test_rk4_steps_of_a_batch_face_are_the_public_path_bitwise(name, monkeypatch):
    """A few RK4 steps of a law's compiled batch face (the fused kernel: mj_fwdPosition, mj_fullM,
    mj_fwdVelocity for the face, mj_forwardSkip and mj_integratePos per stage, through eqv.mjc) against
    the same force stepped by the numpy stage with the Python bindings (no compiled stage either)."""
    s = _shipped(name)
    q0, v0 = s.initial_state()
    v0 = v0 + 0.2
    kw = dict(t_final=0.1, dt=0.01, q0=q0, v0=v0)
    built = []
    kernel = sim_batch.fused_batch_kernel
    monkeypatch.setattr(sim_batch, "fused_batch_kernel", lambda: built.append(kernel()) or built[-1])
    fast = simulate(s, _ProbeLaw(s, face=True), **kw)
    assert len(built) == 1 and built[0] is not None  # the face stepped the run
    monkeypatch.setattr(sim_batch, "_STAGES", None)  # the numpy stage: mujoco.mj_forwardSkip / mj_integratePos
    slow = simulate(s, _ProbeLaw(s, face=False), **kw)
    assert len(fast["t"]) == len(slow["t"]) == 11
    for key in ("q", "v", "tau"):
        assert np.array_equal(fast[key], slow[key]), key
    assert np.abs(fast["tau"]).max() > 0 and not np.array_equal(fast["q"][0], fast["q"][-1])


# ----------------------------------------------------------------------------- the fallback's results
def test_the_fallback_gives_the_compiled_results(tmp_path, monkeypatch, fresh_check):
    """With a changed prototype in the header every caller takes the public Python API: Mdot, the EQV
    rates, the constrained steps and a batch face's steps are the compiled path's (bitwise where the
    paths share their arithmetic; the compiled EQV algebra to the round-off its tests allow)."""
    from eqv import constraints as cs

    def run():
        out = {}
        three = System("three_link")
        q, v = three.initial_state()
        v = v + 0.3
        F = ef.eigenfactors(three.mass(q))
        rates = dy.eqv_rates(three, q, ef.eqv_velocity(F, three.to_x(v)), F)
        out["rates"] = np.concatenate([rates.eta_dot, rates.C_dot.ravel(), rates.S_dot, rates.Mdot.ravel()])
        out["Mdot"] = three.mass_matrix_dot(q, v)
        mech = System("forked_chain", coords="theta")
        con = cs.Pfaffian(mech)
        model = cs.ConstrainedEQVModel(mech, con, delta="eigen")
        qc, vc = mech.initial_state()
        qs, ys = qc, model.initial(qc, vc)
        compiled = cs._compiled_context(mech, None, con) is not None
        for k in range(20):
            qs, ys = model.step(0.01 * k, qs, ys, 0.01)
        out["constrained"] = np.concatenate([qs, ys])
        rb = System("rigid_body")
        tr = simulate(rb, _ProbeLaw(rb, face=True), t_final=0.1, dt=0.01, q0=rb.initial_state()[0], v0=rb.initial_state()[1] + 0.2)  # fmt: skip
        out["face"] = np.concatenate([tr["q"].ravel(), tr["v"].ravel(), tr["tau"].ravel()])
        return out, compiled

    fast, compiled = run()
    assert compiled and mjc.table() is not None
    old = "MJAPI void mj_fwdPosition(const mjModel* m, mjData* d);"
    _fake_package(
        tmp_path, monkeypatch, library=os.path.basename(LIBRARY),
        edit=lambda t: t.replace(old, "MJAPI void mj_fwdPosition(const mjModel* m, mjData* d, int flags);"),
    )  # fmt: skip
    with pytest.warns(RuntimeWarning, match="mj_fwdPosition"):
        slow, compiled = run()
    assert not compiled and mjc.table() is None and sim_batch._STAGES is None
    for key in ("Mdot", "face"):
        assert np.array_equal(fast[key], slow[key]), key
    for key in ("rates", "constrained"):  # compiled EQV algebra vs numpy's: tests/test_dynamics, test_constraints
        assert np.abs(fast[key] - slow[key]).max() <= 1e-13 * max(1.0, np.abs(slow[key]).max()), key
