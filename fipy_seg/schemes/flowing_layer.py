"""The bounded finite-volume scheme of a fed flowing layer, and how its equations are solved.

A structured layer (heap, cone) has columns i = 0..nx-1 along the flow and rows j = 0..nz-1
across it. With volumetric fluxes Qx through the faces normal to x (>= 0: the mean flow runs
downstream everywhere) and Qz through the faces normal to z (positive upwards; the base
face carries the outflow into the bed, the free surface none), the balance of class k in
cell (i, j) is

    V dc/dt + Qx[i+1] c^x_(i+1/2) - Qx[i] c^x_(i-1/2) + G_(j+1/2) - G_(j-1/2) = 0,

with, across the layer (the percolation flux of :mod:`fipy_seg.schemes.pairflux`, the mean flow and
diffusion on one face of area A, centre distance dz, mean velocity v = Qz/A),

    G = A [ J_pair(c_L, c_U) + v (alpha_v c_L + (1 - alpha_v) c_U) - D (c_U - c_L)/dz ],

where every pair and the mean flow take one fitted weight w of the face
(:func:`fipy_seg.schemes.pairflux.shared_weight`, alpha_v = w for v >= 0, 1 - w otherwise). Along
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
  layer (:meth:`LayerScheme.stage`) whose linear systems are solved by block forward
  substitution over the columns; residuals and Jacobians are built for all columns at once.

Each column's own system is block tridiagonal with dense n x n blocks: ``direct`` factors it
as a band matrix (LAPACK; any law), ``krylov`` (the log-ratio law) uses GMRES with O(n) flux
and Jacobian products, preconditioned by each class's own tridiagonal operator; both solve
the same equations. Newton converges only when every cell's residual, relative to the fluxes
through it, is below ``rtol``; otherwise :class:`~fipy_seg.linalg.newton.ConvergenceError` says
where and by how much.

Plain numpy/scipy: this module never imports FiPy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import lapack

from fipy_seg.linalg.newton import ConvergenceError, gmres, newton
from fipy_seg.schemes.pairflux import PairFlux, SharedWeightLogFlux, shared_weight

METHODS = ("direct", "krylov")

STAGE_GMRES_RTOL = 1e-8
"""Relative residual of the GMRES solves of a transient stage's Newton steps."""

GMRES_FLOOR = 1e-10
"""The most accurate GMRES solve a Krylov Newton step asks for."""

SUM_TOLERANCE = 1e-10
"""After a rough Krylov step, a column's Newton solve converges only once its classes sum to
1 within this in every cell, as well as its scaled residual being below its tolerance:
inexact steps can meet the residual with the sum off by up to 1e-7 on fine grids (a
direction the residual hardly sees). A tenth of :data:`fipy_seg.results.result.BOUND_TOLERANCE`."""


def _sums_to_one(c: NDArray) -> bool:
    return bool(np.abs(c.sum(axis=0) - 1.0).max() <= SUM_TOLERANCE)


def gmres_tolerance(error: float, tol: float) -> float:
    """Relative residual asked of the GMRES solve of a Krylov Newton step (inexact Newton),
    from the current scaled residual ``error`` and Newton's tolerance ``tol``.

    Far from the solution the step's linearisation error, about error^2, outweighs any
    linear residual below ``error``; near it a linear residual ``0.1 tol / error`` (relative)
    is enough to land below ``tol``. The larger of the two, kept in [:data:`GMRES_FLOOR`,
    1e-2], takes 45 % fewer GMRES iterations than a fixed 1e-8 for 3 % more Newton steps
    (measured on the figure-1 heap, 50 bins).
    """
    return float(np.clip(max(error, 0.1 * tol / max(error, 1e-300)), GMRES_FLOOR, 1e-2))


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

    def scaled(self, rate: float) -> "LayerFluxes":
        """The same layer with every flux and the shear multiplied by ``rate`` (a feed
        rate q(t) = rate q: the kinematics scale with it)."""
        return replace(self, qx=rate * self.qx, qz=rate * self.qz, shear=rate * self.shear)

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


def outflow_faces(c: NDArray, previous: NDArray, g: float | NDArray
                  ) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Face values of the positive, sum-preserving linear upwind extrapolation from cell
    values ``c`` and the upstream cell values ``previous`` (class axis first; extrapolation
    factor ``g`` broadcasting over the rest), with what their derivatives need.

    F_k = c_k + g (c_k - p_k) where that is at least c_k / 2, else c_k^2 / (4 g (p_k - c_k))
    (equal value and slope at the switch, positive); face_k = F_k / sum_m F_m. Returns
    (face, F, dF/dc, dF/dp); the derivatives of the face values follow by the quotient rule
    (:func:`face_derivative`).
    """
    deficit = g * (previous - c)
    repair = deficit > 0.5 * c
    # x = c / deficit lies in [0, 2) where repaired: written in x, nothing under- or overflows
    x = np.where(repair, c / np.where(repair, deficit, 1.0), 0.0)
    f = np.where(repair, 0.25 * c * x, c - deficit)
    df_dc = np.where(repair, 0.25 * x * (2.0 + g * x), 1.0 + g)
    df_dp = np.where(repair, -0.25 * g * x * x, -g)
    return f / f.sum(axis=0), f, df_dc, df_dp


def face_derivative(f: NDArray, df: NDArray, d: NDArray) -> NDArray:
    """d(face) for a change d of the cells the face values depend on: with face_k =
    F_k / N, N = sum_m F_m, it is df_k d_k / N - F_k sum_m df_m d_m / N^2."""
    total = f.sum(axis=0)
    return df * d / total - f * (df * d).sum(axis=0) / total**2


def _preconditioner(lo: NDArray, main: NDArray, up: NDArray, rank1: NDArray, dfc: NDArray
                   ) -> Callable[[NDArray], NDArray]:
    """The inverse of one column's Jacobian without the percolation coupling between classes.

    That is each class's own tridiagonal operator T across the layer (``lo``, ``main``,
    ``up``, each (n, nz); the other classes frozen; class-major order, no coupling between
    one class's top and the next's bottom) less the outflow face's normalisation, one rank-1
    term u_j v_j^T per cell j (u = ``rank1``, v = ``dfc``), taken in exactly by the
    Woodbury identity: (T - U V^T)^-1 = T^-1 + T^-1 U (I - V^T T^-1 U)^-1 V^T T^-1. Left to
    GMRES, those nz terms cost about nz iterations (measured 29 per solve against 8).
    """
    n, nz = main.shape
    dl, d, du, du2, piv, info = lapack.dgttrf(lo.ravel()[:-1], main.ravel(), up.ravel()[:-1])
    if info != 0:
        raise ConvergenceError(f"a class's operator is singular (LAPACK info {info})")
    cells = np.arange(nz)
    u = np.zeros((n, nz, nz))
    u[:, cells, cells] = rank1
    z = lapack.dgttrs(dl, d, du, du2, piv, u.reshape(n * nz, nz), overwrite_b=True)[0]
    capacitance = np.eye(nz) - np.einsum("kj,kjm->jm", dfc, z.reshape(n, nz, nz))
    lu, cap_piv, info = lapack.dgetrf(capacitance, overwrite_a=True)
    if info != 0:
        raise ConvergenceError(f"a column's outflow coupling is singular (LAPACK info {info})")

    def precondition(x: NDArray) -> NDArray:
        # T^-1 U s = T^-1 (u s): a second tridiagonal solve, not a dense product
        y = lapack.dgttrs(dl, d, du, du2, piv, x)[0]
        s = lapack.dgetrs(lu, cap_piv, (dfc * y.reshape(n, nz)).sum(axis=0))[0]
        return y + lapack.dgttrs(dl, d, du, du2, piv, (rank1 * s).ravel())[0]
    return precondition


@dataclass
class MarchReport:
    """Newton iterations (all columns, and the most in one column or solve), the largest
    final scaled residual, the columns where a class's outflow face was repaired to stay
    positive, and GMRES iterations (Krylov)."""

    iterations: int = 0
    max_iterations: int = 0
    residual: float = 0.0
    repaired_columns: int = 0
    gmres_iterations: int = 0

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
    s : ndarray (n, n)
        S matrix [m].
    diffusivity : float
        D [m^2/s].
    method : {"direct", "krylov"}
        Column solver; "krylov" needs ``law`` (the log-ratio law's diameters and B).
    law : (ndarray, float), optional
        (diameters, B) of S = B min(a_i, a_j) ln(a_i/a_j), for the O(n) flux.
    rtol : float
        Scaled residual every cell must reach.
    fitted : bool
        Fitted shared weights across the layer (second order) or upwinding (w = 1, first
        order).
    second_order : bool
        Linear upwind extrapolation along the layer or upwinding (g = 0, first order).
    """

    def __init__(self, fluxes: LayerFluxes, s: NDArray, diffusivity: float,
                 method: str = "direct", law: tuple[NDArray, float] | None = None,
                 rtol: float = 1e-11, max_iter: int = 40, fitted: bool = True,
                 second_order: bool = True) -> None:
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if method == "krylov" and law is None:
            raise ValueError("method='krylov' needs the log-ratio law (diameters, B)")
        self.method, self.rtol, self.max_iter = method, rtol, max_iter
        self.s, self.D = np.asarray(s, float), float(diffusivity)
        self.n = self.s.shape[0]
        self.nx, self.nz = nx, nz = fluxes.shape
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
        s_max = float(np.abs(self.s).max())
        w = (shared_weight(s_max, f.shear.T, dz, self.D, v) if fitted
             else np.ones((nz - 1, nx)))
        alpha = np.where(v >= 0, w, 1.0 - w)
        self.area = area
        self.lin_lower = area * (v * alpha + self.D / dz)                   # dG/dc_L (linear)
        self.lin_upper = area * (v * (1 - alpha) - self.D / dz)             # dG/dc_U
        if method == "krylov":
            self.flux = SharedWeightLogFlux(*law, f.shear.T, dz, self.D, weight=w)
        else:
            self.flux = PairFlux(self.s, f.shear.T, dz, self.D, weight=w)
        diff = area * (np.abs(v) + 2 * self.D / dz + s_max * f.shear.T)     # (nz-1, nx)
        scale = self.qin + self.qout * (1 + g)
        scale[0] += self.base
        scale[:-1] += diff
        scale[1:] += diff
        self.scale = scale
        self._band = _Band(self.n, nz) if method == "direct" else None
        self._stage_cache: dict = {}

    # -- residual ----------------------------------------------------------------------
    def _residual(self, c: NDArray, inflow: NDArray, face: NDArray, cols: slice,
                  sigma: float, rhs: NDArray | None) -> NDArray:
        """R + sigma V c - rhs of the columns ``cols`` with cells c (n, nz, m), inflow face
        values ``inflow`` and outflow face values ``face`` (both (n, nz, m))."""
        r = self.qout[:, cols] * face - self.qin[:, cols] * inflow
        r[:, 0] += self.base[cols] * c[:, 0]
        lower, upper = c[:, :-1], c[:, 1:]
        flux = self.flux.take((slice(None), cols))
        gz = (self.area[cols] * flux.flux(lower, upper) + self.lin_lower[:, cols] * lower
              + self.lin_upper[:, cols] * upper)
        r[:, :-1] += gz
        r[:, 1:] -= gz
        if sigma:
            r += sigma * self.volume[:, cols] * c
        if rhs is not None:
            r -= rhs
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
        face = self.outflow_face_values(c)
        inflow = np.concatenate([np.broadcast_to(np.asarray(feed, float)[:, None, None],
                                                 (self.n, self.nz, 1)), face[..., :-1]],
                                axis=-1)
        return self._residual(c, inflow, face, slice(None), sigma, rhs)

    def base_outflow(self, c: NDArray) -> NDArray:
        """Volume flux of each class into the bed per column (n, nx)."""
        return self.fluxes.base_outflow(c)

    # -- linear algebra of the columns -------------------------------------------------
    def _own_face(self, c: NDArray, previous: NDArray, cols: slice):
        """(face, F, dF/dc, dF/dp) of the outflow faces of columns ``cols`` with cells c and
        upstream cells ``previous`` (:func:`outflow_faces`)."""
        return outflow_faces(c, previous, self.g[cols])

    def _blocks(self, c: NDArray, f: NDArray, dfc: NDArray, cols: slice,
                sigma: float) -> NDArray:
        """Each column's own Jacobian in band storage (m, rows, n nz)."""
        n = self.n
        flux = self.flux.take((slice(None), cols))
        d_lower, d_upper = flux.jacobian(c[:, :-1], c[:, 1:])               # (n, n, nz-1, m)
        d_lower *= self.area[cols]
        d_upper *= self.area[cols]
        idx = np.arange(n)
        d_lower[idx, idx] += self.lin_lower[:, cols]
        d_upper[idx, idx] += self.lin_upper[:, cols]
        qout = self.qout[:, cols]
        total = f.sum(axis=0)
        # block tridiagonal: the diagonal blocks collect the cell's two faces, its outflow
        # face (a diagonal and a rank-1 part), the base outflow and the transient term
        block = -np.einsum("kjc,mjc->kmjc", qout * f / total**2, dfc)     # (n, n, nz, m)
        diag = sigma * self.volume[:, cols] + qout * dfc / total
        diag[:, 0] += self.base[cols]
        block[idx, idx] += diag
        block[:, :, :-1] += d_lower
        block[:, :, 1:] -= d_upper
        return self._band.assemble(block, d_upper, -d_lower)

    def _column_solver(self, c: NDArray, previous: NDArray, cols: slice, sigma: float,
                       report: MarchReport, cache: dict | None = None):
        """A function ``solve(k, b)`` of the k-th column of ``cols``'s own linear system.

        ``cache`` (Krylov only) keeps each column's preconditioner from one Newton iteration
        to the next: the Jacobian changes little once Newton is near the solution, and
        building the preconditioner costs as much as a few GMRES iterations.
        """
        _, f, dfc, _ = self._own_face(c, previous, cols)
        if self.method == "direct":
            bands = self._blocks(c, f, dfc, cols, sigma)
            factors = [self._band.factor(b) for b in bands]

            def solve(k: int, b: NDArray) -> NDArray:
                return self._band.solve(factors[k], b)
            return solve
        return self._krylov_solver(c, f, dfc, cols, sigma, report, cache)

    def _krylov_solver(self, c: NDArray, f: NDArray, dfc: NDArray, cols: slice, sigma: float,
                       report: MarchReport, cache: dict | None):
        n, nz = self.n, self.nz
        flux = self.flux.take((slice(None), cols))
        lower, upper = c[:, :-1], c[:, 1:]
        a_lower, a_upper = flux.coefficients(lower, upper)
        area = self.area[cols]
        lin_lower, lin_upper = self.lin_lower[:, cols], self.lin_upper[:, cols]
        qout = self.qout[:, cols]
        total = f.sum(axis=0)
        diag = sigma * self.volume[:, cols] + qout * dfc / total
        diag[:, 0] += self.base[cols]
        rank1 = qout * f / total**2
        main = diag.copy()
        main[:, :-1] += area * a_lower + lin_lower
        main[:, 1:] -= area * a_upper + lin_upper
        up = np.zeros_like(main)
        up[:, :-1] = area * a_upper + lin_upper
        lo = np.zeros_like(main)
        lo[:, :-1] = -(area * a_lower + lin_lower)
        first = cols.start or 0
        cache = {} if cache is None else cache

        def solve(k: int, b: NDArray, rtol: float = 1e-8) -> NDArray:
            key = first + k if cache.get("per_column", True) else "shared"
            if key not in cache:
                cache[key] = [_preconditioner(lo[..., k], main[..., k], up[..., k],
                                              rank1[..., k], dfc[..., k]), None]
            column = flux.take((slice(None), k)).linearize(lower[..., k], upper[..., k])

            def matvec(x: NDArray) -> NDArray:
                d = x.reshape(n, nz)
                d_lo, d_up = d[:, :-1], d[:, 1:]
                gz = (area[k] * column(d_lo, d_up) + lin_lower[:, k] * d_lo
                      + lin_upper[:, k] * d_up)
                out = diag[..., k] * d - rank1[..., k] * (dfc[..., k] * d).sum(axis=0)
                out[:, :-1] += gz
                out[:, 1:] -= gz
                return out.ravel()

            entry = cache[key]
            x, its = gmres(matvec, entry[0], b.ravel(), rtol)
            report.gmres_iterations += its
            # a preconditioner kept from an earlier state is rebuilt once GMRES needs more
            # than three iterations beyond what it took when fresh (a rebuild costs about as
            # much as 25 preconditioned iterations; on the 50-bin heap +1 rebuilt 599 times
            # for 1.03 s, +3 takes 0.93 s, +5 1.06 s as the Newton steps grow rougher)
            if entry[1] is None:
                entry[1] = its
            elif its > entry[1] + 3:
                del cache[key]
            return x.reshape(n, nz)
        return solve

    # -- the steady march --------------------------------------------------------------
    def solve_column(self, i: int, guess: NDArray, inflow: NDArray, previous: NDArray,
                     report: MarchReport | None = None, shared: dict | None = None
                     ) -> NDArray:
        """Column i's steady concentrations (n, nz), given its inflow face values and the
        upstream column ``previous`` (for the first column, anything: its face is first
        order), by Newton from ``guess``. ``shared`` (Krylov): a preconditioner cache the
        march passes from column to column (neighbouring columns differ little)."""
        report = report if report is not None else MarchReport()
        cols = slice(i, i + 1)
        up = previous[..., None]

        def residual(c: NDArray) -> NDArray:
            face = self._own_face(c[..., None], up, cols)[0]
            return self._residual(c[..., None], inflow[..., None], face, cols, 0.0, None)[..., 0]

        cache = shared if shared is not None else {}

        rough = [False]                   # was the last step's linear solve a rough one?

        def step(c: NDArray, r: NDArray) -> NDArray:
            solve = self._column_solver(c[..., None], up, cols, 0.0, report, cache)
            if self.method == "direct":
                return solve(0, -r)
            eta = gmres_tolerance(float(np.abs(r / self.scale[:, i]).max()), self.rtol)
            rough[0] = eta > GMRES_FLOOR
            return solve(0, -r, eta)

        def sums_to_one(c: NDArray) -> bool:
            # after an accurate step the sum is as good as round-off makes it
            return not rough[0] or _sums_to_one(c)

        c, it, err = newton(residual, step, guess, self.scale[:, i], self.rtol,
                            self.max_iter, f"column {i}", also=sums_to_one)
        report.add(it, err)
        report.repaired_columns += bool(np.any(self.g[i] * (previous - c) > 0.5 * c))
        return c

    def march(self, feed: NDArray) -> tuple[NDArray, MarchReport]:
        """The steady state (n, nz, nx): every column in turn, from the inlet."""
        n, nz, nx = self.n, self.nz, self.nx
        phi = np.empty((n, nz, nx))
        inflow = np.repeat(np.asarray(feed, float)[:, None], nz, axis=1)
        report = MarchReport()
        previous = inflow
        shared: dict = {"per_column": False}
        x = np.cumsum(self.fluxes.widths) - 0.5 * self.fluxes.widths
        for i in range(nx):
            guess = previous
            if i >= 2:
                # Newton starts from the two upstream columns extrapolated (kept positive
                # and summing to 1): about one Newton step per column less than from the
                # upstream column alone
                slope = (x[i] - x[i - 1]) / (x[i - 1] - x[i - 2])
                guess = np.maximum(previous + slope * (previous - phi[:, :, i - 2]),
                                   0.5 * previous)
                guess /= guess.sum(axis=0)
            c = self.solve_column(i, guess, inflow, previous, report, shared)
            phi[:, :, i] = c
            inflow = self._own_face(c[..., None], previous[..., None],
                                    slice(i, i + 1))[0][..., 0]
            previous = c
        return phi, report

    # -- implicit stages of a transient ------------------------------------------------
    def stage(self, feed: NDArray, sigma: float, rhs: NDArray, guess: NDArray,
              report: MarchReport | None = None) -> NDArray:
        """The solution (n, nz, nx) of R(c) + sigma V c = rhs: Newton on the whole layer,
        each linear system solved by block forward substitution over the columns."""
        report = report if report is not None else MarchReport()

        def residual(c: NDArray) -> NDArray:
            return self.residual(c, feed, sigma, rhs)

        scale = self.scale + sigma * self.volume
        # Krylov: each column keeps its preconditioner from stage to stage (the state moves
        # little in a step), rebuilt once it costs GMRES more iterations, and whenever the
        # stage's sigma changes (it shifts the diagonal). Every Newton step here is a whole
        # forward substitution, so rough linear solves (as in the march) cost more Newton
        # steps than they save: measured 37 s against 29 s for 30 classes.
        if self._stage_cache.get("sigma") != sigma:
            self._stage_cache.clear()
            self._stage_cache["sigma"] = sigma

        def step(c: NDArray, r: NDArray) -> NDArray:
            return self._forward_substitution(c, r, sigma, report, self._stage_cache,
                                              STAGE_GMRES_RTOL)

        c, it, err = newton(residual, step, guess, scale, self.rtol, self.max_iter,
                            "implicit stage",
                            also=_sums_to_one if self.method == "krylov" else None)
        report.add(it, err)
        return c

    def _forward_substitution(self, c: NDArray, r: NDArray, sigma: float,
                              report: MarchReport, cache: dict, eta: float) -> NDArray:
        """Solve J d = -r with J block lower triangular over the columns (Krylov columns to
        the relative residual ``eta``)."""
        previous = self.upstream(c)
        column = self._column_solver(c, previous, slice(None), sigma, report, cache)

        def solve(i: int, b: NDArray) -> NDArray:
            return column(i, b) if self.method == "direct" else column(i, b, eta)
        _, f, dfc, dfp = outflow_faces(c, previous, self.g)
        total = f.sum(axis=0)
        # d(face) = a d - b sum(df d) (:func:`face_derivative`), per column
        a_c, a_p, b = dfc / total, dfp / total, f / total**2
        d = np.zeros_like(c)
        for i in range(self.nx):
            rhs = -r[..., i]
            if i >= 1:
                # the inflow face (i - 1/2) moves with columns i-1 and i-2, the outflow face
                # with column i-1 as its upstream cells
                j = i - 1
                d_in = a_c[..., j] * d[..., j] - b[..., j] * (dfc[..., j] * d[..., j]).sum(0)
                if i >= 2:
                    d_in += (a_p[..., j] * d[..., j - 1]
                             - b[..., j] * (dfp[..., j] * d[..., j - 1]).sum(0))
                d_out = a_p[..., i] * d[..., j] - b[..., i] * (dfp[..., i] * d[..., j]).sum(0)
                rhs = rhs + self.qin[:, i] * d_in - self.qout[:, i] * d_out
            d[..., i] = solve(i, rhs)
        return d


class _Band:
    """Band storage of a column's block-tridiagonal Jacobian (LAPACK ``gbtrf`` layout): the
    positions of its diagonal, upper and lower n x n blocks (class k of cell j is unknown
    j n + k)."""

    def __init__(self, n: int, nz: int) -> None:
        self.size = n * nz
        self.kl = self.ku = 2 * n - 1
        self.height = 2 * self.kl + self.ku + 1
        k = np.arange(n)

        def positions(row_cell: NDArray, col_cell: NDArray) -> NDArray:
            # (n, n, cells) -> flat band index of entry (row_cell n + k, col_cell n + m)
            rows = row_cell[None, None, :] * n + k[:, None, None]
            cols = col_cell[None, None, :] * n + k[None, :, None]
            return (self.kl + self.ku + rows - cols) * self.size + cols

        cells = np.arange(nz)
        self.diagonal = positions(cells, cells).ravel()
        self.upper = positions(cells[:-1], cells[1:]).ravel()
        self.lower = positions(cells[1:], cells[:-1]).ravel()

    def assemble(self, diagonal: NDArray, upper: NDArray, lower: NDArray) -> NDArray:
        """Band matrices (m, height, size) from the diagonal blocks (n, n, nz, m) and the
        blocks above and below them (n, n, nz - 1, m)."""
        m = diagonal.shape[-1]
        band = np.zeros((m, self.height * self.size))
        band[:, self.diagonal] = diagonal.reshape(-1, m).T
        band[:, self.upper] = upper.reshape(-1, m).T
        band[:, self.lower] = lower.reshape(-1, m).T
        return band.reshape(m, self.height, self.size)

    def factor(self, band: NDArray):
        lub, piv, info = lapack.dgbtrf(band, self.kl, self.ku)
        if info != 0:
            raise ConvergenceError(f"a column's Jacobian is singular (LAPACK info {info})")
        return lub, piv

    def solve(self, factors, b: NDArray) -> NDArray:
        """Solve for a right-hand side (n, nz)."""
        lub, piv = factors
        x, info = lapack.dgbtrs(lub, self.kl, self.ku, b.T.ravel(), piv)
        return x.reshape(b.shape[1], b.shape[0]).T
