"""Fed flowing layers on a structured (along, z) grid: what the planar heap and the cone share.

A geometry supplies cell edges along the flow (graded spacings allowed), the layer depth and
the number of rows, a stream function Psi(s, z) giving the volumetric flux between two points
in the grid's area measure (per unit gap width, or per radian), the point velocity and the
shear rate. From them this module builds, for any such geometry:

* the face-integrated fluxes of :class:`~fipy_seg.schemes.flowing_layer.LayerFluxes` (differences of
  Psi: the discrete flow is divergence-free cell by cell, the inflow equals the outflow),
* the :class:`~fipy_seg.results.grid.Grid` a result carries,

and runs the steady (:func:`solve_layer_steady`) and transient (:func:`solve_layer_transient`)
solves shared by :mod:`fipy_seg.geometries.heap` and :mod:`fipy_seg.geometries.cone`. The transient
runs on the
adaptive TR-BDF2 engine (:mod:`fipy_seg.stepping.trbdf2`, each implicit stage a march of
:mod:`fipy_seg.schemes.flowing_layer`) or on FiPy (``engine="fipy"``,
:mod:`fipy_seg.backends.fipy.engine`);
both carry the same discretisation and reach the same steady state.

Plain numpy: this module never imports FiPy (the FiPy engine is imported when asked for).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fipy_seg.base import checks as check
from fipy_seg.physics.mixture import prepare_mixture
from fipy_seg.physics.percolation import LogRatioLaw, PercolationLaw
from fipy_seg.physics.sizes import SizeClasses
from fipy_seg.results.grid import Grid
from fipy_seg.results.pvd import SeriesWriter
from fipy_seg.results.result import Bed, LayerResult, mixture_diagnostics
from fipy_seg.schemes.flowing_layer import LayerFluxes, LayerScheme, MarchReport
from fipy_seg.schemes.grading import refined_sizes
from fipy_seg.stepping.settings import MarchSettings, check_run_length, march_settings
from fipy_seg.stepping.trbdf2 import integrate

MIN_CELLS = 4
"""Fewest cells accepted along each axis."""

ENGINES = ("numpy", "fipy")
METHODS = ("auto", "direct", "krylov")
GRADINGS = ("auto", "uniform")

KRYLOV_FROM = 20
"""``method="auto"`` uses the Newton-Krylov column solver from this many classes up (the
log-ratio law only; measured on the figure-1 heap: the two cost the same at 20 classes in a
transient, at 30 in a steady march)."""

BYTES_PER_UNKNOWN = 8.0 * 40
"""Memory per cell and class of the layer solvers (fields, fluxes, one column's Jacobian)."""


class LayerGeometry:
    """Base class of a fed layer's geometry; subclasses set ``kind``, ``edges`` (along the
    flow, [m]), ``z_edges`` (across the layer from -delta to 0, [m]), ``delta`` and
    ``length`` (L or R), and implement :meth:`psi`, :meth:`velocity_at` and
    :meth:`shear_at`."""

    kind: str
    edges: NDArray
    z_edges: NDArray
    delta: float
    length: float

    def psi(self, s: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        raise NotImplementedError

    def velocity_at(self, s: NDArray, z: NDArray, rate: float = 1.0
                    ) -> tuple[NDArray, NDArray]:
        raise NotImplementedError

    def shear_at(self, s: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        raise NotImplementedError

    def measure(self, s: NDArray) -> NDArray:
        """Weight of the area measure at coordinate s along the layer: 1 for a planar layer
        (per unit gap width), r for an axisymmetric one (per radian)."""
        return np.ones_like(np.asarray(s, dtype=float))

    @property
    def nx(self) -> int:
        return self.edges.size - 1

    @property
    def widths(self) -> NDArray:
        return np.diff(self.edges)

    @property
    def x(self) -> NDArray:
        """Cell centres along the layer (x or r) [m]."""
        return 0.5 * (self.edges[1:] + self.edges[:-1])

    @property
    def nz(self) -> int:
        return self.z_edges.size - 1

    @property
    def heights(self) -> NDArray:
        """Cell heights across the layer [m], from the base up."""
        return np.diff(self.z_edges)

    @property
    def z(self) -> NDArray:
        return 0.5 * (self.z_edges[1:] + self.z_edges[:-1])

    @property
    def area(self) -> NDArray:
        """Area of the z faces of each column in the area measure (dx, or r dr)."""
        return self.measure(self.x) * self.widths

    @property
    def volumes(self) -> NDArray:
        """Cell volumes (nx, nz) in the area measure: exact integrals over each cell."""
        return np.outer(self.area, self.heights)

    def fluxes(self, rate: float = 1.0) -> LayerFluxes:
        """The flow as face-integrated fluxes per column and row."""
        ze = self.z_edges
        psi = self.psi(self.edges[:, None], ze[None, :], rate)             # (nx+1, nz+1)
        return LayerFluxes(qx=psi[:, 1:] - psi[:, :-1], qz=-(psi[1:, :] - psi[:-1, :]),
                           area_z=self.area, volume=self.volumes, dz=np.diff(self.z),
                           shear=self.shear_at(self.x[:, None], ze[None, 1:-1], rate),
                           widths=self.widths)

    def grid(self, rate: float = 1.0) -> Grid:
        """The result's description of this geometry: edges, and velocity and shear at the
        cell centres."""
        S, Z = np.meshgrid(self.x, self.z)
        u, w = self.velocity_at(S, Z, rate)
        return Grid(self.kind, (self.edges, self.z_edges), np.stack([u.ravel(), w.ravel()]),
                    self.shear_at(S, Z, rate).ravel(), self.length)

    def sublayer_length(self, s_max: float, D: float) -> float:
        """The inlet sublayer thickness l = D / (s_max gammadot_max) [m], with gammadot_max
        the largest shear rate on the inlet face and s_max [m] the largest |S_ij|: where
        the feed enters, percolation and diffusion balance over this length."""
        z = self.z_edges
        shear = float(np.max(self.shear_at(np.full(z.size, self.edges[0]), z)))
        return D / (s_max * shear)

    def inflow_total(self, rate: float = 1.0) -> float:
        """Volumetric inflow through the inlet (in the area measure)."""
        s0 = self.edges[0]
        return float(self.psi(s0, 0.0, rate) - self.psi(s0, -self.delta, rate))

    def deposition_rate(self, rate: float = 1.0) -> float:
        """Speed at which the bed rises [m/s]: the outflow through the base per unit base
        area."""
        base = -self.delta
        outflow = self.psi(self.edges[-1], base, rate) - self.psi(self.edges[0], base, rate)
        return float(outflow / (self.measure(self.x) * self.widths).sum())


def cell_edges(start: float, stop: float, cells: Any, sizes: Any, name: str,
               sizes_name: str, extent: str) -> NDArray:
    """Cell edges from ``start`` to ``stop`` [m]: ``cells`` equal cells, or the given cell
    ``sizes`` [m] (any positive sizes, at least :data:`MIN_CELLS`, adding up to
    stop - start, which the error messages call ``extent``)."""
    if sizes is None:
        return np.linspace(start, stop, check.integer(name, cells, MIN_CELLS) + 1)
    w = check.real_array(sizes_name, sizes, ndim=1, unit="m")
    if w.size < MIN_CELLS or np.any(w <= 0):
        raise ValueError(f"{sizes_name} must hold at least {MIN_CELLS} positive cell sizes")
    if not np.isclose(w.sum(), stop - start, rtol=1e-9, atol=0):
        raise ValueError(f"{sizes_name} must add up to {extent} {stop - start:g} m, got "
                         f"{w.sum():g} m")
    return _edges(start, w * ((stop - start) / w.sum()))


def prepare_layer(geometry: Callable[[], LayerGeometry], diameters: Any, feed_fractions: Any,
                  B: Any, law: PercolationLaw | None, D: Any, grading: Any, widths: Any,
                  heights: Any) -> tuple[SizeClasses, NDArray, PercolationLaw, float,
                                         LayerGeometry, dict]:
    """Validated (classes, S, law, D, geometry, parameters) of a heap or cone solve: the
    mixture (the feed at t = 0 when ``feed_fractions`` is a function), D, the geometry
    ``geometry()`` graded by :func:`grade` (where no ``widths`` or ``heights`` were given)
    and its size checked against the machine's memory."""
    first = feed_fractions(0.0) if callable(feed_fractions) else feed_fractions
    classes, s, law = prepare_mixture(diameters, first, B, law,
                                      "feed_fractions(0)" if callable(feed_fractions)
                                      else "feed_fractions")
    D = check.positive("D", D, "m^2/s")
    geom = geometry()
    first = grade(geom, grading, s, D, widths is None, heights is None)
    check.problem_size(geom.nx * geom.nz, classes.n, BYTES_PER_UNKNOWN, False, "")
    params = dict(D=D, law=repr(law), nz=geom.nz,
                  grading=grading if isinstance(grading, str) else float(grading),
                  first_cell=first, own_widths=widths is not None,
                  own_heights=heights is not None)
    return classes, s, law, D, geom, params


def grade(geom: LayerGeometry, grading: Any, s: NDArray, D: float, along: bool,
          across: bool) -> float | None:
    """Refine ``geom``'s grid where the sublayers form; returns the first cell size asked
    for [m] (None for a uniform grid; :func:`~fipy_seg.schemes.grading.refined_sizes` keeps
    each axis's first cell at least a thousandth of its bulk spacing).

    ``grading``: "auto" (first cell = :meth:`LayerGeometry.sublayer_length`), "uniform", or
    a first cell size [m]. ``along``: refine towards the inlet; ``across``: towards the base
    and the free surface (:func:`fipy_seg.schemes.grading.refined_sizes`; the bulk spacing stays
    that of the uniform grid, so the grid gains cells and never coarsens).
    """
    if isinstance(grading, str):
        if check.choice("grading", grading, GRADINGS) == "uniform":
            return None
        s_max = float(np.abs(s).max())
        if s_max == 0:                  # one size: nothing segregates, no sublayers
            return None
        first = geom.sublayer_length(s_max, D)
    else:
        first = check.positive("grading", grading, "m")
    if along:
        start, stop = geom.edges[0], geom.edges[-1]
        geom.edges = _edges(start, refined_sizes(stop - start, geom.nx, first))
    if across:
        geom.z_edges = _edges(-geom.delta, refined_sizes(geom.delta, geom.nz, first,
                                                         start=True, end=True))
    return first


def _edges(start: float, sizes: NDArray) -> NDArray:
    return start + np.concatenate([[0.0], np.cumsum(sizes)])


def choose_method(method: str, n: int, law: PercolationLaw) -> str:
    """The column solver: "direct", or "krylov" for the log-ratio law (``"auto"``: from
    :data:`KRYLOV_FROM` classes up)."""
    check.choice("method", method, METHODS)
    eligible = isinstance(law, LogRatioLaw)
    if method == "krylov" and not eligible:
        raise ValueError("method='krylov' needs the default law S = B min ln (LogRatioLaw)")
    if method == "auto":
        method = "krylov" if (eligible and n >= KRYLOV_FROM) else "direct"
    return method


def _scheme(geom: LayerGeometry, classes: SizeClasses, s: NDArray, law: PercolationLaw,
            D: float, method: str, fitted: bool, second_order: bool, tol: float,
            rate: float = 1.0) -> LayerScheme:
    krylov = (classes.diameters, law.B) if method == "krylov" else None
    return LayerScheme(geom.fluxes(rate), s, D, method=method, law=krylov, rtol=tol,
                       fitted=fitted, second_order=second_order)


def _result(phi: NDArray, classes: SizeClasses, s: NDArray, geom: LayerGeometry,
            params: dict, diagnostics: dict, result_type: type[LayerResult],
            rate: float = 1.0, **extra: Any) -> LayerResult:
    phi = phi.reshape(classes.n, geom.nz, geom.nx)
    return result_type(grid=geom.grid(rate), phi=phi, classes=classes, parameters=params,
                       diagnostics={**diagnostics, **mixture_diagnostics(phi)}, s=s,
                       deposition_rate=geom.deposition_rate(rate), **extra)


def _balance(scheme: LayerScheme, phi: NDArray, inflow: NDArray) -> list[float]:
    """Per class, (outflow - inflow) / inflow of a steady state."""
    outflow = scheme.base_outflow(phi).sum(axis=1)
    return ((outflow - inflow) / np.maximum(inflow, 1e-300)).tolist()


def solve_layer_steady(geom: LayerGeometry, classes: SizeClasses, s: NDArray,
                       law: PercolationLaw, D: float, params: dict,
                       result_type: type[LayerResult], fitted: bool = True,
                       second_order: bool = True, tol: float = 1e-11,
                       method: str = "auto") -> LayerResult:
    """Direct steady solve of a fed layer
    (:meth:`fipy_seg.schemes.flowing_layer.LayerScheme.march`)."""
    method = choose_method(method, classes.n, law)
    scheme = _scheme(geom, classes, s, law, D, method, fitted, second_order, tol)
    phi, rep = scheme.march(classes.fractions)
    params = dict(params, fitted=fitted, second_order=second_order, tol=tol,
                  column_solver=method)
    inflow = geom.inflow_total() * classes.fractions
    diagnostics = {"newton_iterations": rep.iterations,
                   "max_newton_iterations_per_column": rep.max_iterations,
                   "residual": rep.residual, "repaired_columns": rep.repaired_columns,
                   "gmres_iterations": rep.gmres_iterations,
                   "mass_balance": _balance(scheme, phi, inflow)}
    return _result(phi, classes, s, geom, params, diagnostics, result_type)


class LayerTransient:
    """A fed layer as a :class:`fipy_seg.stepping.trbdf2.TransientSystem`: V dc/dt + R(c, t) = 0
    with the feed composition and rate of time t; each implicit stage is a column march."""

    def __init__(self, geom: LayerGeometry, classes: SizeClasses, s: NDArray,
                 law: PercolationLaw, D: float, method: str, fitted: bool, second_order: bool,
                 tol: float, feed: Callable[[float], NDArray], rate: Callable[[float], float]):
        self.geom, self.feed, self.rate = geom, feed, rate
        self.inflow_total = geom.inflow_total()
        self.mass = np.broadcast_to(geom.volumes.T, (classes.n, geom.nz, geom.nx))
        # the kinematics scale with the feed rate: one scheme per rate met (cached)
        self._scheme = lru_cache(maxsize=8)(
            lambda r: _scheme(geom, classes, s, law, D, method, fitted, second_order, tol, r))
        self.report = MarchReport()

    def residual(self, y: NDArray, t: float) -> NDArray:
        return self._scheme(self.rate(t)).residual(y, self.feed(t))

    def stage(self, sigma: float, rhs: NDArray, guess: NDArray, t: float) -> NDArray:
        return self._scheme(self.rate(t)).stage(self.feed(t), sigma, rhs, guess, self.report)

    def outflow(self, y: NDArray, t: float) -> NDArray:
        return self._scheme(self.rate(t)).base_outflow(y)

    def inflow(self, t: float) -> NDArray:
        return self.rate(t) * self.inflow_total * self.feed(t)


def _forcing(classes: SizeClasses, feed_fractions, rate) -> tuple[Callable, Callable]:
    """Checked feed(t) and rate(t) functions (constant when not callable)."""
    if callable(feed_fractions):
        def feed(t: float) -> NDArray:
            return check.fractions("feed_fractions(t)", feed_fractions(t), n=classes.n)
    else:
        def feed(t: float) -> NDArray:
            return classes.fractions
    if rate is None:
        def rate_of(t: float) -> float:
            return 1.0
    else:
        check.function("rate", rate)

        def rate_of(t: float) -> float:
            return check.nonnegative(f"rate({t:g})", rate(t))
    return feed, rate_of


def bed_from_layers(geom: LayerGeometry, layers: list) -> Bed | None:
    """The deposited bed from (start, end, volume (n, nx)) per layer; None without layers."""
    layers = [(a, b, v) for a, b, v in layers if np.asarray(v).sum() > 0]
    if not layers:
        return None
    volume = np.stack([v for _, _, v in layers], axis=1)                # (n, layers, nx)
    base = geom.measure(geom.x) * geom.widths
    thickness = volume.sum(axis=0) / base                                # (layers, nx)
    phi = volume / np.maximum(volume.sum(axis=0), 1e-300)
    top = np.cumsum(thickness, axis=0)
    mid = (top - 0.5 * thickness) @ base / base.sum()
    times = np.array([layers[0][0]] + [b for _, b, _ in layers])
    return Bed(along=geom.x, length=geom.length, time=times, height=mid, thickness=thickness,
               phi=phi)


def solve_layer_transient(geom: LayerGeometry, classes: SizeClasses, s: NDArray,
                          law: PercolationLaw, D: float, params: dict,
                          result_type: type[LayerResult], feed_fractions, t_end: Any,
                          steady_tol: Any = None, rate: Callable[[float], float] | None = None,
                          initial: NDArray | None = None, fitted: bool = True,
                          along: str = "linear", engine: str = "numpy", method: str = "auto",
                          settings: MarchSettings | None = None, **options: Any) -> LayerResult:
    """Transient of a fed layer; arguments as in :func:`fipy_seg.geometries.heap.solve_transient`.
    The
    result's grid holds the kinematics of the nominal feed (rate 1)."""
    t_end, steady_tol = check_run_length(t_end, steady_tol, "s")
    check.choice("engine", engine, ENGINES)
    check.choice("along", along, ("linear", "upwind"))
    settings = march_settings(settings, **options)
    cells = geom.nx * geom.nz
    if initial is None:
        initial = np.repeat(classes.fractions[:, None], cells, axis=1)
    else:
        initial = check.real_array("initial", initial).reshape(-1)
        if initial.size != classes.n * cells:
            raise ValueError(f"initial must hold (classes, rows, columns) = "
                             f"{(classes.n, geom.nz, geom.nx)} values (the grid's cells: a "
                             f"result's .phi has this shape; grading='uniform' gives nz x nx), "
                             f"got {initial.size}")
        initial = initial.reshape(classes.n, cells)
        if initial.min() < 0 or np.abs(initial.sum(axis=0) - 1).max() > 1e-8:
            raise ValueError("initial must be volume fractions: >= 0 and summing to 1 in every "
                             f"cell (min {initial.min():.3g}, largest sum error "
                             f"{np.abs(initial.sum(axis=0) - 1).max():.3g})")
    feed, rate_of = _forcing(classes, feed_fractions, rate)
    method = choose_method(method, classes.n, law)
    time_dependent = callable(feed_fractions) or rate is not None
    params = dict(params, fitted=fitted, along=along, tol=settings.tol, t_end=t_end,
                  steady_tol=steady_tol, time_dependent_feed=time_dependent, engine=engine,
                  column_solver=method)
    key = {k: v for k, v in params.items() if k not in ("t_end",)}
    key.update(feed=None if callable(feed_fractions) else classes.fractions.tolist(),
               edges=geom.edges.tolist(), nz=geom.nz)
    template = _result(initial, classes, s, geom, params, {}, result_type)
    writer = (SeriesWriter(settings.series, geom.grid().meshio(), template.cell_data)
              if settings.series is not None else None)

    def on_output(t: float, y: NDArray) -> None:
        if writer is not None:
            writer.write(t, y)

    if engine == "numpy":
        system = LayerTransient(geom, classes, s, law, D, method, fitted, along == "linear",
                                settings.tol, feed, rate_of)
        y, rep = integrate(system, initial.reshape(classes.n, geom.nz, geom.nx), t_end,
                           steady_tol, settings, problem=key, on_output=on_output)
        diagnostics = {**rep.diagnostics(), "newton_iterations": system.report.iterations,
                       "gmres_iterations": system.report.gmres_iterations}
        times, frames, layers = rep.times, rep.frames, rep.layers
    else:
        from fipy_seg.backends.fipy.engine import run_layer_fipy

        y, diagnostics, times, frames, layers = run_layer_fipy(
            geom, classes, s, D, initial, feed, rate_of, time_dependent, fitted, along, t_end,
            steady_tol, settings, key, on_output)
    inventory = (initial.reshape(y.shape) * geom.volumes.T).sum(axis=(1, 2)), \
        (y * geom.volumes.T).sum(axis=(1, 2))
    if "fed_volume" in diagnostics:
        fed = np.array(diagnostics["fed_volume"])
        gain = np.array(diagnostics["deposited_volume"]) + inventory[1] - inventory[0]
        diagnostics["conservation_error"] = ((gain - fed) / np.maximum(fed, 1e-300)).tolist()
    result = _result(y, classes, s, geom, params, diagnostics, result_type,
                     bed=bed_from_layers(geom, layers))
    if settings.series is not None:
        result.diagnostics["series"] = str(writer.path)
    if len(frames):
        result.history = np.array(frames).reshape(-1, classes.n, geom.nz, geom.nx)
        result.history_axis = np.array(times)
        result.history_name = "t"
    return result


