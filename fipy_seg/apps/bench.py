"""Benchmark: wall time, iterations and errors of every solver, as a table, a CSV and the
performance targets checked.

Run ``python -m fipy_seg.apps.bench`` (or ``fipy-seg bench``); ``--tiny`` runs a few small
cases in seconds (the test suite does), ``--skip-fipy`` leaves out the FiPy engine's rows.

Rows, by group:

* ``chute classes`` / ``chute cells``: the steady chute (direct and Krylov) against n and
  cells; error: L1 distance between distributions, max over depth of sum_i |phi_i -
  phi_ref,i|, against the same scheme on 8x finer cells;
* ``chute transient``: the periodic chute from well mixed to steady, and the march down the
  chute, on both engines; error: the same L1 distance to the steady solve;
* ``heap grid`` / ``heap classes``: the steady heap against cells and classes (log-normal
  bins, d50 = 2 mm, sigma = 0.3, 1-4 mm), both column solvers, on the default graded grids
  (cells: those of the grid); error: largest deposit error of any class and column against
  the grid's cells split 4 x 4 (3 classes; :mod:`fipy_seg.apps.accuracy`);
* ``heap transient`` / ``cone transient``: 60 s of flow from the feed everywhere on the
  figure-1 heap (and the README's cone) at the default grid; error: largest deposit
  difference from the steady solve; per-step cost against classes and cells (5 s of flow);
* ``heap target`` / ``cone target`` / ``chute target``: the rows the performance targets
  are checked on (:data:`TARGETS`): the heap steady with 3 classes and 50 and 100 bins, 60 s
  of flow whose feed switches at 30 s from the log-normal to its mirror image (heap: 20 and
  50 bins, cone: 20; error: the deposit's largest difference from the steady solve of the
  second feed), the 50-bin cone's first second (:data:`CONE_50`), and the 50-class chute
  against a reference fixed-point iteration on the same cells (:func:`fixed_point_chute`;
  ``speedup``: its wall time over the default solver's);
* ``fipy``: the FiPy engine on a short heap and cone transient, beside the numpy engine;
* ``closure cost``: the figure-1 heap steady and a short transient with the DEM loop's
  state-dependent closures (:data:`CLOSURE`, ``TabulatedB`` and ``ShearDiffusion``) next to
  the same run with the paper's constant B and D (``speedup`` of the closure's row: the
  constant run's wall time over its own; the target: within 2x, speedup >= 0.5).
* ``species cost``: the same two runs for four species of four densities (Duan et al.'s
  S(c), :data:`SPECIES_DENSITIES`) beside four size classes of the same diameters
  (``speedup``: the size classes' wall time over the species'; the target: within 1.2x,
  speedup >= 1/1.2).

``--group NAME`` (repeatable) runs only that group's rows, ``fipy-seg bench --group "heap
target" --group "cone target"`` the transient targets, say.

The fitted exponents are least-squares slopes of log time (or time per step) against log n
and log cells. Timings are wall clock on this machine; compare ratios across machines. The
steady ``heap target`` and ``chute target`` rows (a second or less each) are the best of
three runs (five for 3 classes), as ``timeit`` reports: one run on two shared cores varies
by about 10 %.
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any
from pathlib import Path

import numpy as np

from fipy_seg.apps.accuracy import restrict, split_grid
from fipy_seg.base.atomic import atomic_path
from fipy_seg.base.paper import CONE, FIGURE1_HEAP, FIGURE1_MIXTURE
from fipy_seg.base.versions import versions
from fipy_seg.physics.percolation import PercolationWarning
from fipy_seg.physics.sizes import bin_distribution, distribution

COLUMNS = ("group", "solver", "n", "cells", "setting", "wall_s", "steps", "iterations",
           "error", "speedup")

SWITCH_END, SWITCH_AT = 60.0, 30.0
"""The switching transients of the targets: seconds of flow, time of the switch."""


def switch_label(geometry: str, bins: int) -> str:
    """The label of a switching transient's target row."""
    return f"{geometry} transient {SWITCH_END:g} s, {bins} bins, switch at {SWITCH_AT:g} s"


SWITCH_TARGETS = (("heap", 20, 10.0), ("heap", 50, 25.0), ("cone", 20, 20.0))
"""(geometry, bins, wall-time bound [s]) of the switching transients (issue 21's targets)."""
CONE_50 = (50, 1.0, 120.0)
"""The 50-bin cone of issue 19's runs that took over 120 s: bins, seconds of flow, bound
[s]."""
CONE_50_LABEL = f"cone transient {CONE_50[1]:g} s, {CONE_50[0]} bins"

CLOSURE = "B(I) of the study"
"""The recorded closure (:data:`fipy_seg.dem.presets.RECORDED_CLOSURES`) timed against the
paper's constants: B(I) from the DEM study, D = C gammadot dbar^2."""
PAPER_CLOSURE = "paper closure"
CLOSURE_SIZES = ((200, 40), (100, 20), 2.0)
"""The ``closure cost`` runs of a full benchmark (:func:`closure_rows`): the steady grid,
the transient's grid and its seconds of flow."""


SPECIES = "species of 4 densities"
SIZE_ONLY = "size classes"
SPECIES_DIAMETERS = (1.0e-3, 1.25e-3, 1.5e-3, 1.75e-3)
"""The ``species cost`` mixture's diameters [m] (equal volume fractions)."""
SPECIES_DENSITIES = (2500.0, 3000.0, 3500.0, 4000.0)
"""Their densities [kg/m^3]: heavier with size, so every pair lies inside Duan et al.'s
fitted ranges (size ratio <= 1.75, density ratio <= 1.6)."""
SPECIES_SIZES = ((200, 40), (100, 20), 5.0)
"""The ``species cost`` runs of a full benchmark, as :data:`CLOSURE_SIZES`."""


def closure_runs(steady: tuple[int, int], transient: tuple[int, int], t_end: float
                 ) -> tuple[str, str]:
    """The labels of the ``closure cost`` runs (:func:`closure_rows`), before the closure's
    name."""
    return (f"heap steady {steady[0]}x{steady[1]}",
            f"heap transient {t_end:g} s {transient[0]}x{transient[1]}")


TARGETS = (
    ("heap transient 60 s, 200x40", "wall_s", "<=", 10.0),
    ("heap transient 60 s, 200x40", "error", "<=", 3e-3),
    ("chute periodic to steady, 10 classes", "wall_s", "<=", 1.0),
    ("heap steady, 3 classes", "wall_s", "<=", 0.05),
    ("heap steady, 50 bins", "wall_s", "<=", 0.25),
    ("heap steady, 100 bins", "wall_s", "<=", 2.0),
    *((switch_label(geometry, bins), "wall_s", "<=", bound)
      for geometry, bins, bound in SWITCH_TARGETS),
    (CONE_50_LABEL, "wall_s", "<=", CONE_50[2]),
    ("chute steady, 50 classes", "speedup", ">=", 20.0),
    *((f"{run}, {CLOSURE}", "speedup", ">=", 0.5) for run in closure_runs(*CLOSURE_SIZES)),
    *((f"{run}, {SPECIES}", "speedup", ">=", 1 / 1.2)
      for run in closure_runs(*SPECIES_SIZES)),
)
"""(row label, column, sense, bound) checked at the end of a full run."""


def _chute_classes(n: int):
    return bin_distribution(distribution("lognormal", sigma=0.3), n, 0.5, 2.0)


def _heap_classes(n: int):
    c = bin_distribution(distribution("lognormal", sigma=0.3, median=2e-3), n, 1e-3, 4e-3)
    return c.diameters, c.fractions


def _layer_mixture(n: int, densities: Sequence[float] | None) -> tuple[Any, Any]:
    """(diameters, fractions) of a layer row: the figure-1 mixture for 3 classes, else
    log-normal bins; with ``densities``, the :data:`SPECIES_DIAMETERS` as a SpeciesMixture of
    them (fractions None), or as size classes for ``densities=()``."""
    from fipy_seg.physics.species import SpeciesMixture

    if densities is not None:
        d, f = np.array(SPECIES_DIAMETERS), np.full(len(SPECIES_DIAMETERS),
                                                    1 / len(SPECIES_DIAMETERS))
        return (d, f) if len(densities) == 0 else (SpeciesMixture(d, densities, f), None)
    if n == 3:
        return np.array(FIGURE1_MIXTURE["diameters"]), np.array(FIGURE1_MIXTURE["feed_fractions"])
    return _heap_classes(n)


def _timed(fn: Callable[[], object], repeat: int = 1) -> tuple[object, float]:
    """fn's result and its shortest wall time over ``repeat`` runs [s]."""
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return out, best


def _l1(phi: np.ndarray, ref: np.ndarray) -> float:
    n, cells = phi.shape
    coarse = ref.reshape(n, cells, -1).mean(axis=2)
    return float(np.abs(phi - coarse).sum(axis=0).max())


FIXED_POINT_TOL = 1e-10
"""The reference fixed-point iteration stops where the chute's Newton solve does: every
equation's residual relative to the size of its terms below this (the default ``tol``)."""

FIXED_POINT_ITERATIONS = 20000
"""Iterations after which the reference fixed-point iteration gives up (ConvergenceError)."""


def fixed_point_chute(classes: Any, gamma: float, cells: int) -> tuple[np.ndarray, int]:
    """The reference solver of the ``chute target`` row: the steady periodic chute (mass
    constraint, linear profile, the paper's law) on ``cells`` cells by fixed-point iteration
    on the direct solver's discretisation (:class:`~fipy_seg.schemes.chute_cells.ZeroFluxSystem`,
    exponentially fitted pair fluxes), from well mixed.

    Each iteration (:meth:`~fipy_seg.schemes.chute_cells.ZeroFluxSystem.fixed_point`)
    freezes the pair-flux coefficients at the last iterate and solves every class exactly
    for them, O(n^2 cells) per iteration, no linear system; where the layer's Peclet number
    is large a cell ratio turns non-positive and the iteration has no next iterate
    (measured: 10 classes at Gamma >= 300). The steady solver starts its coarsest grid from
    at most five of these iterations; the reference iterates to the solution on the finest.
    It is a reference for moderate Peclet numbers (the ``chute target`` row's Gamma 200).
    Returns (phi (n, cells), iterations); ConvergenceError where a ratio is not positive
    and finite or after :data:`FIXED_POINT_ITERATIONS`."""
    from fipy_seg.geometries.chute import ChuteProblem
    from fipy_seg.linalg.newton import ConvergenceError
    from fipy_seg.schemes.chute_cells import ZeroFluxSystem

    problem = ChuteProblem(classes, None, Gamma=gamma, constraint="mass", cells=cells,
                           method="direct")
    system = ZeroFluxSystem(problem.s, problem.classes.fractions, problem.Gamma,
                            problem.shear, np.ones_like, cells)
    phi = np.repeat(problem.classes.fractions[:, None], cells, axis=1)
    for iteration in range(1, FIXED_POINT_ITERATIONS + 1):
        following = system.fixed_point(phi)
        if following is None:
            raise ConvergenceError(f"the reference fixed-point iteration has no next iterate "
                                   f"at iteration {iteration} (a cell ratio is not positive: "
                                   f"Gamma {gamma:g} is too strong for it, {cells} cells)")
        phi = following
        if np.max(np.abs(system.residual(phi)) / system.scale(phi)) < FIXED_POINT_TOL:
            return phi, iteration
    raise ConvergenceError(f"the reference fixed-point iteration did not converge in "
                           f"{FIXED_POINT_ITERATIONS} iterations (Gamma {gamma:g}, {cells} "
                           "cells)")


def chute_row(group: str, n: int, cells: int | None, method: str = "auto",
              gamma: float = 175.0, label: str = "", repeat: int = 1,
              against_fixed_point: bool = False) -> dict:
    """The steady chute; ``against_fixed_point``: also the reference fixed-point iteration
    (:func:`fixed_point_chute`) on the same cells, its wall time over this one's as
    ``speedup``."""
    from fipy_seg.geometries.chute import solve_steady

    c = _chute_classes(n)
    res, wall = _timed(lambda: solve_steady(c, None, Gamma=gamma, constraint="mass",
                                            cells=cells, method=method), repeat)
    cells = res.z.size
    ref = solve_steady(c, None, Gamma=gamma, constraint="mass", cells=8 * cells, method=method)
    used = res.parameters["column_solver"]
    speedup = (_timed(lambda: fixed_point_chute(c, gamma, cells), repeat)[1] / wall
               if against_fixed_point else "")
    return dict(group=group, solver=label or f"chute steady ({used})", n=n, cells=cells,
                setting=f"Gamma {gamma:g}", wall_s=wall, steps="",
                iterations=res.diagnostics["newton_iterations"], error=_l1(res.phi, ref.phi),
                speedup=speedup)


def chute_transient_row(label: str, n: int, kind: str, engine: str) -> dict:
    from fipy_seg.geometries.chute import solve_marching, solve_periodic, solve_steady

    c = _chute_classes(n)
    solve = solve_periodic if kind == "periodic" else solve_marching
    res, wall = _timed(lambda: solve(c, None, Gamma=30.0, cells=100, engine=engine,
                                     progress=False))
    ref = solve_steady(c, None, Gamma=30.0,
                       constraint="mass" if kind == "periodic" else "flux", cells=100)
    d = res.diagnostics
    return dict(group="chute transient", solver=label, n=n, cells=100,
                setting=f"{kind}, {engine}", wall_s=wall, steps=d["steps"],
                iterations=d.get("stage_solves", d.get("sweeps", 0)),
                error=float(np.abs(res.phi - ref.phi).sum(axis=0).max()))


def _closures(args: dict[str, float], closure: str | None) -> dict[str, Any]:
    """A layer's keywords ``args`` (with its constant ``D``) with the closures of the
    recorded closure named ``closure`` in place of the constant B and D (None: as given)."""
    if closure is None:
        return args
    from fipy_seg.dem.crossfit import closure_from_record
    from fipy_seg.dem.presets import RECORDED_CLOSURES

    record = next(r for r in RECORDED_CLOSURES if r["closure"] == closure)
    fitted = closure_from_record(record, density=2500.0)
    return {**{k: v for k, v in args.items() if k != "D"}, "segregation": fitted.segregation,
            "diffusion": fitted.diffusion}


def heap_row(group: str, n: int, nx: int, nz: int, method: str = "auto",
             label: str = "", reference: bool = False, repeat: int = 1,
             closure: str | None = None, grading: str = "auto",
             densities: Sequence[float] | None = None) -> dict:
    """The steady heap on its ``grading``; ``closure``: with that recorded closure
    (:func:`_closures`); ``densities``: the mixture of :func:`_layer_mixture`."""
    from fipy_seg.geometries import heap

    d, f = _layer_mixture(n, densities)
    args = _closures(FIGURE1_HEAP, closure)
    res, wall = _timed(lambda: heap.solve_steady(d, f, **args, nx=nx, nz=nz, grading=grading,
                                                 method=method),
                       repeat)
    error = ""
    if reference:
        ref = heap.solve_steady(d, f, **args, **split_grid(res, 4), method=method)
        error = float(np.abs(res.deposit - restrict(ref, 4)).max())
    return dict(group=group, solver=label or f"heap steady ({res.parameters['column_solver']})",
                n=res.classes.n, cells=res.phi[0].size, setting=_setting(res), wall_s=wall,
                steps="", iterations=res.diagnostics["newton_iterations"], error=error)


def _setting(result, t_end: float | None = None) -> str:
    rows, columns = result.grid.shape
    return f"{columns}x{rows}" + ("" if t_end is None else f", {t_end:g} s")


def layer_transient_row(group: str, geometry: str, n: int, nx: int, nz: int, t_end: float,
                        label: str = "", engine: str = "numpy",
                        switch: float | None = None, closure: str | None = None,
                        grading: str = "auto", densities: Sequence[float] | None = None,
                        against_steady: bool = True) -> dict:
    """A transient from the feed everywhere; ``switch``: at that time the feed switches to
    the fractions in reverse order (a breakpoint), and the error is measured against the
    steady solve of that second feed (no error without ``against_steady``: a run too short
    to near it); ``closure``: with that recorded closure (:func:`_closures`); ``grading``:
    the grid's; ``densities``: the mixture of :func:`_layer_mixture`."""
    from fipy_seg.geometries import cone, heap

    d, f = _layer_mixture(n, densities)
    if geometry == "heap":
        module, args, grid = heap, FIGURE1_HEAP, dict(nx=nx, nz=nz, grading=grading)
    else:
        module, args, grid = cone, CONE, dict(nr=nx, nz=nz, grading=grading)
    args = _closures(args, closure)
    feed, last, times = f, f, {}
    if switch is not None:
        last = f[::-1].copy()
        feed, times = (lambda t: f if t < switch else last), dict(breakpoints=(switch,))
    res, wall = _timed(lambda: module.solve_transient(d, feed, **args, **grid, t_end=t_end,
                                                      engine=engine, progress=False, **times))
    error = ""
    if against_steady:
        steady = module.solve_steady(d, last, **args, **grid)
        error = float(np.abs(res.deposit - steady.deposit).max())
    dd = res.diagnostics
    return dict(group=group, solver=label or f"{geometry} transient ({engine})", n=res.classes.n,
                cells=res.phi[0].size, setting=_setting(res, t_end), wall_s=wall,
                steps=dd["steps"], iterations=dd.get("stage_solves", dd.get("sweeps", 0)),
                error=error)


PAIRS = {"closure cost": ((PAPER_CLOSURE, {"closure": None}), (CLOSURE, {"closure": CLOSURE})),
         "species cost": ((SIZE_ONLY, {"densities": ()}),
                          (SPECIES, {"densities": SPECIES_DENSITIES}))}
"""Groups of runs timed twice, (name, keywords) of the reference and of the variant timed
against it."""


def paired_rows(group: str, steady: tuple[int, int], transient: tuple[int, int],
                t_end: float) -> list[tuple[Callable, tuple, dict]]:
    """The rows of a group of :data:`PAIRS`: the heap steady on the ``steady`` grid (nx,
    nz, best of three) and a transient of ``t_end`` seconds on the ``transient`` grid, each
    with the reference's keywords and then the variant's, labelled ``run, name``. Uniform
    grids: the default grading refines the inlet by each closure's own sublayer, so that
    the two would not solve on the same cells."""
    runs = ((heap_row, (group, 3, *steady), {"repeat": 3}),
            (layer_transient_row, (group, "heap", 3, *transient, t_end), {}))
    return [(fn, args, {**options, **keywords, "label": f"{run}, {name}",
                        "grading": "uniform"})
            for run, (fn, args, options) in zip(closure_runs(steady, transient, t_end), runs)
            for name, keywords in PAIRS[group]]


def closure_rows(steady: tuple[int, int], transient: tuple[int, int], t_end: float
                 ) -> list[tuple[Callable, tuple, dict]]:
    """The ``closure cost`` rows (:func:`paired_rows`): the paper's closure, then
    :data:`CLOSURE` (the runs of :data:`CLOSURE_SIZES` at the full size)."""
    return paired_rows("closure cost", steady, transient, t_end)


def compare_pairs(rows: list[dict]) -> None:
    """Give each variant row of a group of :data:`PAIRS` the wall time of its run with the
    reference over its own, as ``speedup``."""
    for group, ((reference, _), (variant, _)) in PAIRS.items():
        walls = {r["solver"]: r["wall_s"] for r in rows if r["group"] == group}
        suffix = f", {variant}"
        for r in rows:
            if r["group"] == group and r["solver"].endswith(suffix):
                run = r["solver"].removesuffix(suffix)
                r["speedup"] = walls[f"{run}, {reference}"] / r["wall_s"]


def plan(tiny: bool, fipy: bool) -> list[tuple[Callable, tuple, dict]]:
    """The benchmark rows, in order: (function, args, keywords)."""
    if tiny:
        return [(chute_row, ("chute classes", 3, 40, "direct", 10.0), {}),
                (chute_row, ("chute classes", 6, 40, "direct", 10.0), {}),
                (chute_transient_row, ("chute periodic", 3, "periodic", "numpy"), {}),
                (heap_row, ("heap grid", 3, 20, 6), {"reference": True}),
                (heap_row, ("heap classes", 6, 20, 6, "krylov"), {}),
                (layer_transient_row, ("heap transient", "heap", 3, 20, 6, 5.0), {}),
                *closure_rows((50, 10), (20, 6), 1.0),
                *paired_rows("species cost", (50, 10), (20, 6), 1.0)]
    rows: list[tuple[Callable, tuple, dict]] = []
    for method in ("direct", "krylov"):
        rows += [(chute_row, ("chute classes", n, 200, method), {}) for n in (3, 10, 30, 100)]
        rows += [(chute_row, ("chute cells", 30, c, method), {}) for c in (100, 400, 800)]
    rows += [(chute_row, ("chute target", 50, None, "auto", 200.0),
              {"label": "chute steady, 50 classes", "repeat": 3, "against_fixed_point": True})]
    rows += [(chute_transient_row, ("chute periodic to steady, 10 classes", 10, "periodic",
                                    "numpy"), {}),
             (chute_transient_row, ("chute march to steady, 10 classes", 10, "marching",
                                    "numpy"), {})]
    if fipy:
        rows += [(chute_transient_row, ("chute periodic to steady, 10 classes (fipy)", 10,
                                        "periodic", "fipy"), {})]
    rows += [(heap_row, ("heap grid", 3, nx, nz), {"reference": True})
             for nx, nz in ((100, 20), (200, 40), (400, 80))]
    rows += [(heap_row, ("heap classes", n, 200, 40, "direct"), {}) for n in (10, 20)]
    rows += [(heap_row, ("heap classes", n, 200, 40, "krylov"), {}) for n in (10, 20, 50, 100)]
    rows += [(heap_row, ("heap target", 3, 200, 40), {"label": "heap steady, 3 classes",
                                                      "repeat": 5})]
    rows += [(heap_row, ("heap target", n, 200, 40), {"label": f"heap steady, {n} bins",
                                                      "repeat": 3})
             for n in (50, 100)]
    rows += [(layer_transient_row, (f"{geometry} target", geometry, bins, 200, 40, SWITCH_END),
              {"label": switch_label(geometry, bins), "switch": SWITCH_AT})
             for geometry, bins, _ in SWITCH_TARGETS]
    rows += [(layer_transient_row, ("cone target", "cone", CONE_50[0], 200, 40, CONE_50[1]),
              {"label": CONE_50_LABEL, "against_steady": False})]
    rows += [(layer_transient_row, ("heap transient", "heap", 3, 200, 40, 60.0),
              {"label": "heap transient 60 s, 200x40"}),
             (layer_transient_row, ("cone transient", "cone", 3, 200, 40, 60.0),
              {"label": "cone transient 60 s, 200x40"})]
    rows += [(layer_transient_row, ("step cost classes", "heap", n, 100, 20, 5.0), {})
             for n in (3, 10, 30)]
    rows += [(layer_transient_row, ("step cost cells", "heap", 3, nx, nz, 5.0), {})
             for nx, nz in ((50, 10), (100, 20), (200, 40))]
    rows += closure_rows(*CLOSURE_SIZES)
    rows += paired_rows("species cost", *SPECIES_SIZES)
    if fipy:
        rows += [(layer_transient_row, ("fipy", geometry, 3, 100, 20, 0.5), {"engine": engine})
                 for geometry in ("heap", "cone") for engine in ("fipy", "numpy")]
    return rows


def exponent(xs: Sequence[float], ts: Sequence[float]) -> float:
    """Least-squares slope of log t against log x."""
    return float(np.polyfit(np.log(xs), np.log(ts), 1)[0])


def fitted_exponents(rows: list[dict]) -> dict[str, float]:
    """Exponents of wall time against n and cells (chute, heap), and of time per step
    against n and cells (heap transient)."""
    out = {}

    def fit(name, sel, key, per_step=False):
        if len({r[key] for r in sel}) >= 2:
            t = [r["wall_s"] / (r["steps"] if per_step else 1) for r in sel]
            out[name] = exponent([r[key] for r in sel], t)

    for method in ("direct", "krylov"):
        fit(f"chute steady ({method}) vs n", [r for r in rows if r["group"] == "chute classes"
                                              and method in r["solver"]], "n")
        fit(f"chute steady ({method}) vs cells", [r for r in rows if r["group"] == "chute cells"
                                                  and method in r["solver"]], "cells")
        fit(f"heap steady ({method}) vs n", [r for r in rows if r["group"] == "heap classes"
                                             and method in r["solver"]], "n")
    fit("heap steady vs cells", [r for r in rows if r["group"] == "heap grid"], "cells")
    fit("heap transient per step vs n", [r for r in rows if r["group"] == "step cost classes"],
        "n", per_step=True)
    fit("heap transient per step vs cells", [r for r in rows if r["group"] == "step cost cells"],
        "cells", per_step=True)
    return out


def _fmt(value, spec: str) -> str:
    return "" if value == "" else format(value, spec)


def format_table(rows: list[dict]) -> str:
    header = (f"{'group':18s} {'solver':44s} {'n':>4s} {'cells':>6s} {'setting':>16s} "
              f"{'wall s':>8s} {'steps':>6s} {'iter':>6s} {'error':>9s} {'speedup':>7s}")
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(f"{r['group']:18s} {r['solver']:44s} {r['n']:4d} {r['cells']:6d} "
                     f"{r['setting']:>16s} {r['wall_s']:8.3f} {_fmt(r['steps'], 'd'):>6s} "
                     f"{r['iterations']:6d} {_fmt(r['error'], '.2e'):>9s} "
                     f"{_fmt(r.get('speedup', ''), '.1f'):>7s}")
    return "\n".join(lines)


def check_targets(rows: list[dict]) -> list[str]:
    """One line per target: the bound, what was measured, met or missed."""
    lines = []
    for label, column, sense, bound in TARGETS:
        hit = [r for r in rows if r["solver"] == label]
        if hit:
            value = hit[0][column]
            met = value <= bound if sense == "<=" else value >= bound
            lines.append(f"target {label}: {column} {sense} {bound:g}, measured {value:.3g}: "
                         f"{'met' if met else 'MISSED'}")
    return lines


class UnknownGroup(ValueError):
    """A ``--group`` that the plan does not hold."""


def select(rows: list[tuple[Callable, tuple, dict]], groups: Sequence[str], what: str = ""
           ) -> list[tuple[Callable, tuple, dict]]:
    """The planned ``rows`` of the ``groups`` (all rows for none); an unknown group is an
    error naming the groups there are (of the plan ``what`` names)."""
    known = list(dict.fromkeys(args[0] for _, args, _ in rows))
    unknown = [g for g in groups if g not in known]
    if unknown:
        raise UnknownGroup(f"no benchmark group {', '.join(map(repr, unknown))}: the groups "
                           f"{what}are {', '.join(map(repr, known))}")
    return [row for row in rows if not groups or row[1][0] in groups]


def run(tiny: bool = False, fipy: bool = True, csv_path: str | Path | None = None,
        echo: Callable[[str], None] = print, groups: Sequence[str] = ()) -> list[dict]:
    """Run the benchmark (only the rows of ``groups``, if any given), print the table,
    exponents and targets, write the CSV; return the rows."""
    rows = []
    planned = select(plan(tiny, fipy), groups, "of the --tiny plan " if tiny else "")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PercolationWarning)
        for fn, args, kwargs in planned:
            row = fn(*args, **kwargs)
            rows.append(row)
            echo(format_table([row]).splitlines()[-1])
    compare_pairs(rows)
    echo("")
    echo(format_table(rows))
    for name, value in fitted_exponents(rows).items():
        echo(f"exponent of wall time, {name}: {value:.2f}")
    for line in check_targets(rows):
        echo(line)
    v = versions()
    echo(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
         f"python {v['python']}, numpy {v['numpy']}, scipy {v['scipy']}, fipy {v['fipy']}")
    if csv_path is not None:
        with atomic_path(csv_path) as tmp, open(tmp, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
        echo(f"wrote {csv_path}")
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="fipy-seg bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tiny", action="store_true", help="a few small cases (seconds)")
    p.add_argument("--skip-fipy", action="store_true", help="leave out the FiPy engine's rows")
    p.add_argument("--csv", default=None,
                   help="CSV output (default out/bench.csv, with --group out/bench-groups.csv)")
    p.add_argument("--group", action="append", default=[], metavar="NAME",
                   help="run only this group's rows (repeatable)")
    args = p.parse_args(argv)
    csv_path = args.csv or ("out/bench-groups.csv" if args.group else "out/bench.csv")
    try:
        run(args.tiny, not args.skip_fipy, csv_path, groups=args.group)
    except UnknownGroup as err:             # raised before any row runs
        p.error(str(err))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
