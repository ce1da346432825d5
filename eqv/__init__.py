"""EQV testbed: Schaub (1998) novel coordinates on MuJoCo.

Subpackages: :mod:`eqv.attitude` (stereographic attitude coordinates), :mod:`eqv.models`
(the dissertation's MJCF models), :mod:`eqv.system` (the MuJoCo bridge), :mod:`eqv.sim`
(the closed-loop simulation loop and recorder: a package, one module per concept, listed in its
docstring), :mod:`eqv.lab` (the application: studies, runner, CLI, report).
"""

import os as _os

# Every matrix here is small (n <= ~100): one BLAS thread is fastest, and OpenBLAS's own threads contend on a
# shared 2-core machine (eigh of a 27x27 M: 0.23 ms on one thread, 16 ms on two under load). Effective when
# eqv is imported before numpy (the ``eqv`` command); an explicit setting is kept.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
