"""The size-and-density model against a DEM chute of two species, with no fitting and
calibrated.

**The model chute** (:func:`model_problem`) is the size-only comparison's
(:func:`fipy_seg.dem.compare.model_problem`) with the species law: the steady chute profile,
mass constraint (eq. 3.9), of the DEM's two species (diameters in units of d0 = the small
diameter, the unit of Duan et al.'s S = d_s (A + B c_s)), at the layer's overall volume
fractions, with the DEM's own kinematics: the shear profile gammadot(z) measured across the
flowing layer as the shear factor (:func:`fipy_seg.dem.compare._dem_profile`, floored at
:data:`fipy_seg.dem.compare.FLOOR` of its mean where the base creeps), and

    Gamma = d0 <gammadot> delta / <D>,

<gammadot> and <D> the DEM's depth averages over the layer, delta its depth. S_ij(c) is
:class:`~fipy_seg.physics.species.SizeDensityLaw` with the pair coefficients of
Duan et al. (2021) (:class:`~fipy_seg.physics.species.Duan2021`).

**No fitting**: Duan et al.'s coefficients as published (heap flows).

**Calibrated** (:func:`calibrate`): one factor k on both of Duan's coefficients
(:class:`ScaledCoefficients`: A -> k A, B -> k B), fitted to minimise the L1 max against the
DEM. S -> k S leaves the no-segregation concentration c_l,eq = 1 + A/B where it is, and the
steady profile depends on Gamma S alone, so k is the same as a factor on Gamma (one on
1/D): the calibration fits how strongly the species separate, never which way.

The distance is the size-only comparison's (:func:`fipy_seg.dem.compare.distances`): the L1
distance between distributions, max over the layer's slabs of sum_i |c_i - c_i,DEM|.

Plain numpy and scipy: this module imports only the numpy chute solver and the DEM
comparison's helpers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from fipy_seg.dem import compare
from fipy_seg.dem.profiles import Profiles
from fipy_seg.geometries.chute import ChuteProblem, steady
from fipy_seg.physics.species import (
    Duan2021,
    PairCoefficients,
    SizeDensityLaw,
    SpeciesMixture,
)
from fipy_seg.results.result import ChuteResult

FACTOR_BOUNDS = (0.05, 20.0)
"""Range of the calibration factor k on Duan et al.'s coefficients."""

SCAN_POINTS = 25
"""Factors, evenly spaced in ln k over :data:`FACTOR_BOUNDS`, at which the L1 max is
evaluated before the bounded minimisation: L1 max(k) has plateaus (where one slab at the
base or the surface sets the max whatever k) on which a minimiser started from the whole
range can stop; the minimisation is bounded by the scan's neighbours of its best point."""

FACTOR_TOLERANCE = 1e-4
"""Absolute tolerance of the bounded minimisation in ln k (1e-4 relative in k)."""


@dataclass(frozen=True)
class ScaledCoefficients:
    """Pair coefficients ``base`` (Duan et al. 2021 by default) times one ``factor`` k:
    (A, B) -> (k A, k B), so S_ij(c) -> k S_ij(c); the fitted ranges are the base's.

    Parameters
    ----------
    base : PairCoefficients
        The coefficients scaled, e.g. :class:`~fipy_seg.physics.species.Duan2021`.
    factor : float
        k > 0 (finite).
    """

    base: PairCoefficients
    factor: float

    def __post_init__(self) -> None:
        k = float(self.factor)
        if not (np.isfinite(k) and k > 0):
            raise ValueError(f"factor must be a finite number > 0, got {self.factor!r}")
        object.__setattr__(self, "factor", k)

    @property
    def size_range(self) -> tuple[float, float]:
        """The base's fitted range of size ratios."""
        return self.base.size_range

    @property
    def density_range(self) -> tuple[float, float]:
        """The base's fitted range of density ratios."""
        return self.base.density_range

    def __call__(self, size_ratio: NDArray, density_ratio: NDArray) -> tuple[NDArray, NDArray]:
        a, b = self.base(size_ratio, density_ratio)
        return self.factor * np.asarray(a, float), self.factor * np.asarray(b, float)


def _species(p: Profiles, diameters: NDArray, densities: NDArray
             ) -> tuple[SpeciesMixture, float]:
    """The DEM's species at the layer's overall volume fractions (the mean over its slabs,
    :func:`fipy_seg.dem.compare.mixture`), diameters in units of d0 = the small diameter;
    and d0 [m]."""
    a = np.asarray(diameters, float)
    rho = np.asarray(densities, float)
    if a.size != 2 or rho.size != 2:
        raise ValueError(f"the species comparison is for two species, got {a.size} "
                         f"diameters and {rho.size} densities")
    fractions, _ = compare.mixture(p, a)
    d0 = float(a.min())
    return SpeciesMixture(a / d0, rho, fractions), d0


def model_problem(p: Profiles, diameters: NDArray, densities: NDArray,
                  coefficients: PairCoefficients | None = None, cells: int | None = None
                  ) -> tuple[ChuteProblem, dict[str, float]]:
    """The model's chute of the DEM's two species with the DEM's kinematics (module
    docstring); ``coefficients`` default to :class:`~fipy_seg.physics.species.Duan2021`.
    Returns the problem and the numbers that went in: d0 [m], Gamma, the layer's mean shear
    rate [1/s] and mean D [m^2/s]."""
    mix, d0 = _species(p, diameters, densities)
    law = SizeDensityLaw.from_mixture(mix, Duan2021() if coefficients is None
                                      else coefficients)
    sel = p.inside
    d_mean = float(np.nanmean(p.D[sel]))
    shear = float(np.mean(np.maximum(np.nan_to_num(p.gammadot[sel]), 0)))
    gamma = d0 * shear * p.delta / d_mean
    problem = ChuteProblem(mix, Gamma=gamma, constraint="mass", cells=cells,
                           profile=compare._dem_profile(p, p.gammadot), law=law)
    return problem, {"d0": d0, "Gamma": gamma, "shear_rate": shear, "D": d_mean}


def model_profile(p: Profiles, diameters: NDArray, densities: NDArray,
                  coefficients: PairCoefficients | None = None, cells: int | None = None
                  ) -> tuple[ChuteResult, dict[str, float]]:
    """The steady profile of :func:`model_problem`, and the numbers that went in."""
    problem, info = model_problem(p, diameters, densities, coefficients, cells)
    return steady(problem), info


def model_on_slabs(p: Profiles, diameters: NDArray, densities: NDArray,
                   coefficients: PairCoefficients | None = None) -> NDArray:
    """The model's concentrations at the DEM's slabs inside the layer (2, slabs)."""
    return compare.on_dem_slabs(model_profile(p, diameters, densities, coefficients)[0], p)


@dataclass(frozen=True)
class SpeciesCalibration:
    """The factor k on the base coefficients that minimises the L1 max against a DEM run.

    Attributes
    ----------
    factor : float
        The fitted k.
    L1_max : float
        The L1 max at ``factor``.
    at_bound : bool
        Whether k lies at an end of the range searched (within 1e-3 relative): the L1 max
        would fall further outside it.
    bounds : (float, float)
        The range searched.
    evaluations : int
        Model profiles solved (scan and minimisation).
    """

    factor: float
    L1_max: float
    at_bound: bool
    bounds: tuple[float, float]
    evaluations: int


def calibrate(p: Profiles, diameters: NDArray, densities: NDArray,
              base: PairCoefficients | None = None,
              bounds: tuple[float, float] = FACTOR_BOUNDS,
              scan: int = SCAN_POINTS) -> SpeciesCalibration:
    """The factor k on ``base`` (Duan et al. 2021 by default) that minimises the L1 max of
    the model against the DEM (:func:`fipy_seg.dem.compare.distances`): ``scan`` factors
    evenly spaced in ln k over ``bounds``, then scipy's bounded scalar minimisation in ln k
    between the scan's neighbours of its best point (:data:`SCAN_POINTS`)."""
    base = Duan2021() if base is None else base
    lo, hi = (float(b) for b in bounds)
    if not (0 < lo < hi and np.isfinite(hi)):
        raise ValueError(f"bounds must be 0 < low < high, finite, got {bounds!r}")
    a = np.asarray(diameters, float)
    calls = [0]

    def l1(log_k: float) -> float:
        calls[0] += 1
        model = model_on_slabs(p, a, densities, ScaledCoefficients(base, float(np.exp(log_k))))
        return compare.distances(model, p, a)["L1_max"]

    grid = np.linspace(np.log(lo), np.log(hi), max(int(scan), 3))
    values = np.array([l1(g) for g in grid])
    best = int(np.argmin(values))
    left, right = grid[max(best - 1, 0)], grid[min(best + 1, grid.size - 1)]
    result = minimize_scalar(l1, bounds=(left, right), method="bounded",
                             options={"xatol": FACTOR_TOLERANCE})
    log_k, value = (float(result.x), float(result.fun)) if result.fun <= values[best] \
        else (float(grid[best]), float(values[best]))
    k = float(np.exp(log_k))
    return SpeciesCalibration(k, value, bool(k < lo * 1.001 or k > hi / 1.001), (lo, hi),
                              calls[0])


def compare_species(p: Profiles, diameters: NDArray, densities: NDArray
                    ) -> tuple[dict[str, Any], dict[str, NDArray]]:
    """The model against the DEM with no fitting and calibrated: (summary entries
    ``model_no_fitting`` and ``model_calibrated``, each the numbers that went in, the
    coefficients and the distances of :func:`fipy_seg.dem.compare.distances`; the model's
    concentrations on the DEM's slabs inside the layer for the figure, by name)."""
    a = np.asarray(diameters, float)
    plain, info = model_profile(p, a, densities)
    plain = compare.on_dem_slabs(plain, p)
    cal = calibrate(p, a, densities)
    fitted = model_on_slabs(p, a, densities, ScaledCoefficients(Duan2021(), cal.factor))
    entries = {
        "model_no_fitting": {**info, "coefficients": "Duan et al. (2021)", "factor": 1.0,
                             **compare.distances(plain, p, a)},
        "model_calibrated": {**info, "coefficients": "k x Duan et al. (2021), k fitted to "
                                                     "the L1 max",
                             "factor": cal.factor, "factor_bounds": list(cal.bounds),
                             "factor_at_bound": cal.at_bound, "evaluations": cal.evaluations,
                             **compare.distances(fitted, p, a)}}
    models = {"no fitting (Duan et al. 2021)": plain,
              f"calibrated (k = {cal.factor:.3g} x Duan)": fitted}
    return entries, models
