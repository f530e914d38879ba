"""The figure-1 heap fed with a continuous size distribution: the log-normal of figure 3 in
mm (d50 = d0 = 2 mm, sigma = 0.3, truncated to 1-4 mm, i.e. a/d0 = 0.5-2), 50 bins.

Writes the deposit of every bin (a colour map over size), the deposit's d10, d50, d90,
Sauter d32 and segregation index along the heap (figure, CSV columns, ParaView arrays), the
fields, the bed and the layer. The size ratios span 4, beyond the percolation law's fitted
range of 3: the case says so in a warning. Runtime: about a second (Newton-Krylov columns).
Run: python cases/heap_lognormal.py   (writes out/heap_lognormal/)
"""

import sys
from pathlib import Path

from fipy_seg.apps.casekit import (
    HEAP,
    TRANSIENT,
    grid_parameters,
    heap_case,
    lognormal_mixture,
    lognormal_parameters,
)
from fipy_seg.apps.cases import main
from fipy_seg.base.paper import HEAP_LOGNORMAL

PARAMETERS = dict(**lognormal_parameters(HEAP_LOGNORMAL["bins"]), **HEAP,
                  **grid_parameters("nx"), **TRANSIENT)
QUICK = dict(bins=8, nx=50, nz=10)


def run(out: Path, d50_mm, sigma, a_min_mm, a_max_mm, bins, **values) -> dict:
    mixture = lognormal_mixture(d50_mm, sigma, a_min_mm, a_max_mm, bins)
    return heap_case(out, "heap", mixture, **values)


if __name__ == "__main__":
    main(sys.modules[__name__])
