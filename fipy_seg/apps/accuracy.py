"""Accuracy of the default heap and cone grids: deposit errors against 2x and 4x finer cells,
near the feed and away from it, with the observed order.

Run ``python -m fipy_seg.apps.accuracy`` (or ``fipy-seg accuracy``): a table, one row per
case and grid, written also as ``accuracy.csv``. The reference of each case is the same
problem on its own grid with every cell split into 4 x 4 (so a graded default grid is
refined as a whole, its grading included); deposits are compared as averages over the
default grid's columns (weighted by the base area, dx or r dr), which the split grids nest
exactly. The observed order is log2 of the ratio of successive differences,
|d_1 - d_2| / |d_2 - d_4| (each the largest over classes and columns of the region).

Cases (:data:`CASES`): the figure-1 heap with its three classes (``heap-3``) and with 50
log-normal bins (``heap-50``: d50 = 2 mm, sigma = 0.3, 1-4 mm), the README's tridisperse
cone (``cone-3``) and the same cone with 20 bins (``cone-20``).
``--uniform`` adds each case on the uniform grid of the same bulk spacing, to show what the
grading buys.
"""

from __future__ import annotations

import argparse
import csv
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fipy_seg.base.atomic import atomic_path
from fipy_seg.base.paper import CONE, FIGURE1_HEAP, FIGURE1_MIXTURE
from fipy_seg.geometries import cone, heap
from fipy_seg.physics.sizes import bin_distribution, distribution
from fipy_seg.results.result import LayerResult

NEAR_FEED = 0.15
"""The feed region: x/L (or r/R) below this."""

TARGET = 0.01
"""Largest deposit error of the default grid against 4x finer cells (any class, any column)."""


def lognormal_bins(bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Diameters [m] and fractions of the log-normal of figure 3 in mm: d50 = 2 mm,
    sigma = 0.3, truncated to 1-4 mm, ``bins`` equal bins."""
    c = bin_distribution(distribution("lognormal", sigma=0.3, median=2e-3), bins, 1e-3, 4e-3)
    return c.diameters, c.fractions


def _tridisperse() -> tuple[np.ndarray, np.ndarray]:
    return np.array(FIGURE1_MIXTURE["diameters"]), np.array(FIGURE1_MIXTURE["feed_fractions"])


CASES: dict[str, tuple[Callable[..., LayerResult], dict, Callable[[], tuple]]] = {
    "heap-3": (heap.solve_steady, FIGURE1_HEAP, _tridisperse),
    "heap-50": (heap.solve_steady, FIGURE1_HEAP, lambda: lognormal_bins(50)),
    "cone-3": (cone.solve_steady, CONE, _tridisperse),
    "cone-20": (cone.solve_steady, CONE, lambda: lognormal_bins(20)),
}
"""name (geometry-classes) -> (steady solver, geometry, (diameters, fractions))."""


def split_grid(result: LayerResult, m: int) -> dict:
    """``widths`` and ``heights`` [m] of ``result``'s grid with every cell split into m x m."""
    return dict(widths=np.repeat(result.grid.widths(0) / m, m),
                heights=np.repeat(result.grid.widths(1) / m, m))


def restrict(fine: LayerResult, m: int) -> np.ndarray:
    """The deposit (n, columns / m) of ``fine`` averaged over groups of m columns, weighted
    by their base area: the deposit of the coarse grid's columns that it splits."""
    w = fine.base_measure.reshape(-1, m)
    d = fine.deposit.reshape(fine.deposit.shape[0], -1, m)
    return (d * w).sum(axis=2) / w.sum(axis=1)


@dataclass
class Study:
    """One case's deposits on the default grid and on its 2x and 4x splits."""

    case: str
    grading: str
    shape: tuple[int, int]
    error_near: float
    error_away: float
    order_near: float
    order_away: float
    seconds: float

    def row(self) -> dict:
        return dict(case=self.case, grading=self.grading, cells=f"{self.shape[1]}x{self.shape[0]}",
                    error_near=self.error_near, error_away=self.error_away,
                    order_near=self.order_near, order_away=self.order_away,
                    seconds=self.seconds)


def study(case: str, grading: str = "auto") -> Study:
    """Refine one of :data:`CASES` by 2 and 4 and measure the default grid's deposit error."""
    solve, geometry, mixture = CASES[case]
    diameters, fractions = mixture()
    start = time.perf_counter()
    base = solve(diameters, fractions, **geometry, grading=grading)
    seconds = time.perf_counter() - start
    finer = {m: solve(diameters, fractions, **geometry, **split_grid(base, m)) for m in (2, 4)}
    d1, d2, d4 = base.deposit, restrict(finer[2], 2), restrict(finer[4], 4)
    near = base.grid.along / base.grid.length < NEAR_FEED

    def largest(diff: np.ndarray, region: np.ndarray) -> float:
        return float(np.abs(diff[:, region]).max())

    def order(region: np.ndarray) -> float:
        return float(np.log2(largest(d1 - d2, region) / largest(d2 - d4, region)))

    return Study(case, grading, base.grid.shape, largest(d1 - d4, near),
                 largest(d1 - d4, ~near), order(near), order(~near), seconds)


HEADER = (f"{'case':8s} {'grading':8s} {'cells':>9s} {'error near':>11s} {'error away':>11s} "
          f"{'order near':>10s} {'order away':>10s} {'time [s]':>9s}")


def table_row(s: Study) -> str:
    return (f"{s.case:8s} {s.grading:8s} {s.row()['cells']:>9s} {s.error_near:11.2e} "
            f"{s.error_away:11.2e} {s.order_near:10.2f} {s.order_away:10.2f} {s.seconds:9.2f}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fipy-seg accuracy", description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES),
                        metavar="CASE", help=f"cases to run (default all: {', '.join(CASES)})")
    parser.add_argument("--uniform", action="store_true",
                        help="also each case on the uniform grid of the same bulk spacing")
    parser.add_argument("--out", type=Path, default=Path("."), help="folder for accuracy.csv")
    args = parser.parse_args(argv)
    gradings = ("auto", "uniform") if args.uniform else ("auto",)
    studies = []
    print(HEADER, flush=True)
    for case in args.cases:
        for grading in gradings:
            studies.append(study(case, grading))
            print(table_row(studies[-1]), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / "accuracy.csv") as tmp, open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(studies[0].row()))
        writer.writeheader()
        writer.writerows(s.row() for s in studies)
    failed = [s for s in studies if s.grading == "auto"
              and max(s.error_near, s.error_away) > TARGET]
    verdict = "met" if not failed else "MISSED by " + ", ".join(s.case for s in failed)
    print(f"target: deposit error <= {TARGET} against 4x finer cells, feed zone included: "
          f"{verdict}")
    return 0 if not failed else 1


if __name__ == "__main__":
    raise SystemExit(main())
