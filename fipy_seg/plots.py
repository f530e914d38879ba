"""Figures from results (never from live FiPy objects), in the style of the paper's figures."""

from __future__ import annotations

from collections.abc import Sequence
from os import PathLike

import matplotlib.pyplot as plt
import numpy as np

from fipy_seg.output import atomic_path
from fipy_seg.results import ChuteResult, ConeResult, HeapResult

DEPTHS = (-0.9, -0.5, -0.1)
"""Depths z/delta of the paper's figures 4-6."""

_DEPTH_COLOURS = ("tab:blue", "tab:red", "tab:green")


def chute_distributions(result: ChuteResult, depths: Sequence[float] = DEPTHS, ax=None,
                        title: str | None = None):
    """c(z, a) against a at the given depths (solid) with the overall f(a) (dashed): figs. 4-6."""
    ax = ax or plt.subplots(figsize=(4.5, 3.4))[1]
    a = result.classes.diameters
    for z, colour in zip(depths, _DEPTH_COLOURS * 3):
        ax.plot(a, result.density_at(z), color=colour, label=f"z = {z:g}")
    ax.plot(a, result.classes.density(), "k--", label="f(a)")
    ax.set_xlabel("a / d0")
    ax.set_ylabel("c(z, a)")
    ax.set_xlim(a[0], a[-1])
    ax.set_ylim(bottom=0)
    if title:
        ax.set_title(title)
    ax.legend(frameon=False, fontsize="small")
    return ax


def chute_layer_averages(result: ChuteResult, ax=None):
    """Top- and bottom-half averages (eq. 3.10) with f(a), and the mean diameter against depth
    in an inset: the paper's figure 3."""
    ax = ax or plt.subplots(figsize=(5.0, 3.8))[1]
    cl = result.classes
    ax.plot(cl.diameters, cl.density(result.bottom_average), color="tab:blue",
            label=r"$\langle c\rangle_b$ bottom half")
    ax.plot(cl.diameters, cl.density(result.top_average), color="tab:red",
            label=r"$\langle c\rangle_t$ top half")
    ax.plot(cl.diameters, cl.density(), "k--", label="f(a)")
    ax.set_xlabel("a / d0")
    ax.set_ylabel("c(a)")
    ax.set_ylim(bottom=0)
    ax.legend(frameon=False, fontsize="small", loc="upper left")
    inset = ax.inset_axes([0.64, 0.52, 0.33, 0.43])
    inset.plot(result.mean_diameter, result.z, "k--")
    inset.set_xlabel(r"$\langle a\rangle$", fontsize="small")
    inset.set_ylabel("z", fontsize="small")
    inset.tick_params(labelsize="x-small")
    return ax


def _axis_label(result: HeapResult) -> str:
    return "r / R" if isinstance(result, ConeResult) else "x / L"


def _class_label(a: float) -> str:
    return f"{a * 1e3:.3g} mm" if a < 0.1 else f"a = {a:.3g}"


def heap_deposit(result: HeapResult, ax=None, reference: dict | None = None):
    """Deposit composition c_i(x, -delta) against x/L (r/R for a cone), one curve per class:
    the paper's figure 1b.

    ``reference`` may map a class index to (x/L, c) points to overlay (e.g. DEM data).
    """
    ax = ax or plt.subplots(figsize=(5.0, 3.6))[1]
    for i, a in enumerate(result.classes.diameters):
        line, = ax.plot(result.x_over_L, result.deposit[i], label=_class_label(a))
        if reference and i in reference:
            ax.plot(*reference[i], "o", mfc="none", color=line.get_color())
    ax.set_xlabel(_axis_label(result))
    ax.set_ylabel("c at z = -delta")
    ax.set_xlim(result.x_over_L[0] - 0.5 * (result.x_over_L[1] - result.x_over_L[0]), 1)
    ax.set_ylim(0, 1)
    ax.legend(frameon=False, fontsize="small")
    return ax


def heap_field(result: HeapResult, index: int, ax=None):
    """The field c_i(x, z) of one class over the flowing layer (z stretched for legibility)."""
    ax = ax or plt.subplots(figsize=(6.0, 2.2))[1]
    mesh = ax.pcolormesh(result.x_over_L, result.z * 1e3, result.phi[index], vmin=0, vmax=1,
                         cmap="viridis", shading="nearest")
    ax.figure.colorbar(mesh, ax=ax, label="c")
    ax.set_xlabel(_axis_label(result))
    ax.set_ylabel("z [mm]")
    ax.set_title(f"class {_class_label(result.classes.diameters[index])}")
    return ax


def save(fig, path: str | PathLike) -> None:
    """Write a figure atomically (a temporary name, then rename) and close it."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=150, bbox_inches="tight", format=str(path).rsplit(".", 1)[-1])
    plt.close(fig)


def grid(count: int, ncols: int = 2, size: tuple[float, float] = (4.2, 3.2)):
    """A figure with ``count`` panels; returns (figure, flat list of axes)."""
    nrows = int(np.ceil(count / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(size[0] * ncols, size[1] * nrows),
                             squeeze=False, layout="constrained")
    for ax in axes.ravel()[count:]:
        ax.set_visible(False)
    return fig, list(axes.ravel()[:count])
