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
    LayerProblem,
    cell_edges,
    layer_closures,
    solve_layer_steady,
    solve_layer_transient,
)
from fipy_seg.physics.closures import DiffusionClosure, SegregationClosure
from fipy_seg.physics.kinematics import (
    GRAIN_DENSITY,
    SOLID_FRACTION,
    heap_shear_rate,
    heap_stream_function,
    heap_velocity,
)
from fipy_seg.physics.percolation import PercolationLaw
from fipy_seg.physics.species import SizeDensityLaw, SpeciesMixture
from fipy_seg.results.result import HeapResult
from fipy_seg.results.vtu import ANGLE_OF_REPOSE
from fipy_seg.stepping.engines import Engine
from fipy_seg.stepping.settings import MarchSettings, split_run_options

__all__ = ["HeapGeometry", "HeapProblem", "solve_steady", "solve_transient"]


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


class HeapProblem(LayerProblem):
    """A bounded heap's flowing layer (module docstring): geometry, mixture, closures and
    scheme options, validated on construction and immutable.

    Parameters
    ----------
    diameters : array_like (n,), SizeClasses or SpeciesMixture
        Class diameters [m] (or binned classes, then ``feed_fractions`` is None), or species
        that differ in size and density (:class:`~fipy_seg.physics.species.SpeciesMixture`,
        diameters [m]; ``feed_fractions`` None for its fractions, or a function of time):
        each species is a class, S_ij(c) its :class:`~fipy_seg.physics.species.SizeDensityLaw`
        (``law``; ``B`` and ``segregation`` do not apply).
    feed_fractions : array_like (n,) or callable
        Volume fractions of the feed (sum 1), or a function of time t [s] returning them.
    L, delta : float
        Flowing-layer length [m] (the heap width W for figure 1) and depth [m].
    q : float
        Feed rate per unit gap width [m^2/s]: mdot / (rho_b T)
        (:func:`fipy_seg.physics.kinematics.heap_feed_rate`).
    D : float, optional
        A constant diffusion coefficient [m^2/s]; give it or ``diffusion``.
    diffusion : DiffusionClosure or float, optional
        The diffusion closure (:mod:`fipy_seg.physics.closures`), e.g. ``ShearDiffusion()``,
        D = C gammadot dbar^2 on each face with the feed's mean diameter dbar (a number is
        a constant D).
    k : float
        Velocity-profile decay constant (dimensionless; 2.3).
    B : float, optional
        Prefactor of S = B min(a_i, a_j) ln(a_i/a_j) (0.26 when none of ``B``, ``law`` and
        ``segregation`` is given); ``law`` overrides it (S in metres).
    law : callable or SizeDensityLaw, optional
        Any antisymmetric S(a_i, a_j) [m], the same on every face; for a SpeciesMixture a
        SizeDensityLaw on its species (default: Duan et al. 2021).
    segregation : SegregationClosure, optional
        A segregation closure instead of ``B`` or ``law``: S = b law(a_i, a_j) with the
        factor b from the local state of each face (e.g. ``TabulatedB``, B(I); docs/model.md
        "Closures"); concentration-dependent laws are evaluated at the feed's composition.
    density, solid_fraction, angle : float
        The state the closures see: the grains' material density [kg/m^3] (2500), their
        packing fraction (0.6; with the density the lithostatic pressure) and the slope of
        the heap's surface [degrees] (27). Constant closures do not use them.
    rate : callable, optional
        ``rate(t)`` >= 0, a factor on q at time t [s] (the kinematics, and the closures on
        the local state, follow it quasi-steadily; a constant D stays constant).
    nx, nz : int
        Cells along and across the layer in its bulk: spacings L / nx and delta / nz.
    grading : {"auto", "uniform"} or float
        Where the feed enters, and at the base and the surface, the sublayers of one class
        are l = D / (max|S| gammadot_inlet) thick (the smallest such ratio on the inlet face
        where the closures vary), much thinner than delta / nz: "auto"
        refines the grid there from a first cell of size l, growing by
        :data:`fipy_seg.schemes.grading.GROWTH` up to the bulk spacing (adding cells);
        a number is that first cell size [m]; "uniform" keeps nx x nz equal cells.
    widths, heights : array_like, optional
        Your own cell widths along the layer (sum L) and heights across it from the base up
        (sum delta) [m]; they override ``nx`` and ``grading`` along the layer, ``nz`` and
        ``grading`` across it.
    fitted : bool
        Fitted weights across the layer (second order) or upwinding (first order).
    along : {"linear", "upwind"}
        Face values along the layer: linear upwind extrapolation (second order) or
        upwinding (first order).
    method : {"auto", "direct", "krylov"}
        Column solver: sparse LU of dense n x n blocks (any law), or Newton-Krylov with O(n)
        products (the default law; "auto" from 20 classes up). Both solve the same equations.
    streamwise : bool
        Keep the streamwise part of div(D grad c) (the seed's eq. 2.1), with a constant D,
        between neighbouring columns; the steady march then repeats until the downstream
        neighbours it takes stop changing (docs/numerics.md). False (default): the paper's
        layer model, which drops it (streamwise Peclet u L / D of order 10^4 but for the
        slow flow by the end wall). The direct column solver only.
    """

    kind = "heap"
    result_type = HeapResult
    columns_name = "nx"

    def __init__(self, diameters: ArrayLike, feed_fractions: ArrayLike | Callable | None = None,
                 *, L: float, delta: float, q: float, D: float | None = None,
                 diffusion: DiffusionClosure | float | None = None, k: float = 2.3,
                 B: float | None = None, law: PercolationLaw | SizeDensityLaw | None = None,
                 segregation: SegregationClosure | None = None,
                 density: float = GRAIN_DENSITY, solid_fraction: float = SOLID_FRACTION,
                 angle: float = ANGLE_OF_REPOSE,
                 rate: Callable[[float], float] | None = None, nx: int = 200, nz: int = 40,
                 grading: str | float = "auto", widths: ArrayLike | None = None,
                 heights: ArrayLike | None = None, fitted: bool = True, along: str = "linear",
                 method: str = "auto", streamwise: bool = False) -> None:
        geom = HeapGeometry(L, delta, q, k, nx, nz, widths, heights)
        species = diameters if isinstance(diameters, SpeciesMixture) else None
        self._setup(geom, diameters, feed_fractions,
                    layer_closures(D, diffusion, B, law, segregation, species), rate, grading,
                    widths, heights, fitted, along, method,
                    dict(L=geom.L, delta=geom.delta, q=geom.q, k=geom.k), density=density,
                    solid_fraction=solid_fraction, angle=angle, streamwise=streamwise)


def solve_steady(diameters: ArrayLike, feed_fractions: ArrayLike | None = None, *, L: float,
                 delta: float, q: float, D: float | None = None, tol: float = 1e-11,
                 **problem: Any) -> HeapResult:
    """Steady segregation in the flowing layer of a bounded heap (direct solve).

    Builds a :class:`HeapProblem` (its parameters: ``diffusion`` instead of ``D``, ``k``,
    ``B``, ``law``, ``segregation``, ``density``, ``solid_fraction``, ``angle``, ``nx``,
    ``nz``, ``grading``, ``widths``, ``heights``, ``fitted``, ``along``, ``method``) and
    marches the steady balance along the flow column by column with Newton's method
    (:mod:`fipy_seg.schemes.flowing_layer`); :func:`solve_transient` run to steady state
    reaches the same discrete solution. ``tol``: each column's Newton solve converges when
    its residual, relative to the fluxes through its cells, is below this (else
    ``ConvergenceError``).

    Returns
    -------
    HeapResult
        ``.x_over_L`` (columns,), ``.deposit`` (n, columns), ``.phi`` (n, rows, columns)
        (the grid's cells, more than nx x nz when graded: ``.grid.edges``), diagnostics
        (Newton iterations, final scaled residual, per-class mass balance, invariants).
    """
    p = HeapProblem(diameters, feed_fractions, L=L, delta=delta, q=q, D=D, **problem)
    return solve_layer_steady(p, tol)


def solve_transient(diameters: ArrayLike,
                    feed_fractions: ArrayLike | Callable[[float], ArrayLike] | None = None, *,
                    t_end: float | None, steady_tol: float | None = None,
                    initial: NDArray | None = None, engine: str | Engine = "numpy",
                    settings: MarchSettings | None = None, **options: Any) -> HeapResult:
    """Transient heap from ``initial`` (default: the feed everywhere).

    ``options`` are the :class:`HeapProblem`'s parameters (``L``, ``delta``, ``q`` and
    ``D`` or ``diffusion`` required; ``feed_fractions`` may be a function of time t [s]
    returning the feed composition, ``rate(t)`` >= 0 a factor on q), the engine's settings
    (``tol``; ``sweep_tol``, ``max_sweeps``) and the fields of
    :class:`~fipy_seg.stepping.settings.MarchSettings` (``output_every`` [s], ``record``,
    ``series`` (a path: a PVD time series written while the run goes), ``checkpoint``,
    ``resume``, ``progress``, ``dt0``, ``rtol`` ...). Runs to ``t_end`` [s], or with
    ``t_end=None`` until the steady residual max |dc/dt| falls below ``steady_tol`` [1/s].
    ``engine``: the stage solver of the adaptive TR-BDF2 steps, "numpy" (the default) or
    "fipy" (FiPy sweeps; the MPI route), or an engine object holding its settings
    (:class:`~fipy_seg.stepping.engines.NumpyEngine`,
    :class:`~fipy_seg.stepping.engines.FipyEngine`); both march under the same error
    control, and take the same steps with every numpy stage solved to its tolerance
    (``settle=0``).

    The result carries ``.bed`` (:class:`~fipy_seg.results.result.Bed`): the layers laid
    down, one per output interval, and ``diagnostics`` the fed and deposited volumes per
    class and the conservation error (bed + change of the layer's inventory - fed) / fed.
    """
    problem, options = split_run_options(HeapProblem, options)
    return solve_layer_transient(HeapProblem(diameters, feed_fractions, **problem), t_end,
                                 steady_tol, initial, engine, settings, **options)
