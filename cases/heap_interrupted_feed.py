"""The figure-1 heap with a feed that runs ``on_s`` seconds of every ``period_s``.

The modulated feeds of bounded heaps studied by Xiao et al. 2017: the feed runs at the
figure-1 rate for ``on_s`` seconds of every ``period_s`` and stops in between. While it
stops the flowing layer stands still (its kinematics scale with the feed rate, so nothing
shears and nothing percolates), nothing deposits, and, the model's D being a constant, the
standing layer slowly remixes by diffusion; when the feed resumes the layer segregates
afresh. The bed is stratified: each pulse lays down a layer graded from fine (inlet) to
coarse (end wall). Writes the bed figure, heap_bed.vtu (with ``--set paraview=all`` the time
series heap_series.pvd too), and in summary.json ``bed_segregation_index_mean``, the bed's
segregation index (1/2) sum |c_i - f_i| averaged over its volume, each layer against the
feed it was laid from, to set against a steady feed's deposit (heap_tridisperse's
``deposit_segregation_index_mean``). Runtime: about 30 s.
Run: python cases/heap_interrupted_feed.py   (writes out/heap_interrupted_feed/)
"""

import sys
from pathlib import Path

import numpy as np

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
    **DIAMETERS, feed=fractions((1 / 3, 1 / 3, 1 / 3)),
    period_s=P(20.0, "s", "period of the feed's interruptions", bounds="(0, inf)"),
    on_s=P(10.0, "s", "how long the feed runs in each period", bounds="(0, inf)"),
    **TIME_SERIES, **HEAP, **grid_parameters("nx"), **output_parameters("views"),
)
QUICK = dict(nx=50, nz=10, t_end=8.0, period_s=4.0, on_s=2.0, output_every=1.0)


def run(out: Path, diameters_mm, feed, period_s, on_s, t_end, output_every, engine,
        **values) -> dict:
    if not on_s <= period_s:
        raise ValueError(f"on_s must not exceed period_s = {period_s:g} s, got {on_s:g} s")

    def rate(t: float) -> float:
        # the switches land on step boundaries (breakpoints); a time on a switch belongs to
        # the interval that starts there
        return 1.0 if (t % period_s) < on_s * (1 - 1e-12) else 0.0

    starts = np.arange(0.0, t_end, period_s)
    switches = tuple(sorted({float(t) for t in np.concatenate([starts, starts + on_s])
                             if 0 < t < t_end}))
    mixture = dict(diameters=diameters_m(diameters_mm, feed=feed), feed_fractions=feed,
                   rate=rate, breakpoints=switches)
    summary = heap_case(out, "heap", mixture, **transient(t_end, output_every, engine),
                        **values)
    return {"fed_fraction_of_time": on_s / period_s, **summary}


if __name__ == "__main__":
    main(sys.modules[__name__])
