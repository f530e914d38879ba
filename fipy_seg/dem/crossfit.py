"""Closures fitted depth by depth on one DEM run and judged on the runs they were not
fitted on.

**Depth by depth** (:func:`depth_profile`): in every slab of a run's flowing layer, the
lithostatic pressure p(z) from the measured packing fraction
(:meth:`~fipy_seg.dem.profiles.Profiles.pressure`), the inertial number
I(z) = gammadot dbar / sqrt(p / rho_s), B(z) from the flux balance fitted over the classes
of the slab (:func:`~fipy_seg.dem.compare.local_B`) and C(z) = D / (gammadot dbar^2).

**Closures** (:class:`ModelClosure`): a segregation closure of
:mod:`fipy_seg.physics.closures` and a diffusion closure, evaluated on the local state of
the run they are judged on. That state is the DEM's own kinematics (gammadot(z), p(z) from
phi(z)) with the mixture's mean diameter d0 where a law needs a diameter (I, D = C gammadot
d0^2): the model predicts the composition, so the state it sees may not contain the DEM's
measured one. Each closure is fitted in that same form, on one run:

* ``constant B``: eq. 2.3 with one B (:class:`~fipy_seg.physics.closures.ConstantB`), fitted
  over the sheared core as :func:`~fipy_seg.dem.compare.calibrate` fits it;
* ``B(I) table``: eq. 2.3 with B(I) (:class:`~fipy_seg.physics.closures.TabulatedB`,
  linear interpolation, clamped outside the table): B fitted in groups of slabs of equal
  count ordered by I, one group per largest grain diameter of the core's thickness;
* ``Trewhela p``: :class:`~fipy_seg.physics.closures.TrewhelaPressure` with E = 0, B and C
  fitted (C by a bounded search, B by linear least squares at each C). E is left out: its
  term follows the local concentration of each pair's larger class, which makes the pair
  structure of S vary with the local composition, and the chute model takes one S table
  times a factor of position;
* ``B(I) of the study``: :class:`~fipy_seg.physics.closures.TabulatedB` through the steady
  runs of the bidisperse study (``study.csv``: B and the core's I of each run), with their
  mean diffusion coefficient;
* ``paper``: B = 0.26 with the DEM's D of the run judged, depth-averaged (the paper's
  procedure), nothing fitted.

The fitted closures take D = C gammadot d0^2 (:class:`~fipy_seg.physics.closures.
ShearDiffusion`), C fitted on the same run. :class:`~fipy_seg.physics.closures.JingInertial`
is left out: its S does not factorise into one table times a factor of position (its drag
depends on I and the size ratio together, and its gravity term, rho g (f_g(R) phi - 1),
changes sign with phi(z));
:func:`excluded` measures by how much on each run.

**Cross table** (:func:`cross_table`): every closure fitted on every run and evaluated on
every run, l1_max (the steady model, :func:`~fipy_seg.dem.compare.model_profile`) and
l1_max_transient (from well mixed over the DEM's window,
:func:`~fipy_seg.dem.compare.model_transient`); an entry is a prediction when the closure
was not fitted on the run it is judged on. :func:`ranking` orders the closures by their mean
L1 over their predictions.

Entry point, from recorded runs (their ``profiles.npz``, ``summary.json`` and
``run/setup.json``; no DEM is run)::

    python -m fipy_seg.dem.crossfit validation/dem validation/dem/paper \\
        validation/dem/paper/friction_0.2 --study validation/dem/study/study.csv

prints the table and writes ``closures.json`` and ``closures.png`` beside the first run.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import uniform_filter1d
from scipy.optimize import minimize_scalar

from fipy_seg.base.atomic import atomic_path
from fipy_seg.dem import compare
from fipy_seg.dem.deck import ChuteSetup
from fipy_seg.dem.profiles import Profiles
from fipy_seg.physics.closures import (
    ConstantB,
    JingInertial,
    LocalState,
    SegregationClosure,
    ShearDiffusion,
    TabulatedB,
    TrewhelaPressure,
)
from fipy_seg.physics.percolation import PercolationWarning

GRAVITY = 9.81
"""g [m/s^2]."""

TREWHELA_C_RANGE = (1e-3, 1e2)
"""Bounds of the search for Trewhela's C (its published value 0.2712 lies inside)."""

TARGET_L1 = 0.3
"""L1 max a closure should reach on a run it was not fitted on."""


# ---------------------------------------------------------------------------------------------
# A recorded run and its local state


@dataclass
class Run:
    """A measured DEM run: its profiles, mixture, material and the local state the model
    chute sees (module docstring).

    Attributes
    ----------
    name : str
        The run's folder as given (a label in tables).
    profiles : Profiles
    diameters : ndarray (n,)
        Class diameters [m].
    density : float
        Grain density rho_s [kg/m^3].
    angle : float
        Chute inclination [degrees].
    description : str
        Grains, mixture, angle, friction and window, for tables.
    fractions : ndarray (n,)
        The layer's overall volume fractions.
    d0 : float
        Their mean diameter [m].
    state : LocalState
        gammadot, p, I (with d0), dp/dz at the slabs inside the layer.
    """

    name: str
    profiles: Profiles
    diameters: NDArray
    density: float
    angle: float
    description: str
    fractions: NDArray = field(init=False)
    d0: float = field(init=False)
    state: LocalState = field(init=False)

    def __post_init__(self) -> None:
        p = self.profiles
        self.fractions, self.d0 = compare.mixture(p, self.diameters)
        sel = p.inside
        gravity = GRAVITY * np.cos(np.radians(self.angle))
        self.state = LocalState(
            shear_rate=np.abs(np.nan_to_num(p.gammadot[sel])),
            pressure=self.pressure[sel],
            inertial_number=np.nan_to_num(p.inertial_number(
                self.diameters, self.density, self.angle, self.d0)[sel]),
            pressure_gradient=-self.density * gravity * np.nan_to_num(p.phi[sel]),
            density=self.density, gravity=gravity)

    @property
    def pressure(self) -> NDArray:
        """p(z) [Pa] at every slab."""
        return self.profiles.pressure(self.density, self.angle, GRAVITY)

    @classmethod
    def from_setup(cls, name: str, setup: ChuteSetup, profiles: Profiles) -> "Run":
        """A run from its set-up and measured profiles."""
        t0, t1 = profiles.window
        a = setup.classes.diameters * 1e3
        mixture = (f"{setup.n} classes {a.min():.3g}-{a.max():.3g} mm" if setup.n > 3 else
                   "/".join(f"{d:.3g}" for d in a) + " mm")
        walls = (f", sidewalls (friction {setup.sidewall_friction:g})"
                 if setup.sidewall_friction is not None else "")
        description = (f"{setup.particles} grains, {mixture}, {setup.angle:g} deg, "
                       f"{setup.depth * 1e3:g} mm deep, friction {setup.friction:g}{walls}, "
                       f"{setup.base} base, averaged {t0:g}-{t1:g} s")
        return cls(name, profiles, setup.classes.diameters, setup.bulk_density, setup.angle,
                   description)

    @classmethod
    def load(cls, folder: str | Path) -> "Run":
        """A recorded run from its folder: ``profiles.npz``, ``run/setup.json`` and
        ``summary.json`` (for the frames averaged); named by the folder as given."""
        folder = Path(folder)
        summary = json.loads((folder / "summary.json").read_text())
        setup = ChuteSetup.from_dict(json.loads((folder / "run" / "setup.json").read_text())
                                     ["setup"])
        with np.load(folder / "profiles.npz") as data:
            profiles = Profiles.from_arrays(data, frames=summary["frames_averaged"])
        return cls.from_setup(str(folder), setup, profiles)

    def on_slabs(self, inside: NDArray) -> NDArray:
        """Values given at the slabs inside the layer, on every slab (NaN outside)."""
        out = np.full(self.profiles.z.size, np.nan)
        out[self.profiles.inside] = inside
        return out

    def core(self) -> NDArray:
        """The sheared core (:func:`~fipy_seg.dem.compare.core`) among the slabs inside."""
        return compare.core(self.profiles, self.diameters)[self.profiles.inside]


# ---------------------------------------------------------------------------------------------
# Depth by depth


@dataclass(frozen=True)
class DepthProfile:
    """The local state and closures of a run, slab by slab inside its layer, and B pooled
    over bands one largest diameter thick (steadier than one slab).

    Attributes
    ----------
    zeta, z : ndarray
        z/delta (-1 base, 0 surface) and height [m] of the slabs.
    pressure : ndarray
        Lithostatic pressure [Pa].
    shear_rate : ndarray
        |gammadot| [1/s].
    mean_diameter : ndarray
        Local mean diameter dbar [m].
    inertial_number, inertial_number_d0 : ndarray
        I with the local dbar, and with the mixture's d0 (what the model's closures see).
    B : ndarray
        Eq. 2.3's B fitted over the classes of each slab (NaN where none qualifies).
    C : ndarray
        D / (gammadot dbar^2).
    band_zeta, band_B, band_inertial_d0, band_pressure : ndarray
        Band centres, B fitted over each band's slabs, their mean I (with d0) and p [Pa].
    """

    zeta: NDArray
    z: NDArray
    pressure: NDArray
    shear_rate: NDArray
    mean_diameter: NDArray
    inertial_number: NDArray
    inertial_number_d0: NDArray
    B: NDArray
    C: NDArray
    band_zeta: NDArray
    band_B: NDArray
    band_inertial_d0: NDArray
    band_pressure: NDArray

    def to_json(self) -> dict[str, list[float | None]]:
        """The arrays under names that carry their units (NaN as null)."""
        names = {"zeta": "zeta", "z_m": "z", "pressure_Pa": "pressure",
                 "shear_rate_1_s": "shear_rate", "mean_diameter_m": "mean_diameter",
                 "inertial_number": "inertial_number",
                 "inertial_number_d0": "inertial_number_d0", "B": "B", "C": "C",
                 "band_zeta": "band_zeta", "band_B": "band_B",
                 "band_inertial_number_d0": "band_inertial_d0",
                 "band_pressure_Pa": "band_pressure"}
        return {key: [None if not np.isfinite(v) else float(v) for v in getattr(self, attr)]
                for key, attr in names.items()}


def depth_profile(run: Run) -> DepthProfile:
    """B(z), I(z), p(z), C(z) of a run (module docstring)."""
    p, a = run.profiles, run.diameters
    sel = p.inside
    slabs = np.nonzero(sel)[0]
    one = [np.arange(p.z.size) == k for k in slabs]
    bands = int(max(1, np.floor(p.delta / a.max())))
    edges = np.linspace(p.bottom, p.top, bands + 1)
    groups = [sel & (p.z >= lo) & (p.z < hi) for lo, hi in zip(edges[:-1], edges[1:])]
    groups = [g for g in groups if g.any()]
    inertial_d0 = p.inertial_number(a, run.density, run.angle, run.d0)
    pressure = run.pressure
    return DepthProfile(
        zeta=p.zeta[sel], z=p.z[sel], pressure=pressure[sel],
        shear_rate=np.abs(p.gammadot[sel]), mean_diameter=p.mean_diameter(a)[sel],
        inertial_number=p.inertial_number(a, run.density, run.angle)[sel],
        inertial_number_d0=inertial_d0[sel], B=compare.local_B(p, a, one),
        C=p.shear_coefficient(a)[sel],
        band_zeta=np.array([p.zeta[g].mean() for g in groups]),
        band_B=compare.local_B(p, a, groups),
        band_inertial_d0=np.array([inertial_d0[g].mean() for g in groups]),
        band_pressure=np.array([pressure[g].mean() for g in groups]))


# ---------------------------------------------------------------------------------------------
# Closures and their fits


@dataclass(frozen=True)
class ModelClosure:
    """A segregation and a diffusion closure for the model chute, and where they come from.

    Attributes
    ----------
    name : str
        The closure's family (module docstring).
    segregation : SegregationClosure
    diffusion : ShearDiffusion or None
        None: the DEM's D of the run judged, depth-averaged (the paper's choice).
    fitted_on : str
        The run (or study) its coefficients were fitted on; "none" for the paper's.
    coefficients : dict
        The fitted numbers, for tables.
    runs : tuple of str
        The folders of the runs its coefficients were fitted on (none for the paper's).
    """

    name: str
    segregation: SegregationClosure
    diffusion: ShearDiffusion | None
    fitted_on: str
    coefficients: dict[str, Any]
    runs: tuple[str, ...] = ()

    def fitted_to(self, run: Run) -> bool:
        """Whether ``run`` is one it was fitted on (folders compared as resolved paths, so
        a relative and an absolute name of one run agree): judged on it, it predicts
        nothing."""
        here = Path(run.name).resolve()
        return any(Path(r).resolve() == here for r in self.runs)

    def evaluate(self, run: Run) -> dict[str, Any]:
        """The model with this closure against ``run``: ``l1_max`` (steady),
        ``l1_max_transient`` (from well mixed over the window), the same over the core
        (``l1_max_core``, ``l1_max_core_transient``), the other distances of
        :func:`~fipy_seg.dem.compare.distances` under ``steady`` and ``transient``, the
        layer-mean B where the closure is of eq. 2.3's form (``B_mean``), and the share
        of the flowing slabs outside the closure's fitted range of I."""
        p, a = run.profiles, run.diameters
        law, b = compare.position_factor(self.segregation, run.state, a, run.fractions)
        segregation = run.on_slabs(b)
        diffusion = None
        if self.diffusion is not None:
            c = np.broadcast_to(run.fractions[:, None], (a.size,) + run.state.shape)
            diffusion = run.on_slabs(self.diffusion.value(run.state, c, a))
        result, _ = compare.model_profile(p, a, law, diffusion, segregation)
        steady = compare.distances(compare.on_dem_slabs(result, p), p, a)
        transient = compare.distances(compare.model_transient(p, a, law, diffusion,
                                                              segregation), p, a)
        return {"l1_max": steady["L1_max"], "l1_max_transient": transient["L1_max"],
                "l1_max_core": steady["L1_max_core"],
                "l1_max_core_transient": transient["L1_max_core"],
                "B_mean": getattr(law, "B", None), "outside_fit_range": _outside(self, run),
                "steady": steady, "transient": transient}


def _outside(closure: ModelClosure, run: Run) -> float:
    """Share of the flowing slabs whose I lies outside the closure's fitted range."""
    bounds = closure.segregation.fit_range.inertial_number
    flowing = run.state.shear_rate > 0
    if bounds is None or not flowing.any():
        return 0.0
    inertial = run.state.inertial_number[flowing]
    return float(np.mean((inertial < bounds[0]) | (inertial > bounds[1])))


def _diffusion(run: Run) -> ShearDiffusion:
    return ShearDiffusion(compare.fit_diffusion(run.profiles, run.diameters, run.d0))


def paper_closure() -> ModelClosure:
    """B = 0.26 with the DEM's own D(z) (the paper's procedure; nothing fitted)."""
    return ModelClosure("paper (B = 0.26, the DEM's D)", ConstantB(0.26), None, "none",
                        {"B": 0.26})


def fit_constant(run: Run) -> ModelClosure:
    """One B over the core, and C of D = C gammadot d0^2."""
    B = float(compare.local_B(run.profiles, run.diameters,
                              [compare.core(run.profiles, run.diameters)])[0])
    diffusion = _diffusion(run)
    return ModelClosure("constant B", ConstantB(B), diffusion, run.name,
                        {"B": B, "D_coefficient": diffusion.C}, runs=(run.name,))


def fit_tabulated(run: Run) -> ModelClosure:
    """B(I) in groups of core slabs ordered by I (module docstring), negative B clipped to
    0 (the law's B >= 0), and C of D = C gammadot d0^2."""
    p, a = run.profiles, run.diameters
    slabs = np.nonzero(compare.core(p, a))[0]
    inertial = p.inertial_number(a, run.density, run.angle, run.d0)
    groups = max(2, round((p.z[slabs[-1]] - p.z[slabs[0]]) / a.max()))
    ordered = np.array_split(slabs[np.argsort(inertial[slabs])], groups)
    masks = [np.isin(np.arange(p.z.size), g) for g in ordered]
    table_i = np.array([inertial[g].mean() for g in ordered])
    table_b = np.maximum(compare.local_B(p, a, masks), 0.0)
    diffusion = _diffusion(run)
    return ModelClosure("B(I) table", TabulatedB(table_i, table_b, interpolation="linear"),
                        diffusion, run.name,
                        {"I": table_i.tolist(), "B": table_b.tolist(),
                         "D_coefficient": diffusion.C}, runs=(run.name,))


def fit_trewhela(run: Run) -> ModelClosure:
    """B and C of :class:`~fipy_seg.physics.closures.TrewhelaPressure` (E = 0) over the
    core, at the grain density, and C of D = C gammadot d0^2."""
    core = run.core()
    c = np.broadcast_to(run.fractions[:, None], (run.diameters.size,) + run.state.shape)
    sel = compare.core(run.profiles, run.diameters)

    def fit(log_c: float) -> tuple[float, float]:
        law = TrewhelaPressure(run.density, B=1.0, C=10.0 ** log_c, E=0.0)
        pairs = law.s_matrix(run.state, run.diameters, c, warn=False)[..., core]
        return compare.percolation_fit(run.profiles, pairs, sel)

    best = minimize_scalar(lambda x: fit(x)[1], bounds=np.log10(TREWHELA_C_RANGE),
                           method="bounded", options={"xatol": 1e-4})
    B, C = fit(best.x)[0], float(10.0 ** best.x)
    diffusion = _diffusion(run)
    return ModelClosure("Trewhela p (E = 0)", TrewhelaPressure(run.density, B=B, C=C, E=0.0),
                        diffusion, run.name,
                        {"B": B, "C": C, "E": 0.0, "density": run.density,
                         "D_coefficient": diffusion.C}, runs=(run.name,))


def study_closure(path: str | Path) -> ModelClosure:
    """B(I) through the steady runs of the bidisperse study (``study.csv``: B and the
    core's I of each run), with their mean diffusion coefficient."""
    with open(path, newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["steady"] == "True"]
    rows.sort(key=lambda r: float(r["inertial_number"]))
    table_i = [float(r["inertial_number"]) for r in rows]
    table_b = [float(r["B"]) for r in rows]
    C = float(np.mean([float(r["D_coefficient"]) for r in rows]))
    runs = ", ".join(r["run"] for r in rows)
    return ModelClosure("B(I) of the study", TabulatedB(table_i, table_b,
                                                        interpolation="linear"),
                        ShearDiffusion(C), f"{Path(path).parent} (steady runs {runs})",
                        {"I": table_i, "B": table_b, "D_coefficient": C},
                        runs=tuple(str(Path(path).parent / r["run"]) for r in rows))


def closure_from_record(record: dict[str, Any], density: float) -> ModelClosure:
    """A fitted closure back from its record (a :data:`~fipy_seg.dem.presets.
    RECORDED_CLOSURES` entry, or one of ``closures.json``'s ``closures``): ``closure`` its
    family, ``fitted_on``, the coefficients and ``D_coefficient``; ``density`` [kg/m^3] for a
    pressure law recorded without one."""
    family = record["closure"]
    if family == "constant B":
        law = ConstantB(record["B"])
    elif family in ("B(I) table", "B(I) of the study"):
        law = TabulatedB(record["I"], record["B"], interpolation="linear")
    elif family == "Trewhela p (E = 0)":
        law = TrewhelaPressure(record.get("density", density), B=record["B"], C=record["C"],
                               E=0.0)
    else:
        raise ValueError(f"no fitted closure family {family!r}")
    coefficients = {k: v for k, v in record.items()
                    if k not in ("closure", "fitted_on", "runs")}
    return ModelClosure(family, law, ShearDiffusion(record["D_coefficient"]),
                        record["fitted_on"], coefficients,
                        runs=tuple(record.get("runs", [record["fitted_on"]])))


FAMILIES: dict[str, Callable[[Run], ModelClosure]] = {
    "constant B": fit_constant, "B(I) table": fit_tabulated,
    "Trewhela p (E = 0)": fit_trewhela}
"""The closures fitted on one run, by family."""


def excluded(runs: Sequence[Run]) -> list[dict[str, Any]]:
    """The laws of :mod:`fipy_seg.physics.closures` left out of the cross table, and why:
    :class:`~fipy_seg.physics.closures.JingInertial` (published coefficients, no
    shear-gradient term) does not factorise into one S table times a factor of position on
    these layers (:func:`~fipy_seg.dem.compare.position_factor`'s message per run)."""
    law = JingInertial(kinematic=0.0)
    reasons = {}
    for run in runs:
        try:
            compare.position_factor(law, run.state, run.diameters, run.fractions)
            reasons[run.name] = "factorises"
        except ValueError as err:
            reasons[run.name] = str(err)
    return [{"closure": "JingInertial (published coefficients, f_k = 0)", "runs": reasons}]


def references(run: Run) -> dict[str, float]:
    """What the L1 max of a run means: the relaxation time delta^2 / (pi^2 D) of its layer
    [s] against its window, the L1 max of the well-mixed state (no segregation at all), and
    the L1 max between the DEM's profile and its own running mean over d0 (the part of any
    model's L1 that the slab-to-slab noise of the DEM makes)."""
    p, a = run.profiles, run.diameters
    dem = np.nan_to_num(p.c[:, p.inside])
    mixed = np.repeat(run.fractions[:, None], dem.shape[1], axis=1)
    smooth = uniform_filter1d(dem, max(1, round(run.d0 / p.dz)), axis=1, mode="nearest")
    diffusivity = float(np.nanmean(p.D[p.inside]))
    return {"relaxation_time_s": p.delta**2 / (np.pi**2 * diffusivity),
            "window_s": list(p.window),
            "well_mixed_l1_max": compare.distances(mixed, p, a)["L1_max"],
            "smoothed_l1_max": float(np.abs(smooth - dem).sum(axis=0).max())}


# ---------------------------------------------------------------------------------------------
# The cross table


def fitted_closures(runs: Sequence[Run], study: str | Path | None = None
                    ) -> list[ModelClosure]:
    """The paper's closure, every family fitted on every run, and the study's B(I)."""
    out = [paper_closure()]
    out += [fit(run) for fit in FAMILIES.values() for run in runs]
    if study is not None:
        out.append(study_closure(study))
    return out


def cross_table(runs: Sequence[Run], closures: Sequence[ModelClosure]
                ) -> list[dict[str, Any]]:
    """Every closure against every run: one row each with the closure's name, the run it
    was fitted on, the run judged, whether that is a prediction (fitted elsewhere), and
    :meth:`ModelClosure.evaluate`'s numbers."""
    rows = []
    with warnings.catch_warnings():
        # the size-ratio warnings of eq. 2.3 repeat for every run; the I ranges are counted
        warnings.simplefilter("ignore", PercolationWarning)
        for closure in closures:
            for run in runs:
                rows.append({"closure": closure.name, "fitted_on": closure.fitted_on,
                             "evaluated_on": run.name,
                             "prediction": not closure.fitted_to(run),
                             **closure.evaluate(run)})
    return rows


def ranking(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per closure family with predictions, over them: the mean and the largest l1_max and
    l1_max_transient, and the best single prediction; ordered by the mean of
    l1_max_transient (the layers are not at steady state: docs/dem.md)."""
    out = []
    for name in dict.fromkeys(r["closure"] for r in rows):
        mine = [r for r in rows if r["closure"] == name and r["prediction"]]
        if not mine:
            continue
        steady = np.array([r["l1_max"] for r in mine])
        developing = np.array([r["l1_max_transient"] for r in mine])
        best = mine[int(np.argmin(developing))]
        out.append({"closure": name, "predictions": len(mine),
                    "l1_max_mean": float(steady.mean()), "l1_max_worst": float(steady.max()),
                    "l1_max_transient_mean": float(developing.mean()),
                    "l1_max_transient_worst": float(developing.max()),
                    "best_prediction": {k: best[k] for k in ("fitted_on", "evaluated_on",
                                                             "l1_max", "l1_max_transient")},
                    "target_met": bool(min(steady.min(), developing.min()) <= TARGET_L1)})
    return sorted(out, key=lambda r: r["l1_max_transient_mean"])


def format_table(rows: Sequence[dict[str, Any]], runs: Sequence[str]) -> str:
    """The cross table as text: one line per closure and run fitted on, one column per run
    judged, ``steady / transient`` L1 max, ``*`` where not a prediction."""
    width = max(len(f"{r['closure']} [{r['fitted_on']}]") for r in rows)
    head = " | ".join(f"{run:>24}" for run in runs)
    lines = [f"{'closure [fitted on]':<{width}} | {head}"]
    for key in dict.fromkeys((r["closure"], r["fitted_on"]) for r in rows):
        cells = {r["evaluated_on"]: r for r in rows if (r["closure"], r["fitted_on"]) == key}
        text = []
        for run in runs:
            r = cells[run]
            mark = " " if r["prediction"] else "*"
            text.append(f"{r['l1_max']:>10.3f} / {r['l1_max_transient']:.3f}{mark:>6}")
        lines.append(f"{f'{key[0]} [{key[1]}]':<{width}} | " + " | ".join(text))
    return "\n".join(lines)


def json_value(value: Any) -> Any:
    """A numpy array or scalar as a JSON value (``json.dumps(..., default=json_value)``)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(f"not JSON: {type(value).__name__}")


def crossfit(folders: Sequence[str | Path], study: str | Path | None = None,
             out: str | Path | None = None, figure: str | Path | None = None
             ) -> dict[str, Any]:
    """Load the runs, measure them depth by depth, fit every closure on every run, judge
    each on every run; write the record to ``out`` (JSON) and the figure to ``figure``
    (:func:`~fipy_seg.dem.figures.closures_figure`) where given. Returns the record: the
    runs (description, mixture, :func:`references`, depth by depth), the closures and their
    coefficients, the laws left out, the cross table, the ranking, and the target."""
    runs = [Run.load(f) for f in folders]
    closures = fitted_closures(runs, study)
    rows = cross_table(runs, closures)
    depth = {run.name: depth_profile(run) for run in runs}
    record = {
        "runs": {run.name: {"description": run.description, "diameters_m": run.diameters,
                            "fractions": run.fractions, "d0_m": run.d0,
                            "density_kg_m3": run.density,
                            "gravity_normal_m_s2": run.state.gravity, **references(run),
                            "depth_by_depth": depth[run.name].to_json()}
                 for run in runs},
        "closures": [{"closure": c.name, "fitted_on": c.fitted_on, **c.coefficients}
                     for c in closures],
        "excluded": excluded(runs),
        "cross_table": rows,
        "ranking": ranking(rows),
        "target_l1_max": TARGET_L1,
    }
    if out is not None:
        with atomic_path(out) as tmp:
            Path(tmp).write_text(json.dumps(record, indent=1, default=json_value))
    if figure is not None:
        from fipy_seg.dem.figures import closures_figure      # matplotlib only to draw

        closures_figure(json.loads(json.dumps(record, default=json_value)), figure)  # as written
    return record


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m fipy_seg.dem.crossfit RUN [RUN ...]`` (module docstring)."""
    parser = argparse.ArgumentParser(prog="python -m fipy_seg.dem.crossfit",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", help="recorded run folders (profiles.npz, "
                                                "summary.json, run/setup.json)")
    parser.add_argument("--study", help="study.csv of the bidisperse study")
    parser.add_argument("--out", help="the JSON record (default: closures.json beside the "
                                      "first run)")
    parser.add_argument("--figure", help="the figure (default: closures.png beside the "
                                         "first run)")
    args = parser.parse_args(argv)
    first = Path(args.runs[0])
    record = crossfit(args.runs, args.study, args.out or first / "closures.json",
                      args.figure or first / "closures.png")
    print(format_table(record["cross_table"], list(record["runs"])))
    print()
    for r in record["ranking"]:
        best = r["best_prediction"]
        print(f"{r['closure']:<32} mean over {r['predictions']} predictions: steady "
              f"{r['l1_max_mean']:.3f}, from well mixed {r['l1_max_transient_mean']:.3f}; "
              f"best {best['l1_max']:.3f} / {best['l1_max_transient']:.3f} "
              f"({best['fitted_on']} -> {best['evaluated_on']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
