"""Time (or streamwise) marching of a :class:`~fipy_seg.backends.fipy.terms.SegregationProblem` on
FiPy.

Implicit Euler steps with sweeps to a tolerance; a step whose sweeps do not converge is
rejected and retried with half the step (large steps break the Picard iteration long before
they break the implicit scheme). Steps grow by a factor 2 after steps that took at most half
the allowed sweeps, up to ``dt_max``, and land on output times and breakpoints. The run is
steady when max |c - c_old| / dt < ``steady_tol``: for implicit Euler with converged sweeps
that is max |R(c) / V|, the steady residual of the new state (to the sweep tolerance).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from tqdm.auto import tqdm

from fipy_seg.backends.fipy.parallel import collect_solver_garbage
from fipy_seg.backends.fipy.terms import SegregationProblem
from fipy_seg.base.atomic import atomic_path
from fipy_seg.linalg.newton import ConvergenceError
from fipy_seg.stepping.settings import MarchSettings, first_step, is_output_time, next_stop
from fipy_seg.stepping.trbdf2 import fingerprint


@dataclass
class MarchReport:
    """What a march did: steps, rejections, sweeps, final time and rate, and saved frames."""

    steps: int = 0
    rejected: int = 0
    sweeps: int = 0
    max_sweeps_used: int = 0
    time: float = 0.0
    rate: float = math.inf
    steady: bool = False
    times: list[float] = field(default_factory=list)
    frames: list[NDArray] = field(default_factory=list)


def march(problem: SegregationProblem, t_end: float | None, steady_tol: float | None,
          settings: MarchSettings, forcing: Callable[[float], None] | None = None,
          key: dict[str, Any] | None = None,
          on_output: Callable[[float, NDArray], None] | None = None,
          on_step: Callable[[float, float, NDArray], None] | None = None) -> MarchReport:
    """March until ``t_end`` or until steady (at least one of them must be given).

    ``forcing(t)`` is called before each step with the time at its end, to update
    time-dependent boundary data (implicit in time). ``key`` (the problem's parameters)
    fingerprints checkpoints; ``on_output(t, phi)`` runs at t = 0 and every output time on
    the root rank, with the gathered field; ``on_step(t, dt, phi)`` after every accepted
    step (a collective call: every rank gathers the field).
    """
    rep = MarchReport()
    dt = first_step(settings, t_end)
    ckpt = Path(settings.checkpoint) if settings.checkpoint is not None else None
    tag = fingerprint(key or {})
    if settings.resume and ckpt is not None and ckpt.exists():
        dt = _restore(problem, rep, ckpt, tag, t_end)
    else:
        _output(problem, rep, settings, on_output, 0.0)
    finished = t_end is not None and rep.time >= t_end * (1 - 1e-12)
    finished = finished or (rep.steady and steady_tol is not None)
    show = settings.progress if problem.is_root else False
    bar = tqdm(total=None if t_end is None else float(t_end), initial=rep.time, leave=False,
               disable=True if finished else (None if show is None else not show))
    try:
        while not finished:
            if rep.steps + rep.rejected >= settings.max_steps:
                raise ConvergenceError(f"march reached max_steps = {settings.max_steps} at "
                                       f"t = {rep.time:.6g}")
            stop = next_stop(rep.time, t_end, settings)
            dt = min(dt, settings.dt_max or math.inf)
            lands = dt >= (stop - rep.time) * (1 - 1e-9)
            if lands:
                dt = stop - rep.time
            old = problem.values
            if forcing is not None:
                forcing(rep.time + dt * (1 - 1e-12) if stop in settings.breakpoints and lands
                        else rep.time + dt)
            sweeps, change = problem.step(dt, settings.tol, settings.max_sweeps)
            rep.sweeps += sweeps
            if not change < settings.tol:
                problem.reject()
                rep.rejected += 1
                dt *= 0.5
                if dt < settings.dt_min:
                    raise ConvergenceError(f"sweeps did not converge at t = {rep.time:.6g} "
                                           f"even with dt = {dt:.3g}")
                continue
            rep.steps += 1
            rep.max_sweeps_used = max(rep.max_sweeps_used, sweeps)
            rep.time = stop if lands else rep.time + dt
            rep.rate = problem.max_change(old) / dt
            if on_step is not None:
                on_step(rep.time, dt, problem.global_values)
            bar.update(dt if t_end is not None else 0)
            bar.set_postfix_str(f"t = {rep.time:.4g}, rate = {rep.rate:.2e}", refresh=False)
            if is_output_time(rep.time, t_end, settings):
                _output(problem, rep, settings, on_output, rep.time)
            if steady_tol is not None and rep.rate < steady_tol:
                rep.steady = True
                finished = True
            if t_end is not None and rep.time >= t_end * (1 - 1e-12):
                finished = True
            if sweeps <= settings.max_sweeps // 2:
                dt *= 2.0
            if ckpt is not None and (finished or rep.steps % settings.checkpoint_every == 0):
                _save(problem, rep, dt, ckpt, tag)
    finally:
        bar.close()
    collect_solver_garbage()
    return rep


def _output(problem: SegregationProblem, rep: MarchReport, settings: MarchSettings,
            on_output: Callable[[float, NDArray], None] | None, t: float) -> None:
    if not settings.record and on_output is None:
        return
    values = problem.global_values          # collective: every rank gathers
    if settings.record:
        rep.times.append(t)
        rep.frames.append(values)
    if on_output is not None and problem.is_root:
        on_output(t, values)


_COUNTERS = ("steps", "rejected", "sweeps", "max_sweeps_used", "time", "rate", "steady")


def _save(problem: SegregationProblem, rep: MarchReport, dt: float, path: Path,
          tag: str) -> None:
    arrays = {"values": problem.global_values, "dt": np.array(dt), "fingerprint": np.array(tag),
              "times": np.array(rep.times), "frames": np.array(rep.frames)}
    arrays.update({name: np.array(getattr(rep, name)) for name in _COUNTERS})
    if not problem.is_root:
        return
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def _restore(problem: SegregationProblem, rep: MarchReport, path: Path, tag: str,
             t_end: float | None) -> float:
    with np.load(path) as data:
        if "fingerprint" not in data or str(data["fingerprint"]) != tag:
            raise ValueError(f"checkpoint {path} belongs to another problem (other parameters "
                             "or grid); remove it or choose another checkpoint file")
        values = data["values"]
        expected = (problem.n, problem.mesh.globalNumberOfCells)
        if values.shape != expected:
            raise ValueError(f"checkpoint {path} holds shape {values.shape}, the problem "
                             f"{expected}")
        if t_end is not None and float(data["time"]) > t_end * (1 + 1e-12):
            raise ValueError(f"checkpoint {path} is at t = {float(data['time']):g}, after "
                             f"t_end = {t_end:g}")
        problem.set_global_values(values)
        problem.update_coefficients()
        for name in _COUNTERS:
            setattr(rep, name, type(getattr(rep, name))(data[name]))
        rep.times = list(data["times"])
        rep.frames = list(data["frames"])
        return float(data["dt"])
