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

**Both coefficients calibrated** (:func:`calibrate_pair`): the pair's A and B fitted
independently (:class:`FittedPair`), as B of either sign and the no-segregation
concentration c_l,eq = 1 + A/B, so that the fit also sets which way the species separate
at each concentration; it minimises the L1 max over the layer's core (the slabs more than
one large diameter from the base and the surface, :func:`fipy_seg.dem.compare.core`): within
a grain of the rough base and of the surface the slab concentrations hold the packing's
wall layering (the small grains settle into the base's hollows, where the large ones do not
reach), which no continuum concentration follows and which otherwise sets the whole fit.

The distance is the size-only comparison's (:func:`fipy_seg.dem.compare.distances`): the L1
distance between distributions, max over the layer's slabs of sum_i |c_i - c_i,DEM|, over
the whole layer (``L1_max``) and over its core (``L1_max_core``); every entry reports both.

Plain numpy and scipy: this module imports only the numpy chute solver and the DEM
comparison's helpers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize, minimize_scalar

from fipy_seg.base import checks as check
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

NO_SEGREGATION_RANGE = (-0.5, 1.5)
"""Range of the no-segregation concentration c_l,eq = 1 + A/B that :func:`calibrate_pair`
scans: inside (0, 1) the direction reverses there, outside it the pair separates one way at
every concentration (which way, with the sign of B), so with both signs of B scanned the
range holds both one-way laws and both kinds of reversal."""

PAIR_SCAN = (15, 17)
"""Points of :func:`calibrate_pair`'s scan, for each sign of B: strengths k = |B| / scale
evenly spaced in ln k over :data:`FACTOR_BOUNDS`, and no-segregation concentrations evenly
spaced over :data:`NO_SEGREGATION_RANGE`; the best point starts a Nelder-Mead search in
(ln k, c_l,eq) within those bounds, at its sign (the L1 max has plateaus and kinks, on
which a gradient search stops)."""

PAIR_STARTS = 4
"""Nelder-Mead searches :func:`calibrate_pair` runs, from the scan's best points: the L1 max
over (ln k, c_l,eq) has several basins (on the recorded `size` chute a search from the
best point alone stopped at 0.18 where another basin holds 0.12)."""

PAIR_TOLERANCE = 1e-4
"""Nelder-Mead's tolerance on (ln k, c_l,eq) and on the L1 max."""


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


@dataclass(frozen=True)
class FittedPair:
    """The coefficients (A, B) of Duan et al.'s bidisperse law given as numbers for one pair
    (a law fitted to one mixture: the same A and B whatever the ratios), so that
    S = d_s (A + B c_s) and c_l,eq = 1 + A/B.

    Parameters
    ----------
    A, B : float
        The pair's coefficients (dimensionless, finite).
    size_range, density_range : (float, float)
        The ratios the values hold for (those of the law they were fitted from).
    """

    A: float
    B: float
    size_range: tuple[float, float]
    density_range: tuple[float, float]

    def __post_init__(self) -> None:
        for name in ("A", "B"):
            value = float(getattr(self, name))
            if not np.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)

    @property
    def no_segregation_concentration(self) -> float:
        """1 + A/B (NaN where B = 0); outside [0, 1] the pair separates one way only."""
        return 1.0 + self.A / self.B if self.B != 0 else float("nan")

    def __call__(self, size_ratio: NDArray, density_ratio: NDArray) -> tuple[NDArray, NDArray]:
        shape = np.broadcast_shapes(np.shape(size_ratio), np.shape(density_ratio))
        return np.full(shape, self.A), np.full(shape, self.B)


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


@dataclass(frozen=True)
class PairCalibration:
    """Both coefficients of the pair fitted to a distance from the DEM (by default the L1
    max over the layer's core).

    Attributes
    ----------
    coefficients : FittedPair
        The fitted (A, B).
    factor : float
        The fitted B over the base law's at the pair's ratios (negative where the fit turns
        its sign; NaN where the base's B is 0).
    no_segregation_concentration : float
        The fitted c_l,eq = 1 + A/B.
    measure : str
        The distance minimised (a key of :func:`fipy_seg.dem.compare.distances`).
    distance : float
        Its value at the fit.
    at_bound : bool
        Whether the strength |B| / scale or c_l,eq lies at an end of the range scanned
        (within 1e-3 of it, in ln k or in c_l,eq).
    evaluations : int
        Model profiles solved (scan and search).
    """

    coefficients: FittedPair
    factor: float
    no_segregation_concentration: float
    measure: str
    distance: float
    at_bound: bool
    evaluations: int


def calibrate_pair(p: Profiles, diameters: NDArray, densities: NDArray,
                   base: PairCoefficients | None = None,
                   bounds: tuple[float, float] = FACTOR_BOUNDS,
                   no_segregation: tuple[float, float] = NO_SEGREGATION_RANGE,
                   scan: tuple[int, int] = PAIR_SCAN, measure: str = "L1_max_core"
                   ) -> PairCalibration:
    """Both of the pair's coefficients fitted to the DEM (module docstring), as B = +-k
    scale and A = B (c_l,eq - 1), with scale = max(|A_base|, |B_base|) of ``base`` (Duan et
    al. 2021 by default) at the pair's ratios: for each sign of B a scan of ``scan`` points
    over ln k in ``bounds`` and c_l,eq in ``no_segregation`` (:data:`PAIR_SCAN`), then
    Nelder-Mead within those bounds from the best :data:`PAIR_STARTS` points, minimising
    ``measure``, one of
    :func:`fipy_seg.dem.compare.distances`' numbers: by default the L1 max over the core
    (``L1_max_core``; ``"L1_max"``: over the whole layer); the best point found is the
    fit."""
    base = Duan2021() if base is None else base
    check.choice("measure", measure, ("L1_max_core", "L1_max"))
    lo, hi = (float(b) for b in bounds)
    if not (0 < lo < hi and np.isfinite(hi)):
        raise ValueError(f"bounds must be 0 < low < high, finite, got {bounds!r}")
    c_lo, c_hi = (float(c) for c in no_segregation)
    if not (np.isfinite(c_lo) and np.isfinite(c_hi) and c_lo < c_hi):
        raise ValueError(f"no_segregation must be (low, high) with low < high, finite, got "
                         f"{no_segregation!r}")
    a = np.asarray(diameters, float)
    mix, _ = _species(p, a, densities)
    # the pair's ratios, large over small, as the law orders them
    law = SizeDensityLaw.from_mixture(mix, base)
    a_base, b_base = (float(v) for v in base(law.size_ratios[0, 1], law.density_ratios[0, 1]))
    scale = max(abs(a_base), abs(b_base))
    if scale == 0:
        raise ValueError("the base law's A and B both vanish at this pair's ratios: they set "
                         "no scale for the calibrated coefficients")
    calls = [0]
    box = [(np.log(lo), np.log(hi)), (c_lo, c_hi)]

    def pair(x: NDArray, sign: float) -> FittedPair:
        b = sign * float(np.exp(x[0])) * scale
        return FittedPair(b * (float(x[1]) - 1.0), b, base.size_range, base.density_range)

    def l1(x: NDArray, sign: float) -> float:
        calls[0] += 1
        model = model_on_slabs(p, a, densities, pair(x, sign))
        return compare.distances(model, p, a)[measure]

    grid = [(sign, np.array([lk, ce])) for sign in (-1.0, 1.0)
            for lk in np.linspace(*box[0], max(int(scan[0]), 3))
            for ce in np.linspace(*box[1], max(int(scan[1]), 3))]
    values = [l1(x, sign) for sign, x in grid]
    best = (np.inf, 0.0, grid[0][1])
    for k in np.argsort(values)[:PAIR_STARTS]:
        sign, x = grid[k]
        result = minimize(l1, x, args=(sign,), method="Nelder-Mead", bounds=box,
                          options={"xatol": PAIR_TOLERANCE, "fatol": PAIR_TOLERANCE})
        found = ((result.fun, np.clip(result.x, [b[0] for b in box], [b[1] for b in box]))
                 if result.fun < values[k] else (values[k], x))
        if found[0] < best[0]:
            best = (found[0], sign, found[1])
    _, sign, x = best
    fitted = pair(x, sign)
    at_bound = bool(min(x[0] - box[0][0], box[0][1] - x[0]) < 1e-3
                    or min(x[1] - c_lo, c_hi - x[1]) < 1e-3)
    return PairCalibration(fitted, fitted.B / b_base if b_base else float("nan"),
                           fitted.no_segregation_concentration, measure, l1(x, sign),
                           at_bound, calls[0])


def compare_species(p: Profiles, diameters: NDArray, densities: NDArray
                    ) -> tuple[dict[str, Any], dict[str, NDArray]]:
    """The model against the DEM with no fitting and calibrated: both fits
    (:func:`calibrate`, :func:`calibrate_pair`), then :func:`species_models` at them."""
    a = np.asarray(diameters, float)
    return species_models(p, a, densities, calibrate(p, a, densities),
                          calibrate_pair(p, a, densities))


def species_models(p: Profiles, diameters: NDArray, densities: NDArray,
                   calibration: SpeciesCalibration, pair: PairCalibration
                   ) -> tuple[dict[str, Any], dict[str, NDArray]]:
    """The model against the DEM with no fitting and at the fits ``calibration`` and
    ``pair``: (summary entries ``model_no_fitting``, ``model_calibrated`` and
    ``model_calibrated_pair``, each the numbers that went in, the coefficients and the
    distances of :func:`fipy_seg.dem.compare.distances`; the model's concentrations on the
    DEM's slabs inside the layer for the figure, by name). Three model profiles: a record's
    fits can be checked against its profiles without fitting again."""
    a = np.asarray(diameters, float)
    plain, info = model_profile(p, a, densities)
    plain = compare.on_dem_slabs(plain, p)
    cal = calibration
    fitted = model_on_slabs(p, a, densities, ScaledCoefficients(Duan2021(), cal.factor))
    both = model_on_slabs(p, a, densities, pair.coefficients)
    entries = {
        "model_no_fitting": {**info, "coefficients": "Duan et al. (2021)", "factor": 1.0,
                             **compare.distances(plain, p, a)},
        "model_calibrated": {**info, "coefficients": "k x Duan et al. (2021), k fitted to "
                                                     "the L1 max",
                             "factor": cal.factor, "factor_bounds": list(cal.bounds),
                             "factor_at_bound": cal.at_bound, "evaluations": cal.evaluations,
                             **compare.distances(fitted, p, a)},
        "model_calibrated_pair": {**info, "coefficients": f"A and B fitted to {pair.measure}",
                                  "A": pair.coefficients.A, "B": pair.coefficients.B,
                                  "factor": pair.factor,
                                  "no_segregation_concentration":
                                      pair.no_segregation_concentration,
                                  "factor_bounds": list(FACTOR_BOUNDS),
                                  "no_segregation_bounds": list(NO_SEGREGATION_RANGE),
                                  "at_bound": pair.at_bound, "evaluations": pair.evaluations,
                                  **compare.distances(both, p, a)}}
    models = {"no fitting (Duan et al. 2021)": plain,
              f"calibrated (k = {cal.factor:.3g} x Duan)": fitted,
              f"A, B calibrated (c_l,eq = {pair.no_segregation_concentration:.3g})": both}
    return entries, models


def recorded_fits(entries: dict[str, Any]) -> tuple[SpeciesCalibration, PairCalibration]:
    """The fits of a record's ``size_and_density`` entries (:func:`species_models`'), for
    :func:`species_models` again."""
    k, pair = entries["model_calibrated"], entries["model_calibrated_pair"]
    base = Duan2021()
    fitted = FittedPair(pair["A"], pair["B"], base.size_range, base.density_range)
    return (SpeciesCalibration(k["factor"], k["L1_max"], k["factor_at_bound"],
                               tuple(k["factor_bounds"]), k["evaluations"]),
            PairCalibration(fitted, pair["factor"], fitted.no_segregation_concentration,
                            "L1_max_core", pair["L1_max_core"], pair["at_bound"],
                            pair["evaluations"]))
