"""Chute: one steady c(z, a) for a log-normal mixture; the unit of the figure 4 and 5 sweeps.

Log-normal by volume (eq. 3.8) of width sigma, truncated to exp(-3 sigma) <= a/d0 <=
exp(3 sigma) (99.7 % of the mass; the paper does not state its truncation) and binned,
linear profile, long chute (flux constraint, eq. 3.7) unless ``constraint="mass"``.
Writes chute.npz and a c(z, a) panel. Runtime: well under a second.
Run: python cases/chute_lognormal.py --set Gamma=30   (writes out/chute_lognormal/)
Sweep: fipy-seg sweep chute_lognormal --grid Gamma=3,10,30,100 --out out/gamma_sweep
"""

from pathlib import Path

import numpy as np

from fipy_seg import bin_distribution, distribution, plots
from fipy_seg.casekit import main as case_main
from fipy_seg.chute import solve_steady
from fipy_seg.output import save_result

DEFAULTS = dict(sigma=0.4, Gamma=100.0, bins=50, cells=None, constraint="flux")
QUICK = dict(bins=12, cells=40)


def run(out: Path, sigma, Gamma, bins, cells, constraint) -> dict:
    classes = bin_distribution(distribution("lognormal", sigma=sigma), bins,
                               np.exp(-3 * sigma), np.exp(3 * sigma))
    result = solve_steady(classes, None, Gamma, constraint, cells=cells)
    save_result(result, out / "chute.npz")
    plots.save(plots.chute_distributions(result, title=f"sigma = {sigma:g}, Gamma = {Gamma:g}"
                                         ).figure, out / "profile.png")
    return {"mean_diameter_base": float(result.mean_diameter[0]),
            "mean_diameter_surface": float(result.mean_diameter[-1]),
            "max_sum_error": result.diagnostics["max_sum_error"]}


if __name__ == "__main__":
    case_main(run, DEFAULTS, QUICK, "chute_lognormal", __doc__)
