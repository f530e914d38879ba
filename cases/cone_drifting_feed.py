"""A cylindrical bin filled by a conical heap whose feed drifts from fine-rich to coarse-rich.

The tridisperse blend goes linearly from 60/30/10 % of 1, 2, 3 mm at t = 0 to 10/30/60 % at
``t_end``; the geometry of cone_tridisperse (R = 0.5 m, bed rising at Q / (pi R^2) =
1.1 mm/s). Writes the bed figure (mean diameter against radius and height), the bed revolved
into the 3D pile (cone_bed3d.vtu: the conical surface at the angle of repose inside the
bin), the deposit, and with ``--set paraview=all`` the time series cone_series.pvd. What a
user discharging the bin meets: fines in a core near the axis at the bottom, coarse grains
at the wall and on top. summary.json measures the segregation of the deposit and of the bed
against the feed each part was laid from (casekit.layer_summary). Runtime: about 30 s.
Run: python cases/cone_drifting_feed.py   (writes out/cone_drifting_feed/)
"""

import sys
from pathlib import Path

import numpy as np

from fipy_seg.apps.casekit import (
    CONE,
    DIAMETERS,
    TIME_SERIES,
    cone_case,
    diameters_m,
    fractions,
    grid_parameters,
    output_parameters,
    transient,
)
from fipy_seg.apps.cases import main

PARAMETERS = dict(
    **DIAMETERS,
    feed_start=fractions((0.6, 0.3, 0.1), "feed volume fractions at t = 0"),
    feed_end=fractions((0.1, 0.3, 0.6), "feed volume fractions at t_end"),
    **TIME_SERIES, **CONE, **grid_parameters("nr"),
    **output_parameters("views", segments=True),
)
QUICK = dict(nr=50, nz=10, t_end=6.0, output_every=1.0, segments=12)


def run(out: Path, diameters_mm, feed_start, feed_end, t_end, output_every, engine,
        **values) -> dict:
    start, end = np.asarray(feed_start, float), np.asarray(feed_end, float)

    def feed(t: float) -> np.ndarray:
        w = min(max(t / t_end, 0.0), 1.0)
        return (1 - w) * start + w * end

    diameters = diameters_m(diameters_mm, feed_start=feed_start, feed_end=feed_end)
    mixture = dict(diameters=diameters, feed_fractions=feed)
    return cone_case(out, "cone", mixture, **transient(t_end, output_every, engine), **values)


if __name__ == "__main__":
    main(sys.modules[__name__])
