"""Conical heap (axisymmetric extension; Isner et al. 2020 kinematics, docs/model.md).

A central feed Q [m^3/s] pours onto a cone inside a cylinder of radius R. The flowing layer
runs along the cone surface from the feed-zone radius r_feed to the wall, r along the surface,
z normal to it (-delta <= z <= 0), volumes and areas per radian (the 1/r of the divergence is
in the measure r dr dz). Per radian of circumference the flow per unit circumference is
q(r) = Q (1 - r^2/R^2) / (2 pi r), with the exponential depth profile of the planar heap and
w = (Q / (pi R^2)) (e^{kz/delta} - 1) / (1 - e^{-k}): the planar heap with q/L replaced by
Q/(pi R^2). The boundary conditions are the planar heap's: flux-form inlet at r_feed (what
enters is the flow not deposited inside the feed zone, Q (1 - r_feed^2/R^2)), outflow with the
bulk flow into the bed at the base, no flux at the free surface and at the wall (q(R) = 0).

At steady state the deposit averaged over the base area (weights r dr) equals the feed.
The same solvers as the planar heap (:mod:`fipy_seg.geometries.fed_layer`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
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
    cone_shear_rate,
    cone_stream_function,
    cone_velocity,
)
from fipy_seg.physics.percolation import PercolationLaw
from fipy_seg.physics.species import SizeDensityLaw, SpeciesMixture
from fipy_seg.results.result import ConeResult
from fipy_seg.results.vtu import ANGLE_OF_REPOSE
from fipy_seg.stepping.engines import Engine
from fipy_seg.stepping.settings import MarchSettings, split_run_options

__all__ = ["ConeGeometry", "ConeProblem", "solve_steady", "solve_transient"]


class ConeGeometry(LayerGeometry):
    """Grid and kinematics of the conical-heap flowing layer (per radian).

    Parameters
    ----------
    R, r_feed : float
        Wall radius and feed-zone radius [m], 0 < r_feed < R.
    delta : float
        Flowing-layer depth [m].
    Q : float
        Volumetric feed rate [m^3/s].
    k : float
        Velocity-profile decay constant.
    nr, nz : int
        Cells along r and across the layer.
    widths, heights : array_like, optional
        Cell widths along r and heights across the layer, from the base [m] (a graded grid;
        they must add up to R - r_feed and delta); override ``nr`` and ``nz``.
    """

    kind = "cone"

    def __init__(self, R: float, r_feed: float, delta: float, Q: float, k: float,
                 nr: int | None, nz: int | None, widths: ArrayLike | None = None,
                 heights: ArrayLike | None = None) -> None:
        self.R = check.positive("R", R, "m")
        self.r_feed = check.positive("r_feed", r_feed, "m")
        if not self.r_feed < self.R:
            raise ValueError(f"r_feed must be smaller than R, got r_feed={r_feed!r}, R={R!r}")
        self.delta = check.positive("delta", delta, "m")
        self.Q = check.positive("Q", Q, "m^3/s")
        self.k = check.positive("k", k)
        self.edges = cell_edges(self.r_feed, self.R, nr, widths, "nr", "widths",
                                 "R - r_feed =")
        self.z_edges = cell_edges(-self.delta, 0.0, nz, heights, "nz", "heights",
                                   "the layer depth delta")
        self.length = self.R

    def measure(self, r: NDArray) -> NDArray:
        return np.asarray(r, dtype=float)

    def psi(self, r: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        return cone_stream_function(r, z, rate * self.Q, self.R, self.delta, self.k)

    def velocity_at(self, r: NDArray, z: NDArray, rate: float = 1.0
                    ) -> tuple[NDArray, NDArray]:
        return cone_velocity(r, z, rate * self.Q, self.R, self.delta, self.k)

    def shear_at(self, r: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        return cone_shear_rate(r, z, rate * self.Q, self.R, self.delta, self.k)


class ConeProblem(LayerProblem):
    """A conical heap's flowing layer (module docstring): geometry, mixture, closures and
    scheme options, validated on construction and immutable.

    Parameters
    ----------
    diameters, feed_fractions
        As in :class:`~fipy_seg.geometries.heap.HeapProblem`.
    R, r_feed : float
        Wall and feed-zone radii [m], 0 < r_feed < R.
    delta : float
        Flowing-layer depth [m].
    Q : float
        Volumetric feed rate [m^3/s].
    D : float, optional
        A constant diffusion coefficient [m^2/s]; give it or ``diffusion``.
    nr, nz : int
        Cells along r and across the layer in its bulk: spacings (R - r_feed) / nr and
        delta / nz (``grading`` adds cells near the feed, the base and the surface).
    widths, heights : array_like, optional
        Your own cell widths along r (sum R - r_feed) and heights across the layer from the
        base up (sum delta) [m]; they override ``nr``, ``nz`` and ``grading``.
    diffusion, k, B, law, segregation, density, solid_fraction, angle, rate, grading, fitted,
    along, method, streamwise
        As in :class:`~fipy_seg.geometries.heap.HeapProblem`; ``rate(t)`` is a factor on Q,
        ``angle`` the slope of the cone.
    """

    kind = "cone"
    result_type = ConeResult
    columns_name = "nr"

    def __init__(self, diameters: ArrayLike, feed_fractions: ArrayLike | Callable | None = None,
                 *, R: float, r_feed: float, delta: float, Q: float, D: float | None = None,
                 diffusion: DiffusionClosure | float | None = None, k: float = 2.3,
                 B: float | None = None, law: PercolationLaw | SizeDensityLaw | None = None,
                 segregation: SegregationClosure | None = None,
                 density: float = GRAIN_DENSITY, solid_fraction: float = SOLID_FRACTION,
                 angle: float = ANGLE_OF_REPOSE,
                 rate: Callable[[float], float] | None = None, nr: int = 200, nz: int = 40,
                 grading: str | float = "auto", widths: ArrayLike | None = None,
                 heights: ArrayLike | None = None, fitted: bool = True, along: str = "linear",
                 method: str = "auto", streamwise: bool = False) -> None:
        geom = ConeGeometry(R, r_feed, delta, Q, k, nr, nz, widths, heights)
        species = diameters if isinstance(diameters, SpeciesMixture) else None
        self._setup(geom, diameters, feed_fractions,
                    layer_closures(D, diffusion, B, law, segregation, species), rate, grading,
                    widths, heights, fitted, along, method,
                    dict(R=geom.R, r_feed=geom.r_feed, delta=geom.delta, Q=geom.Q, k=geom.k),
                    density=density, solid_fraction=solid_fraction, angle=angle,
                    streamwise=streamwise)


def solve_steady(diameters: ArrayLike, feed_fractions: ArrayLike | None = None, *, R: float,
                 r_feed: float, delta: float, Q: float, D: float | None = None,
                 tol: float = 1e-11,
                 **problem: Any) -> ConeResult:
    """Steady segregation in the flowing layer of a conical heap (direct solve): a
    :class:`ConeProblem` of these arguments (and ``problem``: any other of its parameters)
    marched as :func:`fipy_seg.geometries.heap.solve_steady` does.

    Returns
    -------
    ConeResult
        ``.r_over_R`` (columns,), ``.deposit`` (n, columns), ``.phi`` (n, rows, columns)
        (the grid's cells: ``.grid.edges``), diagnostics.
    """
    p = ConeProblem(diameters, feed_fractions, R=R, r_feed=r_feed, delta=delta, Q=Q, D=D,
                    **problem)
    return solve_layer_steady(p, tol)


def solve_transient(diameters: ArrayLike,
                    feed_fractions: ArrayLike | Callable[[float], ArrayLike] | None = None, *,
                    t_end: float | None, steady_tol: float | None = None,
                    initial: NDArray | None = None, engine: str | Engine = "numpy",
                    settings: MarchSettings | None = None, **options: Any) -> ConeResult:
    """Transient conical heap; arguments as in
    :func:`fipy_seg.geometries.heap.solve_transient` with the :class:`ConeProblem`'s
    parameters (``R``, ``r_feed``, ``delta``, ``Q`` and ``D`` or ``diffusion`` required;
    ``nr``, ``nz`` ...);
    the bed rises at Q(t) / (pi R^2)."""
    problem, options = split_run_options(ConeProblem, options)
    return solve_layer_transient(ConeProblem(diameters, feed_fractions, **problem), t_end,
                                 steady_tol, initial, engine, settings, **options)
