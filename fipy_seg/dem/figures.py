"""The DEM comparison figure: the paper's figure 3 for a DEM run, and the calibration."""

from __future__ import annotations

from collections.abc import Mapping
from os import PathLike

import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from fipy_seg.dem import compare
from fipy_seg.dem.profiles import Profiles
from fipy_seg.physics.sizes import SizeClasses
from fipy_seg.results.figures import save

_STYLES = ("-", "--", ":")


def compare_figure(p: Profiles, classes: SizeClasses, models: Mapping[str, NDArray],
                   path: str | PathLike, title: str = "") -> None:
    """Four panels: c_i against depth (DEM points, model lines); top- and bottom-half
    averages against diameter; the mean diameter against depth; the percolation velocity
    estimated from the DEM against gammadot sum_j m_ij c_j (its slope is B)."""
    a = classes.diameters
    sel = p.inside
    zeta = p.zeta[sel]
    dem = np.nan_to_num(p.c[:, sel])
    fig, axes = plt.subplots(2, 2, figsize=(10.5, 7.6), layout="constrained")
    ax = axes[0, 0]
    few = classes.n <= 4          # more classes: their colours are keyed in the last panel
    for i in range(classes.n):
        colour = f"C{i}"
        ax.plot(dem[i], zeta, "o", ms=3, color=colour, mfc="none",
                label=f"DEM {a[i] * 1e3:.3g} mm" if few else
                ("DEM (colours as lower right)" if i == 0 else None))
        for (label, model), style in zip(models.items(), _STYLES):
            ax.plot(model[i], zeta, style, color=colour,
                    label=label.split(" (")[0] if i == 0 else None)
    ax.set_xlabel("volume concentration $c_i$")
    ax.set_ylabel(r"$z / \delta$")
    ax.set_ylim(-1, 0)
    ax.legend(frameon=True, framealpha=0.8, fontsize="x-small", ncol=2 if few else 1,
              loc="lower right")
    ax = axes[0, 1]
    top, bottom = zeta > -0.5, zeta <= -0.5
    ax.plot(a * 1e3, dem[:, top].mean(1), "s", color="tab:red", mfc="none",
            label=r"DEM $\langle c\rangle_t$")
    ax.plot(a * 1e3, dem[:, bottom].mean(1), "o", color="tab:blue", mfc="none",
            label=r"DEM $\langle c\rangle_b$")
    for (label, model), style in zip(models.items(), _STYLES):
        ax.plot(a * 1e3, model[:, top].mean(1), style, color="tab:red")
        ax.plot(a * 1e3, model[:, bottom].mean(1), style, color="tab:blue",
                label=label)
    ax.plot(a * 1e3, dem.mean(1), "k^", mfc="none", label="overall")
    ax.set_xlabel("diameter $a$ [mm]")
    ax.set_ylabel("half-layer average")
    ax.legend(frameon=False, fontsize="x-small")
    ax = axes[1, 0]
    ax.plot(a @ dem * 1e3, zeta, "o", ms=3, color="tab:orange", mfc="none", label="DEM")
    for (label, model), style in zip(models.items(), _STYLES):
        ax.plot(a @ model * 1e3, zeta, style, color="k", label=label)
    ax.set_xlabel(r"mean diameter $\langle a\rangle$ [mm]")
    ax.set_ylabel(r"$z / \delta$")
    ax.set_ylim(-1, 0)
    ax.legend(frameon=False, fontsize="x-small")
    ax = axes[1, 1]
    core = compare.core(p, a)
    wp = compare.percolation_estimate(p)[:, core]
    c = np.nan_to_num(p.c[:, core])
    x = p.gammadot[core] * (compare._pair_matrix(a) @ c)
    for i in range(classes.n):
        ok = c[i] >= compare.MIN_CONCENTRATION
        ax.plot(x[i, ok] * 1e3, wp[i, ok] * 1e3, "o", ms=3, color=f"C{i}",
                label=f"{a[i] * 1e3:.3g} mm")
    span = np.array([np.nanmin(x), np.nanmax(x)]) * 1e3
    ax.plot(span, 0.26 * span, "k--", label="B = 0.26 (paper)")
    fit = compare._fit_B_once(p, a)
    ax.plot(span, fit * span, "k-", label=f"fit B = {fit:.3g}")
    ax.set_xlabel(r"$\dot\gamma \sum_j \min(a_i, a_j) \ln(a_i/a_j)\, c_j$ [mm/s]")
    ax.set_ylabel(r"$w_{p,i} = w_i + D\, \partial_z c_i / c_i$ [mm/s]")
    ax.legend(frameon=False, fontsize="x-small")
    if title:
        fig.suptitle(title, fontsize="medium")
    save(fig, path)
