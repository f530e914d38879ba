"""Conical heap fed with each of the six size distributions of Table 1, in mm, side by side.

Log-normal, normal, uniform, exponential, triangular and gamma with the table's parameters,
truncated to the ranges of fipy_seg.base.paper.TABLE1 and binned; the geometry of
cone_tridisperse. table1_deposit_sizes.png puts the six deposits' diameters side by side;
each distribution's result goes in its own folder (NPZ and deposit CSV: d10/d50/d90/d32,
segregation index), with ``--set figures=True`` its own figures and ``--set paraview=views``
(or ``all``) its ParaView files. Ranges wider than the percolation law's fitted size ratio
of 3 (exponential and gamma span 50-80) are warned about. Runtime: about 10 s.
Run: python cases/cone_table1.py   (writes out/cone_table1/)
"""

import sys
from pathlib import Path

from fipy_seg import bin_distribution, distribution
from fipy_seg.apps.casekit import CONE, TRANSIENT, cone_case, grid_parameters, output_parameters
from fipy_seg.apps.cases import Parameter as P
from fipy_seg.apps.cases import main
from fipy_seg.backends.fipy.parallel import is_root
from fipy_seg.base.paper import TABLE1
from fipy_seg.results import figures as plots
from fipy_seg.results.storage import load_result

PARAMETERS = dict(
    bins=P(30, "", "size classes (bins) per distribution", bounds="[2, 1000]"),
    **CONE, **grid_parameters("nr"), **TRANSIENT,
    **output_parameters("none", segments=True),
    figures=P(False, "", "each distribution's own figures too (deposit, sizes, fields, bed); "
              "the side-by-side figure is always drawn"),
)
QUICK = dict(bins=6, nr=50, nz=10, segments=12)


def run(out: Path, bins, **values) -> dict:
    summary = {}
    for name, (low, high) in TABLE1.items():
        classes = bin_distribution(distribution(name), bins, low, high).scaled(1e-3)
        summary[name] = cone_case(out / name, "cone",
                                  dict(diameters=classes, feed_fractions=None), **values)
    if is_root():
        fig, axes = plots.panels(len(TABLE1), ncols=3, size=(4.2, 3.0),
                                 title="cone_table1: cone fed with the Table 1 "
                                       "distributions [mm]")
        for name, ax in zip(TABLE1, axes):
            plots.deposit_diameters(load_result(out / name / "cone.npz"), ax=ax, title=name)
        plots.save(fig, out / "table1_deposit_sizes.png")
    return summary


if __name__ == "__main__":
    main(sys.modules[__name__])
