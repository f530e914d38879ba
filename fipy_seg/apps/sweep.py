"""Parameter sweeps over any case script, on a local process pool or Dask distributed.

A sweep runs a case (``cases/*.py``, :mod:`fipy_seg.apps.cases`) once for every point
of a parameter grid (the Cartesian product of the values given per parameter), each point in
its own folder ``<out>/<point id>/`` holding the case's files and a ``summary.json``, and keeps
an index table ``<out>/index.csv`` (one row per point: its parameters, status, wall time,
folder and the case's scalar headline numbers).

* **Resumable.** A point is done when its folder holds a ``summary.json`` with the same case
  and parameters; a rerun of the same sweep skips it. A point runs in ``<id>.partial/`` and
  is renamed into place only when it succeeds, so an interrupted or failed point leaves no
  folder that looks finished (and is run again next time).
* **Executors**, all through :class:`concurrent.futures.Executor`: ``"process"`` (a local
  process pool, the default), ``"serial"`` (one by one in this process) and ``"dask"`` (a
  Dask ``distributed`` cluster at ``address``, or a local one;
  ``pip install 'fipy_seg[dask]'``). Dask's schedulers run on clusters under SLURM, PBS and
  the like (``dask-jobqueue``) and take the address of the scheduler they start.

Workers import the case script by path, so on a cluster the checkout must be visible at the
same path on every node (a shared file system) and fipy_seg installed in the workers' Python.
"""

from __future__ import annotations

import ast
import csv
import itertools
import json
import os
import re
import shutil
import threading
import time
import traceback
from collections.abc import Iterable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from contextlib import contextmanager
from dataclasses import dataclass, field
from multiprocessing import get_context
from os import PathLike
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from fipy_seg.apps.cases import (
    Parameter,
    check_parameter,
    defaults,
    find_case,
    literal,
    load_case,
    split_assignment,
)
from fipy_seg.base.atomic import atomic_path
from fipy_seg.base.checks import integer, optional

EXECUTORS = ("process", "serial", "dask")
"""Names accepted by :func:`run_sweep`'s ``executor``."""

SUMMARY = "summary.json"
INDEX = "index.csv"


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
    """A folder name for a grid point, readable: ``Gamma-10_sigma-0.4``."""
    text = "_".join(f"{name}-{value}" for name, value in point.items()) or "defaults"
    return re.sub(r"[^\w.+-]+", "", text.replace(" ", ""))[:120]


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
    """What a sweep did: the index rows (one per point, in grid order) and the counts."""

    out: Path
    rows: list[dict[str, Any]]
    ran: int = 0
    skipped: int = 0
    failed: int = 0
    errors: dict[str, str] = field(default_factory=dict)

    @property
    def index(self) -> Path:
        return self.out / INDEX


def _canonical(value: Any) -> Any:
    """Parameters as JSON gives them back (tuples become lists), for comparisons."""
    return json.loads(json.dumps(value, default=str))


def _done(folder: Path, case: str, params: Mapping[str, Any]) -> dict | None:
    """The saved summary of a finished point, or None if the point has to run."""
    try:
        saved = json.loads((folder / SUMMARY).read_text())
    except (OSError, ValueError):
        return None
    if saved.get("case") != case or saved.get("parameters") != _canonical(dict(params)):
        return None
    return saved


def run_point(case_path: str, params: dict[str, Any], folder: str) -> dict[str, Any]:
    """Run one case with ``params`` (all its parameters) into ``folder``, atomically.

    The case writes into ``<folder>.partial``, which becomes ``folder`` when it succeeds;
    the returned record (also ``summary.json``) holds the case name, parameters, the case's
    summary and the wall time. Runs in a worker: everything it needs is in its arguments.
    """
    module = load_case(case_path)
    folder = Path(folder)
    partial = folder.with_name(folder.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    start = time.perf_counter()
    try:
        summary = module.run(partial, **params)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    record = {"case": Path(case_path).stem, "parameters": _canonical(params),
              "summary": _canonical(summary),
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


def _watch_parent(parent: int) -> None:
    """Worker initializer: exit when the sweep's process is gone (killed), so that no worker
    outlives it."""
    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(0.5)

    threading.Thread(target=watch, daemon=True).start()


@contextmanager
def _executor(kind: str, workers: int | None, address: str | None):
    if kind == "process":
        # spawn: workers start clean (no inherited threads or FiPy state)
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"),
                                 initializer=_watch_parent, initargs=(os.getpid(),)) as pool:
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
              pending: dict[int, dict], folders: list[Path]) -> Iterator[tuple[int, Any]]:
    """(point index, record or the exception it raised), as the points finish."""
    if kind == "serial":
        for k, params in pending.items():
            yield k, _attempt(run_point, str(path), params, str(folders[k]))
        return
    with _executor(kind, workers, address) as pool:
        futures = {pool.submit(run_point, str(path), params, str(folders[k])): k
                   for k, params in pending.items()}
        for future in as_completed(futures):
            yield futures[future], _attempt(future.result)


def _attempt(fn, *args) -> Any:
    try:
        return fn(*args)
    except Exception as err:  # noqa: BLE001 - one bad point must not stop a sweep
        return err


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
        ``rows`` (the index, one dict per point), counts ran/skipped/failed and the error of
        each failed point. Failed points are recorded, not raised; the index is rewritten
        (atomically) as points finish.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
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
    report = SweepReport(out, [{}] * len(points))
    pending = {}
    for k, (point, pid) in enumerate(zip(points, ids)):
        params = {**base, **point}
        saved = _done(out / pid, path.stem, params)
        if saved is not None:
            report.rows[k] = _row(pid, point, "done", saved)
            report.skipped += 1
        else:
            pending[k] = params
    bar = tqdm(total=len(points), initial=report.skipped, unit="case", leave=False,
               disable=None if progress is None else not progress)
    try:
        for k, outcome in _outcomes(executor, workers, address, path, pending,
                                    [out / pid for pid in ids]):
            if isinstance(outcome, Exception):
                report.errors[ids[k]] = "".join(traceback.format_exception_only(outcome)).strip()
                report.rows[k] = _row(ids[k], points[k], "failed", None, report.errors[ids[k]])
                report.failed += 1
            else:
                report.rows[k] = _row(ids[k], points[k], "done", outcome)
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


def _write_index(report: SweepReport) -> None:
    rows = [r for r in report.rows if r]
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    with atomic_path(report.index) as tmp:
        with open(tmp, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=columns)
            writer.writeheader()
            writer.writerows(rows)


def load_index(out: str | PathLike) -> list[dict[str, str]]:
    """The rows of a sweep's ``index.csv`` (strings, as CSV holds them)."""
    with open(Path(out) / INDEX, newline="") as fh:
        return list(csv.DictReader(fh))


def load_point(out: str | PathLike, pid: str) -> dict[str, Any]:
    """The ``summary.json`` record of one finished point."""
    return json.loads((Path(out) / pid / SUMMARY).read_text())
