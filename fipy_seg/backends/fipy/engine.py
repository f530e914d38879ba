"""The FiPy engine: the chute and the fed layers as FiPy terms, stepped by the one TR-BDF2
controller of :mod:`fipy_seg.stepping.trbdf2`.

:class:`FipyStages` is a :class:`~fipy_seg.stepping.trbdf2.TransientSystem` whose residual
and implicit stages are FiPy's: a TR-BDF2 stage R(c) + sigma M c = rhs is an implicit Euler
step of size 1 / sigma from the old value rhs / (sigma M), solved by Newton sweeps of the
classes' coupled equations on one vector ``CellVariable``
(:class:`~fipy_seg.backends.fipy.terms.SegregationProblem`) until the largest change falls
below a tolerance. So both engines take the same steps with the
same local-error control, bed accounting, breakpoints and checkpoints; only the stage solver
differs.

The fed layer's terms are built from the scheme's own arrays (:class:`~fipy_seg.schemes.
flowing_layer.LayerFluxes`: face fluxes, the inlet, the base outflow), the arrays the numpy
engine consumes; the FiPy mesh only maps its (local) faces and cells to columns and rows.
Under ``mpirun`` with FiPy's PETSc suite the layer meshes are partitioned and every array
here is built from the local mesh's own cells and faces; the controller sees whole fields
(gathered on every rank), so every rank takes the same steps.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from fipy_seg.backends.fipy.compat import face_areas
from fipy_seg.backends.fipy.parallel import collect_solver_garbage
from fipy_seg.backends.fipy.suite import fp, solver_suite
from fipy_seg.backends.fipy.terms import SegregationProblem
from fipy_seg.linalg.newton import ConvergenceError
from fipy_seg.physics.sizes import SizeClasses
from fipy_seg.schemes.flowing_layer import FaceClosures, LayerFluxes
from fipy_seg.schemes.pairflux import ConcentrationLaw, s_bound
from fipy_seg.stepping.trbdf2 import StageCounts


class FipyStages:
    """A :class:`SegregationProblem` as a transient system (module docstring).

    Parameters
    ----------
    problem : SegregationProblem
        The FiPy terms.
    mass : ndarray
        M of M dc/dt + R(c) = 0 (cell volumes times the transient coefficient), in the shape
        of the controller's states, (n, global cells) in FiPy's global cell order.
    tol : float
        A stage converges when the distance to its converged state, as the Newton sweeps'
        changes estimate it (:meth:`~fipy_seg.backends.fipy.terms.SegregationProblem.stage`), is
        below this.
    max_sweeps : int
        Sweeps a stage may take before it counts as failed (the step is then retried
        shorter).
    forcing : callable, optional
        ``forcing(t)`` updates time-dependent boundary data before a residual or a stage at
        time t.
    outflow, inflow : callable, optional
        ``outflow(y, t)`` (n, ...) and ``inflow(t)`` (n,): the volume fluxes into the bed and
        from the feed, for the bed and conservation accounting (None: neither).
    """

    time_dependent_feed = True
    """Whether ``inflow(t)`` depends on t (the controller then samples the feed in each
    step); the fed-layer solve sets it from its problem."""

    def __init__(self, problem: SegregationProblem, mass: NDArray, tol: float,
                 max_sweeps: int, forcing: Callable[[float], None] | None = None,
                 outflow: Callable[[NDArray, float], NDArray] | None = None,
                 inflow: Callable[[float], NDArray] | None = None) -> None:
        self.problem = problem
        self.mass = mass
        self.tol, self.max_sweeps = tol, max_sweeps
        self._forcing, self._outflow, self._inflow = forcing, outflow, inflow
        self.sweeps = 0
        self.max_sweeps_used = 0

    @property
    def is_root(self) -> bool:
        return self.problem.is_root

    def _flat(self, y: NDArray) -> NDArray:
        return np.asarray(y).reshape(self.problem.n, -1)

    def residual(self, y: NDArray, t: float) -> NDArray:
        if self._forcing is not None:
            self._forcing(t)
        self.problem.set_global_values(self._flat(y))
        return self.problem.residual().reshape(self.mass.shape)

    def stage(self, sigma: float, rhs: NDArray, guess: NDArray, t: float) -> NDArray:
        if self._forcing is not None:
            self._forcing(t)
        sweeps, distance = self.problem.stage(1.0 / sigma,
                                              self._flat(rhs / (sigma * self.mass)),
                                              self._flat(guess), self.tol, self.max_sweeps)
        self.sweeps += sweeps
        self.max_sweeps_used = max(self.max_sweeps_used, sweeps)
        if not distance < self.tol:
            raise ConvergenceError(f"FiPy sweeps did not converge in {self.max_sweeps} "
                                   f"(distance to the stage estimated {distance:.3g}, "
                                   f"tolerance {self.tol:g})")
        return self.problem.global_values.reshape(self.mass.shape)

    def outflow(self, y: NDArray, t: float) -> NDArray | None:
        return None if self._outflow is None else self._outflow(y, t)

    def inflow(self, t: float) -> NDArray | None:
        return None if self._inflow is None else self._inflow(t)

    def counts(self) -> StageCounts:
        """The sweeps, the ranks and FiPy's solver suite (and frees FiPy's solver objects:
        the run is over)."""
        collect_solver_garbage()
        return StageCounts(sweeps=self.sweeps, max_sweeps_per_stage=self.max_sweeps_used,
                           ranks=self.problem.ranks, solver_suite=solver_suite())


def chute_stages(classes: SizeClasses, s: NDArray | ConcentrationLaw,
                 shear: Callable[[NDArray], NDArray], Gamma: float, cells: int,
                 weight: NDArray, fitted: bool, shared: bool, tol: float, max_sweeps: int,
                 diffusivity: Callable[[NDArray], NDArray] | None = None) -> FipyStages:
    """The chute (z/delta in [-1, 0], ``cells`` equal cells) on a FiPy Grid1D, with the
    shear factor ``shear(z)`` (times the segregation closure's factor), D/D_ref
    ``diffusivity(z)`` (1 by default) at the faces, and transient coefficient ``weight``
    (1 in time; u(z) down the chute)."""
    mesh = fp.Grid1D(nx=cells, dx=1.0 / cells) + ((-1.0,),)
    faces = np.asarray(mesh.faceCenters)[0]
    d = 1.0 if diffusivity is None else np.asarray(diffusivity(faces), float)
    initial = np.repeat(classes.fractions[:, None], cells, axis=1)
    transient = 1.0 if np.all(weight == 1.0) else weight
    problem = SegregationProblem(mesh, s, initial, Gamma * shear(faces), d,
                                 transient=transient, fitted=fitted, shared=shared)
    mass = np.broadcast_to(np.asarray(weight, float) / cells, (classes.n, cells))
    return FipyStages(problem, mass, tol, max_sweeps)


def _nearest(edges: NDArray, values: NDArray) -> NDArray:
    """Index of the edge nearest to each value."""
    k = np.clip(np.searchsorted(edges, values), 1, edges.size - 1)
    return np.where(values - edges[k - 1] < edges[k] - values, k - 1, k)


def _inside(edges: NDArray, values: NDArray) -> NDArray:
    """Index of the interval holding each value (strictly inside one)."""
    return np.clip(np.searchsorted(edges, values) - 1, 0, edges.size - 2)


class LayerMesh:
    """A fed layer's grid (a :class:`~fipy_seg.geometries.fed_layer.LayerGeometry`'s edges)
    as a FiPy mesh, with the column and row of each local cell and face, so that the terms
    take their coefficients from the scheme's :class:`LayerFluxes`."""

    def __init__(self, edges: NDArray, z_edges: NDArray, cylindrical: bool) -> None:
        widths, heights = np.diff(edges), np.diff(z_edges)
        nx, nz = widths.size, heights.size
        self.edges, self.z_edges = edges, z_edges
        # A translated FiPy mesh (mesh + vector) forgets its partition under MPI (its global
        # cell count becomes the rank's own), so no mesh here is translated: the cone's grid
        # is built at its origin (the cylindrical volumes need the true radius), the planar
        # heap's at (0, 0), and ``shift`` carries its coordinates to the geometry's.
        origin = np.array([[float(edges[0])], [float(z_edges[0])]])
        if cylindrical:
            self.mesh = fp.CylindricalGrid2D(dr=widths, dz=heights, nr=nx, nz=nz,
                                             origin=tuple(map(tuple, origin)))
            shift = np.zeros((2, 1))
        else:
            self.mesh = fp.Grid2D(dx=widths, dy=heights, nx=nx, ny=nz)
            shift = origin
        s, z = np.asarray(self.mesh.cellCenters) + shift
        self.column, self.row = _inside(edges, s), _inside(z_edges, z)
        self.volume = np.asarray(self.mesh.cellVolumes)
        self.widths = widths[self.column]
        sf, zf = np.asarray(self.mesh.faceCenters) + shift
        self.along = np.abs(np.asarray(self.mesh.faceNormals)[0]) > 0.5
        self.face_column = np.where(self.along, _nearest(edges, sf), _inside(edges, sf))
        self.face_row = np.where(self.along, _inside(z_edges, zf), _nearest(z_edges, zf))
        self.area = face_areas(self.mesh)

    def velocity(self, f: LayerFluxes) -> NDArray:
        """Face-normal velocities (2, faces): each face's flux over its area, so the FiPy
        flow carries exactly the scheme's fluxes (divergence-free cell by cell)."""
        along, col, row = self.along, self.face_column, self.face_row
        vel = np.zeros((2, along.size))
        vel[0, along] = f.qx[col[along], row[along]] / self.area[along]
        vel[1, ~along] = f.qz[col[~along], row[~along]] / self.area[~along]
        return vel

    def z_faces(self, values: NDArray) -> NDArray:
        """An array of the interior z faces (nx, nz - 1), like ``LayerFluxes.shear``, on the
        mesh's faces (faces,); zero elsewhere (unused there)."""
        col, row = self.face_column, self.face_row
        inner = ~self.along & (row > 0) & (row < self.z_edges.size - 1)
        out = np.zeros(self.along.size)
        out[inner] = values[col[inner], row[inner] - 1]
        return out

    def sink(self, f: LayerFluxes) -> NDArray:
        """Base outflow rate per unit volume of the bottom cells (cells,) [1/s]."""
        base = f.base[self.column]
        return np.where(self.row == 0, base / self.volume, 0.0)

    def source(self, f: LayerFluxes, feed: NDArray) -> NDArray:
        """Inlet source per class (n, cells) [1/s]: the inflow through each first-column
        cell's inlet face over its volume, times the feed composition."""
        inflow = np.where(self.column == 0, f.qx[0, self.row] / self.volume, 0.0)
        return np.outer(feed, inflow)


def layer_stages(edges: NDArray, z_edges: NDArray, cylindrical: bool,
                 s: NDArray | ConcentrationLaw,
                 fluxes: Callable[[float], LayerFluxes],
                 closures: Callable[[float], FaceClosures], feed: Callable[[float], NDArray],
                 fitted: bool, along: str, tol: float, max_sweeps: int,
                 outflow: Callable[[NDArray, float], NDArray],
                 inflow: Callable[[float], NDArray],
                 streamwise: float | None = None) -> FipyStages:
    """A fed layer on FiPy: ``fluxes(t)``, ``closures(t)`` and ``feed(t)`` are the scheme's
    arrays (the flow; D and the segregation factor b on the z faces, S_f = b_f s) and the
    feed composition at time t (the same functions the numpy engine uses); ``streamwise``:
    the constant D between columns (None: no streamwise diffusion)."""
    lm = LayerMesh(edges, z_edges, cylindrical)
    n, nz, nx = len(s_bound(s)), z_edges.size - 1, edges.size - 1
    f0, k0, c0 = fluxes(0.0), closures(0.0), feed(0.0)
    problem = SegregationProblem(lm.mesh, s, np.repeat(c0[:, None], nz * nx, axis=1),
                                 lm.z_faces(k0.percolation_shear(f0)),
                                 lm.z_faces(k0.diffusivity), velocity=lm.velocity(f0),
                                 widths=lm.widths, sink=lm.sink(f0), source=lm.source(f0, c0),
                                 fitted=fitted, along=along, streamwise=streamwise)
    state = {"fluxes": f0, "closures": k0, "feed": c0}

    def forcing(t: float) -> None:
        f, k, c = fluxes(t), closures(t), feed(t)
        if f is not state["fluxes"]:
            problem.set_velocity(lm.velocity(f), update=False)
            problem.set_sink(lm.sink(f))
        if f is not state["fluxes"] or k is not state["closures"]:
            problem.set_shear(lm.z_faces(k.percolation_shear(f)), lm.z_faces(k.diffusivity),
                              update=False)
        if f is not state["fluxes"] or not np.array_equal(c, state["feed"]):
            problem.set_source(lm.source(f, c))
        state.update(fluxes=f, closures=k, feed=c)

    mass = np.broadcast_to(f0.volume.T, (n, nz, nx))
    return FipyStages(problem, mass, tol, max_sweeps, forcing, outflow, inflow)
