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

from fipy_seg.pairflux import PairFlux
from fipy_seg.suite import fp


def default_solver(mesh) -> fp.solvers.Solver:
    """The linear solver for one class's equation on ``mesh``.

    Serial: LU with a tolerance that never skips a solve (FiPy's default tolerance can skip
    one whose starting residual is already small, which stalls the sweeps). Partitioned
    across ranks: GMRES to a relative residual of 1e-12, since a serial LU cannot factor a
    distributed matrix; the sweep tolerances (1e-10 and up) stay well above it.
    """
    if mesh.communicator.Nproc > 1:
        return fp.LinearGMRESSolver(tolerance=1e-12, criterion="RHS", iterations=2000)
    return fp.LinearLUSolver(tolerance=1e-15, iterations=2)


@dataclass(frozen=True)
class AxisFaces:
    """Interior faces normal to one coordinate axis, with the cells on either side.

    ``lower``/``upper`` are the cells at smaller/larger coordinate; ``far_lower``/``far_upper``
    the next cells beyond them along the axis (-1 at a boundary), for upwind-biased stencils.
    """

    ids: NDArray
    lower: NDArray
    upper: NDArray
    far_lower: NDArray
    far_upper: NDArray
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
        above = np.full(mesh.numberOfCells, -1)
        below[upper] = lower
        above[lower] = upper
        return cls(ids, lower, upper, below[lower], above[upper],
                   np.abs(coord[upper] - coord[lower]))


def _upwind_cells(faces: AxisFaces, velocity: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    forward = velocity >= 0
    return (np.where(forward, faces.lower, faces.upper),
            np.where(forward, faces.upper, faces.lower),
            np.where(forward, faces.far_lower, faces.far_upper))


def linear_upwind_correction(phi: NDArray, faces: AxisFaces, velocity: NDArray) -> NDArray:
    """Face value minus upwind value of the linear upwind extrapolation, (c_up - c_far)/2.

    Second order and linear (the same weights for every class, so sum_i c_i = 1 is kept),
    not bounded in general. Zero where the face has no far upwind cell.
    """
    up, _, far = _upwind_cells(faces, velocity)
    return np.where(far >= 0, 0.5 * (phi[:, up] - phi[:, np.maximum(far, 0)]), 0.0)


def van_leer_correction(phi: NDArray, faces: AxisFaces, velocity: NDArray) -> NDArray:
    """Face value minus upwind value of van Leer's scheme with a limiter shared by all classes.

    See :func:`shared_van_leer`: bounded (TVD for every class) and sum-preserving.
    """
    up, down, _ = _upwind_cells(faces, velocity)
    return 0.5 * shared_van_leer(phi, faces, velocity) * (phi[:, down] - phi[:, up])


ALONG_SCHEMES = {"upwind": None, "linear": linear_upwind_correction,
                 "van_leer": van_leer_correction}
"""Convection schemes along the layer (the non-z faces)."""


def shared_van_leer(phi: NDArray, faces: AxisFaces, velocity: NDArray) -> NDArray:
    """Van Leer limiter per face, shared by all classes (the minimum over them).

    For flow from the lower cell (velocity > 0) the ratio of class i is
    r_i = (c_L - c_LL) / (c_U - c_L), mirrored for flow the other way. Taking the smallest
    limiter keeps every class inside the TVD region (bounded) while the face values remain
    one linear combination of cell values for all classes, so sum_i c_i = 1 is kept.
    Faces without a far upwind cell get 0 (upwind).
    """
    up, down, far = _upwind_cells(faces, velocity)
    num = phi[:, up] - phi[:, np.maximum(far, 0)]
    den = phi[:, down] - phi[:, up]
    prod = num * den
    denom = den**2 + np.abs(prod)
    limiter = np.where(denom > 0, (prod + np.abs(prod)) / np.where(denom > 0, denom, 1.0), 2.0)
    shared = limiter.min(axis=0)
    return np.where(far >= 0, shared, 0.0)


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
        Mean face velocity; its normal components should come from face-integrated fluxes so
        that it is divergence-free cell by cell. On z faces it is convected with central
        weights (the layer-normal cell Peclet number is small); on the other faces with
        upwinding plus the deferred correction of ``along`` (:data:`ALONG_SCHEMES`).
    transient : float or ndarray (cells,)
        Coefficient of the transient term.
    sink : ndarray (cells,), optional
        Implicit loss rate [1/time] (outflow through exterior faces).
    source : ndarray (n, cells), optional
        Explicit gain per class [1/time] (flux-form inflow).
    fitted : bool
        Exponentially fitted (default) or upwinded pair fluxes.
    along : {"linear", "van_leer", "upwind"}
        Scheme along the layer: linear upwind extrapolation (second order, the scheme of
        :mod:`fipy_seg.steady2d`), van Leer with a shared limiter (second order where smooth,
        bounded), or first-order upwinding. Every one keeps sum_i c_i = 1.
    streamwise_diffusion : bool
        Diffusion through the non-z faces (off to match :mod:`fipy_seg.steady2d`).
    solver : fipy solver, optional
        Linear solver per class; default :func:`default_solver`.
    """

    def __init__(self, mesh, s: NDArray, initial: NDArray, shear: NDArray, diffusivity: float,
                 velocity: NDArray | None = None, transient: float | NDArray = 1.0,
                 sink: NDArray | None = None, source: NDArray | None = None,
                 fitted: bool = True, along: str = "linear",
                 streamwise_diffusion: bool = True, solver=None) -> None:
        if along not in ALONG_SCHEMES:
            raise ValueError(f"along must be one of {sorted(ALONG_SCHEMES)}, got {along!r}")
        self.mesh = mesh
        self.n = s.shape[0]
        self.zf = AxisFaces.of(mesh, -1)
        self.diffusivity = float(diffusivity)
        self._s, self._fitted = s, fitted
        self.set_shear(shear, update=False)
        initial = np.asarray(initial, dtype=float)
        if initial.shape != (self.n, mesh.globalNumberOfCells):
            raise ValueError(f"initial must have shape (classes, cells) = "
                             f"{(self.n, mesh.globalNumberOfCells)}, got {initial.shape}")
        local = initial[:, mesh._globalOverlappingCellIDs]
        self.vars = [fp.CellVariable(mesh=mesh, name=f"c{i}", value=local[i], hasOld=True)
                     for i in range(self.n)]
        self._conv = [fp.FaceVariable(mesh=mesh, rank=1, value=0.0) for _ in range(self.n)]
        self._diff = [fp.FaceVariable(mesh=mesh, value=self.diffusivity) for _ in range(self.n)]
        self._sink = fp.CellVariable(mesh=mesh, value=0.0 if sink is None else sink)
        self._source = [fp.CellVariable(mesh=mesh, value=0.0) for _ in range(self.n)]
        self._correction = [fp.CellVariable(mesh=mesh, value=0.0) for _ in range(self.n)]
        self._normal_z = np.zeros(self.zf.ids.size)   # mean flow through the z faces
        self._pair_velocity = np.zeros((self.n, self.zf.ids.size))
        self._layer_flow = fp.FaceVariable(mesh=mesh, rank=1, value=0.0)
        self._along = [AxisFaces.of(mesh, axis) for axis in range(mesh.dim - 1)]
        self._along_correction = ALONG_SCHEMES[along]
        self._diff_along = self.diffusivity if streamwise_diffusion else 0.0
        self._along_ids = np.concatenate([f.ids for f in self._along] + [np.array([], int)])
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
            if velocity is not None:
                # the normal flow rides in the central term of the pair flux (one term less
                # to assemble per sweep); the flow along the layer is upwinded
                lhs = lhs + fp.UpwindConvectionTerm(coeff=self._layer_flow, var=c)
                if self._along_correction is not None:
                    rhs = rhs + self._correction[i]
            if source is not None:
                rhs = rhs + self._source[i]
            self.equations.append(lhs == rhs)
        if velocity is not None:
            self.set_velocity(velocity)
        if source is not None:
            self.set_source(source)
        self.update_coefficients()

    def set_shear(self, shear: NDArray, update: bool = True) -> None:
        """Replace the shear rate at the faces (faces,) [1/time]."""
        shear = np.asarray(shear, dtype=float)
        self.pairs = PairFlux(self._s, shear[self.zf.ids], self.zf.distance, self.diffusivity,
                              self._fitted)
        if update:
            self.update_coefficients()

    def set_velocity(self, velocity: NDArray) -> None:
        """Replace the mean face velocity (dim, faces)."""
        velocity = np.asarray(velocity, dtype=float)
        self._normal_z = velocity[-1, self.zf.ids].copy()
        along = velocity.copy()
        along[-1, self.zf.ids] = 0.0
        self._layer_flow.setValue(along)
        self._velocity = velocity
        self._write_convection()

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
        self.set_values(np.asarray(phi)[:, self.mesh._globalOverlappingCellIDs])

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
        owned = self.mesh._localNonOverlappingCellIDs
        local = float(np.abs(self.values[:, owned] - before[:, owned]).max(initial=0.0))
        return float(self.mesh.communicator.MaxAll(local))

    def update_coefficients(self) -> None:
        """Recompute every class's face coefficients from the current concentrations."""
        phi = self.values
        a_lower, a_upper = self.pairs.coefficients(phi[:, self.zf.lower], phi[:, self.zf.upper])
        self._pair_velocity = a_lower + a_upper
        self._write_convection()
        extra = 0.5 * (a_lower - a_upper) * self.zf.distance
        for i in range(self.n):
            diff = np.full(self.mesh.numberOfFaces, self.diffusivity)
            diff[self._along_ids] = self._diff_along
            diff[self.zf.ids] += extra[i]
            self._diff[i].setValue(diff)
        if self._along_correction is not None and hasattr(self, "_velocity"):
            self._update_correction(phi)

    def _write_convection(self) -> None:
        """Central-term face velocity of each class: its pair-flux velocity A_L + A_U plus
        the mean flow, on the z faces."""
        for i in range(self.n):
            conv = np.zeros((self.mesh.dim, self.mesh.numberOfFaces))
            conv[-1, self.zf.ids] = self._pair_velocity[i] + self._normal_z
            self._conv[i].setValue(conv)

    def _update_correction(self, phi: NDArray) -> None:
        """Deferred correction: the difference between the second-order and the upwind flux
        along each non-z axis, as an explicit source per class."""
        volumes = np.asarray(self.mesh.cellVolumes)
        areas = np.asarray(self.mesh._faceAreas)
        correction = np.zeros_like(phi)
        for axis, faces in enumerate(self._along):
            u = self._velocity[axis, faces.ids]
            flux = u * areas[faces.ids] * self._along_correction(phi, faces, u)
            np.add.at(correction, (slice(None), faces.lower), -flux)
            np.add.at(correction, (slice(None), faces.upper), flux)
        correction /= volumes
        for var, value in zip(self._correction, correction):
            var.setValue(value)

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
            change = self.max_change(before)
            self.update_coefficients()
            if change < tol:
                return sweep, change
        return max_sweeps, change

    def reject(self) -> None:
        """Return to the state at the start of the last step."""
        self.set_values(np.array([np.asarray(c.old) for c in self.vars]))
        self.update_coefficients()
