"""Conical heap (axisymmetric extension; Isner et al. 2020 kinematics, physics.md 4, derived).

A central feed Q [m^3/s] pours onto a cone inside a cylinder of radius R. The flowing layer
runs along the cone surface from the feed-zone radius r_feed to the wall, r along the surface,
z normal to it (-delta <= z <= 0), on FiPy's CylindricalGrid2D (x is r; volumes and face areas
are per radian, so the 1/r of the divergence is carried by the mesh). Per radian of
circumference the flow per unit circumference is q(r) = Q (1 - r^2/R^2) / (2 pi r), with the
exponential depth profile of the planar heap and w = (Q / (pi R^2)) (e^{kz/delta} - 1) /
(1 - e^{-k}): the planar heap with q/L replaced by Q/(pi R^2). The boundary conditions are the
planar heap's: flux-form inlet at r_feed (what enters is the flow not deposited inside the
feed zone, Q (1 - r_feed^2/R^2)), outflow with the bulk flow into the bed at the base, no flux
at the free surface and at the wall (q(R) = 0).

At steady state the deposit averaged over the base area (weights r dr) equals the feed.
The same solvers as the planar heap (:mod:`fipy_seg.layer`): a direct steady march along r,
and FiPy transients.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fipy_seg.kinematics import cone_shear_rate, cone_stream_function
from fipy_seg.layer import (LayerGeometry, check_cells, check_positive, prepare,
                            solve_layer_steady, solve_layer_transient)
from fipy_seg.percolation import PercolationLaw
from fipy_seg.results import ConeResult
from fipy_seg.suite import fp

__all__ = ["ConeGeometry", "solve_steady", "solve_transient"]


class ConeGeometry(LayerGeometry):
    """Mesh and kinematics of the conical-heap flowing layer (CylindricalGrid2D, per radian).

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
    """

    def __init__(self, R: float, r_feed: float, delta: float, Q: float, k: float, nr: int,
                 nz: int) -> None:
        check_positive(R=R, r_feed=r_feed, delta=delta, Q=Q, k=k)
        if not r_feed < R:
            raise ValueError(f"r_feed must be smaller than R, got r_feed={r_feed!r}, R={R!r}")
        check_cells(nr=nr, nz=nz)
        self.R, self.r_feed, self.delta, self.Q, self.k = map(float, (R, r_feed, delta, Q, k))
        self.start, self.length = self.r_feed, self.R - self.r_feed
        self.nx, self.nz = int(nr), int(nz)
        self.mesh = (fp.CylindricalGrid2D(nr=self.nx, nz=self.nz, dr=self.ds, dz=self.dz)
                     + ((self.r_feed,), (-self.delta,)))

    def measure(self, r: NDArray) -> NDArray:
        return np.asarray(r, dtype=float)

    def psi(self, r: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        return cone_stream_function(r, z, rate * self.Q, self.R, self.delta, self.k)

    def shear_at(self, r: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        return cone_shear_rate(r, z, rate * self.Q, self.R, self.delta, self.k)


def solve_steady(diameters: ArrayLike, feed_fractions: ArrayLike, R: float, r_feed: float,
                 delta: float, Q: float, D: float, k: float = 2.3, B: float = 0.26,
                 nr: int = 200, nz: int = 40, law: PercolationLaw | None = None,
                 fitted: bool = True, second_order: bool = True,
                 tol: float = 1e-12) -> ConeResult:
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
    k, B, law, fitted, second_order, tol
        As in :func:`fipy_seg.heap.solve_steady`.
    nr, nz : int
        Cells along r and across the layer.

    Returns
    -------
    ConeResult
        ``.r_over_R`` (nr,), ``.deposit`` (n, nr), ``.phi`` (n, nz, nr), diagnostics.
    """
    classes, s, law = prepare(diameters, feed_fractions, D, B, law)
    geom = ConeGeometry(R, r_feed, delta, Q, k, nr, nz)
    params = dict(R=R, r_feed=r_feed, delta=delta, Q=Q, D=D, k=k, law=repr(law), nr=nr,
                  nz=nz, method="cone-steady-march")
    return solve_layer_steady(geom, classes, s, D, params, ConeResult, fitted, second_order,
                              tol)


def solve_transient(diameters: ArrayLike,
                    feed_fractions: ArrayLike | Callable[[float], ArrayLike], R: float,
                    r_feed: float, delta: float, Q: float, D: float, t_end: float | None,
                    k: float = 2.3, B: float = 0.26,
                    rate: Callable[[float], float] | None = None, nr: int = 200,
                    nz: int = 40, law: PercolationLaw | None = None,
                    initial: NDArray | None = None, fitted: bool = True,
                    along: str = "linear", steady_tol: float | None = None,
                    tol: float = 1e-10, dt0: float = 1e-3, dt_max: float = 0.5,
                    record: bool = False, progress: bool | None = None,
                    checkpoint: str | None = None, checkpoint_every: int = 20,
                    resume: bool = False) -> ConeResult:
    """Transient conical heap on FiPy; arguments as in :func:`fipy_seg.heap.solve_transient`
    with the cone's geometry (R, r_feed, delta, Q, nr, nz)."""
    classes, s, law = prepare(diameters, feed_fractions, D, B, law)
    geom = ConeGeometry(R, r_feed, delta, Q, k, nr, nz)
    params = dict(R=R, r_feed=r_feed, delta=delta, Q=Q, D=D, k=k, law=repr(law), nr=nr,
                  nz=nz, method="cone-transient")
    return solve_layer_transient(geom, classes, s, D, params, ConeResult, feed_fractions,
                                 t_end, rate, initial, fitted, along, steady_tol, tol, dt0,
                                 dt_max, record, progress, checkpoint, checkpoint_every, resume)
