"""Case scripts: what a case is, where cases are found, and the command line every case has.

A case (a script in ``cases/``) defines

* ``PARAMETERS``: a dict of :class:`Parameter` (default, unit, help) for every input;
* ``QUICK``: coarse overrides for smoke tests;
* ``run(out, **params) -> dict``: solves, writes its files into ``out`` and returns its
  headline numbers,

and ends with ``if __name__ == "__main__": main(sys.modules[__name__])``. :func:`main` gives
every case the same command line (``--help`` lists the parameters with units and defaults;
``--set name=value`` overrides one, its value checked against the parameter's type and
range before anything runs), runs it in :func:`case_run` (BLAS on one thread, the warnings
caught, the case known by name to the figures it draws), and writes ``out/summary.json``
(the parameters, the headline numbers, the warnings in full with what each means for the
result, the files written, the wall time and the versions). It prints one line per case,
and one line in plain words per kind of warning the run raised (:data:`WARNING_MEANINGS`).
Each point of a sweep runs in :func:`case_run` too.

Parameter names: an input that describes the problem carries its unit in its name
(``width_m``, ``delta_m``, ``D_m2_s``, ``feed_rate_kg_s``, ``diameters_mm``, ``switch_s``);
dimensionless inputs (``B``, ``k``, ``sigma``, ``Gamma``) and the settings of a run (``bins``,
``nx``, ``t_end``, ``output_every``, ``steady_tol``) do not, and ``--help`` gives their units.
One name has one meaning in every case.
"""

from __future__ import annotations

import argparse
import ast
import importlib.util
import io
import json
import math
import os
import re
import sys
import textwrap
import threading
import time
import warnings
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager, redirect_stdout
from contextvars import ContextVar
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from types import ModuleType
from typing import Any

from fipy_seg.base.atomic import atomic_path
from fipy_seg.base.versions import versions

SUMMARY = "summary.json"


_INTERVAL = re.compile(r"^([\[(])\s*([^,\s]*)\s*,\s*([^,\s]*)\s*([\])])$")


@dataclass(frozen=True)
class Parameter:
    """One input of a case.

    Attributes
    ----------
    default : object
        Default value (a number, string, tuple of numbers, bool or None).
    unit : str
        Physical unit ("m", "m^2/s", "s", "" for dimensionless).
    help : str
        What it is.
    kind : type or None
        The type values must have when the default does not say (a None default); inferred
        from the default otherwise.
    choices : tuple of str or None
        Allowed values of a string parameter.
    bounds : str or None
        The interval a number (or every entry of a list) must lie in, in the parameter's
        unit, as it is written in maths: ``"(0, 0.5]"``, ``"[0, 1]"``, ``"(0, inf)"``. Wide
        enough for any real heap or chute, narrow enough to catch a value in the wrong unit.
    total : float or None
        What the entries of a list must sum to (volume fractions: 1), within 1e-6.
    """

    default: Any
    unit: str = ""
    help: str = ""
    kind: type | None = None
    choices: tuple[str, ...] | None = None
    bounds: str | None = None
    total: float | None = None

    def __post_init__(self) -> None:
        if self.bounds is not None and not _INTERVAL.match(self.bounds):
            raise ValueError(f"bounds must read like '(0, 0.5]', got {self.bounds!r}")

    @property
    def type(self) -> type | None:
        return self.kind if self.kind is not None else (
            None if self.default is None else type(self.default))

    def describe(self) -> str:
        """What the parameter is, its unit, its allowed values or range."""
        unit = f" [{self.unit}]" if self.unit else ""
        choices = f" (one of {', '.join(self.choices)})" if self.choices else ""
        listed = self.type in (tuple, list)
        bounds = f", {'each ' if listed else ''}in {self.bounds}" if self.bounds else ""
        total = f", summing to {self.total:g}" if self.total is not None else ""
        return f"{self.help}{unit}{choices}{bounds}{total}"

    def check(self, name: str, value: Any) -> Any:
        """``value`` converted to the parameter's type and checked against its bounds;
        ``ValueError`` naming ``name`` and speaking the parameter's unit."""
        want = self.type
        if value is None and (self.default is None or want is None):
            return None
        problem = None
        if want is bool:
            if not isinstance(value, bool):
                problem = "True or False"
        elif want is int:
            if isinstance(value, bool) or not isinstance(value, int):
                problem = "an integer"
        elif want is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                problem = "a number"
            else:
                value = float(value)
        elif want is str:
            if not isinstance(value, str):
                problem = "a string"
            elif self.choices and value not in self.choices:
                problem = f"one of {', '.join(self.choices)}"
        elif want in (tuple, list):
            if not isinstance(value, (tuple, list)):
                problem = "a list, e.g. (1.0, 2.0)"
            else:
                value = tuple(value)
        if problem is None:
            problem = self._out_of_range(value)
        if problem:
            raise ValueError(f"{name} must be {problem}, got {self._shown(value)} "
                             f"({self.help})")
        return value

    def _out_of_range(self, value: Any) -> str | None:
        """What is wrong with a value of the right type (bounds, total), or None."""
        listed = isinstance(value, tuple)
        entries = _entries(value)
        if not all(map(_is_number, entries)):
            return "a list of numbers" if listed and self.bounds else None
        unit = f" {self.unit}" if self.unit else ""
        if self.bounds and not all(_inside(float(v), self.bounds) for v in entries):
            return f"{'a list of numbers each in ' if listed else 'in '}{self.bounds}{unit}"
        if listed and self.total is not None and abs(sum(entries) - self.total) > 1e-6:
            return f"a list summing to {self.total:g} (sum {sum(entries):.6g})"
        return None

    def _shown(self, value: Any) -> str:
        """A value as the user typed it, numbers in the parameter's unit."""
        def text(v: Any) -> str:
            return f"{v:g}" if isinstance(v, float) else repr(v)

        entries = _entries(value)
        shown = "(" + ", ".join(map(text, entries)) + ")" if isinstance(value, tuple) \
            else text(value)
        return f"{shown} {self.unit}" if self.unit and all(map(_is_number, entries)) else shown


def _entries(value: Any) -> tuple:
    """The entries of a list value, or the value alone."""
    return value if isinstance(value, tuple) else (value,)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _inside(value: float, bounds: str) -> bool:
    """Whether ``value`` lies in the interval ``bounds`` (``"(0, 0.5]"``)."""
    opening, low, high, closing = _INTERVAL.match(bounds).groups()
    lo = -math.inf if low in ("", "-inf") else float(low)
    hi = math.inf if high in ("", "inf") else float(high)
    above = value > lo if opening == "(" else value >= lo
    below = value < hi if closing == ")" else value <= hi
    return above and below


def defaults(module: ModuleType) -> dict[str, Any]:
    """The default value of every parameter of a case."""
    return {name: p.default for name, p in module.PARAMETERS.items()}


def case_dirs() -> list[Path]:
    """Where case scripts are looked up: ``./cases``, then the source checkout's ``cases/``."""
    here = Path(__file__).resolve().parents[2] / "cases"
    return [d for d in (Path.cwd() / "cases", here) if d.is_dir()]


def list_cases() -> list[str]:
    """Names of the case scripts found (not ``run_all``)."""
    names: list[str] = []
    for d in case_dirs():
        names += [p.stem for p in sorted(d.glob("*.py")) if p.stem != "run_all"
                  and p.stem not in names]
    return names


def find_case(name: str | PathLike) -> Path:
    """A case by name (``chute_fig3``) or by path to its script; ``LookupError`` if unknown."""
    path = Path(name)
    if path.suffix == ".py" and path.is_file():
        return path
    for d in case_dirs():
        if (d / f"{name}.py").is_file():
            return d / f"{name}.py"
    known = ", ".join(list_cases()) or "none found"
    raise LookupError(f"unknown case {str(name)!r}; known cases: {known}")


def load_case(path: str | PathLike) -> ModuleType:
    """Import a case script by name or path; ``LookupError`` if it is not a case."""
    path = find_case(path)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for attr in ("run", "PARAMETERS", "QUICK"):
        if not hasattr(module, attr):
            raise LookupError(f"{path} is not a case script (no {attr})")
    return module


def check_parameter(name: str, params: Mapping[str, Any]) -> None:
    """``ValueError`` if a case with these parameters has no parameter ``name``."""
    if name not in params:
        raise ValueError(f"unknown parameter {name!r}; this case takes {sorted(params)}")


def split_assignment(item: str, params: Mapping[str, Any], form: str) -> tuple[str, str]:
    """``"Gamma=100"`` -> ``("Gamma", "100")``, the name checked; ``form`` shows the expected
    shape in the error when there is no ``=``."""
    name, sep, text = item.partition("=")
    if not sep:
        raise ValueError(f"{item!r} must look like {form}")
    check_parameter(name, params)
    return name, text


def literal(text: str) -> Any:
    """A Python literal, or the text itself when it is not one (``flux`` -> ``"flux"``)."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def parse_overrides(items: Sequence[str], parameters: Mapping[str, Parameter]
                    ) -> dict[str, Any]:
    """``["Gamma=100", "bins=20"]`` -> ``{"Gamma": 100.0, "bins": 20}``, names and values
    checked (``ValueError`` naming the parameter)."""
    out = {}
    for item in items:
        name, text = split_assignment(item, parameters, "name=value")
        out[name] = parameters[name].check(name, literal(text))
    return out


def parameter_table(parameters: Mapping[str, Parameter]) -> str:
    """The parameters as an aligned text table: name, default, meaning with unit."""
    if not parameters:
        return "parameters: none"
    width = max(len(n) for n in parameters)
    rows = [f"  {name:{width}s}  {p.default!r:>22s}  {p.describe()}"
            for name, p in parameters.items()]
    return "parameters (--set name=value):\n" + "\n".join(rows)


WARNING_MEANINGS: tuple[tuple[str, str, str], ...] = (
    ("PercolationWarning", "fit range",
     "sizes beyond the percolation law's fitted range: some classes differ in size by more "
     "than the factor of 3 over which S = B min(a_i, a_j) ln(a_i/a_j) was fitted. The "
     "solution is computed correctly; how far the most different sizes separate "
     "extrapolates the law (the paper does the same for its wide distributions)."),
    ("PercolationWarning", "non-monotonic",
     "the finest classes percolate out of order: with size ratios above e = 2.7 the law "
     "makes a slightly larger small grain sink faster than a smaller one among much larger "
     "grains. Diffusion keeps the equations well posed and the solution stands; the order "
     "of those finest classes is the law's, not a measurement."),
    ("PercolationWarning", "fitted range of",
     "species outside the fitted range of the segregation coefficients: some pairs' size or "
     "density ratios lie beyond the data the coefficients were fitted to; the solution "
     "extrapolates that fit."),
    ("PercolationWarning", "inertial number outside",
     "the flow leaves the inertial numbers a state-dependent closure was measured or fitted "
     "over (a tabulated B(I) holds its end values beyond its table; a published law is "
     "extrapolated). The solution is computed correctly; where the flow is slower or "
     "faster than the closure's data, its B there is an extrapolation."),
    ("BoundsWarning", "",
     "the result is numerically suspect: its concentrations leave [0, 1], or their sum "
     "leaves 1, by more than the solver tolerance. Refine the grid or tighten the "
     "tolerance before using it."),
    ("UserWarning", "renormalised",
     "fractions rescaled: volume fractions that did not sum exactly to 1 were scaled to sum "
     "to 1; check the feed given."),
)
"""What a warning means for the result, in plain words: (category, text its message
contains, meaning). The case's closing lines say it once per kind of warning; summary.json
keeps the message in full beside it."""


def warning_meaning(category: str, message: str) -> str:
    """The plain-words meaning of a warning (:data:`WARNING_MEANINGS`); for one the cases do
    not expect, its category and first sentence, flagged as unexpected."""
    for kind, text, meaning in WARNING_MEANINGS:
        if category == kind and text in message:
            return meaning
    first = re.split(r"(?<=[.;:])\s", message, maxsplit=1)[0]
    return (f"unexpected {category}: {first} (not a warning this case expects: read it in "
            "full before trusting the result)")


def _source(w: warnings.WarningMessage) -> str:
    """Where a warning was raised: ``module.py:line``, relative to the package."""
    path = Path(w.filename)
    package = Path(__file__).resolve().parents[1]
    try:
        path = path.resolve().relative_to(package.parent)
    except ValueError:
        pass
    return f"{path.as_posix()}:{w.lineno}"


def warning_summary(caught: Iterable[warnings.WarningMessage]) -> list[dict[str, Any]]:
    """Caught warnings as summary.json keeps them: one entry per category, message and
    source, with its ``count`` and its ``meaning`` (:func:`warning_meaning`)."""
    counts = Counter((w.category.__name__, str(w.message), _source(w)) for w in caught)
    return [{"category": c, "message": m, "count": k, "source": where,
             "meaning": warning_meaning(c, m)} for (c, m, where), k in counts.items()]


def merge_warnings(entries: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Entries of :func:`warning_summary` from several runs as one list: one entry per
    category, message and source, the counts added and the ``points`` (where entries name
    the sweep points that raised them) joined, in the order first met."""
    merged: dict[tuple[str, str, str], dict[str, Any]] = {}
    for entry in entries:
        key = (entry["category"], entry["message"], entry["source"])
        if key not in merged:
            merged[key] = {**entry, "count": 0}
            if "points" in entry:
                merged[key]["points"] = []
        merged[key]["count"] += entry["count"]
        if "points" in entry:
            merged[key]["points"] += [p for p in entry["points"]
                                      if p not in merged[key]["points"]]
    return list(merged.values())


def warning_lines(entries: Sequence[Mapping[str, Any]]) -> list[str]:
    """One line per kind of warning in ``entries`` (:func:`warning_summary`): how many, and
    what it means for the result in plain words."""
    meanings: Counter[str] = Counter()
    for w in entries:
        meanings[w["meaning"]] += w["count"]
    return [textwrap.fill(f"[{count}x] {meaning}", width=100, initial_indent="  - ",
                          subsequent_indent="    ") for meaning, count in meanings.items()]


@dataclass
class CaseRun:
    """A case running (:func:`case_run`): its name, the folder it writes into, and after
    the run the warnings it raised (:func:`warning_summary`, with those reported to it by
    runs elsewhere: :func:`report_warnings`)."""

    name: str
    out: Path
    warnings: list[dict[str, Any]] = field(default_factory=list)


_RUNNING: ContextVar[CaseRun | None] = ContextVar("running_case", default=None)


def running_case() -> CaseRun | None:
    """The case whose run is under way here (:func:`case_run`), or None."""
    return _RUNNING.get()


@contextmanager
def case_run(name: str, out: str | PathLike) -> Iterator[CaseRun]:
    """Run a case's code in the block: BLAS on one thread (:func:`one_blas_thread`), every
    warning caught (none reaches the terminal: the caller says what they mean, once) and
    the case known by name (:func:`running_case`: its figures are titled with it). After
    the block the yielded :class:`CaseRun` holds the warnings, merged with those
    :func:`report_warnings` passed on while it ran. The cases (:func:`run_case`) and each
    point of a sweep (:func:`fipy_seg.apps.sweep.run_point`) run this way."""
    run = CaseRun(name, Path(out))
    token = _RUNNING.set(run)
    try:
        with one_blas_thread(), warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                yield run
            finally:
                run.warnings = merge_warnings([*warning_summary(caught), *run.warnings])
    finally:
        _RUNNING.reset(token)


def report_warnings(entries: Iterable[Mapping[str, Any]]) -> None:
    """Pass warnings caught elsewhere (a sweep's points, each in its own :func:`case_run`)
    on to the case running here, so that its summary counts and explains them; outside a
    case's run they stay where they were caught."""
    run = running_case()
    if run is not None:
        run.warnings += [dict(entry) for entry in entries]


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """BLAS (OpenBLAS) on one thread while the block runs, unless ``OPENBLAS_NUM_THREADS``
    is set (then that setting stands).

    The solvers make many small dense LAPACK calls (the column blocks of a layer, Newton
    steps on a few classes); on those OpenBLAS's second thread spins instead of helping:
    heap_feed_switch takes about twice as long with two threads as with one
    (docs/cases/heap.md). threadpoolctl sets the limit on the loaded library, so it applies
    however numpy was imported.
    """
    if "OPENBLAS_NUM_THREADS" in os.environ:
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


def _files(out: Path) -> list[str]:
    return sorted(str(p.relative_to(out)) for p in out.rglob("*")
                  if p.is_file() and p.name != SUMMARY and ".partial" not in p.parts[0])


def run_case(module: ModuleType, argv: Sequence[str] | None = None,
             echo: bool = True) -> dict[str, Any]:
    """Parse a case's command line, run it, write ``summary.json``; returns the record.

    The record holds ``case``, ``parameters``, ``summary`` (what ``run`` returned),
    ``warnings`` (category, message, count, source, meaning: :func:`warning_meaning`),
    ``files`` (relative to the output folder), ``wall_time_s`` and ``versions``.
    """
    from fipy_seg.backends.fipy.parallel import abort_on_error, is_root

    name = Path(module.__file__).stem
    parser = argparse.ArgumentParser(prog=name, description=module.__doc__,
                                     epilog=parameter_table(module.PARAMETERS),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("out") / name,
                        help="output folder (default: out/<case>)")
    parser.add_argument("--quick", action="store_true", help="coarse settings for a smoke test")
    parser.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                        help="override a parameter (repeatable; see the table below)")
    for suite in ("petsc", "trilinos", "scipy"):
        # FiPy reads these from sys.argv when it is imported; accepted here so that the FiPy
        # way of choosing a suite works on case scripts too.
        parser.add_argument(f"--{suite}", action="store_true",
                            help=f"FiPy's {suite} solver suite (as FIPY_SOLVERS={suite})")
    args = parser.parse_args(argv)
    params = defaults(module)
    if args.quick:
        params.update(module.QUICK)
    try:
        params.update(parse_overrides(args.set, module.PARAMETERS))
    except ValueError as err:
        # one line naming the parameter (the usage is one --help away)
        print(f"{name}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    start = time.perf_counter()
    with abort_on_error(), case_run(name, args.out) as run:
        args.out.mkdir(parents=True, exist_ok=True)
        summary = module.run(args.out, **params)
    record = {"case": name, "parameters": params, "summary": summary,
              "warnings": run.warnings, "files": _files(args.out),
              "wall_time_s": round(time.perf_counter() - start, 3),
              "versions": versions()}
    if is_root():
        with atomic_path(args.out / SUMMARY) as tmp:
            Path(tmp).write_text(json.dumps(record, indent=1, default=str))
        if echo:
            print(summary_text(record, args.out))
    return record


def run_cases(paths: Sequence[str | PathLike], argv: Sequence[str] | None = None, *,
              jobs: int = 1) -> list[dict[str, Any]]:
    """Run several case scripts with the same command line, ``jobs`` at a time; returns
    their records (:func:`run_case`) in the order of ``paths``.

    With ``jobs`` > 1 each case runs in a worker process (a fresh interpreter: spawned, not
    forked, so no BLAS thread pool or numba state is inherited; gone if this process is
    killed), and its lines are printed here whole as it finishes. The cases are
    independent and each runs on one BLAS thread, so on a machine with two cores two at a
    time take about half the wall time. After a failure no further case starts; the
    running ones finish (and print), then the first failure is raised, noted with the
    case's name. Under ``mpirun`` the cases run one after another, every rank taking part
    in each.
    """
    from fipy_seg.backends.fipy.parallel import launched_ranks

    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be a positive integer (worker processes), got {jobs!r}")
    scripts = [find_case(p) for p in paths]
    argv = list(argv or [])
    if jobs == 1 or len(scripts) <= 1 or launched_ranks() > 1:
        return [run_case(load_case(path), argv) for path in scripts]
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    records: dict[int, dict[str, Any]] = {}
    waiting = list(enumerate(scripts))[::-1]            # taken from the end: in order
    running: dict[Any, int] = {}
    failure: BaseException | None = None
    pool = ProcessPoolExecutor(max_workers=min(jobs, len(scripts)),
                               mp_context=multiprocessing.get_context("spawn"),
                               initializer=watch_parent, initargs=(os.getpid(),))
    try:
        while waiting or running:
            # no more submitted than run: a case not started can always be held back
            while waiting and failure is None and len(running) < jobs:
                k, path = waiting.pop()
                running[pool.submit(_run_quietly, str(path), argv)] = k
            if not running:
                break
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in done:
                k = running.pop(future)
                error = future.exception()
                if error is None:
                    records[k], text = future.result()
                    print(text, flush=True)
                elif failure is None:
                    error.add_note(f"while running case {scripts[k].stem} ({scripts[k]})")
                    failure = error
    except BaseException:                 # interrupted here: stop the workers, start none
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    if failure is not None:
        raise failure
    return [records[k] for k in range(len(scripts))]


def _run_quietly(path: str, argv: list[str]) -> tuple[dict[str, Any], str]:
    """One case in a worker of :func:`run_cases`: its record and what it printed, to be
    printed whole by the parent (two cases' lines never interleave); if it fails, what it
    printed goes out at once."""
    printed = io.StringIO()
    try:
        with redirect_stdout(printed):
            record = run_case(load_case(path), argv)
    except BaseException:
        sys.stdout.write(printed.getvalue())
        sys.stdout.flush()
        raise
    return record, printed.getvalue().rstrip("\n")


def watch_parent(parent: int) -> None:
    """Worker initializer (:func:`run_cases`, sweeps): exit when the process that started
    the worker is gone (killed), so that no worker outlives it."""
    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(0.5)

    threading.Thread(target=watch, daemon=True).start()


def summary_text(record: Mapping[str, Any], out: Path) -> str:
    """The lines for a finished case: folder, files, time, the number of warnings; then, once
    per kind of warning, what it means for the result in plain words."""
    n_warn = sum(w["count"] for w in record["warnings"])
    kinds = Counter(Path(f).suffix for f in record["files"])
    files = ", ".join(f"{k} {ext.lstrip('.')}" for ext, k in sorted(kinds.items()))
    warn = (f"; {n_warn} warning{'s' * (n_warn != 1)}, explained below (in full in "
            f"{out / SUMMARY})" if n_warn else "")
    lines = [f"{record['case']}: {record['wall_time_s']:.1f} s, wrote {out}/ ({files}){warn}"]
    return "\n".join(lines + warning_lines(record["warnings"]))


def main(module: ModuleType, argv: Sequence[str] | None = None) -> None:
    """Entry point of a case script: ``main(sys.modules[__name__])``; exits 2 on bad input,
    1 when the run fails."""
    try:
        run_case(module, argv)
    except (ValueError, TypeError, LookupError) as err:
        print(f"{Path(module.__file__).stem}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
