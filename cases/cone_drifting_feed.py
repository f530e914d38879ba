"""A cylindrical bin filled by a conical heap whose feed drifts: the tridisperse blend goes
linearly from fine-rich (60/30/10 % of 1, 2, 3 mm) at t = 0 to coarse-rich (10/30/60 %) at
``t_end``; the geometry of cone_tridisperse (R = 0.5 m, bed rising at Q / (pi R^2) =
1.1 mm/s).

Writes the bed figure (mean diameter against radius and height), the bed revolved into the
3D pile (cone_bed3d.vtu: the conical surface at the angle of repose inside the bin), the
time series cone_series.pvd and the deposit. What a user discharging the bin meets: fines
in a core near the axis at the bottom, coarse grains at the wall and on top. Runtime: about
30 s.   Run: python cases/cone_drifting_feed.py   (writes out/cone_drifting_feed/)
"""

import sys
from pathlib import Path

import numpy as np

from fipy_seg.apps.casekit import CONE, TIME_SERIES, cone_case, grid_parameters, transient
from fipy_seg.apps.cases import Parameter as P
from fipy_seg.apps.cases import main

PARAMETERS = dict(
    diameters_mm=P((1.0, 2.0, 3.0), "mm", "class diameters"),
    feed_start=P((0.6, 0.3, 0.1), "", "feed volume fractions at t = 0"),
    feed_end=P((0.1, 0.3, 0.6), "", "feed volume fractions at t_end"),
    **TIME_SERIES, **CONE, **grid_parameters("nr"),
    segments=P(48, "", "pieces of the revolved 3D views"),
)
QUICK = dict(nr=50, nz=10, t_end=6.0, output_every=1.0, segments=12)


def run(out: Path, diameters_mm, feed_start, feed_end, t_end, output_every, engine,
        **values) -> dict:
    start, end = np.asarray(feed_start, float), np.asarray(feed_end, float)

    def feed(t: float) -> np.ndarray:
        w = min(max(t / t_end, 0.0), 1.0)
        return (1 - w) * start + w * end

    mixture = dict(diameters=[a * 1e-3 for a in diameters_mm], feed_fractions=feed)
    return cone_case(out, "cone", mixture, **transient(t_end, output_every, engine), **values)


if __name__ == "__main__":
    main(sys.modules[__name__])
