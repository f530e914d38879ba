"""Assembly on FiPy: one CellVariable per size class and its transport equation.

For class i the equation is

    a_t d c_i/dt + div(u c_i) + div(zhat w_p,i c_i) + sink c_i = div(D grad c_i) + source_i

with a_t a transient coefficient (1 for time; the streamwise velocity when x is marched),
u the mean face velocity (optional), w_p,i = gammadot sum_j S_ij c_j the percolation velocity
(eq. 2.4), and boundary sink/source cell terms supplied by the geometry (outflow with the
bulk flow, flux-form inlets). FiPy carries zero flux through any exterior face left alone.

The percolation flux is discretised by :class:`fipy_seg.pairflux.PairFlux` on the faces whose
normal is z (the last coordinate). Per class it is J_i = c_L A_L + c_U A_U, which FiPy carries
exactly as a central-difference convection term with face velocity (A_L + A_U) zhat plus an
extra diffusion coefficient (A_L - A_U) d / 2 on those faces (d the centre distance; >= 0
for c >= 0). The coefficients depend on the other classes only, so each class's equation is
linear in its own concentration; the coupling is resolved by sweeps (Picard iteration)
until the largest change of any concentration falls below a tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass

import fipy as fp
import numpy as np
from numpy.typing import NDArray

from fipy_seg.pairflux import PairFlux


def solver_suite() -> str:
    """The FiPy solver suite in use (``scipy``, ``petsc``, ``trilinos``, ...)."""
    return str(fp.solvers.solver_suite)


def fipy_version() -> str:
    return str(fp.__version__)


@dataclass(frozen=True)
class ZFaces:
    """The interior faces whose normal is the z direction, with their lower and upper cells."""

    ids: NDArray
    lower: NDArray
    upper: NDArray
    distance: NDArray

    @classmethod
    def of(cls, mesh: fp.meshes.mesh.Mesh) -> "ZFaces":
        normals = np.asarray(mesh.faceNormals)
        cells = np.asarray(mesh.faceCellIDs.filled(-1))
        interior = cells[1] >= 0
        ids = np.nonzero(interior & (np.abs(np.abs(normals[-1]) - 1.0) < 1e-12))[0]
        c0, c1 = cells[0, ids], cells[1, ids]
        zc = np.asarray(mesh.cellCenters)[-1]
        swap = zc[c0] > zc[c1]
        lower = np.where(swap, c1, c0)
        upper = np.where(swap, c0, c1)
        return cls(ids, lower, upper, np.abs(zc[upper] - zc[lower]))


class SegregationProblem:
    """Coupled transport equations of n size classes on a FiPy mesh.

    Parameters
    ----------
    mesh : fipy mesh
        z is the last coordinate.
    s : ndarray (n, n)
        S matrix, in the mesh's length unit.
    initial : ndarray (n, cells)
        Initial concentrations.
    shear : ndarray (faces,)
        Shear rate at every face (only the z faces are used).
    diffusivity : float
        D, in mesh length^2 per time unit.
    velocity : ndarray (dim, faces), optional
        Mean face velocity (divergence-free in the discrete sense where it matters).
    transient : float or ndarray (cells,)
        Coefficient of the transient term.
    sink : ndarray (cells,), optional
        Implicit loss rate [1/time] (outflow through exterior faces).
    source : ndarray (n, cells), optional
        Explicit gain per class [1/time] (flux-form inflow).
    fitted : bool
        Exponentially fitted (default) or upwinded pair fluxes.
    """

    def __init__(self, mesh, s: NDArray, initial: NDArray, shear: NDArray, diffusivity: float,
                 velocity: NDArray | None = None, transient: float | NDArray = 1.0,
                 sink: NDArray | None = None, source: NDArray | None = None,
                 fitted: bool = True) -> None:
        self.mesh = mesh
        self.n = s.shape[0]
        self.zf = ZFaces.of(mesh)
        shear = np.asarray(shear, dtype=float)
        self.pairs = PairFlux(s, shear[self.zf.ids], self.zf.distance, diffusivity, fitted)
        self.diffusivity = float(diffusivity)
        self.vars = [fp.CellVariable(mesh=mesh, name=f"c{i}", value=initial[i], hasOld=True)
                     for i in range(self.n)]
        self._conv = [fp.FaceVariable(mesh=mesh, rank=1, value=0.0) for _ in range(self.n)]
        self._diff = [fp.FaceVariable(mesh=mesh, value=self.diffusivity) for _ in range(self.n)]
        self.solver = fp.LinearLUSolver(tolerance=1e-15, iterations=2)
        if np.ndim(transient):
            transient = fp.CellVariable(mesh=mesh, value=transient)
        self.equations = []
        for i, c in enumerate(self.vars):
            lhs = (fp.TransientTerm(coeff=transient, var=c)
                   + fp.CentralDifferenceConvectionTerm(coeff=self._conv[i], var=c))
            if velocity is not None:
                lhs = lhs + fp.ExponentialConvectionTerm(
                    coeff=fp.FaceVariable(mesh=mesh, rank=1, value=velocity), var=c)
            if sink is not None:
                lhs = lhs + fp.ImplicitSourceTerm(coeff=fp.CellVariable(mesh=mesh, value=sink),
                                                  var=c)
            rhs = fp.DiffusionTerm(coeff=self._diff[i], var=c)
            if source is not None:
                rhs = rhs + fp.CellVariable(mesh=mesh, value=source[i])
            self.equations.append(lhs == rhs)
        self.update_coefficients()

    @property
    def values(self) -> NDArray:
        """Current concentrations, shape (n, cells)."""
        return np.array([np.asarray(c.value) for c in self.vars])

    def set_values(self, phi: NDArray) -> None:
        for c, v in zip(self.vars, phi):
            c.setValue(v)

    def update_coefficients(self) -> None:
        """Recompute every class's face coefficients from the current concentrations."""
        phi = self.values
        a_lower, a_upper = self.pairs.coefficients(phi[:, self.zf.lower], phi[:, self.zf.upper])
        velocity = a_lower + a_upper
        extra = 0.5 * (a_lower - a_upper) * self.zf.distance
        dim = self.mesh.dim
        for i in range(self.n):
            conv = np.zeros((dim, self.mesh.numberOfFaces))
            conv[-1, self.zf.ids] = velocity[i]
            self._conv[i].setValue(conv)
            diff = np.full(self.mesh.numberOfFaces, self.diffusivity)
            diff[self.zf.ids] += extra[i]
            self._diff[i].setValue(diff)

    def step(self, dt: float, tol: float, max_sweeps: int) -> tuple[int, float]:
        """Advance by dt, sweeping until max |change| < tol; returns (sweeps, last change).

        Does not accept or reject the step: on return the variables hold the last iterate and
        their ``old`` values the start of the step (see :meth:`reject`).
        """
        for c in self.vars:
            c.updateOld()
        change = np.inf
        for sweep in range(1, max_sweeps + 1):
            before = self.values
            for eq, c in zip(self.equations, self.vars):
                eq.sweep(var=c, dt=dt, solver=self.solver)
            change = float(np.abs(self.values - before).max())
            self.update_coefficients()
            if change < tol:
                return sweep, change
        return max_sweeps, change

    def reject(self) -> None:
        """Return to the state at the start of the last step."""
        self.set_values(np.array([np.asarray(c.old) for c in self.vars]))
        self.update_coefficients()
