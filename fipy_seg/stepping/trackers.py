"""Trackers: what a transient does besides stepping, attached to the one controller.

The controller (:func:`fipy_seg.stepping.trbdf2.integrate`) only steps: it takes TR-BDF2
steps, controls their error, lands on output times, breakpoints and feed jumps, and counts
what was fed. Everything else a run does is a tracker, called at four points:

- ``start(run)`` once, when the state is known (from ``y0`` or from a checkpoint);
- ``step(run, bed)`` after every accepted step, with the bed volumes that step laid down
  (``None`` where nothing deposits); ``run.output`` says whether the step ended on an output
  time, ``run.finished`` whether it is the last;
- ``finish(run)`` when the run has ended as asked (the controller then reads what the frames
  and the bed kept into its report);
- ``close()`` always, also when the run fails (a progress bar is closed).

``state()`` and ``restore(data, run)`` carry a tracker's own arrays through a checkpoint, so
that a resumed run continues as the uninterrupted one would. The trackers of a run are built
from its :class:`~fipy_seg.stepping.settings.MarchSettings` by :func:`run_trackers`; a user's
own trackers (``solve(problem, t_end, trackers=[...])``) are called after them, in order.

Plain numpy: this module never imports FiPy.
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray
from tqdm.auto import tqdm

from fipy_seg.base.atomic import atomic_path
from fipy_seg.stepping.settings import MarchSettings


class CheckpointError(ValueError):
    """A checkpoint that cannot be read, belongs to another problem or does not fit."""


@dataclass
class RunState:
    """What the controller shares with its trackers, updated after every accepted step.

    ``t`` and ``dt`` are in the problem's time unit (``label`` names it: "t", or "x" down a
    marching chute); ``rate`` is max |dy/dt| at ``y``.
    """

    y: NDArray
    t_end: float | None
    label: str = "t"
    t: float = 0.0
    dt: float = math.nan
    rate: float = math.inf
    steps: int = 0
    rejected: int = 0
    stage_solves: int = 0
    resumed: bool = False
    output: bool = False
    finished: bool = False
    steady: bool = False
    is_root: bool = True
    fed: NDArray | None = None

    def refuse(self, path: Path, why: str) -> None:
        """CheckpointError: the checkpoint at ``path`` does not fit (``why``)."""
        raise CheckpointError(f"checkpoint {path} {why}; it was edited or damaged: remove it "
                              "to start the run again")


class Tracker:
    """Base of every tracker: each hook does nothing unless overridden (module docstring)."""

    def start(self, run: RunState) -> None:
        """Called once, when the initial (or restored) state is known."""

    def step(self, run: RunState, bed: NDArray | None) -> None:
        """Called after every accepted step."""

    def finish(self, run: RunState) -> None:
        """Called when the run has ended as asked."""

    def close(self) -> None:
        """Called at the end whether or not the run succeeded."""

    def state(self) -> dict[str, NDArray]:
        """Arrays to keep in a checkpoint (names unique across a run's trackers)."""
        return {}

    def restore(self, data: Mapping[str, NDArray], run: RunState, path: Path) -> None:
        """Take back what :meth:`state` saved; ``run`` is already restored."""


class SteadyStop(Tracker):
    """Ends the run when max |dy/dt| < ``tol`` [1/time unit]: a bound on the distance from
    steady state through the residual, not one step's change."""

    def __init__(self, tol: float) -> None:
        self.tol = tol

    def start(self, run: RunState) -> None:
        # an initial state that is already steady still takes one step (t = 0, not resumed)
        if run.rate < self.tol and (run.resumed or run.t > 0):
            run.finished = run.steady = True

    def step(self, run: RunState, bed: NDArray | None) -> None:
        if run.rate < self.tol:
            run.finished = run.steady = True


class Frames(Tracker):
    """The state at t = 0 and at every output time: kept in memory (``record``, the result's
    history) and/or handed to ``on_output(t, y)`` (a PVD series)."""

    def __init__(self, record: bool, on_output: Callable[[float, NDArray], None] | None
                 ) -> None:
        self.record, self.on_output = record, on_output
        self.times: list[float] = []
        self.frames: list[NDArray] = []

    def _output(self, t: float, y: NDArray) -> None:
        if self.record:
            self.times.append(t)
            self.frames.append(y.copy())
        if self.on_output is not None:
            self.on_output(t, y)

    def start(self, run: RunState) -> None:
        if not run.resumed:
            self._output(0.0, run.y)

    def step(self, run: RunState, bed: NDArray | None) -> None:
        if run.output:
            self._output(run.t, run.y)

    def state(self) -> dict[str, NDArray]:
        return {"times": np.array(self.times), "frames": np.array(self.frames)}

    def restore(self, data: Mapping[str, NDArray], run: RunState, path: Path) -> None:
        times = [float(v) for v in data["times"]]
        if times and (min(times) < 0 or max(times) > run.t * (1 + 1e-12)
                      or np.any(np.diff(times) < 0)):
            run.refuse(path, f"lists output times from {min(times):g} to {max(times):g}, "
                             f"not increasing within [0, t = {run.t:g}]")
        self.times, self.frames = times, list(data["frames"])


class LaidLayer(NamedTuple):
    """One layer of the bed: its start and end time, the volume of each class laid in each
    column (n, nx), and the volume of each class fed while it was laid (n,), None where
    nothing is fed."""

    start: float
    end: float
    volume: NDArray
    fed: NDArray | None


class BedLayers(Tracker):
    """The bed laid down: the volume of each class and column in one layer per output
    interval (one per step without ``output_every``), each with its start and end time and
    what was fed meanwhile; consecutive intervals that laid nothing merge into one empty
    layer (a pause)."""

    def __init__(self) -> None:
        self.layers: list[LaidLayer] = []
        self.start_time = 0.0
        self.start_fed: NDArray | None = None
        self.layer: NDArray | None = None
        self.deposited: NDArray | None = None

    def step(self, run: RunState, bed: NDArray | None) -> None:
        if bed is not None:
            total = bed.sum(axis=-1)
            self.deposited = total if self.deposited is None else self.deposited + total
            self.layer = bed if self.layer is None else self.layer + bed
        if run.output:
            self._close_layer(run)

    def _close_layer(self, run: RunState) -> None:
        if self.layer is None:
            return
        t, layers, volume = run.t, self.layers, self.layer
        fed = None
        if run.fed is not None:
            fed = run.fed - (0.0 if self.start_fed is None else self.start_fed)
        if layers and not volume.any() and not layers[-1].volume.any() \
                and layers[-1].end == self.start_time:
            last = layers[-1]
            layers[-1] = LaidLayer(last.start, t, last.volume,
                                   None if fed is None or last.fed is None else last.fed + fed)
        else:
            layers.append(LaidLayer(self.start_time, t, volume, fed))
        self.start_time, self.layer = t, None
        self.start_fed = None if run.fed is None else np.array(run.fed, dtype=float)

    def finish(self, run: RunState) -> None:
        self._close_layer(run)

    def state(self) -> dict[str, NDArray]:
        arrays = {"layer_start": np.array(self.start_time),
                  "layer_times": np.array([(x.start, x.end) for x in self.layers]),
                  "layer_volumes": np.array([x.volume for x in self.layers])}
        if self.layers and all(x.fed is not None for x in self.layers):
            arrays["layer_fed"] = np.array([x.fed for x in self.layers])
        for name, value in (("layer", self.layer), ("deposited", self.deposited),
                            ("layer_start_fed", self.start_fed)):
            if value is not None:
                arrays[name] = value
        return arrays

    def restore(self, data: Mapping[str, NDArray], run: RunState, path: Path) -> None:
        fed = data["layer_fed"] if "layer_fed" in data else [None] * len(data["layer_times"])
        self.layers = [LaidLayer(float(a), float(b), v, f) for (a, b), v, f in
                       zip(data["layer_times"], data["layer_volumes"], fed)]
        self.start_time = float(data["layer_start"])
        bounds = [0.0] + [x.end for x in self.layers]
        starts = [x.start for x in self.layers] + [self.start_time]
        if bounds != starts or self.start_time > run.t * (1 + 1e-12):
            run.refuse(path, f"holds bed layers {[(x.start, x.end) for x in self.layers]} and "
                             f"a layer from {self.start_time:g}, not one after another from 0 "
                             f"to t = {run.t:g}")
        self.layer = data["layer"] if "layer" in data else None
        self.deposited = data["deposited"] if "deposited" in data else None
        if "layer_start_fed" in data:
            self.start_fed = data["layer_start_fed"]
        elif run.fed is not None:
            # a checkpoint that kept no fed volumes: the open layer's cannot be known (NaN)
            self.start_fed = np.full_like(np.asarray(run.fed, dtype=float), np.nan)
        else:
            self.start_fed = None


class Progress(Tracker):
    """A progress bar (tqdm) of the time reached and max |dy/dt|; ``show`` None shows it only
    on a terminal, and never on MPI ranks but the first or for a run already finished."""

    def __init__(self, show: bool | None) -> None:
        self.show = show
        self.bar: Any = None

    def start(self, run: RunState) -> None:
        label, total = run.label, run.t_end
        hidden = run.finished or not run.is_root
        self.bar = tqdm(total=None if total is None else float(total), initial=run.t,
                        leave=False,
                        disable=True if hidden else (None if self.show is None
                                                     else not self.show),
                        bar_format=("{l_bar}{bar}| " + label
                                    + " = {n:.4g}/{total:.4g} [{elapsed}<{remaining}]")
                        if total is not None else "{desc} {postfix} [{elapsed}]")
        self._t = run.t

    def step(self, run: RunState, bed: NDArray | None) -> None:
        if run.t_end is not None:
            self.bar.update(run.t - self._t)
        self._t = run.t
        self.bar.set_postfix_str(f"{run.label} = {run.t:.4g}, "
                                 f"max|dc/d{run.label}| = {run.rate:.2e}", refresh=False)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


_COUNTERS = ("steps", "rejected", "stage_solves", "t", "dt", "rate", "steady")


class Checkpoint(Tracker):
    """The run's state saved to an NPZ file every ``every`` steps and at the end (by the
    first MPI rank only), with the problem's fingerprint ``key``: the controller's counters
    and state, and every tracker's :meth:`Tracker.state`. :meth:`load` restores a run from it,
    each field checked against the others before any work."""

    def __init__(self, path: str | Path, every: int, key: str) -> None:
        self.path, self.every, self.key = Path(path), every, key
        self.trackers: list[Tracker] = []

    def step(self, run: RunState, bed: NDArray | None) -> None:
        if run.is_root and (run.finished or run.steps % self.every == 0):
            self.save(run)

    def save(self, run: RunState) -> None:
        arrays: dict[str, Any] = {"y": run.y, "fingerprint": np.array(self.key)}
        arrays.update({name: np.array(getattr(run, name)) for name in _COUNTERS})
        if run.fed is not None:
            arrays["fed"] = run.fed
        for tracker in self.trackers:
            arrays.update(tracker.state())
        with atomic_path(self.path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    def load(self, run: RunState) -> None:
        """Restore ``run`` and the trackers from the file; ``CheckpointError`` for a file
        that cannot be read or does not fit."""
        try:
            data = np.load(self.path)
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise CheckpointError(f"checkpoint {self.path} cannot be read ({exc}); remove it "
                                  "to start the run again") from exc
        try:
            with data:
                self._restore(data, run)
        except KeyError as exc:
            raise CheckpointError(f"checkpoint {self.path} lacks the entry {exc} (not a "
                                  "checkpoint of this version); remove it to start the run "
                                  "again") from exc

    def _restore(self, data: Mapping[str, NDArray], run: RunState) -> None:
        path = self.path
        if str(data["fingerprint"]) != self.key:
            raise CheckpointError(f"checkpoint {path} belongs to another problem (other "
                                  "parameters or grid); remove it or choose another "
                                  "checkpoint file")
        y = np.array(data["y"], dtype=float)
        if y.shape != run.y.shape:
            raise CheckpointError(f"checkpoint {path} holds shape {y.shape}, the problem "
                                  f"{run.y.shape}")
        t, dt = float(data["t"]), float(data["dt"])
        if not math.isfinite(t) or t < 0:
            run.refuse(path, f"is at t = {t:g}, before the start of the run (t = 0)")
        if run.t_end is not None and t > run.t_end * (1 + 1e-12):
            raise CheckpointError(f"checkpoint {path} is at t = {t:g}, after t_end = "
                                  f"{run.t_end:g}")
        if not (math.isfinite(dt) and dt > 0):
            run.refuse(path, f"holds the next step dt = {dt:g} (must be finite and > 0)")
        if not np.isfinite(y).all():
            run.refuse(path, "holds a state that is not finite")
        steps, rejected, solves = (int(data[k]) for k in ("steps", "rejected", "stage_solves"))
        if min(steps, rejected, solves) < 0 or (t > 0 and steps == 0):
            run.refuse(path, f"counts {steps} steps, {rejected} rejected, {solves} stage "
                             f"solves at t = {t:g}")
        run.y, run.t, run.dt = y, t, dt
        run.steps, run.rejected, run.stage_solves = steps, rejected, solves
        run.rate, run.steady = float(data["rate"]), bool(data["steady"])
        run.fed = data["fed"] if "fed" in data else None
        run.resumed = True
        for tracker in self.trackers:
            tracker.restore(data, run, path)


def run_trackers(settings: MarchSettings, steady_tol: float | None, key: str,
                 on_output: Callable[[float, NDArray], None] | None = None,
                 extra: Iterable[Tracker] = ()) -> list[Tracker]:
    """The trackers of a run as its settings ask (steady stop, frames, bed, progress), then
    ``extra`` (the controller's feed scan, a user's), then the checkpoint, which saves every
    other tracker's state."""
    trackers: list[Tracker] = [] if steady_tol is None else [SteadyStop(steady_tol)]
    trackers += [Frames(settings.record, on_output), BedLayers(), Progress(settings.progress)]
    for tracker in extra:
        if not isinstance(tracker, Tracker):
            raise TypeError(f"trackers must be Tracker objects "
                            f"(fipy_seg.stepping.trackers.Tracker), got "
                            f"{type(tracker).__name__}")
        trackers.append(tracker)
    if settings.checkpoint is not None:
        checkpoint = Checkpoint(settings.checkpoint, settings.checkpoint_every, key)
        checkpoint.trackers = list(trackers)
        trackers.append(checkpoint)
    return trackers
