"""Assembly on FiPy: one CellVariable per size class and its transport equation.

For class i the equation is

    a_t d c_i/dt + div(u c_i) + div(zhat w_p,i c_i) + sink c_i = div(D grad c_i) + source_i

with a_t a transient coefficient (1 for time; the streamwise velocity when x is marched),
u the mean face velocity (optional), w_p,i = gammadot sum_j S_ij c_j the percolation velocity
(eq. 2.4), and boundary sink/source cell terms supplied by the geometry (outflow with the
bulk flow, flux-form inlets). FiPy carries zero flux through any exterior face left alone.

The discretisation is the numpy solvers' own, so both reach the same discrete solutions:

* on the faces normal to z (the last coordinate), the pair flux of
  :class:`fipy_seg.schemes.pairflux.PairFlux` (per-pair weights for the chute; for a fed layer one
  weight per face shared with the mean flow, :func:`fipy_seg.schemes.pairflux.shared_weight`, the
  bounded scheme of :mod:`fipy_seg.schemes.flowing_layer`). Per class the flux is
  c_L A_L + c_U A_U + v (alpha c_L + (1 - alpha) c_U) - D (c_U - c_L)/d, which FiPy carries
  exactly as a central-difference convection term with face velocity A_L + A_U + v plus a
  diffusion coefficient D + d (A_L - A_U + v (2 alpha - 1)) / 2. The coefficients depend on
  the other classes only, so each class's equation is linear in its own concentration; the
  coupling is resolved by sweeps (Picard iteration) until the largest change of any
  concentration falls below a tolerance;
* on the other faces, upwind convection plus a deferred correction to the positive,
  sum-preserving linear upwind face values of :func:`fipy_seg.schemes.flowing_layer.outflow_faces`
  (``along="linear"``), or upwinding alone (``along="upwind"``); no streamwise diffusion.

Under MPI (FiPy's PETSc or Trilinos suite, ``mpirun -np N``) FiPy partitions the mesh; every
cell and face array here is then over the rank's local cells and faces (ghosts included),
as the mesh's own ``cellCenters`` and ``faceCenters`` give them, and every decision (sweep
convergence, step acceptance) uses the largest change over all ranks, so the ranks stay in
step. :attr:`SegregationProblem.global_values` gathers the whole field.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fipy_seg.backends.fipy.compat import face_areas, global_overlapping_cells, local_owned_cells
from fipy_seg.backends.fipy.suite import fp
from fipy_seg.schemes.flowing_layer import outflow_faces
from fipy_seg.schemes.pairflux import PairFlux, shared_weight

ALONG_SCHEMES = ("linear", "upwind")
"""Face values along the layer: positive linear upwind extrapolation, or upwinding."""


def default_solver(mesh) -> fp.solvers.Solver:
    """The linear solver for one class's equation on ``mesh``.

    Serial: LU with a tolerance that never skips a solve (FiPy's default tolerance can skip
    one whose starting residual is already small, which stalls the sweeps). Partitioned
    across ranks: GMRES reducing each sweep's starting residual by 1e-12, since a serial LU
    cannot factor a distributed matrix. The reduction is relative to the starting residual,
    not to the right-hand side: on graded cone meshes (cell volumes spanning decades) a
    right-hand-side criterion let GMRES return after zero iterations, so sweeps stopped
    before they converged.
    """
    if mesh.communicator.Nproc > 1:
        return fp.LinearGMRESSolver(tolerance=1e-12, criterion="initial", iterations=2000)
    return fp.LinearLUSolver(tolerance=1e-15, iterations=2)


@dataclass(frozen=True)
class AxisFaces:
    """Interior faces normal to one coordinate axis, with the cells on either side.

    ``lower``/``upper`` are the cells at smaller/larger coordinate; ``far_lower`` the next
    cell below ``lower`` along the axis (-1 at a boundary), for upwind-biased stencils.
    """

    ids: NDArray
    lower: NDArray
    upper: NDArray
    far_lower: NDArray
    distance: NDArray

    @classmethod
    def of(cls, mesh, axis: int) -> "AxisFaces":
        normals = np.asarray(mesh.faceNormals)
        cells = np.asarray(mesh.faceCellIDs.filled(-1))
        interior = cells[1] >= 0
        ids = np.nonzero(interior & (np.abs(np.abs(normals[axis]) - 1.0) < 1e-12))[0]
        c0, c1 = cells[0, ids], cells[1, ids]
        coord = np.asarray(mesh.cellCenters)[axis]
        swap = coord[c0] > coord[c1]
        lower = np.where(swap, c1, c0)
        upper = np.where(swap, c0, c1)
        below = np.full(mesh.numberOfCells, -1)
        below[upper] = lower
        return cls(ids, lower, upper, below[lower], np.abs(coord[upper] - coord[lower]))


class SegregationProblem:
    """Coupled transport equations of n size classes on a FiPy mesh.

    Parameters
    ----------
    mesh : fipy mesh
        Structured grid; z is the last coordinate.
    s : ndarray (n, n)
        S matrix, in the mesh's length unit.
    initial : ndarray (n, cells)
        Initial concentrations over all cells of the mesh, in FiPy's global cell order
        (under MPI each rank takes its own cells from it).
    shear : ndarray (faces,)
        Shear rate at every face of the mesh (only the z faces are used).
    diffusivity : float
        D, in mesh length^2 per time unit.
    velocity : ndarray (dim, faces), optional
        Mean face velocity (a fed layer); its normal components should come from
        face-integrated fluxes so that it is divergence-free cell by cell, and the flow
        along the layer must run in +x.
    widths : ndarray (cells,), optional
        Cell widths along the layer (for the extrapolation on graded meshes).
    transient : float or ndarray (cells,)
        Coefficient of the transient term.
    sink : ndarray (cells,), optional
        Implicit loss rate [1/time] (outflow through exterior faces).
    source : ndarray (n, cells), optional
        Explicit gain per class [1/time] (flux-form inflow).
    fitted : bool
        Exponentially fitted (default) or upwinded pair fluxes.
    shared : bool or None
        One fitted weight per face for every pair (and the mean flow); None: for a fed
        layer (``velocity`` given), per-pair weights otherwise.
    along : {"linear", "upwind"}
        Face values along the layer (:data:`ALONG_SCHEMES`).
    solver : fipy solver, optional
        Linear solver per class; default :func:`default_solver`.
    """

    def __init__(self, mesh, s: NDArray, initial: NDArray, shear: NDArray, diffusivity: float,
                 velocity: NDArray | None = None, widths: NDArray | None = None,
                 transient: float | NDArray = 1.0, sink: NDArray | None = None,
                 source: NDArray | None = None, fitted: bool = True,
                 shared: bool | None = None, along: str = "linear", solver=None) -> None:
        if along not in ALONG_SCHEMES:
            raise ValueError(f"along must be one of {ALONG_SCHEMES}, got {along!r}")
        self.mesh = mesh
        self.n = s.shape[0]
        self.zf = AxisFaces.of(mesh, -1)
        self.diffusivity = float(diffusivity)
        self._s, self._fitted = s, fitted
        self._layer = velocity is not None
        self._shared = self._layer if shared is None else shared
        initial = np.asarray(initial, dtype=float)
        if initial.shape != (self.n, mesh.globalNumberOfCells):
            raise ValueError(f"initial must have shape (classes, cells) = "
                             f"{(self.n, mesh.globalNumberOfCells)}, got {initial.shape}")
        local = initial[:, global_overlapping_cells(mesh)]
        self.vars = [fp.CellVariable(mesh=mesh, name=f"c{i}", value=local[i], hasOld=True)
                     for i in range(self.n)]
        self._conv = [fp.FaceVariable(mesh=mesh, rank=1, value=0.0) for _ in range(self.n)]
        self._diff = [fp.FaceVariable(mesh=mesh, value=self.diffusivity) for _ in range(self.n)]
        self._sink = fp.CellVariable(mesh=mesh, value=0.0 if sink is None else sink)
        self._source = [fp.CellVariable(mesh=mesh, value=0.0) for _ in range(self.n)]
        self._correction = [fp.CellVariable(mesh=mesh, value=0.0) for _ in range(self.n)]
        self._normal_z = np.zeros(self.zf.ids.size)   # mean flow through the z faces
        self._layer_flow = fp.FaceVariable(mesh=mesh, rank=1, value=0.0)
        self._along = AxisFaces.of(mesh, 0) if self._layer else None
        self._linear = self._layer and along == "linear"
        if self._linear:
            w = np.ones(mesh.numberOfCells) if widths is None else np.asarray(widths, float)
            far = self._along.far_lower
            self._g = np.where(far >= 0, w[self._along.lower]
                               / (w[self._along.lower] + w[np.maximum(far, 0)]), 0.0)
        self.solver = default_solver(mesh) if solver is None else solver
        if np.ndim(transient):
            transient = fp.CellVariable(mesh=mesh, value=transient)
        # Terms a problem does not use are left out: each costs FiPy time on every sweep.
        self.equations = []
        for i, c in enumerate(self.vars):
            lhs = (fp.TransientTerm(coeff=transient, var=c)
                   + fp.CentralDifferenceConvectionTerm(coeff=self._conv[i], var=c))
            rhs = fp.DiffusionTerm(coeff=self._diff[i], var=c)
            if sink is not None:
                lhs = lhs + fp.ImplicitSourceTerm(coeff=self._sink, var=c)
            if self._layer:
                # the normal flow rides in the central term of the pair flux (one term less
                # to assemble per sweep); the flow along the layer is upwinded
                lhs = lhs + fp.UpwindConvectionTerm(coeff=self._layer_flow, var=c)
                if self._linear:
                    rhs = rhs + self._correction[i]
            if source is not None:
                rhs = rhs + self._source[i]
            self.equations.append(lhs == rhs)
        self._shear = np.asarray(shear, dtype=float)[self.zf.ids]
        if self._layer:
            self.set_velocity(velocity, update=False)
        if source is not None:
            self.set_source(source)
        self.set_shear(shear)

    def set_shear(self, shear: NDArray, update: bool = True) -> None:
        """Replace the shear rate at the faces (faces,) [1/time]."""
        self._shear = np.asarray(shear, dtype=float)[self.zf.ids]
        weight = None
        if self._shared:
            weight = (shared_weight(float(np.abs(self._s).max()), self._shear, self.zf.distance,
                                    self.diffusivity, self._normal_z) if self._fitted
                      else np.ones(self.zf.ids.size))
            self._alpha = np.where(self._normal_z >= 0, weight, 1.0 - weight)
        self.pairs = PairFlux(self._s, self._shear, self.zf.distance, self.diffusivity,
                              self._fitted, weight=weight)
        if update:
            self.update_coefficients()

    def set_velocity(self, velocity: NDArray, update: bool = True) -> None:
        """Replace the mean face velocity (dim, faces) (then the shear, which sets the
        shared weights with it)."""
        velocity = np.asarray(velocity, dtype=float)
        self._normal_z = velocity[-1, self.zf.ids].copy()
        along = velocity.copy()
        along[-1, self.zf.ids] = 0.0
        self._layer_flow.setValue(along)
        self._velocity = velocity
        if update:
            self.update_coefficients()

    def set_source(self, source: NDArray) -> None:
        """Replace the explicit per-class source (n, cells) [1/time]."""
        for var, value in zip(self._source, np.asarray(source, dtype=float)):
            var.setValue(value)

    def set_sink(self, sink: NDArray) -> None:
        """Replace the implicit loss rate (cells,) [1/time]."""
        self._sink.setValue(np.asarray(sink, dtype=float))

    @property
    def values(self) -> NDArray:
        """Current concentrations on the mesh's (local) cells, shape (n, cells)."""
        return np.array([np.asarray(c.value) for c in self.vars])

    def set_values(self, phi: NDArray) -> None:
        """Set the concentrations on the mesh's (local) cells, shape (n, cells)."""
        for c, v in zip(self.vars, phi):
            c.setValue(v)

    @property
    def global_values(self) -> NDArray:
        """Concentrations on all cells, in global order, shape (n, global cells); under MPI
        gathered from every rank (a collective call: every rank must make it)."""
        return np.array([np.asarray(c.globalValue) for c in self.vars])

    def set_global_values(self, phi: NDArray) -> None:
        """Set the concentrations from an array over all cells (n, global cells)."""
        self.set_values(np.asarray(phi)[:, global_overlapping_cells(self.mesh)])

    @property
    def is_root(self) -> bool:
        """True on the rank that writes files and shows progress (always, when serial)."""
        return self.mesh.communicator.procID == 0

    @property
    def ranks(self) -> int:
        """Number of MPI ranks the mesh is partitioned over (1 when serial)."""
        return int(self.mesh.communicator.Nproc)

    def max_change(self, before: NDArray) -> float:
        """max |c - before| over every class and every cell of every rank; ``before`` as
        :attr:`values` returned it."""
        owned = local_owned_cells(self.mesh)
        local = float(np.abs(self.values[:, owned] - before[:, owned]).max(initial=0.0))
        return float(self.mesh.communicator.MaxAll(local))

    def update_coefficients(self) -> None:
        """Recompute every class's face coefficients from the current concentrations."""
        phi = self.values
        a_lower, a_upper = self.pairs.coefficients(phi[:, self.zf.lower], phi[:, self.zf.upper])
        d = self.zf.distance
        velocity = a_lower + a_upper + self._normal_z
        extra = 0.5 * (a_lower - a_upper) * d
        if self._layer:
            extra = extra + 0.5 * self._normal_z * (2 * self._alpha - 1) * d
        for i in range(self.n):
            conv = np.zeros((self.mesh.dim, self.mesh.numberOfFaces))
            conv[-1, self.zf.ids] = velocity[i]
            self._conv[i].setValue(conv)
            diff = np.zeros(self.mesh.numberOfFaces)   # no diffusion along the layer
            diff[self.zf.ids] = self.diffusivity + extra[i]
            if not self._layer:
                diff[:] = self.diffusivity
                diff[self.zf.ids] += 0.5 * (a_lower[i] - a_upper[i]) * d
            self._diff[i].setValue(diff)
        if self._linear:
            self._update_correction(phi)

    def _update_correction(self, phi: NDArray) -> None:
        """Deferred correction: (face value - upwind value) times the flux along the layer,
        as an explicit source per class."""
        faces = self._along
        up, far = faces.lower, faces.far_lower
        has_far = far >= 0
        face = phi[:, up].copy()
        face[:, has_far] = outflow_faces(phi[:, up[has_far]], phi[:, far[has_far]],
                                         self._g[has_far])[0]
        flux = self._velocity[0, faces.ids] * face_areas(self.mesh)[faces.ids] \
            * (face - phi[:, up])
        correction = np.zeros_like(phi)
        np.add.at(correction, (slice(None), faces.lower), -flux)
        np.add.at(correction, (slice(None), faces.upper), flux)
        correction /= np.asarray(self.mesh.cellVolumes)
        for var, value in zip(self._correction, correction):
            var.setValue(value)

    def residual(self) -> NDArray:
        """The steady residual R(c) of the current concentrations over all cells (n, global
        cells), volume-integrated as the numpy schemes' (V dc/dt + R(c) = 0): each class's
        FiPy system L c - b with its old value set to the current one, so that the transient
        term drops out (a collective call under MPI)."""
        self.update_coefficients()
        out = []
        with np.errstate(invalid="ignore", divide="ignore"):
            for eq, c in zip(self.equations, self.vars):
                c.updateOld()
                r = np.asarray(eq.justResidualVector(var=c, dt=1.0, solver=self.solver))
                out.append(np.asarray(fp.CellVariable(mesh=self.mesh, value=r).globalValue))
        return np.array(out)

    def stage(self, dt: float, old: NDArray, guess: NDArray, tol: float,
              max_sweeps: int) -> tuple[int, float]:
        """Solve the implicit stage a_t V (c - old) / dt + R(c) = 0 by sweeps from ``guess``
        (both (n, global cells)) until the largest change of any concentration falls below
        ``tol``; returns (sweeps, last change). A TR-BDF2 stage R(c) + sigma M c = rhs is this
        with dt = 1 / sigma and old = rhs / (sigma M)."""
        self.set_global_values(old)
        for c in self.vars:
            c.updateOld()
        self.set_global_values(guess)
        self.update_coefficients()
        change = np.inf
        for sweep in range(1, max_sweeps + 1):
            before = self.values
            # FiPy's UpwindConvectionTerm divides the face velocity by the diffusion of the
            # same equation to pick its weights: 0 / 0 on the faces where the layer flow
            # and the diffusion are both zero (its weight there is irrelevant)
            with np.errstate(invalid="ignore", divide="ignore"):
                for eq, c in zip(self.equations, self.vars):
                    eq.sweep(var=c, dt=dt, solver=self.solver)
            change = self.max_change(before)
            self.update_coefficients()
            if change < tol:
                return sweep, change
        return max_sweeps, change
