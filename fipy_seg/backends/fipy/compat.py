"""The private parts of FiPy's meshes that fipy_seg relies on, in one place.

FiPy 4.0 exposes face areas and the cells a rank owns under MPI only through underscored
attributes, its convection terms of a vector variable need two of their methods replaced
(:class:`VectorCentralConvectionTerm`), and a term coupling cells that share no face builds
FiPy's matrix itself (:class:`CellBlockTerm`). Everything that relies on them is here, so a
FiPy release that changes them needs edits here only (the pin in pyproject.toml,
fipy >= 4.0, < 4.1, keeps them stable).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from fipy_seg.backends.fipy.suite import fp

# after the suite: importing any part of FiPy first would fix its solver suite
from fipy.terms.faceTerm import FaceTerm  # noqa: E402
from fipy.terms.nonDiffusionTerm import _NonDiffusionTerm  # noqa: E402


def face_areas(mesh) -> NDArray:
    """Area of every face (per radian on cylindrical grids)."""
    return np.asarray(mesh._faceAreas)


def global_overlapping_cells(mesh) -> NDArray:
    """Global ids of the cells this rank holds, ghosts included, in local order."""
    return np.asarray(mesh._globalOverlappingCellIDs)


def local_owned_cells(mesh) -> NDArray:
    """Local ids of the cells this rank owns (no ghosts)."""
    return np.asarray(mesh._localNonOverlappingCellIDs)


def residual_vector(equation, var, dt: float, solver) -> NDArray:
    """``equation.justResidualVector(var=var, dt=dt, solver=solver)`` in the solver suite's
    local form, leaving ``solver`` clean for the next sweep.

    FiPy 4.0's PETSc and Trilinos solvers build the vectors of x and b once per linear
    system (``globalVectors``) and free them in ``_cleanup`` after a solve only; after a
    residual they would stay, and the next sweep with the same solver would solve with
    the residual's right-hand side and starting values (under MPI, the first stage after
    every residual went wrong that way). The SciPy solvers keep nothing (``_cleanup`` is
    a no-op).
    """
    vector = np.array(equation.justResidualVector(var=var, dt=dt, solver=solver))
    solver._cleanup()
    return vector


class VectorCentralConvectionTerm(fp.CentralDifferenceConvectionTerm):
    """FiPy's central-difference convection term for a vector ``CellVariable``
    (``elementshape=(n,)``) whose coefficient couples the components: a ``FaceVariable``
    of ``elementshape=(dim, n, n)``, entry [:, i, j] the face velocity that carries
    component j in equation i.

    FiPy 4.0 builds such a term but projects the coefficient on the faces by broadcasting
    (dim, n, n, faces) against (dim, faces), which fails for dim = 2, and its boundary
    constraint part (unused here: no constrained faces) broadcasts the gradient of a vector
    variable against the face normals the same way. This term projects with an explicit
    (dim, 1, 1, faces) factor, keeps FiPy's central weights (1/2) and builds FiPy's
    interior-face matrix only; exterior faces carry no flux, as for the scalar terms.
    """

    def _calcGeomCoeff(self, var):
        # an operator variable of the coefficient, so that FiPy recomputes it whenever the
        # coefficient is set
        proj = np.asarray(var.mesh._orientedAreaProjections)
        factor = fp.FaceVariable(mesh=var.mesh, elementshape=(proj.shape[0], 1, 1),
                                 value=proj[:, None, None, :])
        return (self.coeff * factor).sum(0)

    def _getWeight(self, var, transientGeomCoeff=None, diffusionGeomCoeff=None):
        return {"implicit": {"cell 1 diag": 0.5, "cell 1 offdiag": 0.5,
                             "cell 2 diag": -0.5, "cell 2 offdiag": -0.5}}

    def _buildMatrix(self, var, SparseMatrix, boundaryConditions=(), dt=None,
                     transientGeomCoeff=None, diffusionGeomCoeff=None):
        return FaceTerm._buildMatrix(self, var, SparseMatrix, boundaryConditions, dt,
                                     transientGeomCoeff, diffusionGeomCoeff)


class CellBlockTerm(_NonDiffusionTerm):
    """An implicit term of a vector ``CellVariable`` (``elementshape=(n,)``) given as n x n
    blocks between any two cells of the rank: block k, ``blocks[:, :, k]``, adds entry
    [i, j] to the row of class i in cell ``rows[k]`` and the column of class j in cell
    ``cols[k]`` (local cell ids, ghosts included; repeated pairs add up), on the left-hand
    side like a convection term's outflow. For couplings FiPy's face terms cannot carry:
    theirs join only the two cells of a face.

    FiPy assembles a vector variable's matrix through ``OffsetSparseMatrix`` (offset 0),
    whose unknown of class i in local cell c is i N + c (N the rank's local cells,
    ``UnaryTerm._reshapeIDs``); ``addAt`` takes those local ids and, under MPI (PETSc,
    Trilinos: ``_RowColMesh2Matrix``), drops the rows of ghost cells and maps every column
    through the global ids of the rank's cells, so a block is assembled wherever its row
    cell is owned, provided its column cell is on the rank too. ``cells_per_row``: the most
    cells one row couples to (for the preallocation). The term is set with :meth:`set` and
    is not negated or scaled (keep it on the left-hand side).
    """

    def __init__(self, var, cells_per_row: int) -> None:
        super().__init__(coeff=1.0, var=var)
        n = var.shape[0]
        # OffsetSparseMatrix divides a number of non-zeros per row by n
        self._nonzeros = cells_per_row * n * n
        self.set(np.zeros((n, n, 0)), np.zeros(0, int), np.zeros(0, int))

    def set(self, blocks: NDArray, rows: NDArray, cols: NDArray) -> None:
        """Replace the blocks (n, n, k) and their row and column cells (k,)."""
        n, cells = self.var.shape
        i, j = np.indices(blocks.shape[:2])
        self._values = np.asarray(blocks, dtype=float).ravel()
        self._rows = (i[..., None] * cells + np.asarray(rows)).ravel()
        self._cols = (j[..., None] * cells + np.asarray(cols)).ravel()

    def _buildMatrix(self, var, SparseMatrix, boundaryConditions=(), dt=None,
                     transientGeomCoeff=None, diffusionGeomCoeff=None):
        matrix = self._getMatrix(SparseMatrix=SparseMatrix, mesh=var.mesh,
                                 nonZerosPerRow=self._nonzeros)
        matrix.addAt(self._values, self._rows, self._cols)
        return (var, matrix, np.zeros(var.shape).ravel())
