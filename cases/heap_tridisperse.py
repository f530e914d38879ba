"""Quasi-2D bounded heap, paper figure 1: tridisperse 1, 2, 3 mm glass, equal feed.

Heap width W = 46.7 cm (L = W), gap T = 15 mm, feed 11.7 g/s, bulk density 0.6 x 2500 kg/m^3
(so q = 5.2e-4 m^2/s), flowing layer delta = 1.0 cm, D = 1.4e-6 m^2/s, B = 0.26, k = 2.3.
Writes the deposit profile c_i(x, -delta) against x/L (figure 1b) and the fields c_i(x, z).
Runtime: about a second.   Run: python cases/heap_tridisperse.py   (writes out/heap_tridisperse/)

``--set method=transient`` solves with the FiPy transient instead (to ``t_end`` seconds, or
with ``t_end=None`` until max |dc/dt| < ``steady_tol``); that path runs under MPI, e.g.
``FIPY_SOLVERS=petsc mpirun -np 2 python cases/heap_tridisperse.py --set method=transient``
(docs/parallel.md). Only rank 0 writes files.
"""

from pathlib import Path

from fipy_seg import heap, plots
from fipy_seg.casekit import layer_summary, solve_layer_case
from fipy_seg.casekit import main as case_main
from fipy_seg.kinematics import heap_feed_rate
from fipy_seg.output import save_result, write_heap_csv
from fipy_seg.parallel import is_root

DEFAULTS = dict(diameters_mm=(1.0, 2.0, 3.0), feed=(1 / 3, 1 / 3, 1 / 3), width_m=0.467,
                gap_m=0.015, feed_rate_kg_s=11.7e-3, bulk_density=0.6 * 2500.0,
                delta_m=0.01, D=1.4e-6, B=0.26, k=2.3, nx=200, nz=40, method="steady",
                t_end=None, steady_tol=1e-6)
QUICK = dict(nx=50, nz=10)


def run(out: Path, diameters_mm, feed, width_m, gap_m, feed_rate_kg_s, bulk_density, delta_m,
        D, B, k, nx, nz, method, t_end, steady_tol) -> dict:
    q = heap_feed_rate(feed_rate_kg_s, gap_m, bulk_density)
    args = dict(diameters=[a * 1e-3 for a in diameters_mm], feed_fractions=feed, L=width_m,
                delta=delta_m, q=q, D=D, k=k, B=B, nx=nx, nz=nz)
    result = solve_layer_case(heap, method, t_end, steady_tol, **args)
    if not is_root():
        return {}
    save_result(result, out / "heap.npz")
    write_heap_csv(result, out / "deposit.csv")
    plots.save(plots.heap_deposit(result).figure, out / "fig1b.png")
    fig, axes = plots.grid(result.classes.n, ncols=1, size=(6.0, 2.0))
    for i, ax in enumerate(axes):
        plots.heap_field(result, i, ax=ax)
    plots.save(fig, out / "fields.png")
    return {"q_m2_s": q, "deposit_mean": result.deposit.mean(axis=1).tolist(),
            **layer_summary(result)}


if __name__ == "__main__":
    case_main(run, DEFAULTS, QUICK, "heap_tridisperse", __doc__)
