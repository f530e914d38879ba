"""Quasi-2D bounded heap (paper section 2, figure 1): the flowing layer and the deposited bed.

Frame rising with the heap; x along the free surface from the inlet (0 <= x <= L), z normal
to it (-delta <= z <= 0), SI units throughout. Per class (paper eq. 2.5)

    dc_i/dt + div(u c_i) + d/dz(w_p,i c_i) = D lap c_i,   w_p,i = gammadot sum_j S_ij c_j,

with the kinematics of :func:`fipy_seg.physics.kinematics.heap_velocity` (feed q per unit gap width)
and boundary conditions (docs/model.md):

* inlet x = 0, flux form: u c_i - D dc_i/dx = u c_feed,i (the feed enters the first column);
* free surface z = 0 and end wall x = L: zero flux;
* base z = -delta: grains leave with the bulk flow w = -q/L into the static bed; no
  percolation or diffusive flux. The bed's composition, the "deposit", is the concentration
  of the bottom cells.

Face fluxes come from differences of the stream function, so the discrete flow is
divergence-free cell by cell and the inflow equals the outflow exactly: at steady state the
deposit averaged along x equals the feed, per class. The scheme
(:mod:`fipy_seg.schemes.flowing_layer`)
keeps 0 <= c <= 1 and sum c = 1 at any D and grid.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from numpy.typing import ArrayLike, NDArray

from fipy_seg.base import checks as check
from fipy_seg.geometries.fed_layer import (
    LayerGeometry,
    cell_edges,
    prepare_layer,
    solve_layer_steady,
    solve_layer_transient,
)
from fipy_seg.physics.kinematics import heap_shear_rate, heap_stream_function, heap_velocity
from fipy_seg.physics.percolation import PercolationLaw
from fipy_seg.results.result import HeapResult
from fipy_seg.stepping.settings import MarchSettings

__all__ = ["HeapGeometry", "solve_steady", "solve_transient"]


class HeapGeometry(LayerGeometry):
    """Grid and kinematics of the bounded-heap flowing layer (per unit gap width).

    Parameters
    ----------
    L, delta : float
        Length of the flowing layer along the surface and its depth [m].
    q : float
        Feed rate per unit gap width [m^2/s] (see
        :func:`fipy_seg.physics.kinematics.heap_feed_rate`).
    k : float
        Decay constant of the exponential velocity profile (2.3: u is 10 % of the surface
        value at z = -delta).
    nx, nz : int
        Cells along and across the layer.
    widths, heights : array_like, optional
        Cell widths along the layer and heights across it, from the base [m] (a graded grid;
        they must add up to L and delta); override ``nx`` and ``nz``.
    """

    kind = "heap"

    def __init__(self, L: float, delta: float, q: float, k: float, nx: int | None,
                 nz: int | None, widths: ArrayLike | None = None,
                 heights: ArrayLike | None = None) -> None:
        self.L = check.positive("L", L, "m")
        self.delta = check.positive("delta", delta, "m")
        self.q = check.positive("q", q, "m^2/s")
        self.k = check.positive("k", k)
        self.edges = cell_edges(0.0, self.L, nx, widths, "nx", "widths",
                                 "the layer length L")
        self.z_edges = cell_edges(-self.delta, 0.0, nz, heights, "nz", "heights",
                                   "the layer depth delta")
        self.length = self.L

    def psi(self, x: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        return heap_stream_function(x, z, rate * self.q, self.L, self.delta, self.k)

    def velocity_at(self, x: NDArray, z: NDArray, rate: float = 1.0
                    ) -> tuple[NDArray, NDArray]:
        return heap_velocity(x, z, rate * self.q, self.L, self.delta, self.k)

    def shear_at(self, x: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        return heap_shear_rate(x, z, rate * self.q, self.L, self.delta, self.k)


def _prepare(diameters, feed_fractions, L, delta, q, D, k, B, nx, nz, law, grading, widths,
             heights):
    """Validated (classes, S, law, D, geometry, parameters) of a heap solve."""
    classes, s, law, D, geom, params = prepare_layer(
        lambda: HeapGeometry(L, delta, q, k, nx, nz, widths, heights), diameters,
        feed_fractions, B, law, D, grading, widths, heights)
    params = dict(L=geom.L, delta=geom.delta, q=geom.q, k=geom.k, nx=geom.nx, **params)
    return classes, s, law, D, geom, params


def solve_steady(diameters: ArrayLike, feed_fractions: ArrayLike, L: float, delta: float,
                 q: float, D: float, k: float = 2.3, B: float = 0.26, nx: int = 200,
                 nz: int = 40, law: PercolationLaw | None = None, fitted: bool = True,
                 second_order: bool = True, tol: float = 1e-11, method: str = "auto",
                 grading: str | float = "auto", widths: ArrayLike | None = None,
                 heights: ArrayLike | None = None) -> HeapResult:
    """Steady segregation in the flowing layer of a bounded heap (direct solve).

    Marches the steady balance along the flow column by column with Newton's method
    (:mod:`fipy_seg.schemes.flowing_layer`); :func:`solve_transient` run to steady state reaches the
    same discrete solution.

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
        (:func:`fipy_seg.physics.kinematics.heap_feed_rate`).
    D : float
        Diffusion coefficient [m^2/s].
    k : float
        Velocity-profile decay constant (dimensionless; 2.3).
    B : float
        Prefactor of S = B min(a_i, a_j) ln(a_i/a_j); ``law`` overrides it (S in metres).
    nx, nz : int
        Cells along and across the layer in its bulk: spacings L / nx and delta / nz.
    grading : {"auto", "uniform"} or float
        Where the feed enters, and at the base and the surface, the sublayers of one class
        are l = D / (max|S| gammadot_inlet) thick, much thinner than delta / nz: "auto"
        refines the grid there from a first cell of size l, growing by
        :data:`fipy_seg.schemes.grading.GROWTH` up to the bulk spacing (adding cells: the
        result's grid has them all); a number is that first cell size [m]; "uniform" keeps
        nx x nz equal cells. docs/numerics.md shows what it buys.
    fitted, second_order : bool
        Fitted weights across the layer; linear upwind extrapolation along it. Either off
        gives first order in that direction.
    tol : float
        Each column's Newton solve converges when its residual, relative to the fluxes
        through its cells, is below this (else ``ConvergenceError``).
    method : {"auto", "direct", "krylov"}
        Column solver: sparse LU of dense n x n blocks (any law), or Newton-Krylov with O(n)
        products (the default law; "auto" from 20 classes up). Both solve the same equations.
    widths, heights : array_like, optional
        Your own cell widths along the layer (sum L) and heights across it from the base up
        (sum delta) [m]; they override ``nx`` and ``grading`` along the layer, ``nz`` and
        ``grading`` across it.

    Returns
    -------
    HeapResult
        ``.x_over_L`` (columns,), ``.deposit`` (n, columns), ``.phi`` (n, rows, columns)
        (the grid's cells, more than nx x nz when graded: ``.grid.edges``), diagnostics
        (Newton iterations, final scaled residual, per-class mass balance, invariants).
    """
    classes, s, law, D, geom, params = _prepare(diameters, feed_fractions, L, delta, q, D, k,
                                                B, nx, nz, law, grading, widths,
                                                heights)
    params["method"] = "heap-steady-march"
    return solve_layer_steady(geom, classes, s, law, D, params, HeapResult,
                              check.flag("fitted", fitted),
                              check.flag("second_order", second_order),
                              check.positive("tol", tol), method)


def solve_transient(diameters: ArrayLike,
                    feed_fractions: ArrayLike | Callable[[float], ArrayLike], L: float,
                    delta: float, q: float, D: float, t_end: float | None, k: float = 2.3,
                    B: float = 0.26, rate: Callable[[float], float] | None = None,
                    nx: int = 200, nz: int = 40, law: PercolationLaw | None = None,
                    initial: NDArray | None = None, fitted: bool = True,
                    along: str = "linear", steady_tol: float | None = None,
                    engine: str = "numpy", method: str = "auto",
                    grading: str | float = "auto", widths: ArrayLike | None = None,
                    heights: ArrayLike | None = None, settings: MarchSettings | None = None,
                    **options: Any) -> HeapResult:
    """Transient heap from ``initial`` (default: the feed everywhere).

    Runs to ``t_end`` [s], or with ``t_end=None`` until the steady residual max |dc/dt| falls
    below ``steady_tol`` [1/s]. ``feed_fractions`` may be a function of time t [s] returning
    the feed composition, and ``rate(t)`` >= 0 a factor on q (the kinematics follow the feed
    quasi-steadily; D stays constant). ``along`` is the face value along the layer
    ("linear": the scheme of :func:`solve_steady`; "upwind": first order). ``engine``:
    "numpy" (adaptive TR-BDF2, the default) or "fipy" (FiPy sweeps; the reference path and
    the MPI route). ``settings`` and ``options`` (any field of
    :class:`~fipy_seg.stepping.settings.MarchSettings`: ``output_every`` [s], ``record``, ``series``
    (a path: a PVD time series written while the run goes), ``checkpoint``, ``resume``,
    ``progress``, ``dt0``, ``rtol`` ...) set how it marches. Other arguments as in
    :func:`solve_steady`.

    The result carries ``.bed`` (:class:`~fipy_seg.results.result.Bed`): the layers laid down, one
    per output interval, and ``diagnostics`` the fed and deposited volumes per class and the
    conservation error (bed + change of the layer's inventory - fed) / fed.
    """
    classes, s, law, D, geom, params = _prepare(diameters, feed_fractions, L, delta, q, D, k,
                                                B, nx, nz, law, grading, widths,
                                                heights)
    params["method"] = "heap-transient"
    return solve_layer_transient(geom, classes, s, law, D, params, HeapResult, feed_fractions,
                                 t_end, steady_tol, rate, initial, check.flag("fitted", fitted),
                                 along, engine, method, settings, **options)
