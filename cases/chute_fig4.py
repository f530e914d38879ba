"""Chute, paper figure 4: c(z, a) at z = -0.9, -0.5, -0.1 for Gamma = 3, 10, 30, 100.

Log-normal by volume (eq. 3.8), sigma = 0.4, truncated to exp(-3 sigma) <= a/d0 <= exp(3 sigma)
(99.7 % of the mass; the paper does not state its truncation), linear profile, long chute
(flux constraint, eq. 3.7). Runtime: a few seconds.
Run: python cases/chute_fig4.py   (writes out/chute_fig4/)
"""

from pathlib import Path

import numpy as np

from fipy_seg import bin_distribution, distribution
from fipy_seg.casekit import chute_panels
from fipy_seg.casekit import main as case_main

DEFAULTS = dict(sigma=0.4, gammas=(3.0, 10.0, 30.0, 100.0), bins=50, cells=None,
                constraint="flux")
QUICK = dict(bins=12, cells=40)


def run(out: Path, sigma, gammas, bins, cells, constraint) -> dict:
    classes = bin_distribution(distribution("lognormal", sigma=sigma), bins,
                               np.exp(-3 * sigma), np.exp(3 * sigma))
    runs = {f"Gamma = {g:g}": (classes, g) for g in gammas}
    return chute_panels(out, runs, constraint, cells, "fig4.png")


if __name__ == "__main__":
    case_main(run, DEFAULTS, QUICK, "chute_fig4", __doc__)
