"""Fed flowing layers on a structured (along, z) mesh: what the planar heap and the cone share.

A geometry supplies a FiPy mesh (Grid2D, or CylindricalGrid2D whose volumes and areas are per
radian), a stream function Psi(s, z) giving the volumetric flux between two points in the
mesh's area measure (per unit gap width, or per radian), and the shear rate. From them this
module builds, for any such geometry:

* face velocities (flux difference over face area: divergence-free cell by cell),
* the flux-form inlet source of the first column and the base outflow sink of the bottom row,
* the :class:`~fipy_seg.steady2d.LayerFluxes` of the direct steady solver,

and runs the steady (:func:`solve_layer_steady`) and transient (:func:`solve_layer_transient`)
solves shared by :mod:`fipy_seg.heap` and :mod:`fipy_seg.cone`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fipy_seg.percolation import (LogRatioLaw, PercolationLaw, check_fit_range, check_monotonic,
                                  s_matrix)
from fipy_seg.problem import SegregationProblem
from fipy_seg.results import HeapResult, mixture_diagnostics
from fipy_seg.sizes import SizeClasses, check_diameters, check_fractions
from fipy_seg.solvers import march
from fipy_seg.steady2d import LayerFluxes, march_steady
from fipy_seg.suite import solver_suite

MIN_CELLS = 4
"""Fewest cells accepted along each axis."""


def check_positive(**values: float) -> None:
    """Raise ``ValueError`` naming the first argument that is not a finite number > 0."""
    for name, v in values.items():
        if isinstance(v, bool) or not np.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be finite and > 0, got {v!r}")


def check_cells(**values: int) -> None:
    for name, v in values.items():
        if isinstance(v, bool) or int(v) != v or v < MIN_CELLS:
            raise ValueError(f"{name} must be an integer >= {MIN_CELLS}, got {v!r}")


class LayerGeometry:
    """Base class; subclasses set ``mesh``, ``start``, ``length``, ``delta``, ``nx``, ``nz``
    and implement :meth:`psi` and :meth:`shear_at`."""

    mesh = None
    start: float
    length: float
    delta: float
    nx: int
    nz: int

    def psi(self, s: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        raise NotImplementedError

    def shear_at(self, s: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        raise NotImplementedError

    @property
    def ds(self) -> float:
        return self.length / self.nx

    @property
    def dz(self) -> float:
        return self.delta / self.nz

    @property
    def x(self) -> NDArray:
        """Cell centres along the layer (x or r) [m]."""
        return self.start + (np.arange(self.nx) + 0.5) * self.ds

    @property
    def z(self) -> NDArray:
        return -self.delta + (np.arange(self.nz) + 0.5) * self.dz

    def _face_fluxes(self, rate: float) -> NDArray:
        """Volumetric flux through every face along its +axis direction (faces,)."""
        sf, zf = np.asarray(self.mesh.faceCenters)
        along = np.abs(np.asarray(self.mesh.faceNormals)[0]) > 0.5
        flux = np.empty(self.mesh.numberOfFaces)
        h = 0.5 * self.dz
        flux[along] = self.psi(sf[along], zf[along] + h, rate) - self.psi(sf[along],
                                                                        zf[along] - h, rate)
        h = 0.5 * self.ds
        across = ~along
        flux[across] = -(self.psi(sf[across] + h, zf[across], rate)
                         - self.psi(sf[across] - h, zf[across], rate))
        return flux

    def face_velocity(self, rate: float = 1.0) -> NDArray:
        """Face-normal velocities (2, faces) [m/s]: face flux over face area."""
        flux = self._face_fluxes(rate) / np.asarray(self.mesh._faceAreas)
        along = np.abs(np.asarray(self.mesh.faceNormals)[0]) > 0.5
        vel = np.zeros((2, self.mesh.numberOfFaces))
        vel[0, along] = flux[along]
        vel[1, ~along] = flux[~along]
        return vel

    def shear(self, rate: float = 1.0) -> NDArray:
        """Shear rate at every face centre [1/s]."""
        sf, zf = np.asarray(self.mesh.faceCenters)
        return self.shear_at(sf, zf, rate)

    def measure(self, s: NDArray) -> NDArray:
        """Weight of the mesh's area measure at coordinate s along the layer: 1 for a planar
        layer (per unit gap width), r for an axisymmetric one (per radian)."""
        return np.ones_like(np.asarray(s, dtype=float))

    def inflow_total(self, rate: float = 1.0) -> float:
        """Volumetric inflow through the inlet (in the mesh's measure)."""
        return float(self.psi(self.start, 0.0, rate) - self.psi(self.start, -self.delta, rate))

    def _inflow_at(self, z: NDArray, rate: float) -> NDArray:
        flux = (self.psi(self.start, z + 0.5 * self.dz, rate)
                - self.psi(self.start, z - 0.5 * self.dz, rate))
        return flux / (self.measure(self.x[0]) * self.ds * self.dz)

    def _outflow_at(self, s: NDArray, rate: float) -> NDArray:
        z = -self.delta
        flux = self.psi(s + 0.5 * self.ds, z, rate) - self.psi(s - 0.5 * self.ds, z, rate)
        return flux / (self.measure(s) * self.ds * self.dz)

    def inflow(self, rate: float = 1.0) -> NDArray:
        """Inflow per unit volume of each inlet cell, bottom to top [1/s]."""
        return self._inflow_at(self.z, rate)

    def outflow(self, rate: float = 1.0) -> NDArray:
        """Outflow through the base per unit volume of each bottom cell [1/s]."""
        return self._outflow_at(self.x, rate)

    @property
    def volumes(self) -> NDArray:
        """Cell volumes (nx, nz) of the whole grid, in the mesh's measure."""
        return np.outer(self.measure(self.x) * self.ds, np.full(self.nz, self.dz))

    def _mesh_cells(self) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Centres (s, z) of the mesh's cells and masks of the inlet column and the base row.

        Built from the mesh's own cells, so on a mesh partitioned by FiPy across MPI ranks
        they cover the local cells (ghosts included), in the local order.
        """
        s, z = np.asarray(self.mesh.cellCenters)
        return s, z, s < self.start + self.ds, z < -self.delta + self.dz

    def source(self, feed: NDArray, rate: float = 1.0) -> NDArray:
        """Inlet source per class (n, cells of the mesh) [1/s] for feed fractions ``feed``."""
        _, z, inlet, _ = self._mesh_cells()
        out = np.zeros((len(feed), z.size))
        out[:, inlet] = np.outer(feed, self._inflow_at(z[inlet], rate))
        return out

    def sink(self, rate: float = 1.0) -> NDArray:
        """Base outflow rate per unit volume (cells of the mesh,) [1/s]."""
        s, _, _, base = self._mesh_cells()
        out = np.zeros(s.size)
        out[base] = self._outflow_at(s[base], rate)
        return out

    def layer_fluxes(self) -> LayerFluxes:
        """The same flow as face-integrated fluxes per column and row, for the steady marcher."""
        se = self.start + np.arange(self.nx + 1) * self.ds
        ze = -self.delta + np.arange(self.nz + 1) * self.dz
        psi = self.psi(se[:, None], ze[None, :])                          # (nx+1, nz+1)
        zf = ze[1:-1]
        volume = self.volumes
        return LayerFluxes(qx=psi[:, 1:] - psi[:, :-1], qz=-(psi[1:, :] - psi[:-1, :]),
                           area_z=volume[:, 0] / self.dz, volume=volume, dz=self.dz,
                           shear=self.shear_at(self.x[:, None], zf[None, :]))


def prepare(diameters: ArrayLike, feed_fractions, D: float, B: float,
            law: PercolationLaw | None) -> tuple[SizeClasses, NDArray, PercolationLaw]:
    """Validate the mixture inputs of a layer solve; return (classes, S matrix [m], law)."""
    a = check_diameters(diameters)
    check_positive(D=D)
    law = LogRatioLaw(B) if law is None else law
    if isinstance(law, LogRatioLaw):
        check_fit_range(a)
    s = s_matrix(a, law)
    check_monotonic(a, s)
    if callable(feed_fractions):
        first = check_fractions(feed_fractions(0.0), "feed_fractions(0)", n=a.size)
        return SizeClasses(a, first), s, law
    return SizeClasses(a, check_fractions(feed_fractions, "feed_fractions", n=a.size)), s, law


def _result(phi: NDArray, classes: SizeClasses, s: NDArray, geom: LayerGeometry,
            params: dict, diagnostics: dict, feed_now: NDArray, rate_now: float,
            result_type: type[HeapResult]) -> HeapResult:
    phi = phi.reshape(classes.n, geom.nz, geom.nx)
    deposit = phi[:, 0, :]
    inflow = rate_now * geom.inflow_total(rate_now) * feed_now
    outflow = deposit @ (geom.outflow(rate_now) * geom.volumes[:, 0])
    diagnostics = {**diagnostics, "mass_balance": ((outflow - inflow) / inflow).tolist(),
                   **mixture_diagnostics(phi)}
    return result_type(x=geom.x, z=geom.z, L=geom.start + geom.length, phi=phi,
                       classes=classes, parameters=params, diagnostics=diagnostics, s=s)


def solve_layer_steady(geom: LayerGeometry, classes: SizeClasses, s: NDArray, D: float,
                       params: dict, result_type: type[HeapResult], fitted: bool = True,
                       second_order: bool = True, tol: float = 1e-12) -> HeapResult:
    """Direct steady solve of a fed layer (:func:`fipy_seg.steady2d.march_steady`)."""
    phi, rep = march_steady(s, classes.fractions, geom.layer_fluxes(), float(D),
                            second_order=second_order, fitted=fitted, tol=tol)
    params = dict(params, fitted=fitted, second_order=second_order, tol=tol)
    diagnostics = {"newton_iterations": rep.iterations,
                   "max_newton_iterations_per_column": rep.max_iterations,
                   "residual": rep.residual, "limited_columns": rep.limited_columns}
    return _result(phi, classes, s, geom, params, diagnostics, classes.fractions, 1.0,
                   result_type)


def solve_layer_transient(geom: LayerGeometry, classes: SizeClasses, s: NDArray, D: float,
                          params: dict, result_type: type[HeapResult],
                          feed_fractions, t_end: float | None,
                          rate: Callable[[float], float] | None = None,
                          initial: NDArray | None = None, fitted: bool = True,
                          along: str = "linear", steady_tol: float | None = None,
                          tol: float = 1e-10, dt0: float = 1e-3, dt_max: float = 0.5,
                          record: bool = False, progress: bool | None = None,
                          checkpoint: str | None = None, checkpoint_every: int = 20,
                          resume: bool = False) -> HeapResult:
    """FiPy transient of a fed layer; arguments as in :func:`fipy_seg.heap.solve_transient`."""
    if t_end is None and steady_tol is None:
        raise ValueError("give t_end (seconds) or steady_tol (1/s)")
    if t_end is not None:
        check_positive(t_end=t_end)
    cells = geom.mesh.globalNumberOfCells
    if initial is None:
        initial = np.repeat(classes.fractions[:, None], cells, axis=1)
    else:
        initial = np.asarray(initial, dtype=float).reshape(classes.n, cells)
    problem = SegregationProblem(geom.mesh, s, initial, geom.shear(), D,
                                 velocity=geom.face_velocity(), sink=geom.sink(),
                                 source=geom.source(classes.fractions), fitted=fitted,
                                 along=along, streamwise_diffusion=False)
    state = {"feed": classes.fractions, "rate": 1.0}

    def forcing(t: float) -> None:
        feed = (check_fractions(feed_fractions(t), "feed_fractions(t)", n=classes.n)
                if callable(feed_fractions) else classes.fractions)
        r = 1.0 if rate is None else float(rate(t))
        if not np.isfinite(r) or r <= 0:
            raise ValueError(f"rate(t) must be finite and > 0, got {r!r} at t = {t:g}")
        if r != state["rate"]:
            problem.set_velocity(geom.face_velocity(r))
            problem.set_sink(geom.sink(r))
            problem.set_shear(geom.shear(r), update=False)
        if r != state["rate"] or not np.array_equal(feed, state["feed"]):
            problem.set_source(geom.source(feed, r))
        state.update(feed=feed, rate=r)

    time_dependent = callable(feed_fractions) or rate is not None
    rep = march(problem, t_end=t_end, steady_tol=steady_tol, dt0=dt0, dt_max=dt_max, tol=tol,
                record=record, progress=progress,
                forcing=forcing if time_dependent else None, checkpoint=checkpoint,
                checkpoint_every=checkpoint_every, resume=resume)
    params = dict(params, fitted=fitted, along=along, tol=tol, t_end=t_end,
                  steady_tol=steady_tol, time_dependent_feed=time_dependent)
    diagnostics = {"steps": rep.steps, "rejected_steps": rep.rejected, "sweeps": rep.sweeps,
                   "max_sweeps_per_step": rep.max_sweeps_used, "final_rate": rep.rate,
                   "steady": rep.steady, "time": rep.time, "solver_suite": solver_suite(),
                   "ranks": problem.ranks}
    res = _result(problem.global_values, classes, s, geom, params, diagnostics, state["feed"],
                  state["rate"], result_type)
    if rep.frames:
        res.history = np.array(rep.frames).reshape(-1, classes.n, geom.nz, geom.nx)
        res.history_axis = np.array(rep.times)
    return res
