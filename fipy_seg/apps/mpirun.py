"""Finding an MPI launcher and a Python that has FiPy's parallel stack, to start runs.

The parallel stack (petsc4py, mpi4py) usually lives in its own environment (see
``scripts/setup-mpi.sh``: Debian's packages in a ``--system-site-packages`` venv), not in the
one the serial tools run in; :func:`launcher` finds it so that tests and the scaling
benchmark can start ``mpirun -np N <python> ...`` from anywhere.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

MPI_PYTHON_ENV = "FIPY_SEG_MPI_PYTHON"
"""Environment variable naming the Python of the parallel environment."""

DEFAULT_VENV = Path(".venv-mpi")
"""Where ``scripts/setup-mpi.sh`` puts the parallel environment (relative to the checkout)."""

_CHECK = "import petsc4py, mpi4py, fipy; petsc4py.init(); from petsc4py import PETSc"


def _has_stack(python: str) -> bool:
    try:
        return subprocess.run([python, "-c", _CHECK], capture_output=True,
                              timeout=120).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def checkout_venv_python() -> Path:
    """``.venv-mpi/bin/python`` of the checkout this package runs from (an editable
    install: fipy_seg/apps/ is two folders below the checkout)."""
    return Path(__file__).resolve().parents[2] / DEFAULT_VENV / "bin" / "python"


def mpi_python(python: str | os.PathLike | None = None) -> str:
    """The Python to run under mpirun: ``python`` if given, else ``$FIPY_SEG_MPI_PYTHON``,
    else this interpreter, else ``.venv-mpi/bin/python`` of the checkout; the first that
    imports petsc4py, mpi4py and FiPy. ``LookupError`` (saying what was tried) if none does."""
    if python is not None:
        candidates = [str(python)]
    else:
        candidates = [c for c in (os.environ.get(MPI_PYTHON_ENV), sys.executable,
                                  str(checkout_venv_python())) if c and Path(c).exists()]
    for candidate in candidates:
        if _has_stack(candidate):
            return candidate
    raise LookupError(f"no Python with petsc4py, mpi4py and FiPy among {candidates}; run "
                      f"scripts/setup-mpi.sh or set {MPI_PYTHON_ENV}")


def launcher(ranks: int, python: str | os.PathLike | None = None) -> tuple[list[str], dict]:
    """Command prefix ``[mpirun, -np, ranks, ..., python]`` and the environment to run it in.

    The environment selects FiPy's PETSc suite (``FIPY_SOLVERS=petsc``) and, for Open MPI
    run as root (containers, CI), allows that explicitly. ``LookupError`` when there is no
    ``mpirun`` on PATH or no parallel Python (:func:`mpi_python`).
    """
    if isinstance(ranks, bool) or int(ranks) != ranks or ranks < 1:
        raise ValueError(f"ranks must be an integer >= 1, got {ranks!r}")
    mpirun = shutil.which("mpirun")
    if mpirun is None:
        raise LookupError("no mpirun on PATH; run scripts/setup-mpi.sh")
    python = mpi_python(python)
    env = dict(os.environ, FIPY_SOLVERS="petsc")
    command = [mpirun, "-np", str(int(ranks))]
    version = subprocess.run([mpirun, "--version"], capture_output=True, text=True).stdout
    if "Open MPI" in version or "OpenRTE" in version:
        # More ranks than cores would otherwise be refused; root needs explicit consent.
        command.append("--oversubscribe")
        if os.geteuid() == 0:
            env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    return command + [python], env
