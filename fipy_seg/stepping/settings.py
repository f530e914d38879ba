"""How a transient marches: one settings object for every transient entry point and engine.

``heap.solve_transient``, ``cone.solve_transient``, ``chute.solve_periodic`` and
``chute.solve_marching`` take ``settings=MarchSettings(...)`` and/or any of its fields as
keyword options (``record=True, output_every=0.5``); :func:`march_settings` merges and checks
them. Times are in the problem's time unit: seconds for heaps and cones, delta^2/D for the
periodic chute, u_s delta^2/D (distance) for the marching chute.

Plain Python: this module never imports FiPy.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, fields, replace
from os import PathLike
from typing import Any

from fipy_seg.base import checks as check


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
        |error| <= atol + rtol |c| in every cell (both engines).
    tol : float
        Convergence of each implicit stage on the numpy engine: the scaled residual of its
        Newton solves.
    sweep_tol : float
        Convergence of each implicit stage on the FiPy engine: the largest change of a
        concentration between two sweeps.
    max_sweeps : int
        Sweeps a stage may take on the FiPy engine (else the step is retried shorter).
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
    breakpoints : tuple of float
        Times steps must land on (a feed switch); forcing is taken from just before each
        breakpoint for the step that ends there.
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
    tol: float = 1e-10
    sweep_tol: float = 1e-10
    max_sweeps: int = 60
    max_steps: int = 100_000
    output_every: float | None = None
    record: bool = False
    series: str | PathLike | None = None
    breakpoints: tuple[float, ...] = ()
    checkpoint: str | PathLike | None = None
    checkpoint_every: int = 20
    resume: bool = False
    progress: bool | None = None

    def __post_init__(self) -> None:
        for name in ("dt0", "dt_max", "output_every"):
            check.optional(check.positive, name, getattr(self, name))
        for name in ("dt_min", "rtol", "atol", "tol", "sweep_tol"):
            check.positive(name, getattr(self, name))
        for name in ("max_sweeps", "max_steps", "checkpoint_every"):
            check.integer(name, getattr(self, name), 1)
        for name in ("record", "resume"):
            check.flag(name, getattr(self, name))
        if self.progress is not None:
            check.flag("progress", self.progress)
        breakpoints = tuple(sorted(check.nonnegative("breakpoints", t)
                                   for t in self.breakpoints))
        object.__setattr__(self, "breakpoints", breakpoints)
        if self.dt0 is not None and self.dt_max is not None and self.dt0 > self.dt_max:
            raise ValueError(f"dt0 ({self.dt0:g}) must not exceed dt_max ({self.dt_max:g})")


OPTION_NAMES = tuple(f.name for f in fields(MarchSettings))


ENGINE_ONLY = {"numpy": ("tol",), "fipy": ("sweep_tol", "max_sweeps")}
"""Settings that only one engine's stage solver reads: setting one for the other engine is an
error, never silently ignored."""


def march_settings(settings: MarchSettings | None = None, engine: str | None = None,
                   **options: Any) -> MarchSettings:
    """``settings`` (default ``MarchSettings()``) with ``options`` (its fields by name)
    replaced; ``TypeError`` naming any unknown option, or any option (given here or changed
    in ``settings``) that only the other ``engine`` reads (:data:`ENGINE_ONLY`)."""
    if settings is not None and not isinstance(settings, MarchSettings):
        raise TypeError(f"settings must be a MarchSettings, got {type(settings).__name__}")
    unknown = sorted(set(options) - set(OPTION_NAMES))
    if unknown:
        raise TypeError(f"unknown marching option{'s' * (len(unknown) > 1)} "
                        f"{', '.join(unknown)}; MarchSettings takes {', '.join(OPTION_NAMES)}")
    out = replace(settings or MarchSettings(), **options)
    if engine is not None:
        default = MarchSettings()
        for other, names in ENGINE_ONLY.items():
            if other == engine:
                continue
            wrong = [k for k in names if k in options or getattr(out, k) != getattr(default, k)]
            if wrong:
                raise TypeError(f"{', '.join(wrong)} only applies to engine={other!r}; this "
                                f"run uses engine={engine!r}")
    return out


def split_run_options(problem_type: type, options: dict[str, Any]
                  ) -> tuple[dict[str, Any], dict[str, Any]]:
    """Keyword arguments of a convenience ``solve_*`` split into the parameters of
    ``problem_type``'s constructor and the run's options (fields of :class:`MarchSettings`,
    checked by :func:`march_settings`); ``TypeError`` naming any argument that is neither."""
    names = [k for k in inspect.signature(problem_type).parameters
             if k not in ("diameters", "feed_fractions", "fractions")]
    unknown = sorted(set(options) - set(names) - set(OPTION_NAMES))
    if unknown:
        raise TypeError(f"unknown argument{'s' * (len(unknown) > 1)} {', '.join(unknown)}; "
                        f"{problem_type.__name__} takes {', '.join(names)}, and the run "
                        f"takes {', '.join(OPTION_NAMES)}")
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


def first_step(settings: MarchSettings, t_end: float | None) -> float:
    """The first step: ``settings.dt0``, else 1e-6 of the run (or of one time unit)."""
    if settings.dt0 is not None:
        return settings.dt0
    return 1e-6 * (t_end if t_end is not None else 1.0)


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
