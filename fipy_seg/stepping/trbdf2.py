"""Adaptive implicit time stepping (TR-BDF2) of a discretised segregation problem.

A problem is M dy/dt + R(y, t) = 0 with a diagonal "mass" M (cell volumes, or volumes times
the streamwise velocity when x plays the role of time) and the steady residual R of a
bounded scheme (:mod:`fipy_seg.schemes.flowing_layer` for heaps and cones, the chute's face fluxes).
Each step is the TR-BDF2 method (Bank et al. 1985; Hosea and Shampine 1996), an L-stable,
second-order, one-step method with three stages, the first explicit:

    Y1 = y_n;   M (Y2 - y_n) = -gamma dt / 2 (R1 + R2);
    M (Y3 - y_n) = -dt (w R1 + w R2 + d R3),   y_(n+1) = Y3,

gamma = 2 - sqrt 2, d = gamma / 2, w = sqrt 2 / 4. Both implicit stages are solves of
R(Y) + (M / (d dt)) Y = rhs, which a :class:`TransientSystem` provides (the layer's column
march, the chute's Newton solve). Being a Runge-Kutta method, each step conserves exactly
what the scheme conserves: sum M (y_(n+1) - y_n) = dt sum_s b_s (inflow - outflow)(Y_s), so
the bed laid down in a step is dt sum_s b_s outflow(Y_s).

The step size follows the local error estimate of Bank et al.,

    LTE = 2 k dt (-f1 / gamma + f2 / (gamma (1 - gamma)) - f3 / (1 - gamma)),
    k = (-3 gamma^2 + 4 gamma - 2) / (12 (2 - gamma)),   f = -R / M,

held to |LTE| <= atol + rtol |y| in every cell. A step whose stages do not converge, whose
error is too large, or that leaves a concentration below -1e-12 is rejected and retried
shorter. The run is steady when max |dy/dt| = max |R(y) / M| < ``steady_tol``: a bound on
the distance from steady state through the residual, not one step's change.

Plain numpy: this module never imports FiPy.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray
from tqdm.auto import tqdm

from fipy_seg.base.atomic import atomic_path
from fipy_seg.base.versions import NO_SUITE
from fipy_seg.linalg.newton import ConvergenceError
from fipy_seg.stepping.settings import MarchSettings, first_step, is_output_time, next_stop

GAMMA = 2.0 - math.sqrt(2.0)
D_COEF = GAMMA / 2.0
W_COEF = math.sqrt(2.0) / 4.0
K_LTE = (-3 * GAMMA**2 + 4 * GAMMA - 2) / (12 * (2 - GAMMA))
NEGATIVE_TOL = 1e-12
"""Most negative concentration a step may produce before it is rejected."""


class TransientSystem(Protocol):
    """What :func:`integrate` needs of a discretised problem (states are arrays of one
    shape): the numpy engine's column or cell solvers, or FiPy's sweeps
    (:class:`fipy_seg.backends.fipy.engine.FipyStages`)."""

    mass: NDArray
    engine: str
    """Name of the stage solver ("numpy", "fipy"), recorded in the diagnostics."""
    is_root: bool
    """Whether this process writes files and shows progress (False on MPI ranks but the
    first)."""

    def residual(self, y: NDArray, t: float) -> NDArray:
        """R(y, t)."""

    def stage(self, sigma: float, rhs: NDArray, guess: NDArray, t: float) -> NDArray:
        """The solution of R(y, t) + sigma M y = rhs (raises ConvergenceError)."""

    def outflow(self, y: NDArray, t: float) -> NDArray | None:
        """Volume flux of each class leaving into the bed (n, ...), or None."""

    def inflow(self, t: float) -> NDArray | None:
        """Volume flux of each class fed in (n,), or None."""


@dataclass
class TransientReport:
    """What a run did: steps (accepted, rejected), stage solves, the end time, the final
    max |dc/dt|, whether it ended steady, the volumes fed and laid down per class, and the
    deposited layers (start and end time, volume per class and column)."""

    steps: int = 0
    rejected: int = 0
    stage_solves: int = 0
    time: float = 0.0
    rate: float = math.inf
    steady: bool = False
    fed: NDArray | None = None
    deposited: NDArray | None = None
    layers: list[tuple[float, float, NDArray]] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    frames: list[NDArray] = field(default_factory=list)

    engine: str = "numpy"

    def diagnostics(self, stages: "StageCounts") -> dict[str, Any]:
        """The run's entries of a result's diagnostics (:class:`RunDiagnostics`, the same
        fields on every engine), with the stage solver's ``stages``."""
        return asdict(RunDiagnostics(
            engine=self.engine, steps=self.steps, rejected_steps=self.rejected,
            stage_solves=self.stage_solves, final_rate=self.rate, steady=self.steady,
            time=self.time, fed_volume=None if self.fed is None else self.fed.tolist(),
            deposited_volume=None if self.deposited is None else self.deposited.tolist(),
            **asdict(stages)))


@dataclass(frozen=True)
class StageCounts:
    """What a stage solver did, the same fields on every engine (None where an engine has
    no such count: Newton and GMRES iterations on numpy, sweeps on FiPy)."""

    newton_iterations: int | None = None
    gmres_iterations: int | None = None
    sweeps: int | None = None
    max_sweeps_per_stage: int | None = None
    ranks: int = 1
    solver_suite: str = NO_SUITE


@dataclass(frozen=True)
class RunDiagnostics(StageCounts):
    """The diagnostics of every transient result, whichever engine ran it: the stage solver
    (``engine``) and the stepper; accepted and rejected steps, stage solves; the end time
    and the final max |dc/dt| [1/time unit], whether the run ended steady; the volume of
    each class fed and laid into the bed (None where nothing is fed, the chute); and the
    :class:`StageCounts`."""

    engine: str = "numpy"
    stepper: str = "TR-BDF2"
    steps: int = 0
    rejected_steps: int = 0
    stage_solves: int = 0
    final_rate: float = math.inf
    steady: bool = False
    time: float = 0.0
    fed_volume: list[float] | None = None
    deposited_volume: list[float] | None = None


def fingerprint(problem: dict[str, Any]) -> str:
    """A short hash of a problem's parameters and grid, stored in checkpoints."""
    text = json.dumps(problem, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def integrate(system: TransientSystem, y0: NDArray, t_end: float | None,
              steady_tol: float | None, settings: MarchSettings, key: str = "",
              on_output: Callable[[float, NDArray], None] | None = None,
              label: str = "t") -> tuple[NDArray, TransientReport]:
    """March ``y0`` from t = 0 to ``t_end`` or until steady (module docstring).

    ``key`` (the problem's fingerprint) is stored in the checkpoint, so that a resume with
    another problem is refused; ``on_output(t, y)`` is called at t = 0 and every output
    time (every step without ``settings.output_every``). Returns the final state and the
    report. Every MPI rank runs this loop on whole fields and takes the same steps; only the
    root rank (``system.is_root``) writes checkpoints and shows progress.
    """
    y = np.array(y0, dtype=float)
    report = TransientReport(engine=system.engine)
    t, dt = 0.0, first_step(settings, t_end)
    layer_start, layer = 0.0, None
    ckpt = Path(settings.checkpoint) if settings.checkpoint is not None else None
    resumed = settings.resume and ckpt is not None and ckpt.exists()
    root = bool(getattr(system, "is_root", True))
    if resumed:
        y, t, dt, layer_start, layer = _restore(ckpt, report, key, y.shape, t_end)
    R = system.residual(y, t)
    report.rate = float(np.abs(R / system.mass).max())
    if not resumed:
        _output(report, settings, on_output, 0.0, y)
    finished = (t_end is not None and t >= t_end * (1 - 1e-12)) or (
        steady_tol is not None and report.rate < steady_tol and (resumed or t > 0))
    bar = tqdm(total=None if t_end is None else float(t_end), initial=t, leave=False,
               disable=True if finished or not root else (None if settings.progress is None
                                                          else not settings.progress),
               bar_format=("{l_bar}{bar}| " + label
                           + " = {n:.4g}/{total:.4g} [{elapsed}<{remaining}]")
               if t_end is not None else "{desc} {postfix} [{elapsed}]")
    try:
        while not finished:
            if report.steps + report.rejected >= settings.max_steps:
                raise ConvergenceError(f"the run reached max_steps = {settings.max_steps} at "
                                       f"{label} = {t:.6g}")
            stop = next_stop(t, t_end, settings)
            dt = min(dt, settings.dt_max or math.inf)
            lands = dt >= (stop - t) * (1 - 1e-9)
            if lands:
                dt = stop - t
            outcome = _step(system, y, R, t, dt, settings, stop if lands else None)
            report.stage_solves += 2
            if outcome is None:
                report.rejected += 1
                dt *= 0.25
                if dt < settings.dt_min:
                    raise ConvergenceError(f"steps fell below dt_min = {settings.dt_min:g} at "
                                           f"{label} = {t:.6g}")
                continue
            y_new, R_new, err, bed, fed = outcome
            if err > 1.0:
                report.rejected += 1
                dt *= max(0.2, 0.9 * err ** (-1 / 3))
                if dt < settings.dt_min:
                    raise ConvergenceError(f"steps fell below dt_min = {settings.dt_min:g} at "
                                           f"{label} = {t:.6g}")
                continue
            y, R = y_new, R_new
            t = stop if lands else t + dt
            report.steps += 1
            report.time = t
            report.rate = float(np.abs(R / system.mass).max())
            if fed is not None:
                report.fed = fed if report.fed is None else report.fed + fed
            if bed is not None:
                report.deposited = (bed.sum(axis=-1) if report.deposited is None
                                    else report.deposited + bed.sum(axis=-1))
                layer = bed if layer is None else layer + bed
            if is_output_time(t, t_end, settings):
                _output(report, settings, on_output, t, y)
                if layer is not None:
                    report.layers.append((layer_start, t, layer))
                    layer_start, layer = t, None
            bar.update(dt if t_end is not None else 0)
            bar.set_postfix_str(f"{label} = {t:.4g}, max|dc/d{label}| = {report.rate:.2e}",
                                refresh=False)
            dt *= min(5.0, max(0.2, 0.9 * max(err, 1e-10) ** (-1 / 3)))
            if steady_tol is not None and report.rate < steady_tol:
                report.steady = True
                finished = True
            if t_end is not None and t >= t_end * (1 - 1e-12):
                finished = True
            if ckpt is not None and root and (
                    finished or report.steps % settings.checkpoint_every == 0):
                _save(ckpt, report, key, y, t, dt, layer_start, layer)
    finally:
        bar.close()
    if layer is not None:
        report.layers.append((layer_start, t, layer))
    return y, report


def _step(system: TransientSystem, y: NDArray, R1: NDArray, t: float, dt: float,
          settings: MarchSettings, breakpoint_at: float | None):
    """One TR-BDF2 step; None if a stage failed or a concentration went negative, else
    (y_new, R_new, scaled error, bed volumes, fed volumes)."""
    mass = system.mass
    sigma = 1.0 / (D_COEF * dt)
    t2 = t + GAMMA * dt
    # a step ending on a breakpoint takes its forcing from just before it
    t3 = t + dt if breakpoint_at is None else t + dt * (1 - 1e-12)
    try:
        rhs2 = sigma * mass * y - R1
        y2 = system.stage(sigma, rhs2, y, t2)
        R2 = rhs2 - sigma * mass * y2
        rhs3 = sigma * mass * y - (W_COEF / D_COEF) * (R1 + R2)
        guess = y + (y2 - y) / GAMMA
        y3 = system.stage(sigma, rhs3, np.maximum(guess, 0.0), t3)
    except ConvergenceError:
        return None
    if float(y3.min()) < -NEGATIVE_TOL or float(y2.min()) < -NEGATIVE_TOL:
        return None
    R3 = rhs3 - sigma * mass * y3
    f1, f2, f3 = -R1 / mass, -R2 / mass, -R3 / mass
    lte = 2 * K_LTE * dt * (-f1 / GAMMA + f2 / (GAMMA * (1 - GAMMA)) - f3 / (1 - GAMMA))
    scale = settings.atol + settings.rtol * np.maximum(np.abs(y), np.abs(y3))
    err = float(np.sqrt(np.mean((lte / scale) ** 2)))
    weights = (W_COEF, W_COEF, D_COEF)
    outs = [system.outflow(v, s) for v, s in ((y, t), (y2, t2), (y3, t3))]
    bed = None if outs[0] is None else dt * sum(b * o for b, o in zip(weights, outs))
    ins = [system.inflow(s) for s in (t, t2, t3)]
    fed = None if ins[0] is None else dt * sum(b * v for b, v in zip(weights, ins))
    # the residual at the new state (first stage of the next step), at the true time
    R_new = R3 if breakpoint_at is None else system.residual(y3, t + dt)
    return y3, R_new, err, bed, fed


def _output(report: TransientReport, settings: MarchSettings,
            on_output: Callable[[float, NDArray], None] | None, t: float, y: NDArray) -> None:
    if settings.record:
        report.times.append(t)
        report.frames.append(y.copy())
    if on_output is not None:
        on_output(t, y)


_COUNTERS = ("steps", "rejected", "stage_solves", "time", "rate", "steady")


def _save(path: Path, report: TransientReport, key: str, y: NDArray, t: float, dt: float,
          layer_start: float, layer: NDArray | None) -> None:
    arrays: dict[str, Any] = {"y": y, "t": np.array(t), "dt": np.array(dt),
                              "fingerprint": np.array(key),
                              "layer_start": np.array(layer_start),
                              "times": np.array(report.times), "frames": np.array(report.frames),
                              "layer_times": np.array([(a, b) for a, b, _ in report.layers]),
                              "layer_volumes": np.array([v for _, _, v in report.layers])}
    arrays.update({name: np.array(getattr(report, name)) for name in _COUNTERS})
    for name in ("fed", "deposited"):
        if getattr(report, name) is not None:
            arrays[name] = getattr(report, name)
    if layer is not None:
        arrays["layer"] = layer
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def _restore(path: Path, report: TransientReport, key: str, shape: tuple[int, ...],
             t_end: float | None):
    with np.load(path) as data:
        if str(data["fingerprint"]) != key:
            raise ValueError(f"checkpoint {path} belongs to another problem (other parameters "
                             "or grid); remove it or choose another checkpoint file")
        if data["y"].shape != shape:
            raise ValueError(f"checkpoint {path} holds shape {data['y'].shape}, the problem "
                             f"{shape}")
        t = float(data["t"])
        if t_end is not None and t > t_end * (1 + 1e-12):
            raise ValueError(f"checkpoint {path} is at t = {t:g}, after t_end = {t_end:g}")
        for name in _COUNTERS:
            setattr(report, name, type(getattr(report, name))(data[name]))
        for name in ("fed", "deposited"):
            if name in data:
                setattr(report, name, data[name])
        report.times = list(data["times"])
        report.frames = list(data["frames"])
        report.layers = [(float(a), float(b), v) for (a, b), v in
                         zip(data["layer_times"], data["layer_volumes"])]
        layer = data["layer"] if "layer" in data else None
        return data["y"].copy(), t, float(data["dt"]), float(data["layer_start"]), layer
