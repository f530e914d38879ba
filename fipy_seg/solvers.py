"""Time (or streamwise) marching of a :class:`~fipy_seg.problem.SegregationProblem`.

Implicit steps with sweeps to a tolerance; a step whose sweeps do not converge is rejected
and retried with half the step (large steps break the Picard iteration long before they
break the implicit scheme). Steps grow by a factor 2 after steps that took at most half the allowed sweeps, up to
``dt_max``.
Steady state is declared when the largest rate of change max |c - c_old| / dt falls below
``steady_tol``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from tqdm.auto import tqdm

from fipy_seg.output import atomic_path
from fipy_seg.parallel import collect_solver_garbage
from fipy_seg.problem import SegregationProblem
from fipy_seg.steady1d import ConvergenceError


@dataclass
class MarchReport:
    """What a march did: steps, rejections, sweeps, final time and rate, and saved frames."""

    steps: int = 0
    rejected: int = 0
    sweeps: int = 0
    max_sweeps_used: int = 0
    time: float = 0.0
    rate: float = np.inf
    steady: bool = False
    times: list[float] = field(default_factory=list)
    frames: list[NDArray] = field(default_factory=list)


def march(problem: SegregationProblem, t_end: float | None = None,
          steady_tol: float | None = None, dt0: float = 1e-4, dt_max: float = 0.1,
          dt_min: float = 1e-12, tol: float = 1e-12, max_sweeps: int = 30,
          max_steps: int = 100_000, record: bool = False, progress: bool | None = None,
          forcing: Callable[[float], None] | None = None,
          checkpoint: str | PathLike | None = None, checkpoint_every: int = 20,
          resume: bool = False) -> MarchReport:
    """March until ``t_end`` or until steady (at least one of them must be given).

    Parameters
    ----------
    t_end : float, optional
        Final time (or streamwise distance).
    steady_tol : float, optional
        Stop when max |c - c_old| / dt < steady_tol.
    dt0, dt_max, dt_min : float
        First, largest and smallest step.
    tol, max_sweeps : float, int
        Sweep tolerance on max |change| and sweeps allowed per step.
    record : bool
        Keep the state after every step in ``report.frames`` (with ``report.times``).
    progress : bool or None
        Progress bar; None shows it only on a terminal.
    forcing : callable, optional
        ``forcing(t)`` is called before each step with the time at its end, to update
        time-dependent boundary data (implicit in time).
    checkpoint : path, optional
        NPZ file the state is saved to (atomically) every ``checkpoint_every`` accepted steps
        and at the end: concentrations, time, next step size, counters and saved frames.
    resume : bool
        Start from ``checkpoint`` if it exists; the run then continues exactly as the
        uninterrupted run would have.
    """
    if t_end is None and steady_tol is None:
        raise ValueError("march needs t_end or steady_tol")
    for name, v in (("dt0", dt0), ("dt_max", dt_max), ("tol", tol)):
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be finite and > 0, got {v!r}")
    rep = MarchReport()
    if record:
        rep.times.append(0.0)
        rep.frames.append(problem.global_values)
    dt = min(dt0, dt_max) if t_end is None else min(dt0, dt_max, t_end)
    if resume and checkpoint is not None and Path(checkpoint).exists():
        dt = _restore(problem, rep, checkpoint)
    show = progress if problem.is_root else False
    bar = tqdm(total=None if t_end is None else t_end,
               disable=None if show is None else not show, unit="t", leave=False)
    try:
        while rep.steps < max_steps:
            old = problem.values
            if forcing is not None:
                forcing(rep.time + dt)
            sweeps, change = problem.step(dt, tol, max_sweeps)
            rep.sweeps += sweeps
            if not change < tol:
                problem.reject()
                rep.rejected += 1
                dt *= 0.5
                if dt < dt_min:
                    raise ConvergenceError(f"sweeps did not converge at t = {rep.time:.6g} "
                                           f"even with dt = {dt:.3g}")
                continue
            rep.steps += 1
            rep.max_sweeps_used = max(rep.max_sweeps_used, sweeps)
            rep.time += dt
            rep.rate = problem.max_change(old) / dt
            bar.update(dt if t_end is not None else 0)
            bar.set_postfix(t=f"{rep.time:.4g}", rate=f"{rep.rate:.2e}", refresh=False)
            if record:
                rep.times.append(rep.time)
                rep.frames.append(problem.global_values)
            if steady_tol is not None and rep.rate < steady_tol:
                rep.steady = True
                break
            if t_end is not None and rep.time >= t_end * (1 - 1e-12):
                break
            if sweeps <= max_sweeps // 2:
                dt = min(2.0 * dt, dt_max)
            if t_end is not None:
                dt = min(dt, t_end - rep.time)
            if checkpoint is not None and rep.steps % checkpoint_every == 0:
                _save(problem, rep, dt, checkpoint)
        else:
            raise ConvergenceError(f"march reached max_steps = {max_steps} at t = {rep.time:.6g}")
    finally:
        bar.close()
    collect_solver_garbage()
    if checkpoint is not None:
        _save(problem, rep, dt, checkpoint)
    return rep


_COUNTERS = ("steps", "rejected", "sweeps", "max_sweeps_used", "time", "rate")


def _save(problem: SegregationProblem, rep: MarchReport, dt: float,
          path: str | PathLike) -> None:
    arrays = {"values": problem.global_values, "dt": np.array(dt),
              "times": np.array(rep.times), "frames": np.array(rep.frames)}
    arrays.update({name: np.array(getattr(rep, name)) for name in _COUNTERS})
    if not problem.is_root:
        return
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def _restore(problem: SegregationProblem, rep: MarchReport, path: str | PathLike) -> float:
    with np.load(path) as data:
        values = data["values"]
        expected = (problem.n, problem.mesh.globalNumberOfCells)
        if values.shape != expected:
            raise ValueError(f"checkpoint {path} holds shape {values.shape}, the problem "
                             f"{expected}")
        problem.set_global_values(values)
        problem.update_coefficients()
        for name in _COUNTERS:
            setattr(rep, name, type(getattr(rep, name))(data[name]))
        rep.times = list(data["times"])
        rep.frames = list(data["frames"])
        return float(data["dt"])
