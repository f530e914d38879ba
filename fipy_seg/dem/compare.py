"""The model against the DEM, with no fitting and after calibrating S and D from the DEM.

**Comparison with no fitting** (the paper's procedure for its figure 3): the model's steady
chute profile, mass constraint (eq. 3.9), computed with the DEM's own kinematics: the shear
profile gammadot(z) measured across the flowing layer and the depth-averaged diffusion
coefficient D, the law S = B min(a_i, a_j) ln(a_i/a_j) with B = 0.26, the overall fractions
of the layer. With a depth-dependent D(z) the zero-flux balance depends on gammadot(z)/D(z)
alone, which the same solver takes as an effective shear factor.

**Calibration**: the percolation velocity of each class follows from the flux balance
across the layer, c_i w_p,i = c_i w_i + D dc_i/dz (the drift w_i of class i relative to the
mixture carries the percolation and the diffusive flux together; at a segregated steady
state the drift vanishes and the percolation balances diffusion). Fitting w_p,i(z) =
B gammadot(z) sum_j m_ij c_j(z), m_ij = min(a_i, a_j) ln(a_i/a_j), by least squares weighted
with c_i over the sheared core gives B; for a few classes the whole antisymmetric S table can
be fitted the same way. The diffusion closure D = C gammadot dbar^2 gives C. Uncertainties are
standard errors over the time blocks of the window (the block estimates are independent
where the blocks are longer than the flow's correlation time).

Plain numpy: this module imports only the numpy chute solver.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fipy_seg.dem.profiles import Profiles
from fipy_seg.geometries.chute import ChuteProblem, steady, transient
from fipy_seg.physics.kinematics import ChuteProfile
from fipy_seg.physics.percolation import LogRatioLaw, PercolationLaw, TabulatedLaw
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
    a = np.asarray(diameters, float)
    return np.minimum(a[:, None], a[None, :]) * np.log(a[:, None] / a[None, :])


def _fit_B_once(p: Profiles, diameters: NDArray) -> float:
    sel = core(p, diameters)
    wp = percolation_estimate(p)[:, sel]
    c = np.nan_to_num(p.c[:, sel])
    x = p.gammadot[sel] * (_pair_matrix(diameters) @ c)                   # (n, slabs)
    ok = (c >= MIN_CONCENTRATION) & np.isfinite(wp)
    weight = c[ok]
    return float(np.sum(weight * x[ok] * wp[ok]) / np.sum(weight * x[ok] ** 2))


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


def _fit_diffusion_once(p: Profiles, diameters: NDArray) -> float:
    sel = core(p, diameters)
    dbar = p.mean_diameter(diameters)[sel]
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

    def table_law(self, diameters: NDArray) -> TabulatedLaw | None:
        """The fitted S table as a law (None when not fitted)."""
        return None if self.table is None else TabulatedLaw(diameters, self.table)


def calibrate(p: Profiles, diameters: NDArray) -> Calibration:
    """Fit B, the S table (for at most 4 classes) and the diffusion coefficient."""
    B, B_err = _with_error(_fit_B_once, p, diameters)
    C, C_err = _with_error(_fit_diffusion_once, p, diameters)
    table = table_err = None
    if len(diameters) <= 4:
        table, table_err = _with_error(_fit_table_once, p, diameters)
    return Calibration(float(B), float(B_err), float(C), float(C_err), table, table_err)


def _dem_profile(p: Profiles, factor: NDArray) -> ChuteProfile:
    """A chute profile from the DEM's kinematics inside the layer: velocity u/u_s and a shear
    factor proportional to ``factor`` (gammadot, or gammadot / D), normalised to mean 1."""
    sel = p.inside
    zeta, u = p.zeta[sel], p.u[sel]
    f = np.maximum(np.nan_to_num(factor[sel]), 0.01 * np.nanmean(factor[sel]))
    f = f / np.trapezoid(f, zeta) * (zeta[-1] - zeta[0])
    us = float(np.interp(0.0, zeta, u))
    return ChuteProfile("dem", lambda z: np.interp(z, zeta, u) / us,
                        lambda z: np.interp(z, zeta, f))


def model_problem(p: Profiles, diameters: NDArray, law: PercolationLaw | None = None,
                  diffusion: NDArray | None = None, cells: int | None = None
                  ) -> tuple[ChuteProblem, dict[str, float]]:
    """The model's chute problem with the DEM's kinematics (module docstring).

    ``law`` defaults to B = 0.26; ``diffusion`` (per slab) to the DEM's D, depth-averaged
    over the layer (the paper's choice). Returns the problem (diameters in units of d0, the
    volume-weighted mean diameter, the mass constraint) and the numbers that went in: d0,
    Gamma, mean shear rate, mean D.
    """
    sel = p.inside
    c = np.nan_to_num(p.c[:, sel])
    fractions = c.mean(axis=1)
    fractions /= fractions.sum()
    d0 = float(np.asarray(diameters) @ fractions)
    if diffusion is None:
        d_mean = float(np.nanmean(p.D[sel]))
        factor = p.gammadot
    else:
        d_mean = float(np.nanmean(diffusion[sel]))
        with np.errstate(invalid="ignore", divide="ignore"):
            factor = p.gammadot * d_mean / diffusion
    prof = _dem_profile(p, factor)
    shear_mean = float(np.mean(np.maximum(np.nan_to_num(factor[sel]), 0)))
    gamma = d0 * shear_mean * p.delta / d_mean
    law = LogRatioLaw() if law is None else law
    if isinstance(law, LogRatioLaw):
        scaled = law
    else:                                             # a table in metres -> units of d0
        scaled = TabulatedLaw(np.asarray(law.diameters) / d0, np.asarray(law.table) / d0)
    problem = ChuteProblem(np.asarray(diameters) / d0, fractions, Gamma=gamma,
                           constraint="mass", cells=cells, profile=prof, law=scaled)
    return problem, {"d0": d0, "Gamma": gamma, "shear_rate": shear_mean, "D": d_mean}


def model_profile(p: Profiles, diameters: NDArray, law: PercolationLaw | None = None,
                  diffusion: NDArray | None = None, cells: int | None = None
                  ) -> tuple[ChuteResult, dict[str, float]]:
    """The model's steady profile for :func:`model_problem`, and the numbers that went
    in."""
    problem, info = model_problem(p, diameters, law, diffusion, cells)
    return steady(problem), info


def model_transient(p: Profiles, diameters: NDArray, law: PercolationLaw | None = None,
                    diffusion: NDArray | None = None, samples: int = 7) -> NDArray:
    """The model's profile averaged over the DEM's window, on the DEM's slabs (n, slabs),
    from the well-mixed state the DEM's flow starts in: :func:`model_problem` as a periodic
    chute in time (delta^2 / D per unit), sampled at ``samples`` times across the window.

    Where the layer's relaxation time delta^2 / (pi^2 D) is not short against the window's
    start, the DEM is not at a steady state, and this, not the steady profile, is what the
    model predicts for it."""
    problem, info = model_problem(p, diameters, law, diffusion)
    unit = p.delta ** 2 / info["D"]
    times = np.linspace(p.window[0], p.window[1], samples) / unit
    result = transient(problem, float(times[-1]), None, breakpoints=tuple(times[:-1]),
                       record=True, progress=False)
    at = np.isin(np.round(result.history_axis / times[-1], 9), np.round(times / times[-1], 9))
    mean = result.history[at].mean(axis=0)
    zeta = p.zeta[p.inside]
    return np.array([np.interp(zeta, result.z, row) for row in mean])


def on_dem_slabs(result: ChuteResult, p: Profiles) -> NDArray:
    """The model's concentrations at the DEM's slabs inside the layer (n, slabs)."""
    zeta = p.zeta[p.inside]
    return np.array([np.interp(zeta, result.z, row) for row in result.phi])


def distances(model: NDArray, p: Profiles, diameters: NDArray) -> dict[str, float]:
    """How far the model is from the DEM inside the layer: the L1 distance between
    distributions (max over depth of sum_i |c_i - c_i,DEM|), the RMS of c, the largest
    difference of the top- and bottom-half averages (eq. 3.10), and the RMS of the mean
    diameter [mm]."""
    sel = p.inside
    dem = np.nan_to_num(p.c[:, sel])
    zeta = p.zeta[sel]
    top, bottom = zeta > -0.5, zeta <= -0.5
    d = np.asarray(diameters)
    return {"L1_max": float(np.abs(model - dem).sum(axis=0).max()),
            "c_rms": float(np.sqrt(np.mean((model - dem) ** 2))),
            "top_half_max": float(np.abs(model[:, top].mean(1) - dem[:, top].mean(1)).max()),
            "bottom_half_max": float(np.abs(model[:, bottom].mean(1)
                                            - dem[:, bottom].mean(1)).max()),
            "mean_diameter_rms_mm": float(1e3 * np.sqrt(np.mean((d @ model - d @ dem) ** 2)))}
