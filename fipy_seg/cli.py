"""The ``fipy-seg`` command: run cases, export and re-plot saved results, print versions.

Exit codes: 0 success, 1 the run failed, 2 bad command line (unknown case, parameter or file).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from fipy_seg.casekit import load_case, parse_overrides, run_case


def case_dirs() -> list[Path]:
    """Where case scripts are looked up: ``./cases``, then the source checkout's ``cases/``."""
    here = Path(__file__).resolve().parents[1] / "cases"
    return [d for d in (Path.cwd() / "cases", here) if d.is_dir()]


def find_case(name: str) -> Path:
    """A case by name (``chute_fig3``) or by path to its script."""
    path = Path(name)
    if path.suffix == ".py" and path.is_file():
        return path
    for d in case_dirs():
        if (d / f"{name}.py").is_file():
            return d / f"{name}.py"
    known = ", ".join(list_cases()) or "none found"
    raise LookupError(f"unknown case {name!r}; known cases: {known}")


def list_cases() -> list[str]:
    names = []
    for d in case_dirs():
        names += [p.stem for p in sorted(d.glob("*.py")) if p.stem != "run_all"
                  and p.stem not in names]
    return names


def versions() -> dict[str, str]:
    """Versions of fipy_seg and what it runs on, with FiPy's solver suite."""
    import matplotlib
    import meshio
    import numpy
    import pyvista
    import scipy

    import fipy_seg
    from fipy_seg.suite import fp, solver_suite

    return {"fipy_seg": fipy_seg.__version__, "fipy": fp.__version__,
            "solver_suite": solver_suite(), "numpy": numpy.__version__,
            "scipy": scipy.__version__, "meshio": meshio.__version__,
            "pyvista": pyvista.__version__, "matplotlib": matplotlib.__version__,
            "python": sys.version.split()[0]}


def _cmd_run(args) -> int:
    module = load_case(find_case(args.case))
    parse_overrides(args.set, module.DEFAULTS)      # a bad name fails here, in one line
    argv = ["--out", str(args.out)] if args.out else []
    argv += ["--quick"] if args.quick else []
    for item in args.set:
        argv += ["--set", item]
    run_case(module, argv)
    return 0


def _cmd_list(args) -> int:
    for name in list_cases():
        doc = (load_case(find_case(name)).__doc__ or "").strip().splitlines()
        print(f"{name:28s} {doc[0] if doc else ''}")
    return 0


def _saved(path: str):
    from fipy_seg.output import load_result

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"no saved result at {path}")
    return load_result(p)


def _cmd_export(args) -> int:
    from fipy_seg.export import export_result

    result = _saved(args.result)
    out = Path(args.out) if args.out else Path(args.result).with_suffix("")
    for f in export_result(result, out):
        print(f)
    return 0


def _cmd_plot(args) -> int:
    from fipy_seg import plots
    from fipy_seg.results import ChuteResult

    result = _saved(args.result)
    out = Path(args.out) if args.out else Path(args.result).with_suffix(".png")
    if isinstance(result, ChuteResult):
        fig, (left, right) = plots.grid(2)
        plots.chute_distributions(result, ax=left)
        plots.chute_layer_averages(result, ax=right)
    else:
        fig = plots.heap_deposit(result).figure
    plots.save(fig, out)
    print(out)
    return 0


def _cmd_versions(args) -> int:
    for key, value in versions().items():
        print(f"{key:12s} {value}")
    return 0


def _cmd_bench(args) -> int:
    from fipy_seg.bench import run

    run(args.tiny, not args.skip_transient, args.csv)
    return 0


def _cmd_sweep(args) -> int:
    from fipy_seg.sweep import parse_grid, run_sweep

    path = find_case(args.case)
    module = load_case(path)
    grid = parse_grid(args.grid, module.DEFAULTS)
    fixed = parse_overrides(args.set, module.DEFAULTS)
    out = Path(args.out) if args.out else Path("out") / f"sweep_{path.stem}"
    report = run_sweep(path, grid, out, fixed=fixed, quick=args.quick, executor=args.executor,
                       workers=args.workers, address=args.address, progress=args.progress)
    print(f"{path.stem} sweep: {len(report.rows)} points, {report.ran} run, "
          f"{report.skipped} already done, {report.failed} failed; index: {report.index}")
    for pid, error in report.errors.items():
        print(f"  {pid}: {error}", file=sys.stderr)
    return 1 if report.failed else 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fipy-seg", description=(
        "Size segregation of flowing granular mixtures (Schlick et al. 2016) on FiPy."))
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a case by name or path")
    run.add_argument("case", help="case name (see 'fipy-seg list') or path to a case script")
    run.add_argument("--quick", action="store_true", help="coarse settings")
    run.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                     help="override a case parameter (repeatable)")
    run.add_argument("--out", help="output folder (default out/<case>)")
    run.set_defaults(func=_cmd_run)
    sub.add_parser("list", help="list the cases").set_defaults(func=_cmd_list)
    exp = sub.add_parser("export", help="write a saved result (.npz) as VTU, or PVD + VTUs")
    exp.add_argument("result")
    exp.add_argument("--out", help="output path without suffix (default: beside the result)")
    exp.set_defaults(func=_cmd_export)
    plot = sub.add_parser("plot", help="re-plot a saved result (.npz) to a PNG")
    plot.add_argument("result")
    plot.add_argument("--out", help="PNG path (default: beside the result)")
    plot.set_defaults(func=_cmd_plot)
    sub.add_parser("versions", help="versions and FiPy solver suite").set_defaults(
        func=_cmd_versions)
    bench = sub.add_parser("bench", help="benchmark table (wall time, memory, errors)")
    bench.add_argument("--tiny", action="store_true", help="a few small cases (seconds)")
    bench.add_argument("--skip-transient", action="store_true", help="leave out FiPy transients")
    bench.add_argument("--csv", default="out/bench.csv", help="CSV output")
    bench.set_defaults(func=_cmd_bench)
    # listed for help only: main() hands 'scaling' and its options to fipy_seg.scaling
    sub.add_parser("scaling", help="MPI strong-scaling table of the heap transient "
                                   "(options: fipy-seg scaling --help)")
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
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["scaling"]:
        from fipy_seg.scaling import main as scaling_main

        return scaling_main(argv[1:])
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except (LookupError, FileNotFoundError, ValueError) as err:
        print(f"fipy-seg: error: {err}", file=sys.stderr)
        return 2
    except Exception as err:  # a failed run: one line, not a traceback
        print(f"fipy-seg: {args.command} failed: {type(err).__name__}: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
