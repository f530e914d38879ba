"""How a transient marches: one settings object for every transient entry point and engine.

``heap.solve_transient``, ``cone.solve_transient``, ``chute.solve_periodic`` and
``chute.solve_marching`` take ``settings=MarchSettings(...)`` and/or any of its fields as
keyword options (``record=True, output_every=0.5``); :func:`march_settings` merges and checks
them. Times are in the problem's time unit: seconds for heaps and cones, delta^2/D for the
periodic chute, u_s delta^2/D (distance) for the marching chute. How each implicit stage is
solved is the engine's (:mod:`fipy_seg.stepping.engines`), with its own settings.

Plain Python: this module never imports FiPy.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Iterable
from dataclasses import dataclass, fields, replace
from os import PathLike
from typing import Any

from fipy_seg.base import checks as check
from fipy_seg.stepping.engines import ENGINE_OPTIONS, TOLERANCE_MARGIN, Engine, engine_from

FEED_RESOLUTION = 1e-4
"""Default ``feed_resolution`` as a fraction of the run's length (when marching to steady
state, of the time reached but at least 1 time unit): about 1e4 feed samples a run."""

MAX_FEED_SAMPLES = 10_000_000
"""Most feed samples a run may need at its ``feed_resolution`` (about 40 us each on a heap:
400 s) before it is refused."""

STEADY_RESOLUTION = 0.1
"""A run to steady state solves its stages to a residual of at most this fraction of
``steady_tol`` per unit mass as well (:func:`resolved_rate`)."""


@dataclass(frozen=True)
class MarchSettings:
    """Settings of a transient run.

    Attributes
    ----------
    dt0 : float or None
        First step; None: 1e-6 of the run's length (or of 1 time unit when marching to
        steady state).
    dt_max : float or None
        Largest step; None: no bound.
    dt_min : float
        Smallest step before the run gives up (``ConvergenceError``).
    rtol, atol : float
        Local error tolerances of the adaptive TR-BDF2 steps on the concentrations:
        the root mean square over every cell and class of error / (atol + rtol |c|) at
        most 1 (both engines); each at least
        :data:`~fipy_seg.stepping.engines.TOLERANCE_MARGIN` (100) times the engine's stage
        tolerance (``tol`` or ``sweep_tol``).
    max_steps : int
        Steps before the run gives up.
    output_every : float or None
        Interval between saved frames (``record``, ``series``) and deposited bed layers;
        steps land on these times. None: every step is a frame (``record``), the bed is one
        layer per step.
    record : bool
        Keep the frames in memory (``result.history``).
    series : path or None
        Stream the frames to ``<series>.pvd`` plus one VTU each while the run goes.
    breakpoints : float or tuple of float
        Times steps must land on (a feed switch; one number is one breakpoint); forcing is
        taken from just before each breakpoint for the step that ends there. Feed jumps are
        found without them too (``feed_resolution``); breakpoints place them exactly.
    feed_resolution : float or None
        Spacing of the feed samples inside each step (time unit): every event of the feed
        (``feed_fractions(t)``, ``rate(t)``) lasting at least this long is found, its jumps
        located to round-off and landed on like breakpoints. None: 1e-4 of ``t_end`` (of
        the time reached, at least 1e-4 time units, when marching to steady state).
    feed_tol : float
        Tolerance of the fed volume: in every step, the TR-BDF2 stage quadrature of the feed
        agrees with a composite Simpson rule on the feed samples to ``feed_tol`` times the
        step times the largest feed rate met (else the step is shortened before it is
        solved), so over a run the fed volume is the integral of the feed to ``feed_tol``
        times t_end times that rate (plus what events shorter than ``feed_resolution``
        hide). A feed that is constant between jumps is integrated to round-off.
    checkpoint : path or None
        NPZ file the state is saved to every ``checkpoint_every`` steps and at the end.
    checkpoint_every : int
    resume : bool
        Continue from ``checkpoint`` if it exists (the same problem, checked).
    progress : bool or None
        Progress bar; None shows it only on a terminal.
    """

    dt0: float | None = None
    dt_max: float | None = None
    dt_min: float = 1e-12
    rtol: float = 1e-3
    atol: float = 1e-6
    max_steps: int = 100_000
    output_every: float | None = None
    record: bool = False
    series: str | PathLike | None = None
    breakpoints: tuple[float, ...] = ()
    feed_resolution: float | None = None
    feed_tol: float = 1e-4
    checkpoint: str | PathLike | None = None
    checkpoint_every: int = 20
    resume: bool = False
    progress: bool | None = None

    def __post_init__(self) -> None:
        for name in ("dt0", "dt_max", "output_every", "feed_resolution"):
            check.optional(check.positive, name, getattr(self, name))
        for name in ("dt_min", "rtol", "atol", "feed_tol"):
            check.positive(name, getattr(self, name))
        for name in ("max_steps", "checkpoint_every"):
            check.integer(name, getattr(self, name), 1)
        for name in ("record", "resume"):
            check.flag(name, getattr(self, name))
        if self.progress is not None:
            check.flag("progress", self.progress)
        object.__setattr__(self, "breakpoints", _breakpoints(self.breakpoints))
        if self.dt0 is not None and self.dt_max is not None and self.dt0 > self.dt_max:
            raise ValueError(f"dt0 ({self.dt0:g}) must not exceed dt_max ({self.dt_max:g})")


def _breakpoints(value: Any) -> tuple[float, ...]:
    """``breakpoints`` as sorted times: one number is one breakpoint."""
    # a 0-d array is a number too (it is Iterable by type but cannot be iterated)
    scalar = check.is_number(value) or getattr(value, "ndim", None) == 0
    if not scalar and (isinstance(value, (str, bytes)) or not isinstance(value, Iterable)):
        raise TypeError(f"breakpoints must be a time or a sequence of times, got "
                        f"{value!r} ({type(value).__name__})")
    times = [value.item() if hasattr(value, "item") else value] if scalar else list(value)
    return tuple(sorted(check.nonnegative("breakpoints", t) for t in times))


OPTION_NAMES = tuple(f.name for f in fields(MarchSettings))


def march_settings(settings: MarchSettings | None = None, **options: Any) -> MarchSettings:
    """``settings`` (default ``MarchSettings()``) with ``options`` (its fields by name)
    replaced; ``TypeError`` naming any unknown option."""
    if settings is not None and not isinstance(settings, MarchSettings):
        raise TypeError(f"settings must be a MarchSettings, got {type(settings).__name__}")
    unknown = sorted(set(options) - set(OPTION_NAMES))
    if unknown:
        raise TypeError(f"unknown marching option{'s' * (len(unknown) > 1)} "
                        f"{', '.join(unknown)}; MarchSettings takes {', '.join(OPTION_NAMES)}")
    return replace(settings or MarchSettings(), **options)


def run_settings(engine: Any, settings: MarchSettings | None, options: dict[str, Any]
                 ) -> tuple[Engine, MarchSettings]:
    """A run's engine object (:func:`~fipy_seg.stepping.engines.engine_from`: ``engine`` by
    name or as an object, with its settings among ``options``) and its controller's settings
    (:func:`march_settings`: ``settings`` with the rest of ``options``)."""
    engine, options = engine_from(engine, options)
    return engine, march_settings(settings, **options)


def split_run_options(problem_type: type, options: dict[str, Any]
                  ) -> tuple[dict[str, Any], dict[str, Any]]:
    """Keyword arguments of a convenience ``solve_*`` split into the parameters of
    ``problem_type``'s constructor and the run's options (``trackers``, the engines'
    settings and the fields of :class:`MarchSettings`, checked by :func:`run_settings`);
    ``TypeError`` naming any argument that is none of these."""
    names = [k for k in inspect.signature(problem_type).parameters
             if k not in ("diameters", "feed_fractions", "fractions")]
    run = (*ENGINE_OPTIONS, *OPTION_NAMES)
    unknown = sorted(set(options) - set(names) - set(run) - {"trackers"})
    if unknown:
        raise TypeError(f"unknown argument{'s' * (len(unknown) > 1)} {', '.join(unknown)}; "
                        f"{problem_type.__name__} takes {', '.join(names)}, and the run "
                        f"takes trackers and {', '.join(run)}")
    return ({k: v for k, v in options.items() if k in names},
            {k: v for k, v in options.items() if k not in names})


def check_run_length(t_end: Any, steady_tol: Any, unit: str, name: str = "t_end"
                     ) -> tuple[float | None, float | None]:
    """Validate the two ways a transient ends: at ``t_end`` (> 0, finite; called ``name`` in
    the errors, e.g. ``x_end`` down a chute) and/or when its steady residual max |dc/dt|
    falls below ``steady_tol`` (> 0); at least one is needed."""
    t_end = check.optional(check.positive, name, t_end, unit)
    steady_tol = check.optional(check.positive, "steady_tol", steady_tol, f"1/{unit}")
    if t_end is None and steady_tol is None:
        raise ValueError(f"give {name} (the end of the run) or steady_tol (run until steady)")
    return t_end, steady_tol


def resolved_rate(steady_tol: float | None) -> float:
    """The rate of change [1/time unit] that every stage solve of a run resolves:
    :data:`STEADY_RESOLUTION` times ``steady_tol`` (0 for a run to ``t_end`` only).

    The rate the controller compares with ``steady_tol`` is that of the stage equation (R =
    rhs - sigma M y), which carries the stage solve's residual r. Solved only to the stage
    tolerance (1e-8 of the terms of each equation), the periodic chute of docs/cases/chute.md
    returned its guess unchanged from one stage and was declared steady at a true max
    |dy/dt| of 8.5e-6 against a steady_tol of 1e-9. Each stage therefore also solves to |r|
    <= rate M in every cell, so the rate tested is the true one to within a tenth of
    ``steady_tol``."""
    return 0.0 if steady_tol is None else STEADY_RESOLUTION * steady_tol


def first_step(settings: MarchSettings, t_end: float | None,
               change_time: float = math.inf) -> float:
    """The first step: ``settings.dt0``, else 1e-6 of the run (or of one time unit), at most
    ``change_time``: the controller passes 1/100 of the time over which the initial rate of
    change moves the state by its own size (Hairer, Norsett and Wanner's first step), so a
    very long run does not begin with a step the stages cannot solve."""
    if settings.dt0 is not None:
        return settings.dt0
    return min(1e-6 * (t_end if t_end is not None else 1.0), change_time)


def feed_spacing(settings: MarchSettings, t_end: float | None, t: float) -> float:
    """The largest spacing of the feed samples in a step from ``t`` (``feed_resolution``)."""
    if settings.feed_resolution is not None:
        return settings.feed_resolution
    return FEED_RESOLUTION * (t_end if t_end is not None else max(t, 1.0))


def check_feasible(settings: MarchSettings, t_end: float | None, engine: Engine,
                   end_name: str = "t_end", samples_feed: bool = True) -> None:
    """Refuse, before any work, a run that cannot be done as asked: tolerances below what
    the ``engine``'s stages resolve (:data:`~fipy_seg.stepping.engines.TOLERANCE_MARGIN`
    times its stage tolerance), and more landings (``t_end / dt_max``, ``t_end /
    output_every``, breakpoints) or, if the run ``samples_feed``, feed samples
    (:data:`MAX_FEED_SAMPLES`) than the run allows; the run's end ``t_end`` is called
    ``end_name`` in the messages."""
    stage_tol, stage_name = engine.stage_tol(settings.rtol, settings.atol), engine.stage_option
    floor = TOLERANCE_MARGIN * stage_tol
    for name in ("rtol", "atol"):
        value = getattr(settings, name)
        # a stage tolerance derived from this value times the margin can land an ulp above it
        if value < floor * (1 - 1e-12):
            raise ValueError(
                f"{name} = {value:g} asks for local errors the stages cannot resolve: each "
                f"implicit stage is solved to {stage_name} = {stage_tol:g}, so errors below "
                f"{floor:g} ({TOLERANCE_MARGIN:g} x {stage_name}) cannot be estimated (the "
                f"estimate would measure the stage solves, not the step, and the steps "
                f"shrink without end); give {name} >= {floor:g}, or a smaller "
                f"{stage_name} with it")
    if t_end is None:
        return
    steps = {"dt_max": settings.dt_max, "output_every": settings.output_every}
    for name, every in steps.items():
        if every is not None and t_end / every > settings.max_steps:
            raise ValueError(f"{end_name} / {name} = {t_end:g} / {every:g} = "
                             f"{t_end / every:.3g} steps at least, more than max_steps = "
                             f"{settings.max_steps}: raise {name} or max_steps, or shorten "
                             f"{end_name}")
    inside = sum(1 for b in settings.breakpoints if b <= t_end)
    if inside > settings.max_steps:
        raise ValueError(f"{inside} breakpoints up to {end_name} need as many steps, more "
                         f"than max_steps = {settings.max_steps}")
    spacing = feed_spacing(settings, t_end, 0.0)
    if samples_feed and t_end / spacing > MAX_FEED_SAMPLES:
        raise ValueError(f"feed_resolution = {spacing:g} over {end_name} = {t_end:g} samples "
                         f"the feed {t_end / spacing:.3g} times, more than "
                         f"{MAX_FEED_SAMPLES:.0e}: give a coarser feed_resolution (or "
                         f"breakpoints at the feed's switches)")


def next_stop(t: float, t_end: float | None, settings: MarchSettings) -> float:
    """The next time a step must land on after ``t``: an output time, a breakpoint or the
    end (inf when none)."""
    stops = [b for b in settings.breakpoints if b > t * (1 + 1e-12) + 1e-300]
    if settings.output_every is not None:
        k = math.floor(t / settings.output_every * (1 + 1e-12) + 1e-12) + 1
        stops.append(k * settings.output_every)
    if t_end is not None:
        stops.append(t_end)
    return min(stops, default=math.inf)


def is_output_time(t: float, t_end: float | None, settings: MarchSettings) -> bool:
    """Whether a step ending at ``t`` is an output: every step without ``output_every``,
    else the multiples of ``output_every`` and the end of the run."""
    if settings.output_every is None:
        return True
    ratio = t / settings.output_every
    return abs(ratio - round(ratio)) < 1e-9 * max(1.0, ratio) or (
        t_end is not None and t >= t_end * (1 - 1e-12))
