"""A sweep of bad and extreme calls to every public entry point, as a new user makes them.

Each bad call must fail before any work with a TypeError (wrong kind of value) or a
ValueError (right kind, wrong value) whose message names the argument; each extreme but
legal call must return a bounded, honest result: 0 <= c <= 1 and sum c = 1 to the solver
tolerance, with diagnostics saying so (no BoundsWarning: pytest turns it into an error).
The categories and what each holds are listed in docs/verification.md. Each kind of bad
value goes once to each entry point, and each argument once to the line that checks it: the
same check is not repeated for every argument of every function.
"""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

from fipy_seg import bin_distribution, chute, cone, distribution, heap
from fipy_seg.base.paper import CONE, FIGURE1_HEAP
from fipy_seg.physics.kinematics import cone_velocity, gamma_number, heap_feed_rate, heap_velocity
from fipy_seg.physics.percolation import LogRatioLaw, PercolationWarning, TabulatedLaw
from fipy_seg.physics.sizes import discrete

A3 = [1e-3, 2e-3, 3e-3]
F3 = [1 / 3] * 3
CHUTE = dict(diameters=[1.0, 2.0, 3.0], fractions=F3)
SMALL_HEAP = dict(diameters=A3, feed_fractions=F3, **FIGURE1_HEAP, nx=12, nz=4)
SMALL_CONE = dict(diameters=A3, feed_fractions=F3, **CONE, nr=12, nz=4)

BAD_NUMBERS = [("a string", "fast", TypeError), ("None", None, TypeError),
               ("a list", [1.0, 2.0], TypeError), ("a bool", True, TypeError),
               ("nan", float("nan"), ValueError), ("inf", float("inf"), ValueError),
               ("-inf", -float("inf"), ValueError), ("zero", 0.0, ValueError),
               ("negative", -1.0, ValueError)]
"""Every kind of value a number argument > 0 refuses (each a branch of base.checks)."""

ENTRY_POINTS = {
    "chute.solve_steady": (chute.solve_steady, CHUTE, "tol"),
    "chute.solve_periodic": (chute.solve_periodic, {**CHUTE, "t_end": 0.01, "cells": 20},
                             "t_end"),
    "chute.solve_marching": (chute.solve_marching, {**CHUTE, "x_end": 0.01, "cells": 20},
                             "x_end"),
    "heap.solve_steady": (heap.solve_steady, SMALL_HEAP, "D"),
    "heap.solve_transient": (heap.solve_transient, {**SMALL_HEAP, "t_end": 0.1}, "t_end"),
    "cone.solve_steady": (cone.solve_steady, SMALL_CONE, "Q"),
    "cone.solve_transient": (cone.solve_transient, {**SMALL_CONE, "t_end": 0.1}, "delta"),
}
"""Entry point -> (function, a valid call, one number argument > 0 it takes): every kind of
bad number goes to every entry point through this one argument."""

OTHER_NUMBERS = {
    "chute.solve_steady": ["Gamma", "B"],
    "chute.solve_periodic": ["steady_tol"],
    "heap.solve_steady": ["L", "delta", "q", "k", "tol"],
    "cone.solve_steady": ["R", "r_feed", "k"],
}
"""The other number arguments, each checked where it is read (the geometry, the layer, the
mixture, the run): one bad value each shows it is checked and named. Arguments read by the
same line for another entry point (a heap transient's L is its HeapProblem's) are not
repeated."""

LEGAL = {("t_end", "None"), ("x_end", "None")}
"""Legal values: no end time means run until steady."""


def _calls_bad_numbers():
    for entry, (fn, base, name) in ENTRY_POINTS.items():
        for label, value, error in BAD_NUMBERS:
            if (name, label) not in LEGAL:
                yield pytest.param(fn, {**base, name: value}, error, name,
                                   id=f"{entry}-{name}-{label}")
    for entry, names in OTHER_NUMBERS.items():
        fn, base, _ = ENTRY_POINTS[entry]
        for name in names:
            # Gamma and B may be 0 (no segregation): negative is what every one refuses
            yield pytest.param(fn, {**base, name: -1.0}, ValueError, name,
                               id=f"{entry}-{name}-negative")


@pytest.mark.parametrize("fn, kwargs, error, name", list(_calls_bad_numbers()))
def test_bad_numbers_are_refused_naming_the_argument(fn, kwargs, error, name):
    with pytest.raises(error, match=rf"\b{name}\b"):
        fn(**kwargs, **({"progress": False} if "t_end" in kwargs or "x_end" in kwargs
                       else {}))


def test_problems_are_solved_only_when_they_are_problems():
    """fipy_seg.solve and solve_steady take a problem object, check it and their own
    arguments."""
    from fipy_seg import solve, solve_steady

    problem = chute.ChuteProblem(**CHUTE, cells=20)
    with pytest.raises(TypeError, match="problem must be a ChuteProblem"):
        solve_steady(dict(CHUTE))
    with pytest.raises(ValueError, match=r"\btol\b"):
        solve_steady(problem, tol=0.0)
    with pytest.raises(ValueError, match="initial does not apply to a chute"):
        solve(problem, 0.01, initial=np.full((3, 20), 1 / 3), progress=False)


BAD_MIXTURES = [
    ("one class", dict(diameters=[1e-3], fractions=[1.0]), ValueError, "at least 2"),
    ("negative diameter", dict(diameters=[-1e-3, 2e-3], fractions=[0.5, 0.5]), ValueError,
     "> 0"),
    ("zero diameter", dict(diameters=[0.0, 2e-3], fractions=[0.5, 0.5]), ValueError, "> 0"),
    ("nan diameter", dict(diameters=[np.nan, 2e-3], fractions=[0.5, 0.5]), ValueError,
     "finite"),
    ("duplicate diameters", dict(diameters=[1e-3, 1e-3], fractions=[0.5, 0.5]), ValueError,
     "distinct"),
    ("string diameters", dict(diameters="1mm", fractions=[1.0]), TypeError, "diameters"),
    ("2D diameters", dict(diameters=[[1e-3, 2e-3]], fractions=[0.5, 0.5]), ValueError,
     "diameters"),
    ("fractions too short", dict(diameters=A3, fractions=[0.5, 0.5]), ValueError,
     "one entry per class"),
    ("fractions too long", dict(diameters=A3, fractions=[0.25] * 4), ValueError,
     "one entry per class"),
    ("fractions sum 1.2", dict(diameters=A3, fractions=[0.5, 0.5, 0.2]), ValueError,
     "sum to 1"),
    ("fractions sum 0.9", dict(diameters=A3, fractions=[0.3, 0.3, 0.3]), ValueError,
     "sum to 1"),
    ("negative fraction", dict(diameters=A3, fractions=[1.2, -0.1, -0.1]), ValueError, ">= 0"),
    ("nan fraction", dict(diameters=A3, fractions=[np.nan, 0.5, 0.5]), ValueError, "finite"),
    ("string fractions", dict(diameters=A3, fractions="equal"), TypeError, "fractions"),
    ("None fractions", dict(diameters=A3, fractions=None), TypeError, "fractions"),
]
"""Mixtures no solver accepts (the heap and cone name their fractions ``feed_fractions``)."""

ROUTES = ("negative diameter", "fractions sum 1.2")
"""One bad diameter and one bad fraction: enough to show an entry point checks its mixture
with the shared checks (every kind of bad mixture goes to the heap)."""


def _calls_bad_mixtures():
    for label, mix, error, match in BAD_MIXTURES:
        bad = "fractions" if "fraction" in label else "diameters"
        layer_mix = {"diameters": mix["diameters"], "feed_fractions": mix["fractions"]}
        layer_name = "feed_fractions" if bad == "fractions" else bad
        yield pytest.param(heap.solve_steady, {**SMALL_HEAP, **layer_mix}, error, match,
                           layer_name, id=f"heap-{label}")
        if label not in ROUTES:
            continue
        chute_mix = {"diameters": mix["diameters"], "fractions": mix["fractions"]}
        yield pytest.param(chute.solve_steady, chute_mix, error, match, bad,
                           id=f"chute-{label}")
        yield pytest.param(cone.solve_transient, {**SMALL_CONE, **layer_mix, "t_end": 0.1},
                           error, match, layer_name, id=f"cone-transient-{label}")
        yield pytest.param(discrete, chute_mix, error, match, bad, id=f"discrete-{label}")


@pytest.mark.parametrize("fn, kwargs, error, match, name", list(_calls_bad_mixtures()))
def test_bad_mixtures_are_refused(fn, kwargs, error, match, name):
    """The message says what is wrong and names the argument."""
    with pytest.raises(error, match=match) as info:
        fn(**kwargs, **({"progress": False} if "t_end" in kwargs else {}))
    assert re.search(rf"\b{name}\b", str(info.value)), info.value


BAD_OPTIONS = [
    (chute.solve_steady, dict(**CHUTE, constraint="volume"), ValueError, "constraint"),
    (chute.solve_steady, dict(**CHUTE, profile="parabolic"), ValueError, "profile"),
    (chute.solve_steady, dict(**CHUTE, method="lu"), ValueError, "method"),
    (chute.solve_steady, dict(**CHUTE, cells=4), ValueError, "cells must be an integer >= 8"),
    (chute.solve_steady, dict(**CHUTE, cells=10.5), TypeError, "cells"),
    (chute.solve_steady, dict(**CHUTE, cells="many"), TypeError, "cells"),
    (chute.solve_steady, dict(**CHUTE, fitted="yes"), TypeError, "fitted"),
    (chute.solve_steady, dict(**CHUTE, B=-0.1), ValueError, "B"),
    (chute.solve_periodic, dict(**CHUTE, t_end=None, steady_tol=None), ValueError, "t_end"),
    (chute.solve_periodic, dict(**CHUTE, t_end=0.1, engine="gpu"), ValueError, "engine"),
    (chute.solve_periodic, dict(**CHUTE, t_end=0.1, dt_mx=0.1), TypeError, "dt_mx"),
    (chute.solve_periodic, dict(**CHUTE, t_end=0.1, checkpoint_every=0), ValueError,
     "checkpoint_every"),
    (chute.solve_periodic, dict(**CHUTE, t_end=0.1, rtol=0.0), ValueError, "rtol"),
    (chute.solve_periodic, dict(**CHUTE, t_end=0.1, dt0=-1.0), ValueError, "dt0"),
    (chute.solve_periodic, dict(**CHUTE, t_end=0.1, max_steps=0), ValueError, "max_steps"),
    (chute.solve_periodic, dict(**CHUTE, t_end=0.1, output_every=0.0), ValueError,
     "output_every"),
    (chute.solve_marching, dict(**CHUTE, x_end=0.1, development=1.5), ValueError,
     "development"),
    (heap.solve_steady, dict(SMALL_HEAP, nx=3), ValueError, "nx"),
    (heap.solve_steady, dict(SMALL_HEAP, nz=4.5), TypeError, "nz"),
    (heap.solve_steady, dict(SMALL_HEAP, grading="log"), ValueError, "grading"),
    (heap.solve_steady, dict(SMALL_HEAP, grading=-1e-4), ValueError, "grading"),
    (heap.solve_steady, dict(SMALL_HEAP, widths=[0.1, 0.1, 0.1, 0.1]), ValueError, "widths"),
    (heap.solve_steady, dict(SMALL_HEAP, widths=[0.2, -0.1, 0.2, 0.167]), ValueError,
     "widths"),
    (heap.solve_steady, dict(SMALL_HEAP, heights=[0.005, 0.005]), ValueError, "heights"),
    (heap.solve_steady, dict(SMALL_HEAP, heights="fine"), TypeError, "heights"),
    (heap.solve_steady, dict(SMALL_HEAP, method="lu"), ValueError, "method"),
    (heap.solve_transient, dict(SMALL_HEAP, t_end=0.1, along="van_leer"), ValueError,
     "along"),
    (heap.solve_transient, dict(SMALL_HEAP, t_end=0.1, initial=np.ones(5)), ValueError,
     "initial"),
    (heap.solve_transient, dict(SMALL_HEAP, t_end=0.1, grading="uniform",
                                initial=np.full((3, 4, 12), 0.6)), ValueError, "summing to 1"),
    (heap.solve_transient, dict(SMALL_HEAP, t_end=0.1, grading="uniform",
                                initial=np.full((3, 4, 12), -1 / 3)), ValueError, "initial"),
    (heap.solve_transient, dict(SMALL_HEAP, t_end=0.1, rate=2.0), TypeError, "rate"),
    (heap.solve_transient, dict(SMALL_HEAP, t_end=0.1, rate=lambda t: -1.0), ValueError,
     "rate"),
    (heap.solve_transient, dict(SMALL_HEAP, t_end=0.1, rate=lambda t: float("nan")),
     ValueError, "rate"),
    (heap.solve_transient, dict(SMALL_HEAP, t_end=0.1, feed_fractions=lambda t: [0.5, 0.5]),
     ValueError, "feed_fractions"),
    (heap.solve_transient, dict(SMALL_HEAP, t_end=0.1,
                                feed_fractions=lambda t: [0.9, 0.9, 0.9]), ValueError,
     "feed_fractions"),
    (heap.solve_transient, dict(SMALL_HEAP, t_end=0.1, breakpoints=(-1.0,)), ValueError,
     "breakpoints"),
    (heap.solve_transient, dict(SMALL_HEAP, t_end=0.1, engine="cuda"), ValueError, "engine"),
    (cone.solve_steady, dict(SMALL_CONE, r_feed=0.6), ValueError, "r_feed"),
    (cone.solve_steady, dict(SMALL_CONE, nr=1), ValueError, "nr"),
    (cone.solve_steady, dict(SMALL_CONE, widths=[0.1] * 4), ValueError, "widths"),
    (cone.solve_transient, dict(SMALL_CONE, t_end=-1.0), ValueError, "t_end"),
    (cone.solve_transient, dict(SMALL_CONE, t_end=None, steady_tol=0.0), ValueError,
     "steady_tol"),
]
"""Options: choices, grid sizes, graded grids, transient settings, functions of time."""


@pytest.mark.parametrize("fn, kwargs, error, match", BAD_OPTIONS,
                         ids=[f"{f.__module__.split('.')[-1]}.{f.__name__}-{m}-{i}"
                              for i, (f, _, _, m) in enumerate(BAD_OPTIONS)])
def test_bad_options_are_refused(fn, kwargs, error, match):
    extra = {"progress": False} if "t_end" in kwargs or "x_end" in kwargs else {}
    with pytest.raises(error, match=match):
        fn(**kwargs, **extra)


def test_a_law_given_with_b_is_the_one_used():
    """law and B together: the law wins (B = 0.1 is ignored, not refused): the result is the
    default B = 0.26's exactly and differs from B = 0.1's (on one grid: the automatic
    grading follows S)."""
    grid = dict(SMALL_HEAP, method="krylov", grading="uniform")
    both = heap.solve_steady(**grid, law=LogRatioLaw(0.26), B=0.1)
    law = heap.solve_steady(**grid)
    weak = heap.solve_steady(**grid, B=0.1)
    np.testing.assert_array_equal(both.phi, law.phi)
    assert np.abs(both.phi - weak.phi).max() > 0.01


BAD_BUILDING_BLOCKS = [
    (lambda: LogRatioLaw("big"), TypeError, "B"),
    (lambda: LogRatioLaw(-0.2), ValueError, "B"),
    (lambda: TabulatedLaw([1.0, 2.0], [[0.0, 1.0], [1.0, 0.0]]), ValueError, "antisymmetric"),
    (lambda: TabulatedLaw([1.0, 2.0], [[0.0, 1.0]]), ValueError, "table"),
    (lambda: TabulatedLaw([1.0, 2.0, 3.0], np.zeros((2, 2))), ValueError, "table"),
    (lambda: bin_distribution(distribution("lognormal"), 1, 0.5, 2.0), ValueError, "bins"),
    (lambda: bin_distribution(distribution("lognormal"), 2.5, 0.5, 2.0), ValueError, "bins"),
    (lambda: bin_distribution(distribution("lognormal"), 10, 2.0, 0.5), ValueError, "a_max"),
    (lambda: bin_distribution(distribution("lognormal"), 10, -1.0, 2.0), ValueError, "a_min"),
    (lambda: bin_distribution(distribution("lognormal"), 10, 0.5, 2.0, spacing="cubic"),
     ValueError, "spacing"),
    (lambda: bin_distribution(distribution("lognormal"), [0.5, 0.4, 2.0], None, None),
     ValueError, "edges"),
    (lambda: distribution("weibull"), ValueError, "weibull"),
    (lambda: distribution("lognormal", sigma=-0.3), ValueError, "sigma"),
    (lambda: distribution("normal", sigma=0.0), ValueError, "sigma"),
    (lambda: distribution("uniform", low=2.0, high=1.0), ValueError, "high"),
    (lambda: distribution("triangle", low=1.0, mode=6.0, high=5.0), ValueError, "mode"),
    (lambda: distribution("exponential", lam=0.0), ValueError, "lam"),
    (lambda: heap_feed_rate(0.0, 0.015), ValueError, "mdot"),
    (lambda: heap_feed_rate(11.7e-3, "wide"), TypeError, "gap"),
    (lambda: gamma_number(2e-3, 31.0, 0.062, 0.0), ValueError, "diffusivity"),
    (lambda: heap_velocity(np.array(0.1), np.array(-0.005), -1.0, 0.467, 0.01), ValueError,
     "q"),
    (lambda: cone_velocity(np.array(0.1), np.array(-0.005), 8.7e-4, 0.0, 0.01), ValueError,
     "R"),
]
"""Size laws, distributions and kinematics built directly."""


@pytest.mark.parametrize("build, error, match", BAD_BUILDING_BLOCKS,
                         ids=[f"block-{m}-{i}" for i, (_, _, m) in enumerate(BAD_BUILDING_BLOCKS)])
def test_bad_building_blocks_are_refused(build, error, match):
    with pytest.raises(error, match=match):
        build()


def _bounded(result) -> None:
    """The promise (not a measured error): the bounds to 1e-10, the sum of the classes to
    the package's BOUND_TOLERANCE 1e-9. Measured over the cases below: at most 1.0e-11 past
    a bound (the switching feed), the sum 1.0e-10 off (the cone at D = 1e-9)."""
    phi = result.phi
    assert phi.min() >= -1e-10 and phi.max() <= 1 + 1e-10
    np.testing.assert_allclose(phi.sum(axis=0), 1.0, rtol=0, atol=1e-9)
    assert result.diagnostics["bounded"]


EXTREME = [
    ("chute Gamma 1e-3", lambda: chute.solve_steady(**CHUTE, Gamma=1e-3)),
    pytest.param("chute Gamma 1e4", lambda: chute.solve_steady(**CHUTE, Gamma=1e4),
                 marks=pytest.mark.slow),
    ("chute B 0", lambda: chute.solve_steady(**CHUTE, B=0.0)),
    ("chute nearly equal sizes", lambda: chute.solve_steady([1.0, 1.0 + 1e-9], [0.5, 0.5],
                                                            Gamma=100.0)),
    ("chute ratio 100", lambda: chute.solve_steady([0.05, 5.0], [0.5, 0.5], Gamma=10.0)),
    ("chute a trace class", lambda: chute.solve_steady([1.0, 2.0], [1 - 1e-12, 1e-12],
                                                       Gamma=100.0)),
    ("chute 8 cells", lambda: chute.solve_steady(**CHUTE, Gamma=100.0, cells=8)),
    ("chute flux constraint", lambda: chute.solve_steady(**CHUTE, Gamma=100.0,
                                                         constraint="flux")),
    ("chute periodic high Gamma", lambda: chute.solve_periodic(**CHUTE, Gamma=1e3, cells=40,
                                                               t_end=0.05, progress=False)),
    ("heap D 1e-9", lambda: heap.solve_steady(**{**SMALL_HEAP, "D": 1e-9})),
    ("heap D 1e-3", lambda: heap.solve_steady(**{**SMALL_HEAP, "D": 1e-3})),
    ("heap q 1e-9", lambda: heap.solve_steady(**{**SMALL_HEAP, "q": 1e-9})),
    ("heap q 1", lambda: heap.solve_steady(**{**SMALL_HEAP, "q": 1.0})),
    ("heap 4 x 4", lambda: heap.solve_steady(**{**SMALL_HEAP, "nx": 4})),
    ("heap a trace class", lambda: heap.solve_steady(**{**SMALL_HEAP,
                                                        "feed_fractions": [1 - 2e-12, 1e-12,
                                                                           1e-12]})),
    ("heap one absent class", lambda: heap.solve_steady(**{**SMALL_HEAP,
                                                           "feed_fractions": [0.5, 0.0, 0.5]})),
    ("heap k 10", lambda: heap.solve_steady(**{**SMALL_HEAP, "k": 10.0})),
    ("heap transient rate 0", lambda: heap.solve_transient(**SMALL_HEAP, t_end=0.5,
                                                           rate=lambda t: 0.0,
                                                           progress=False)),
    ("heap transient switching feed", lambda: heap.solve_transient(
        **{**SMALL_HEAP, "feed_fractions": lambda t: [1.0, 0.0, 0.0] if t < 0.2
           else [0.0, 0.0, 1.0]}, t_end=0.5, breakpoints=(0.2,), progress=False)),
    ("cone D 1e-9", lambda: cone.solve_steady(**{**SMALL_CONE, "D": 1e-9})),
    ("cone r_feed 0.49", lambda: cone.solve_steady(**{**SMALL_CONE, "r_feed": 0.49})),
    ("cone 40 classes", lambda: cone.solve_steady(np.linspace(1e-3, 2e-3, 40),
                                                  np.full(40, 1 / 40),
                                                  **{k: v for k, v in SMALL_CONE.items()
                                                     if k not in ("diameters",
                                                                  "feed_fractions")})),
]
"""Extreme but legal: a bounded result that says it is bounded."""


def _extreme():
    for case in EXTREME:
        name, call = case.values if hasattr(case, "values") else case
        marks = case.marks if hasattr(case, "marks") else ()
        yield pytest.param(call, id=name, marks=marks)


@pytest.mark.parametrize("call", list(_extreme()))
def test_extreme_legal_calls_give_bounded_results(call):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PercolationWarning)
        _bounded(call())


def test_a_feed_zone_smaller_than_a_grain_says_how_far_off_its_bounds_it_is():
    """r_feed = 0.1 mm: the layer moves at 140 m/s by the axis, and the round-off of its
    extreme cells takes the sum of the classes 1.8e-9 off 1 (measured), beyond the bound
    tolerance 1e-9: the result says so in a BoundsWarning and in its diagnostics."""
    from fipy_seg.results.result import BoundsWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PercolationWarning)
        with pytest.warns(BoundsWarning, match="off their bounds by up to"):
            r = cone.solve_steady(**{**SMALL_CONE, "r_feed": 1e-4})
    assert not r.diagnostics["bounded"] and r.diagnostics["max_sum_error"] < 1e-8  # 1.8e-9


def test_size_guards_refuse_huge_problems_before_any_work():
    for call, match in [
            (lambda: heap.solve_steady(**{**SMALL_HEAP, "nx": 200_000, "nz": 1000}),
             "cells"),
            (lambda: chute.solve_steady(**CHUTE, cells=10**9), "cells"),
            (lambda: chute.solve_steady(**CHUTE, Gamma=1e12), "cells")]:
        with pytest.raises(ValueError, match=match):
            call()


def test_saved_files_that_are_not_results_are_refused(tmp_path):
    from fipy_seg.results.storage import load_result, save_result

    good = save_result(chute.solve_steady(**CHUTE, cells=20), tmp_path / "good")
    cases = {
        "random bytes": b"\x00\x01garbage" * 10,
        "text": b"phi,1,2,3\n",
        "truncated": good.read_bytes()[: len(good.read_bytes()) // 2],
        "empty": b"",
    }
    for name, data in cases.items():
        path = tmp_path / f"{name.replace(' ', '_')}.npz"
        path.write_bytes(data)
        with pytest.raises(ValueError, match=path.name):
            load_result(path)
    with pytest.raises(FileNotFoundError):
        load_result(tmp_path / "missing.npz")
