"""Figures from results (never from live FiPy objects), in the style of the paper's figures.

Every axis is labelled with its symbol and unit; colour scales are fitted to the data; more
than :data:`LEGEND_MAX` classes are drawn with a colour map over size and a colour bar
instead of a legend. :func:`overview` picks the figure that suits a result.
"""

from __future__ import annotations

from collections.abc import Sequence
from os import PathLike

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import Normalize

from fipy_seg.base.atomic import atomic_path
from fipy_seg.results.result import Bed, ChuteResult, LayerResult, Result

DEPTHS = (-0.9, -0.5, -0.1)
"""Depths z/delta of the paper's figures 4-6."""

LEGEND_MAX = 6
"""Most classes drawn with a legend; more get a colour map over size and a colour bar."""

_DEPTH_COLOURS = ("tab:blue", "tab:red", "tab:green")
_SIZE_MAP = "viridis"


def _along_label(result: LayerResult) -> str:
    return {"heap": "$x / L$", "cone": "$r / R$"}[result.kind]


def class_label(result: Result, index: int) -> str:
    """A class as a reader reads it: ``1 mm`` or ``a/d0 = 0.75``."""
    a = result.classes.diameters[index]
    return f"{a * 1e3:.3g} mm" if result.grid.unit == "m" else f"$a/d_0$ = {a:.3g}"


def size_colours(result: Result) -> tuple[list, Normalize | None]:
    """One colour per class: a categorical cycle for a few classes, else a colour map over
    diameter (with its norm, for a colour bar)."""
    n = result.classes.n
    if n <= LEGEND_MAX:
        return [f"C{i}" for i in range(n)], None
    a = result.classes.diameters * (1e3 if result.grid.unit == "m" else 1.0)
    norm = Normalize(a.min(), a.max())
    cmap = plt.get_cmap(_SIZE_MAP)
    return [cmap(norm(v)) for v in a], norm


def _size_key(ax, result: Result, norm: Normalize | None, **legend) -> None:
    """A legend for a few classes, a colour bar over diameter for many."""
    if norm is None:
        ax.legend(frameon=False, fontsize="small", **legend)
        return
    unit = "mm" if result.grid.unit == "m" else "$d_0$"
    bar = ax.figure.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=_SIZE_MAP), ax=ax, pad=0.02)
    bar.set_label(f"diameter $a$ [{unit}]")


def chute_distributions(result: ChuteResult, depths: Sequence[float] = DEPTHS, ax=None,
                        title: str | None = None):
    """c(z, a) against a/d0 at the given depths (solid) with the overall f(a) (dashed):
    the paper's figures 4-6."""
    ax = ax or plt.subplots(figsize=(4.5, 3.4), layout="constrained")[1]
    a = result.classes.diameters
    for z, colour in zip(depths, _DEPTH_COLOURS * 3):
        ax.plot(a, result.density_at(z), color=colour, label=rf"$z/\delta$ = {z:g}")
    ax.plot(a, result.classes.density(), "k--", label="$f(a)$")
    ax.set_xlabel("$a / d_0$")
    ax.set_ylabel("$c(z, a)$")
    ax.set_xlim(a[0], a[-1])
    ax.set_ylim(bottom=0)
    if title:
        ax.set_title(title, fontsize="medium")
    ax.legend(frameon=False, fontsize="small")
    return ax


def chute_layer_averages(result: ChuteResult, axes=None):
    """The paper's figure 3: top- and bottom-half averages (eq. 3.10) with f(a) (left), and
    the mean diameter against depth (right)."""
    if axes is None:
        fig, axes = plt.subplots(1, 2, figsize=(7.6, 3.4), width_ratios=(2.2, 1),
                                 layout="constrained")
    ax, side = axes
    cl = result.classes
    ax.plot(cl.diameters, cl.density(result.bottom_average), color="tab:blue",
            label=r"$\langle c\rangle_b$, bottom half")
    ax.plot(cl.diameters, cl.density(result.top_average), color="tab:red",
            label=r"$\langle c\rangle_t$, top half")
    ax.plot(cl.diameters, cl.density(), "k--", label="$f(a)$, overall")
    ax.set_xlabel("$a / d_0$")
    ax.set_ylabel("$c(a)$")
    ax.set_ylim(bottom=0)
    ax.legend(frameon=False, fontsize="small", loc="upper right")
    side.plot(result.mean_diameter, result.z, color="tab:orange")
    side.set_xlabel(r"$\langle a\rangle / d_0$")
    side.set_ylabel(r"$z / \delta$")
    side.set_ylim(-1, 0)
    return axes


def heap_deposit(result: LayerResult, ax=None, reference: dict | None = None):
    """Deposit composition c_i(x, z = -delta) against x/L (r/R for a cone), one curve per
    class: the paper's figure 1b. ``reference`` may map a class index to (x/L, c) points to
    overlay (e.g. DEM data)."""
    ax = ax or plt.subplots(figsize=(5.0, 3.6), layout="constrained")[1]
    colours, norm = size_colours(result)
    for i in range(result.classes.n):
        ax.plot(result.along_over_length, result.deposit[i], color=colours[i],
                label=class_label(result, i))
        if reference and i in reference:
            ax.plot(*reference[i], "o", mfc="none", color=colours[i])
    s = result.along_over_length
    ax.set_xlabel(_along_label(result))
    ax.set_ylabel(r"$c_i$ at $z = -\delta$ (deposit)")
    ax.set_xlim(max(0.0, s[0] - 0.5 * (s[1] - s[0])), 1)
    ax.set_ylim(0, min(1.0, 1.1 * float(result.deposit.max())))
    _size_key(ax, result, norm)
    return ax


def deposit_diameters(result: LayerResult, ax=None, title: str | None = None):
    """The deposit's d10-d90 (band), d50 and Sauter mean d32 [mm] along the layer."""
    ax = ax or plt.subplots(figsize=(5.4, 3.0), layout="constrained")[1]
    st = result.deposit_statistics
    s = result.along_over_length
    ax.fill_between(s, 1e3 * st.d10, 1e3 * st.d90, color="tab:blue", alpha=0.25,
                    label="$d_{10}$ - $d_{90}$")
    ax.plot(s, 1e3 * st.d50, color="tab:blue", label="$d_{50}$")
    ax.plot(s, 1e3 * st.d32, "--", color="tab:red", label="Sauter $d_{32}$")
    ax.set_ylabel("deposit diameter [mm]")
    ax.set_xlabel(_along_label(result))
    ax.set_xlim(0, 1)
    ax.legend(frameon=False, fontsize="small")
    if title:
        ax.set_title(title, fontsize="medium")
    return ax


def deposit_sizes(result: LayerResult):
    """What a polydisperse deposit is made of along the layer: :func:`deposit_diameters`
    above, the segregation index against the feed below."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(5.4, 4.6), sharex=True,
                                      height_ratios=(1.6, 1.0), layout="constrained")
    deposit_diameters(result, ax=top)
    top.set_xlabel("")
    index = result.deposit_statistics.segregation_index
    bottom.plot(result.along_over_length, index, color="k")
    bottom.set_ylabel("segregation index")
    bottom.set_ylim(0, max(0.05, 1.1 * float(index.max())))
    bottom.set_xlabel(_along_label(result))
    return fig


def heap_field(result: LayerResult, index: int, ax=None):
    """The field c_i(x, z) of one class over the flowing layer (z stretched for legibility),
    its colour scale fitted to the class's range."""
    ax = ax or plt.subplots(figsize=(6.0, 2.2), layout="constrained")[1]
    values = result.phi[index]
    along, across = result.grid.edges
    mesh = ax.pcolormesh(along / result.grid.length, across * 1e3, values,
                         vmin=float(values.min()), vmax=float(values.max()), cmap="viridis",
                         shading="flat")
    ax.figure.colorbar(mesh, ax=ax, label="$c_i$", pad=0.02)
    ax.set_xlabel(_along_label(result))
    ax.set_ylabel("$z$ [mm]")
    ax.set_title(f"class {class_label(result, index)}", fontsize="medium")
    return ax


def layer_fields(result: LayerResult, most: int = 3):
    """Fields of up to ``most`` classes (smallest, middle, largest) stacked in one figure."""
    n = result.classes.n
    shown = sorted({0, n // 2, n - 1}) if n > most else list(range(n))
    fig, axes = plt.subplots(len(shown), 1, figsize=(6.5, 2.1 * len(shown)), squeeze=False,
                             layout="constrained")
    for i, ax in zip(shown, axes[:, 0]):
        heap_field(result, i, ax=ax)
    return fig


def bed_section(result: LayerResult, bed: Bed | None = None, ax=None):
    """The bed's mean diameter against position and height: the layers a transient run (or
    a steady feed) deposited, each at the height it was laid down."""
    ax = ax or plt.subplots(figsize=(6.5, 3.2), layout="constrained")[1]
    bed = bed if bed is not None else (result.bed or result.steady_bed())
    top = np.concatenate([np.zeros((1, bed.thickness.shape[1])),
                          np.cumsum(bed.thickness, axis=0)]) * 1e3
    X = np.broadcast_to(result.grid.edges[0] / result.grid.length, (top.shape[0],
                                                                   result.grid.edges[0].size))
    Y = np.concatenate([top[:, :1], 0.5 * (top[:, 1:] + top[:, :-1]), top[:, -1:]], axis=1)
    d_mean = 1e3 * np.tensordot(result.classes.diameters, bed.phi, axes=1)
    mesh = ax.pcolormesh(X, Y, d_mean, cmap="cividis", shading="flat")
    ax.figure.colorbar(mesh, ax=ax, label=r"mean diameter $\langle a\rangle$ [mm]", pad=0.02)
    ax.set_xlabel(_along_label(result))
    ax.set_ylabel("height above the initial surface [mm]")
    return ax


def overview(result: Result):
    """The figure that suits a result: the chute's distributions and layer averages, or a
    layer's deposit and fields."""
    if isinstance(result, ChuteResult):
        fig, axes = plt.subplots(1, 3, figsize=(12.0, 3.4), width_ratios=(1.4, 1.4, 0.8),
                                 layout="constrained")
        chute_distributions(result, ax=axes[0])
        chute_layer_averages(result, axes=axes[1:])
        return fig
    fig, ax = plt.subplots(figsize=(5.4, 3.6), layout="constrained")
    heap_deposit(result, ax=ax)
    return fig


def panels(count: int, ncols: int = 2, size: tuple[float, float] = (4.2, 3.3)):
    """A figure with ``count`` panels; returns (figure, flat list of axes)."""
    nrows = int(np.ceil(count / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(size[0] * ncols, size[1] * nrows),
                             squeeze=False, layout="constrained")
    for ax in axes.ravel()[count:]:
        ax.set_visible(False)
    return fig, list(axes.ravel()[:count])


def save(fig, path: str | PathLike) -> None:
    """Write a figure atomically (a temporary name, then rename) and close it."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=150, format=str(path).rsplit(".", 1)[-1])
    plt.close(fig)

