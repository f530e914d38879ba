"""The figure-1 heap fed a blend that switches: fine-rich (60/30/10 % of 1, 2, 3 mm) for the
first ``switch_s`` seconds, then coarse-rich (10/30/60 %).

A transient from the first blend everywhere; every ``output_every`` seconds a frame of the
layer (the ParaView time series heap_series.pvd, written while the run goes) and a layer of
the bed. The bed figure (mean diameter against position and height) and heap_bed.vtu (the
bed in lab coordinates on a surface at the angle of repose) show where the new blend goes:
its coarse grains run to the end wall, and the fines laid down before stay near the inlet
under it. Runtime: about 30 s at the default grid.
Run: python cases/heap_feed_switch.py   (writes out/heap_feed_switch/)
"""

import sys
from pathlib import Path

from fipy_seg.apps.casekit import HEAP, TIME_SERIES, grid_parameters, heap_case, transient
from fipy_seg.apps.cases import Parameter as P
from fipy_seg.apps.cases import main

PARAMETERS = dict(
    diameters_mm=P((1.0, 2.0, 3.0), "mm", "class diameters"),
    feed_before=P((0.6, 0.3, 0.1), "", "feed volume fractions before the switch"),
    feed_after=P((0.1, 0.3, 0.6), "", "feed volume fractions after the switch"),
    switch_s=P(30.0, "s", "time of the switch"),
    **TIME_SERIES, **HEAP, **grid_parameters("nx"),
)
QUICK = dict(nx=50, nz=10, t_end=6.0, switch_s=3.0, output_every=1.0)


def run(out: Path, diameters_mm, feed_before, feed_after, switch_s, t_end, output_every,
        engine, **values) -> dict:
    def feed(t: float):
        return feed_before if t < switch_s else feed_after

    mixture = dict(diameters=[a * 1e-3 for a in diameters_mm], feed_fractions=feed,
                   breakpoints=(switch_s,))
    return heap_case(out, "heap", mixture, **transient(t_end, output_every, engine), **values)


if __name__ == "__main__":
    main(sys.modules[__name__])
