"""Assembly on FiPy: the size classes as one vector CellVariable and their coupled equations.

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
  bounded scheme of :mod:`fipy_seg.schemes.flowing_layer`; there D and the segregation
  closure's factor b on the shear rate may vary from face to face). Per class the flux is
  c_L A_L + c_U A_U + v (alpha c_L + (1 - alpha) c_U) - D (c_U - c_L)/d, which FiPy carries
  exactly as a central-difference convection term with face velocity A_L + A_U + v plus a
  diffusion coefficient D + d (A_L - A_U + v (2 alpha - 1)) / 2. The classes are coupled
  through the pair flux, whose Newton linearisation about c* is
  J(c) ~ (dJ/dc)(c*) c + J(c*) - (dJ/dc)(c*) c* (-J(c*) for a constant S, J then being a
  homogeneous quadratic; an S linear in c, species of two densities, adds a cubic part,
  :class:`fipy_seg.schemes.pairflux.ConcentrationPairFlux`). The classes are the
  components of one vector ``CellVariable`` (``elementshape=(n,)``) and the derivative of
  class i's face flux with respect to class j's lower and upper cells (L_ij, U_ij) is the
  (i, j) block of one convection term (face velocity L_ij + U_ij) and one diffusion term
  (coefficient (L_ij - U_ij) d / 2), with the constant part an explicit source: each
  FiPy sweep is one Newton step of the coupled system, solved as one sparse matrix (a
  handful of FiPy terms whatever the number of classes);
* on the faces along the layer (normal to x), the flux u A face_i of the positive,
  sum-preserving linear upwind face values of
  :func:`fipy_seg.schemes.flowing_layer.outflow_faces` (``along="linear"``), which depend
  on the upwind cell and the next cell upstream and, through their normalisation, on every
  class; the first column's faces, and every face with ``along="upwind"``, take the upwind
  value. FiPy's face terms couple only the two cells of a face, so the Newton linearisation
  of these fluxes, d(face) = a d - b sum(dF d) in the upwind and the far cell
  (:func:`fipy_seg.schemes.flowing_layer.face_derivative`), is one
  :class:`~fipy_seg.backends.fipy.compat.CellBlockTerm`: the (i, j) blocks of the two
  cells' rows in the upwind and far cells' columns, the constant part
  J(c*) - dJ(c*) c* an explicit source. Streamwise diffusion, where asked for, is the
  diffusion term on these faces.

So each sweep is a full Newton step, and a stage iterates the sweeps until the largest change
of any concentration falls below a tolerance.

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

from fipy_seg.backends.fipy.compat import (
    CellBlockTerm,
    VectorCentralConvectionTerm,
    face_areas,
    global_overlapping_cells,
    local_owned_cells,
    residual_vector,
)
from fipy_seg.backends.fipy.suite import fp
from fipy_seg.schemes.flowing_layer import face_jacobian, outflow_faces
from fipy_seg.schemes.pairflux import pair_flux, s_bound, shared_weight

ALONG_SCHEMES = ("linear", "upwind")
"""Face values along the layer: positive linear upwind extrapolation, or upwinding."""


def default_solver(mesh) -> fp.solvers.Solver:
    """The linear solver for the coupled equations on ``mesh``.

    Serial: LU with a tolerance that never skips a solve (FiPy's default tolerance can skip
    one whose starting residual is already small, which stalls the iteration). Partitioned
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
    """Coupled transport equations of n size classes on a FiPy mesh (module docstring).

    Parameters
    ----------
    mesh : fipy mesh
        Structured grid; z is the last coordinate.
    s : ndarray (n, n) or ConcentrationLaw
        S matrix, in the mesh's length unit, or S(c) linear in the concentrations (a
        species mixture's :class:`~fipy_seg.physics.species.SizeDensityLaw`).
    initial : ndarray (n, cells)
        Initial concentrations over all cells of the mesh, in FiPy's global cell order
        (under MPI each rank takes its own cells from it).
    shear : ndarray (faces,)
        Shear rate at every face of the mesh (only the z faces are used), times the
        segregation closure's factor b_f where S varies along a layer (S_f = b_f s).
    diffusivity : float or ndarray (faces,)
        D, in mesh length^2 per time unit: one value, or one per face of the mesh (only its
        z faces are used, D >= 0).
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
        Linear solver of the coupled system; default :func:`default_solver`.
    streamwise : float, optional
        A fed layer's constant D on the faces between its columns (the streamwise part of
        div(D grad c)); None: none (the paper's layer model).
    """

    def __init__(self, mesh, s: NDArray, initial: NDArray, shear: NDArray,
                 diffusivity: float | NDArray, velocity: NDArray | None = None,
                 widths: NDArray | None = None,
                 transient: float | NDArray = 1.0, sink: NDArray | None = None,
                 source: NDArray | None = None, fitted: bool = True,
                 shared: bool | None = None, along: str = "linear", solver=None,
                 streamwise: float | None = None) -> None:
        if along not in ALONG_SCHEMES:
            raise ValueError(f"along must be one of {ALONG_SCHEMES}, got {along!r}")
        self.mesh = mesh
        self.streamwise = streamwise
        self.n = n = len(s_bound(s))
        self.zf = AxisFaces.of(mesh, -1)
        self._s, self._fitted = s, fitted
        self._layer = velocity is not None
        self._shared = self._layer if shared is None else shared
        initial = np.asarray(initial, dtype=float)
        if initial.shape != (n, mesh.globalNumberOfCells):
            raise ValueError(f"initial must have shape (classes, cells) = "
                             f"{(n, mesh.globalNumberOfCells)}, got {initial.shape}")
        cells, dim = mesh.numberOfCells, mesh.dim
        self.var = fp.CellVariable(mesh=mesh, name="c", elementshape=(n,), hasOld=True,
                                   value=initial[:, global_overlapping_cells(mesh)])
        self._conv = fp.FaceVariable(mesh=mesh, elementshape=(dim, n, n), value=0.0)
        self._diff = fp.FaceVariable(mesh=mesh, elementshape=(n, n), value=0.0)
        self._explicit = fp.CellVariable(mesh=mesh, elementshape=(n,), value=0.0)
        self._source = np.zeros((n, cells))
        self._normal_z = np.zeros(self.zf.ids.size)   # mean flow through the z faces
        self._areas = face_areas(mesh)
        self._eye = np.eye(n)
        self._along = AxisFaces.of(mesh, 0) if self._layer else None
        if self._layer:
            # the faces of the linear upwind values (a cell upstream of the upwind one; any
            # other face along the layer is upwinded) and their extrapolation factors
            w = np.ones(cells) if widths is None else np.asarray(widths, float)
            up, far = self._along.lower, self._along.far_lower
            self._extrapolated = np.nonzero(far >= 0)[0] if along == "linear" else far[:0]
            k = self._extrapolated
            self._g = w[up[k]] / (w[up[k]] + w[far[k]])
        self.solver = default_solver(mesh) if solver is None else solver
        diagonal = self._eye[:, :, None] * np.ones(cells)
        lhs = (fp.TransientTerm(coeff=fp.CellVariable(mesh=mesh, elementshape=(n, n),
                                                      value=diagonal * transient), var=self.var)
               + VectorCentralConvectionTerm(coeff=self._conv, var=self.var))
        self._sink = None
        if sink is not None:
            self._sink = fp.CellVariable(mesh=mesh, elementshape=(n, n), value=diagonal * sink)
            lhs = lhs + fp.ImplicitSourceTerm(coeff=self._sink, var=self.var)
        if self._layer:
            # a row couples to its cell, the one upstream and the one upstream of that
            self._flow = CellBlockTerm(self.var, cells_per_row=3)
            lhs = lhs + self._flow
        self.equation = lhs == (fp.DiffusionTerm(coeff=[self._diff], var=self.var)
                                + self._explicit)
        if self._layer:
            self.set_velocity(velocity, update=False)
        if source is not None:
            self.set_source(source)
        self.set_shear(shear, diffusivity)

    def set_shear(self, shear: NDArray, diffusivity: float | NDArray | None = None,
                  update: bool = True) -> None:
        """Replace the shear rate at the faces (faces,) [1/time] (times the segregation
        factor b_f) and, if given, D (a number or (faces,)): the pair fluxes and the shared
        weights follow."""
        self._shear = np.asarray(shear, dtype=float)[self.zf.ids]
        if diffusivity is not None:
            d = np.asarray(diffusivity, dtype=float)
            # D on the z faces (the only faces with diffusion): one per face
            self.diffusivity = float(d) if d.ndim == 0 else d[self.zf.ids]
        weight = None
        if self._shared:
            weight = (shared_weight(float(s_bound(self._s).max()), self._shear, self.zf.distance,
                                    self.diffusivity, self._normal_z) if self._fitted
                      else np.ones(self.zf.ids.size))
            self._alpha = np.where(self._normal_z >= 0, weight, 1.0 - weight)
        self.pairs = pair_flux(self._s, self._shear, self.zf.distance, self.diffusivity,
                               self._fitted, weight=weight)
        if update:
            self.update_coefficients()

    def set_velocity(self, velocity: NDArray, update: bool = True) -> None:
        """Replace the mean face velocity (dim, faces) (then the shear, which sets the
        shared weights with it)."""
        velocity = np.asarray(velocity, dtype=float)
        self._normal_z = velocity[-1, self.zf.ids].copy()
        self._velocity = velocity
        if update:
            self.update_coefficients()

    def set_source(self, source: NDArray) -> None:
        """Replace the explicit per-class source (n, cells) [1/time]."""
        self._source = np.asarray(source, dtype=float).copy()

    def set_sink(self, sink: NDArray) -> None:
        """Replace the implicit loss rate (cells,) [1/time]."""
        self._sink.setValue(self._eye[:, :, None] * np.asarray(sink, dtype=float))

    @property
    def values(self) -> NDArray:
        """Current concentrations on the mesh's (local) cells, shape (n, cells)."""
        return np.array(self.var.value)

    def set_values(self, phi: NDArray) -> None:
        """Set the concentrations on the mesh's (local) cells, shape (n, cells)."""
        self.var.setValue(np.asarray(phi, dtype=float))

    @property
    def global_values(self) -> NDArray:
        """Concentrations on all cells, in global order, shape (n, global cells); under MPI
        gathered from every rank (a collective call: every rank must make it)."""
        return np.array(self.var.globalValue).reshape(self.n, -1)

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
        """The coupled system linearised about the current concentrations (module
        docstring): per pair of classes (i, j) the face velocity L_ij + U_ij and diffusion
        (L_ij - U_ij) d / 2 of class j in class i's equation on the z faces; on the
        diagonal D and the mean flow through the z faces; the flow along the layer
        (:meth:`_update_along`); the constant parts of the linearisations and the inlet
        source as explicit sources."""
        phi = self.values
        n, zf, d = self.n, self.zf, self.zf.distance
        lower, upper = phi[:, zf.lower], phi[:, zf.upper]
        d_lower, d_upper = self.pairs.jacobian(lower, upper)
        idx = np.arange(n)
        velocity = d_lower + d_upper
        extra = 0.5 * (d_lower - d_upper) * d
        velocity[idx, idx] += self._normal_z
        if self._layer:
            extra[idx, idx] += 0.5 * self._normal_z * (2 * self._alpha - 1) * d
        conv = np.zeros((self.mesh.dim, n, n, self.mesh.numberOfFaces))
        diff = np.zeros((n, n, self.mesh.numberOfFaces))
        conv[-1][:, :, zf.ids] = velocity
        diff[:, :, zf.ids] = extra
        diff[idx[:, None], idx[:, None], zf.ids] += self.diffusivity
        if self._layer and self.streamwise is not None:
            # the streamwise part of div(D grad c): D on the faces between columns
            diff[idx[:, None], idx[:, None], self._along.ids] += self.streamwise
        self._conv.setValue(conv)
        self._diff.setValue(diff)
        # J(c) ~ dJ(c*) c + J(c*) - dJ(c*) c*: the constant part through each z face
        # (positive upwards) as an explicit loss of the cell below and gain of the cell
        # above, per unit volume (dJ(c*) c* = 2 J(c*) for a constant S, so -J(c*) there)
        taken = (np.einsum("ijf,jf->if", d_lower, lower) + np.einsum("ijf,jf->if", d_upper, upper)
                 - self.pairs.flux(lower, upper))
        carried = taken * self._areas[zf.ids]
        newton = np.zeros_like(phi)
        np.add.at(newton, (slice(None), zf.lower), carried)
        np.add.at(newton, (slice(None), zf.upper), -carried)
        if self._layer:
            self._update_along(phi, newton)
        newton /= np.asarray(self.mesh.cellVolumes)
        self._explicit.setValue(newton + self._source)

    def _update_along(self, phi: NDArray, newton: NDArray) -> None:
        """The flux Q face(c_up, c_far) through each face along the layer (Q = u A) linearised
        about phi (module docstring): the blocks Q d(face)/d(c_up) and Q d(face)/d(c_far)
        into the upwind cell's row and, negated, the downwind cell's, columns the upwind and
        the far cell, and the constant part J(c*) - dJ(c*) c* taken from ``newton`` (the
        explicit sources per cell, volume-integrated) of the upwind cell and given to the
        downwind one. Upwinded faces: Q times the identity, no constant part."""
        faces, k = self._along, self._extrapolated
        up, far = faces.lower, faces.far_lower[k]
        q = self._velocity[0, faces.ids] * self._areas[faces.ids]
        d_up = self._eye[:, :, None] * q
        face, f, dfc, dfp = outflow_faces(phi[:, up[k]], phi[:, far], self._g)
        d_up[:, :, k] = q[k] * face_jacobian(f, dfc)
        d_far = q[k] * face_jacobian(f, dfp)
        # the constant part: J(c*) to round-off (dJ(c*) c* = 0, the face values being
        # homogeneous of degree 0 in (c_up, c_far))
        constant = (q[k] * face - np.einsum("ijf,jf->if", d_up[:, :, k], phi[:, up[k]])
                    - np.einsum("ijf,jf->if", d_far, phi[:, far]))
        np.add.at(newton, (slice(None), up[k]), -constant)
        np.add.at(newton, (slice(None), faces.upper[k]), constant)
        self._flow.set(np.concatenate([d_up, -d_up, d_far, -d_far], axis=-1),
                       np.concatenate([up, faces.upper, up[k], faces.upper[k]]),
                       np.concatenate([up, up, far, far]))

    def residual(self) -> NDArray:
        """The steady residual R(c) of the current concentrations over all cells (n, global
        cells), volume-integrated as the numpy schemes' (V dc/dt + R(c) = 0): the coupled
        system's L c - b linearised about c itself, which is R(c) (module docstring), with
        the old value set to the current one so that the transient term drops out (a
        collective call under MPI)."""
        self.update_coefficients()
        self.var.updateOld()
        with np.errstate(invalid="ignore", divide="ignore"):
            vector = residual_vector(self.equation, self.var, 1.0, self.solver)
        # the vector is PETSc's local form: the owned cells' entries first, class by class
        # (in serial every cell), then the ghosts'
        owned = local_owned_cells(self.mesh)
        local = np.zeros((self.n, self.mesh.numberOfCells))
        local[:, owned] = vector[:self.n * owned.size].reshape(self.n, owned.size)
        full = fp.CellVariable(mesh=self.mesh, elementshape=(self.n,), value=local)
        return np.array(full.globalValue).reshape(self.n, -1)

    def stage(self, dt: float, old: NDArray, guess: NDArray, tol: float,
              max_sweeps: int) -> tuple[int, float]:
        """Solve the implicit stage a_t V (c - old) / dt + R(c) = 0 by Newton sweeps from
        ``guess`` (both (n, global cells)) until the distance to the converged stage, as
        the sweeps' changes estimate it, falls below ``tol``; returns (sweeps, that
        estimate). A TR-BDF2 stage R(c) + sigma M c = rhs is this with dt = 1 / sigma and
        old = rhs / (sigma M).

        The estimate is the largest change of any concentration in the last sweep, or, once
        the sweeps contract (rate theta = this change / the one before < 1), the smaller of
        that change and the change times theta / (1 - theta): the sum of the changes still
        to come at that rate (Hairer & Wanner, Solving ODEs II, IV.8). Newton's sweeps
        contract quadratically, so the sweep that only confirms a converged stage is left
        out: changes of 1e-3, 1e-5, 1e-9 stop at the third (1e-13 to come) rather than
        sweeping a fourth time for a change below tol."""
        self.set_global_values(old)
        self.var.updateOld()
        self.set_global_values(guess)
        self.update_coefficients()
        change = previous = distance = np.inf
        for sweep in range(1, max_sweeps + 1):
            before = self.values
            self.equation.sweep(var=self.var, dt=dt, solver=self.solver)
            previous, change = change, self.max_change(before)
            self.update_coefficients()
            # the first sweep has no rate yet (previous is inf), a diverging one no bound
            theta = change / previous if 0.0 < previous < np.inf else 1.0
            # never more sweeps than the change alone would take: where the sweeps contract
            # slowly (theta >= 1/2) the estimate exceeds the change, and the change decides
            distance = min(change, change * theta / (1.0 - theta)) if theta < 1.0 else change
            if distance < tol:
                return sweep, distance
        return max_sweeps, distance
