"""Direct steady solve of a 2D flowing layer by marching along the flow, column by column.

For layers fed at x = 0 whose mean flow runs in +x everywhere (heaps, cones), the steady
balance of each cell (i, j) (column i along the flow, row j across the layer) is

    Qx[i+1, j] c^x_(i+1/2) - Qx[i, j] c^x_(i-1/2) + G_(i, j+1/2) - G_(i, j-1/2) + out c = in

with volumetric fluxes Qx (through the faces normal to x, >= 0) and Qz (normal to z), and the
layer-normal flux G = Az J_pair(c) + Qz (c_lower + c_upper)/2 - Az D dc/dz (J_pair from
:mod:`fipy_seg.pairflux`, exponentially fitted). Along x the face value is upwind-biased,
either first order (c_i) or second order (the linear upwind extrapolation
c_i + (c_i - c_(i-1))/2, the finite-volume form of BDF2 in x, limited per row where it would
leave [0, 1]); both use the same weights for all classes, so sum_i c_i = 1 holds to round-off. Streamwise diffusion is neglected: the
streamwise Peclet number u L / D is of order 10^4 in the heaps of interest.

Because the x face values are upwind-biased, column i depends only on columns i-1 and i-2:
each column is a nonlinear system of n * nz unknowns (block tridiagonal, dense n x n blocks),
solved by Newton's method from the previous column's solution. Cost is linear in the number
of columns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from fipy_seg.pairflux import PairFlux
from fipy_seg.sparse import SparsePattern
from fipy_seg.steady1d import ConvergenceError


@dataclass
class LayerFluxes:
    """Geometry of a structured 2D layer, all as arrays over columns i and rows j.

    Attributes
    ----------
    qx : ndarray (nx + 1, nz)
        Volumetric flux through the x faces [m^3/s, or m^2/s per unit gap], >= 0; qx[0] is the
        inflow, qx[nx] is 0 (closed end).
    qz : ndarray (nx, nz + 1)
        Volumetric flux through the z faces (positive upwards); qz[:, 0] <= 0 is the outflow
        through the base, qz[:, nz] = 0 (free surface).
    area_z : ndarray (nx,)
        Area of the z faces of each column.
    volume : ndarray (nx, nz)
        Cell volumes.
    dz : float
        Distance between cell centres across the layer.
    shear : ndarray (nx, nz - 1)
        Shear rate at the interior z faces [1/s].
    """

    qx: NDArray
    qz: NDArray
    area_z: NDArray
    volume: NDArray
    dz: float
    shear: NDArray

    def check(self) -> float:
        """Largest relative discrete divergence of the flow (should be round-off)."""
        div = (self.qx[1:] - self.qx[:-1]) + (self.qz[:, 1:] - self.qz[:, :-1])
        return float(np.abs(div).max() / np.abs(self.qx).max())


@dataclass
class MarchReport2D:
    """Newton iterations (all columns, and most in one), largest final residual [1/s], and
    the number of columns whose outflow face values were limited to stay in [0, 1]."""

    iterations: int
    max_iterations: int
    residual: float
    limited_columns: int = 0


class _Column:
    """Residual and Jacobian of one column, with a cached sparsity pattern."""

    def __init__(self, n: int, nz: int) -> None:
        self.n, self.nz = n, nz
        faces = nz - 1
        base = np.arange(nz)[:, None] * n + np.arange(n)[None, :]        # (nz, n)
        blocks = []
        for dr, dc in ((0, 0), (0, 1), (1, 0), (1, 1)):                  # face f: rows f, f+1
            rows = base[dr:faces + dr]
            cols = base[dc:faces + dc]
            blocks.append((np.broadcast_to(rows[:, :, None], (faces, n, n)).ravel(),
                           np.broadcast_to(cols[:, None, :], (faces, n, n)).ravel()))
        diag = base.ravel()
        self.pattern = SparsePattern(np.concatenate([b[0] for b in blocks] + [diag]),
                                     np.concatenate([b[1] for b in blocks] + [diag]), n * nz)

    def jacobian(self, d_lower: NDArray, d_upper: NDArray, diag: NDArray) -> sp.csc_matrix:
        """d_lower/d_upper (faces, n, n): derivatives of the face flux G; diag (nz, n)."""
        # R_lower += G (out through its top), R_upper -= G.
        return self.pattern.matrix(np.concatenate([d_lower.ravel(), d_upper.ravel(),
                                                   -d_lower.ravel(), -d_upper.ravel(),
                                                   diag.ravel()]))


def bounded_blend(c: NDArray, previous: NDArray, theta: NDArray) -> NDArray:
    """Largest theta_j <= theta (per row j, shared by all classes) keeping every class's face
    value c + theta_j (c - previous)/2 inside [0, 1]."""
    d = 0.5 * (c - previous)
    with np.errstate(divide="ignore", invalid="ignore"):
        room = np.where(d < 0, c / -d, np.where(d > 0, (1.0 - c) / d, np.inf))
    return np.minimum(theta, np.clip(room.min(axis=0), 0.0, 1.0))


def march_steady(s: NDArray, feed: NDArray, geom: LayerFluxes, diffusivity: float,
                 second_order: bool = True, fitted: bool = True, tol: float = 1e-12,
                 max_iter: int = 30, max_passes: int = 4) -> tuple[NDArray, MarchReport2D]:
    """Steady concentrations (n, nz, nx) of a fed layer; see the module docstring.

    Parameters
    ----------
    s : ndarray (n, n)
        S matrix [m].
    feed : ndarray (n,)
        Inflow composition.
    geom : LayerFluxes
    diffusivity : float
        D [m^2/s].
    second_order : bool
        Linear upwind extrapolation along x (default) or first-order upwinding.
    tol : float
        Bound on the last Newton update of c in each column.
    max_passes : int
        The linear extrapolation is not bounded by itself: each column's outflow face value
        c_i + theta_j (c_i - c_(i-1))/2 uses, per row j, the largest theta_j <= 1 that keeps
        every class inside [0, 1] (:func:`bounded_blend`, shared by all classes, so the sum
        and conservation are kept; the next column then has non-negative inflow). Found by
        re-solving the column with the reduced theta up to ``max_passes`` times, then with
        theta = 0 (first order) if the column still leaves the bounds.
        ``report.limited_columns`` counts the columns where some theta_j < 1.
    """
    n = s.shape[0]
    nx, nz = geom.volume.shape
    column = _Column(n, nz)
    phi = np.empty((n, nz, nx))
    inflow_face = np.repeat(feed[:, None], nz, axis=1)      # face value on the inflow side
    report = MarchReport2D(0, 0, 0.0)
    for i in range(nx):
        pairs = PairFlux(s, geom.shear[i], np.full(nz - 1, geom.dz), diffusivity, fitted)
        guess = phi[:, :, i - 1] if i else inflow_face
        previous = phi[:, :, i - 1] if i else None
        theta = np.full(nz, 1.0 if (second_order and i >= 1) else 0.0)
        for attempt in range(max_passes + 1):
            c, it, res = _solve_column(geom, i, pairs, column, diffusivity, guess, inflow_face,
                                       previous, theta, tol, max_iter)
            report.iterations += it
            if previous is None or not np.any(theta):
                break
            reduced = bounded_blend(c, previous, theta)
            if np.all(reduced >= theta - 1e-12):
                break
            # theta only changes before a re-solve: the face value a column was solved with
            # is the one its neighbour receives, so conservation holds exactly. The last
            # resort is first order (theta = 0), which is bounded.
            theta = reduced if attempt < max_passes - 1 else np.zeros(nz)
            guess = c
        # theta starts at 1 only where the second-order face applies
        report.limited_columns += bool(second_order and previous is not None
                                       and np.any(theta < 1.0))
        report.max_iterations = max(report.max_iterations, it)
        report.residual = max(report.residual, res)
        phi[:, :, i] = c
        inflow_face = c if previous is None else c + 0.5 * theta * (c - previous)
    return phi, report


def _solve_column(geom: LayerFluxes, i: int, pairs: PairFlux, column: _Column,
                  diffusivity: float, guess: NDArray, inflow_face: NDArray,
                  previous: NDArray | None, theta: NDArray, tol: float, max_iter: int
                  ) -> tuple[NDArray, int, float]:
    """Newton solve of column i with outflow face value c + theta_j (c - previous)/2."""
    n, nz = guess.shape
    az, vol = geom.area_z[i], geom.volume[i]
    qz_in = geom.qz[i, 1:-1]                                         # interior z faces
    weight = 1.0 + 0.5 * theta
    diag_x = weight * geom.qx[i + 1] - np.minimum(geom.qz[i, 0], 0.0) * (np.arange(nz) == 0)
    known = -geom.qx[i] * inflow_face
    if previous is not None:
        known = known - 0.5 * theta * geom.qx[i + 1] * previous
    idx = np.arange(n)

    def residual(c: NDArray) -> NDArray:
        lower, upper = c[:, :-1], c[:, 1:]
        g = (az * pairs.flux(lower, upper) + qz_in * 0.5 * (lower + upper)
             - az * diffusivity * (upper - lower) / geom.dz)
        r = diag_x * c + known
        r[:, :-1] += g
        r[:, 1:] -= g
        return r / vol

    c = guess.copy()
    r = residual(c)
    scale = sp.diags(np.repeat(1.0 / vol, n))
    for it in range(1, max_iter + 1):
        d_lower, d_upper = pairs.jacobian(c[:, :-1], c[:, 1:])
        d_lower *= az
        d_upper *= az
        d_lower[idx, idx, :] += 0.5 * qz_in + az * diffusivity / geom.dz
        d_upper[idx, idx, :] += 0.5 * qz_in - az * diffusivity / geom.dz
        jac = column.jacobian(np.moveaxis(d_lower, 2, 0), np.moveaxis(d_upper, 2, 0),
                              np.broadcast_to(diag_x[:, None], (nz, n)))
        step = spla.splu((scale @ jac).tocsc(), permc_spec="NATURAL").solve(-r.T.ravel())
        dc = step.reshape(nz, n).T
        c = c + dc
        r = residual(c)
        if np.abs(dc).max() < tol:
            return c, it, float(np.abs(r).max())
    raise ConvergenceError(f"Newton did not converge in column {i} "
                           f"(residual {np.abs(r).max():.3g} 1/s)")
