"""The application: registered studies, the runner, ``eqv check``, the report and the ``eqv`` command.

Nothing in the library (:mod:`eqv` outside this package) imports from here; ``tests/test_layering.py``
enforces it.
"""
