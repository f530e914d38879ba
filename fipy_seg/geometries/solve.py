"""``solve_steady(problem)`` and ``solve(problem, t_end)`` for a problem of any geometry.

A problem (:class:`~fipy_seg.geometries.chute.ChuteProblem`,
:class:`~fipy_seg.geometries.heap.HeapProblem`, :class:`~fipy_seg.geometries.cone.ConeProblem`)
is built once and solved as often as wanted; the geometry modules' ``solve_*`` functions are
conveniences that build one and call these.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from fipy_seg.geometries import chute
from fipy_seg.geometries.fed_layer import LayerProblem, solve_layer_steady, solve_layer_transient
from fipy_seg.results.result import Result
from fipy_seg.stepping.engines import Engine
from fipy_seg.stepping.settings import MarchSettings
from fipy_seg.stepping.trackers import Tracker

Problem = chute.ChuteProblem | LayerProblem
"""Any problem a geometry module builds."""


def _checked(problem: Any) -> Problem:
    if not isinstance(problem, (chute.ChuteProblem, LayerProblem)):
        raise TypeError(f"problem must be a ChuteProblem, HeapProblem or ConeProblem, got "
                        f"{type(problem).__name__}")
    return problem


def solve_steady(problem: Problem, *, tol: float | None = None) -> Result:
    """The steady state of ``problem``; ``tol`` is the scaled Newton residual (default: the
    geometry's own, 1e-10 for the chute, 1e-11 per column for the fed layers)."""
    problem = _checked(problem)
    given = {} if tol is None else {"tol": tol}
    if isinstance(problem, chute.ChuteProblem):
        return chute.steady(problem, **given)
    return solve_layer_steady(problem, **given)


def solve(problem: Problem, t_end: float | None = None, *, steady_tol: float | None = None,
          initial: Any = None, engine: str | Engine = "numpy",
          settings: MarchSettings | None = None,
          trackers: Iterable[Tracker] = (), **options: Any) -> Result:
    """A transient of ``problem`` to ``t_end`` or until max |dc/dt| < ``steady_tol``.

    Fed layers: time in s from ``initial`` (default: the feed everywhere). Chute: from well
    mixed, in delta^2/D with the mass constraint (a periodic chute) or, with the flux
    constraint, down the chute in u_s delta^2/D (``initial`` does not apply). ``engine`` is
    the stage solver ("numpy" or "fipy", or an engine object of
    :mod:`fipy_seg.stepping.engines` holding its settings); ``options`` are the engine's
    settings (``tol``; ``sweep_tol``, ``max_sweeps``) and, with ``settings``, fields of
    :class:`~fipy_seg.stepping.settings.MarchSettings`; ``trackers`` are a user's own
    :class:`~fipy_seg.stepping.trackers.Tracker` objects, called after every accepted step
    (after the run's own: steady stop, frames, bed, progress; before its checkpoint).
    """
    problem = _checked(problem)
    if isinstance(problem, chute.ChuteProblem):
        if initial is not None:
            raise ValueError("initial does not apply to a chute: its transients start well "
                             "mixed")
        return chute.transient(problem, t_end, steady_tol, engine, settings, trackers,
                               **options)
    return solve_layer_transient(problem, t_end, steady_tol, initial, engine, settings,
                                 trackers, **options)
