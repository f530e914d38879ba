"""Parameter sweeps over any case script, on a local process pool or Dask distributed.

A sweep runs a case (``cases/*.py``, :mod:`fipy_seg.apps.cases`) once for every point
of a parameter grid (the Cartesian product of the values given per parameter), each point in
its own folder ``<out>/<point id>/`` holding the case's files, a ``point.json`` (what the
folder holds: the case, the point's grid values and all its parameters) and a
``summary.json``, and keeps an index table ``<out>/index.csv``: one row per point ever run
into ``out`` (its parameters, status, wall time, folder and the case's scalar headline
numbers). A later sweep into the same folder adds its points to the index; a point run again
replaces its own row.

* **Point ids** (:func:`point_id`) are readable and unique: ``Gamma-10.0_sigma-0.4_c080b55a``,
  the grid values in parameter-name order, then 8 hex digits of a SHA-256 of the exact
  values, so two points whose values read alike still get two folders.
* **Resumable.** A point is done when its folder's ``point.json`` and ``summary.json`` hold
  the same case and exactly the same parameters; a rerun of the same sweep skips it. A point
  runs in ``<id>.partial/`` and is renamed into place only when it succeeds, so an
  interrupted or failed point leaves no folder that looks finished (and is run again next
  time).
* **Each point runs as a case does** (:func:`~fipy_seg.apps.cases.case_run`): BLAS on one
  thread in every worker (a pool of one process per core would otherwise start a BLAS
  thread per core in each), and its warnings caught, kept in its ``summary.json`` with
  what each means for the result, and counted once for the sweep
  (:meth:`SweepReport.warning_text`) instead of printed by every worker.
* **Executors**, all through :class:`concurrent.futures.Executor`: ``"process"`` (a local
  process pool, the default), ``"serial"`` (one by one in this process) and ``"dask"`` (a
  Dask ``distributed`` cluster at ``address``, or a local one;
  ``pip install 'fipy_seg[dask]'``). Dask's schedulers run on clusters under SLURM, PBS and
  the like (``dask-jobqueue``) and take the address of the scheduler they start.

Workers import the case script by path, so on a cluster the checkout must be visible at the
same path on every node (a shared file system) and fipy_seg installed in the workers' Python.
Local workers (the process pool, a local Dask cluster) start by importing the script that
started the sweep (multiprocessing's spawn), so a script must call :func:`run_sweep` under
``if __name__ == "__main__":``; a call outside it is refused at once with a ``RuntimeError``
saying so, and a pool that breaks (a worker that died) stops the sweep with one such error
rather than failing every point.
"""

from __future__ import annotations

import ast
import csv
import hashlib
import inspect
import itertools
import json
import os
import re
import shutil
import sys
import time
import tokenize
import traceback
from collections.abc import Iterable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass, field
from multiprocessing import get_context
from os import PathLike
from pathlib import Path
from types import ModuleType
from typing import Any

from tqdm.auto import tqdm

from fipy_seg.apps.cases import (
    Parameter,
    case_run,
    check_parameter,
    defaults,
    find_case,
    literal,
    load_case,
    merge_warnings,
    split_assignment,
    warning_lines,
    watch_parent,
)
from fipy_seg.base.atomic import atomic_path
from fipy_seg.base.checks import integer, optional

EXECUTORS = ("process", "serial", "dask")
"""Names accepted by :func:`run_sweep`'s ``executor``."""

SUMMARY = "summary.json"
INDEX = "index.csv"
POINT = "point.json"
"""In every point's folder: the case, the point's grid values and all its parameters."""

HASH_DIGITS = 8
"""Hex digits of the SHA-256 of the exact values that end every point id."""

READABLE_CHARS = 100
"""Longest readable part of a point id (file names stop at 255 bytes)."""

_UNSAFE = re.compile(r"[^A-Za-z0-9_.,+-]+")
"""Runs of characters kept out of folder names (shell and file-system specials, spaces)."""


def grid_points(grid: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """Every combination of the values in ``grid`` (the last parameter varies fastest)."""
    lists = {}
    for name, values in grid.items():
        if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
            raise ValueError(f"grid[{name!r}] must be a list of values, got {values!r}")
        lists[name] = list(values)
        if not lists[name]:
            raise ValueError(f"grid[{name!r}] is empty")
    return [dict(zip(lists, combo)) for combo in itertools.product(*lists.values())]


def point_id(point: Mapping[str, Any]) -> str:
    """The folder name of a grid point: readable, and unique through a hash of its values.

    ``name-value`` for each parameter in name order, joined by ``_``, then ``_`` and the first
    :data:`HASH_DIGITS` hex digits of the SHA-256 of the point as JSON with sorted keys (the
    exact values: ``10.0`` and ``10`` differ), e.g. ``Gamma-10.0_sigma-0.4_c080b55a``. A
    sequence reads ``1.0,11.5``; each run of characters other than ASCII letters, digits and
    ``_ . , + -`` becomes ``~``; the readable part is cut at :data:`READABLE_CHARS` and is
    ``defaults`` for a point with no parameters.

    Parameters
    ----------
    point : mapping
        Parameter name -> value of one grid point.

    Returns
    -------
    str
        The id. The readable part alone can repeat (cut, or values that read alike); the hash
        keeps ids of different points apart. The same values in any order give the same id.
    """
    text = "_".join(f"{name}-{_readable(point[name])}" for name in sorted(point))
    text = _UNSAFE.sub("~", text)[:READABLE_CHARS] or "defaults"
    exact = json.dumps(dict(point), sort_keys=True, separators=(",", ":"), default=str)
    return f"{text}_{hashlib.sha256(exact.encode()).hexdigest()[:HASH_DIGITS]}"


def _readable(value: Any) -> str:
    if isinstance(value, (tuple, list)):
        return ",".join(_readable(v) for v in value)
    return str(value)


def parse_grid(items: Sequence[str], parameters: Mapping[str, Parameter]
               ) -> dict[str, list[Any]]:
    """``["Gamma=3,10,30", "sigma=[0.2, 0.4]"]`` -> ``{"Gamma": [3.0, 10.0, 30.0], ...}``.

    Values are Python literals, either comma separated or a bracketed list (needed when the
    values themselves hold commas: ``feed=[(0.5, 0.5), (0.2, 0.8)]``); names and values are
    checked against the case's parameters (``ValueError`` naming the parameter).
    """
    grid = {}
    for item in items:
        name, text = split_assignment(item, parameters, "name=v1,v2,...")
        text = text.strip()
        if text.startswith("["):
            try:
                values = list(ast.literal_eval(text))
            except (ValueError, SyntaxError):
                raise ValueError(f"{name}: {text!r} is not a bracketed list of values") from None
        else:
            values = [literal(v.strip()) for v in text.split(",")]
        grid[name] = [parameters[name].check(name, v) for v in values]
    return grid


@dataclass
class SweepReport:
    """What a sweep did: its points' index rows (one per point, in grid order), the counts,
    the rows that earlier sweeps into the same folder left in the index, and the warnings
    its points raised (:func:`~fipy_seg.apps.cases.merge_warnings`: one entry per kind,
    counted, with the ``points`` that raised it; each point's ``summary.json`` has its own)."""

    out: Path
    rows: list[dict[str, Any]]
    ran: int = 0
    skipped: int = 0
    failed: int = 0
    errors: dict[str, str] = field(default_factory=dict)
    earlier: list[dict[str, str]] = field(default_factory=list)
    warnings: list[dict[str, Any]] = field(default_factory=list)

    @property
    def index(self) -> Path:
        return self.out / INDEX

    def warning_text(self) -> str:
        """The sweep's warnings for a reader, once: how many, in how many points, then one
        line in plain words per kind (what it means for the results); empty without any."""
        if not self.warnings:
            return ""
        count = sum(w["count"] for w in self.warnings)
        points = {p for w in self.warnings for p in w["points"]}
        head = (f"{count} warning{'s' * (count != 1)} in {len(points)} of {len(self.rows)} "
                f"points, explained below (in full in each point's {SUMMARY})")
        return "\n".join([head, *warning_lines(self.warnings)])

    def add_warnings(self, pid: str, record: Mapping[str, Any]) -> None:
        """Count the warnings a point's record holds (none in a record written before
        points kept them)."""
        tagged = [{**w, "points": [pid]} for w in record.get("warnings", [])]
        self.warnings = merge_warnings([*self.warnings, *tagged])

    @property
    def index_rows(self) -> list[dict[str, Any]]:
        """The rows ``index.csv`` holds: the earlier rows in their order, each replaced by this
        sweep's row of the same id, then this sweep's other points; one row per id."""
        new = {row["id"]: row for row in self.rows if row}
        merged, seen = [], set()
        for row in self.earlier:
            pid = row.get("id")
            if pid in seen:
                continue
            seen.add(pid)
            merged.append(new.get(pid, row))
        return merged + [row for pid, row in new.items() if pid not in seen]


def _canonical(value: Any) -> Any:
    """Parameters as JSON gives them back (tuples become lists), for comparisons."""
    return json.loads(json.dumps(value, default=str))


def _read_json(path: Path) -> dict | None:
    try:
        saved = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return saved if isinstance(saved, dict) else None


def _done(folder: Path, case: str, point: Mapping[str, Any], params: Mapping[str, Any]
          ) -> dict | None:
    """The saved summary of a finished point, or None if the point has to run.

    Finished means the folder says it holds exactly this point: its ``point.json`` and
    ``summary.json`` give this case and these parameters (a folder name alone could be shared).
    """
    holds, saved = _read_json(folder / POINT), _read_json(folder / SUMMARY)
    if holds is None or saved is None:
        return None
    exact = _canonical(dict(params))
    if (holds.get("case"), holds.get("point"), holds.get("parameters")) != \
            (case, _canonical(dict(point)), exact):
        return None
    if saved.get("case") != case or saved.get("parameters") != exact:
        return None
    return saved


def _check_folder(folder: Path, point: Mapping[str, Any]) -> None:
    """``ValueError`` if ``folder`` holds another point (two points with one id: the hash
    collided), rather than overwriting that point's results."""
    holds = _read_json(folder / POINT)
    if holds is not None and holds.get("point") != _canonical(dict(point)):
        raise ValueError(f"{folder} holds the point {holds.get('point')}, not {dict(point)}: "
                         "two points share a folder id; sweep into another folder")


def run_point(case_path: str, params: dict[str, Any], folder: str,
              point: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run one case with ``params`` (all its parameters) into ``folder``, atomically.

    The case writes into ``<folder>.partial``, which becomes ``folder`` when it succeeds;
    the returned record (also ``summary.json``) holds the case name, parameters, the case's
    summary, the warnings it raised (:func:`~fipy_seg.apps.cases.warning_summary`: each
    with its count, source and meaning) and the wall time. ``point.json`` (the case,
    ``point``: the grid values, by default all of ``params``, and ``params``) is written
    first, so that even an unfinished folder says what it holds. Runs in a worker:
    everything it needs is in its arguments; the case runs as a case does
    (:func:`~fipy_seg.apps.cases.case_run`: BLAS on one thread, so that the workers of a
    pool do not oversubscribe the cores, and no warning printed).
    """
    module = load_case(case_path)
    folder = Path(folder)
    partial = folder.with_name(folder.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    holds = {"id": folder.name, "case": Path(case_path).stem,
             "point": _canonical(params if point is None else point),
             "parameters": _canonical(params)}
    (partial / POINT).write_text(json.dumps(holds, indent=1))
    start = time.perf_counter()
    try:
        with case_run(holds["case"], partial) as run:
            summary = module.run(partial, **params)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    record = {"case": holds["case"], "parameters": _canonical(params),
              "summary": _canonical(summary), "warnings": _canonical(run.warnings),
              "wall_time_s": round(time.perf_counter() - start, 3)}
    (partial / SUMMARY).write_text(json.dumps(record, indent=1))
    shutil.rmtree(folder, ignore_errors=True)
    os.replace(partial, folder)
    return record


LOCK = ".sweep.lock"


@contextmanager
def folder_lock(out: Path) -> Iterator[None]:
    """Hold ``<out>/.sweep.lock`` (this process's id) while a sweep runs in ``out``.

    A second sweep in the same folder fails at once with ``RuntimeError``; a lock left by a
    process that no longer runs (a killed sweep) is taken over.
    """
    lock = out / LOCK
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            try:
                owner = int(lock.read_text() or 0)
            except (OSError, ValueError):
                owner = 0
            if owner and _alive(owner):
                raise RuntimeError(f"another sweep (process {owner}) is running in {out}; "
                                   f"wait for it, or remove {lock} if it is gone") from None
            lock.unlink(missing_ok=True)
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(str(os.getpid()))
        break
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextmanager
def _executor(kind: str, workers: int | None, address: str | None):
    if kind == "process":
        # spawn: workers start clean (no inherited threads or FiPy state)
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                                 initializer=watch_parent, initargs=(os.getpid(),)) as pool:
            yield pool
    elif kind == "dask":
        try:
            from distributed import Client, LocalCluster
        except ImportError as err:
            raise ImportError("executor='dask' needs Dask distributed: "
                              "pip install 'fipy_seg[dask]'") from err
        if address is None:
            with LocalCluster(n_workers=workers or os.cpu_count(), threads_per_worker=1,
                              processes=True, dashboard_address=None) as cluster, \
                    Client(cluster) as client:
                yield client.get_executor()
        else:
            with Client(address) as client:
                yield client.get_executor()
    else:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {kind!r}")


def _outcomes(kind: str, workers: int | None, address: str | None, path: Path,
              pending: dict[int, tuple[dict, dict, Path]]) -> Iterator[tuple[int, Any]]:
    """(point index, record or the exception it raised), as the points finish; ``pending``
    maps a point's index to its grid values, all its parameters and its folder."""
    if kind == "serial":
        for k, (point, params, folder) in pending.items():
            yield k, _attempt(run_point, str(path), params, str(folder), point)
        return
    with _executor(kind, workers, address) as pool:
        futures = {pool.submit(run_point, str(path), params, str(folder), point): k
                   for k, (point, params, folder) in pending.items()}
        left = len(futures)
        for future in as_completed(futures):
            try:
                outcome = future.result()
            except BrokenProcessPool:
                # a dead worker breaks the whole pool: every point still queued would fail
                # the same way, so stop with the likely reasons instead of one "failed" row
                # each (BrokenProcessPool's own text says no more than this message)
                raise RuntimeError(_broken_pool_message(left, len(futures))) from None
            except Exception as err:  # noqa: BLE001 - one bad point must not stop a sweep
                outcome = err
            left -= 1
            yield futures[future], outcome


def _attempt(fn, *args) -> Any:
    try:
        return fn(*args)
    except Exception as err:  # noqa: BLE001 - one bad point must not stop a sweep
        return err


GUARD_EXAMPLE = 'if __name__ == "__main__":\n    run_sweep(...)'
"""How a script must call :func:`run_sweep` when the sweep runs on local worker processes."""

_WHY_GUARD = ("Worker processes start by importing the script that started the sweep "
              "(multiprocessing's spawn start method), so a call outside the guard runs the "
              "sweep again in every worker and the pool breaks before any point runs. Call it "
              "under the guard:\n\n" + "".join(f"    {line}\n" for line in
                                              GUARD_EXAMPLE.splitlines()))


def _broken_pool_message(left: int, total: int) -> str:
    return (f"the sweep's process pool broke: a worker process ended abruptly, {left} of "
            f"{total} points did not run (the finished ones are kept; a rerun resumes). A "
            "worker ends so when it is killed (out of memory, a crash inside the case: run "
            "one point with executor='serial' to see it) or when it cannot start, most often "
            "because the script calls run_sweep outside an `if __name__ == \"__main__\":` "
            "block. " + _WHY_GUARD)


def _check_main_guard(executor: str, address: str | None) -> None:
    """``RuntimeError`` if this call would run again in every worker the sweep starts.

    Workers started by multiprocessing's spawn method (the process pool, a local Dask
    cluster) first run the main script again, as ``__mp_main__``. A call of run_sweep outside
    ``if __name__ == "__main__":`` then repeats in each of them and breaks the pool before
    any point runs (every point used to fail with ``BrokenProcessPool``). Refused here, before
    any work: in a worker that is importing the script (a module-level frame of
    ``__mp_main__`` calls this), and in the main process when the main script's module-level
    statement that leads here lies outside every guard.
    """
    # (file, line, globals) of the module-level statements on the stack, innermost first;
    # no frame objects are kept, so no reference cycle through this function's locals
    calls = []
    frame = inspect.currentframe()
    while frame is not None:
        if frame.f_code.co_name == "<module>":
            calls.append((frame.f_code.co_filename, frame.f_lineno, frame.f_globals))
        frame = frame.f_back
    del frame
    for filename, line, names in calls:
        if names.get("__name__") == "__mp_main__":
            raise RuntimeError(f"run_sweep is called while a worker process imports the main "
                               f"script ({filename}, line {line}), outside an "
                               "`if __name__ == \"__main__\":` block. " + _WHY_GUARD)
    if executor == "serial" or (executor == "dask" and address is not None):
        return                                # no local worker processes to start
    main = sys.modules.get("__main__")
    if main is None or not _spawn_reruns(main):
        return
    for filename, line, names in calls:
        if names is vars(main):
            if _outside_guard(filename, line):
                raise RuntimeError(f"run_sweep(executor={executor!r}) is called from "
                                   f"{filename}, line {line}, outside an "
                                   "`if __name__ == \"__main__\":` block. " + _WHY_GUARD)
            return


def _spawn_reruns(main: ModuleType) -> bool:
    """Whether multiprocessing's spawn runs the main module again in each new process (the
    rules of ``multiprocessing.spawn.get_preparation_data`` and ``_fixup_main_from_*``: not
    a package's ``__main__``, not an interactive session without a file, not IPython)."""
    name = getattr(getattr(main, "__spec__", None), "name", None)
    if name is not None:
        return name != "__main__" and not name.endswith(".__main__")
    path = getattr(main, "__file__", None)
    return path is not None and Path(path).stem != "ipython"


def _outside_guard(filename: str, line: int) -> bool:
    """Whether ``line`` of the script ``filename`` lies outside every
    ``if __name__ == "__main__":`` block (False when the source cannot be read: no verdict,
    so the broken-pool error is the fallback)."""
    try:
        with tokenize.open(filename) as fh:
            tree = ast.parse(fh.read())
    except (OSError, SyntaxError, ValueError):
        return False
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and isinstance(node.test, ast.Compare) \
                and len(node.test.ops) == 1:
            sides = (node.test.left, node.test.comparators[0])
            names = [isinstance(n, ast.Name) and n.id == "__name__" for n in sides]
            mains = [isinstance(n, ast.Constant) and n.value == "__main__" for n in sides]
            if sorted(names) != [False, True] or [not n for n in names] != mains:
                continue
            op = node.test.ops[0]
            block = node.body if isinstance(op, ast.Eq) else \
                node.orelse if isinstance(op, ast.NotEq) else []
            if block and block[0].lineno <= line <= block[-1].end_lineno:
                return False
    return True


def run_sweep(case: str | PathLike, grid: Mapping[str, Sequence[Any]],
              out: str | PathLike, fixed: Mapping[str, Any] | None = None,
              quick: bool = False, executor: str = "process", workers: int | None = None,
              address: str | None = None, progress: bool | None = None) -> SweepReport:
    """Run ``case`` at every point of ``grid``; skip the points already done.

    Parameters
    ----------
    case : str or path
        A case name (``chute_lognormal``) or a path to a case script.
    grid : mapping
        Parameter name -> list of values; every combination is one point.
    out : path
        Sweep folder: ``<out>/<point id>/`` per point and ``<out>/index.csv``.
    fixed : mapping, optional
        Parameters set for every point (like ``--set``).
    quick : bool
        Start from the case's ``QUICK`` settings (smoke tests).
    executor : {"process", "serial", "dask"}
        Where points run (see the module docstring).
    workers : int, optional
        Processes (process pool, local Dask cluster); default: the cores.
    address : str, optional
        Scheduler address of a running Dask cluster (``tcp://host:8786``).
    progress : bool or None
        Progress bar over the points; None shows it only on a terminal.

    Returns
    -------
    SweepReport
        ``rows`` (this sweep's index rows, one dict per point, in grid order), counts
        ran/skipped/failed, the error of each failed point and the warnings the points
        raised (:meth:`SweepReport.warning_text` says what they mean, once; no warning is
        printed as it is raised). Failed points are recorded, not raised; ``index.csv``
        (the rows of earlier sweeps into ``out`` merged with these,
        :attr:`SweepReport.index_rows`) is rewritten atomically as points finish.

    Raises
    ------
    RuntimeError
        The call would run again in every local worker (a script without
        ``if __name__ == "__main__":``, see :data:`GUARD_EXAMPLE`), checked before any work;
        or the process pool broke while the sweep ran (the points finished are kept).
    ValueError
        Bad names, values, executor or workers; ``out/index.csv`` is not a sweep index; a
        point's folder holds another point.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    _check_main_guard(executor, address)
    workers = optional(integer, "workers", workers, 1)
    path = find_case(str(case))
    module = load_case(path)
    fixed = dict(fixed or {})
    for name in list(grid) + list(fixed):
        check_parameter(name, module.PARAMETERS)
    grid_points(grid)                         # each value list is a non-empty list
    grid = {name: [module.PARAMETERS[name].check(name, v) for v in values]
            for name, values in grid.items()}
    fixed = {name: module.PARAMETERS[name].check(name, v) for name, v in fixed.items()}
    base = {**defaults(module), **(module.QUICK if quick else {}), **fixed}
    points = grid_points(grid)
    ids = [point_id(p) for p in points]
    if len(set(ids)) != len(ids):
        raise ValueError("grid points give clashing folder names; use distinct values")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with folder_lock(out):
        return _sweep(out, path, points, ids, base, executor, workers, address, progress)


def _sweep(out: Path, path: Path, points: list[dict], ids: list[str], base: dict,
           executor: str, workers: int | None, address: str | None,
           progress: bool | None) -> SweepReport:
    report = SweepReport(out, [{}] * len(points), earlier=_earlier_rows(out))
    pending = {}
    for k, (point, pid) in enumerate(zip(points, ids)):
        params = {**base, **point}
        saved = _done(out / pid, path.stem, point, params)
        if saved is not None:
            report.rows[k] = _row(pid, point, "done", saved)
            report.add_warnings(pid, saved)
            report.skipped += 1
        else:
            _check_folder(out / pid, point)
            pending[k] = (point, params, out / pid)
    bar = tqdm(total=len(points), initial=report.skipped, unit="case", leave=False,
               disable=None if progress is None else not progress)
    try:
        for k, outcome in _outcomes(executor, workers, address, path, pending):
            if isinstance(outcome, Exception):
                report.errors[ids[k]] = "".join(traceback.format_exception_only(outcome)).strip()
                report.rows[k] = _row(ids[k], points[k], "failed", None, report.errors[ids[k]])
                report.failed += 1
            else:
                report.rows[k] = _row(ids[k], points[k], "done", outcome)
                report.add_warnings(ids[k], outcome)
                report.ran += 1
            bar.update(1)
            _write_index(report)
    finally:
        bar.close()
    _write_index(report)
    return report


def _row(pid: str, point: Mapping[str, Any], status: str, record: dict | None,
         error: str = "") -> dict[str, Any]:
    row = {"id": pid, "status": status, **{k: _cell(v) for k, v in point.items()}}
    if record is not None:
        row["wall_time_s"] = record["wall_time_s"]
        row.update({k: _cell(v) for k, v in record["summary"].items()
                    if k != "wall_time_s" and not isinstance(v, dict)})
    row["error"] = error
    row["folder"] = pid if status == "done" else ""
    return row


def _cell(value: Any) -> Any:
    return value if isinstance(value, (int, float, str, bool)) or value is None else \
        json.dumps(value)


def _earlier_rows(out: Path) -> list[dict[str, str]]:
    """The rows of the index earlier sweeps left in ``out`` (kept when it is rewritten);
    ``ValueError`` if ``out/index.csv`` is some other table, rather than overwriting it."""
    if not (out / INDEX).exists():
        return []
    # cells beyond the header (key None) cannot be written back under any column
    rows = [{k: v for k, v in row.items() if k is not None} for row in load_index(out)]
    if rows and "id" not in rows[0]:
        raise ValueError(f"{out / INDEX} is not a sweep index (no id column); "
                         "sweep into another folder")
    return rows


def _merge_columns(columns: list[str], more: Sequence[str]) -> list[str]:
    """``columns`` and the names of ``more`` it lacks, each put before the next name of
    ``more`` that ``columns`` has, so that a new parameter lands among the parameters and
    ``error`` and ``folder`` stay last."""
    merged = list(columns)
    for k, name in enumerate(more):
        if name not in merged:
            later = next((merged.index(n) for n in more[k + 1:] if n in merged), len(merged))
            merged.insert(later, name)
    return merged


def _write_index(report: SweepReport) -> None:
    rows = report.index_rows
    columns: list[str] = []
    for names in dict.fromkeys(tuple(row) for row in rows):
        columns = _merge_columns(columns, names)
    with atomic_path(report.index) as tmp:
        with open(tmp, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=columns, restval="")
            writer.writeheader()
            writer.writerows(rows)


def load_index(out: str | PathLike) -> list[dict[str, str]]:
    """The rows of a sweep's ``index.csv`` (strings, as CSV holds them)."""
    with open(Path(out) / INDEX, newline="") as fh:
        return list(csv.DictReader(fh))
