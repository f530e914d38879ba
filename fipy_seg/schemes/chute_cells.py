"""Direct steady solve of the zero-flux segregation balance on a 1D column of cells.

At steady state with no-flux walls the net flux of every class vanishes on every face
(paper eq. 3.5). In dimensionless form, per face f between cells k (below) and k+1 (above),

    R_i,f = J_i,f(phi) - d_f (phi_i,k+1 - phi_i,k) / h = 0,    i = 1..n,  f = 1..N-1,

with J the pair-split, exponentially fitted percolation flux of :mod:`fipy_seg.schemes.pairflux`
(shear rate Gamma g(z_f), times a segregation closure's factor b(z_f) where there is one) and
d_f = D(z_f)/D_ref (1 without a diffusion closure). One integral constraint per class closes
the system:

    sum_k h u_k phi_i,k = f_i sum_k h u_k,

u = 1 for the mass constraint (eq. 3.9) and the velocity profile for the flux constraint
(eq. 3.7). The n N equations are solved together by Newton's method
(:func:`fipy_seg.linalg.newton.newton`) with the analytic Jacobian, a step limited
component-wise to keep phi > 0 and backtracking on the residual, until every equation's
residual relative to the size of its terms is below ``tol``. Each step's linear system carries
the running masses as extra unknowns (:class:`BorderedSteps`), which makes it banded.

Starting guesses come from grid sequencing: the same problem on grids about half as fine, down
to ``COARSEST`` cells, prolonged linearly in log phi; on the coarsest grid, from continuation
in Gamma starting at the well-mixed state (one grid finer where that fails: the coarsest grid
can be too coarse for the sharpest sublayers). Up to a layer Peclet number P = Gamma
max|S_ij| max g/d of ``STRONG_PECLET`` every grid solves the target Gamma. Above, the profile
spans e^-P (hundreds of decades at P = 1000) and a coarse grid at the target Gamma cannot
hold it: every grid solves Gamma in proportion to its cells (the finest grid's cell Peclet
number), from the coarser grid's solution extrapolated linearly in log phi over Gamma. Where
Newton's method fails from a starting guess, the grid continues in Gamma from the newest
solution (:func:`_continuation`).
Summing R over i gives sum_i phi constant in z, so sum_i phi = 1 holds to round-off.

Discretisation error is O(h^2) (second order; measured in the tests).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from fipy_seg.linalg.newton import ConvergenceError, gmres, gmres_tolerance, newton, rate_scale
from fipy_seg.linalg.sparse import SparsePattern, block_tridiagonal
from fipy_seg.linalg.tridiagonal import Tridiagonals
from fipy_seg.schemes.pairflux import ConcentrationLaw, SharedWeightLogFlux, pair_flux, s_bound

__all__ = ["ConvergenceError", "NewtonReport", "BorderedSteps", "ZeroFluxSystem",
           "KrylovZeroFluxSystem", "layer_peclet", "solve_zero_flux", "ChuteCells"]


@dataclass
class NewtonReport:
    """What a Newton solve did.

    Attributes
    ----------
    iterations : int
        Newton iterations over all grids and continuation steps.
    residual : float
        Final max scaled residual (a relative error of each equation) on the finest grid.
    continuation_steps : int
        Newton solves beyond one per grid: the extra Gamma steps of the continuations (0:
        every grid solved directly from its starting guess).
    grids : int
        Grids in the sequence (1: no sequencing).
    """

    iterations: int
    residual: float
    continuation_steps: int
    grids: int


COARSEST = 16
"""Fewest cells of a grid in the grid sequence."""

STRONG_PECLET = 200.0
"""Layer Peclet number Gamma max|S_ij| max g/d above which the grids of the sequence solve Gamma
in proportion to their cells (module docstring). Below it, the target Gamma on every grid
(Table 1 at Gamma = 200 has 63-152, the broad log-normal at Gamma = 300 of the robustness
tests 141). Figure 3's log-normal at Gamma = 5000 has 940: solving that Gamma on every grid
took 16 continuation steps of about 22 Newton iterations each on the 118-cell grid (measured),
and the solution did not converge on the next grid."""

_FLOOR = float(np.finfo(float).smallest_subnormal)
"""Concentrations are floored here before their logarithm is taken: a class that underflowed
to 0 stays about 0. Not higher: at Gamma = 5000 classes fall below 1e-300, and a guess floored
at 1e-300 took Newton one iteration per decade down to them (13 of the finest grid's 14)."""


class BorderedSteps:
    """The linear systems of the Newton steps on one grid, with the running masses as unknowns.

    A step couples the two cells of every interior face (n rows per face) and closes with one
    constraint row per class that sums over every cell. Those dense rows make the LU of the
    plain Jacobian pivot across the whole column once the forward elimination grows (by up to
    e^P over a layer of Peclet number P), which fills it quadratically in cells: 49 M entries
    and 7.6 s for 20 classes on 944 cells at Gamma = 5000 (measured). With the running masses
    m_i,k = sum_(k' <= k) h u_k' dphi_i,k' as unknowns next to dphi_i,k, one row per cell and
    class (m_i,k - m_i,k-1 = h u_k dphi_i,k), the constraint row holds m_i,N alone and
    every row couples neighbouring cells only: the system is banded (2n - 1 diagonals on either
    side) and its LU in natural order keeps the band (1.7 M entries and 0.14 s there).
    Uncoupled, each class's system is tridiagonal once its unknowns are ordered dphi_0, m_0,
    dphi_1, m_1, ... (:meth:`_class_factor`).

    Parameters
    ----------
    n, cells : int
        Classes and cells.
    mass : ndarray (cells,)
        h u_k, each cell's weight in the constraints.
    coupled : bool
        Dense n x n face blocks (the Jacobian) or their diagonals (each class with the others
        frozen: the Krylov preconditioner).
    """

    def __init__(self, n: int, cells: int, mass: NDArray, coupled: bool) -> None:
        self.n, self.cells, self.coupled = n, cells, coupled
        self.mass = np.asarray(mass, float)
        if not coupled:
            return
        faces = cells - 1
        # unknowns cell by cell: dphi_i,k at 2 n k + i, m_i,k at 2 n k + n + i; the running
        # mass rows share the indices of dphi, the face rows (and, in the last cell, the
        # constraint rows) those of m
        phi = np.arange(cells)[:, None] * 2 * n + np.arange(n)[None, :]
        run = phi + n
        self._phi, self._run = phi.ravel(), run.ravel()
        rows = np.broadcast_to(run[:-1, :, None], (faces, n, n)).ravel()
        below = np.broadcast_to(phi[:-1, None, :], (faces, n, n)).ravel()
        above = np.broadcast_to(phi[1:, None, :], (faces, n, n)).ravel()
        self.pattern = SparsePattern(
            np.concatenate([rows, rows, phi.ravel(), phi.ravel(), phi[1:].ravel(), run[-1]]),
            np.concatenate([below, above, phi.ravel(), run.ravel(), run[:-1].ravel(), run[-1]]),
            2 * n * cells)
        self._fixed = np.concatenate([np.repeat(-self.mass, n), np.ones(n * cells),
                                      -np.ones(n * faces), np.ones(n)])

    def factor(self, lower: NDArray, upper: NDArray) -> Callable[[NDArray], NDArray]:
        """The LU of the system whose face blocks are ``lower`` and ``upper`` (the change of
        the face fluxes with the cell below and above: (faces, n, n) if coupled, else (faces,
        n)). Returns its solve: a right-hand side with the face rows face by face, then the n
        constraint rows, to the change of phi cell by cell (the ordering of the residual and
        of the unknowns of :meth:`ZeroFluxSystem.residual`)."""
        if not self.coupled:
            return self._class_factor(lower, upper)
        lu = spla.splu(self.pattern.matrix(np.concatenate([lower.ravel(), upper.ravel(),
                                                           self._fixed])),
                       permc_spec="NATURAL")
        size, phi, run = 2 * self.n * self.cells, self._phi, self._run

        def solve(rhs: NDArray) -> NDArray:
            full = np.zeros(size)
            full[run] = rhs
            return lu.solve(full)[phi]
        return solve

    def _class_factor(self, lower: NDArray, upper: NDArray) -> Callable[[NDArray], NDArray]:
        """:meth:`factor` of the uncoupled system, class by class: with each class's unknowns
        in the order dphi_0, m_0, dphi_1, m_1, ..., its running-mass row of cell k (-h u_k
        dphi_k + m_k - m_k-1) at 2k, its face row k (lower_k dphi_k + upper_k dphi_k+1) at
        2k + 1 and its constraint row (m_N-1) last, every class's system is tridiagonal, and
        the n of them are one LAPACK ``dgttrf`` with its partial pivoting (the face rows have
        no diagonal). Cell by cell, as the coupled system is ordered, its band was 2n wide:
        SuperLU took 1.8 ms a factorisation of the 50-class chute's (42 % of its solve)."""
        n, cells = self.n, self.cells
        main = np.zeros((n, 2 * cells))
        main[:, 0::2] = -self.mass
        main[:, -1] = 1.0
        below, above = np.zeros((2, n, 2 * cells - 1))
        below[:, 1::2] = -1.0                       # m_k-1 in the running-mass rows
        below[:, 0:-1:2] = lower.T                  # dphi_k in face row k
        above[:, 0::2] = 1.0                        # m_k in the running-mass rows
        above[:, 1::2] = upper.T                    # dphi_k+1 in face row k
        try:
            lu = Tridiagonals(below[..., None], main[..., None], above[..., None])
        except ConvergenceError as error:
            raise ConvergenceError(f"the classes' Newton systems on {cells} cells (class, "
                                   f"row 2k for cell k's running mass, 2k + 1 for its face "
                                   f"or the constraint): {error}") from error

        def solve(rhs: NDArray) -> NDArray:
            full = np.zeros((n, 2 * cells, 1))
            full[:, 1::2, 0] = rhs.reshape(cells, n).T
            return lu.solve(full)[:, 0::2, 0].T.ravel()
        return solve


class ZeroFluxSystem:
    """The discrete zero-flux system on one grid: residual and sparse Jacobian.

    Parameters
    ----------
    s : ndarray (n, n) or ConcentrationLaw
        Dimensionless S matrix (S/d0), or S(c) linear in the concentrations (a
        :class:`~fipy_seg.physics.species.SizeDensityLaw` on diameters a/d0).
    fractions : ndarray (n,)
        Overall fractions f_i.
    gamma : float
        Gamma = d0 gammadot delta / D.
    shear, weight : callable
        Shear factor g(z) (evaluated at faces; times the segregation closure's factor b(z)
        where S varies across the layer) and constraint weight u(z) (at cell centres; 1 for
        the mass constraint), z in [-1, 0].
    cells : int
    fitted : bool
        Exponentially fitted (second order) or upwinded (first order) pair fluxes.
    diffusivity : callable, optional
        D(z) / D_ref >= 0 at the faces (a diffusion closure; None: 1, D = D_ref everywhere).
    """

    coupled = True
    """Newton steps with the whole Jacobian (here) or each class's own operator."""

    def __init__(self, s: NDArray | ConcentrationLaw, fractions: NDArray, gamma: float,
                 shear: Callable[[NDArray], NDArray], weight: Callable[[NDArray], NDArray],
                 cells: int, fitted: bool = True,
                 diffusivity: Callable[[NDArray], NDArray] | None = None) -> None:
        self.n, self.cells, self.h = fractions.size, cells, 1.0 / cells
        self.z = -1.0 + (np.arange(cells) + 0.5) * self.h
        self.weights = np.asarray(weight(self.z), dtype=float) * np.ones(cells)
        self.targets = fractions * self.h * self.weights.sum()
        faces_z = -1.0 + np.arange(1, cells) * self.h
        self.face_shear = gamma * np.asarray(shear(faces_z), dtype=float) * np.ones(cells - 1)
        self.face_diffusivity = np.ones(cells - 1) * (
            1.0 if diffusivity is None else np.asarray(diffusivity(faces_z), dtype=float))
        self._conductance = self.face_diffusivity / self.h
        self.flux = self._make_flux(s, fitted)

    def _make_flux(self, s: NDArray | ConcentrationLaw, fitted: bool):
        return pair_flux(s, self.face_shear, np.full(self.cells - 1, self.h),
                         self.face_diffusivity, fitted=fitted)

    @cached_property
    def steps(self) -> BorderedSteps:
        """The Newton steps' linear systems (built on first use: a transient never takes
        one)."""
        return BorderedSteps(self.n, self.cells, self.h * self.weights, self.coupled)

    # -- the face fluxes: the one assembly of the steady and the transient chute ---------
    def face_flux(self, phi: NDArray) -> NDArray:
        """Net flux of every class through every interior face (n, cells - 1): the pair
        flux minus diffusion, J - D_f (phi_above - phi_below) / h."""
        lower, upper = phi[:, :-1], phi[:, 1:]
        return self.flux.flux(lower, upper) - self._conductance * (upper - lower)

    def face_jacobian(self, phi: NDArray) -> tuple[NDArray, NDArray]:
        """d(face_flux) / d(phi below) and / d(phi above), each (n, n, cells - 1)."""
        d_lower, d_upper = self.flux.jacobian(phi[:, :-1], phi[:, 1:])
        idx = np.arange(self.n)
        d_lower[idx, idx, :] += self._conductance
        d_upper[idx, idx, :] -= self._conductance
        return d_lower, d_upper

    def face_scale(self, phi: NDArray) -> NDArray:
        """Size of the terms of each face flux (n, cells - 1), for relative residuals."""
        lower, upper = phi[:, :-1], phi[:, 1:]
        a_lower, a_upper = self.flux.coefficients(lower, upper)
        return (np.abs(lower * a_lower) + np.abs(upper * a_upper)
                + (lower + upper) * self._conductance)

    def linearization(self, phi: NDArray
                      ) -> tuple[Callable[[NDArray], NDArray], NDArray, NDArray]:
        """At phi: the face fluxes' change (n, cells - 1) for a change dphi, as a function
        (what does not depend on dphi computed once), and each class's own face coefficients
        with the other classes frozen, d(face_flux_i) / d(phi_i) below and above (n, cells -
        1) each (the Krylov preconditioners)."""
        jvp, a_lower, a_upper = self.flux.linearize(phi[:, :-1], phi[:, 1:])

        def change(dphi: NDArray) -> NDArray:
            d_lo, d_up = dphi[:, :-1], dphi[:, 1:]
            return jvp(d_lo, d_up) - self._conductance * (d_up - d_lo)
        return change, a_lower + self._conductance, a_upper - self._conductance

    # -- the steady system ----------------------------------------------------------------
    def residual(self, phi: NDArray) -> NDArray:
        """Face residuals (cell-major) followed by the n constraint residuals."""
        r_con = self.h * (phi @ self.weights) - self.targets
        return np.concatenate([self.face_flux(phi).T.ravel(), r_con])

    def linear_step(self, phi: NDArray, res: NDArray, error: float, tol: float) -> NDArray:
        """The Newton step: solve J step = -res (banded LU, :class:`BorderedSteps`; exact,
        whatever the scaled residual ``error`` and the Newton tolerance ``tol``)."""
        d_lower, d_upper = self.face_jacobian(phi)
        return self.steps.factor(np.moveaxis(d_lower, 2, 0), np.moveaxis(d_upper, 2, 0))(-res)

    def fixed_point(self, phi: NDArray) -> NDArray | None:
        """One iteration of the frozen-coefficient fixed point from phi (n, cells), or None
        where it has no next iterate.

        The pair-flux coefficients frozen at phi, J_i = A_L,i phi_i,k + A_U,i phi_i,k+1 on
        the face above cell k, zero net flux with the conductance D_f/h fixes each class's
        ratio between neighbouring cells, phi_i,k+1 / phi_i,k = (A_L,i + D_f/h) / (D_f/h -
        A_U,i), and the mass constraint its level: every class solved exactly for frozen
        coefficients, no linear system. Each class is scaled on its own, so the classes need
        not sum to 1 in a cell; where the cells' Peclet numbers are large they overshoot and
        a ratio turns non-positive: None then."""
        a_lower, a_upper = self.flux.coefficients(phi[:, :-1], phi[:, 1:])
        ratio = (a_lower + self._conductance) / (self._conductance - a_upper)
        if not np.all(np.isfinite(ratio) & (ratio > 0)):
            return None
        log_phi = np.concatenate([np.zeros((self.n, 1)), np.cumsum(np.log(ratio), axis=1)],
                                 axis=1)
        shape = np.exp(log_phi - log_phi.max(axis=1, keepdims=True))
        return shape * (self.targets / (self.h * (shape @ self.weights)))[:, None]

    def scale(self, phi: NDArray) -> NDArray:
        """Size of the terms of each equation (faces cell-major, then the constraints): the
        residual divided by it is a relative error."""
        face = self.face_scale(phi)
        con = np.maximum(self.targets, 1e-300)
        # a class that has underflowed to 0 on both sides of a face (Gamma of 1e4) has no
        # terms there, and its residual is 0 too
        return np.concatenate([np.maximum(face, 1e-300).T.ravel(), con])

    def newton(self, phi0: NDArray, tol: float, max_iter: int) -> tuple[NDArray, int, float]:
        """Damped Newton from phi0 (:func:`fipy_seg.linalg.newton.newton`); returns (phi,
        iterations, max scaled residual) or raises ConvergenceError."""
        shape = (self.cells, self.n)

        def residual(x: NDArray) -> NDArray:
            return self.residual(x.reshape(shape).T)

        def step(x: NDArray, r: NDArray, error: float) -> NDArray:
            return self.linear_step(x.reshape(shape).T, r, error, tol)

        x, it, err = newton(residual, step, phi0.T.ravel(),
                            lambda x: self.scale(x.reshape(shape).T), tol, max_iter,
                            f"chute steady state on {self.cells} cells")
        return x.reshape(shape).T, it, err


def _log_prolong(phi: NDArray, cells: int) -> NDArray:
    """log phi of a solution interpolated linearly to another grid."""
    coarse = phi.shape[1]
    zc = -1.0 + (np.arange(coarse) + 0.5) / coarse
    zf = -1.0 + (np.arange(cells) + 0.5) / cells
    logp = np.log(np.maximum(phi, _FLOOR))
    return np.array([np.interp(zf, zc, row) for row in logp])


def _prolong(phi: NDArray, cells: int) -> NDArray:
    """Interpolate a coarse solution to a finer grid, linearly in log phi."""
    return np.exp(_log_prolong(phi, cells))


_State = tuple[float, NDArray]
"""A converged solution: (Gamma, phi (n, cells)) on some grid."""


def _start(history: list[_State], gamma: float, cells: int, extrapolate: bool) -> NDArray:
    """The starting guess at ``gamma`` on ``cells`` cells from the newest converged states:
    the newest (prolonged), or with ``extrapolate`` its log phi extended linearly in Gamma
    through the newest two and capped at phi = 1. log phi of a segregated profile is close to
    linear in Gamma (for a separable law exactly, up to a constant per class), while Newton's
    step limit lowers a concentration by one decade per iteration: guessed without the
    extrapolation, a step from Gamma = 2500 to 5000 costs as many iterations as the decades
    the smallest concentration falls (hundreds)."""
    g1, phi1 = history[-1]
    g0, phi0 = history[-2] if len(history) > 1 else history[-1]
    if not extrapolate or gamma == g1 or g0 == g1:
        return phi1 if phi1.shape[1] == cells else _prolong(phi1, cells)
    log1, log0 = _log_prolong(phi1, cells), _log_prolong(phi0, cells)
    return np.exp(np.clip(log1 + (gamma - g1) / (g1 - g0) * (log1 - log0), np.log(_FLOOR), 0.0))


def layer_peclet(s: NDArray | ConcentrationLaw, gamma: float,
                 shear: Callable[[NDArray], NDArray],
                 diffusivity: Callable[[NDArray], NDArray] | None = None) -> float:
    """The layer's Peclet number Gamma max|S_ij| max g / d (d = D/D_ref, 1 by default): the
    e-folds across the layer of the pair that segregates most (the cells it needs for a
    cell Peclet number of 1). Points where g and d both vanish carry nothing."""
    z = np.linspace(-1.0, 0.0, 201)
    g = np.asarray(shear(z), float) * np.ones_like(z)
    d = np.ones_like(z) if diffusivity is None else (np.asarray(diffusivity(z), float)
                                                     * np.ones_like(z))
    ratio = np.divide(g, d, out=np.where(g > 0, np.inf, 0.0), where=d > 0)
    return float(gamma * s_bound(s).max() * np.max(ratio))


def solve_zero_flux(s: NDArray | ConcentrationLaw, fractions: NDArray, gamma: float,
                    shear: Callable[[NDArray], NDArray], weight: Callable[[NDArray], NDArray],
                    cells: int, fitted: bool = True, tol: float = 1e-10,
                    max_iter: int = 30, krylov_law: tuple[NDArray, float] | None = None,
                    diffusivity: Callable[[NDArray], NDArray] | None = None
                    ) -> tuple[NDArray, NewtonReport]:
    """Solve the zero-flux system (module docstring) for phi, shape (n, cells).

    Arguments are those of :class:`ZeroFluxSystem`; ``tol`` bounds the final scaled residual.
    ``krylov_law = (diameters, B)`` switches to :class:`KrylovZeroFluxSystem` (the log-ratio
    law with a shared weight per face, O(n) per class).
    """
    levels = [cells]
    # halves rounded up: the prolongation interpolates, so an odd grid has coarser ones too
    while (half := -(-levels[-1] // 2)) >= COARSEST:
        levels.append(half)
    levels.reverse()
    strong = layer_peclet(s, gamma, shear, diffusivity) > STRONG_PECLET

    def system(g: float, cells_l: int) -> ZeroFluxSystem:
        if krylov_law is not None:
            return KrylovZeroFluxSystem(*krylov_law, fractions, g, shear, weight, cells_l,
                                        diffusivity=diffusivity)
        return ZeroFluxSystem(s, fractions, g, shear, weight, cells_l, fitted, diffusivity)

    def level_gamma(cells_l: int) -> float:
        return gamma * (cells_l / cells) if strong else gamma

    while True:
        mixed = [(0.0, np.repeat(fractions[:, None], levels[0], axis=1))]
        coarsest = system(level_gamma(levels[0]), levels[0])
        try:
            # plain steps from well mixed: extrapolating through the well-mixed state was no
            # faster (measured on finest grids of 64-400 cells at Gamma = 5000 and 1e4)
            history, total_iter, solves, res = _continuation(
                system, levels[0], mixed, level_gamma(levels[0]), tol, max_iter, False,
                first=_fixed_point_guess(coarsest, mixed[0][1]))
            break
        except ConvergenceError:
            # the coarsest grid can be too coarse for the sharpest sublayers (cell Peclet
            # numbers in the hundreds): start the sequence one grid finer
            if len(levels) == 1:
                raise
            levels = levels[1:]
    for cells_l in levels[1:]:
        history, it, more, res = _continuation(system, cells_l, history, level_gamma(cells_l),
                                               tol, max_iter, True)
        total_iter += it
        solves += more
    return history[-1][1], NewtonReport(total_iter, res, max(solves - len(levels), 0),
                                        len(levels))


FIXED_POINT_GUESS = 5
"""The coarsest grid's first Newton solve starts from up to this many iterations of the
frozen-coefficient fixed point (:meth:`ZeroFluxSystem.fixed_point`) from well mixed,
stopping at the first that has no next iterate. On the coarsest grids of the moderate
Peclet numbers one iteration is what there is (the next has none), and from it Newton took
6-8 steps where from well mixed it took 11-15 (10, 20 and 50 classes at Gamma 175-200)."""


def _fixed_point_guess(system: ZeroFluxSystem, phi: NDArray) -> NDArray:
    """phi after up to :data:`FIXED_POINT_GUESS` fixed-point iterations of ``system``."""
    for _ in range(FIXED_POINT_GUESS):
        following = system.fixed_point(phi)
        if following is None:
            break
        phi = following
    return phi


def _continuation(system: Callable[[float, int], ZeroFluxSystem], cells: int,
                  history: list[_State], gamma: float, tol: float, max_iter: int,
                  extrapolate: bool, first: NDArray | None = None
                  ) -> tuple[list[_State], int, int, float]:
    """Continuation in Gamma to ``gamma`` on ``cells`` cells from the converged states
    ``history`` (increasing Gamma, on this grid or coarser ones, the first well mixed).

    Each try starts from :func:`_start` (the first from ``first`` instead, if given): first
    at the target, then, after a failure, half the step from the newest state's Gamma,
    doubling it again after each success. Where even a
    step of ``gamma``/1e4 fails from a state of a coarser grid, that state is dropped and the
    continuation goes on from the one before it (a prolonged coarse solution can be too far
    from this grid's; the well-mixed state is the last resort); from a state of this grid
    ConvergenceError is raised. Returns (the history with this grid's states appended, Newton
    iterations, Newton solves, final max scaled residual).
    """
    history = list(history)
    total, solves, res = 0, 0, 0.0
    step = gamma - history[-1][0]
    while history[-1][0] < gamma or history[-1][1].shape[1] != cells:
        g_try = min(gamma, history[-1][0] + step)
        start = _start(history, g_try, cells, extrapolate) if first is None else first
        first = None
        try:
            phi, it, res = system(g_try, cells).newton(start, tol, max_iter)
        except ConvergenceError:
            if step > gamma * 1e-4:
                step *= 0.5
            elif len(history) > 1 and history[-1][1].shape[1] != cells:
                history.pop()
                step = gamma - history[-1][0]
            else:
                raise
            continue
        total += it
        solves += 1
        history.append((g_try, phi))
        step *= 2.0
    return history, total, solves, res


class KrylovZeroFluxSystem(ZeroFluxSystem):
    """The zero-flux system with the shared-weight log-ratio flux, solved by Newton-Krylov.

    The flux is :class:`fipy_seg.schemes.pairflux.SharedWeightLogFlux` (O(n N) per evaluation); each
    Newton step is solved by GMRES with Jacobian-vector products of the same cost, preconditioned
    by the exact Jacobian of every class with the other classes frozen (one bidiagonal system
    with a constraint row per class; with the running masses of :class:`BorderedSteps`, one
    tridiagonal system per class), to the relative residual
    :func:`~fipy_seg.linalg.newton.gmres_tolerance` asks (inexact Newton, as the layers'
    steps; on the 50-class chute at Gamma 200 it took 25 Newton steps and 147 GMRES
    iterations where a fixed 1e-10 took 21 and 377), each step's classes' masses and sum
    then made exact (:meth:`_exact_sum`). Cost per Newton step is
    O(n N) times the GMRES iterations, against O(n^3 N) for the dense-block LU.

    Parameters as for :class:`ZeroFluxSystem`, with ``diameters`` and ``B`` of the law
    S = B min(a_i, a_j) ln(a_i/a_j) in place of the S matrix.
    """

    coupled = False

    def __init__(self, diameters: NDArray, B: float, fractions: NDArray, gamma: float,
                 shear: Callable[[NDArray], NDArray], weight: Callable[[NDArray], NDArray],
                 cells: int, diffusivity: Callable[[NDArray], NDArray] | None = None) -> None:
        self._diameters, self._B = np.asarray(diameters, float), B
        self.gmres_iterations = 0
        super().__init__(None, fractions, gamma, shear, weight, cells, diffusivity=diffusivity)

    def _make_flux(self, s: None, fitted: bool) -> SharedWeightLogFlux:
        return SharedWeightLogFlux(self._diameters, self._B, self.face_shear,
                                   np.full(self.cells - 1, self.h), self.face_diffusivity)

    def linear_step(self, phi: NDArray, res: NDArray, error: float, tol: float) -> NDArray:
        n, cells, h = self.n, self.cells, self.h
        change, lower, upper = self.linearization(phi)
        precondition = self.steps.factor(lower.T, upper.T)

        def matvec(v: NDArray) -> NDArray:
            dphi = v.reshape(cells, n).T
            return np.concatenate([change(dphi).T.ravel(),
                                   h * (dphi @ self.weights)])

        step, its = gmres(matvec, precondition, -res, gmres_tolerance(error, tol))
        self.gmres_iterations += its
        return self._exact_sum(phi, step.reshape(cells, n).T, res).T.ravel()

    def _exact_sum(self, phi: NDArray, step: NDArray, res: NDArray) -> NDArray:
        """``step`` (n, cells) with the classes' masses and their sum in every cell made
        exact: the step's equations hold in these directions, which the scaled residual
        hardly sees, so that an inexact GMRES solve does not move them off by its tolerance
        (on the 50-class chute at Gamma 200: each class's mass 1.8e-11 and the sum 1.4e-11
        off, against round-off with the correction).

        Summed over the classes the pair fluxes cancel for any change, so the face rows
        leave -D_f/h (s_above - s_below) = -sum_i r_f,i, which with the summed constraint
        rows fixes the sum s of the step in every cell. The correction phi_i,k (alpha_i +
        e_k) then meets s in every cell and each class's constraint row h sum_k u_k
        step_i,k = -r_con,i: e eliminated, alpha solves an n x n system (a graph Laplacian
        over the classes, singular along alpha = 1, e = -1, no correction), whose gauge
        sum(alpha) = 0 is added to it. A class absent from every cell has only its own
        homogeneous equations: its step is 0, and it is left out of the system. Where D
        vanishes on a face the sum is not fixed across it: the step is returned as it is."""
        if not np.all(self._conductance > 0):
            return step
        n, cells = self.n, self.cells
        mass = self.h * self.weights
        present = phi @ mass > 0
        step = np.where(present[:, None], step, 0.0)
        faces = res[: n * (cells - 1)].reshape(cells - 1, n).sum(axis=1)
        rise = np.concatenate([[0.0], np.cumsum(faces / self._conductance)])
        masses = -res[n * (cells - 1):]
        s = rise + (masses.sum() - mass @ rise) / mass.sum()
        t, m = s - step.sum(axis=0), (masses - step @ mass)[present]
        total = phi.sum(axis=0)
        on = phi[present]
        laplacian = np.diag(on @ mass) - (on * (mass / total)) @ on.T
        alpha = np.zeros(n)
        alpha[present] = np.linalg.solve(laplacian + 1.0 / on.shape[0],
                                         m - on @ (mass * t / total))
        return step + phi * (alpha[:, None] + (t - alpha @ phi) / total)


class ChuteCells:
    """The chute's cell balances for transients: M dphi/dt + R(phi) = 0 with no-flux walls.

    R is the divergence of the face fluxes of :class:`ZeroFluxSystem` (the pair flux minus
    diffusion, d_f = D/D_ref; its ``face_*`` methods are the one assembly of both), so a
    transient ends on the same discrete steady state as :func:`solve_zero_flux`; M is the cell
    width h times ``weight`` (1 in time, the velocity u(z) when the march runs down the
    chute, x playing the role of time). The stage solves R(phi) + sigma M phi = rhs of
    :mod:`fipy_seg.stepping.trbdf2` use Newton's method with the block-tridiagonal Jacobian
    (``method="direct"``) or, for the log-ratio law, GMRES with
    each class's own tridiagonal operator as preconditioner (``"krylov"``).

    Parameters
    ----------
    system : ZeroFluxSystem or KrylovZeroFluxSystem
        Supplies the flux, the grid and the method (Krylov for the latter).
    weight : ndarray (cells,)
        Transient coefficient per cell.
    tol : float
        Scaled residual of every stage solve.
    max_iter : int
        Newton iterations allowed a stage solve.
    rate : float
        With ``rate`` > 0 every stage also solves to |residual| <= rate M in each cell
        (:func:`fipy_seg.stepping.settings.resolved_rate`,
        :func:`~fipy_seg.linalg.newton.rate_scale`).
    """

    is_root = True

    def __init__(self, system: ZeroFluxSystem, weight: NDArray, tol: float = 1e-10,
                 max_iter: int = 30, rate: float = 0.0) -> None:
        self.system, self.tol, self.max_iter, self.rate = system, tol, max_iter, rate
        self.n, self.cells, self.h = system.n, system.cells, system.h
        self.krylov = isinstance(system, KrylovZeroFluxSystem)
        self.mass = np.broadcast_to(self.h * np.asarray(weight, float), (self.n, self.cells))
        self.pattern = block_tridiagonal(self.n, self.cells)
        self.iterations = 0
        """Newton iterations of all stage solves so far."""

    @staticmethod
    def _divergence(g: NDArray) -> NDArray:
        """Cell balances (n, cells) of face fluxes g (n, cells - 1): out of the cell below,
        into the cell above."""
        r = np.zeros((g.shape[0], g.shape[1] + 1))
        r[:, :-1] += g
        r[:, 1:] -= g
        return r

    def residual(self, phi: NDArray, t: float = 0.0) -> NDArray:
        return self._divergence(self.system.face_flux(phi))

    def _scale(self, phi: NDArray, sigma: float) -> NDArray:
        face = self.system.face_scale(phi)
        out = sigma * self.mass * np.abs(phi)
        out[:, :-1] += face
        out[:, 1:] += face
        return np.maximum(rate_scale(out, self.mass, self.rate, self.tol), 1e-300)

    def _jacobian(self, phi: NDArray, sigma: float) -> sp.csc_matrix:
        d_lower, d_upper = self.system.face_jacobian(phi)
        dl, du = np.moveaxis(d_lower, 2, 0).ravel(), np.moveaxis(d_upper, 2, 0).ravel()
        return self.pattern.matrix(np.concatenate([dl, du, -dl, -du,
                                                   (sigma * self.mass).T.ravel()]))

    def _krylov_step(self, phi: NDArray, r: NDArray, sigma: float) -> NDArray:
        n, cells = self.n, self.cells
        change, lower, upper = self.system.linearization(phi)
        main = sigma * self.mass.copy()
        main[:, :-1] += lower
        main[:, 1:] -= upper
        # every class's own tridiagonal operator, all factorised by one LAPACK call
        classes = Tridiagonals(-lower[..., None], main[..., None], upper[..., None])

        def matvec(v: NDArray) -> NDArray:
            d = v.reshape(n, cells)
            return (sigma * self.mass * d + self._divergence(change(d))).ravel()

        def precondition(v: NDArray) -> NDArray:
            return classes.solve(v.reshape(n, cells, 1)).ravel()

        step, _ = gmres(matvec, precondition, -r.ravel(), 1e-8)
        return step.reshape(n, cells)

    def stage(self, sigma: float, rhs: NDArray, guess: NDArray, t: float = 0.0) -> NDArray:
        """The solution of R(phi) + sigma M phi = rhs."""
        def residual(phi: NDArray) -> NDArray:
            return self.residual(phi) + sigma * self.mass * phi - rhs

        def step(phi: NDArray, r: NDArray, _: float) -> NDArray:
            if self.krylov:
                return self._krylov_step(phi, r, sigma)
            jac = self._jacobian(phi, sigma)
            return spla.splu(jac, permc_spec="NATURAL").solve(-r.T.ravel()).reshape(
                self.cells, self.n).T

        phi, iterations, _ = newton(residual, step, guess, lambda p: self._scale(p, sigma),
                                    self.tol, self.max_iter,
                                    f"chute implicit stage on {self.cells} cells")
        self.iterations += iterations
        return phi

    def outflow(self, phi: NDArray, t: float = 0.0) -> None:
        return None

    def inflow(self, t: float = 0.0) -> None:
        return None


