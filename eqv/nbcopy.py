"""Element copies for compiled (numba) kernels: ``copy1(dst, src)`` is ``dst[:] = src`` for 1-D arrays,
``copy2`` for 2-D ones (any layouts: views, transposes), the same values by a plain loop.

Why not the slice assignment: numba lowers every array-from-array ``dst[...] = src`` with a run-time
shape check whose error message formats both shapes (``raise_with_shape_context``), and that formatting
pulls numba's unicode machinery (``str(int)``, concatenation, ``join``) into the kernel: about 5 CPU-s of
compilation the first time per process and shape rank, and then ~0.3 s more in every kernel linking it,
whose optimiser runs over that code again (measured with numba 0.68, issue 25). The kernels build their
shapes themselves, so the check has nothing to catch there; a loop copies the same bits.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _copy1_py(dst: np.ndarray, src: np.ndarray) -> None:
    """``dst[:] = src`` for 1-D arrays of the same length."""
    for i in range(src.shape[0]):
        dst[i] = src[i]


def _copy2_py(dst: np.ndarray, src: np.ndarray) -> None:
    """``dst[:, :] = src`` for 2-D arrays of the same shape."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[i, j] = src[i, j]


copy1: Any
copy2: Any
try:
    import numba as _numba

    copy1 = _numba.njit(cache=True, nogil=True)(_copy1_py)
    copy2 = _numba.njit(cache=True, nogil=True)(_copy2_py)
except ImportError:  # pragma: no cover  (no numba: the kernels are not compiled either)
    copy1, copy2 = _copy1_py, _copy2_py
