"""Chute, paper figure 5: c(z, a) at z = -0.9, -0.5, -0.1 for several log-normal widths sigma.

Gamma = 100, log-normal by volume (eq. 3.8) truncated to exp(-3 sigma) <= a/d0 <= exp(3 sigma),
linear profile, long chute (flux constraint, eq. 3.7). Runtime: a few seconds.
Run: python cases/chute_fig5.py   (writes out/chute_fig5/)
"""

from pathlib import Path

import numpy as np

from fipy_seg import bin_distribution, distribution, plots
from fipy_seg.casekit import main as case_main
from fipy_seg.chute import solve_steady
from fipy_seg.output import write_chute_npz

DEFAULTS = dict(sigmas=(0.1, 0.2, 0.4, 0.6), Gamma=100.0, bins=50, cells=100, constraint="flux")
QUICK = dict(bins=12, cells=40)


def run(out: Path, sigmas, Gamma, bins, cells, constraint) -> dict:
    fig, axes = plots.grid(len(sigmas))
    summary = {}
    for sigma, ax in zip(sigmas, axes):
        classes = bin_distribution(distribution("lognormal", sigma=sigma), bins,
                                   np.exp(-3 * sigma), np.exp(3 * sigma))
        result = solve_steady(classes, None, Gamma, constraint, cells=cells)
        write_chute_npz(result, out / f"sigma_{sigma:g}.npz")
        plots.chute_distributions(result, ax=ax, title=f"sigma = {sigma:g}")
        summary[f"sigma={sigma:g}"] = {"mean_diameter_base": float(result.mean_diameter[0]),
                                       "mean_diameter_surface": float(result.mean_diameter[-1])}
    plots.save(fig, out / "fig5.png")
    return summary


if __name__ == "__main__":
    case_main(run, DEFAULTS, QUICK, "chute_fig5", __doc__)
