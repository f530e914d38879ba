"""Conical heap with a continuous size distribution: log-normal by volume, d50 = 2 mm,
sigma = 0.3, truncated to 1-4 mm, 20 bins; the geometry of cone_tridisperse.
Runtime: a few seconds.   Run: python cases/cone_polydisperse.py
"""

from pathlib import Path

from fipy_seg import bin_distribution, cone, distribution
from fipy_seg.casekit import main as case_main
from fipy_seg.casekit import write_cone_outputs

DEFAULTS = dict(d50_mm=2.0, sigma=0.3, a_min_mm=1.0, a_max_mm=4.0, bins=20, R=0.5,
                r_feed=0.03, delta=0.01, Q=8.7e-4, D=1.4e-6, B=0.26, k=2.3, nr=200, nz=40,
                segments=48)
QUICK = dict(bins=6, nr=50, nz=10, segments=12)


def run(out: Path, d50_mm, sigma, a_min_mm, a_max_mm, bins, R, r_feed, delta, Q, D, B, k, nr,
        nz, segments) -> dict:
    classes = bin_distribution(distribution("lognormal", sigma=sigma, median=d50_mm * 1e-3),
                               bins, a_min_mm * 1e-3, a_max_mm * 1e-3)
    result = cone.solve_steady(classes.diameters, classes.fractions, R=R, r_feed=r_feed,
                               delta=delta, Q=Q, D=D, k=k, B=B, nr=nr, nz=nz)
    return write_cone_outputs(result, out, segments)


if __name__ == "__main__":
    case_main(run, DEFAULTS, QUICK, "cone_polydisperse", __doc__)
