"""The ``fipy-seg`` command: run cases, sweep them, export and re-plot saved results,
benchmark, measure the default grids' accuracy, print versions.

Every command runs with BLAS on one thread (:func:`fipy_seg.apps.cases.one_blas_thread`).
Exit codes: 0 success; 1 the run failed; 2 bad input (unknown case, parameter or value, a
file that is not a saved result, LIGGGHTS missing for ``fipy-seg dem``).
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from fipy_seg.apps.cases import (
    find_case,
    list_cases,
    load_case,
    one_blas_thread,
    parse_overrides,
    run_case,
)
from fipy_seg.base.versions import versions
from fipy_seg.dem.engine import EngineNotFound


def _cmd_run(args, rest: list[str]) -> int:
    module = load_case(args.case)
    run_case(module, rest)
    return 0


def summary_sentence(doc: str | None) -> str:
    """The first sentence of a docstring's first paragraph, whole however its lines break."""
    paragraph = " ".join((doc or "").strip().split("\n\n")[0].split())
    # a sentence ends at a full stop before a capital letter ("Fan et al. (2014)" goes on)
    return re.split(r"(?<=[.!?])\s+(?=[A-Z])", paragraph, maxsplit=1)[0]


def _cmd_list(args, rest) -> int:
    for name in list_cases():
        print(f"{name:28s} {summary_sentence(load_case(find_case(name)).__doc__)}")
    return 0


def _cmd_export(args, rest) -> int:
    from fipy_seg.results.result import LayerResult
    from fipy_seg.results.storage import load_result
    from fipy_seg.results.vtu import export_lab_series, export_layer_views, export_result

    result = load_result(args.result)
    out = Path(args.out) if args.out else Path(args.result).with_suffix("")
    files = export_result(result, out)
    if isinstance(result, LayerResult):
        files += export_layer_views(result, out)
        try:
            files += export_lab_series(result, path=out.with_name(out.name + "_lab_series"))
        except ValueError as err:     # a transient saved without its history
            print(f"fipy-seg: no lab-frame time series: {err}", file=sys.stderr)
    for f in files:
        print(f)
    return 0


def free_path(path: Path) -> Path:
    """``path`` if no file is there, else the first of ``<stem>_2<suffix>``,
    ``<stem>_3<suffix>`` ... that is free."""
    k = 2
    free = path
    while free.exists():
        free = path.with_name(f"{path.stem}_{k}{path.suffix}")
        k += 1
    return free


def _cmd_plot(args, rest) -> int:
    from fipy_seg.apps.casekit import FIGURE_TITLE
    from fipy_seg.results import figures as plots
    from fipy_seg.results.storage import load_result

    result = load_result(args.result)
    target = Path(args.out) if args.out else Path(args.result).with_suffix(".png")
    out = target if args.force else free_path(target)
    # the title the case gave its figure, else the figure's own (geometry and solve)
    plots.save(plots.overview(result, title=result.parameters.get(FIGURE_TITLE)), out)
    if out != target:
        print(f"fipy-seg: {target} exists and is kept (--force replaces it)", file=sys.stderr)
    print(out)
    return 0


def _cmd_versions(args, rest) -> int:
    for key, value in versions(("fipy", "numpy", "scipy", "meshio", "pyvista",
                                "matplotlib")).items():
        print(f"{key:12s} {value}")
    return 0


TOOLS = {
    "bench": ("fipy_seg.apps.bench", "benchmark table (options: fipy-seg bench --help)"),
    "accuracy": ("fipy_seg.apps.accuracy", "deposit errors of the default heap and cone grids "
                 "against 4x finer cells (options: fipy-seg accuracy --help)"),
    "scaling": ("fipy_seg.apps.scaling", "MPI strong-scaling table of the heap transient "
                "(options: fipy-seg scaling --help)"),
}
"""Tools with a parser of their own: name -> (module with main(argv), help)."""


def _tool(module: str):
    def run(args, rest) -> int:
        return importlib.import_module(module).main(rest)
    return run


def _cmd_sweep(args, rest) -> int:
    from fipy_seg.apps.sweep import parse_grid, run_sweep

    path = find_case(args.case)
    module = load_case(path)
    grid = parse_grid(args.grid, module.PARAMETERS)
    fixed = parse_overrides(args.set, module.PARAMETERS)
    out = Path(args.out) if args.out else Path("out") / f"sweep_{path.stem}"
    report = run_sweep(path, grid, out, fixed=fixed, quick=args.quick, executor=args.executor,
                       workers=args.workers, address=args.address, progress=args.progress)
    print(f"{path.stem} sweep: {len(report.rows)} points, {report.ran} run, "
          f"{report.skipped} already done, {report.failed} failed; index: {report.index}")
    text = report.warning_text()
    if text:
        print(text)
    for pid, error in report.errors.items():
        print(f"  {pid}: {error}", file=sys.stderr)
    return 1 if report.failed else 0


def _cmd_dem(args, rest) -> int:
    from fipy_seg.apps.cases import literal
    from fipy_seg.dem.engine import find_liggghts
    from fipy_seg.dem.pipeline import run_pipeline
    from fipy_seg.dem.presets import PRESETS, preset

    changes = {}
    for item in args.set:
        name, sep, text = item.partition("=")
        known = set(PRESETS[args.preset]) | set(DEM_FIELDS)
        if not sep or name not in known:
            raise ValueError(f"--set {item!r}: expected name=value with name one of "
                             f"{sorted(known)}")
        changes[name] = literal(text)
    setup, window = preset(args.preset, **changes)
    if not args.no_run:
        find_liggghts()                     # a clear error before any work
    summary = run_pipeline(setup, window, args.out, progress=args.progress,
                           run=not args.no_run)
    print(f"DEM chute ({args.preset}): {summary['grains']} grains, {summary['flow_time_s']:g} s "
          f"of flow, steady over the window: {summary['steadiness']['steady']}")
    if "size_and_density" in summary:
        sd = summary["size_and_density"]
        print(f"  size ratio {sd['size_ratio']:.3g}, density ratio {sd['density_ratio']:.3g}: "
              f"measured: {sd['measured']} (top half {sd['large_top_half']:.3f}, bottom "
              f"half {sd['large_bottom_half']:.3f}); Duan et al. (2021): {sd['predicted']}")
        fits = ", ".join(f"{sd[key]['L1_max']:.3f} ({sd[key]['L1_max_core']:.3f}) {label}"
                         for key, label in (("model_no_fitting", "no fitting"),
                                            ("model_calibrated", "k calibrated"),
                                            ("model_calibrated_pair", "A, B calibrated")))
        print(f"  model vs DEM, L1 max (over the core): {fits}; files in {args.out}")
        return 0
    cal, before, after = (summary["calibration"], summary["model_no_fitting"],
                          summary["model_calibrated"])
    print(f"  fitted B = {cal['B']:.3g} +/- {cal['B_error']:.2g} (paper 0.26), "
          f"D = ({cal['D_coefficient']:.3g} +/- {cal['D_coefficient_error']:.2g}) "
          f"gammadot dbar^2")
    print(f"  model vs DEM, L1 max: {before['L1_max']:.3f} with no fitting, "
          f"{after['L1_max']:.3f} calibrated; files in {args.out}")
    return 0


DEM_FIELDS = ("depth", "box", "angle", "density", "densities", "contact", "contact_time",
              "youngs_modulus", "poisson", "restitution", "friction", "base", "base_contact",
              "base_diameter", "base_size_range", "sidewall_friction", "timestep",
              "settle_time", "flow_time", "chunk_time", "dump_interval", "seed")
"""Inputs of a DEM chute that ``fipy-seg dem chute --set`` can change."""


# commands that hand the rest of the command line to a parser of their own
_FORWARDED = ("run", *TOOLS)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fipy-seg", description=(
        "Size segregation of flowing granular mixtures (Schlick et al. 2016) on FiPy."))
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a case: fipy-seg run CASE [--quick] [--set NAME=VALUE] "
                                     "[--out DIR]; fipy-seg run CASE --help lists its parameters",
                         add_help=False)
    run.add_argument("case", help="case name (see 'fipy-seg list') or path to a case script")
    run.set_defaults(func=_cmd_run)
    sub.add_parser("list", help="list the cases").set_defaults(func=_cmd_list)
    exp = sub.add_parser("export", help="write a saved result (.npz) for ParaView: the result "
                         "(VTU, or PVD + VTUs with a history) and, for a heap or cone, every "
                         "view: the x10 layer, the bed and the layer in lab coordinates, a "
                         "cone's 3D pile, the lab-frame time series")
    exp.add_argument("result")
    exp.add_argument("--out", help="output path without suffix (default: beside the result)")
    exp.set_defaults(func=_cmd_export)
    plot = sub.add_parser("plot", help="re-plot a saved result (.npz) to a PNG, with the "
                          "title its case gave it; never replaces a file unless --force")
    plot.add_argument("result")
    plot.add_argument("--out", help="PNG path (default: beside the result; if a file is "
                      "there, the first free NAME_2.png, NAME_3.png ...)")
    plot.add_argument("--force", action="store_true", help="replace the PNG if it exists")
    plot.set_defaults(func=_cmd_plot)
    sub.add_parser("versions", help="versions and FiPy solver suite").set_defaults(
        func=_cmd_versions)
    for name, (module, text) in TOOLS.items():
        sub.add_parser(name, help=text, add_help=False).set_defaults(func=_tool(module))
    sweep = sub.add_parser("sweep", help="run a case over a parameter grid (resumable)")
    sweep.add_argument("case", help="case name or path to a case script")
    sweep.add_argument("--grid", metavar="NAME=V1,V2,...", action="append", default=[],
                       help="values of one parameter (repeatable; every combination runs); "
                            "a bracketed list for values with commas: 'feed=[(1, 0), (0, 1)]'")
    sweep.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                       help="a parameter fixed for every point (repeatable)")
    sweep.add_argument("--quick", action="store_true", help="start from the case's coarse settings")
    sweep.add_argument("--out", help="sweep folder (default out/sweep_<case>)")
    sweep.add_argument("--executor", default="process", choices=["process", "serial", "dask"],
                       help="where points run (default: a local process pool)")
    sweep.add_argument("--workers", type=int, help="worker processes (default: the cores)")
    sweep.add_argument("--address", help="Dask scheduler address, e.g. tcp://host:8786")
    sweep.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                       help="progress bar (default: only on a terminal)")
    sweep.set_defaults(func=_cmd_sweep)
    dem = sub.add_parser("dem", help="a DEM (LIGGGHTS) chute of the mixture, its profiles and "
                                     "the model against it, with calibration")
    dem_sub = dem.add_subparsers(dest="dem_command", required=True)
    chute = dem_sub.add_parser("chute", help="periodic inclined chute: run, measure, compare")
    chute.add_argument("--preset", default="tiny", choices=["tiny", "validation", "paper"],
                       help="tiny: a minute, for tests; validation: the recorded run (an hour); "
                            "paper: the paper's chute (sidewalls, lattice base, log-normal, "
                            "28 deg; an hour and a half)")
    chute.add_argument("--out", required=True, help="output folder (the run goes in OUT/run)")
    chute.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                       help="change an input: diameters, fractions, window=(t0, t1), "
                            "angle, depth, box, contact_time, friction, seed, ... (repeatable)")
    chute.add_argument("--no-run", action="store_true",
                       help="analyse the frames already in OUT/run without running LIGGGHTS")
    chute.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                       help="progress bar (default: only on a terminal)")
    chute.set_defaults(func=_cmd_dem)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = parser()
    if argv[:1] and argv[0] in _FORWARDED:
        # the case (or tool) parses its own options, so that --help lists its parameters
        head = 2 if argv[0] == "run" else 1
        args, rest = p.parse_args(argv[:head]), argv[head:]
    else:
        args, rest = p.parse_args(argv), []
    try:
        with one_blas_thread():
            return args.func(args, rest)
    except (LookupError, FileNotFoundError, ValueError, TypeError, EngineNotFound) as err:
        print(f"fipy-seg: error: {err}", file=sys.stderr)
        return 2
    except Exception as err:  # a failed run: one line, not a traceback
        print(f"fipy-seg: {args.command} failed: {type(err).__name__}: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
