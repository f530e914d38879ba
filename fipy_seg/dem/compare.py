"""The model against the DEM, with no fitting and after calibrating S and D from the DEM.

**Comparison with no fitting** (the paper's procedure for its figure 3): the model's steady
chute profile, mass constraint (eq. 3.9), computed with the DEM's own kinematics: the shear
profile gammadot(z) measured across the flowing layer and the depth-averaged diffusion
coefficient D, the law S = B min(a_i, a_j) ln(a_i/a_j) with B = 0.26, the overall fractions
of the layer. With a depth-dependent D(z) the zero-flux balance depends on gammadot(z)/D(z)
alone, which the same solver takes as an effective shear factor; a segregation closure whose
S depends on position, S_ij(z) = b(z) S_ref,ij (:func:`position_factor`), multiplies that
factor by b(z) in the same way.

**The model from well mixed over the DEM's window** (:func:`model_transient`): where D
varies with depth the transient, unlike the steady state, depends on D itself, not only on
gammadot S / D. In the stretched coordinate xi = int D_mean / D dz the equation
dc/dt + d(c w)/dz = d(D dc/dz)/dz becomes (D / D_mean) dc/dt + d(c w)/dxi =
D_mean d^2c/dxi^2: a chute of uniform diffusivity whose transient coefficient is D / D_mean,
which is the package's chute with the flux constraint and D / D_mean as its velocity
profile (the mass constraint int c dz = int c D / D_mean dxi is then its flux
constraint). A layer whose base creeps (D -> 0) stays as it was there, as in the DEM.

**Calibration**: the percolation velocity of each class follows from the flux balance
across the layer, c_i w_p,i = c_i w_i + D dc_i/dz (the drift w_i of class i relative to the
mixture carries the percolation and the diffusive flux together; at a segregated steady
state the drift vanishes and the percolation balances diffusion). Fitting w_p,i(z) =
B gammadot(z) sum_j m_ij c_j(z), m_ij = min(a_i, a_j) ln(a_i/a_j), by least squares weighted
with c_i over the sheared core gives B (:func:`percolation_fit`, which fits the prefactor
of any S(z) the same way, slab by slab too); for a few classes the whole antisymmetric S
table can be fitted the same way. The diffusion closure D = C gammadot dbar^2 gives C
(:func:`fit_diffusion`). Uncertainties are standard errors over the time blocks of the
window (the block estimates are independent where the blocks are longer than the flow's
correlation time).

Plain numpy: this module imports only the numpy chute solver and the closures.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fipy_seg.dem.profiles import Profiles
from fipy_seg.geometries.chute import ChuteProblem, steady, transient
from fipy_seg.physics.closures import LocalState, SegregationClosure
from fipy_seg.physics.kinematics import ChuteProfile
from fipy_seg.physics.percolation import LogRatioLaw, PercolationLaw, TabulatedLaw, s_matrix
from fipy_seg.results.result import ChuteResult

MIN_CONCENTRATION = 0.05
"""Classes below this concentration in a slab are left out of the percolation fits."""


def core(p: Profiles, diameters: NDArray) -> NDArray:
    """Slabs of the sheared core: more than one largest diameter from the base and from the
    free surface."""
    d = float(np.max(diameters))
    return (p.z > p.bottom + d) & (p.z < p.top - d) & np.isfinite(p.D)


def percolation_estimate(p: Profiles) -> NDArray:
    """w_p,i(z) = w_i + D dc_i/dz / c_i [m/s] from the flux balance (module docstring)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        grad = np.gradient(np.nan_to_num(p.c), p.z, axis=1)
        return p.drift + p.D * grad / p.c


def _pair_matrix(diameters: NDArray) -> NDArray:
    """m_ij = min(a_i, a_j) ln(a_i/a_j): eq. 2.3's S with B = 1."""
    return s_matrix(diameters, LogRatioLaw(1.0))


def percolation_fit(p: Profiles, pairs: NDArray, sel: NDArray) -> tuple[float, float]:
    """The least-squares prefactor A of w_p,i(z) = A gammadot(z) sum_j s_ij(z) c_j(z) over
    the slabs ``sel``, weighted with c_i, classes below :data:`MIN_CONCENTRATION` left out;
    and the weighted residual sum of squares [m^2/s^2] at that A.

    ``pairs`` [m] is one (n, n) table for every slab, or (n, n, slabs) with one per selected
    slab. (NaN, NaN) where no class of the selection qualifies."""
    wp = percolation_estimate(p)[:, sel]
    c = np.nan_to_num(p.c[:, sel])
    x = p.gammadot[sel] * np.einsum("ij...,j...->i...", pairs, c)        # (n, slabs)
    ok = (c >= MIN_CONCENTRATION) & np.isfinite(wp) & np.isfinite(x)
    weight, x, wp = c[ok], x[ok], wp[ok]
    norm = float(np.sum(weight * x**2))
    if norm == 0.0:
        return float("nan"), float("nan")
    prefactor = float(np.sum(weight * x * wp)) / norm
    return prefactor, float(np.sum(weight * (wp - prefactor * x) ** 2))


def _fit_B_once(p: Profiles, diameters: NDArray) -> float:
    return percolation_fit(p, _pair_matrix(diameters), core(p, diameters))[0]


def local_B(p: Profiles, diameters: NDArray, groups: list[NDArray]) -> NDArray:
    """B fitted separately over each group of slabs (boolean masks), eq. 2.3's
    S = B min(a_i, a_j) ln(a_i/a_j) in :func:`percolation_fit`; NaN for a group where no
    class reaches :data:`MIN_CONCENTRATION`."""
    pair = _pair_matrix(diameters)
    return np.array([percolation_fit(p, pair, g)[0] for g in groups])


def _fit_table_once(p: Profiles, diameters: NDArray) -> NDArray:
    n = len(diameters)
    sel = core(p, diameters)
    wp = percolation_estimate(p)[:, sel]
    c = np.nan_to_num(p.c[:, sel])
    g = p.gammadot[sel]
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    rows, rhs, weights = [], [], []
    for i in range(n):
        for k in range(c.shape[1]):
            if c[i, k] < MIN_CONCENTRATION or not np.isfinite(wp[i, k]):
                continue
            row = np.zeros(len(pairs))
            for m, (a, b) in enumerate(pairs):
                if a == i:
                    row[m] = g[k] * c[b, k]          # S_ab c_b in w_a
                elif b == i:
                    row[m] = -g[k] * c[a, k]         # S_ba = -S_ab
            rows.append(row)
            rhs.append(wp[i, k])
            weights.append(c[i, k])
    w = np.sqrt(np.array(weights))
    sol, *_ = np.linalg.lstsq(np.array(rows) * w[:, None], np.array(rhs) * w, rcond=None)
    table = np.zeros((n, n))
    for m, (a, b) in enumerate(pairs):
        table[a, b], table[b, a] = sol[m], -sol[m]
    return table


def fit_diffusion(p: Profiles, diameters: NDArray,
                  mean_diameter: float | None = None) -> float:
    """C of D = C gammadot dbar^2 by least squares over the sheared core; dbar the local
    mean diameter, or ``mean_diameter`` [m] for the closure as the model chute evaluates it
    (at the mixture's mean diameter)."""
    sel = core(p, diameters)
    dbar = p.mean_diameter(diameters)[sel] if mean_diameter is None else mean_diameter
    x = p.gammadot[sel] * dbar**2
    ok = np.isfinite(p.D[sel]) & (x > 0)
    return float(np.sum(x[ok] * p.D[sel][ok]) / np.sum(x[ok] ** 2))


def _with_error(fit, p: Profiles, diameters: NDArray) -> tuple[Any, Any]:
    value = fit(p, diameters)
    blocks = np.array([fit(b, diameters) for b in p.blocks])
    error = blocks.std(axis=0, ddof=1) / np.sqrt(len(blocks)) if len(blocks) > 1 else \
        np.full_like(np.asarray(value, float), np.nan)
    return value, error


@dataclass
class Calibration:
    """Closures fitted to a DEM run, with standard errors over the window's blocks.

    Attributes
    ----------
    B, B_error : float
        Prefactor of S = B min(a_i, a_j) ln(a_i/a_j).
    table, table_error : ndarray (n, n) or None
        The fitted antisymmetric S table [m] (n <= 4).
    D_coefficient, D_coefficient_error : float
        C of D = C gammadot dbar^2.
    """

    B: float
    B_error: float
    D_coefficient: float
    D_coefficient_error: float
    table: NDArray | None = None
    table_error: NDArray | None = None

    def law(self) -> LogRatioLaw:
        """The fitted log-ratio law, for any solver."""
        return LogRatioLaw(self.B)


def calibrate(p: Profiles, diameters: NDArray) -> Calibration:
    """Fit B, the S table (for at most 4 classes) and the diffusion coefficient."""
    B, B_err = _with_error(_fit_B_once, p, diameters)
    C, C_err = _with_error(fit_diffusion, p, diameters)
    table = table_err = None
    if len(diameters) <= 4:
        table, table_err = _with_error(_fit_table_once, p, diameters)
    return Calibration(float(B), float(B_err), float(C), float(C_err), table, table_err)


FLOOR = 0.01
"""Smallest shear factor, and in the transient diffusivity, the model chute takes, relative
to the layer's mean: where the DEM's base creeps (gammadot, D -> 0, or a noisy negative
gammadot) the chute solver needs positive coefficients."""

TRANSIENT_CELLS = 400
"""Fewest cells of the model from well mixed: its fronts move across the layer, and at the
steady solver's default of 100 cells the transient's concentrations are 4e-3 off a
converged solution, 3e-4 at 400 (tests/test_dem.py); on the recorded paper chute at grain
friction 0.2 its L1 max against the DEM is 0.395 at 100 cells, 0.441 at 400 to 1600."""

FACTOR_TOLERANCE = 1e-9
"""Largest relative departure of S_ij(z) from b(z) S_ref,ij that :func:`position_factor`
accepts (round-off for a law that factorises)."""


def mixture(p: Profiles, diameters: NDArray) -> tuple[NDArray, float]:
    """The layer's overall volume fractions (the mean over its slabs) and their mean
    diameter d0 [m]."""
    fractions = np.nan_to_num(p.c[:, p.inside]).mean(axis=1)
    fractions /= fractions.sum()
    return fractions, float(np.asarray(diameters) @ fractions)


def _floored(values: NDArray) -> NDArray:
    return np.maximum(np.nan_to_num(values), FLOOR * np.nanmean(values))


def _scaled(law: PercolationLaw | None, d0: float) -> PercolationLaw:
    """The law for the model's diameters in units of d0 (B = 0.26 by default)."""
    law = LogRatioLaw() if law is None else law
    if isinstance(law, LogRatioLaw):
        return law
    return TabulatedLaw(np.asarray(law.diameters) / d0, np.asarray(law.table) / d0)


def position_factor(closure: SegregationClosure, state: LocalState, diameters: NDArray,
                    composition: NDArray) -> tuple[PercolationLaw, NDArray]:
    """A segregation closure on the DEM's local state as one S table times a factor of
    position: S_ij(z) = b(z) S_ref,ij, S_ref the layer mean, so that b (mean 1) enters the
    model chute as ``segregation`` (:func:`model_problem`).

    ``state`` holds the slabs (1-D); the closure sees the mixture's overall ``composition``
    (n,) at every slab, so a law whose S depends on c sees the mean diameter d0 and the
    overall fractions, not the local ones. Returns the law in metres (a
    :class:`~fipy_seg.physics.percolation.LogRatioLaw` where S_ref is eq. 2.3's form, else a
    :class:`~fipy_seg.physics.percolation.TabulatedLaw`) and b per slab.

    ``ValueError`` where S(z) does not factorise (its pair structure changes with the
    state, as for :class:`~fipy_seg.physics.closures.JingInertial`, whose drag depends on
    I and the size ratio together) or vanishes: the chute solver takes one S table."""
    a = np.asarray(diameters, float)
    c = np.broadcast_to(np.asarray(composition, float)[:, None], (a.size,) + state.shape)
    s = np.asarray(closure.s_matrix(state, a, c, warn=False), float)
    ref = s.mean(axis=-1)
    norm = float(np.sum(ref**2))
    if norm == 0.0:
        raise ValueError(f"{type(closure).__name__} gives S = 0 over the whole layer")
    b = np.einsum("ijk,ij->k", s, ref) / norm
    residual = float(np.abs(s - ref[..., None] * b).max() / np.abs(s).max())
    if residual > FACTOR_TOLERANCE:
        raise ValueError(f"{type(closure).__name__}: S(z) is not one table times a factor of "
                         f"position over this layer (relative residual {residual:.2g}); the "
                         f"chute solver takes one S table")
    pair = _pair_matrix(a)
    B = float(np.sum(ref * pair) / np.sum(pair**2))
    if np.abs(ref - B * pair).max() <= 1e-12 * np.abs(ref).max():
        return LogRatioLaw(B), b
    return TabulatedLaw(a, ref), b


def _dem_profile(p: Profiles, factor: NDArray) -> ChuteProfile:
    """A chute profile from the DEM's kinematics inside the layer: velocity u/u_s and a shear
    factor proportional to ``factor`` (gammadot, or gammadot / D, times b), normalised to
    mean 1."""
    sel = p.inside
    zeta, u = p.zeta[sel], p.u[sel]
    f = _floored(factor[sel])
    f = f / np.trapezoid(f, zeta) * (zeta[-1] - zeta[0])
    us = float(np.interp(0.0, zeta, u))
    return ChuteProfile("dem", lambda z: np.interp(z, zeta, u) / us,
                        lambda z: np.interp(z, zeta, f))


def model_problem(p: Profiles, diameters: NDArray, law: PercolationLaw | None = None,
                  diffusion: NDArray | None = None, segregation: NDArray | None = None,
                  cells: int | None = None) -> tuple[ChuteProblem, dict[str, float]]:
    """The model's chute problem with the DEM's kinematics (module docstring).

    ``law`` defaults to B = 0.26; ``diffusion`` (per slab) to the DEM's D, depth-averaged
    over the layer (the paper's choice); ``segregation`` (per slab), b(z) of
    S_ij(z) = b(z) S_ij (:func:`position_factor`), to 1. Returns the problem (diameters in
    units of d0, the volume-weighted mean diameter, the mass constraint) and the numbers
    that went in: d0, Gamma, the mean (effective, gammadot D_mean / D) shear rate, mean D,
    and with ``segregation`` its layer mean.
    """
    sel = p.inside
    fractions, d0 = mixture(p, diameters)
    if diffusion is None:
        d_mean = float(np.nanmean(p.D[sel]))
        shear = p.gammadot
    else:
        d_mean = float(np.nanmean(diffusion[sel]))
        with np.errstate(invalid="ignore", divide="ignore"):
            shear = p.gammadot * d_mean / diffusion
    factor = shear if segregation is None else shear * segregation
    prof = _dem_profile(p, factor)
    shear_mean = float(np.mean(np.maximum(np.nan_to_num(shear[sel]), 0)))
    gamma = d0 * float(np.mean(np.maximum(np.nan_to_num(factor[sel]), 0))) * p.delta / d_mean
    problem = ChuteProblem(np.asarray(diameters) / d0, fractions, Gamma=gamma,
                           constraint="mass", cells=cells, profile=prof, law=_scaled(law, d0))
    info = {"d0": d0, "Gamma": gamma, "shear_rate": shear_mean, "D": d_mean}
    if segregation is not None:
        info["segregation_factor"] = float(np.nanmean(segregation[sel]))
    return problem, info


def model_profile(p: Profiles, diameters: NDArray, law: PercolationLaw | None = None,
                  diffusion: NDArray | None = None, segregation: NDArray | None = None,
                  cells: int | None = None) -> tuple[ChuteResult, dict[str, float]]:
    """The model's steady profile for :func:`model_problem`, and the numbers that went
    in."""
    problem, info = model_problem(p, diameters, law, diffusion, segregation, cells)
    return steady(problem), info


def stretched_problem(p: Profiles, diameters: NDArray, law: PercolationLaw | None = None,
                      diffusion: NDArray | None = None, segregation: NDArray | None = None,
                      cells: int | None = None
                      ) -> tuple[ChuteProblem, float, NDArray, NDArray]:
    """The model chute of :func:`model_transient` in the stretched coordinate
    xi = int D_mean / D dz (module docstring), arguments as in :func:`model_problem`.

    D is floored at :data:`FLOOR` times its layer mean (a creeping base would otherwise
    take most of the stretched layer's length); ``cells`` defaults to the chute's own
    choice, at least :data:`TRANSIENT_CELLS`. Returns the problem (the flux constraint,
    D / D_mean as its velocity profile, time in units of ``unit``), ``unit`` [s], and the
    nodes (s, zeta) of the map between its depth coordinate s in [-1, 0] and the DEM's
    z/delta (the layer's base, the slab centres, its surface)."""
    sel = p.inside
    fractions, d0 = mixture(p, diameters)
    if diffusion is None:
        d_mean = float(np.nanmean(p.D[sel]))
        D = np.full(int(sel.sum()), d_mean)
    else:
        d_mean = float(np.nanmean(diffusion[sel]))
        D = _floored(diffusion[sel])
    rate = p.gammadot if segregation is None else p.gammadot * segregation
    f = _floored(rate[sel])
    zeta = np.concatenate([[-1.0], p.zeta[sel], [0.0]])
    D = np.concatenate([D[:1], D, D[-1:]])
    f = np.concatenate([f[:1], f, f[-1:]])
    xi = np.concatenate([[0.0], np.cumsum(0.5 * (d_mean / D[1:] + d_mean / D[:-1])
                                           * np.diff(zeta))])
    length = float(xi[-1])                            # of the stretched layer, in delta
    s = xi / length - 1.0
    mean = float(np.trapezoid(f, s))
    capacity = D / d_mean
    prof = ChuteProfile("dem, stretched by D", lambda q: np.interp(q, s, capacity),
                        lambda q: np.interp(q, s, f / mean))
    gamma = d0 * mean * length * p.delta / d_mean

    def problem(cells: int | None) -> ChuteProblem:
        return ChuteProblem(np.asarray(diameters) / d0, fractions, Gamma=gamma,
                            constraint="flux", cells=cells, profile=prof,
                            law=_scaled(law, d0))

    chute = problem(cells)
    if cells is None and chute.cells < TRANSIENT_CELLS:
        chute = problem(TRANSIENT_CELLS)
    return chute, (length * p.delta) ** 2 / d_mean, s, zeta


def model_transient(p: Profiles, diameters: NDArray, law: PercolationLaw | None = None,
                    diffusion: NDArray | None = None, segregation: NDArray | None = None,
                    samples: int = 7, cells: int | None = None) -> NDArray:
    """The model's profile averaged over the DEM's window, on the DEM's slabs (n, slabs),
    from the well-mixed state the DEM's flow starts in: :func:`stretched_problem` in time,
    sampled at ``samples`` times across the window.

    Where the layer's relaxation time delta^2 / (pi^2 D) is not short against the window's
    start, the DEM is not at a steady state, and this, not the steady profile, is what the
    model predicts for it."""
    problem, unit, s, zeta = stretched_problem(p, diameters, law, diffusion, segregation,
                                               cells)
    times = np.linspace(p.window[0], p.window[1], samples) / unit
    result = transient(problem, float(times[-1]), None, breakpoints=tuple(times[:-1]),
                       record=True, progress=False)
    at = np.isin(np.round(result.history_axis / times[-1], 9), np.round(times / times[-1], 9))
    mean = result.history[at].mean(axis=0)
    depth = np.interp(result.z, s, zeta)                # the cells' z/delta
    return np.array([np.interp(p.zeta[p.inside], depth, row) for row in mean])


def on_dem_slabs(result: ChuteResult, p: Profiles) -> NDArray:
    """The model's concentrations at the DEM's slabs inside the layer (n, slabs)."""
    zeta = p.zeta[p.inside]
    return np.array([np.interp(zeta, result.z, row) for row in result.phi])


def distances(model: NDArray, p: Profiles, diameters: NDArray) -> dict[str, float]:
    """How far the model is from the DEM inside the layer: the L1 distance between
    distributions (max over depth of sum_i |c_i - c_i,DEM|), the same over the sheared core
    only (:func:`core`: the slabs within a largest diameter of the base or the surface left
    out), the RMS of c, the largest difference of the top- and bottom-half averages (eq.
    3.10), and the RMS of the mean diameter [mm]."""
    sel = p.inside
    dem = np.nan_to_num(p.c[:, sel])
    zeta = p.zeta[sel]
    top, bottom = zeta > -0.5, zeta <= -0.5
    d = np.asarray(diameters)
    l1 = np.abs(model - dem).sum(axis=0)
    return {"L1_max": float(l1.max()),
            "L1_max_core": float(l1[core(p, d)[sel]].max()),
            "c_rms": float(np.sqrt(np.mean((model - dem) ** 2))),
            "top_half_max": float(np.abs(model[:, top].mean(1) - dem[:, top].mean(1)).max()),
            "bottom_half_max": float(np.abs(model[:, bottom].mean(1)
                                            - dem[:, bottom].mean(1)).max()),
            "mean_diameter_rms_mm": float(1e3 * np.sqrt(np.mean((d @ model - d @ dem) ** 2)))}
