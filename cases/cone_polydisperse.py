"""Conical heap with a continuous size distribution: log-normal by volume, d50 = 2 mm,
sigma = 0.3, truncated to 1-4 mm, 20 bins; the geometry of cone_tridisperse. Writes the
deposit, its d10, d50, d90, d32 and segregation index along r, the fields, the bed and the
3D views. Runtime: a few seconds.   Run: python cases/cone_polydisperse.py
"""

import sys
from pathlib import Path

from fipy_seg.apps.casekit import (
    CONE,
    TRANSIENT,
    cone_case,
    grid_parameters,
    lognormal_mixture,
    lognormal_parameters,
)
from fipy_seg.apps.cases import Parameter as P
from fipy_seg.apps.cases import main

PARAMETERS = dict(
    **lognormal_parameters(20), **CONE, **grid_parameters("nr"), **TRANSIENT,
    segments=P(48, "", "pieces of the revolved 3D views"),
)
QUICK = dict(bins=6, nr=50, nz=10, segments=12)


def run(out: Path, d50_mm, sigma, a_min_mm, a_max_mm, bins, **values) -> dict:
    mixture = lognormal_mixture(d50_mm, sigma, a_min_mm, a_max_mm, bins)
    return cone_case(out, "cone", mixture, **values)


if __name__ == "__main__":
    main(sys.modules[__name__])
