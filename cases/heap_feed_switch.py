"""The figure-1 heap fed a blend that switches from fine-rich to coarse-rich.

The feed is 60/30/10 % of 1, 2, 3 mm for the first ``switch_s`` seconds, then 10/30/60 %. A
transient from the first blend everywhere; every ``output_every`` seconds a layer of the bed
(and with ``--set paraview=all`` a frame of the layer, the ParaView time series
heap_series.pvd, written while the run goes). The bed figure (mean diameter against position
and height) and heap_bed.vtu (the bed in lab coordinates on a surface at the angle of
repose) show where the new blend goes: its coarse grains run to the end wall, and the fines
laid down before stay near the inlet under it. summary.json measures the segregation of the
deposit and of the bed against the feed each part was laid from (casekit.layer_summary).
The grid is half the heaps' default in each direction (100 x 20 bulk cells): the bed lies
within 0.021 of the bed on 200 x 40 cells (``--set nx=200 --set nz=40``), at a third of the
cost. Runtime: about 15 s.
Run: python cases/heap_feed_switch.py   (writes out/heap_feed_switch/)
"""

import sys
from pathlib import Path

from fipy_seg.apps.casekit import (
    DIAMETERS,
    HEAP,
    TIME_SERIES,
    diameters_m,
    fractions,
    grid_parameters,
    heap_case,
    output_parameters,
    transient,
)
from fipy_seg.apps.cases import Parameter as P
from fipy_seg.apps.cases import main

PARAMETERS = dict(
    **DIAMETERS,
    feed_before=fractions((0.6, 0.3, 0.1), "feed volume fractions before the switch"),
    feed_after=fractions((0.1, 0.3, 0.6), "feed volume fractions after the switch"),
    switch_s=P(30.0, "s", "time of the switch", bounds="[0, inf)"),
    **TIME_SERIES, **HEAP, **grid_parameters("nx", 100, 20), **output_parameters("views"),
)
QUICK = dict(nx=50, nz=10, t_end=6.0, switch_s=3.0, output_every=1.0)


def run(out: Path, diameters_mm, feed_before, feed_after, switch_s, t_end, output_every,
        engine, **values) -> dict:
    def feed(t: float):
        return feed_before if t < switch_s else feed_after

    diameters = diameters_m(diameters_mm, feed_before=feed_before, feed_after=feed_after)
    mixture = dict(diameters=diameters, feed_fractions=feed, breakpoints=(switch_s,))
    return heap_case(out, "heap", mixture, **transient(t_end, output_every, engine), **values)


if __name__ == "__main__":
    main(sys.modules[__name__])
