"""Bounded heap, bidisperse cases of Fan et al. (2014, JFM 741) with S given directly.

1 and 2 mm grains, 50:50 feed, S = 0.19 mm (case 1: q = 360 mm^2/s, L = 490 mm, delta = 11 mm,
D = 0.8 mm^2/s) and S = 0.18 mm (case 2: q = 1200 mm^2/s, L = 430 mm, delta = 14 mm,
D = 2.83 mm^2/s); k = 2.3. The percolation law is the measured table S_12 = -S, S_21 = S.
Runtime: about a second.   Run: python cases/heap_bidisperse_fan2014.py
"""

from pathlib import Path

import numpy as np

from fipy_seg import TabulatedLaw, heap, plots
from fipy_seg.casekit import main as case_main
from fipy_seg.output import save_result, write_heap_csv

MM = 1e-3
CASES = {
    "case1": dict(S=0.19 * MM, q=360 * MM**2, L=490 * MM, delta=11 * MM, D=0.8 * MM**2),
    "case2": dict(S=0.18 * MM, q=1200 * MM**2, L=430 * MM, delta=14 * MM, D=2.83 * MM**2),
}
DEFAULTS = dict(cases=("case1", "case2"), k=2.3, nx=200, nz=40)
QUICK = dict(nx=50, nz=10)


def run(out: Path, cases, k, nx, nz) -> dict:
    diameters = np.array([1.0, 2.0]) * MM
    fig, axes = plots.grid(len(cases))
    summary = {}
    for name, ax in zip(cases, axes):
        p = CASES[name]
        law = TabulatedLaw(diameters, [[0.0, -p["S"]], [p["S"], 0.0]])
        result = heap.solve_steady(diameters, [0.5, 0.5], L=p["L"], delta=p["delta"], q=p["q"],
                                   D=p["D"], k=k, law=law, nx=nx, nz=nz)
        save_result(result, out / f"{name}.npz")
        write_heap_csv(result, out / f"{name}_deposit.csv")
        plots.heap_deposit(result, ax=ax).set_title(name)
        pe = 2 * p["q"] * p["delta"] / (p["D"] * p["L"])
        summary[name] = {"Pe": pe, "Lambda": p["S"] * p["L"] / p["delta"] ** 2,
                         "deposit_mean": result.deposit.mean(axis=1).tolist()}
    plots.save(fig, out / "deposit.png")
    return summary


if __name__ == "__main__":
    case_main(run, DEFAULTS, QUICK, "heap_bidisperse_fan2014", __doc__)
