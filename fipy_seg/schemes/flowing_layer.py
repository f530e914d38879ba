"""The bounded finite-volume scheme of a fed flowing layer, and how its equations are solved.

A structured layer (heap, cone) has columns i = 0..nx-1 along the flow and rows j = 0..nz-1
across it. With volumetric fluxes Qx through the faces normal to x (>= 0: the mean flow runs
downstream everywhere) and Qz through the faces normal to z (positive upwards; the base
face carries the outflow into the bed, the free surface none), the balance of class k in
cell (i, j) is

    V dc/dt + Qx[i+1] c^x_(i+1/2) - Qx[i] c^x_(i-1/2) + G_(j+1/2) - G_(j-1/2) = 0,

with, across the layer (the percolation flux of :mod:`fipy_seg.schemes.pairflux`, the mean flow and
diffusion on one face of area A, centre distance dz, mean velocity v = Qz/A),

    G = A [ J_pair(c_L, c_U) + v (alpha_v c_L + (1 - alpha_v) c_U) - D_f (c_U - c_L)/dz ],

where every pair and the mean flow take one fitted weight w of the face
(:func:`fipy_seg.schemes.pairflux.shared_weight`, alpha_v = w for v >= 0, 1 - w otherwise).
The closures may vary from face to face: D_f, and S_f = b_f S, the segregation closure's
factor b_f entering as gammadot_f b_f in the pair flux and in the weight's Peclet number
alike (:class:`FaceClosures`), so that each face's bound below holds with its own values. Along
the layer the face value is based on the linear upwind extrapolation

    c^x_(i+1/2) = c_i + g_i (c_i - c_(i-1)),   g_i = h_i / (h_i + h_(i-1)),

(second order; first order out of the first column, the feed composition at the inlet face),
made positive and sum-preserving by :func:`outflow_faces`: a class whose extrapolated value
would fall below half its cell value (it drops by more than 1 + 1/(2 g) between two columns,
an unresolved front) takes the smooth, positive c^2 / (4 g (c_(i-1) - c)) instead, and the
face values of the cell are renormalised to sum 1. Where no class drops that fast (every
resolved region) this is exactly the linear extrapolation. Together this is bounded by
construction:

* each class's linearised operator is an M-matrix (the shared weight makes every downwind
  coefficient smaller than the diffusion; the x terms only add c times a positive factor to
  the diagonal and a non-negative inflow to the right-hand side), so c >= 0;
* the weights are the same for every class, the pair fluxes cancel and the face values sum
  to 1, so summing over the classes gives the mixture's balance, whose solution is
  sum_k c_k = 1; hence c <= 1;
* face fluxes leave one cell and enter the next: each class is conserved to round-off.

Because the face values along x are upwind-biased, column i depends only on columns i-1 and
i-2, so the Jacobian of the whole layer is block lower triangular over the columns:

* the steady state is marched column by column (:meth:`LayerScheme.march`), each column a
  Newton solve of n nz unknowns started from the column upstream;
* an implicit stage of a transient, R(c) + sigma V c = rhs, is one Newton solve of the whole
  layer (:meth:`LayerScheme.stage`); residuals and Jacobians are built for all columns at
  once.

Each column's own system is block tridiagonal with dense n x n blocks. ``direct`` (any law)
factors it as a band matrix (LAPACK), and a stage's Newton step is a block forward
substitution over the columns with those factors. ``krylov`` (the log-ratio law) solves with
GMRES, O(n) flux and Jacobian products, one column in the march and the whole layer at once
in a stage, preconditioned by the Jacobian without the coupling between classes solved
exactly (:class:`_KrylovColumns`: the classes' sum first, then each class's tridiagonal
operator, the columns by block forward substitution); both methods solve the same equations.
Newton converges only when every cell's residual, relative to the fluxes through it, is
below ``rtol``; otherwise :class:`~fipy_seg.linalg.newton.ConvergenceError` says where and by
how much.

Plain numpy/scipy, with numba for the loops over cells and classes (the residual's
outflow faces and balance, the direct path's band Jacobians, the Krylov path's products and
preconditioner): this module never imports FiPy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.linalg import lapack

from fipy_seg.linalg.newton import ConvergenceError, gmres, gmres_tolerance, newton, rate_scale
from fipy_seg.linalg.tridiagonal import TridiagonalChain, Tridiagonals
from fipy_seg.schemes.pairflux import (
    ConcentrationPairFlux,
    PairFlux,
    SharedWeightLogFlux,
    pair_flux,
    s_bound,
    shared_weight,
)

METHODS = ("direct", "krylov")

STREAMWISE_TOL = 1e-14
"""Largest change of a concentration between two marches below which the steady march with
streamwise diffusion has converged."""

STREAMWISE_SWEEPS = 200
"""Most marches the steady state with streamwise diffusion may take."""

GUESS_COLUMNS = 5
"""A steady column's Newton solve starts from the polynomial through this many upstream
columns (fewer near the inlet), or the line through two, extrapolated to it
(:func:`extrapolated_column`): whichever would have guessed the column before better.
Measured, Newton steps of the march against the line alone (one after the other): the
figure-1 heap (200 x 40), 3 classes 414 -> 237, 50 bins 417 -> 233 (0.39 -> 0.23 s); the
README's cone, 20 bins, 448 -> 281; two classes at D = 1e-9 m^2/s (fronts that move
across the layer), 540 -> 627 on 200 x 40 and 174 -> 175 on 12 x 4 (the polynomial alone:
903 and 409). Four columns took 2-10 % more Newton steps than five on the first three."""

SUM_TOLERANCE = 1e-10
"""A Newton solve of the layer converges only once its classes sum to 1 within this in
every cell, as well as its scaled residual being below its tolerance: the residual hardly
sees the sum (inexact Krylov steps met it with the sum off by up to 1e-7 on fine grids
before each step's sum was made exact, :meth:`_KrylovColumns.solve`; a step cut back to
keep the cells positive moves it on either path: 3.7e-8 on a direct stage solved to 1e-8).
A tenth of :data:`fipy_seg.results.result.BOUND_TOLERANCE`."""


def extrapolated_column(columns: NDArray, x: NDArray, i: int, points: int = GUESS_COLUMNS
                        ) -> NDArray:
    """Column i of ``columns`` (n, nz, nx) guessed from the ``points`` columns before it (all
    of them near the inlet), i >= 1: Lagrange's polynomial through them at their centres
    ``x`` (nx,), evaluated at x[i], kept at least half the column before (a guess need not
    be accurate, but must be positive) and scaled to sum to 1 in each cell. Compiled
    (:func:`_extrapolate`): in numpy its dozen calls were a quarter of a 3-class march."""
    columns = np.asarray(columns)
    if not 1 <= i < columns.shape[2] or points < 1:
        raise ValueError(f"extrapolated_column needs 1 <= i < {columns.shape[2]} (the columns "
                         f"given) and points >= 1, got i = {i}, points = {points}")
    return _extrapolate(np.ascontiguousarray(columns), np.asarray(x, dtype=float), i, points)


@njit(cache=True)
def _extrapolate(columns, x, i, points):
    n, nz = columns.shape[0], columns.shape[1]
    lo = max(i - points, 0)
    weights = np.zeros(i - 1 - lo)
    for a in range(i - 1 - lo):
        w = 1.0
        for b in range(lo, i):
            if b != lo + a:
                w *= (x[i] - x[b]) / (x[lo + a] - x[b])
        weights[a] = w
    guess = np.empty((n, nz))
    for j in range(nz):
        total = 0.0
        for k in range(n):
            last = columns[k, j, i - 1]
            # the weights sum to 1: added as differences from the last column, a layer that
            # does not change along the flow is extrapolated exactly (a mixture that does not
            # segregate stays its feed to the bit)
            value = last
            for a in range(i - 1 - lo):
                value += weights[a] * (columns[k, j, lo + a] - last)
            value = max(value, 0.5 * last)
            guess[k, j] = value
            total += value
        for k in range(n):
            guess[k, j] /= total
    return guess


@njit(cache=True)
def _weighted_rms(e, c, atol, rtol):
    """sqrt(mean((e / (atol + rtol |c|))^2)) over every entry of e and c (same shape)."""
    total = 0.0
    for x, y in zip(e.flat, c.flat):
        q = x / (atol + rtol * abs(y))
        total += q * q
    return np.sqrt(total / e.size)


def _sums_to_one(c: NDArray) -> bool:
    return _sum_error(c.reshape(c.shape[0], -1)) <= SUM_TOLERANCE


@njit(cache=True)
def _sum_error(c):
    """max over cells of |sum_k c_k - 1|, c (n, cells), summed in numpy's order for these
    shapes (one pass, where numpy made three arrays)."""
    n, cells = c.shape
    total = np.zeros(cells)
    for k in range(n):
        for j in range(cells):
            total[j] += c[k, j]
    worst = 0.0
    for j in range(cells):
        error = abs(total[j] - 1.0)
        if error != error:                  # a NaN sum: no bound holds
            return error
        worst = max(worst, error)
    return worst


@dataclass
class LayerFluxes:
    """Geometry of a structured layer as face-integrated fluxes, per column i and row j.

    Attributes
    ----------
    qx : ndarray (nx + 1, nz)
        Volumetric flux through the x faces [m^3/s, or m^2/s per unit gap, or per radian],
        >= 0; qx[0] is the inflow, qx[nx] = 0 (closed end).
    qz : ndarray (nx, nz + 1)
        Flux through the z faces, positive upwards; qz[:, 0] <= 0 is the outflow through the
        base, qz[:, nz] = 0 (free surface).
    area_z : ndarray (nx,)
        Area of the z faces of each column.
    volume : ndarray (nx, nz)
        Cell volumes.
    dz : ndarray (nz - 1,)
        Distance between the centres of the two cells of each interior z face [m] (rows may
        be graded).
    shear : ndarray (nx, nz - 1)
        Shear rate at the interior z faces [1/s].
    widths : ndarray (nx,)
        Cell widths along the flow [m] (graded grids allowed).
    """

    qx: NDArray
    qz: NDArray
    area_z: NDArray
    volume: NDArray
    dz: NDArray
    shear: NDArray
    widths: NDArray

    def divergence(self) -> float:
        """Largest relative discrete divergence of the flow (round-off for a valid layer)."""
        div = (self.qx[1:] - self.qx[:-1]) + (self.qz[:, 1:] - self.qz[:, :-1])
        return float(np.abs(div).max() / np.abs(self.qx).max())

    @property
    def shape(self) -> tuple[int, int]:
        """(nx, nz)."""
        return self.volume.shape

    @property
    def base(self) -> NDArray:
        """Volume flux out through the base of each column (nx,), >= 0."""
        return -np.minimum(self.qz[:, 0], 0.0)

    def base_outflow(self, c: NDArray) -> NDArray:
        """Volume flux of each class into the bed per column (n, nx), for cells c (n, nz, nx):
        the bottom cells' values carried out with the bulk flow through the base."""
        return c[:, 0, :] * self.base


@dataclass(frozen=True)
class FaceClosures:
    """The closures on the interior z faces of a layer at one feed rate, per column and row
    like :attr:`LayerFluxes.shear` (nx, nz - 1); what both engines take besides the fluxes.

    Attributes
    ----------
    diffusivity : ndarray (nx, nz - 1)
        D_f [m^2/s] >= 0.
    factor : ndarray (nx, nz - 1) or None
        The segregation closure's factor b_f (S_f = b_f S); None is 1 on every face.
    """

    diffusivity: NDArray
    factor: NDArray | None = None

    def percolation_shear(self, fluxes: LayerFluxes) -> NDArray:
        """gammadot_f b_f (nx, nz - 1) [1/s]: what multiplies S in each face's pair flux."""
        return fluxes.shear if self.factor is None else fluxes.shear * self.factor


def _face_array(name: str, value: float | NDArray, nz: int, nx: int) -> NDArray:
    """A coefficient of the interior z faces: a number (a 0-d array) or an array
    (nz - 1, nx), finite and >= 0; ``ValueError`` naming it otherwise."""
    a = np.asarray(value, dtype=float)
    if a.ndim and a.shape != (nz - 1, nx):
        raise ValueError(f"{name} must be a number or one value per interior z face, shape "
                         f"{(nz - 1, nx)}, got {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"{name} must be finite and >= 0 on every face")
    return a


def outflow_faces(c: NDArray, previous: NDArray, g: float | NDArray
                  ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Face values of the positive, sum-preserving linear upwind extrapolation from cell
    values ``c`` and the upstream cell values ``previous`` (class axis first; extrapolation
    factor ``g`` broadcasting over the rest), with what their derivatives need.

    F_k = c_k + g (c_k - p_k) where that is at least c_k / 2, else c_k^2 / (4 g (p_k - c_k))
    (equal value and slope at the switch, positive); face_k = F_k / sum_m F_m. Returns
    (face, F, dF/dc, dF/dp); the derivatives of the face values follow by the quotient rule
    (:func:`face_derivative`). One compiled pass (:func:`_outflow_faces`): in numpy the
    repaired faces' branches cost a dozen whole-layer arrays.
    """
    c = np.asarray(c, dtype=float)
    n = c.shape[0]
    cells = c.reshape(n, -1)
    factor = np.asarray(g, dtype=float)
    if factor.size not in (1, cells.shape[1]):
        factor = np.broadcast_to(factor, c.shape[1:])
    out = np.empty((4,) + c.shape)
    _outflow_faces(cells, np.asarray(previous, dtype=float).reshape(n, -1),
                   factor.reshape(-1), out.reshape(4, n, -1))
    return out[0], out[1], out[2], out[3]


@njit(cache=True, error_model="numpy")
def _outflow_faces(c, previous, g, out):
    """:func:`outflow_faces` on arrays (n, F) and g (F,) or one value (1,) for every face,
    into ``out`` (4, n, F): face, F, dF/dc, dF/dp. Where the deficit g (p - c) exceeds
    c / 2 the repair is written in x = c / deficit, in [0, 2), so nothing under- or
    overflows; the classes are summed in order, as numpy sums an array's leading axis."""
    n, faces = c.shape
    total = np.zeros(faces)
    one = g.size == 1
    for k in range(n):
        for f in range(faces):
            gf = g[0] if one else g[f]
            deficit = gf * (previous[k, f] - c[k, f])
            if deficit > 0.5 * c[k, f]:
                x = c[k, f] / deficit
                out[1, k, f] = 0.25 * c[k, f] * x
                out[2, k, f] = 0.25 * x * (2.0 + gf * x)
                out[3, k, f] = -0.25 * gf * x * x
            else:
                out[1, k, f] = c[k, f] - deficit
                out[2, k, f] = 1.0 + gf
                out[3, k, f] = -gf
            total[f] += out[1, k, f]
    for k in range(n):
        for f in range(faces):
            out[0, k, f] = out[1, k, f] / total[f]


def face_derivative(f: NDArray, df: NDArray, d: NDArray) -> NDArray:
    """d(face) for a change d of the cells the face values depend on: with face_k =
    F_k / N, N = sum_m F_m, it is df_k d_k / N - F_k sum_m df_m d_m / N^2."""
    total = f.sum(axis=0)
    return df * d / total - f * (df * d).sum(axis=0) / total**2


def face_jacobian(f: NDArray, df: NDArray) -> NDArray:
    """The matrix of :func:`face_derivative`, d face_k / d c_m = delta_km df_k / N - F_k
    df_m / N^2, shape (n, n) + the faces' shape, for F and dF (n, ...) of
    :func:`outflow_faces`."""
    total = f.sum(axis=0)
    eye = np.eye(f.shape[0]).reshape((f.shape[0],) * 2 + (1,) * (f.ndim - 1))
    return eye * (df / total)[:, None] - (f / total**2)[:, None] * df[None]


@dataclass
class _Products:
    """What a residual of some columns computes at cells c and the Newton step from the
    same c reuses: the outflow faces' (face, F, dF/dc, dF/dp) (:func:`outflow_faces`) and
    the flux's linearisation (jvp, A_L, A_U), or None where only the residual is wanted."""

    c: NDArray
    faces: tuple
    flux: tuple | None


def _reuse(last: list, c: NDArray) -> _Products | None:
    """The products of the last residual, ``last`` = [(cells, products)], if it was evaluated
    at these very cells (Newton takes each step from the state whose residual it has just
    evaluated)."""
    return last[0][1] if last and last[0][0] is c else None


class _KrylovColumns:
    """The Newton system of columns ``cols`` with the O(n) flux (the Krylov path): its
    Jacobian-vector products and its preconditioner, at cells c (n, nz, m).

    ``products`` are the columns' (:meth:`LayerScheme._products`). ``coupled``: the columns
    are the whole layer, and a change of a column moves the face values of the two
    downstream (an implicit stage of a transient); otherwise each column stands alone (a
    column of the steady march, its upstream columns solved).

    The preconditioner solves the system without the percolation coupling between classes,
    and the rest of it exactly:

    * summed over the classes, the Jacobian is the mixture's own operator: the pair fluxes
      cancel and the face values along the layer sum to 1 for any c, so the sum s of the
      solution's classes solves a tridiagonal system across each column, independent of the
      other columns;
    * the outflow face's normalisation couples a cell's classes only through the sum of the
      changes of their extrapolated values, (1 + g) s wherever no class is repaired (where
      one is, the preconditioner's only other approximation): known once s is. That leaves
      each class its own tridiagonal operator across the layer (the other classes frozen),
      and the columns a block forward substitution along the layer.

    Left to GMRES the normalisation costs about nz iterations (29 per column solve against
    8); the Woodbury correction this replaces took it in exactly too, at the price of a
    tridiagonal solve with nz right-hand sides and an nz x nz factorisation per column.
    """

    def __init__(self, scheme: LayerScheme, products: _Products, cols: slice, sigma: float,
                 coupled: bool) -> None:
        self.c, self.shape, self.coupled = products.c, products.c.shape, coupled
        _, f, dfc, dfp = products.faces
        # d(face) = a_c d - rank1 sum(dfc d) + a_p d_up - rank1 sum(dfp d_up)
        self.a_c, self.a_p, self.rank1 = _face_coefficients(f, dfc, dfp)
        self.dfc, self.dfp = dfc, dfp
        self.flux_jvp, a_lower, a_upper = products.flux
        self.area = scheme.area[cols]
        self.lin_lower, self.lin_upper = scheme.lin_lower[:, cols], scheme.lin_upper[:, cols]
        self.qin, self.qout = scheme.qin[:, cols], scheme.qout[:, cols]
        self.base = scheme.base[cols]
        self.shift = sigma * scheme.volume[:, cols]
        lower, upper = np.empty((2,) + a_lower.shape)
        main = np.empty(self.shape)
        _class_operators(a_lower, a_upper, self.a_c, self.area, self.lin_lower,
                         self.lin_upper, self.shift, self.qout, self.base, lower, main, upper)
        # the whole layer's solve is a chain along it (:meth:`_forward`), a column's at once
        self.classes = (TridiagonalChain if coupled else Tridiagonals)(lower, main, upper)
        mixture = self.shift.copy()
        mixture[0] += self.base
        mixture[:-1] += self.lin_lower
        mixture[1:] -= self.lin_upper
        self.mixture = Tridiagonals(-self.lin_lower, mixture, self.lin_upper)
        self.g = scheme.g[cols]
        # a column's normalisation, taken to the right-hand side with the sum s
        self.own = None if coupled else self.qout * self.rank1 * (1.0 + self.g)
        self._coupling: list[NDArray] | None = None

    def solve(self, b: NDArray, rtol: float) -> tuple[NDArray, int]:
        """x (shaped like c) with |J x - b| <= rtol |b| by GMRES, and GMRES's iterations.

        The sum of x's classes is then made exact, the solution of the mixture's own
        operator for the sum of b: GMRES leaves an error of its tolerance in every
        direction, and in this one (which the scaled residual hardly sees) an inexact
        Newton step would otherwise move the sum of the classes off 1 by that much, from
        stage to stage. The correction goes to the classes in proportion to c.
        """
        x, its = gmres(self.matvec, self.precondition, b.ravel(), rtol)
        x = x.reshape(self.shape)
        c = self.c
        x += c * ((self.mixture.solve(b.sum(axis=0)) - x.sum(axis=0)) / c.sum(axis=0))
        return x, its

    def matvec(self, x: NDArray) -> NDArray:
        """J x for x flat in the order of c."""
        d = x.reshape(self.shape)
        out = np.empty(self.shape)
        _layer_product(d, self.flux_jvp(d[:, :-1], d[:, 1:]), self.a_c, self.rank1, self.dfc,
                       self.a_p, self.dfp, self.qout, self.qin, self.base, self.area,
                       self.lin_lower, self.lin_upper, self.shift, self.coupled, out)
        return out.ravel()

    def precondition(self, x: NDArray) -> NDArray:
        """The preconditioner's solve (class docstring) for x flat in the order of c."""
        b = x.reshape(self.shape)
        s = self.mixture.solve(b.sum(axis=0))
        if not self.coupled:
            return self.classes.solve(b + self.own * s).ravel()
        # every face's normalisation term, -rank1 sum(dF), with sum(dF) = (1 + g) s - g s_up
        # where no class is repaired; moved to the right-hand side of each column it enters
        rhs = np.empty((self.shape[-1],) + self.shape[:-1])
        _normalised_rhs(b, s, self.rank1, self.g, self.qout, self.qin, rhs)
        return np.moveaxis(self._forward(rhs), 0, -1).ravel()

    def _forward(self, rhs: NDArray) -> NDArray:
        """Block forward substitution along the layer, column-major arrays (m, n, nz):
        column i's inflow face moves with columns i - 1 and i - 2, its outflow face with
        column i - 1 (the normalisation's share already on the right-hand side)."""
        if self._coupling is None:
            # (qin a_c of the inflow face - qout a_p of the outflow face) for d_(i-1), and
            # qin a_p of the inflow face for d_(i-2)
            first = self.qout * self.a_p
            first[..., 1:] -= self.qin[:, 1:] * self.a_c[..., :-1]
            second = np.zeros(self.shape)
            second[..., 1:] = self.qin[:, 1:] * self.a_p[..., :-1]
            self._coupling = [np.ascontiguousarray(np.moveaxis(-first, -1, 0)),
                              np.ascontiguousarray(np.moveaxis(second, -1, 0))]
        return self.classes.solve_chain(*self._coupling, rhs)


@njit(cache=True)
def _face_coefficients(f, dfc, dfp):
    """The outflow faces' derivative coefficients (:func:`face_derivative`), each (n, nz,
    m): dfc / N, dfp / N and F / N^2 with N = sum_k F_k, summed and divided as numpy's
    ``f.sum(axis=0)`` and quotients do (the same numbers to the bit, in one pass where
    numpy made five arrays)."""
    n, nz, m = f.shape
    a_c, a_p, rank1 = np.empty(f.shape), np.empty(f.shape), np.empty(f.shape)
    total = np.zeros((nz, m))
    for k in range(n):
        for j in range(nz):
            for i in range(m):
                total[j, i] += f[k, j, i]
    for k in range(n):
        for j in range(nz):
            for i in range(m):
                a_c[k, j, i] = dfc[k, j, i] / total[j, i]
                a_p[k, j, i] = dfp[k, j, i] / total[j, i]
                rank1[k, j, i] = f[k, j, i] / (total[j, i] * total[j, i])
    return a_c, a_p, rank1


@njit(cache=True)
def _class_operators(a_lower, a_upper, a_c, area, lin_lower, lin_upper, shift, qout, base,
                     lower, main, upper):
    """The Krylov preconditioner's tridiagonal operator of each class across the layer
    (:class:`_KrylovColumns`: the other classes frozen), into ``lower``, ``upper`` (n,
    nz - 1, m) and ``main`` (n, nz, m): the flux across each face, area A + lin, out of the
    cell below and into the one above, with the shift, the outflow face's own derivative
    qout a_c and the base's outflow on the diagonal; added in the order of the numpy
    expressions this replaced."""
    n, nz, m = main.shape
    for k in range(n):
        for j in range(nz):
            for i in range(m):
                value = shift[j, i] + qout[j, i] * a_c[k, j, i]
                if j == 0:
                    value += base[i]
                if j < nz - 1:
                    below = area[i] * a_lower[k, j, i] + lin_lower[j, i]
                    value += below
                    lower[k, j, i] = -below
                if j > 0:
                    above = area[i] * a_upper[k, j - 1, i] + lin_upper[j - 1, i]
                    value -= above
                    upper[k, j - 1, i] = above
                main[k, j, i] = value


@njit(cache=True)
def _cell_balance(c, face, inflow, a_lower, a_upper, qout, qin, base, area, lin_lower,
                  lin_upper, sigma, volume, rhs, has_rhs, out):
    """:meth:`LayerScheme._residual` given the percolation flux's coefficients (A_L, A_U)
    (n, nz - 1, m), into ``out`` (n, nz, m): the outflow less the inflow, the base's
    outflow, the flux across the layer G = area J + lin_lower c_L + lin_upper c_U (J =
    c_L A_L + c_U A_U) out of the cell below each face and into the one above (each face's
    G made once, kept for the cell above), sigma V c, less ``rhs`` where ``has_rhs``; added
    in numpy's order, so the numbers are the same to the bit."""
    n, nz, m = c.shape
    below = np.empty(m)                 # G of the face under the row, per column
    for k in range(n):
        for j in range(nz):
            for i in range(m):
                value = qout[j, i] * face[k, j, i] - qin[j, i] * inflow[k, j, i]
                above = 0.0
                if j == 0:
                    value += base[i] * c[k, 0, i]
                if j < nz - 1:
                    pair = c[k, j, i] * a_lower[k, j, i] + c[k, j + 1, i] * a_upper[k, j, i]
                    above = (area[i] * pair + lin_lower[j, i] * c[k, j, i]
                             + lin_upper[j, i] * c[k, j + 1, i])
                    value += above
                if j > 0:
                    value -= below[i]
                if j < nz - 1:
                    below[i] = above
                out[k, j, i] = value
            if sigma != 0.0:
                for i in range(m):
                    out[k, j, i] += sigma * volume[j, i] * c[k, j, i]
            if has_rhs:
                for i in range(m):
                    out[k, j, i] -= rhs[k, j, i]


@njit(cache=True)
def _normalised_rhs(b, s, rank1, g, qout, qin, out):
    """The forward substitution's right-hand side, column-major (m, n, nz), from b (n, nz,
    m): b + qout N - qin N_up with the normalisation N = rank1 ((1 + g) s - g s_up) of
    each outflow face (N_up that of the column upstream; the first column has none)."""
    n, nz, m = b.shape
    for k in range(n):
        for j in range(nz):
            before = 0.0
            for i in range(m):
                up = s[j, i - 1] if i > 0 else s[j, i]
                face = rank1[k, j, i] * ((1.0 + g[i]) * s[j, i] - g[i] * up)
                value = b[k, j, i] + qout[j, i] * face
                if i > 0:
                    value -= qin[j, i] * before
                out[i, k, j] = value
                before = face


@njit(cache=True)
def _layer_product(d, flux_jvp, a_c, rank1, dfc, a_p, dfp, qout, qin, base, area, lin_lower,
                   lin_upper, shift, coupled, out):
    """:meth:`_KrylovColumns.matvec` given the percolation flux's product ``flux_jvp``
    (n, nz - 1, m), into ``out`` (n, nz, m): the change of each outflow face value,

        d(face) = a_c d - rank1 sum_k(dfc d) [+ a_p d_up - rank1 sum_k(dfp d_up)],

    carried out of its column and [into the next], the base's outflow, the flux across
    the layer (percolation plus the linear part) and the shift sigma V d: one pass each,
    where numpy took two dozen whole-layer arrays."""
    n, nz, m = d.shape
    own, upstream = np.zeros((nz, m)), np.zeros((nz, m))
    for k in range(n):
        for j in range(nz):
            for i in range(m):
                own[j, i] += dfc[k, j, i] * d[k, j, i]
                if coupled and i > 0:
                    upstream[j, i] += dfp[k, j, i] * d[k, j, i - 1]
    for k in range(n):
        for j in range(nz):
            before = 0.0                                  # d(face) of column i - 1
            for i in range(m):
                face = a_c[k, j, i] * d[k, j, i] - rank1[k, j, i] * own[j, i]
                if coupled and i > 0:
                    face += a_p[k, j, i] * d[k, j, i - 1] - rank1[k, j, i] * upstream[j, i]
                value = qout[j, i] * face + shift[j, i] * d[k, j, i]
                if coupled and i > 0:
                    value -= qin[j, i] * before
                if j == 0:
                    value += base[i] * d[k, 0, i]
                out[k, j, i] = value
                before = face
        for j in range(nz - 1):
            for i in range(m):
                g = (area[i] * flux_jvp[k, j, i] + lin_lower[j, i] * d[k, j, i]
                     + lin_upper[j, i] * d[k, j + 1, i])
                out[k, j, i] += g
                out[k, j + 1, i] -= g


@dataclass
class MarchReport:
    """Newton iterations (all columns, and the most in one column or solve), the largest
    final scaled residual, the columns where a class's outflow face was repaired to stay
    positive, GMRES iterations (Krylov), and the marches of a steady state with streamwise
    diffusion (1 without)."""

    iterations: int = 0
    max_iterations: int = 0
    residual: float = 0.0
    repaired_columns: int = 0
    gmres_iterations: int = 0
    sweeps: int = 1

    def add(self, iterations: int, residual: float) -> None:
        self.iterations += iterations
        self.max_iterations = max(self.max_iterations, iterations)
        self.residual = max(self.residual, residual)


class LayerScheme:
    """The discrete equations of a fed layer (module docstring) and their solvers.

    Concentrations are arrays (n, nz, nx), the last axis along the flow.

    Parameters
    ----------
    fluxes : LayerFluxes
    s : ndarray (n, n) or ConcentrationLaw
        S matrix [m] (the size-only law of the segregation closure: S_f = b_f s), or S(c)
        linear in the concentrations (a species mixture's
        :class:`~fipy_seg.physics.species.SizeDensityLaw`; factor None).
    diffusivity : float or ndarray (nz - 1, nx)
        D [m^2/s] >= 0, one value or one per interior z face (where it is 0, the face's
        weight is upwind: :func:`~fipy_seg.schemes.pairflux.shared_weight`).
    method : {"direct", "krylov"}
        Column solver; "krylov" needs ``law`` (the log-ratio law's diameters and B).
    law : (ndarray, float), optional
        (diameters, B) of s = B min(a_i, a_j) ln(a_i/a_j), for the O(n) flux.
    rtol : float
        Scaled residual every cell must reach.
    fitted : bool
        Fitted shared weights across the layer (second order) or upwinding (w = 1, first
        order).
    second_order : bool
        Linear upwind extrapolation along the layer or upwinding (g = 0, first order).
    factor : ndarray (nz - 1, nx), optional
        The segregation closure's factor b_f >= 0 on each interior z face (S_f = b_f s);
        None is 1 everywhere. It multiplies the face's shear rate in the pair flux and in the
        shared weight's Peclet number alike, so the bound holds face by face.
    streamwise : ndarray (nz, nx - 1), optional
        Conductances K = D A / d of the x faces between neighbouring columns (D, the face
        area A in the area measure, d the distance of the two cell centres) [volume flux per
        unit concentration]: streamwise diffusion K (c_i - c_i+1) out of column i. None: no
        streamwise diffusion (the paper's layer model). Direct column solver only.
    """

    def __init__(self, fluxes: LayerFluxes, s: NDArray, diffusivity: float | NDArray,
                 method: str = "direct", law: tuple[NDArray, float] | None = None,
                 rtol: float = 1e-11, max_iter: int = 40, fitted: bool = True,
                 second_order: bool = True, factor: NDArray | None = None,
                 streamwise: NDArray | None = None) -> None:
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if method == "krylov" and law is None:
            raise ValueError("method='krylov' needs the log-ratio law (diameters, B)")
        if streamwise is not None and method != "direct":
            raise ValueError("streamwise diffusion takes the direct column solver")
        self.method, self.rtol, self.max_iter = method, rtol, max_iter
        self.nx, self.nz = nx, nz = fluxes.shape
        self.kx = None if streamwise is None else np.asarray(streamwise, float)
        if self.kx is not None and self.kx.shape != (nz, nx - 1):
            raise ValueError(f"streamwise must have shape ({nz}, {nx - 1}), got "
                             f"{self.kx.shape}")
        # each cell's own streamwise conductance: its faces to both neighbours
        self.kx_cell = np.zeros((nz, nx))
        if self.kx is not None:
            self.kx_cell[:, :-1] += self.kx
            self.kx_cell[:, 1:] += self.kx
        self.s = np.asarray(s, float) if isinstance(s, np.ndarray) else s
        self.D = _face_array("diffusivity", diffusivity, nz, nx)
        self.n = len(s_bound(self.s))
        f = fluxes
        self.fluxes = f
        self.qin, self.qout = f.qx[:-1].T, f.qx[1:].T                       # (nz, nx)
        self.base = f.base                                                  # (nx,)
        self.volume = f.volume.T                                            # (nz, nx)
        widths = np.asarray(f.widths, float)
        g = np.zeros(nx)
        if second_order:
            g[1:] = widths[1:] / (widths[1:] + widths[:-1])
        self.g = g
        area = np.asarray(f.area_z, float)                                  # (nx,)
        v = f.qz[:, 1:-1].T / area                                          # (nz-1, nx)
        dz = np.asarray(f.dz, float).reshape(-1, 1)                        # (nz-1, 1)
        s_max = float(s_bound(self.s).max())
        # what multiplies S on each face: gammadot_f b_f
        shear = f.shear.T if factor is None else f.shear.T * _face_array("factor", factor,
                                                                         nz, nx)
        w = (shared_weight(s_max, shear, dz, self.D, v) if fitted
             else np.ones((nz - 1, nx)))
        alpha = np.where(v >= 0, w, 1.0 - w)
        self.area = area
        self.lin_lower = area * (v * alpha + self.D / dz)                   # dG/dc_L (linear)
        self.lin_upper = area * (v * (1 - alpha) - self.D / dz)             # dG/dc_U
        if method == "krylov":
            self.flux = SharedWeightLogFlux(*law, shear, dz, self.D, weight=w)
        else:
            self.flux = pair_flux(self.s, shear, dz, self.D, weight=w)
        diff = area * (np.abs(v) + 2 * self.D / dz + s_max * shear)         # (nz-1, nx)
        scale = self.qin + self.qout * (1 + g)
        scale[0] += self.base
        scale[:-1] += diff
        scale[1:] += diff
        self.scale = scale
        self._band = _Band(self.n, nz) if method == "direct" else None

    # -- residual ----------------------------------------------------------------------
    def _products(self, c: NDArray, previous: NDArray, cols: slice,
                  flux: PairFlux | ConcentrationPairFlux | SharedWeightLogFlux) -> _Products:
        """The outflow faces of columns ``cols`` (cells c (n, nz, m), upstream cells
        ``previous``) and the linearised flux across them (``flux``: the percolation flux
        of those columns)."""
        return _Products(c, outflow_faces(c, previous, self.g[cols]),
                         flux.linearize(c[:, :-1], c[:, 1:]))

    def _residual(self, products: _Products, inflow: NDArray, cols: slice,
                  flux: PairFlux | ConcentrationPairFlux | SharedWeightLogFlux, sigma: float = 0.0,
                  rhs: NDArray | None = None) -> NDArray:
        """R + sigma V c - rhs of the columns ``cols`` from their ``products`` (cells c (n,
        nz, m)) and inflow face values ``inflow`` (n, nz, m); ``flux`` is the percolation
        flux of those columns' faces."""
        c, face = products.c, products.faces[0]
        if products.flux is None:
            a_lower, a_upper = flux.coefficients(c[:, :-1], c[:, 1:])
        else:
            a_lower, a_upper = products.flux[1:]
        r = np.empty(c.shape)
        _cell_balance(c, face, inflow, a_lower, a_upper, self.qout[:, cols], self.qin[:, cols],
                      self.base[cols], self.area[cols], self.lin_lower[:, cols],
                      self.lin_upper[:, cols], sigma, self.volume[:, cols],
                      c if rhs is None else rhs, rhs is not None, r)
        return r

    def _layer_residual(self, products: _Products, feed: NDArray, sigma: float,
                        rhs: NDArray | None) -> NDArray:
        """R + sigma V c - rhs of the whole layer from its ``products``."""
        face = products.faces[0]
        inflow = np.concatenate([np.broadcast_to(np.asarray(feed, float)[:, None, None],
                                                 (self.n, self.nz, 1)), face[..., :-1]],
                                axis=-1)
        r = self._residual(products, inflow, slice(None), self.flux, sigma, rhs)
        if self.kx is not None:
            c = products.c
            out = self.kx * (c[..., :-1] - c[..., 1:])           # column i to column i + 1
            r[..., :-1] += out
            r[..., 1:] -= out
        return r

    @staticmethod
    def upstream(c: NDArray) -> NDArray:
        """The upstream cells of every column (the first column's own: its face is first
        order, g = 0, so they do not enter)."""
        return np.concatenate([c[..., :1], c[..., :-1]], axis=-1)

    def outflow_face_values(self, c: NDArray) -> NDArray:
        """Face values (n, nz, nx) through every column's downstream face."""
        return outflow_faces(c, self.upstream(c), self.g)[0]

    def residual(self, c: NDArray, feed: NDArray, sigma: float = 0.0,
                 rhs: NDArray | None = None) -> NDArray:
        """R(c) + sigma V c - rhs for the whole layer (n, nz, nx) [volume flux]; the steady
        residual R(c) with the defaults (dc/dt = -R / V)."""
        products = _Products(c, (self.outflow_face_values(c),), None)
        return self._layer_residual(products, feed, sigma, rhs)

    def base_outflow(self, c: NDArray) -> NDArray:
        """Volume flux of each class into the bed per column (n, nx)."""
        return self.fluxes.base_outflow(c)

    # -- linear algebra of the columns (direct) ----------------------------------------
    def _blocks(self, products: _Products, cols: slice, sigma: float,
                flux: PairFlux | ConcentrationPairFlux) -> NDArray:
        """Each column's own Jacobian in band storage (m, rows, n nz) (:func:`_column_bands`);
        ``flux``: the percolation flux of those columns (the one their residual used)."""
        c = products.c
        _, f, dfc, _ = products.faces
        d_lower, d_upper = flux.jacobian(c[:, :-1], c[:, 1:],
                                         products.flux[1:])                # (n, n, nz-1, m)
        band = np.zeros((c.shape[-1], self._band.height, self._band.size))
        _column_bands(d_lower, d_upper, self.area[cols], self.lin_lower[:, cols],
                      self.lin_upper[:, cols], self.qout[:, cols], f, dfc, sigma,
                      self.volume[:, cols], self.kx_cell[:, cols], self.base[cols],
                      self._band.kl + self._band.ku, band)
        return band

    def _column_factors(self, products: _Products, cols: slice, sigma: float,
                        flux: PairFlux | ConcentrationPairFlux) -> tuple[NDArray, NDArray]:
        """The band LU factors of each column of ``cols``'s own Jacobian (:meth:`_Band.factor`):
        (m, rows, n nz) and their pivots (m, n nz)."""
        return self._band.factor(self._blocks(products, cols, sigma, flux), cols.start or 0)

    # -- the steady march --------------------------------------------------------------
    def solve_column(self, i: int, guess: NDArray, inflow: NDArray, previous: NDArray,
                     report: MarchReport | None = None, ahead: NDArray | None = None
                     ) -> NDArray:
        """Column i's steady concentrations (n, nz), given its inflow face values and the
        upstream column ``previous`` (for the first column, anything: its face is first
        order), by Newton from ``guess``; with streamwise diffusion, ``ahead`` is the
        downstream column as last known (None: no flux through that face yet)."""
        report = report if report is not None else MarchReport()
        cols = slice(i, i + 1)
        up, inflow = previous[..., None], inflow[..., None]
        # one array of the residual's shape, so that measuring it makes no copy each time
        scale = np.ascontiguousarray(np.broadcast_to(self.scale[:, i], previous.shape))
        flux = self.flux.take((slice(None), cols))
        last: list = []                   # the last residual's cells and products

        def residual(c: NDArray) -> NDArray:
            last[:] = [(c, self._products(c[..., None], up, cols, flux))]
            r = self._residual(last[0][1], inflow, cols, flux)[..., 0]
            if self.kx is not None:
                if i >= 1:
                    r = r + self.kx[:, i - 1] * (c - previous)
                if ahead is not None and i < self.nx - 1:
                    r = r + self.kx[:, i] * (c - ahead)
            return r

        def step(c: NDArray, r: NDArray, error: float) -> NDArray:
            products = _reuse(last, c) or self._products(c[..., None], up, cols, flux)
            if self.method == "direct":
                lub, piv = self._column_factors(products, cols, 0.0, flux)
                return self._band.solve(lub[0], piv[0], -r)
            eta = gmres_tolerance(error, self.rtol)
            system = _KrylovColumns(self, products, cols, 0.0, coupled=False)
            x, its = system.solve(-r[..., None], eta)
            report.gmres_iterations += its
            return x[..., 0]

        c, it, err = newton(residual, step, guess, scale, self.rtol, self.max_iter,
                            f"column {i}", also=_sums_to_one)
        report.add(it, err)
        return c

    def march(self, feed: NDArray) -> tuple[NDArray, MarchReport]:
        """The steady state (n, nz, nx): every column in turn, from the inlet. With
        streamwise diffusion the march is repeated, each column taking its downstream
        neighbour from the march before (block Gauss-Seidel along the flow), until no
        concentration changes by more than :data:`STREAMWISE_TOL`."""
        phi, report = self._sweep(feed, None)
        if self.kx is None:
            return phi, report
        change = np.inf
        for sweep in range(2, STREAMWISE_SWEEPS + 1):
            new, _ = self._sweep(feed, phi, report)
            change = float(np.abs(new - phi).max())
            phi = new
            if change <= STREAMWISE_TOL:
                report.sweeps = sweep
                return phi, report
        raise ConvergenceError(f"the steady march with streamwise diffusion changed by "
                               f"{change:.3g} after {STREAMWISE_SWEEPS} sweeps")

    def _sweep(self, feed: NDArray, before: NDArray | None,
               report: MarchReport | None = None) -> tuple[NDArray, MarchReport]:
        """One march from the inlet; ``before``: the layer of the march before (the
        downstream neighbours of streamwise diffusion)."""
        n, nz, nx = self.n, self.nz, self.nx
        phi = np.empty((n, nz, nx))
        inflow = np.repeat(np.asarray(feed, float)[:, None], nz, axis=1)
        report = report if report is not None else MarchReport()
        previous = inflow
        x = np.cumsum(self.fluxes.widths) - 0.5 * self.fluxes.widths
        points = GUESS_COLUMNS
        for i in range(nx):
            guess = previous
            if before is not None:
                guess = before[:, :, i]
            elif i >= 1:
                guess = extrapolated_column(phi, x, i, points)
            ahead = None if before is None or i == nx - 1 else before[:, :, i + 1]
            c = self.solve_column(i, guess, inflow, previous, report, ahead)
            phi[:, :, i] = c
            if i >= 3 and before is None:
                # the next column takes whichever of the line and the polynomial would have
                # guessed this one better: a front that moves across the layer along the
                # flow (a small D) is overshot by the polynomial and followed by the line
                # (from the fourth column: before it the two guesses are one line)
                other = 2 if points != 2 else GUESS_COLUMNS
                if (np.abs(extrapolated_column(phi, x, i, other) - c).max()
                        < np.abs(guess - c).max()):
                    points = other
            inflow = outflow_faces(c, previous, self.g[i])[0]
            previous = c
        report.repaired_columns += int(np.any(self.g * (self.upstream(phi) - phi) > 0.5 * phi,
                                              axis=(0, 1)).sum())
        return phi, report

    # -- implicit stages of a transient ------------------------------------------------
    def stage(self, feed: NDArray, sigma: float, rhs: NDArray, guess: NDArray,
              report: MarchReport | None = None, rate: float = 0.0) -> NDArray:
        """The solution (n, nz, nx) of R(c) + sigma V c = rhs: Newton on the whole layer, to
        the scaled residual ``rtol`` and, with ``rate`` > 0, to |residual| <= rate V in every
        cell (:func:`~fipy_seg.linalg.newton.rate_scale`).

        Direct: each Newton step solved exactly, by block forward substitution over the
        columns with each column's band LU. Krylov: by GMRES on the whole layer,
        preconditioned by the same forward substitution without the coupling between
        classes (:class:`_KrylovColumns`), to the relative residual
        :func:`gmres_tolerance` asks (inexact Newton: half the GMRES iterations of a fixed
        1e-8, for the same Newton steps)."""
        return self.settled_stage(feed, sigma, rhs, guess, None, report, rate)[0]

    def settled_stage(self, feed: NDArray, sigma: float, rhs: NDArray, guess: NDArray,
                      tolerances: tuple[float, float] | None,
                      report: MarchReport | None = None, rate: float = 0.0
                      ) -> tuple[NDArray, NDArray]:
        """(c, R(c)): :meth:`stage` with the stage equation's R, rhs - sigma V c (always with
        ``tolerances`` None), or once a Newton step leaves the residual r within
        ``tolerances`` (atol, rtol) in the measure below, c then, with its own R.

        The measure is that of the step's error, sqrt(mean((e / (atol + rtol |c|))^2)) <= 1,
        of e = r / (sigma V) (the engine asks a fraction ``settle`` of the run's time
        tolerances, :class:`~fipy_seg.stepping.engines.NumpyEngine`). Where the stage's
        mass term outweighs its transport (short steps) e is the distance from the stage's
        solution; on long steps it is larger than that distance and bounds what the stopped
        stage moves in the step's error estimate (dt times the change of R, which the last
        stage carries; a bound on the distance alone let runs to t = 1e300 stall at steps
        of 1e6 s). The first implicit stage of a TR-BDF2 step may stop there: the last stage
        takes the first's R at its state, so each class keeps its balance as with exact
        stages. Measured on a 20-bin heap whose feed switches (60 s): after the first
        Newton step 79 % of its first stages lay within 0.01 of their solution (RMS in these
        units; their largest cell error, median 0.16 of its tolerance); 57 % of them
        stopped there (104 of 184), the step sizes unchanged.
        """
        report = report if report is not None else MarchReport()
        scale = self.scale + sigma * self.volume
        scale = rate_scale(scale, self.volume, rate, self.rtol)
        last: list = []                   # the last residual's cells and products

        def residual(c: NDArray) -> NDArray:
            last[:] = [(c, self._products(c, self.upstream(c), slice(None), self.flux))]
            return self._layer_residual(last[0][1], feed, sigma, rhs)

        def step(c: NDArray, r: NDArray, error: float) -> NDArray:
            products = (_reuse(last, c)
                        or self._products(c, self.upstream(c), slice(None), self.flux))
            if self.method == "direct":
                return self._forward_substitution(products, r, sigma)
            system = _KrylovColumns(self, products, slice(None), sigma, coupled=True)
            x, its = system.solve(-r, gmres_tolerance(error, self.rtol))
            report.gmres_iterations += its
            return x

        def settled(c: NDArray, r: NDArray) -> bool:
            atol, rtol = tolerances
            return _weighted_rms(r / (sigma * self.volume), c, atol, rtol) <= 1.0

        c, it, err = newton(residual, step, guess, scale, self.rtol, self.max_iter,
                            "implicit stage", also=_sums_to_one,
                            settled=None if tolerances is None else settled)
        report.add(it, err)
        if err <= self.rtol:
            return c, rhs - sigma * self.volume * c
        # stopped short of the residual tolerance: R at c itself, not the stage equation's
        # (from the products of c's residual: rhs - sigma V c + r would carry the round-off
        # of sigma V c, which on short steps is many times R's own)
        products = _reuse(last, c) or self._products(c, self.upstream(c), slice(None),
                                                     self.flux)
        return c, self._layer_residual(products, feed, 0.0, None)

    def _forward_substitution(self, products: _Products, r: NDArray, sigma: float
                              ) -> NDArray:
        """Solve J d = -r (direct), J block lower triangular over the columns: each column's
        band LU (:meth:`_column_factors`), then one compiled pass along the layer
        (:func:`_band_chain`)."""
        lub, piv = self._column_factors(products, slice(None), sigma, self.flux)
        _, f, dfc, dfp = products.faces
        # d(face) = a d - b sum(df d) (:func:`face_derivative`), per column
        a_c, a_p, b = _face_coefficients(f, dfc, dfp)
        d = np.empty_like(r)
        kx = np.zeros((self.nz, 1)) if self.kx is None else self.kx
        _band_chain(lub, piv, self._band.kl, self._band.ku, r, a_c, a_p, b, dfc, dfp,
                    self.qin, self.qout, kx, self.kx is not None, d)
        return d


@njit(cache=True)
def _band_chain(lub, piv, kl, ku, r, a_c, a_p, b, dfc, dfp, qin, qout, kx, has_kx, d):
    """:meth:`LayerScheme._forward_substitution` into ``d`` (n, nz, m): column by column,
    the right-hand side -r with the moves of the column's inflow face (with columns i - 1
    and i - 2) and outflow face (with column i - 1 as its upstream cells) and, with
    streamwise diffusion, the upstream neighbour's flux (the downstream one's is left out
    of the step: the residual holds it, and Newton converges linearly, as fast as the flow
    outweighs the streamwise diffusion); then the column's band solve
    (:func:`_band_solve`). Sums in the order of the numpy loop this replaced."""
    n, nz, m = r.shape
    x = np.empty(n * nz)
    for i in range(m):
        for j in range(nz):
            for k in range(n):
                x[j * n + k] = -r[k, j, i]
        if i >= 1:
            up = i - 1
            for j in range(nz):
                s_c = s_p = s_o = 0.0
                for k in range(n):
                    s_c += dfc[k, j, up] * d[k, j, up]
                    s_o += dfp[k, j, i] * d[k, j, up]
                    if i >= 2:
                        s_p += dfp[k, j, up] * d[k, j, up - 1]
                for k in range(n):
                    d_in = a_c[k, j, up] * d[k, j, up] - b[k, j, up] * s_c
                    if i >= 2:
                        d_in += a_p[k, j, up] * d[k, j, up - 1] - b[k, j, up] * s_p
                    d_out = a_p[k, j, i] * d[k, j, up] - b[k, j, i] * s_o
                    value = x[j * n + k] + qin[j, i] * d_in - qout[j, i] * d_out
                    if has_kx:
                        value += kx[j, up] * d[k, j, up]
                    x[j * n + k] = value
        _band_solve(lub[i], piv[i], kl, ku, x)
        for j in range(nz):
            for k in range(n):
                d[k, j, i] = x[j * n + k]


@njit(cache=True)
def _band_factor(bands, kl, ku, piv):
    """LAPACK's ``dgbtf2`` on each band matrix of ``bands`` (m, 2 kl + ku + 1, size), in
    place, pivots 0-based into ``piv`` (m, size): partial pivoting over the kl entries below
    the diagonal, the multipliers scaled by the pivot's reciprocal, the rank-1 update of the
    trailing band, in LAPACK's order. Returns (band, unknown) of the first zero pivot, (-1,
    -1) if none. Compiled, so that a layer's columns are factored in one call (a ``dgbtrf``
    from Python cost about as much as the factorisation of a 3-class column)."""
    m, _, size = bands.shape
    kv = kl + ku
    for b in range(m):
        ab = bands[b]
        # the fill-in rows above the band start at zero
        for j in range(ku + 1, min(kv, size)):
            for i in range(kv - j, kl):
                ab[i, j] = 0.0
        last = 0                              # the last column the eliminations reach
        for j in range(size):
            if j + kv < size:
                for i in range(kl):
                    ab[i, j + kv] = 0.0
            below = min(kl, size - 1 - j)
            p = 0
            big = abs(ab[kv, j])
            for t in range(1, below + 1):
                if abs(ab[kv + t, j]) > big:
                    big = abs(ab[kv + t, j])
                    p = t
            piv[b, j] = j + p
            if ab[kv + p, j] == 0.0:
                return b, j
            last = max(last, min(j + ku + p, size - 1))
            if p != 0:
                for col in range(j, last + 1):
                    row = kv + j - col
                    ab[row + p, col], ab[row, col] = ab[row, col], ab[row + p, col]
            if below > 0:
                inverse = 1.0 / ab[kv, j]
                for t in range(1, below + 1):
                    ab[kv + t, j] *= inverse
                for col in range(j + 1, last + 1):
                    y = -ab[kv + j - col, col]
                    if y != 0.0:
                        for t in range(1, below + 1):
                            ab[kv + j + t - col, col] += ab[kv + t, j] * y
    return -1, -1


@njit(cache=True)
def _band_solve(lub, piv, kl, ku, x):
    """Solve A x = b in place with A's band LU in LAPACK's ``dgbtrf`` layout (``lub``,
    pivots ``piv`` 0-based; :meth:`_Band.factor`), as ``dgbtrs`` does it: the row
    interchanges and L's multipliers column by column, then U's back substitution
    (``dtbsv``). Compiled, so that a layer's columns are solved in one call (one ``dgbtrs``
    per column from Python cost 16 us)."""
    size = x.size
    diagonal = kl + ku
    for j in range(size - 1):
        p = piv[j]
        if p != j:
            x[p], x[j] = x[j], x[p]
        if x[j] != 0.0:
            temp = -x[j]
            for t in range(min(kl, size - 1 - j)):
                x[j + 1 + t] += lub[diagonal + 1 + t, j] * temp
    for j in range(size - 1, -1, -1):
        if x[j] != 0.0:
            x[j] /= lub[diagonal, j]
            temp = x[j]
            for i in range(j - 1, max(0, j - diagonal) - 1, -1):
                x[i] -= temp * lub[diagonal + i - j, j]


@njit(cache=True)
def _column_bands(d_lower, d_upper, area, lin_lower, lin_upper, qout, f, dfc, sigma, volume,
                  kx_cell, base, diagonal, out):
    """Each column's block-tridiagonal Jacobian into ``out`` (m, rows, n nz), zero on entry,
    in LAPACK's band storage (entry (r, q) at row ``diagonal`` + r - q, ``diagonal`` = kl +
    ku; class k of cell j is unknown j n + k).

    The diagonal block of cell j collects its outflow face (d face_k / d c_m, a diagonal
    and a rank-1 part: :func:`face_jacobian`), the base outflow, sigma V and the streamwise
    conductances, and the flux across its two z faces, G = area J + lin_lower c_L +
    lin_upper c_U (``d_lower``, ``d_upper``: dJ/dc_L and dJ/dc_U, (n, n, nz - 1, m)): out
    of the cell below each face, into the one above. Added in the order of the numpy
    assembly this replaced, so the numbers are the same to the bit."""
    n, nz, m = f.shape
    for i in range(m):
        for j in range(nz):
            total = 0.0
            for k in range(n):
                total += f[k, j, i]
            for k in range(n):
                row = j * n + k
                rank1 = qout[j, i] * f[k, j, i] / (total * total)
                for q in range(n):
                    value = -(rank1 * dfc[q, j, i])
                    if q == k:
                        own = (sigma * volume[j, i] + qout[j, i] * dfc[k, j, i] / total
                               + kx_cell[j, i])
                        if j == 0:
                            own += base[i]
                        value += own
                    if j < nz - 1:
                        below = d_lower[k, q, j, i] * area[i]
                        above = d_upper[k, q, j, i] * area[i]
                        if q == k:
                            below += lin_lower[j, i]
                            above += lin_upper[j, i]
                        value += below
                        # the face above: its upper cell's column, and the row of that cell
                        out[i, diagonal - n + k - q, row + n - k + q] = above
                        out[i, diagonal + n + k - q, row - k + q] = -below
                    if j > 0:
                        above = d_upper[k, q, j - 1, i] * area[i]
                        if q == k:
                            above += lin_upper[j - 1, i]
                        value -= above
                    out[i, diagonal + k - q, row - k + q] = value


BLOCKED_FROM = 32
"""Band matrices with this many subdiagonals or more are factored by LAPACK's ``dgbtrf``,
narrower ones by :func:`_band_factor`: a measured crossover (at 39 and 59 subdiagonals
LAPACK, its ``dgbtf2`` on OpenBLAS's vectorised rank-1 updates of column-major bands, was
2.4-4x faster than the compiled loop; at 5, as fast, and the compiled loop saves a call
per column)."""


class _Band:
    """Band storage of a column's block-tridiagonal Jacobian (LAPACK ``gbtrf`` layout,
    :func:`_column_bands` fills it)."""

    def __init__(self, n: int, nz: int) -> None:
        self.size = n * nz
        self.kl = self.ku = 2 * n - 1
        self.height = 2 * self.kl + self.ku + 1

    def factor(self, bands: NDArray, first: int = 0) -> tuple[NDArray, NDArray]:
        """The band LU factors of each band matrix of ``bands`` (m, rows, size) and their
        0-based pivots (m, size); ``first``: the layer's column of the first band (for the
        error). Bands narrower than :data:`BLOCKED_FROM` are factored in place in one
        compiled call (:func:`_band_factor`: LAPACK's ``dgbtf2``, which its ``dgbtrf`` runs
        for these bands: the same numbers to the bit for 3 classes, 3e-15 apart for 10,
        where OpenBLAS fuses the rank-1 update's multiply-adds); wider ones by LAPACK's
        ``dgbtrf``, band by band."""
        piv = np.empty((bands.shape[0], self.size), dtype=np.int32)
        if self.kl < BLOCKED_FROM:
            band, unknown = _band_factor(bands, self.kl, self.ku, piv)
            if band >= 0:
                raise ConvergenceError(f"a column's Jacobian is singular (zero pivot at "
                                       f"unknown {unknown} of column {first + band})")
            return bands, piv
        lub = np.empty_like(bands)
        for k, band in enumerate(bands):
            lub[k], piv[k], info = lapack.dgbtrf(band, self.kl, self.ku)
            if info != 0:
                # LAPACK's info: the 1-based index of the first zero pivot
                raise ConvergenceError(f"a column's Jacobian is singular (zero pivot at "
                                       f"unknown {info - 1} of column {first + k})")
        return lub, piv

    def solve(self, lub: NDArray, piv: NDArray, b: NDArray) -> NDArray:
        """Solve one column's system (factors of :meth:`factor`) for a right-hand side
        (n, nz)."""
        x = np.array(b.T, order="C").reshape(-1)          # a copy: solved in place
        _band_solve(lub, piv, self.kl, self.ku, x)
        return x.reshape(b.shape[1], b.shape[0]).T
