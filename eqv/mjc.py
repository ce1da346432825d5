"""libmujoco's C functions through ctypes, for compiled (numba) kernels that call MuJoCo without a
Python round trip: a kernel takes them as arguments, typed by their C signatures, so numba caches it
on disk (a ctypes function referenced as a global would be an address baked into the code).

Pointers are passed as integers (``MjModel._address``, ``MjData._address``, ``array.ctypes.data``).
"""

from __future__ import annotations

import ctypes
import functools
import os
from typing import Any

import mujoco
import numpy as np

_P, _I, _D = ctypes.c_void_p, ctypes.c_int, ctypes.c_double

#: name -> argument types (every function returns void).
SIGNATURES: dict[str, list[Any]] = {
    "mj_forwardSkip": [_P, _P, _I, _I],  # (m, d, skipstage, skipsensor)
    "mj_integratePos": [_P, _P, _P, _D],  # (m, qpos, qvel, dt)
    "mj_fwdPosition": [_P, _P],
    "mj_fullM": [_P, _P, _P],  # MuJoCo 4: (m, d, dst)
    "mj_kinematics": [_P, _P],
    "mj_comPos": [_P, _P],
    "mj_tendon": [_P, _P],
    "mj_makeM": [_P, _P],
    "mj_transmission": [_P, _P],
    "mj_fwdVelocity": [_P, _P],
    "mj_fwdActuation": [_P, _P],
    "mj_comVel": [_P, _P],
    "mj_jacSite": [_P, _P, _P, _P, _I],  # (m, d, jacp, jacr, site)
    "mj_jacDot": [_P, _P, _P, _P, _P, _I],  # (m, d, jacp, jacr, point, body)
}
#: Index of each function in :func:`table` (compile-time constants in the kernels that use the table).
IX = {name: i for i, name in enumerate(SIGNATURES)}
INTEGRATE_POS, KINEMATICS, COM_POS, TENDON, MAKE_M, FULL_M = (
    IX[k] for k in ("mj_integratePos", "mj_kinematics", "mj_comPos", "mj_tendon", "mj_makeM", "mj_fullM")
)
TRANSMISSION, FWD_VELOCITY, FWD_ACTUATION, COM_VEL, JAC_SITE, JAC_DOT = (
    IX[k] for k in ("mj_transmission", "mj_fwdVelocity", "mj_fwdActuation", "mj_comVel", "mj_jacSite", "mj_jacDot")
)
FORWARD_SKIP, FWD_POSITION = IX["mj_forwardSkip"], IX["mj_fwdPosition"]


@functools.lru_cache(maxsize=1)
def _library() -> Any:
    folder = os.path.dirname(mujoco.__file__)
    names = [n for n in os.listdir(folder) if n.startswith("libmujoco") and (".so" in n or n.endswith(".dylib"))]
    for name in sorted(names, key=len, reverse=True):
        try:
            lib = ctypes.CDLL(os.path.join(folder, name))
            for fn in SIGNATURES:
                getattr(lib, fn)
        except (OSError, AttributeError):
            continue
        return lib
    return None


@functools.lru_cache(maxsize=None)
def functions(*names: str) -> tuple[Any, ...] | None:
    """The named functions of libmujoco (keys of :data:`SIGNATURES`) as ctypes functions, or None where
    the library is not found."""
    lib = _library()
    if lib is None:  # pragma: no cover
        return None
    out = []
    for name in names:
        fn = getattr(lib, name)
        fn.argtypes = SIGNATURES[name]
        fn.restype = None
        out.append(fn)
    return tuple(out)


def address(fn: Any) -> int:
    """The address of a ctypes function (a libmujoco function, or a ``numba.cfunc``'s ``.ctypes``)."""
    return int(ctypes.cast(fn, ctypes.c_void_p).value or 0)


@functools.lru_cache(maxsize=1)
def _table() -> np.ndarray | None:
    found = functions(*SIGNATURES)
    return None if found is None else np.array([address(f) for f in found], dtype=np.int64)


def table() -> np.ndarray | None:
    """Every function of :data:`SIGNATURES` by address, in its order (:data:`IX`), as an int64 array:
    one argument for a kernel that calls many of them (None where the library is not found)."""
    return _table()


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


def _pointer_intrinsic() -> Any:
    """A numba intrinsic ``f64_pointer(addr)``: the int64 address as a ``float64*`` (for ``numba.carray``)."""
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    def f64_pointer(typingctx: Any, addr: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, llargs: Any) -> Any:
            return builder.inttoptr(llargs[0], ir.DoubleType().as_pointer())

        return types.CPointer(types.float64)(addr), codegen

    return intrinsic(f64_pointer)


def _doubles_py(addr: int, n: int) -> Any:
    """The n doubles at ``addr`` as a 1-D array (a view, in compiled code)."""
    return _numba.carray(f64_pointer(addr), (n,))


try:
    import numba as _numba  # (the callers are numba intrinsics)

    f64_pointer = _pointer_intrinsic()
    doubles = _numba.njit(cache=True, inline="always")(_doubles_py)

    call_pp = _caller("v", "pp")  # (m, d): mj_kinematics, mj_comPos, mj_tendon, mj_makeM, mj_fwdPosition
    call_ppp = _caller("v", "ppp")  # mj_fullM(m, d, dst)
    call_ppii = _caller("v", "ppii")  # mj_forwardSkip(m, d, skipstage, skipsensor)
    call_pppd = _caller("v", "pppd")  # mj_integratePos(m, qpos, qvel, dt)
    call_ppppi = _caller("v", "ppppi")  # mj_jacSite(m, d, jacp, jacr, site)
    call_pppppi = _caller("v", "pppppi")  # mj_jacDot(m, d, jacp, jacr, point, body)
    call_force = _caller("v", "pdllpppp")  # a batch face's force(row, t, nq, nv, q, v, M, out)
    call_switch = _caller("l", "pllppp")  # switch(row, nq, nv, q, v, out) -> m
    call_select = _caller("v", "pllpp")  # select(row, nq, nv, q, v)
except ImportError:  # pragma: no cover
    pass
