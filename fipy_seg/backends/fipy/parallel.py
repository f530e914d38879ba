"""Where this process stands in an MPI run of FiPy's parallel solvers.

FiPy chooses its solver suite when it is first imported, from ``FIPY_SOLVERS`` or a
``--petsc``/``--trilinos`` flag on the command line; with PETSc or Trilinos under
``mpirun -np N`` its meshes are partitioned across the N ranks (Grid2D and CylindricalGrid2D
split along their second axis, z for the layer geometries). The transient solvers then run
partitioned, gather the fields on every rank, and only the root rank writes files. With the
SciPy suite (the default) everything here reports a single rank. None of these functions
imports FiPy: before FiPy is imported (a numpy-only run) the process counts as serial.
"""

from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Iterator
from contextlib import contextmanager


MPI_SIZE_VARIABLES = ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "MPI_LOCALNRANKS")
"""Where the MPI launchers (Open MPI, MPICH/Hydra, and the like) give a process the size of
its run."""


def launched_ranks() -> int:
    """The number of ranks this process was launched among by ``mpirun``, from the
    launcher's environment (:data:`MPI_SIZE_VARIABLES`): known before FiPy is imported, 1
    outside an MPI launch."""
    return max(int(os.environ.get(name) or 1) for name in MPI_SIZE_VARIABLES)


def _comm():
    fipy = sys.modules.get("fipy")
    return None if fipy is None else fipy.tools.parallelComm


def ranks() -> int:
    """Number of MPI ranks FiPy runs on (1 when serial or before FiPy is imported)."""
    comm = _comm()
    return 1 if comm is None else int(comm.Nproc)


def rank() -> int:
    """This process's rank (0 when serial or before FiPy is imported)."""
    comm = _comm()
    return 0 if comm is None else int(comm.procID)


def is_root() -> bool:
    """True on the rank that writes files and prints (always, when serial)."""
    return rank() == 0


def collect_solver_garbage() -> None:
    """Destroy the PETSc objects Python has let go of, on every rank together (collective).

    petsc4py defers destroying objects whose Python references die, and destroys them at
    exit in a collective clean-up; if the ranks reach exit having made different objects
    (the root writing files, say) that clean-up deadlocks. Calling this where the ranks are
    in step, after a solve, leaves nothing for it. A no-op on other suites.
    """
    fipy = sys.modules.get("fipy")
    if fipy is None or fipy.solvers.solver_suite != "petsc":
        return
    import gc

    from petsc4py import PETSc

    gc.collect()
    PETSc.garbage_cleanup()


@contextmanager
def abort_on_error() -> Iterator[None]:
    """On an exception in one rank of a multi-rank run, print it and abort every rank.

    Without this the other ranks wait forever in their next collective call. Serial runs
    just raise.
    """
    try:
        yield
    except BaseException:
        if ranks() == 1:
            raise
        from mpi4py import MPI

        traceback.print_exc()
        sys.stderr.flush()
        MPI.COMM_WORLD.Abort(1)
