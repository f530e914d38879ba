"""Chute, paper figure 3: truncated log-normal mixture in a periodic chute.

Log-normal by volume (eq. 3.8), sigma = 0.3, truncated to 0.5 <= a/d0 <= 2 (d0 = 2 mm, so
1-4 mm grains), Gamma = 175 (DEM: gammadot = 31 1/s, delta = 6.2 cm, D = 2.2e-5 m^2/s),
linear velocity profile, mass constraint (eq. 3.9) as in the periodic DEM.
Writes top- and bottom-half averages (eq. 3.10) and the mean diameter against depth.
Runtime: about a second.   Run: python cases/chute_fig3.py   (writes out/chute_fig3/)
"""

from pathlib import Path

from fipy_seg import bin_distribution, distribution
from fipy_seg.casekit import main as case_main
from fipy_seg.chute import solve_steady
from fipy_seg.output import save_result, write_chute_csv
from fipy_seg import plots

DEFAULTS = dict(sigma=0.3, a_min=0.5, a_max=2.0, bins=50, Gamma=175.0, cells=None,
                constraint="mass", profile="linear")
QUICK = dict(bins=12, cells=40)


def run(out: Path, sigma, a_min, a_max, bins, Gamma, cells, constraint, profile) -> dict:
    classes = bin_distribution(distribution("lognormal", sigma=sigma), bins, a_min, a_max)
    result = solve_steady(classes, None, Gamma, constraint, cells=cells, profile=profile)
    save_result(result, out / "profile.npz")
    write_chute_csv(result, out / "profile.csv")
    ax = plots.chute_layer_averages(result)
    ax.set_title(f"log-normal sigma = {sigma:g}, Gamma = {Gamma:g}")
    plots.save(ax.figure, out / "fig3.png")
    return {"mean_diameter_base": float(result.mean_diameter[0]),
            "mean_diameter_surface": float(result.mean_diameter[-1]),
            **{k: result.diagnostics[k] for k in ("newton_iterations", "max_sum_error")}}


if __name__ == "__main__":
    case_main(run, DEFAULTS, QUICK, "chute_fig3", __doc__)
