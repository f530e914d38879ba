"""Quasi-2D bounded heap (paper section 2, figure 1): the flowing layer and the deposited bed.

Frame rising with the heap; x along the free surface from the inlet (0 <= x <= L), z normal
to it (-delta <= z <= 0), SI units throughout. Per class (paper eq. 2.5)

    dc_i/dt + div(u c_i) + d/dz(w_p,i c_i) = D lap c_i,   w_p,i = gammadot sum_j S_ij c_j,

with the kinematics of :func:`fipy_seg.kinematics.heap_velocity` (feed q per unit gap width)
and boundary conditions (physics.md 3):

* inlet x = 0, flux form: u c_i - D dc_i/dx = u c_feed,i (a source in the first column);
* free surface z = 0 and end wall x = L: zero flux (FiPy's default on exterior faces);
* base z = -delta: grains leave with the bulk flow w = -q/L into the static bed (an implicit
  sink in the bottom row); no percolation or diffusive flux. The bed's composition, the
  "deposit", is the concentration of the bottom cells.

Face velocities come from differences of the stream function, so the discrete flow is
divergence-free cell by cell and the inflow equals the outflow exactly: at steady state the
deposit averaged along x equals the feed, per class.
"""

from __future__ import annotations

from collections.abc import Callable

import fipy as fp
import numpy as np
from numpy.typing import ArrayLike, NDArray

from fipy_seg.kinematics import heap_shear_rate, heap_stream_function
from fipy_seg.percolation import (LogRatioLaw, PercolationLaw, check_fit_range, check_monotonic,
                                  s_matrix)
from fipy_seg.problem import SegregationProblem, solver_suite
from fipy_seg.results import HeapResult, mixture_diagnostics
from fipy_seg.sizes import SizeClasses, check_diameters, check_fractions
from fipy_seg.solvers import march
from fipy_seg.steady2d import LayerFluxes, march_steady

__all__ = ["HeapGeometry", "solve_steady", "solve_transient"]

MIN_CELLS = 4
"""Fewest cells accepted along each axis."""


class HeapGeometry:
    """Mesh, face velocity, shear rate and boundary terms of the bounded-heap flowing layer.

    Parameters
    ----------
    L, delta : float
        Length of the flowing layer along the surface and its depth [m].
    q : float
        Feed rate per unit gap width [m^2/s] (see :func:`fipy_seg.kinematics.heap_feed_rate`).
    k : float
        Decay constant of the exponential velocity profile (2.3: u is 10 % of the surface
        value at z = -delta).
    nx, nz : int
        Cells along and across the layer.
    """

    def __init__(self, L: float, delta: float, q: float, k: float, nx: int, nz: int) -> None:
        for name, v in (("L", L), ("delta", delta), ("q", q), ("k", k)):
            if isinstance(v, bool) or not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        for name, v in (("nx", nx), ("nz", nz)):
            if isinstance(v, bool) or int(v) != v or v < MIN_CELLS:
                raise ValueError(f"{name} must be an integer >= {MIN_CELLS}, got {v!r}")
        self.L, self.delta, self.q, self.k = float(L), float(delta), float(q), float(k)
        self.nx, self.nz = int(nx), int(nz)
        self.dx, self.dz = self.L / self.nx, self.delta / self.nz
        self.mesh = fp.Grid2D(nx=self.nx, ny=self.nz, dx=self.dx, dy=self.dz) + ((0.0,), (-self.delta,))
        xc, zc = np.asarray(self.mesh.cellCenters)
        self.x = xc[: self.nx]
        self.z = zc[:: self.nx]
        self.inlet_cells = np.nonzero(np.isclose(xc, self.dx / 2))[0]
        self.base_cells = np.nonzero(np.isclose(zc, -self.delta + self.dz / 2))[0]

    def psi(self, x: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        return heap_stream_function(x, z, rate * self.q, self.L, self.delta, self.k)

    def face_velocity(self, rate: float = 1.0) -> NDArray:
        """Face-normal velocities (2, faces) from stream-function differences [m/s]."""
        xf, zf = np.asarray(self.mesh.faceCenters)
        normals = np.asarray(self.mesh.faceNormals)
        vel = np.zeros((2, self.mesh.numberOfFaces))
        vertical = np.abs(normals[0]) > 0.5
        h = 0.5 * self.dz
        vel[0, vertical] = (self.psi(xf[vertical], zf[vertical] + h, rate)
                            - self.psi(xf[vertical], zf[vertical] - h, rate)) / self.dz
        h = 0.5 * self.dx
        horiz = ~vertical
        vel[1, horiz] = -(self.psi(xf[horiz] + h, zf[horiz], rate)
                          - self.psi(xf[horiz] - h, zf[horiz], rate)) / self.dx
        return vel

    def shear(self, rate: float = 1.0) -> NDArray:
        """gammadot = du/dz at every face centre [1/s]."""
        xf, zf = np.asarray(self.mesh.faceCenters)
        return heap_shear_rate(xf, zf, rate * self.q, self.L, self.delta, self.k)

    def inflow(self, rate: float = 1.0) -> NDArray:
        """Volume inflow rate per unit volume of each inlet cell [1/s] (sums to q over the inlet)."""
        z = np.asarray(self.mesh.cellCenters)[1][self.inlet_cells]
        flux = self.psi(0.0, z + 0.5 * self.dz, rate) - self.psi(0.0, z - 0.5 * self.dz, rate)
        return flux / (self.dx * self.dz)

    def outflow(self, rate: float = 1.0) -> NDArray:
        """Outflow rate per unit volume of each base cell [1/s], q/(L dz)."""
        x = np.asarray(self.mesh.cellCenters)[0][self.base_cells]
        z = -self.delta
        flux = self.psi(x + 0.5 * self.dx, z, rate) - self.psi(x - 0.5 * self.dx, z, rate)
        return flux / (self.dx * self.dz)

    def source(self, feed: NDArray, rate: float = 1.0) -> NDArray:
        """Inlet source per class (n, cells) [1/s] for feed fractions ``feed``."""
        out = np.zeros((len(feed), self.mesh.numberOfCells))
        out[:, self.inlet_cells] = np.outer(feed, self.inflow(rate))
        return out

    def sink(self, rate: float = 1.0) -> NDArray:
        out = np.zeros(self.mesh.numberOfCells)
        out[self.base_cells] = self.outflow(rate)
        return out

    def layer_fluxes(self) -> LayerFluxes:
        """The same flow as face-integrated fluxes per column and row, for the steady marcher."""
        xe = np.arange(self.nx + 1) * self.dx
        ze = -self.delta + np.arange(self.nz + 1) * self.dz
        psi = self.psi(xe[:, None], ze[None, :])                          # (nx+1, nz+1)
        zf = ze[1:-1]
        return LayerFluxes(qx=psi[:, 1:] - psi[:, :-1], qz=-(psi[1:, :] - psi[:-1, :]),
                           area_z=np.full(self.nx, self.dx),
                           volume=np.full((self.nx, self.nz), self.dx * self.dz), dz=self.dz,
                           shear=heap_shear_rate(self.x[:, None], zf[None, :], self.q, self.L,
                                                 self.delta, self.k))


def _prepare(diameters, feed_fractions, D, B, law):
    a = check_diameters(diameters)
    if isinstance(D, bool) or not np.isfinite(D) or D <= 0:
        raise ValueError(f"D must be finite and > 0, got {D!r}")
    law = LogRatioLaw(B) if law is None else law
    if isinstance(law, LogRatioLaw):
        check_fit_range(a)
    s = s_matrix(a, law)
    check_monotonic(a, s)
    if callable(feed_fractions):
        first = check_fractions(feed_fractions(0.0), "feed_fractions(0)", n=a.size)
        return SizeClasses(a, first), s, law
    return SizeClasses(a, check_fractions(feed_fractions, "feed_fractions", n=a.size)), s, law


def _build(classes: SizeClasses, s: NDArray, geom: HeapGeometry, D: float, fitted: bool,
           along: str, initial: NDArray | None) -> SegregationProblem:
    cells = geom.mesh.numberOfCells
    if initial is None:
        initial = np.repeat(classes.fractions[:, None], cells, axis=1)
    return SegregationProblem(geom.mesh, s, initial, geom.shear(), D,
                              velocity=geom.face_velocity(), sink=geom.sink(),
                              source=geom.source(classes.fractions), fitted=fitted,
                              along=along, streamwise_diffusion=False)


def _result(phi: NDArray, classes: SizeClasses, s: NDArray, geom: HeapGeometry,
            params: dict, diagnostics: dict, feed_now: NDArray, rate_now: float
            ) -> HeapResult:
    phi = phi.reshape(classes.n, geom.nz, geom.nx)
    deposit = phi[:, 0, :]
    inflow = rate_now * geom.q * feed_now
    outflow = deposit @ (geom.outflow(rate_now) * geom.dx * geom.dz)
    diagnostics = {**diagnostics, "mass_balance": ((outflow - inflow) / inflow).tolist(),
                   **mixture_diagnostics(phi)}
    return HeapResult(x=geom.x, z=geom.z, L=geom.L, phi=phi, classes=classes,
                      parameters=params, diagnostics=diagnostics, s=s)


def _march_result(problem: SegregationProblem, classes, s, geom, params, rep, feed_now,
                  rate_now) -> HeapResult:
    diagnostics = {"steps": rep.steps, "rejected_steps": rep.rejected, "sweeps": rep.sweeps,
                   "max_sweeps_per_step": rep.max_sweeps_used, "final_rate": rep.rate,
                   "steady": rep.steady, "time": rep.time, "solver_suite": solver_suite()}
    res = _result(problem.values, classes, s, geom, params, diagnostics, feed_now, rate_now)
    if rep.frames:
        res.history = np.array(rep.frames).reshape(-1, classes.n, geom.nz, geom.nx)
        res.history_axis = np.array(rep.times)
    return res


def solve_steady(diameters: ArrayLike, feed_fractions: ArrayLike, L: float, delta: float,
                 q: float, D: float, k: float = 2.3, B: float = 0.26, nx: int = 200,
                 nz: int = 40, law: PercolationLaw | None = None, fitted: bool = True,
                 second_order: bool = True, tol: float = 1e-12) -> HeapResult:
    """Steady segregation in the flowing layer of a bounded heap (direct solve).

    Marches the steady balance along the flow column by column with Newton's method
    (:mod:`fipy_seg.steady2d`); :func:`solve_transient` run to steady state on FiPy reaches
    the same discrete solution.

    Parameters
    ----------
    diameters : array_like (n,)
        Class diameters [m].
    feed_fractions : array_like (n,)
        Volume fractions of the feed (sum 1).
    L, delta : float
        Flowing-layer length [m] (the heap width W for figure 1) and depth [m].
    q : float
        Feed rate per unit gap width [m^2/s]: mdot / (rho_b T)
        (:func:`fipy_seg.kinematics.heap_feed_rate`).
    D : float
        Diffusion coefficient [m^2/s].
    k : float
        Velocity-profile decay constant (dimensionless; 2.3).
    B : float
        Prefactor of S = B min(a_i, a_j) ln(a_i/a_j); ``law`` overrides it (S in metres).
    nx, nz : int
        Cells along and across the layer.
    fitted, second_order : bool
        Exponential fitting of the pair fluxes across the layer; linear upwind extrapolation
        along it. Either off gives first order in that direction.
    tol : float
        Bound on the last Newton update in each column.

    Returns
    -------
    HeapResult
        ``.x_over_L`` (nx,), ``.deposit`` (n, nx), ``.phi`` (n, nz, nx), diagnostics
        (Newton iterations, final residual, per-class mass balance, max |sum c - 1|).
    """
    classes, s, law = _prepare(diameters, feed_fractions, D, B, law)
    geom = HeapGeometry(L, delta, q, k, nx, nz)
    phi, rep = march_steady(s, classes.fractions, geom.layer_fluxes(), float(D),
                            second_order=second_order, fitted=fitted, tol=tol)
    params = dict(L=L, delta=delta, q=q, D=D, k=k, law=repr(law), nx=nx, nz=nz, fitted=fitted,
                  second_order=second_order, tol=tol, method="heap-steady-march")
    diagnostics = {"newton_iterations": rep.iterations,
                   "max_newton_iterations_per_column": rep.max_iterations,
                   "residual": rep.residual, "limited_columns": rep.limited_columns}
    return _result(phi, classes, s, geom, params, diagnostics, classes.fractions, 1.0)


def solve_transient(diameters: ArrayLike,
                    feed_fractions: ArrayLike | Callable[[float], ArrayLike], L: float,
                    delta: float, q: float, D: float, t_end: float | None, k: float = 2.3,
                    B: float = 0.26, rate: Callable[[float], float] | None = None,
                    nx: int = 200, nz: int = 40, law: PercolationLaw | None = None,
                    initial: NDArray | None = None, fitted: bool = True,
                    along: str = "linear", steady_tol: float | None = None,
                    tol: float = 1e-10, dt0: float = 1e-3, dt_max: float = 0.5,
                    record: bool = False, progress: bool | None = None,
                    checkpoint: str | None = None, checkpoint_every: int = 20,
                    resume: bool = False) -> HeapResult:
    """Transient heap on FiPy from ``initial`` (default: the feed everywhere).

    Runs to ``t_end`` [s], or with ``t_end=None`` until max |dc/dt| < ``steady_tol`` [1/s].
    ``feed_fractions`` may be a function of time t [s] returning the feed composition, and
    ``rate(t)`` a factor on q (the kinematics follow the feed quasi-steadily). ``along``
    picks the scheme along the layer (:data:`fipy_seg.problem.ALONG_SCHEMES`; "linear" is
    the scheme of :func:`solve_steady`). Other arguments as in :func:`solve_steady`;
    ``record`` keeps every step in ``history``; ``checkpoint`` and ``resume`` save the state
    on a schedule and continue from it (:func:`fipy_seg.solvers.march`).
    """
    if t_end is None and steady_tol is None:
        raise ValueError("give t_end (seconds) or steady_tol (1/s)")
    if t_end is not None and (not np.isfinite(t_end) or t_end <= 0):
        raise ValueError(f"t_end must be finite and > 0, got {t_end!r}")
    classes, s, law = _prepare(diameters, feed_fractions, D, B, law)
    geom = HeapGeometry(L, delta, q, k, nx, nz)
    if initial is not None:
        initial = np.asarray(initial, dtype=float).reshape(classes.n, -1)
    problem = _build(classes, s, geom, D, fitted, along, initial)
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
    params = dict(L=L, delta=delta, q=q, D=D, k=k, law=repr(law), nx=nx, nz=nz, fitted=fitted,
                  along=along, tol=tol, t_end=t_end, steady_tol=steady_tol,
                  method="heap-transient", time_dependent_feed=time_dependent)
    return _march_result(problem, classes, s, geom, params, rep, state["feed"], state["rate"])
