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

held to sqrt(mean((LTE / (atol + rtol |y|))^2)) <= 1 (the mean over every cell and class).
A step whose stages do not converge, whose error is too large, or that leaves a
concentration below -1e-12 is rejected and retried shorter. The run is steady when
max |dy/dt| = max |R(y) / M| < ``steady_tol``: a bound on the distance from steady state
through the residual, not one step's change. R is read from the last stage's equation
(R3 = rhs3 - sigma M Y3), so a run to steady state on the numpy engine has its last
stages also solved to a residual below a tenth of ``steady_tol`` times M (the system is
built with :func:`fipy_seg.stepping.settings.resolved_rate`; FiPy's sweeps stop on their
estimated distance to the stage, ``sweep_tol``, instead).

Stage guesses. The first implicit stage's Newton solve starts from the explicit Euler step
y_n + gamma dt f1, the second's from the quadratic through y_n with slope f1 and through Y2,
at t + dt: y_n + dt f1 + (Y2 - y_n - gamma dt f1) / gamma^2 (each clipped to [0, 1], the
states being volume fractions: through a jump of the feed a prediction reached 1.5). The first is
exact for a solution linear in time, the second for one quadratic in time. Against starting
the first from y_n and the second from the line through y_n and Y2 they took 14 % fewer
Newton steps on a 20-bin heap whose feed switches (854 -> 736; 47.7 -> 39.0 s), 7 % on a
50-bin cone to t = 1 s (212 -> 198; 51.9 -> 43.0 s) and 13 % on a 3-class heap (281 -> 245),
with the same steps, and moved the deposits by 3e-10 (the cone) to 3e-8 (the switching heap),
well inside the time tolerances.

Stages that settle. A system with ``settled_stage`` (the numpy engine's heaps and cones) may
stop a step's first implicit stage short of its residual tolerance, once its residual r, as
r / (sigma M), is within ``settle`` (0.01) of the time tolerances in the error's own measure
(:meth:`fipy_seg.schemes.flowing_layer.LayerScheme.settled_stage`). The last stage then takes
the first's R at the state Y2 itself, so each class keeps its balance to round-off and the
last stage's tolerance, as with exact stages (the bed's stage quadrature reads the outflow at
Y2 too); the error estimate reads f2 from the stage equation, as f3, so that a stage stopped
short by d moves it by about sigma d dt = d / d_coef rather than dt J d. Where dt J is large
the stage's own test keeps it from stopping: r / (sigma M) bounds dt r / M, what its R
carries into the last stage (a bound on its distance alone let runs to t = 1e300 stall at
steps of 1e6 s). The last stage is always solved to its tolerance: its state is the step's
result, and R at a state off its stage equation enters the next step's estimate dt times.
On a 20-bin heap through a feed switch (60 s) 104 of 184 first stages stopped after one
Newton step: 739 (the exact stages) -> 635 Newton steps, the same 181 steps, the deposit
6e-8 from the exact stages'; 11-22 % less wall time measured one after the other in one
process.

Feed events. The error estimate sees the feed only through the state, so a feed that is
off during a step and on inside the next could be stepped over, and a jump inside a step is
integrated to within the step's length. Before each step is solved the controller therefore
samples ``system.inflow`` across it (:class:`_FeedScan`) at a spacing of at most
``settings.feed_resolution`` (and at least 8 samples a step): every event lasting at least
that long holds a sample. A sample interval whose change stands out from its neighbours' is
bisected on the feed alone (no stage solves); if the change stays in one half down to
round-off (or to ``feed_tol`` of the resolution) it is a jump, recorded as a pair of times
(last before, first after) and landed on like a breakpoint: the step ending there takes its
forcing from the time before, the next starts from the time after. Between jumps, the stage
quadrature of the feed (weights w, w, d at t, t + gamma dt, t + dt) must agree with a
composite Simpson rule on the samples to ``feed_tol`` times dt times the largest feed rate
met, else the step is shortened (by the rule's dt^2 error, before any stage solve), so the
fed volume is the integral of the feed to ``feed_tol`` times t_end times that rate, and to
round-off for a feed constant between jumps. The feed must be a function of time: a feed
that answers two calls at the same time differently is refused.

Checks before work (:func:`fipy_seg.stepping.settings.check_feasible`): ``rtol`` and
``atol`` at least 100 times the stage tolerance, no more landings or feed samples than the
run allows; the first step is at most 1/100 of the time over which the initial rate of
change moves the state by its own size (so t_end = 1e300 does not begin with a step of
1e294); a step below the float resolution of t is an error; a checkpoint's time, counters
and layers are checked against each other (and against t = 0 and t_end) before resuming.

Plain numpy: this module never imports FiPy.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from fipy_seg.base.versions import NO_SUITE
from fipy_seg.linalg.newton import ConvergenceError
from fipy_seg.stepping.engines import Engine
from fipy_seg.stepping.settings import (
    MarchSettings,
    check_feasible,
    feed_spacing,
    first_step,
    is_output_time,
    next_stop,
)
from fipy_seg.stepping.trackers import (
    BedLayers,
    LaidLayer,
    Checkpoint,
    Frames,
    RunState,
    Tracker,
    run_trackers,
)

GAMMA = 2.0 - math.sqrt(2.0)
D_COEF = GAMMA / 2.0
W_COEF = math.sqrt(2.0) / 4.0
K_LTE = (-3 * GAMMA**2 + 4 * GAMMA - 2) / (12 * (2 - GAMMA))
NEGATIVE_TOL = 1e-12
"""Most negative concentration a step may produce before it is rejected."""

FEED_NODES = 8
"""Fewest feed sample intervals in a step (even: the Simpson rule's)."""

JUMP_LEAD = 1.5
"""A sample interval is bisected for a jump when its change of the feed exceeds this many
times the smaller of its neighbours' (a smooth feed changes alike in neighbouring
intervals)."""

JUMP_SHARE = 0.75
"""While bisecting, a jump keeps at least this share of the change in one half (a smooth
change splits about evenly)."""

FIRST_CHANGE = 0.01
"""The first step moves the state by at most about this fraction of its size."""


class TransientSystem(Protocol):
    """What :func:`integrate` needs of a discretised problem (states are arrays of one
    shape): the numpy engine's column or cell solvers, or FiPy's sweeps
    (:class:`fipy_seg.backends.fipy.engine.FipyStages`)."""

    mass: NDArray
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

    # optional: ``time_dependent_feed: bool``, False when inflow(t) does not depend on t,
    # so that :func:`integrate` need not sample the feed inside every step; and
    # ``settled_stage(sigma, rhs, guess, t) -> (y, R(y, t))``, a stage that may stop short of
    # its solution (within a fraction of the time tolerances) with R at the state it
    # returns, which the first stage of each step then uses (module docstring)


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
    layers: list[LaidLayer] = field(default_factory=list)
    """Bed layers (start, end, volume, fed) covering [0, time] one after another: one per output
    interval, consecutive intervals that laid nothing merged into one empty layer (a
    pause), so every layer carries its own start and end time."""
    feed_jumps: list[tuple[float, float]] = field(default_factory=list)
    """Jumps of the feed located while stepping: (last time before, first time after)."""
    feed_samples: int = 0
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
              steady_tol: float | None, settings: MarchSettings, engine: Engine,
              key: str = "",
              on_output: Callable[[float, NDArray], None] | None = None,
              label: str = "t", trackers: Iterable[Tracker] = ()
              ) -> tuple[NDArray, TransientReport]:
    """March ``y0`` from t = 0 to ``t_end`` or until steady (module docstring).

    The controller steps; the run's trackers (:func:`~fipy_seg.stepping.trackers.run_trackers`:
    steady stop, frames, bed layers, progress, then ``trackers``, then the checkpoint) do the
    rest. ``engine`` (:mod:`fipy_seg.stepping.engines`) is the one ``system`` was built for:
    its stage tolerance bounds ``settings``' rtol and atol before any work, and its name goes
    into the report. ``key`` (the problem's fingerprint) is stored in the checkpoint, so that
    a resume with another problem is refused; ``on_output(t, y)`` is called at t = 0 and
    every output time (every step without ``settings.output_every``). Returns the final state
    and the report. Every MPI rank runs this loop on whole fields and takes the same steps;
    only the root rank (``system.is_root``) writes checkpoints and shows progress.

    Raises ``ValueError`` before any work for a run that cannot be done as asked
    (:func:`~fipy_seg.stepping.settings.check_feasible`), a feed that is not a function of
    time, or a checkpoint that does not fit; ``ConvergenceError`` when the steps fall below
    ``dt_min`` or the float resolution of t, or the run reaches ``max_steps``.
    """
    run = RunState(y=np.array(y0, dtype=float), t_end=t_end, label=label,
                   is_root=bool(getattr(system, "is_root", True)))
    feed = _FeedScan.create(system, settings, t_end, label)
    check_feasible(settings, t_end, engine, "x_end" if label == "x" else "t_end",
                   samples_feed=feed is not None)
    # the feed scan rides along as a tracker so that a resumed run lands on the same jumps
    trackers = run_trackers(settings, steady_tol, key, on_output,
                            [feed, *trackers] if feed is not None else trackers)
    checkpoint = next((k for k in trackers if isinstance(k, Checkpoint)), None)
    if settings.resume and checkpoint is not None and checkpoint.path.exists():
        checkpoint.load(run)
    if feed is not None:
        feed.check_function(run.t)
    y, t = run.y, run.t
    R = system.residual(y, t)
    run.rate = float(np.abs(R / system.mass).max())
    dt = run.dt if run.resumed else first_step(settings, t_end,
                                                _change_time(y, R, system.mass, settings))
    run.finished = t_end is not None and t >= t_end * (1 - 1e-12)
    t_lo = t                  # where the step's forcing starts (just after a jump at t)
    try:
        for tracker in trackers:
            tracker.start(run)
        while not run.finished:
            if run.steps + run.rejected >= settings.max_steps:
                raise ConvergenceError(f"the run reached max_steps = {settings.max_steps} at "
                                       f"{label} = {t:.6g}")
            stop = next_stop(t, t_end, settings)
            end_at = None     # forcing time at the end of a step landing on a located jump
            snap = _snap(t, settings)
            if feed is not None:
                stop, end_at, after = feed.landing(t, stop, snap)
                if after is not None and after > t_lo:
                    t_lo, R = after, system.residual(y, after)
            dt = min(dt, settings.dt_max or math.inf)
            lands = dt >= (stop - t) * (1 - 1e-9)
            if lands:
                dt = stop - t
            ins, feed_ratio = None, 0.0
            while feed is not None:
                t3 = _end_time(t, dt, lands, end_at)
                jump = feed.first_jump(t_lo, t3)
                if jump is not None:
                    a, b = jump
                    if b - t <= snap:            # at the start: force from just after it
                        t_lo, R = b, system.residual(y, b)
                    elif lands and t + dt - b <= snap:
                        end_at = a               # at the landing: force from just before
                    else:                        # inside: land on it
                        stop, end_at, lands, dt = b, a, True, b - t
                    continue
                feed_ratio, ins = feed.quadrature(t, t_lo, dt, t3)
                if feed_ratio <= 1.0:
                    break
                # the stage quadrature's error per unit time goes as dt^2
                dt *= max(0.1, 0.9 * feed_ratio ** -0.5)
                lands, end_at = False, None
                _check_step(t, dt, settings, label, "the feed varies faster than steps of")
            _check_step(t, dt, settings, label, "", lands)
            t3 = _end_time(t, dt, lands, end_at)
            outcome = _step(system, y, R, t, dt, t_lo, t3, settings, ins)
            run.stage_solves += 2
            if outcome is None:
                run.rejected += 1
                dt *= 0.25
                _check_step(t, dt, settings, label, "steps fell below")
                continue
            y_new, R_new, err, bed, fed = outcome
            if err > 1.0:
                run.rejected += 1
                dt *= max(0.2, 0.9 * err ** (-1 / 3))
                _check_step(t, dt, settings, label, "steps fell below")
                continue
            y, R = y_new, R_new
            t = stop if lands else t + dt
            t_lo = t
            if fed is not None:
                run.fed = fed if run.fed is None else run.fed + fed
            grow = min(5.0, max(0.2, 0.9 * max(err, 1e-10) ** (-1 / 3)))
            # the next step starts where the feed's quadrature allowed this one to go
            dt *= min(grow, 5.0 if feed_ratio <= 0 else 0.9 * feed_ratio ** -0.5)
            run.y, run.t, run.dt, run.steps = y, t, dt, run.steps + 1
            run.rate = float(np.abs(R / system.mass).max())
            run.output = is_output_time(t, t_end, settings)
            run.finished = t_end is not None and t >= t_end * (1 - 1e-12)
            for tracker in trackers:
                tracker.step(run, bed)
    finally:
        for tracker in trackers:
            tracker.close()
    for tracker in trackers:
        tracker.finish(run)
    frames = next(k for k in trackers if isinstance(k, Frames))
    bed = next(k for k in trackers if isinstance(k, BedLayers))
    report = TransientReport(engine=engine.name, steps=run.steps, rejected=run.rejected,
                             stage_solves=run.stage_solves, time=t, rate=run.rate,
                             steady=run.steady, fed=run.fed, deposited=bed.deposited,
                             layers=bed.layers, times=frames.times, frames=frames.frames)
    if feed is not None:
        report.feed_jumps = list(feed.located)
        report.feed_samples = feed.samples
    return y, report


def _snap(t: float, settings: MarchSettings) -> float:
    """Distance within which a located jump counts as at the step's start or landing: the
    smallest step, or 64 float spacings of t."""
    return max(settings.dt_min, 64 * math.ulp(max(abs(t), 1e-300)))


def _end_time(t: float, dt: float, lands: bool, end_at: float | None) -> float:
    """Forcing time at the end of a step: a step landing on a stop takes it from just before
    (on a located jump: its last time before), others from t + dt."""
    if not lands:
        return t + dt
    return end_at if end_at is not None else t + dt * (1 - 1e-12)


def _check_step(t: float, dt: float, settings: MarchSettings, label: str, why: str,
                lands: bool = False) -> None:
    """ConvergenceError when ``dt`` no longer advances t, or (``why`` given, saying why)
    fell below ``dt_min``; a step landing on a stop may be shorter than dt_min."""
    if t + dt <= t:
        raise ConvergenceError(f"the step {dt:.3g} fell below the float resolution of "
                               f"{label} = {t:.6g}: the run cannot advance")
    if why and not lands and dt < settings.dt_min:
        raise ConvergenceError(f"{why} dt_min = {settings.dt_min:g} at {label} = {t:.6g}")


def _change_time(y: NDArray, R: NDArray, mass: NDArray, settings: MarchSettings) -> float:
    """:data:`FIRST_CHANGE` times the time the initial rate of change takes to move the state
    by its own size, both in the error norm (inf when nothing changes)."""
    scale = settings.atol + settings.rtol * np.abs(y)
    size = float(np.sqrt(np.mean((y / scale) ** 2)))
    rate = float(np.sqrt(np.mean((R / mass / scale) ** 2)))
    return FIRST_CHANGE * size / rate if rate > 0 and size > 0 else math.inf


class _FeedScan(Tracker):
    """The feed sampled inside each step (module docstring, "Feed events"): located jumps,
    the stage quadrature checked against Simpson's rule, the largest feed rate met. Part of
    the controller; a tracker only to carry its jumps through checkpoints."""

    def __init__(self, system: TransientSystem, settings: MarchSettings,
                 t_end: float | None, label: str) -> None:
        self.inflow = system.inflow
        self.settings, self.t_end, self.label = settings, t_end, label
        self.scale = 0.0                                 # largest total feed rate sampled
        self.jumps: list[tuple[float, float]] = []       # located jumps ahead, by time
        self.located: list[tuple[float, float]] = []     # every jump located
        self.samples = 0
        self._nodes: tuple[float, float] | None = None
        self._values: NDArray | None = None

    @classmethod
    def create(cls, system: TransientSystem, settings: MarchSettings, t_end: float | None,
               label: str) -> "_FeedScan | None":
        """The scan of ``system``'s feed; None when nothing is fed (``inflow`` None, the
        chute) or the system says its feed does not depend on time."""
        if system.inflow(0.0) is None:
            return None
        varies = getattr(system, "time_dependent_feed", True)
        scan = cls(system, settings, t_end, label)
        scan.check_function(0.0)
        return scan if varies is not False else None

    def state(self) -> dict[str, NDArray]:
        return {"feed_jumps": np.array(self.jumps, dtype=float).reshape(-1, 2),
                "feed_located": np.array(self.located, dtype=float).reshape(-1, 2),
                "feed_scale": np.array(self.scale)}

    def restore(self, data: Mapping[str, NDArray], run: RunState, path: Path) -> None:
        if "feed_jumps" in data:
            self.jumps = [(float(a), float(b)) for a, b in data["feed_jumps"]]
            self.located = [(float(a), float(b)) for a, b in data["feed_located"]]
            self.scale = max(self.scale, float(data["feed_scale"]))

    def value(self, t: float) -> NDArray:
        self.samples += 1
        return np.asarray(self.inflow(t), dtype=float)

    def check_function(self, t: float) -> None:
        """ValueError unless two calls of the feed at ``t`` agree exactly."""
        first, again = self.value(t), self.value(t)
        self.scale = max(self.scale, float(np.abs(first).sum()))
        if not np.array_equal(first, again):
            raise ValueError(
                f"the feed is not a function of time: two calls at {self.label} = {t:.6g} "
                f"gave the inflow {first.tolist()} and {again.tolist()}; feed_fractions "
                "and rate must return the same value for the same time (for a random feed, "
                "draw it once and interpolate it in time)")

    def landing(self, t: float, stop: float, snap: float
                ) -> tuple[float, float | None, float | None]:
        """The step's stop and end forcing time given the located jumps ahead, and the first
        time after a jump within ``snap`` of ``t`` (the step's forcing starts there)."""
        self.jumps = [j for j in self.jumps if j[1] > t]
        after = None
        for a, b in self.jumps:
            if b <= t + snap:
                after = b
                continue
            if b <= stop - snap:
                return b, a, after
            if b <= stop + snap:
                return stop, a, after
            break
        return stop, None, after

    def _sample(self, t_lo: float, t_hi: float) -> NDArray:
        """The feed at the step's sample nodes, spaced at most ``feed_resolution``."""
        if self._nodes != (t_lo, t_hi):
            h = feed_spacing(self.settings, self.t_end, t_lo)
            m = max(FEED_NODES, math.ceil((t_hi - t_lo) / h))
            m += m % 2
            nodes = t_lo + (t_hi - t_lo) * np.arange(m + 1) / m
            nodes[-1] = t_hi
            self._values = np.array([self.value(float(s)) for s in nodes])
            self._nodes = (t_lo, t_hi)
            self.scale = max(self.scale, float(np.abs(self._values).sum(axis=1).max()))
        return self._values

    def first_jump(self, t_lo: float, t_hi: float) -> tuple[float, float] | None:
        """The first jump of the feed in [t_lo, t_hi], bracketed (last time before, first
        after), or None; a jump found is kept for the steps to land on."""
        values = self._sample(t_lo, t_hi)
        m = len(values) - 1
        nodes = t_lo + (t_hi - t_lo) * np.arange(m + 1) / m
        nodes[-1] = t_hi
        change = np.abs(np.diff(values, axis=0)).max(axis=1)
        padded = np.concatenate([[np.inf], change, [np.inf]])
        calm = np.minimum(padded[:-2], padded[2:])
        for k in np.flatnonzero((change > 0) & (change > JUMP_LEAD * calm)):
            jump = self._bisect(float(nodes[k]), values[k], float(nodes[k + 1]), values[k + 1],
                                float(change[k]), t_hi - t_lo)
            if jump is not None:
                self.jumps = sorted(self.jumps + [jump], key=lambda j: j[1])
                self.located.append(jump)
                return jump
        return None

    def _bisect(self, a: float, fa: NDArray, b: float, fb: NDArray, change: float,
                span: float) -> tuple[float, float] | None:
        """Halve [a, b] towards the half holding the feed's change: a jump if it stays in
        one half down to round-off (or to ``feed_tol`` of the sample spacing: a ramp too
        steep to resolve, integrated to that tolerance), None if it spreads out."""
        narrow = self.settings.feed_tol * min(span, feed_spacing(self.settings, self.t_end, a))
        while True:
            mid = 0.5 * (a + b)
            if not a < mid < b:
                break
            fm = self.value(mid)
            left, right = float(np.abs(fm - fa).max()), float(np.abs(fb - fm).max())
            if max(left, right) < JUMP_SHARE * change:
                if b - a <= narrow:
                    break
                return None
            if left >= right:
                b, fb, change = mid, fm, left
            else:
                a, fa, change = mid, fm, right
        # a jump is where a feed that is not a function of time shows up first
        for when, was in ((a, fa), (b, fb)):
            if not np.array_equal(self.value(when), was):
                self.check_function(when)
        return a, b

    def quadrature(self, t: float, t_lo: float, dt: float, t3: float
                   ) -> tuple[float, tuple[NDArray, NDArray, NDArray]]:
        """The step's feed-quadrature error over its tolerance, and the feed at the three
        stage times (t_lo, t + gamma dt, t3)."""
        values = self._sample(t_lo, t3)
        f2 = self.value(t + GAMMA * dt)
        stage = W_COEF * (values[0] + f2) + D_COEF * values[-1]
        m = len(values) - 1
        simpson = (values[0] + values[-1] + 4 * values[1:-1:2].sum(axis=0)
                   + 2 * values[2:-1:2].sum(axis=0)) / (3 * m)
        error = float(np.abs(stage - simpson).max())
        ratio = 0.0 if self.scale == 0 else error / (self.settings.feed_tol * self.scale)
        return ratio, (values[0], f2, values[-1])


def _step(system: TransientSystem, y: NDArray, R1: NDArray, t: float, dt: float, t1: float,
          t3: float, settings: MarchSettings,
          ins: tuple[NDArray, NDArray, NDArray] | None = None):
    """One TR-BDF2 step from t to t + dt with the first stage's forcing at ``t1`` (R1 is
    R(y, t1)) and the last's at ``t3``; ``ins`` the feed at the stage times if already
    sampled. None if a stage failed or a concentration went negative, else (y_new, R_new,
    scaled error, bed volumes, fed volumes)."""
    mass = system.mass
    sigma = 1.0 / (D_COEF * dt)
    t2 = t + GAMMA * dt
    f1 = -R1 / mass
    try:
        rhs2 = sigma * mass * y - R1
        # each stage starts from a prediction (the module docstring's "Stage guesses")
        guess = np.clip(y + (GAMMA * dt) * f1, 0.0, 1.0)
        settled = getattr(system, "settled_stage", None)
        if settled is None:
            y2 = system.stage(sigma, rhs2, guess, t2)
            R2 = rhs2 - sigma * mass * y2
        else:
            y2, R2 = settled(sigma, rhs2, guess, t2)
        rhs3 = sigma * mass * y - (W_COEF / D_COEF) * (R1 + R2)
        guess = y + dt * f1 + (y2 - y - (GAMMA * dt) * f1) / GAMMA ** 2
        y3 = system.stage(sigma, rhs3, np.clip(guess, 0.0, 1.0), t3)
    except ConvergenceError:
        return None
    if float(y3.min()) < -NEGATIVE_TOL or float(y2.min()) < -NEGATIVE_TOL:
        return None
    R3 = rhs3 - sigma * mass * y3
    # the error estimate reads R2 from the stage equation, as R3: a stage that stopped short
    # by d has R(Y2) off its equation's value by about J d, which dt times would reach the
    # estimate, where the equation's value is off by sigma M d only
    f2, f3 = (sigma * mass * y2 - rhs2) / mass, -R3 / mass
    lte = 2 * K_LTE * dt * (-f1 / GAMMA + f2 / (GAMMA * (1 - GAMMA)) - f3 / (1 - GAMMA))
    scale = settings.atol + settings.rtol * np.maximum(np.abs(y), np.abs(y3))
    err = float(np.sqrt(np.mean((lte / scale) ** 2)))
    weights = (W_COEF, W_COEF, D_COEF)
    outs = [system.outflow(v, s) for v, s in ((y, t1), (y2, t2), (y3, t3))]
    bed = None if outs[0] is None else dt * sum(b * o for b, o in zip(weights, outs))
    if ins is None:
        ins = [system.inflow(s) for s in (t1, t2, t3)]
    fed = None if ins[0] is None else dt * sum(b * v for b, v in zip(weights, ins))
    # the residual at the new state (first stage of the next step), at the true time
    R_new = R3 if t3 == t + dt else system.residual(y3, t + dt)
    return y3, R_new, err, bed, fed


