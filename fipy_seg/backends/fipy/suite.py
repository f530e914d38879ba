"""The one place fipy_seg imports FiPy, choosing its solver suite first.

FiPy picks its suite when first imported, and on its own takes PETSc whenever petsc4py is
importable, so merely installing the parallel stack would change serial runs. Here, unless
the user has chosen (``FIPY_SOLVERS``, a ``--petsc``/``--trilinos``/``--scipy`` flag, or
FiPy imported before fipy_seg), serial runs get SciPy and runs under ``mpirun`` with more
than one rank get PETSc. The environment is restored afterwards, so child processes (MPI
jobs started from here, sweep workers) choose for themselves.
"""

from __future__ import annotations

import os
import sys

from fipy_seg.backends.fipy.parallel import launched_ranks

_SUITE_FLAGS = ("--petsc", "--trilinos", "--scipy", "--pysparse", "--pyamg", "--pyamgx")


def _default_suite() -> str | None:
    """The suite to ask FiPy for, or None to leave FiPy's own choice alone."""
    if ("fipy" in sys.modules or "FIPY_SOLVERS" in os.environ
            or any(arg.lower() in _SUITE_FLAGS for arg in getattr(sys, "argv", []))):
        return None
    return "petsc" if launched_ranks() > 1 else "scipy"


_suite = _default_suite()
if _suite is not None:
    os.environ["FIPY_SOLVERS"] = _suite
try:
    import fipy as fp  # noqa: E402
finally:
    if _suite is not None:
        del os.environ["FIPY_SOLVERS"]


def solver_suite() -> str:
    """The FiPy solver suite in use (``scipy``, ``petsc``, ``trilinos``, ...)."""
    return str(fp.solvers.solver_suite)


__all__ = ["fp", "solver_suite"]
