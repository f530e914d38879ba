"""The command-line shell shared by the case scripts in ``cases/``.

A case module defines ``DEFAULTS`` (its physical and numerical inputs), ``QUICK`` (coarse
overrides for smoke tests) and ``run(out_dir, **params)``, which solves, writes its files into
``out_dir`` and returns a dict of headline numbers. :func:`main` parses
``--quick``, ``--out`` and ``--set name=value`` overrides, checks the names, and runs it.
"""

from __future__ import annotations

import argparse
import ast
import importlib.util
import json
import re
import time
from collections.abc import Callable, Mapping, Sequence
from os import PathLike
from pathlib import Path
from types import ModuleType
from typing import Any

from fipy_seg.parallel import abort_on_error, is_root


def load_case(path: str | PathLike) -> ModuleType:
    """Import a case script by path; ``LookupError`` if it lacks run, DEFAULTS or QUICK."""
    path = Path(path)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for attr in ("run", "DEFAULTS", "QUICK"):
        if not hasattr(module, attr):
            raise LookupError(f"{path} is not a case script (no {attr})")
    return module


def run_case(module: ModuleType, argv: Sequence[str] | None = None) -> dict:
    """:func:`main` for a module loaded by :func:`load_case`."""
    return main(module.run, module.DEFAULTS, module.QUICK, Path(module.__file__).stem,
                module.__doc__, argv)


def check_parameter(name: str, defaults: Mapping[str, Any]) -> None:
    """``ValueError`` if a case with these ``DEFAULTS`` has no parameter ``name``."""
    if name not in defaults:
        raise ValueError(f"unknown parameter {name!r}; this case takes {sorted(defaults)}")


def split_assignment(item: str, defaults: Mapping[str, Any], form: str) -> tuple[str, str]:
    """``"Gamma=100"`` -> ``("Gamma", "100")``, the name checked; ``form`` shows the expected
    shape in the error when there is no ``=``."""
    name, sep, text = item.partition("=")
    if not sep:
        raise ValueError(f"{item!r} must look like {form}")
    check_parameter(name, defaults)
    return name, text


def literal(text: str) -> Any:
    """A Python literal, or the text itself when it is not one (``flux`` -> ``"flux"``)."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def parse_overrides(items: Sequence[str], defaults: dict[str, Any]) -> dict[str, Any]:
    """``["Gamma=100", "bins=20"]`` -> ``{"Gamma": 100, "bins": 20}``, names checked."""
    return dict((name, literal(text)) for name, text in
                (split_assignment(item, defaults, "name=value") for item in items))


def main(run: Callable[..., dict], defaults: dict[str, Any], quick: dict[str, Any], name: str,
         doc: str | None, argv: Sequence[str] | None = None) -> dict:
    """Parse the command line of a case script and run it; returns ``run``'s summary."""
    parser = argparse.ArgumentParser(prog=name, description=doc,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("out") / name,
                        help="output folder (default: out/<case>)")
    parser.add_argument("--quick", action="store_true", help="coarse settings for a smoke test")
    parser.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                        help=f"override a parameter; defaults: {defaults}")
    for suite in ("petsc", "trilinos", "scipy"):
        # FiPy itself reads these from sys.argv when it is imported; accepted here so that
        # the FiPy way of choosing a suite works on case scripts too.
        parser.add_argument(f"--{suite}", action="store_true",
                            help=f"FiPy's {suite} solver suite (as FIPY_SOLVERS={suite})")
    args = parser.parse_args(argv)
    params = dict(defaults)
    if args.quick:
        params.update(quick)
    try:
        params.update(parse_overrides(args.set, defaults))
    except ValueError as err:
        parser.error(str(err))
    start = time.perf_counter()
    with abort_on_error():
        summary = run(args.out, **params)
    summary["wall_time_s"] = round(time.perf_counter() - start, 3)
    if is_root():
        print(f"{name}: wrote {args.out}/ in {summary['wall_time_s']} s")
        print(json.dumps(summary, indent=1, default=str))
    return summary


def chute_panels(out: Path, runs: dict[str, tuple], constraint: str, cells: int | None,
                 figure: str, ncols: int = 2) -> dict:
    """Solve a set of steady chute problems and draw one c(z, a) panel each (figure 6).

    ``runs`` maps a label to ``(classes, Gamma)``. Writes an NPZ per run (named after the
    label, e.g. ``Gamma_10.npz``) and ``figure`` into ``out``; returns the mean diameter at
    the base and surface of each run.
    """
    from fipy_seg.chute import solve_steady
    from fipy_seg.output import save_result

    results = {}
    for label, (classes, gamma) in runs.items():
        results[label] = solve_steady(classes, None, gamma, constraint, cells=cells)
        stem = re.sub(r"[^\w.]+", "_", label)
        save_result(results[label], out / f"{stem}.npz")
    return _panel_figure(results, out / figure, ncols)


def lognormal_sweep_figure(case: Path, out: Path, parameter: str, values: Sequence,
                           fixed: dict, executor: str, workers: int | None, figure: str) -> dict:
    """Figures 4 and 5: sweep the one-profile case script ``case`` (chute_lognormal) over one
    parameter into ``out/sweep`` (:func:`fipy_seg.sweep.run_sweep`), then one c(z, a) panel
    per point in ``out/figure``; returns the mean diameter at the base and surface per point.
    ``RuntimeError`` naming the failed points if any failed.
    """
    from fipy_seg.output import load_result
    from fipy_seg.sweep import run_sweep

    report = run_sweep(case, {parameter: list(values)}, out / "sweep", fixed=fixed,
                       executor=executor, workers=workers)
    if report.failed:
        raise RuntimeError(f"sweep points failed: {report.errors}")
    results = {f"{parameter} = {float(row[parameter]):g}":
               load_result(report.out / row["folder"] / "chute.npz") for row in report.rows}
    return _panel_figure(results, out / figure, ncols=2)


def _panel_figure(results: dict, path: Path, ncols: int) -> dict:
    """One c(z, a) panel per chute result, titled by its label; the mean diameter at the base
    and surface of each."""
    from fipy_seg import plots

    fig, axes = plots.grid(len(results), ncols=ncols)
    summary = {}
    for (label, result), ax in zip(results.items(), axes):
        plots.chute_distributions(result, ax=ax, title=label)
        summary[label] = {"mean_diameter_base": float(result.mean_diameter[0]),
                          "mean_diameter_surface": float(result.mean_diameter[-1])}
    plots.save(fig, path)
    return summary


def solve_layer_case(geometry: ModuleType, method: str, t_end: float | None,
                     steady_tol: float, **args):
    """Solve a heap or cone case (``geometry`` is :mod:`fipy_seg.heap` or
    :mod:`fipy_seg.cone`) by ``method``: ``"steady"`` (the direct solve) or ``"transient"``
    (FiPy, the path that runs under MPI; to ``t_end`` seconds, or with ``t_end=None`` until
    max |dc/dt| < ``steady_tol``). ``args`` are the geometry's solve arguments."""
    if method == "steady":
        return geometry.solve_steady(**args)
    if method == "transient":
        return geometry.solve_transient(**args, t_end=t_end,
                                        steady_tol=None if t_end else steady_tol, dt_max=5.0)
    raise ValueError(f"method must be 'steady' or 'transient', got {method!r}")


def write_cone_outputs(result, out: Path, segments: int) -> dict:
    """A cone case's files: saved result, deposit CSV, r-z VTU, revolved 3D VTUs of the layer
    and the bed (three quarters of a turn), deposit and field figures; returns the summary."""
    import numpy as np

    from fipy_seg import plots
    from fipy_seg.export import export_cone_3d, export_result
    from fipy_seg.output import save_result, write_heap_csv

    save_result(result, out / "cone.npz")
    write_heap_csv(result, out / "deposit.csv")
    export_result(result, out / "cone")
    export_cone_3d(result, out / "cone", segments=segments, angle=1.5 * np.pi)
    plots.save(plots.heap_deposit(result).figure, out / "deposit.png")
    shown = list(range(result.classes.n))[:: max(1, result.classes.n // 3)]
    fig, axes = plots.grid(len(shown), ncols=1, size=(6.0, 2.0))
    for i, ax in zip(shown, axes):
        plots.heap_field(result, i, ax=ax)
    plots.save(fig, out / "fields.png")
    return {"deposit_area_average": result.deposit_average().tolist(), **layer_summary(result)}


def layer_summary(result) -> dict:
    """Headline diagnostics of a heap or cone result, steady (Newton iterations) or transient
    (steps, solver suite and ranks)."""
    keys = ("max_sum_error", "mass_balance", "newton_iterations", "steps", "steady",
            "solver_suite", "ranks")
    return {key: result.diagnostics[key] for key in keys if key in result.diagnostics}
