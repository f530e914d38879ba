"""Conical heap: tridisperse 1, 2, 3 mm glass from a central feed into a cylindrical bin.

R = 0.5 m, feed-zone radius 3 cm, delta = 1 cm, D = 1.4e-6 m^2/s, B = 0.26, k = 2.3, and
Q = 8.7e-4 m^3/s, chosen so that near the wall the layer sees the figure 1 heap's numbers:
the equivalent planar feed Q (R - r_feed) / (pi R^2) is 5.2e-4 m^2/s over the same length, so
Pe = 2 q delta / (D L) ~ 16 and Lambda_ij = S_ij L / delta^2 = 0.84-1.33 as in figure 1.
Writes the deposit against r/R, the r-z fields, and revolved 3D VTUs of the flowing layer
and of the bed (three quarters of a turn). Runtime: about a second.
Run: python cases/cone_tridisperse.py   (writes out/cone_tridisperse/)
"""

from pathlib import Path

import numpy as np

from fipy_seg import cone, plots
from fipy_seg.casekit import main as case_main
from fipy_seg.export import export_cone_3d, export_result
from fipy_seg.output import save_result, write_heap_csv

DEFAULTS = dict(diameters_mm=(1.0, 2.0, 3.0), feed=(1 / 3, 1 / 3, 1 / 3), R=0.5, r_feed=0.03,
                delta=0.01, Q=8.7e-4, D=1.4e-6, B=0.26, k=2.3, nr=200, nz=40, segments=48)
QUICK = dict(nr=50, nz=10, segments=12)


def run(out: Path, diameters_mm, feed, R, r_feed, delta, Q, D, B, k, nr, nz, segments) -> dict:
    result = cone.solve_steady([a * 1e-3 for a in diameters_mm], feed, R=R, r_feed=r_feed,
                               delta=delta, Q=Q, D=D, k=k, B=B, nr=nr, nz=nz)
    return write_cone_outputs(result, out, segments)


def write_cone_outputs(result, out: Path, segments: int) -> dict:
    """Saved result, deposit CSV, VTU (r-z) and revolved 3D VTUs, and the two figures."""
    save_result(result, out / "cone.npz")
    write_heap_csv(result, out / "deposit.csv")
    export_result(result, out / "cone")
    export_cone_3d(result, out / "cone", segments=segments, angle=1.5 * np.pi)
    plots.save(plots.heap_deposit(result).figure, out / "deposit.png")
    shown = list(range(result.classes.n))[:: max(1, result.classes.n // 3)]
    fig, axes = plots.grid(len(shown), ncols=1, size=(6.0, 2.0))
    for i, ax in zip(shown, axes):
        plots.heap_field(result, i, ax=ax)
    plots.save(fig, out / "fields.png")
    return {"deposit_area_average": result.deposit_average().tolist(),
            **{key: result.diagnostics[key] for key in ("max_sum_error", "mass_balance",
                                                         "newton_iterations")}}


if __name__ == "__main__":
    case_main(run, DEFAULTS, QUICK, "cone_tridisperse", __doc__)
