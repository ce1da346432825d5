"""EQV testbed: Schaub (1998) novel coordinates on MuJoCo.

Subpackages: :mod:`eqv.attitude` (stereographic attitude coordinates), :mod:`eqv.models`
(the dissertation's MJCF models), :mod:`eqv.system` (the MuJoCo bridge), :mod:`eqv.sim`
(the closed-loop simulation loop and recorder), :mod:`eqv.lab` (the application: studies, runner, CLI, report).
"""

__version__ = "0.1.0"
