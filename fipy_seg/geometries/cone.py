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
    cell_edges,
    prepare_layer,
    solve_layer_steady,
    solve_layer_transient,
)
from fipy_seg.physics.kinematics import cone_shear_rate, cone_stream_function, cone_velocity
from fipy_seg.physics.percolation import PercolationLaw
from fipy_seg.results.result import ConeResult
from fipy_seg.stepping.settings import MarchSettings

__all__ = ["ConeGeometry", "solve_steady", "solve_transient"]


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


def _prepare(diameters, feed_fractions, R, r_feed, delta, Q, D, k, B, nr, nz, law, grading,
             widths, heights):
    """Validated (classes, S, law, D, geometry, parameters) of a cone solve."""
    classes, s, law, D, geom, params = prepare_layer(
        lambda: ConeGeometry(R, r_feed, delta, Q, k, nr, nz, widths, heights), diameters,
        feed_fractions, B, law, D, grading, widths, heights)
    params = dict(R=geom.R, r_feed=geom.r_feed, delta=geom.delta, Q=geom.Q, k=geom.k,
                  nr=geom.nx, **params)
    return classes, s, law, D, geom, params


def solve_steady(diameters: ArrayLike, feed_fractions: ArrayLike, R: float, r_feed: float,
                 delta: float, Q: float, D: float, k: float = 2.3, B: float = 0.26,
                 nr: int = 200, nz: int = 40, law: PercolationLaw | None = None,
                 fitted: bool = True, second_order: bool = True, tol: float = 1e-11,
                 method: str = "auto",
                 grading: str | float = "auto", widths: ArrayLike | None = None,
                 heights: ArrayLike | None = None) -> ConeResult:
    """Steady segregation in the flowing layer of a conical heap (direct solve).

    Parameters
    ----------
    diameters : array_like (n,)
        Class diameters [m].
    feed_fractions : array_like (n,)
        Feed volume fractions (sum 1).
    R, r_feed : float
        Wall and feed-zone radii [m].
    delta : float
        Flowing-layer depth [m].
    Q : float
        Volumetric feed rate [m^3/s].
    D : float
        Diffusion coefficient [m^2/s].
    k, B, law, fitted, second_order, tol, method, grading
        As in :func:`fipy_seg.geometries.heap.solve_steady`.
    nr, nz : int
        Cells along r and across the layer in its bulk: spacings (R - r_feed) / nr and
        delta / nz (``grading`` adds cells near the feed, the base and the surface).
    widths, heights : array_like, optional
        Your own cell widths along r (sum R - r_feed) and heights across the layer from the
        base up (sum delta) [m]; they override ``nr``, ``nz`` and ``grading``.

    Returns
    -------
    ConeResult
        ``.r_over_R`` (columns,), ``.deposit`` (n, columns), ``.phi`` (n, rows, columns)
        (the grid's cells: ``.grid.edges``), diagnostics.
    """
    classes, s, law, D, geom, params = _prepare(diameters, feed_fractions, R, r_feed, delta, Q,
                                                D, k, B, nr, nz, law, grading, widths,
                                                heights)
    params["method"] = "cone-steady-march"
    return solve_layer_steady(geom, classes, s, law, D, params, ConeResult,
                              check.flag("fitted", fitted),
                              check.flag("second_order", second_order),
                              check.positive("tol", tol), method)


def solve_transient(diameters: ArrayLike,
                    feed_fractions: ArrayLike | Callable[[float], ArrayLike], R: float,
                    r_feed: float, delta: float, Q: float, D: float, t_end: float | None,
                    k: float = 2.3, B: float = 0.26,
                    rate: Callable[[float], float] | None = None, nr: int = 200,
                    nz: int = 40, law: PercolationLaw | None = None,
                    initial: NDArray | None = None, fitted: bool = True,
                    along: str = "linear", steady_tol: float | None = None,
                    engine: str = "numpy", method: str = "auto",
                    grading: str | float = "auto", widths: ArrayLike | None = None,
                    heights: ArrayLike | None = None, settings: MarchSettings | None = None,
                    **options: Any) -> ConeResult:
    """Transient conical heap; arguments as in :func:`fipy_seg.geometries.heap.solve_transient` with
    the cone's geometry (R, r_feed, delta, Q, nr, nz); the bed rises at Q(t) / (pi R^2)."""
    classes, s, law, D, geom, params = _prepare(diameters, feed_fractions, R, r_feed, delta, Q,
                                                D, k, B, nr, nz, law, grading, widths,
                                                heights)
    params["method"] = "cone-transient"
    return solve_layer_transient(geom, classes, s, law, D, params, ConeResult, feed_fractions,
                                 t_end, steady_tol, rate, initial, check.flag("fitted", fitted),
                                 along, engine, method, settings, **options)
