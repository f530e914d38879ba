"""What the case scripts share: their parameters, the files each kind of result gets, and
the figure drivers of the paper's chute figures (4-6), so that a case holds no numerics and
no output code.

* :data:`HEAP`, :data:`CONE`, :func:`grid_parameters`, :data:`TRANSIENT`, :data:`TIME_SERIES`,
  :func:`output_parameters`, :data:`DIAMETERS`, :func:`fractions`, :data:`PSD`,
  :func:`lognormal_parameters`: the parameters, named alike in every case
  (:mod:`fipy_seg.apps.cases`), each with its unit and range.
* :func:`write_chute_outputs`: NPZ (+ JSON), CSV, the VTU slab and the figure-3 style panels.
* :func:`write_layer_outputs`: for a heap or cone, NPZ (+ JSON), the deposit CSV, the
  ParaView files asked for (``paraview``: the layer's VTU, a PVD series with a history, the
  views of :func:`fipy_seg.results.vtu.export_layer_views`), the deposit, field and bed
  figures.
* :func:`layer_summary`: the headline numbers, segregation indices measured against the
  feed each part of the deposit was laid from (and the whole bed against the run's
  time-averaged feed).
* :func:`case_label`: how the figures a case writes name it.
* :func:`sieve_classes`: the size classes of a measured sieve analysis (``--set psd=...``).
* :func:`chute_panels` and :func:`lognormal_sweep_figure`: one c(z, a) panel per run.
* :data:`SPECIES_HEAP`, :data:`SPECIES_CONE`, :func:`species_geometry`,
  :func:`species_summary`: the cases of a mixture of species that differ in size and density
  (:class:`fipy_seg.physics.species.SpeciesMixture`), their deposit's composition by mass.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Mapping, Sequence
from os import PathLike
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from fipy_seg.apps.cases import Parameter as P
from fipy_seg.apps.cases import report_warnings, running_case
from fipy_seg.apps.sweep import run_sweep
from fipy_seg.backends.fipy.parallel import is_root
from fipy_seg.physics.kinematics import heap_feed_rate
from fipy_seg.physics.sizes import SizeClasses, TabulatedDistribution, bin_distribution
from fipy_seg.results import figures as plots
from fipy_seg.results.result import ChuteResult, LayerResult, segregation_index
from fipy_seg.results.storage import load_result, save_result, write_chute_csv, write_deposit_csv
from fipy_seg.results.vtu import export_layer_views, export_result

FIGURE_TITLE = "figure_title"
"""Key of a result's parameters under which a case keeps its figure's title, so that
``fipy-seg plot`` draws the figure again with it."""


def _stem(label: str) -> str:
    return re.sub(r"[^\w.]+", "_", label).strip("_")


def case_label(out: Path) -> str | None:
    """How a figure written into ``out`` names its case: the name of the case running
    (:func:`fipy_seg.apps.cases.running_case`) and the sub-folder of its output folder that
    ``out`` is, if any (``cone_table1 gamma``); None outside a case's run."""
    run = running_case()
    if run is None:
        return None
    try:
        inside = out.resolve().relative_to(run.out.resolve()).parts
    except ValueError:                  # written beside the case's folder, not in it
        inside = ()
    return " ".join((run.name, *inside))


def _named(label: str | None, text: str) -> str:
    """A title ``text`` with the case's ``label`` before it (if any)."""
    return f"{label}: {text}" if label else text


def write_chute_outputs(result: ChuteResult, out: Path, stem: str = "profile",
                        title: str | None = None) -> dict[str, Any]:
    """A chute profile's files in ``out``, its figure titled with the case
    (:func:`case_label`) and ``title`` (by default the geometry and the solve), the title
    kept with the result for ``fipy-seg plot``; returns its headline numbers."""
    label = case_label(out)
    result.parameters[FIGURE_TITLE] = _named(label, title) if title else \
        plots.case_title(result, label)
    save_result(result, out / f"{stem}.npz")
    write_chute_csv(result, out / f"{stem}.csv")
    export_result(result, out / stem)
    plots.save(plots.overview(result, title=result.parameters[FIGURE_TITLE]),
               out / f"{stem}.png")
    return chute_summary(result)


def chute_summary(result: ChuteResult) -> dict[str, Any]:
    """Mean diameter at the base and at the surface, and the solver's invariants."""
    keys = ("newton_iterations", "steps", "max_sum_error", "min_concentration")
    return {"mean_diameter_base": float(result.mean_diameter[0]),
            "mean_diameter_surface": float(result.mean_diameter[-1]),
            **{k: result.diagnostics[k] for k in keys if k in result.diagnostics}}


PARAVIEW = ("all", "views", "none")
"""What ParaView files a heap or cone case writes (:func:`output_parameters`)."""


def write_layer_outputs(result: LayerResult, out: Path, stem: str,
                        reference: dict | None = None, segments: int = 48,
                        paraview: str = "all", figures: bool = True) -> dict[str, Any]:
    """A heap or cone result's files in ``out`` (names start with ``stem``); returns its
    headline numbers (:func:`layer_summary`).

    Always the NPZ (+ JSON) and the deposit CSV. ``paraview``: ``"all"`` the result's VTU
    with every class (a PVD series with a history, unless the run streamed its own) and the
    views (:func:`fipy_seg.results.vtu.export_layer_views`), ``"views"`` the views only,
    ``"none"`` no VTU (``fipy-seg export`` writes them from the NPZ later). ``figures``: the
    deposit, size, field and bed figures, each titled with the case (:func:`case_label`)
    and ``stem`` unless it is the geometry's (``case1``), the geometry and the solve (the
    title kept with the result for ``fipy-seg plot``); ``reference`` overlays points on the
    deposit figure; ``segments`` is the resolution of a cone's revolved views.
    """
    if paraview not in PARAVIEW:
        raise ValueError(f"paraview must be one of {', '.join(PARAVIEW)}, got {paraview!r}")
    label = " ".join(filter(None, (case_label(out), None if stem == result.kind else stem)))
    title = plots.case_title(result, label)
    result.parameters[FIGURE_TITLE] = title
    save_result(result, out / f"{stem}.npz")
    write_deposit_csv(result, out / f"{stem}_deposit.csv")
    if paraview == "all":
        # a transient streamed its series while it ran: write the final state once beside it
        export_result(result, out / stem, history="series" not in result.diagnostics)
    if paraview != "none":
        export_layer_views(result, out / stem, segments=segments)
    if figures:
        plots.save(plots.heap_deposit(result, reference=reference, title=title).figure,
                   out / f"{stem}_deposit.png")
        plots.save(plots.deposit_sizes(result, title=title), out / f"{stem}_deposit_sizes.png")
        plots.save(plots.layer_fields(result, title=title), out / f"{stem}_fields.png")
        plots.save(plots.bed_section(result, title=title).figure, out / f"{stem}_bed.png")
    return layer_summary(result)


def layer_summary(result: LayerResult) -> dict[str, Any]:
    """Headline numbers of a heap or cone: the deposit averaged over the base, its
    segregation index averaged over the base and (transients) the bed's averaged over its
    volume, invariants, and what the solver did.

    Each index is measured against the feed that part of the deposit was laid from: the
    deposit along the layer against the feed entering now (``current_feed``:
    :attr:`~fipy_seg.results.result.LayerResult.current_feed`), each bed layer against the
    feed entering while it was laid (:meth:`~fipy_seg.results.result.LayerResult.layer_feed`,
    ``bed_segregation_index_mean``), and the whole bed against the run's feed averaged over
    time, weighted by the volume fed (``average_feed``,
    ``bed_segregation_index_vs_average_feed``). For a feed that does not change, each is
    the feed.
    """
    keys = ("max_sum_error", "min_concentration", "mass_balance", "newton_iterations",
            "steps", "steady", "solver_suite", "ranks")
    measure = result.base_measure
    index = result.deposit_statistics.segregation_index
    out = {"deposit_average": result.deposit_average().tolist(),
           "current_feed": result.current_feed.tolist(),
           "deposit_segregation_index_mean": float(index @ measure / measure.sum())}
    if result.bed is not None:
        # a layer laid while the feed stood still holds nothing and weighs nothing
        volume = result.bed.thickness * measure[None, :]             # (layers, columns)

        def bed_mean(feed: np.ndarray) -> float:
            return float((segregation_index(result.bed.phi, feed) * volume).sum()
                         / volume.sum())

        out["average_feed"] = result.average_feed.tolist()
        out["bed_segregation_index_mean"] = bed_mean(result.layer_feed()[:, :, None])
        out["bed_segregation_index_vs_average_feed"] = bed_mean(result.average_feed)
    return {**out, **{key: result.diagnostics[key] for key in keys if key in result.diagnostics}}


_LAYER = dict(
    bulk_density_kg_m3=P(0.6 * 2500.0, "kg/m^3", "bulk density of the flowing grains",
                         bounds="[100, 20000]"),
    delta_m=P(0.01, "m", "flowing-layer depth delta", bounds="(0, 0.5]"),
    D_m2_s=P(1.4e-6, "m^2/s", "diffusion coefficient D", bounds="(0, 0.01]"),
    B=P(0.26, "", "percolation prefactor B of S = B min ln", bounds="[0, 10]"),
    k=P(2.3, "", "decay constant of the velocity profile", bounds="(0, 50]"),
)
"""What the heap and the cone share: the grains' bulk density and the flowing layer."""

HEAP = dict(
    width_m=P(0.467, "m", "heap width W (the layer length L)", bounds="(0, 100]"),
    gap_m=P(0.015, "m", "gap T between the walls", bounds="(0, 1]"),
    feed_rate_kg_s=P(11.7e-3, "kg/s", "mass feed rate", bounds="(0, 1000]"),
    **_LAYER,
)
"""The figure-1 heap (paper.FIGURE1_HEAP, from its feed): parameters of the heap cases."""

CONE = dict(
    radius_m=P(0.5, "m", "bin radius R", bounds="(0, 100]"),
    feed_radius_m=P(0.03, "m", "feed-zone radius r_feed", bounds="(0, 100]"),
    # paper.CONE's Q = 8.7e-4 m^3/s at the heap's bulk density
    feed_rate_kg_s=P(1.305, "kg/s", "mass feed rate", bounds="(0, 1000]"),
    **_LAYER,
)
"""The README's conical heap (paper.CONE, its Q from a mass feed rate): parameters of the
cone cases."""


def grid_parameters(along: str, cells: int = 200, across: int = 40) -> dict[str, P]:
    """A layer's grid: bulk cells along (``nx`` or ``nr``, default ``cells``) and across
    (``nz``, default ``across``), and the grading."""
    return {along: P(cells, "", f"cells along the layer in its bulk ({along})"),
            "nz": P(across, "", "cells across the layer in its bulk"),
            "grading": P("auto", "", "auto: refined at the feed, the base and the surface; "
                         "uniform: equal cells", choices=("auto", "uniform"))}


TRANSIENT = dict(
    method=P("steady", "", "direct steady solve or a transient",
             choices=("steady", "transient")),
    t_end=P(None, "s", "end of a transient (None: until steady)", kind=float,
            bounds="(0, inf)"),
    steady_tol=P(1e-6, "1/s", "steady when max |dc/dt| is below this", bounds="(0, inf)"),
    output_every=P(None, "s", "a transient's frames and bed layers (a PVD time series)",
                   kind=float, bounds="(0, inf)"),
    engine=P("numpy", "", "transient engine", choices=("numpy", "fipy")),
)
"""How a heap or cone case solves: steady, or a transient on either engine."""

TIME_SERIES = dict(
    t_end=P(60.0, "s", "duration of the run", bounds="(0, inf)"),
    output_every=P(2.0, "s", "interval of the time series' frames and of the bed's layers",
                   bounds="(0, inf)"),
    engine=P("numpy", "", "transient engine", choices=("numpy", "fipy")),
)
"""A time-dependent case's run: how long, how often it writes, on which engine (the cases with
a feed that changes in time; :func:`transient` completes them for :func:`heap_case`)."""


FEED_STOP = dict(
    stop_s=P(4.0, "s", "when the feed stops", bounds="(0, inf)"),
    **{**TIME_SERIES, "t_end": P(12.0, "s", "end of the run with the feed stopping",
                                 bounds="(0, inf)"),
       "output_every": P(1.0, "s", "interval of the frames and of the bed's layers",
                         bounds="(0, inf)")})
"""The parameters of a feed that stops (the closure cases: :func:`feed_stop_pair`)."""


def output_parameters(paraview: str, segments: bool = False) -> dict[str, P]:
    """The files a heap or cone case writes beyond its NPZ, CSV and figures: ``paraview``
    (default ``paraview``, one of :data:`PARAVIEW`) and, for a cone (``segments``), the
    pieces of its revolved 3D views."""
    out = {"paraview": P(paraview, "", "ParaView files: all (the result with every class, "
                         "a transient's time series, the views), views (bed and layer in lab "
                         "coordinates, the x10 layer, a cone's 3D pile: at most 6 classes and "
                         "the size statistics), none (fipy-seg export writes them from the "
                         "NPZ later)", choices=PARAVIEW)}
    if segments:
        out["segments"] = P(48, "", "pieces of the revolved 3D views", bounds="[3, 1000]")
    return out


DIAMETERS = dict(diameters_mm=P((1.0, 2.0, 3.0), "mm", "class diameters", bounds="(0, 100]"))
"""The tridisperse glass of figure 1: the classes of the cases with a discrete mixture."""


def fractions(default: tuple[float, ...], help: str = "feed volume fractions") -> P:
    """A parameter holding volume fractions: each in [0, 1], summing to 1."""
    return P(default, "", help, bounds="[0, 1]", total=1.0)


PSD = dict(psd=P(None, "", "a measured feed: sieve analysis CSV with columns sieve_mm, "
                 "retained (docs/cases/heap.md); replaces the case's own feed mixture",
                 kind=str))
"""A measured size distribution in place of a case's feed (:func:`sieve_classes`)."""


def transient(t_end: float, output_every: float, engine: str) -> dict[str, Any]:
    """The :data:`TRANSIENT` settings of a time-dependent case's run."""
    return dict(method="transient", t_end=t_end, steady_tol=None, output_every=output_every,
                engine=engine)


def lognormal_parameters(bins: int) -> dict[str, P]:
    """A log-normal feed in mm (by default that of figure 3, :data:`fipy_seg.base.paper.
    HEAP_LOGNORMAL`), ``bins`` classes."""
    from fipy_seg.base.paper import HEAP_LOGNORMAL as LN

    return dict(
        d50_mm=P(LN["median"] * 1e3, "mm", "median diameter d50 of the log-normal",
                 bounds="(0, 100]"),
        sigma=P(LN["sigma"], "", "width sigma of the log-normal", bounds="(0, 5]"),
        a_min_mm=P(LN["a_min"] * 1e3, "mm", "smallest diameter", bounds="(0, 100]"),
        a_max_mm=P(LN["a_max"] * 1e3, "mm", "largest diameter", bounds="(0, 100]"),
        bins=P(bins, "", "size classes (bins)", bounds="[2, 1000]"))


def lognormal_mixture(d50_mm: float, sigma: float, a_min_mm: float, a_max_mm: float,
                      bins: int) -> dict[str, Any]:
    """The :func:`lognormal_parameters` as a feed: binned in mm, the classes in metres."""
    from fipy_seg.physics.sizes import distribution

    if not a_min_mm < a_max_mm:
        raise ValueError(f"a_max_mm must exceed a_min_mm, got a_min_mm = {a_min_mm:g} mm, "
                         f"a_max_mm = {a_max_mm:g} mm")
    classes = bin_distribution(distribution("lognormal", sigma=sigma, median=d50_mm), bins,
                               a_min_mm, a_max_mm).scaled(1e-3)
    return dict(diameters=classes, feed_fractions=None)


def diameters_m(diameters_mm: Sequence[float], **fractions: Sequence[float]) -> list[float]:
    """The class diameters in metres, as the solvers take them, once ``diameters_mm`` are
    distinct and each of the named ``fractions`` (``feed=...``) has one entry per class;
    ``ValueError`` in the case's names and units."""
    if len(set(diameters_mm)) != len(diameters_mm):
        raise ValueError(f"diameters_mm must be distinct, got {tuple(diameters_mm)} mm")
    for name, f in fractions.items():
        if len(f) != len(diameters_mm):
            raise ValueError(f"{name} must have one fraction per class of diameters_mm "
                             f"({len(diameters_mm)}), got {len(f)}")
    return [a * 1e-3 for a in diameters_mm]


def sieve_mixture(psd: str | PathLike) -> dict[str, Any]:
    """The feed of a sieve analysis CSV (:func:`sieve_classes`) as the solvers take it."""
    return dict(diameters=sieve_classes(psd), feed_fractions=None)


SIEVE_COLUMNS = ("sieve_mm", "retained")
"""The columns of a sieve analysis CSV (:func:`sieve_classes`)."""


def sieve_classes(path: str | PathLike) -> SizeClasses:
    """The size classes [m] of a measured sieve analysis.

    The CSV has a header row naming the columns ``sieve_mm`` (a sieve's aperture [mm]) and
    ``retained`` (what stayed on that sieve: its mass, or volume, in any unit: grams,
    percent, fractions); one row per sieve, in any order; lines starting with ``#`` and
    other columns are ignored. The grains on a sieve are larger than its aperture and smaller
    than the next larger sieve's, so the sieves bound the classes: each class spans two
    neighbouring apertures, its diameter is their midpoint and its volume fraction the share
    retained on the smaller sieve (mass and volume fractions agree for grains of one
    density). The largest sieve is the one every grain passes and must retain nothing;
    whatever passed the smallest sieve (the pan) goes in a row at the smallest size it holds.
    Binned through :class:`fipy_seg.physics.sizes.TabulatedDistribution`, whose density is
    uniform inside each interval. ``ValueError`` naming ``psd``, the file and the row.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"psd: no sieve analysis at {path}")
    with open(path, newline="") as fh:
        lines = [line for line in fh if line.strip() and not line.lstrip().startswith("#")]
    reader = csv.DictReader(lines, skipinitialspace=True)
    names = [n.strip() for n in reader.fieldnames or ()]
    if not set(SIEVE_COLUMNS) <= set(names):
        raise ValueError(f"psd: {path} needs a header row with the columns "
                         f"{', '.join(SIEVE_COLUMNS)}, got {', '.join(names) or 'none'}")
    reader.fieldnames = names
    rows = []
    for number, row in enumerate(reader, start=2):
        try:
            rows.append([float(row[c]) for c in SIEVE_COLUMNS])
        except (TypeError, ValueError):
            raise ValueError(f"psd: {path}, row {number}: expected numbers for "
                             f"{', '.join(SIEVE_COLUMNS)}, got {dict(row)}") from None
    data = np.array(rows, dtype=float).reshape(-1, 2)
    data = data[np.argsort(data[:, 0])]
    sieve, retained = data[:, 0], data[:, 1]
    problem = None
    if len(data) < 3:
        problem = f"at least 3 sieves (2 size classes) are needed, got {len(data)}"
    elif not np.all(np.isfinite(data)) or sieve[0] <= 0:
        problem = "sieve_mm must be finite and > 0, retained finite"
    elif np.any(np.diff(sieve) <= 0):
        problem = f"two rows share the sieve {sieve[:-1][np.diff(sieve) <= 0][0]:g} mm"
    elif np.any(retained < 0):
        problem = "retained must be >= 0"
    elif retained[-1] != 0:
        problem = (f"the largest sieve, {sieve[-1]:g} mm, retains {retained[-1]:g}: nothing "
                   "bounds those grains from above; add a row for the sieve every grain "
                   "passes, retaining 0")
    elif retained.sum() <= 0:
        problem = "no sieve retains anything"
    if problem:
        raise ValueError(f"psd: {path}: {problem}")
    fractions = retained[:-1] / retained[:-1].sum()
    return bin_distribution(TabulatedDistribution(sieve, fractions), sieve, None,
                            None).scaled(1e-3)


def heap_geometry(width_m: float, gap_m: float, feed_rate_kg_s: float,
                  bulk_density_kg_m3: float, delta_m: float, D_m2_s: float, B: float,
                  k: float) -> dict[str, float]:
    """The :data:`HEAP` parameters as :func:`fipy_seg.geometries.heap.solve_steady` takes
    them (q from the feed: :func:`fipy_seg.physics.kinematics.heap_feed_rate`)."""
    return dict(L=width_m, delta=delta_m, D=D_m2_s, B=B, k=k,
                q=heap_feed_rate(feed_rate_kg_s, gap_m, bulk_density_kg_m3))


def cone_geometry(radius_m: float, feed_radius_m: float, feed_rate_kg_s: float,
                  bulk_density_kg_m3: float, delta_m: float, D_m2_s: float, B: float,
                  k: float) -> dict[str, float]:
    """The :data:`CONE` parameters as :func:`fipy_seg.geometries.cone.solve_steady` takes
    them (Q = feed rate / bulk density); ``ValueError`` in the case's names."""
    if not feed_radius_m < radius_m:
        raise ValueError(f"feed_radius_m must be smaller than radius_m, got feed_radius_m = "
                         f"{feed_radius_m:g} m, radius_m = {radius_m:g} m")
    return dict(R=radius_m, r_feed=feed_radius_m, delta=delta_m, D=D_m2_s, B=B, k=k,
                Q=feed_rate_kg_s / bulk_density_kg_m3)


def heap_case(out: Path, stem: str, mixture: dict, paraview: str = "all",
              figures: bool = True, **values: Any) -> dict[str, Any]:
    """Solve and write a heap case: ``mixture`` holds the diameters [m] and feed (fractions
    or a function of time, and optionally ``rate``), ``values`` the :data:`HEAP`, grid
    (:func:`grid_parameters`) and :data:`TRANSIENT` parameters; ``paraview`` and ``figures``
    as :func:`write_layer_outputs`."""
    from fipy_seg.geometries import heap

    settings = {key: values.pop(key) for key in TRANSIENT}
    geometry = heap_geometry(**{key: values.pop(key) for key in HEAP})
    output = dict(paraview=paraview, figures=figures)
    return {"q_m2_s": geometry["q"],
            **_layer_case(heap, out, stem, {**mixture, **geometry, **values}, settings, output)}


def cone_case(out: Path, stem: str, mixture: dict, segments: int = 48, paraview: str = "all",
              figures: bool = True, **values: Any) -> dict[str, Any]:
    """Solve and write a cone case: as :func:`heap_case` with the :data:`CONE` parameters;
    ``segments`` pieces in the revolved 3D views."""
    from fipy_seg.geometries import cone

    settings = {key: values.pop(key) for key in TRANSIENT}
    geometry = cone_geometry(**{key: values.pop(key) for key in CONE})
    output = dict(paraview=paraview, figures=figures, segments=segments)
    return {"Q_m3_s": geometry["Q"],
            **_layer_case(cone, out, stem, {**mixture, **geometry, **values}, settings, output)}


def _layer_case(geometry: ModuleType, out: Path, stem: str, solve: dict, settings: dict,
                output: dict) -> dict[str, Any]:
    # only a run that writes every ParaView file streams its time series
    series = out / f"{stem}_series" if output["paraview"] == "all" else None
    result = solve_layer_case(geometry, settings["method"], settings["t_end"],
                              settings["steady_tol"], settings["output_every"], series,
                              settings["engine"], **solve)
    if not is_root():
        return {}
    return write_layer_outputs(result, out, stem, **output)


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


STUDY = "B(I) of the study"
"""The recorded closure the closure cases set against the paper's (docs/dem.md: the best
from well mixed)."""

GLASS_DENSITY = 2500.0
"""Density of the glass grains [kg/m^3], as the closure cases' local state takes it."""


def paper_and_study(D_m2_s: float, B: float) -> dict[str, tuple[str, dict[str, Any]]]:
    """The two closures of the closure cases by their names in summary.json: how the figures
    label each, and its keywords to a heap or cone, the paper's (``D``, ``B``) and the
    study's (``segregation``, ``diffusion``: :data:`STUDY`)."""
    from fipy_seg.dem.crossfit import closure_from_record
    from fipy_seg.dem.presets import RECORDED_CLOSURES

    record = next(r for r in RECORDED_CLOSURES if r["closure"] == STUDY)
    study = closure_from_record(record, GLASS_DENSITY)
    return {"paper": (f"paper: B = {B:g}, D = {D_m2_s:.3g} m$^2$/s", dict(D=D_m2_s, B=B)),
            "study": (r"B(I) of the study, $D = C\,\dot\gamma\,\bar{d}^{2}$",
                      dict(segregation=study.segregation, diffusion=study.diffusion))}


def mean_diameter_mm(result: LayerResult, frame: np.ndarray | None = None) -> np.ndarray:
    """The layer's mean diameter [mm] per cell: of the result, or of one of its frames."""
    phi = result.phi if frame is None else frame
    return 1e3 * np.tensordot(result.classes.diameters, phi, axes=1)


def feed_stop_pair(geometry: ModuleType, out: Path, args: dict[str, Any], D_m2_s: float,
                   B: float, stop_s: float, t_end: float, output_every: float, engine: str,
                   written: dict[str, Any]
                   ) -> tuple[dict[str, Any], dict[str, LayerResult], dict[str, tuple]]:
    """The closure cases' runs: for the paper's closure and the study's
    (:func:`paper_and_study`), the layer of ``geometry`` (``args``: mixture, flow, grid)
    steady, and in time with the feed stopping at ``stop_s`` until ``t_end``; each result's
    files written (``written``: :func:`write_layer_outputs`' options). Returns the summary
    (per closure its steady ``deposit_segregation_index_mean`` and ``remix``, the largest
    change of any class in the layer from the stop to ``t_end``), the steady results by
    label, and the mean-diameter panels (result, field) at the stop and at the end."""
    if not stop_s < t_end:
        raise ValueError(f"stop_s must be before t_end = {t_end:g} s, got {stop_s:g} s")

    def rate(t: float) -> float:
        # a time on the stop belongs to the interval that starts there (a breakpoint)
        return 1.0 if t < stop_s * (1 - 1e-12) else 0.0

    summary: dict[str, Any] = {}
    steady_results, stop_panels = {}, {}
    for name, (label, closure) in paper_and_study(D_m2_s, B).items():
        run = {**args, **closure}
        steady = solve_layer_case(geometry, "steady", None, None, None, None, **run)
        stopped = solve_layer_case(geometry, "transient", t_end, None, output_every, None,
                                   engine, rate=rate, breakpoints=(stop_s,), **run)
        if not is_root():
            continue
        at_stop = stopped.history[int(np.argmin(np.abs(stopped.history_axis - stop_s)))]
        steady_summary = write_layer_outputs(steady, out, f"steady_{name}", **written)
        summary[name] = {
            "deposit_segregation_index_mean": steady_summary["deposit_segregation_index_mean"],
            "remix": float(np.abs(stopped.phi - at_stop).max()),
            "steady": steady_summary,
            "feed_stop": write_layer_outputs(stopped, out, f"feed_stop_{name}", **written)}
        steady_results[label] = steady
        stop_panels[f"{label}, at the stop, t = {stop_s:g} s"] = (
            stopped, mean_diameter_mm(stopped, at_stop))
        stop_panels[f"{label}, t = {t_end:g} s"] = (stopped, mean_diameter_mm(stopped))
    return summary, steady_results, stop_panels


def mean_diameter_fields(axes, panels: Mapping[str, tuple[LayerResult, np.ndarray]],
                         fig) -> None:
    """One panel per entry (its title: the key) of a result's grid coloured by a field in
    mm, all on one colour scale with one colour bar beside them."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    values = np.concatenate([field.ravel() for _, field in panels.values()])
    norm = Normalize(float(values.min()), float(values.max()))
    for (name, (result, field)), ax in zip(panels.items(), axes):
        along, across = result.grid.edges
        ax.pcolormesh(along / result.grid.length, across * 1e3, field, norm=norm,
                      cmap="cividis", shading="flat")
        ax.set_title(name, fontsize="medium")
        ax.set_xlabel(f"${result.grid.along_label}$")
        ax.set_ylabel("$z$ [mm]")
        ax.set_xlim(0, 1)
    fig.colorbar(ScalarMappable(norm=norm, cmap="cividis"), ax=axes,
                 label=r"mean diameter $\langle a\rangle$ [mm]", pad=0.02)


def closure_figure_title(path: Path, caption: str) -> str:
    """A closure case's figure title: the case, then ``caption``."""
    return _named(case_label(path.parent), caption)


_SYMBOLS = {"Gamma": r"$\Gamma$", "sigma": r"$\sigma$"}


def _panel_figure(results: Mapping[str, ChuteResult], path: Path, ncols: int,
                  caption: str) -> dict[str, Any]:
    fig, axes = plots.panels(len(results), ncols=ncols,
                             title=_named(case_label(path.parent), caption))
    for (label, result), ax in zip(results.items(), axes):
        title = re.sub(r"\b(Gamma|sigma)\b", lambda m: _SYMBOLS[m.group(1)], label)
        plots.chute_distributions(result, ax=ax, title=title)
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
        results[label].parameters[FIGURE_TITLE] = _named(case_label(out), label)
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
    panel per point; the points' warnings join the running case's
    (:func:`fipy_seg.apps.cases.report_warnings`). ``RuntimeError`` naming the failed
    points if any failed."""
    report = run_sweep(case, {parameter: list(values)}, out / "sweep", fixed=fixed,
                       executor=executor, workers=workers)
    report_warnings(report.warnings)
    if report.failed:
        raise RuntimeError(f"sweep points failed: {report.errors}")
    results = {f"{parameter} = {float(row[parameter]):g}":
               load_result(report.out / row["folder"] / "profile.npz") for row in report.rows}
    return _panel_figure(results, out / figure, 2, caption)


# -- mixtures of species that differ in size and density ---------------------------------

SPECIES_HEAP = {key: p for key, p in HEAP.items() if key != "B"}
"""The :data:`HEAP` parameters of a heap fed a mixture of species: without ``B``, the
prefactor of the size-only law (a :class:`~fipy_seg.physics.species.SpeciesMixture`
segregates by its :class:`~fipy_seg.physics.species.SizeDensityLaw`, Duan et al. 2021)."""

SPECIES_CONE = {key: p for key, p in CONE.items() if key != "B"}
"""The :data:`CONE` parameters of a cone fed a mixture of species (:data:`SPECIES_HEAP`)."""


def species_geometry(kind: str, **values: Any) -> dict[str, float]:
    """The :data:`SPECIES_HEAP` (``kind="heap"``) or :data:`SPECIES_CONE` (``"cone"``)
    parameters as ``solve_steady`` takes them with a mixture of species: those of
    :func:`heap_geometry` or :func:`cone_geometry` without ``B``."""
    make = {"heap": heap_geometry, "cone": cone_geometry}
    if kind not in make:
        raise ValueError(f"kind must be 'heap' or 'cone', got {kind!r}")
    geometry = make[kind](B=None, **values)
    del geometry["B"]
    return geometry


def deposit_mass_fractions(result: LayerResult) -> np.ndarray:
    """Each species' mass fraction in the deposit along the layer, (n, columns); ValueError
    for a size-only result (no densities)."""
    return result.mass_fractions_of(result.deposit)


def species_summary(result: LayerResult,
                    groups: Mapping[str, Sequence[int]] | None = None) -> dict[str, Any]:
    """The deposit of a heap or cone fed a mixture of species by mass.

    ``groups`` names sets of species (an ingredient binned in size: the indices of its
    species), by default each species by its class name (``1.5mm_rho4000``). For each group,
    under ``mass``: its mass fraction in the feed entering now
    (:attr:`~fipy_seg.results.result.LayerResult.current_feed`), the least and the most of
    it in the deposit along the layer, and the deposit's mass averaged over the base (the
    base area times the deposit's mass per volume: at steady state the feed's). Then the
    deposit's segregation index along the layer against the feed by volume (its largest and
    its mean over the base: :func:`layer_summary` has the mean too) and by mass (1/2 sum_i
    |m_i - m_feed,i|).
    """
    if result.densities is None:
        raise ValueError("a size-only result has no densities: species_summary is for a "
                         "mixture of species")
    names = result.class_names
    groups = groups if groups is not None else {name: [i] for i, name in enumerate(names)}
    rho = result.densities
    deposit = deposit_mass_fractions(result)
    feed = result.mass_fractions_of(result.current_feed)
    measure = result.base_measure
    mass = measure * (rho @ result.deposit)              # mass deposited per column
    average = (deposit * mass).sum(axis=1) / mass.sum()
    by_group = {}
    for name, members in groups.items():
        members = list(members)
        share = deposit[members].sum(axis=0)
        by_group[name] = {"species": [names[i] for i in members],
                          "feed": float(feed[members].sum()),
                          "deposit_min": float(share.min()),
                          "deposit_max": float(share.max()),
                          "deposit_average": float(average[members].sum())}
    index = result.deposit_statistics.segregation_index
    by_mass = segregation_index(deposit, feed)
    return {"mass": by_group,
            "deposit_segregation_index_max": float(index.max()),
            "deposit_segregation_index_mean": float(index @ measure / measure.sum()),
            "deposit_segregation_index_by_mass_max": float(by_mass.max()),
            "deposit_segregation_index_by_mass_mean": float(by_mass @ measure / measure.sum())}
