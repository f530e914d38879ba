"""Chute, paper figure 4: c(z, a) at z = -0.9, -0.5, -0.1 for Gamma = 3, 10, 30, 100.

Log-normal by volume (eq. 3.8), sigma = 0.4, truncated to exp(-3 sigma) <= a/d0 <= exp(3 sigma)
(99.7 % of the mass; the paper does not state its truncation), linear profile, long chute
(flux constraint, eq. 3.7). A sweep of chute_lognormal over Gamma (fipy_seg.sweep): one
folder per Gamma under sweep/, an index.csv, then the panels. Runtime: a few seconds.
Run: python cases/chute_fig4.py   (writes out/chute_fig4/)
"""

from pathlib import Path

from fipy_seg.casekit import lognormal_sweep_figure
from fipy_seg.casekit import main as case_main

DEFAULTS = dict(sigma=0.4, gammas=(3.0, 10.0, 30.0, 100.0), bins=50, cells=None,
                constraint="flux", executor="process", workers=2)
QUICK = dict(bins=12, cells=40)


def run(out: Path, sigma, gammas, bins, cells, constraint, executor, workers) -> dict:
    fixed = dict(sigma=sigma, bins=bins, cells=cells, constraint=constraint)
    return lognormal_sweep_figure(Path(__file__).with_name("chute_lognormal.py"), out, "Gamma",
                                  gammas, fixed, executor, workers, "fig4.png")


if __name__ == "__main__":
    case_main(run, DEFAULTS, QUICK, "chute_fig4", __doc__)
