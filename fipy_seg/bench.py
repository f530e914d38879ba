"""Benchmark: wall time, peak memory, iterations and error of the solvers, as a table and CSV.

Run ``python -m fipy_seg.bench`` (or ``fipy-seg bench``); ``--tiny`` runs a few small cases in
seconds (the test suite does), ``--skip-transient`` leaves out the FiPy transients.

Errors are against a converged reference: the same scheme on a grid 8 times finer for the
chute (second order, so the reference error is 1/64 of the error shown), 4 times finer in
both directions for the heap. The metrics are those of the accuracy bars: for the chute the
L1 distance between distributions, max over depth of sum_i |phi_i - phi_ref,i|; for the heap
the largest deposit error of any class at any x/L in [0.02, 0.98].
Peak memory is what tracemalloc sees (numpy arrays and Python objects; not SuperLU's own
work space), in a second run of each case so that the timing is not slowed by it. The fitted exponents are least-squares slopes of log time against log n and
against log cells.
"""

from __future__ import annotations

import argparse
import csv
import platform
import time
import tracemalloc
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from fipy_seg.percolation import PercolationWarning
from fipy_seg.sizes import bin_distribution, distribution

COLUMNS = ("group", "solver", "n", "cells", "Gamma", "constraint", "wall_s", "peak_MiB",
           "iterations", "error_L1")
FIG1 = dict(L=0.467, delta=0.01, q=5.2e-4, D=1.4e-6)


def _classes(n: int):
    return bin_distribution(distribution("lognormal", sigma=0.3), n, 0.5, 2.0)


def _measure(fn: Callable[[], object]) -> tuple[object, float, float]:
    """(result, wall time, peak MiB): timed on its own, then run again under tracemalloc,
    which slows Python-level loops too much to time them with it on."""
    start = time.perf_counter()
    out = fn()
    wall = time.perf_counter() - start
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    return out, wall, peak


def _chute_l1(phi: np.ndarray, ref: np.ndarray) -> float:
    n, cells = phi.shape
    coarse = ref.reshape(n, cells, -1).mean(axis=2)
    return float(np.abs(phi - coarse).sum(axis=0).max())


def chute_row(group: str, n: int, cells: int | None, gamma: float, constraint: str,
              method: str = "auto") -> dict:
    from fipy_seg.chute import solve_steady

    c = _classes(n)
    res, wall, peak = _measure(lambda: solve_steady(c, None, gamma, constraint, cells=cells,
                                                    method=method))
    cells = res.z.size                                     # None: the automatic default
    ref = solve_steady(c, None, gamma, constraint, cells=8 * cells, method=method)
    used = res.parameters["method"].rsplit("-", 1)[-1]
    return dict(group=group, solver=f"chute steady ({used})", n=n, cells=cells, Gamma=gamma,
                constraint=constraint, wall_s=wall, peak_MiB=peak,
                iterations=res.diagnostics["newton_iterations"],
                error_L1=_chute_l1(res.phi, ref.phi))


def chute_transient_row(group: str, n: int, cells: int, gamma: float, kind: str) -> dict:
    from fipy_seg.chute import solve_marching, solve_periodic, solve_steady

    c = _classes(n)
    if kind == "periodic":
        run = lambda: solve_periodic(c, None, gamma, cells=cells, progress=False)  # noqa: E731
        constraint = "mass"
    else:
        run = lambda: solve_marching(c, None, gamma, cells=cells, progress=False)  # noqa: E731
        constraint = "flux"
    res, wall, peak = _measure(run)
    ref = solve_steady(c, None, gamma, constraint, cells=8 * cells)
    return dict(group=group, solver=f"chute {kind} (FiPy)", n=n, cells=cells, Gamma=gamma,
                constraint=constraint, wall_s=wall, peak_MiB=peak,
                iterations=res.diagnostics["sweeps"], error_L1=_chute_l1(res.phi, ref.phi))


def _deposit_on(res, xs):
    return np.array([np.interp(xs, res.x_over_L, d) for d in res.deposit])


def heap_row(group: str, n: int, nx: int, nz: int) -> dict:
    from fipy_seg import heap

    d = np.linspace(1e-3, 3e-3, n)
    f = np.full(n, 1.0 / n)
    res, wall, peak = _measure(lambda: heap.solve_steady(d, f, **FIG1, nx=nx, nz=nz))
    ref = heap.solve_steady(d, f, **FIG1, nx=4 * nx, nz=4 * nz)
    xs = np.linspace(0.02, 0.98, 97)
    err = float(np.abs(_deposit_on(res, xs) - _deposit_on(ref, xs)).max())
    return dict(group=group, solver="heap steady (column Newton)", n=n, cells=nx * nz,
                Gamma="", constraint=f"{nx}x{nz}", wall_s=wall, peak_MiB=peak,
                iterations=res.diagnostics["newton_iterations"], error_L1=err)


def plan(tiny: bool, transient: bool) -> list[tuple[Callable, tuple]]:
    """The benchmark cases, in order."""
    if tiny:
        return [(chute_row, ("classes", 3, 40, 10.0, "mass")),
                (chute_row, ("classes", 6, 40, 10.0, "mass")),
                (chute_row, ("krylov classes", 6, 40, 10.0, "mass", "krylov")),
                (chute_row, ("cells", 3, 80, 10.0, "flux")),
                (heap_row, ("heap grid", 2, 20, 6))]
    rows: list[tuple[Callable, tuple]] = []
    for gamma in (10.0, 175.0):
        for constraint in ("mass", "flux"):
            rows += [(chute_row, ("classes", n, 200, gamma, constraint)) for n in (3, 10, 30, 100)]
            rows += [(chute_row, ("cells", 30, c, gamma, constraint)) for c in (100, 400, 800)]
    rows += [(chute_row, ("target", 50, None, 200.0, "mass"))]
    rows += [(chute_row, ("krylov classes", n, 200, 175.0, "mass", "krylov"))
             for n in (3, 10, 30, 100)]
    rows += [(chute_row, ("krylov cells", 30, c, 175.0, "mass", "krylov")) for c in (100, 400)]
    if transient:
        rows += [(chute_transient_row, ("chute transient", n, 100, 30.0, kind))
                 for n in (10, 30) for kind in ("periodic", "marching")]
    rows += [(heap_row, ("heap grid", 3, nx, nz)) for nx, nz in ((100, 20), (200, 40), (400, 80))]
    rows += [(heap_row, ("heap classes", n, 200, 40)) for n in (10, 30)]
    return rows


def exponent(xs: Sequence[float], ts: Sequence[float]) -> float:
    """Least-squares slope of log t against log x."""
    return float(np.polyfit(np.log(xs), np.log(ts), 1)[0])


def fitted_exponents(rows: list[dict]) -> dict[str, float]:
    """Exponents of time against n (chute, cells 200) and against cells (chute, n 30), per
    Gamma and constraint, and against n for the heap at 200 x 40."""
    out = {}
    for prefix in ("", "krylov "):
        gammas = {r["Gamma"] for r in rows if r["group"] in (prefix + "classes", prefix + "cells")}
        for gamma in sorted(gammas):
            for constraint in ("mass", "flux"):
                for group, key in ((prefix + "classes", "n"), (prefix + "cells", "cells")):
                    sel = [r for r in rows if r["group"] == group and r["Gamma"] == gamma
                           and r["constraint"] == constraint]
                    if key == "cells":
                        sel += [r for r in rows if r["group"] == prefix + "classes"
                                and r["n"] == 30 and r["Gamma"] == gamma
                                and r["constraint"] == constraint]
                    if len({r[key] for r in sel}) >= 2:
                        out[f"chute {prefix}{key}, Gamma {gamma:g}, {constraint}"] = exponent(
                            [r[key] for r in sel], [r["wall_s"] for r in sel])
    heap_n = [r for r in rows if r["group"] in ("heap classes", "heap grid")
              and r["constraint"] == "200x40"]
    if len({r["n"] for r in heap_n}) >= 2:
        out["heap n, 200x40"] = exponent([r["n"] for r in heap_n], [r["wall_s"] for r in heap_n])
    heap_cells = [r for r in rows if r["group"] == "heap grid"]
    if len(heap_cells) >= 2:
        out["heap cells, n 3"] = exponent([r["cells"] for r in heap_cells],
                                          [r["wall_s"] for r in heap_cells])
    return out


def format_table(rows: list[dict]) -> str:
    header = f"{'group':16s} {'solver':28s} {'n':>4s} {'cells':>6s} {'Gamma':>6s} " \
             f"{'constr.':>8s} {'wall s':>8s} {'MiB':>7s} {'iter':>6s} {'L1 error':>9s}"
    lines = [header, "-" * len(header)]
    for r in rows:
        lines.append(f"{r['group']:16s} {r['solver']:28s} {r['n']:4d} {r['cells']:6d} "
                     f"{str(r['Gamma']):>6s} {r['constraint']:>8s} {r['wall_s']:8.3f} "
                     f"{r['peak_MiB']:7.1f} {r['iterations']:6d} {r['error_L1']:9.2e}")
    return "\n".join(lines)


def run(tiny: bool = False, transient: bool = True, csv_path: str | Path | None = None,
        echo: Callable[[str], None] = print) -> list[dict]:
    """Run the benchmark, print the table and exponents, write the CSV; return the rows."""
    from fipy_seg.cli import versions
    from fipy_seg.output import atomic_path

    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PercolationWarning)
        for fn, args in plan(tiny, transient):
            row = fn(*args)
            rows.append(row)
            echo(format_table([row]).splitlines()[-1])
    echo("")
    echo(format_table(rows))
    for name, value in fitted_exponents(rows).items():
        echo(f"exponent of wall time, {name}: {value:.2f}")
    v = versions()
    echo(f"machine: {platform.processor() or platform.machine()}, "
         f"{__import__('os').cpu_count()} cores; python {v['python']}, numpy {v['numpy']}, "
         f"scipy {v['scipy']}, fipy {v['fipy']} ({v['solver_suite']})")
    if csv_path is not None:
        with atomic_path(csv_path) as tmp:
            with open(tmp, "w", newline="") as fh:
                writer = csv.DictWriter(fh, fieldnames=COLUMNS)
                writer.writeheader()
                writer.writerows(rows)
        echo(f"wrote {csv_path}")
    return rows


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="fipy-seg bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tiny", action="store_true", help="a few small cases (seconds)")
    p.add_argument("--skip-transient", action="store_true", help="leave out FiPy transients")
    p.add_argument("--csv", default="out/bench.csv", help="CSV output (default out/bench.csv)")
    args = p.parse_args(argv)
    run(args.tiny, not args.skip_transient, args.csv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
