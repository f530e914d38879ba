"""The engines a transient's implicit stages are solved on, each an object holding its own
settings.

Every transient marches with the same adaptive TR-BDF2 controller
(:func:`~fipy_seg.stepping.trbdf2.integrate`, its settings in
:class:`~fipy_seg.stepping.settings.MarchSettings`); what differs is how each implicit stage
is solved:

- :class:`NumpyEngine` (``engine="numpy"``, the default): Newton on the scheme's residual,
  each step by the problem's column solver (band LU or GMRES), to the scaled residual
  ``tol`` (a heap's or cone's first stage of each step may stop sooner, within ``settle``
  of the time tolerances);
- :class:`FipyEngine` (``engine="fipy"``, which runs under MPI): FiPy's terms built from the
  same scheme, swept until the distance to the converged stage, as the sweeps' changes
  estimate it, is below ``sweep_tol``, at most ``max_sweeps`` times.

An engine is given by name (its settings then come from the run's keywords: ``tol=1e-10``)
or as an object (``engine=FipyEngine(max_sweeps=80)``). A setting of the engine the run does
not use is an error, never silently ignored.

Plain Python: this module never imports FiPy.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, ClassVar

from fipy_seg.base import checks as check

STAGE_TOL_FLOOR = 1e-10
"""The smallest stage tolerance the numpy engine derives from the time tolerances (``tol``
None): the scaled residual its Newton solves reach on every problem measured."""

STAGE_TOL_CEILING = 1e-8
"""The largest stage tolerance derived from the time tolerances: loose ones (an rtol of 1
to take fixed steps, say) still get stages whose error stays far below a step's, so that
the order in time is the scheme's."""

TOLERANCE_MARGIN = 100.0
"""``rtol`` and ``atol`` must be at least this many times the engine's stage tolerance
(``tol`` on the numpy engine, ``sweep_tol`` on FiPy): the local error estimate differences
the stage solutions, so below that it measures how well the stages converged, not the
step."""


@dataclass(frozen=True)
class NumpyEngine:
    """Stages solved by Newton on the scheme's own residual, in numpy and compiled loops.

    Attributes
    ----------
    tol : float or None
        Convergence of each stage: the scaled residual of its Newton solves. None: from the
        run's time tolerances, min(rtol, atol) / 100 kept between :data:`STAGE_TOL_FLOOR`
        and :data:`STAGE_TOL_CEILING` (1e-10 and 1e-8; 1e-8 at the default rtol and atol):
        :meth:`stage_tol`.
    settle : float
        A fed layer's (heap's, cone's) first stage of each TR-BDF2 step may stop once its
        residual r, as e = r / (sigma V), is within ``settle`` times the time tolerances:
        sqrt(mean((e / (atol + rtol |c|))^2)) <= settle
        (:meth:`~fipy_seg.schemes.flowing_layer.LayerScheme.settled_stage`); 0: every stage
        to ``tol``. The chute's stages always go to ``tol`` (it refuses any other value).
    """

    tol: float | None = None
    settle: float = 0.01

    name: ClassVar[str] = "numpy"
    stage_option: ClassVar[str] = "tol"
    """The setting that is the engine's stage tolerance (named in the run's errors)."""

    def __post_init__(self) -> None:
        check.optional(check.positive, "tol", self.tol)
        if not 0 <= check.nonnegative("settle", self.settle) < 1:
            raise ValueError(f"settle must lie in [0, 1) (a fraction of the time tolerances), "
                             f"got {self.settle!r}")

    def stage_tol(self, rtol: float, atol: float) -> float:
        """The stage tolerance of a run whose time tolerances are ``rtol`` and ``atol``:
        ``tol``, or if None the largest these allow
        (:data:`TOLERANCE_MARGIN` below the smaller of rtol and atol), between
        :data:`STAGE_TOL_FLOOR` and :data:`STAGE_TOL_CEILING`. A stage solved far below
        the local error the step may make buys nothing: at 1e-8 instead of 1e-10, a
        50-class cone took 16 % fewer Newton and 24 % fewer GMRES iterations, and its
        state moved 1.6e-8."""
        if self.tol is not None:
            return self.tol
        return min(max(min(rtol, atol) / TOLERANCE_MARGIN, STAGE_TOL_FLOOR), STAGE_TOL_CEILING)


@dataclass(frozen=True)
class FipyEngine:
    """Stages solved by FiPy's terms and sweeps (:mod:`fipy_seg.backends.fipy.engine`).

    Attributes
    ----------
    sweep_tol : float
        Convergence of each stage: the distance of any concentration from the converged
        stage, estimated from the sweeps' changes (the last change, or once they contract
        at a rate theta, the smaller of it and the change times theta / (1 - theta)).
    max_sweeps : int
        Sweeps a stage may take (else the step is retried shorter).
    """

    sweep_tol: float = 1e-10
    max_sweeps: int = 60

    name: ClassVar[str] = "fipy"
    stage_option: ClassVar[str] = "sweep_tol"

    def __post_init__(self) -> None:
        check.positive("sweep_tol", self.sweep_tol)
        check.integer("max_sweeps", self.max_sweeps, 1)

    def stage_tol(self, rtol: float, atol: float) -> float:
        """The stage tolerance: ``sweep_tol``, whatever the time tolerances."""
        return self.sweep_tol


Engine = NumpyEngine | FipyEngine
"""Either engine."""

ENGINES: dict[str, type[NumpyEngine] | type[FipyEngine]] = {
    "numpy": NumpyEngine, "fipy": FipyEngine}
"""The engines by name."""

ENGINE_OPTIONS = tuple(f.name for kind in ENGINES.values() for f in fields(kind))
"""Every engine's settings: the run's keywords that go to its engine."""


def engine_from(engine: Any, options: dict[str, Any]) -> tuple[Engine, dict[str, Any]]:
    """``engine`` (a name of :data:`ENGINES` or an engine object) as an engine object with
    the settings among ``options`` (a run's keywords) that are its own, and the options
    left. ``TypeError`` naming a setting of another engine, or any setting given beside an
    engine object (which holds its own); ``ValueError`` for an unknown name."""
    given = {k: options[k] for k in ENGINE_OPTIONS if k in options}
    rest = {k: v for k, v in options.items() if k not in given}
    if isinstance(engine, (NumpyEngine, FipyEngine)):
        own = {f.name for f in fields(engine)}
        other = [k for k in given if k not in own]
        if other:
            raise TypeError(f"{', '.join(other)} only applies to engine={_other(engine.name)!r}; "
                            f"this run uses engine={engine!r}")
        if given:
            raise TypeError(f"{', '.join(given)} given beside engine={engine!r}: an engine "
                            f"object holds its own settings ({type(engine).__name__}("
                            f"{', '.join(sorted(own))}))")
        return engine, rest
    if not isinstance(engine, str) or engine not in ENGINES:
        raise ValueError(f"engine must be one of {tuple(ENGINES)} or an engine object "
                         f"(NumpyEngine, FipyEngine), got {engine!r}")
    kind = ENGINES[engine]
    own = {f.name for f in fields(kind)}
    wrong = [k for k in given if k not in own]
    if wrong:
        raise TypeError(f"{', '.join(wrong)} only applies to engine={_other(engine)!r}; this "
                        f"run uses engine={engine!r}")
    return kind(**given), rest


def _other(name: str) -> str:
    """The name of the engine that is not ``name``."""
    return next(other for other in ENGINES if other != name)
