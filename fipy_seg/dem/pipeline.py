"""One command from a DEM set-up to the model comparison: run, measure, compare, write.

:func:`run_pipeline` runs (or resumes) a periodic-chute DEM in ``<out>/run``, measures its
profiles over the averaging window (:mod:`fipy_seg.dem.profiles`), compares the model with no
fitting and after calibration (:mod:`fipy_seg.dem.compare`), and writes

* ``<out>/profiles.npz``: z, c (n, nz), phi, u, gammadot, D, drift (n, nz), w, zeta (-1 at
  the base, 0 at the surface), the layer's base and surface, the window, the diameters;
* ``<out>/summary.json``: engine and version, ``grains``, flow time and ``window_s``,
  steadiness, the measured kinematics (``surface_velocity_m_s``, ``shear_rate_1_s`` the
  layer's mean, ``diffusivity_m2_s`` depth-averaged, and more under ``kinematics``), fitted
  B and D coefficient with standard errors, the S table, the model-vs-DEM distances before
  and after calibration, ``closures``: each closure's ``l1_max`` against this run with
  the run it was fitted on (:func:`closures_table`), and ``depth_by_depth``: p(z) [Pa],
  I(z), B(z), C(z) slab by slab (:func:`~fipy_seg.dem.crossfit.depth_profile`);
* ``<out>/compare.png``: the paper's figure 3 for this run (concentrations against depth,
  top- and bottom-half averages, the mean diameter against depth) and the calibration.

For a mixture whose classes differ in density (two species) the summary holds, besides the
measured kinematics, ``size_and_density`` (:func:`species_comparison`): the large species'
share of the top and bottom halves, the direction Duan et al.'s (2021) no-segregation condition
predicts, and the model chute of the two species against the DEM with no fitting and with
one factor on Duan's coefficients fitted (:mod:`fipy_seg.dem.species_compare`); the figure
is :func:`~fipy_seg.dem.figures.species_figure`.

The DEM's raw data (frames, restarts) stay in ``<out>/run``; what a validation record keeps
is the rest plus ``run/setup.json`` and ``run/decks``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from fipy_seg.base.atomic import atomic_path
from fipy_seg.base.versions import versions
from fipy_seg.dem import compare
from fipy_seg.dem.crossfit import (
    Run,
    closure_from_record,
    depth_profile,
    fit_constant,
    json_value,
    paper_closure,
)
from fipy_seg.dem.deck import ChuteSetup
from fipy_seg.dem.engine import open_run, run_chute
from fipy_seg.dem.profiles import Profiles, measure

STOPPED = 0.01
"""Surface speed [m/s] below which a chute counts as at rest."""

ON_THE_LINE = 0.02
"""Distance of the large species' share from the no-segregation concentration below which
a size-and-density run counts as on the line (no direction predicted): the size of the
differences between a recorded run's measured share of the layer and the share it was set
up with (0.514, 0.496, 0.497 for 0.5 in validation/dem/density)."""


def _surface_speed(setup: ChuteSetup, profiles: Profiles) -> float:
    """The layer's surface speed [m/s]; ``RuntimeError`` if the layer did not flow over the
    window (a chute below its flow threshold comes to rest: nothing shears, nothing
    segregates)."""
    surface = float(np.interp(profiles.top, profiles.z, profiles.u))
    if not (np.isfinite(surface) and surface > STOPPED
            and np.isfinite(profiles.gammadot[profiles.inside]).any()):
        raise RuntimeError(f"the layer did not flow over the window (surface speed "
                           f"{surface:.2g} m/s): at {setup.angle:g} degrees this chute is "
                           f"below its flow threshold; raise the angle")
    return surface


def _measured(setup: ChuteSetup, profiles: Profiles, surface: float) -> dict[str, Any]:
    """What the DEM measured, whatever the mixture: kinematics, D, relaxation time, the
    layer, the steadiness over the window."""
    inside = profiles.inside
    d_mean = float(np.nanmean(profiles.D[inside]))
    return {
        "surface_velocity_m_s": surface,
        "shear_rate_1_s": float(np.nanmean(profiles.gammadot[inside])),
        "diffusivity_m2_s": d_mean,
        "relaxation_time_s": profiles.delta ** 2 / (np.pi ** 2 * d_mean),
        "layer": {"bottom_m": profiles.bottom, "top_m": profiles.top,
                  "depth_m": profiles.delta},
        "steadiness": profiles.steadiness}


def _core_state(setup: ChuteSetup, profiles: Profiles) -> dict[str, float]:
    """The packing fraction and the median inertial number of the sheared core."""
    a = setup.classes.diameters
    sel = compare.core(profiles, a)
    inertial = profiles.inertial_number(a, setup.class_densities, setup.angle)
    return {"core_packing_fraction": float(np.mean(profiles.phi[sel])),
            "inertial_number_core": float(np.median(inertial[sel]))}


def species_comparison(setup: ChuteSetup, profiles: Profiles
                       ) -> tuple[dict[str, Any], dict[str, Any]]:
    """What a bidisperse size-and-density run shows, against Duan et al. (2021): (summary
    entries, model profiles on the DEM's slabs for the figure).

    The entries: :func:`species_shares`, and the models, the steady chute of the two
    species with the DEM's kinematics (:func:`fipy_seg.dem.species_compare.compare_species`):
    ``model_no_fitting`` (Duan's coefficients), ``model_calibrated`` (one factor k on both,
    fitted to the L1 max) and ``model_calibrated_pair`` (A and B fitted to the L1 max over
    the core), each with its ``L1_max``, ``L1_max_core`` and the numbers that went in.
    ``RuntimeError`` if the layer did not flow over the window.
    """
    from fipy_seg.dem.species_compare import compare_species

    entries = species_shares(setup, profiles)
    models, arrays = compare_species(profiles, setup.classes.diameters, setup.class_densities)
    entries["size_and_density"].update(models)
    return entries, arrays


def species_shares(setup: ChuteSetup, profiles: Profiles) -> dict[str, Any]:
    """The measured part of :func:`species_comparison`'s entries: kinematics, and under
    ``size_and_density`` the ratios, the large species' shares of the layer and of its top
    and bottom halves, the direction measured and the direction the no-segregation
    condition of Duan et al. (2021) predicts."""
    from fipy_seg.physics.species import no_segregation_concentration

    if setup.n != 2:
        raise ValueError(f"the size-and-density analysis is for two species, got {setup.n}")
    a, rho = setup.classes.diameters, setup.class_densities
    large = int(np.argmax(a)) if a[0] != a[1] else int(np.argmax(rho))
    small = 1 - large
    surface = _surface_speed(setup, profiles)
    c = np.nan_to_num(profiles.c[:, profiles.inside])
    zeta = profiles.zeta[profiles.inside]
    top, bottom = c[large, zeta > -0.5].mean(), c[large, zeta <= -0.5].mean()
    share = float(c[large].mean() / c.sum(axis=0).mean())
    c_eq = float(no_segregation_concentration(a[large] / a[small], rho[large] / rho[small]))
    if np.isnan(c_eq):
        predicted = "large species rises at every concentration"
    else:
        direction = ("no segregation (on the line)" if abs(share - c_eq) < ON_THE_LINE
                     else "large species rises" if share > c_eq else "large species sinks")
        predicted = f"{direction} (c_l = {share:.3g} against c_l,eq = {c_eq:.3g})"
    return {**_measured(setup, profiles, surface),
            "kinematics": _core_state(setup, profiles),
            "size_and_density": {
                "densities_kg_m3": rho.tolist(), "size_ratio": float(a[large] / a[small]),
                "density_ratio": float(rho[large] / rho[small]), "large_species": large,
                "large_fraction": share, "no_segregation_concentration": None
                if np.isnan(c_eq) else c_eq, "predicted": predicted,
                "large_top_half": float(top), "large_bottom_half": float(bottom),
                "measured": "large species rises" if top > bottom
                else "large species sinks"}}


def analyse(setup: ChuteSetup, profiles: Profiles, name: str = "this run"
            ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The comparisons of a measured run named ``name`` (its folder: a recorded closure
    fitted on it is not a prediction): (summary entries, model profiles for the figure).

    ``RuntimeError`` if the layer did not flow over the window."""
    a = setup.classes.diameters
    surface = _surface_speed(setup, profiles)
    cal = compare.calibrate(profiles, a)
    plain, plain_info = compare.model_profile(profiles, a)
    closure = cal.D_coefficient * profiles.gammadot * profiles.mean_diameter(a) ** 2
    fitted, fitted_info = compare.model_profile(profiles, a, law=cal.law(), diffusion=closure)
    # the DEM starts well mixed: where the layer's relaxation time is not short against the
    # window, the model from well mixed over the same window is the prediction to judge
    models = {"no fitting (B = 0.26, DEM D)": compare.on_dem_slabs(plain, profiles),
              f"calibrated (B = {cal.B:.3g}, D = {cal.D_coefficient:.3g} gd dbar^2)":
                  compare.on_dem_slabs(fitted, profiles),
              "no fitting, from well mixed over the window":
                  compare.model_transient(profiles, a)}
    run = Run.from_setup(name, setup, profiles)
    summary = {
        **_measured(setup, profiles, surface),
        "closures": closures_table(run),
        "depth_by_depth": depth_profile(run).to_json(),
        "kinematics": {"surface_speed_m_s": surface,
                       "mean_shear_rate_1_s": plain_info["shear_rate"],
                       "mean_D_m2_s": plain_info["D"], **_core_state(setup, profiles)},
        "calibration": {"B": cal.B, "B_error": cal.B_error, "D_coefficient": cal.D_coefficient,
                        "D_coefficient_error": cal.D_coefficient_error,
                        "S_table_m": None if cal.table is None else cal.table.tolist(),
                        "S_table_error_m": None if cal.table is None else cal.table_error.tolist(),
                        "B_paper": 0.26},
        "model_no_fitting": {**plain_info, **compare.distances(models[next(iter(models))],
                                                               profiles, a)},
        "model_calibrated": {**fitted_info,
                             **compare.distances(list(models.values())[1], profiles, a)},
        "model_no_fitting_transient": compare.distances(list(models.values())[2], profiles,
                                                        a),
    }
    return summary, models


def closures_table(run: Run) -> list[dict[str, Any]]:
    """Each closure against ``run``: the paper's (B = 0.26 with the run's own D, nothing
    fitted); each recorded closure fitted on another run
    (:data:`~fipy_seg.dem.presets.RECORDED_CLOSURES`); and one B with D = C gammadot d0^2
    fitted on the run itself (not a prediction). Each row: the closure's family, its ``B``
    (a table over I for B(I)) and ``D_coefficient`` (None: the DEM's D), the run it was
    fitted on, whether it is a ``prediction`` (fitted on another run), ``l1_max``, the
    largest L1 distance between the model's steady distributions and the DEM's over depth,
    and ``l1_max_transient``, the same for the model run from well mixed over the DEM's
    window (:func:`~fipy_seg.dem.compare.model_transient`: what the model predicts where
    the layer has not reached its steady state), both also over the core only
    (:meth:`~fipy_seg.dem.crossfit.ModelClosure.evaluate`)."""
    from fipy_seg.dem.presets import RECORDED_CLOSURES

    closures = [paper_closure()]
    recorded = (closure_from_record(r, run.density) for r in RECORDED_CLOSURES)
    closures += [c for c in recorded if not c.fitted_to(run)]  # a run's own: the fit below
    closures.append(fit_constant(run))
    out = []
    for closure in closures:
        numbers = closure.evaluate(run)
        out.append({"closure": closure.name, "B": closure.coefficients["B"],
                    "D_coefficient": closure.coefficients.get("D_coefficient"),
                    "fitted_on": closure.fitted_on,
                    "prediction": not closure.fitted_to(run),
                    **{k: numbers[k] for k in ("l1_max", "l1_max_transient", "l1_max_core",
                                               "l1_max_core_transient")}})
    return out


def run_pipeline(setup: ChuteSetup, window: tuple[float, float], out: str | Path,
                 progress: bool | None = None, run: bool = True,
                 blocks: int = 8) -> dict[str, Any]:
    """Run (or resume, or with ``run=False`` only read) the DEM in ``<out>/run``, then
    measure, compare and write (module docstring); returns the summary."""
    from fipy_seg.dem.figures import compare_figure, species_figure

    out = Path(out)
    folder = out / "run"
    chute = run_chute(setup, folder, progress=progress) if run else open_run(folder)
    frames = chute.frames()
    profiles = measure(frames, chute.setup, window, blocks=blocks)
    mixed = chute.setup.densities is not None and len(set(chute.setup.densities)) > 1
    entries, models = (species_comparison(chute.setup, profiles) if mixed
                       else analyse(chute.setup, profiles, str(out)))
    summary = {"engine": chute.engine, "setup": chute.setup.to_dict(),
               "grains": chute.setup.particles, "base_grains": chute.setup.base_count,
               "flow_time_s": chute.flow_time, "window_s": list(window),
               "frames_averaged": profiles.frames, **entries, "versions": versions()}
    with atomic_path(out / "profiles.npz") as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **profiles.arrays(), diameters=chute.setup.classes.diameters)
    with atomic_path(out / "summary.json") as tmp:
        Path(tmp).write_text(json.dumps(summary, indent=1, default=json_value))
    title = (f"DEM periodic chute, {chute.setup.particles} grains, "
             f"{chute.setup.angle:g} deg, averaged {window[0]:g}-{window[1]:g} s")
    if mixed:
        sd = entries["size_and_density"]
        species_figure(profiles, chute.setup.classes.diameters, chute.setup.class_densities,
                       models, sd["large_species"], out / "compare.png",
                       sd["no_segregation_concentration"], title,
                       sd["model_calibrated_pair"]["no_segregation_concentration"])
    else:
        compare_figure(profiles, chute.setup.classes, models, out / "compare.png",
                       title=title)
    return summary
