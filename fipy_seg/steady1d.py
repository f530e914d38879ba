"""Direct steady solve of the zero-flux segregation balance on a 1D column of cells.

At steady state with no-flux walls the net flux of every class vanishes on every face
(paper eq. 3.5). In dimensionless form, per face f between cells k (below) and k+1 (above),

    R_i,f = J_i,f(phi) - (phi_i,k+1 - phi_i,k) / h = 0,       i = 1..n,  f = 1..N-1,

with J the pair-split, exponentially fitted percolation flux of :mod:`fipy_seg.pairflux`
(shear rate Gamma g(z_f), D = 1). One integral constraint per class closes the system:

    sum_k h u_k phi_i,k = f_i sum_k h u_k,

u = 1 for the mass constraint (eq. 3.9) and the velocity profile for the flux constraint
(eq. 3.7). The n N equations are solved together by Newton's method with the analytic
sparse Jacobian (block bidiagonal with dense n x n blocks, plus n constraint rows), a step
limited component-wise to keep phi > 0 and backtracking on the residual. The starting guess comes from the
same problem on a grid half as fine (grid sequencing); on the coarsest grid (at most
``COARSEST`` cells), from continuation in Gamma starting at the well-mixed state.
Summing R over i gives sum_i phi constant in z, so sum_i phi = 1 holds to round-off.

Discretisation error is O(h^2) (second order; measured in the tests).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from fipy_seg.pairflux import PairFlux
from fipy_seg.sparse import SparsePattern


class ConvergenceError(RuntimeError):
    """A nonlinear solve did not reach its tolerance."""


@dataclass
class NewtonReport:
    """What a Newton solve did.

    Attributes
    ----------
    iterations : int
        Newton iterations over all grids and continuation steps.
    residual : float
        Final max |residual| on the finest grid.
    continuation_steps : int
        Extra Gamma steps needed on the coarsest grid (0: direct solve worked).
    grids : int
        Grids in the sequence (1: no sequencing).
    """

    iterations: int
    residual: float
    continuation_steps: int
    grids: int


COARSEST = 16
"""Cells of the coarsest grid in the grid sequence."""


class ZeroFluxSystem:
    """The discrete zero-flux system on one grid: residual and sparse Jacobian.

    Parameters
    ----------
    s : ndarray (n, n)
        Dimensionless S matrix (S/d0).
    fractions : ndarray (n,)
        Overall fractions f_i.
    gamma : float
        Gamma = d0 gammadot delta / D.
    shear, weight : callable
        Shear factor g(z) (evaluated at faces) and constraint weight u(z) (at cell centres;
        1 for the mass constraint), z in [-1, 0].
    cells : int
    fitted : bool
        Exponentially fitted (second order) or upwinded (first order) pair fluxes.
    """

    def __init__(self, s: NDArray, fractions: NDArray, gamma: float,
                 shear: Callable[[NDArray], NDArray], weight: Callable[[NDArray], NDArray],
                 cells: int, fitted: bool = True) -> None:
        n = s.shape[0]
        self.n, self.cells, self.h = n, cells, 1.0 / cells
        self.z = -1.0 + (np.arange(cells) + 0.5) * self.h
        self.weights = np.asarray(weight(self.z), dtype=float) * np.ones(cells)
        self.targets = fractions * self.h * self.weights.sum()
        faces_z = -1.0 + np.arange(1, cells) * self.h
        g = np.asarray(shear(faces_z), dtype=float) * np.ones(cells - 1)
        self.flux = PairFlux(s, gamma * g, np.full(cells - 1, self.h), 1.0, fitted=fitted)
        # Face residuals are differences of O(1) values divided by h.
        self.round_off = 1e-13 / self.h
        self._pattern()

    def _pattern(self) -> None:
        """Fix the sparsity pattern once."""
        n, faces = self.n, self.cells - 1
        # Unknowns ordered cell by cell (index k n + i); face rows likewise (f n + i);
        # the n constraint rows come last.
        base = np.arange(faces)[:, None] * n + np.arange(n)[None, :]
        rows = np.broadcast_to(base[:, :, None], (faces, n, n)).ravel()
        cols = np.broadcast_to(base[:, None, :], (faces, n, n)).ravel()
        con_rows = faces * n + np.repeat(np.arange(n), self.cells)
        con_cols = (np.arange(self.cells)[None, :] * n + np.arange(n)[:, None]).ravel()
        self.pattern = SparsePattern(np.concatenate([rows, rows, con_rows]),
                                     np.concatenate([cols, cols + n, con_cols]), n * self.cells)
        self._con_vals = np.tile(self.h * self.weights, n)

    def residual(self, phi: NDArray) -> NDArray:
        """Face residuals (cell-major) followed by the n constraint residuals."""
        lower, upper = phi[:, :-1], phi[:, 1:]
        r_face = self.flux.flux(lower, upper) - (upper - lower) / self.h
        r_con = self.h * (phi @ self.weights) - self.targets
        return np.concatenate([r_face.T.ravel(), r_con])

    def jacobian(self, phi: NDArray) -> sp.csc_matrix:
        d_lower, d_upper = self.flux.jacobian(phi[:, :-1], phi[:, 1:])
        idx = np.arange(self.n)
        d_lower[idx, idx, :] += 1.0 / self.h
        d_upper[idx, idx, :] -= 1.0 / self.h
        return self.pattern.matrix(np.concatenate([np.moveaxis(d_lower, 2, 0).ravel(),
                                                   np.moveaxis(d_upper, 2, 0).ravel(),
                                                   self._con_vals]))

    def newton(self, phi0: NDArray, tol: float, max_iter: int) -> tuple[NDArray, int, float]:
        """Damped Newton from phi0; returns (phi, iterations, max |residual|) or raises."""
        phi = phi0.copy()
        res = self.residual(phi)
        norm = np.linalg.norm(res)
        for it in range(1, max_iter + 1):
            # Natural ordering keeps the block-banded structure: far less fill than COLAMD.
            step = spla.splu(self.jacobian(phi), permc_spec="NATURAL").solve(-res)
            dphi = step.reshape(self.cells, self.n).T
            if np.abs(dphi).max() < tol and np.all(phi + dphi > 0):
                phi = phi + dphi
                return phi, it, np.abs(self.residual(phi)).max()
            if np.abs(res).max() < self.round_off:
                # The update is rounding noise of an ill-conditioned Jacobian (classes spanning
                # many decades): the residual cannot fall further.
                return phi, it, np.abs(res).max()
            # No component falls by more than 90 % in one step (component-wise, so that a
            # class that is nearly absent somewhere cannot stall the whole step); then
            # backtrack until the residual falls.
            lam = 1.0
            while True:
                trial = np.maximum(phi + lam * dphi, 0.1 * phi)
                res_t = self.residual(trial)
                norm_t = np.linalg.norm(res_t)
                if norm_t < norm or lam < 1e-4:
                    break
                lam *= 0.5
            if not np.isfinite(norm_t) or lam < 1e-4:
                raise ConvergenceError(f"Newton stalled at iteration {it} (residual {norm_t:.3g})")
            phi, res, norm = trial, res_t, norm_t
        raise ConvergenceError(f"Newton did not converge in {max_iter} iterations "
                               f"(residual {norm:.3g})")


def _prolong(phi: NDArray, cells: int) -> NDArray:
    """Interpolate a coarse solution to a finer grid, linearly in log phi."""
    coarse = phi.shape[1]
    zc = -1.0 + (np.arange(coarse) + 0.5) / coarse
    zf = -1.0 + (np.arange(cells) + 0.5) / cells
    logp = np.log(phi)
    return np.exp(np.array([np.interp(zf, zc, row) for row in logp]))


def solve_zero_flux(s: NDArray, fractions: NDArray, gamma: float,
                    shear: Callable[[NDArray], NDArray], weight: Callable[[NDArray], NDArray],
                    cells: int, fitted: bool = True, tol: float = 1e-12,
                    max_iter: int = 30) -> tuple[NDArray, NewtonReport]:
    """Solve the zero-flux system (module docstring) for phi, shape (n, cells).

    Arguments are those of :class:`ZeroFluxSystem`; ``tol`` bounds the last Newton update.
    """
    levels = [cells]
    while levels[-1] // 2 >= COARSEST and levels[-1] % 2 == 0:
        levels.append(levels[-1] // 2)
    levels.reverse()

    def system(g: float, cells_l: int) -> ZeroFluxSystem:
        return ZeroFluxSystem(s, fractions, g, shear, weight, cells_l, fitted)

    phi, total_iter, steps, res = _continuation(system, fractions, gamma, levels[0], tol,
                                                max_iter)
    for cells_l in levels[1:]:
        try:
            phi, it, res = system(gamma, cells_l).newton(_prolong(phi, cells_l), tol, max_iter)
        except ConvergenceError:
            # A poor prolonged guess (steep, nearly empty classes): redo this grid from scratch.
            phi, it, more, res = _continuation(system, fractions, gamma, cells_l, tol, max_iter)
            steps += more
        total_iter += it
    return phi, NewtonReport(total_iter, res, steps, len(levels))


def _continuation(system: Callable[[float, int], ZeroFluxSystem], fractions: NDArray,
                  gamma: float, cells: int, tol: float, max_iter: int
                  ) -> tuple[NDArray, int, int, float]:
    """Continuation in Gamma from the well-mixed state: try the target directly, on failure
    halve the step from the last converged Gamma, doubling it again after each success.
    Returns (phi, Newton iterations, extra Gamma steps, final max |residual|)."""
    phi = np.repeat(fractions[:, None], cells, axis=1)
    done, step, total, steps, res = 0.0, gamma, 0, 0, 0.0
    while done < gamma:
        g_try = min(gamma, done + step)
        try:
            phi_try, it, res = system(g_try, cells).newton(phi, tol, max_iter)
        except ConvergenceError:
            if step < gamma * 1e-4:
                raise
            step *= 0.5
            continue
        total += it
        steps += 1
        phi, done = phi_try, g_try
        step *= 2.0
    return phi, total, max(steps - 1, 0), res
