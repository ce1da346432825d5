"""libmujoco's C functions for compiled (numba) kernels that call MuJoCo without a Python round trip.

A kernel takes the functions as arguments (their addresses, :func:`table`), typed by their C signatures,
so numba caches it on disk (a ctypes function referenced as a global would be an address baked into the
code). This is the one module of the project that reaches below MuJoCo's public Python API; each such use
is here, and each is checked before the fast path is used:

- **The library file** (:func:`library_path`): exactly ``libmujoco.so.<mujoco.__version__>`` in the
  mujoco package folder (``libmujoco.<version>.dylib`` on macOS, ``mujoco.dll`` on Windows), the file
  the bindings are linked against; nothing is searched for. Its ``mj_version()`` must equal the
  bindings' and the installed header's ``mjVERSION_HEADER``.
- **The prototypes**: every function of :data:`SIGNATURES` (and ``mj_version``, called to check the
  version) is checked against the installed ``mujoco/include/mujoco/mujoco.h`` at first use: return
  type void, and the argument kinds (any pointer or array: pointer; ``int``; ``mjtNum``: double).
- **The pointers** of ``MjModel`` / ``MjData`` (the private ``_address``): :func:`model_pointer`,
  :func:`data_pointer`, which check what they return.

If the library or the header is missing, or a check fails, :func:`table` and :func:`functions` return
None, one one-line :class:`RuntimeWarning` says why (:func:`unavailable` returns it), and every caller
takes its path through the public Python API (the same MuJoCo functions, so the same numbers).

The kernels call MuJoCo's composite functions only (``mj_fwdPosition``, ``mj_fwdVelocity``,
``mj_fwdActuation``, ``mj_forwardSkip``, then ``mj_fullM``, ``mj_jacSite``, ``mj_jacDot``,
``mj_integratePos``, ``mj_subtreeVel``, ``mj_energyVel``), as the public path does: never a replay of
their internal steps.
"""

from __future__ import annotations

import ctypes
import functools
import os
import re
import sys
import warnings
from typing import Any

import mujoco
import numpy as np

from eqv.errors import InputTypeError

_P, _I, _D = ctypes.c_void_p, ctypes.c_int, ctypes.c_double

#: name -> argument types (every function returns void), as the kernels call them.
SIGNATURES: dict[str, list[Any]] = {
    "mj_forwardSkip": [_P, _P, _I, _I],  # (m, d, skipstage, skipsensor)
    "mj_integratePos": [_P, _P, _P, _D],  # (m, qpos, qvel, dt)
    "mj_fwdPosition": [_P, _P],  # (m, d)
    "mj_fullM": [_P, _P, _P],  # MuJoCo 4: (m, d, dst)
    "mj_fwdVelocity": [_P, _P],  # (m, d)
    "mj_fwdActuation": [_P, _P],  # (m, d)
    "mj_jacSite": [_P, _P, _P, _P, _I],  # (m, d, jacp, jacr, site)
    "mj_jacDot": [_P, _P, _P, _P, _P, _I],  # (m, d, jacp, jacr, point, body)
    "mj_subtreeVel": [_P, _P],  # (m, d)
    "mj_energyVel": [_P, _P],  # (m, d)
}
#: Index of each function in :func:`table` (compile-time constants in the kernels that use the table).
#: Reordering them changes compiled code: numba's disk cache of a kernel is keyed on its own file only,
#: so kernels elsewhere that use the indices or call one that does (eqv/system.py's, called from
#: eqv/constraints.py and eqv/dynamics.py) must be recompiled (edit their files or clear __pycache__).
IX = {name: i for i, name in enumerate(SIGNATURES)}
FORWARD_SKIP, INTEGRATE_POS, FWD_POSITION, FULL_M = (
    IX[k] for k in ("mj_forwardSkip", "mj_integratePos", "mj_fwdPosition", "mj_fullM")
)
FWD_VELOCITY, FWD_ACTUATION, JAC_SITE, JAC_DOT = (
    IX[k] for k in ("mj_fwdVelocity", "mj_fwdActuation", "mj_jacSite", "mj_jacDot")
)
SUBTREE_VEL, ENERGY_VEL = (IX[k] for k in ("mj_subtreeVel", "mj_energyVel"))

#: The leading members of the C structs that :func:`model_pointer` / :func:`data_pointer` read back
#: (checked in the installed headers at first use; ``mjtSize`` is int64_t).
_LEADING = {
    ("mjmodel.h", "mjModel_"): ("mjtSize nq", "mjtSize nv"),
    ("mjdata.h", "mjData_"): ("mjtSize narena", "mjtSize nbuffer"),
}


# ----------------------------------------------------------------------------- the files
def package_folder() -> str:
    """The installed mujoco package's folder."""
    return os.path.dirname(mujoco.__file__)


def library_path() -> str:
    """The C library of the installed MuJoCo version: ``libmujoco.so.<mujoco.__version__>`` in the
    package folder (the file the bindings link, by its versioned name), ``libmujoco.<version>.dylib``
    on macOS, ``mujoco.dll`` on Windows."""
    version = mujoco.__version__
    if sys.platform == "darwin":
        name = f"libmujoco.{version}.dylib"
    elif sys.platform == "win32":
        name = "mujoco.dll"
    else:
        name = f"libmujoco.so.{version}"
    return os.path.join(package_folder(), name)


def header_path() -> str:
    """The installed ``mujoco.h`` (shipped in the wheel, next to ``mjmodel.h``, ``mjdata.h``, ``mjtype.h``)."""
    return os.path.join(package_folder(), "include", "mujoco", "mujoco.h")


# ----------------------------------------------------------------------------- the header's prototypes
def _strip(text: str) -> str:
    """C text without comments and preprocessor lines."""
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    text = re.sub(r"//[^\n]*", " ", text)
    return "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))


def _split_declaration(decl: str) -> tuple[str, str, str] | None:
    """(return type, name, parameter list) of a C function declaration (attribute macros after the
    parameter list, e.g. ``mjPRINTFLIKE(1, 2)``, dropped), or None."""
    found = re.match(r"(.+?)\b(\w+) ?\(", decl)
    if found is None:
        return None
    depth, start = 0, found.end()
    for k in range(start, len(decl)):
        depth += (decl[k] == "(") - (decl[k] == ")")
        if depth < 0:
            return found.group(1), found.group(2), decl[start:k]
    return None


def prototypes(text: str) -> dict[str, str]:
    """name -> declaration (whitespace collapsed, ``MJAPI`` and ``;`` dropped) of every ``MJAPI``
    function declared in the C header text ``text``."""
    out = {}
    for chunk in _strip(text).split(";"):
        decl = " ".join(chunk.split())
        k = decl.find("MJAPI ")
        if k < 0:
            continue
        decl = decl[k + len("MJAPI ") :]
        parts = _split_declaration(decl)
        if parts is not None:
            out[parts[1]] = decl
    return out


def _scalar_types() -> dict[str, Any]:
    """C scalar type names -> ctypes types (``mjtNum`` as the installed build defines it)."""
    num = _D if np.dtype(getattr(mujoco, "MJTNUM_DTYPE", np.float64)).itemsize == 8 else ctypes.c_float
    return {
        "void": None,
        "int": _I,
        "unsigned int": ctypes.c_uint,
        "mjtNum": num,
        "double": _D,
        "float": ctypes.c_float,
        "char": ctypes.c_char,
        "mjtByte": ctypes.c_ubyte,
        "size_t": ctypes.c_size_t,
        "mjtSize": ctypes.c_int64,
        "int64_t": ctypes.c_int64,
    }


def _ctype(text: str, named: bool, scalars: dict[str, Any]) -> Any:
    """The ctypes type of a C type (``named``: a parameter, its last word its name): any pointer or
    array is a pointer; a scalar type not in ``scalars`` stays its text (so it matches nothing)."""
    t = " ".join(re.sub(r"\bconst\b", " ", text).split())
    if "*" in t or "[" in t or "(" in t:
        return _P
    words = t.split()
    if named and len(words) > 1:
        words = words[:-1]
    base = " ".join(words)
    return scalars.get(base, base)


def signature(decl: str) -> tuple[Any, list[Any]]:
    """(return type, argument types) as ctypes types of a declaration of :func:`prototypes`."""
    parts = _split_declaration(decl)
    if parts is None:
        raise ValueError(f"not a C function declaration: {decl!r}")
    ret, _, plist = parts
    scalars = _scalar_types()
    params, depth, cur = [], 0, ""
    for ch in plist:
        if ch == "," and depth == 0:
            params.append(cur)
            cur = ""
            continue
        depth += (ch == "(") - (ch == ")")
        cur += ch
    params.append(cur)
    params = [p.strip() for p in params]
    if params in ([""], ["void"]):
        params = []
    return _ctype(ret, False, scalars), [_ctype(p, True, scalars) for p in params]


def _kinds(types: list[Any]) -> str:
    names = {_P: "pointer", _I: "int", _D: "double"}
    return ", ".join(names.get(t, getattr(t, "__name__", str(t))) for t in types)


# ----------------------------------------------------------------------------- the first-use check
class _Unavailable(Exception):
    """Why the compiled path cannot call libmujoco (one line)."""


def _read(path: str) -> str:
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return f.read()
    except OSError as exc:
        raise _Unavailable(f"cannot read {path} ({exc.strerror or exc})") from None


def _check_prototypes(header: str, wanted: dict[str, tuple[Any, list[Any]]]) -> None:
    found = prototypes(_read(header))
    for name, (ret, args) in wanted.items():
        decl = found.get(name)
        if decl is None:
            raise _Unavailable(f"{name} is not declared in {header}")
        if signature(decl) != (ret, args):
            raise _Unavailable(
                f"{header} declares `{decl}`, not the {ret or 'void'} {name}({_kinds(args)}) it is called as"
            )


def _check_layout(folder: str) -> None:
    """The struct members :func:`model_pointer` / :func:`data_pointer` read back are where they read them."""
    if not re.search(r"\btypedef\s+int64_t\s+mjtSize\s*;", _strip(_read(os.path.join(folder, "mjtype.h")))):
        raise _Unavailable(f"mjtSize is not int64_t in {os.path.join(folder, 'mjtype.h')}")
    for (file, struct), lead in _LEADING.items():
        path = os.path.join(folder, file)
        parts = _strip(_read(path)).split(f"struct {struct} {{", 1)
        members = tuple(" ".join(m.split()) for m in parts[-1].split(";")[: len(lead)]) if len(parts) == 2 else ()
        if members != lead:
            raise _Unavailable(f"struct {struct} in {path} does not begin with {'; '.join(lead)}")


def _open_checked() -> Any:
    """The checked library (:func:`library_path`), or :class:`_Unavailable` with the reason."""
    if np.dtype(getattr(mujoco, "MJTNUM_DTYPE", np.float64)).itemsize != 8:
        raise _Unavailable("this MuJoCo build's mjtNum is not double")
    header = header_path()
    want: dict[str, tuple[Any, list[Any]]] = {name: (None, args) for name, args in SIGNATURES.items()}
    want["mj_version"] = (_I, [])
    _check_prototypes(header, want)
    _check_layout(os.path.dirname(header))
    stated = re.search(r"#define\s+mjVERSION_HEADER\s+(\d+)", _read(header))
    if stated is None or int(stated.group(1)) != mujoco.mj_version():
        raise _Unavailable(f"{header} is not the header of the bindings' MuJoCo {mujoco.mj_version()}")
    path = library_path()
    if not os.path.isfile(path):
        raise _Unavailable(f"{path} not found")
    try:
        lib = ctypes.CDLL(path)
        version = lib.mj_version
        for name in SIGNATURES:
            getattr(lib, name)
    except (OSError, AttributeError) as exc:
        raise _Unavailable(f"cannot use {path} ({exc})") from None
    version.restype, version.argtypes = _I, []
    if version() != mujoco.mj_version():
        raise _Unavailable(f"{path} is MuJoCo {version()}, the bindings {mujoco.mj_version()}")
    return lib


@functools.lru_cache(maxsize=1)
def _library() -> tuple[Any, str | None]:
    """(the checked library, None) or (None, why not); the reason is warned once."""
    try:
        return _open_checked(), None
    except _Unavailable as exc:
        reason = str(exc)
    warnings.warn(f"eqv.mjc: {reason}; MuJoCo is called through its Python API instead", RuntimeWarning, stacklevel=4)
    return None, reason


def unavailable() -> str | None:
    """Why the compiled path cannot call libmujoco (the first-use check's one-line reason), or None."""
    return _library()[1]


def reset() -> None:
    """Forget the first-use check (for tests that change what it reads); it runs again at the next use."""
    _library.cache_clear()
    functions.cache_clear()
    _table.cache_clear()


@functools.lru_cache(maxsize=None)
def functions(*names: str) -> tuple[Any, ...] | None:
    """The named functions of libmujoco (keys of :data:`SIGNATURES`) as ctypes functions, or None where
    the first-use check failed."""
    lib = _library()[0]
    if lib is None:
        return None
    out = []
    for name in names:
        fn = getattr(lib, name)
        fn.argtypes = SIGNATURES[name]
        fn.restype = None
        out.append(fn)
    return tuple(out)


def internal_function(name: str, argtypes: list[Any], restype: Any = None) -> Any:
    """A function libmujoco exports without declaring it in ``mujoco.h`` (MuJoCo-internal, e.g.
    ``mju_derivExpmap``), from the same checked library, typed (argtypes, restype) as the caller says:
    for tests that hold the project's re-implementation of it to MuJoCo's. There is no installed
    prototype to check it against, so the kernels never call one; None where the first-use check
    failed or the library does not export ``name``."""
    lib = _library()[0]
    fn = None if lib is None else getattr(lib, name, None)
    if fn is not None:
        fn.argtypes, fn.restype = list(argtypes), restype
    return fn


def address(fn: Any) -> int:
    """The address of a ctypes function (a libmujoco function, or a ``numba.cfunc``'s ``.ctypes``)."""
    return int(ctypes.cast(fn, ctypes.c_void_p).value or 0)


@functools.lru_cache(maxsize=1)
def _table() -> np.ndarray | None:
    found = functions(*SIGNATURES)
    return None if found is None else np.array([address(f) for f in found], dtype=np.int64)


def table() -> np.ndarray | None:
    """Every function of :data:`SIGNATURES` by address, in its order (:data:`IX`), as an int64 array:
    one argument for a kernel that calls many of them. None where the first-use check failed (then
    the caller takes the public Python API)."""
    return _table()


# ----------------------------------------------------------------------------- the structs' addresses
def _pointer(obj: Any, cls: type, fields: tuple[str, str]) -> int:
    if not isinstance(obj, cls):
        raise InputTypeError(f"expected a {cls.__name__}, got {type(obj).__name__}")
    why = unavailable()
    if why is not None:
        raise RuntimeError(f"libmujoco is not used ({why})")
    addr = getattr(obj, "_address", None)
    if not isinstance(addr, int) or addr <= 0:
        raise RuntimeError(f"{cls.__name__}._address is {addr!r}, not the address of its C struct")
    read = (ctypes.c_int64.from_address(addr).value, ctypes.c_int64.from_address(addr + 8).value)
    if read != tuple(int(getattr(obj, f)) for f in fields):
        raise RuntimeError(f"{cls.__name__}._address does not point at its C struct ({fields} read as {read})")
    return addr


def model_pointer(m: mujoco.MjModel) -> int:
    """The address of the C ``mjModel`` behind ``m``, for a compiled kernel's libmujoco calls.

    Why the private attribute: the bindings have no public accessor for an ``MjModel``'s ``mjModel*``
    and a kernel calling libmujoco needs one; ``MjModel._address`` is it (MuJoCo's own bindings tests
    check it). What checks it: only after the first-use check passed (else RuntimeError), a positive
    int, and the struct's leading members (``mjtSize nq, nv``, their place checked in the installed
    ``mjmodel.h``) read back at the address equal ``m.nq``, ``m.nv`` (else RuntimeError). Valid while
    ``m`` lives; ``tests/test_mjc.py`` holds the calls through it to the public path bit for bit.
    """
    return _pointer(m, mujoco.MjModel, ("nq", "nv"))


def data_pointer(d: mujoco.MjData) -> int:
    """The address of the C ``mjData`` behind ``d``, for a compiled kernel's libmujoco calls.

    Why the private attribute: as for :func:`model_pointer`, ``MjData._address`` is the only way to the
    ``mjData*``. What checks it: only after the first-use check passed, a positive int, and the leading
    members (``mjtSize narena, nbuffer``, checked in the installed ``mjdata.h``) read back at the address
    equal ``d.narena``, ``d.nbuffer`` (else RuntimeError). Valid while ``d`` lives.
    """
    return _pointer(d, mujoco.MjData, ("narena", "nbuffer"))


# ----------------------------------------------------------------------------- calls from compiled code
def _caller(ret: str, params: str) -> Any:
    """A numba intrinsic ``call(addr, *args)`` that calls the C function at ``addr`` with arguments of the
    kinds ``params`` (p: pointer, passed as an integer; i: int; l: int64; d: double), returning void
    (``ret`` = "v") or int64 ("l"). The address is a run-time value, so a kernel using it is cached."""
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    ll = {"i": ir.IntType(32), "l": ir.IntType(64), "d": ir.DoubleType()}
    nb = {"i": types.int32, "l": types.int64, "d": types.float64}

    def typer(typingctx: Any, addr: Any, *args: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, llargs: Any) -> Any:
            i8p = ir.IntType(8).as_pointer()
            fnty = ir.FunctionType(
                ir.VoidType() if ret == "v" else ir.IntType(64), [i8p if k == "p" else ll[k] for k in params]
            )
            fn = builder.inttoptr(llargs[0], fnty.as_pointer())
            vals = [
                builder.inttoptr(v, i8p) if k == "p" else context.cast(builder, v, t, nb[k])
                for k, v, t in zip(params, llargs[1:], signature.args[1:])
            ]
            out = builder.call(fn, vals)
            return context.get_dummy_value() if ret == "v" else out

        return (types.void if ret == "v" else types.int64)(addr, *args), codegen

    names = ", ".join(f"a{k}" for k in range(len(params)))
    scope: dict[str, Any] = {"typer": typer}
    exec(f"def call(typingctx, addr, {names}):\n    return typer(typingctx, addr, {names})", scope)  # fixed arity
    return intrinsic(scope["call"])


def _pointer_intrinsic(dtype: str) -> Any:
    """A numba intrinsic ``<dtype>_pointer(addr)``: the int64 address as a ``float64*`` or ``int64*`` (for
    ``numba.carray``)."""
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    nb, ll = {"f64": (types.float64, ir.DoubleType()), "i64": (types.int64, ir.IntType(64))}[dtype]

    def pointer(typingctx: Any, addr: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, llargs: Any) -> Any:
            return builder.inttoptr(llargs[0], ll.as_pointer())

        return types.CPointer(nb)(addr), codegen

    pointer.__name__ = pointer.__qualname__ = f"{dtype}_pointer"
    return intrinsic(pointer)


def _doubles_py(addr: int, n: int) -> Any:
    """The n doubles at ``addr`` as a 1-D array (a view, in compiled code)."""
    return _numba.carray(f64_pointer(addr), (n,))


try:
    import numba as _numba  # (the callers are numba intrinsics)

    f64_pointer = _pointer_intrinsic("f64")
    i64_pointer = _pointer_intrinsic("i64")
    doubles = _numba.njit(cache=True, inline="always")(_doubles_py)

    call_pp = _caller("v", "pp")  # (m, d): mj_fwdPosition, mj_fwdVelocity, mj_fwdActuation
    call_ppp = _caller("v", "ppp")  # mj_fullM(m, d, dst)
    call_ppii = _caller("v", "ppii")  # mj_forwardSkip(m, d, skipstage, skipsensor)
    call_pppd = _caller("v", "pppd")  # mj_integratePos(m, qpos, qvel, dt)
    call_ppppi = _caller("v", "ppppi")  # mj_jacSite(m, d, jacp, jacr, site)
    call_pppppi = _caller("v", "pppppi")  # mj_jacDot(m, d, jacp, jacr, point, body)
    call_force = _caller("v", "pdllpppp")  # a batch face's force(row, t, nq, nv, q, v, M, out)
    call_switch = _caller("l", "pllppp")  # switch(row, nq, nv, q, v, out) -> m
    call_select = _caller("v", "pllpp")  # select(row, nq, nv, q, v)
    call_pdppl = _caller("l", "pdppl")  # a constrained model's z-dot(block, t, z, out, nh) -> code
except ImportError:  # pragma: no cover
    pass
