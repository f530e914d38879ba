"""Chute, paper figure 5: c(z, a) at z = -0.9, -0.5, -0.1 for several log-normal widths sigma.

Gamma = 100, log-normal by volume (eq. 3.8) truncated to exp(-3 sigma) <= a/d0 <= exp(3 sigma),
linear profile, long chute (flux constraint, eq. 3.7). Runtime: a few seconds.
Run: python cases/chute_fig5.py   (writes out/chute_fig5/)
"""

from pathlib import Path

import numpy as np

from fipy_seg import bin_distribution, distribution
from fipy_seg.casekit import chute_panels
from fipy_seg.casekit import main as case_main

DEFAULTS = dict(sigmas=(0.1, 0.2, 0.4, 0.6), Gamma=100.0, bins=50, cells=None,
                constraint="flux")
QUICK = dict(bins=12, cells=40)


def run(out: Path, sigmas, Gamma, bins, cells, constraint) -> dict:
    runs = {f"sigma = {s:g}": (bin_distribution(distribution("lognormal", sigma=s), bins,
                                                np.exp(-3 * s), np.exp(3 * s)), Gamma)
            for s in sigmas}
    return chute_panels(out, runs, constraint, cells, "fig5.png")


if __name__ == "__main__":
    case_main(run, DEFAULTS, QUICK, "chute_fig5", __doc__)
