"""What the case scripts share: the files each kind of result gets, and the figure drivers of
the paper's chute figures (4-6), so that a case holds no numerics and no output code.

* :func:`write_chute_outputs`: NPZ (+ JSON), CSV, the VTU slab and the figure-3 style panels.
* :func:`write_layer_outputs`: for a heap or cone, NPZ (+ JSON), the deposit CSV, the VTU of
  the layer (a PVD series with a history), the views a viewer reads without a transform
  (:func:`fipy_seg.results.vtu.export_layer_views`), the deposit, field and bed figures.
* :func:`chute_panels` and :func:`lognormal_sweep_figure`: one c(z, a) panel per run.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from fipy_seg.apps.cases import Parameter as P
from fipy_seg.apps.sweep import run_sweep
from fipy_seg.backends.fipy.parallel import is_root
from fipy_seg.physics.kinematics import heap_feed_rate
from fipy_seg.results import figures as plots
from fipy_seg.results.result import ChuteResult, LayerResult
from fipy_seg.results.storage import load_result, save_result, write_chute_csv, write_deposit_csv
from fipy_seg.results.vtu import export_layer_views, export_result


def _stem(label: str) -> str:
    return re.sub(r"[^\w.]+", "_", label).strip("_")


def write_chute_outputs(result: ChuteResult, out: Path, stem: str = "profile",
                        title: str | None = None) -> dict[str, Any]:
    """A chute profile's files in ``out``; returns its headline numbers."""
    save_result(result, out / f"{stem}.npz")
    write_chute_csv(result, out / f"{stem}.csv")
    export_result(result, out / stem)
    fig = plots.overview(result)
    if title:
        fig.suptitle(title, fontsize="medium")
    plots.save(fig, out / f"{stem}.png")
    return chute_summary(result)


def chute_summary(result: ChuteResult) -> dict[str, Any]:
    """Mean diameter at the base and at the surface, and the solver's invariants."""
    keys = ("newton_iterations", "steps", "max_sum_error", "min_concentration")
    return {"mean_diameter_base": float(result.mean_diameter[0]),
            "mean_diameter_surface": float(result.mean_diameter[-1]),
            **{k: result.diagnostics[k] for k in keys if k in result.diagnostics}}


def write_layer_outputs(result: LayerResult, out: Path, stem: str,
                        reference: dict | None = None, segments: int = 48) -> dict[str, Any]:
    """A heap or cone result's files in ``out`` (names start with ``stem``); returns its
    headline numbers. ``reference`` overlays points on the deposit figure; ``segments`` is
    the resolution of a cone's revolved views."""
    save_result(result, out / f"{stem}.npz")
    write_deposit_csv(result, out / f"{stem}_deposit.csv")
    # a transient streamed its series while it ran: write the final state once beside it
    export_result(result, out / stem, history="series" not in result.diagnostics)
    export_layer_views(result, out / stem, segments=segments)
    plots.save(plots.heap_deposit(result, reference=reference).figure,
               out / f"{stem}_deposit.png")
    plots.save(plots.deposit_sizes(result), out / f"{stem}_deposit_sizes.png")
    plots.save(plots.layer_fields(result), out / f"{stem}_fields.png")
    plots.save(plots.bed_section(result).figure, out / f"{stem}_bed.png")
    return layer_summary(result)


def layer_summary(result: LayerResult) -> dict[str, Any]:
    """Headline numbers of a heap or cone: the deposit averaged over the base (the feed at
    steady state), its segregation index averaged over the base and (transients) the bed's
    averaged over its volume (against the feed at t = 0), invariants, and what the solver
    did."""
    keys = ("max_sum_error", "min_concentration", "mass_balance", "newton_iterations",
            "steps", "steady", "solver_suite", "ranks")
    measure = result.base_measure
    index = result.deposit_statistics.segregation_index
    out = {"deposit_average": result.deposit_average().tolist(),
           "deposit_segregation_index_mean": float(index @ measure / measure.sum())}
    if result.bed is not None:
        # over the bed's volume: how segregated what was laid down is, feed changes and all
        volume = result.bed.thickness * measure[None, :]
        f = result.classes.fractions[:, None, None]
        bed_index = 0.5 * np.abs(result.bed.phi - f).sum(axis=0)
        out["bed_segregation_index_mean"] = float((bed_index * volume).sum() / volume.sum())
    return {**out, **{key: result.diagnostics[key] for key in keys if key in result.diagnostics}}


HEAP = dict(
    width_m=P(0.467, "m", "heap width W (the layer length L)"),
    gap_m=P(0.015, "m", "gap T between the walls"),
    feed_rate_kg_s=P(11.7e-3, "kg/s", "mass feed rate"),
    bulk_density=P(0.6 * 2500.0, "kg/m^3", "bulk density of the flowing grains"),
    delta_m=P(0.01, "m", "flowing-layer depth delta"),
    D=P(1.4e-6, "m^2/s", "diffusion coefficient"),
    B=P(0.26, "", "percolation prefactor B of S = B min ln"),
    k=P(2.3, "", "decay constant of the velocity profile"),
)
"""The figure-1 heap (paper.FIGURE1_HEAP, from its feed): parameters of the heap cases."""

CONE = dict(
    R=P(0.5, "m", "bin radius"),
    r_feed=P(0.03, "m", "feed-zone radius"),
    delta=P(0.01, "m", "flowing-layer depth"),
    Q=P(8.7e-4, "m^3/s", "volumetric feed rate"),
    D=P(1.4e-6, "m^2/s", "diffusion coefficient"),
    B=P(0.26, "", "percolation prefactor B of S = B min ln"),
    k=P(2.3, "", "decay constant of the velocity profile"),
)
"""The README's conical heap (paper.CONE): parameters of the cone cases."""


def grid_parameters(along: str) -> dict[str, P]:
    """A layer's grid: bulk cells along (``nx`` or ``nr``) and across, and the grading."""
    return {along: P(200, "", f"cells along the layer in its bulk ({along})"),
            "nz": P(40, "", "cells across the layer in its bulk"),
            "grading": P("auto", "", "auto: refined at the feed, the base and the surface; "
                         "uniform: equal cells", choices=("auto", "uniform"))}


TRANSIENT = dict(
    method=P("steady", "", "direct steady solve or a transient",
             choices=("steady", "transient")),
    t_end=P(None, "s", "end of a transient (None: until steady)", kind=float),
    steady_tol=P(1e-6, "1/s", "steady when max |dc/dt| is below this"),
    output_every=P(None, "s", "a transient's frames and bed layers (a PVD time series)",
                   kind=float),
    engine=P("numpy", "", "transient engine", choices=("numpy", "fipy")),
)
"""How a heap or cone case solves: steady, or a transient on either engine."""

TIME_SERIES = dict(
    t_end=P(60.0, "s", "duration of the run"),
    output_every=P(2.0, "s", "interval of the time series' frames and of the bed's layers"),
    engine=P("numpy", "", "transient engine", choices=("numpy", "fipy")),
)
"""A time-dependent case's run: how long, how often it writes, on which engine (the cases with
a feed that changes in time; :func:`transient` completes them for :func:`heap_case`)."""


def transient(t_end: float, output_every: float, engine: str) -> dict[str, Any]:
    """The :data:`TRANSIENT` settings of a time-dependent case's run."""
    return dict(method="transient", t_end=t_end, steady_tol=None, output_every=output_every,
                engine=engine)


def lognormal_parameters(bins: int) -> dict[str, P]:
    """A log-normal feed in mm (by default that of figure 3, :data:`fipy_seg.base.paper.
    HEAP_LOGNORMAL`), ``bins`` classes."""
    from fipy_seg.base.paper import HEAP_LOGNORMAL as LN

    return dict(
        d50_mm=P(LN["median"] * 1e3, "mm", "median diameter d50 of the log-normal"),
        sigma=P(LN["sigma"], "", "width sigma of the log-normal"),
        a_min_mm=P(LN["a_min"] * 1e3, "mm", "smallest diameter"),
        a_max_mm=P(LN["a_max"] * 1e3, "mm", "largest diameter"),
        bins=P(bins, "", "size classes (bins)"))


def lognormal_mixture(d50_mm: float, sigma: float, a_min_mm: float, a_max_mm: float,
                      bins: int) -> dict[str, Any]:
    """The :func:`lognormal_parameters` as a feed: binned in mm, the classes in metres."""
    from fipy_seg.physics.sizes import bin_distribution, distribution

    classes = bin_distribution(distribution("lognormal", sigma=sigma, median=d50_mm), bins,
                               a_min_mm, a_max_mm).scaled(1e-3)
    return dict(diameters=classes, feed_fractions=None)


def heap_geometry(width_m: float, gap_m: float, feed_rate_kg_s: float, bulk_density: float,
                  delta_m: float, D: float, B: float, k: float) -> dict[str, float]:
    """The :data:`HEAP` parameters as :func:`fipy_seg.geometries.heap.solve_steady` takes them (q
    from
    the feed: :func:`fipy_seg.physics.kinematics.heap_feed_rate`)."""
    return dict(L=width_m, delta=delta_m, q=heap_feed_rate(feed_rate_kg_s, gap_m, bulk_density),
                D=D, B=B, k=k)


def heap_case(out: Path, stem: str, mixture: dict, **values: Any) -> dict[str, Any]:
    """Solve and write a heap case: ``mixture`` holds the diameters [m] and feed (fractions
    or a function of time, and optionally ``rate``), ``values`` the :data:`HEAP`, grid
    (:func:`grid_parameters`) and :data:`TRANSIENT` parameters."""
    from fipy_seg.geometries import heap

    settings = {key: values.pop(key) for key in TRANSIENT}
    geometry = {key: values.pop(key) for key in HEAP}
    solve = {**mixture, **heap_geometry(**geometry), **values}
    return {"q_m2_s": solve["q"], **_layer_case(heap, out, stem, solve, settings)}


def cone_case(out: Path, stem: str, mixture: dict, segments: int = 48,
              **values: Any) -> dict[str, Any]:
    """Solve and write a cone case: as :func:`heap_case` with the :data:`CONE` parameters;
    ``segments`` pieces in the revolved 3D views."""
    from fipy_seg.geometries import cone

    settings = {key: values.pop(key) for key in TRANSIENT}
    return _layer_case(cone, out, stem, {**mixture, **values}, settings, segments)


def _layer_case(geometry: ModuleType, out: Path, stem: str, solve: dict, settings: dict,
                segments: int = 48) -> dict[str, Any]:
    result = solve_layer_case(geometry, settings["method"], settings["t_end"],
                              settings["steady_tol"], settings["output_every"],
                              out / f"{stem}_series", settings["engine"], **solve)
    if not is_root():
        return {}
    return write_layer_outputs(result, out, stem, segments=segments)


def solve_layer_case(geometry: ModuleType, method: str, t_end: float | None,
                     steady_tol: float, output_every: float | None, series: Path | None,
                     engine: str = "numpy", **args: Any) -> LayerResult:
    """``geometry.solve_steady(**args)`` (``method="steady"``) or its transient (to ``t_end``
    seconds, or with ``t_end=None`` until steady to ``steady_tol`` [1/s]) on ``engine``,
    recording frames and bed layers every ``output_every`` seconds and streaming them to the
    PVD time series ``series``."""
    if method == "steady":
        return geometry.solve_steady(**args)
    if method == "transient":
        return geometry.solve_transient(**args, t_end=t_end,
                                        steady_tol=None if t_end else steady_tol,
                                        engine=engine, output_every=output_every,
                                        record=output_every is not None,
                                        series=series if output_every is not None else None)
    raise ValueError(f"method must be 'steady' or 'transient', got {method!r}")


_SYMBOLS = {"Gamma": r"$\Gamma$", "sigma": r"$\sigma$"}


def _panel_figure(results: Mapping[str, ChuteResult], path: Path, ncols: int,
                  caption: str) -> dict[str, Any]:
    fig, axes = plots.panels(len(results), ncols=ncols)
    for (label, result), ax in zip(results.items(), axes):
        title = re.sub(r"\b(Gamma|sigma)\b", lambda m: _SYMBOLS[m.group(1)], label)
        plots.chute_distributions(result, ax=ax, title=title)
    fig.suptitle(caption, fontsize="medium")
    plots.save(fig, path)
    return {label: {"mean_diameter_base": float(r.mean_diameter[0]),
                    "mean_diameter_surface": float(r.mean_diameter[-1])}
            for label, r in results.items()}


def chute_panels(out: Path, runs: Mapping[str, tuple], constraint: str, cells: int | None,
                 figure: str, caption: str, ncols: int = 2) -> dict[str, Any]:
    """Solve a set of steady chute problems, save each (NPZ, CSV, VTU) and draw one c(z, a)
    panel per run (figure 6). ``runs`` maps a label to ``(classes, Gamma)``; returns the
    mean diameter at the base and surface of each run."""
    from fipy_seg.geometries.chute import solve_steady

    results = {}
    for label, (classes, gamma) in runs.items():
        results[label] = solve_steady(classes, None, Gamma=gamma, constraint=constraint,
                                      cells=cells)
        stem = _stem(label)
        save_result(results[label], out / f"{stem}.npz")
        write_chute_csv(results[label], out / f"{stem}.csv")
        export_result(results[label], out / stem)
    return _panel_figure(results, out / figure, ncols, caption)


def lognormal_sweep_figure(case: Path, out: Path, parameter: str, values: Sequence,
                           fixed: dict, executor: str, workers: int | None, figure: str,
                           caption: str) -> dict[str, Any]:
    """Figures 4 and 5: sweep the one-profile case ``case`` (chute_lognormal) over one
    parameter into ``out/sweep`` (:func:`fipy_seg.apps.sweep.run_sweep`), then one c(z, a)
    panel per point. ``RuntimeError`` naming the failed points if any failed."""
    report = run_sweep(case, {parameter: list(values)}, out / "sweep", fixed=fixed,
                       executor=executor, workers=workers)
    if report.failed:
        raise RuntimeError(f"sweep points failed: {report.errors}")
    results = {f"{parameter} = {float(row[parameter]):g}":
               load_result(report.out / row["folder"] / "profile.npz") for row in report.rows}
    return _panel_figure(results, out / figure, 2, caption)
