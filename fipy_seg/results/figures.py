"""Figures from results (never from live FiPy objects), in the style of the paper's figures.

Every axis is labelled with its symbol and unit; colour scales are fitted to the data, one
scale and one colour bar for the panels of a figure; more than :data:`LEGEND_MAX` classes
are drawn with a colour map over size and a colour bar instead of a legend, and legends sit
outside the axes, where they cover no data. A figure a function makes carries a title
(``title``, by default :func:`case_title`: the geometry and the solve); a panel drawn into
the caller's axes is titled only when asked. A discrete mixture is drawn as discrete (its
size quantiles are class diameters), a bed between its layers' true boundaries.
:func:`overview` picks the figure that suits a result.
"""

from __future__ import annotations

from collections.abc import Sequence
from os import PathLike

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import Normalize
from numpy.typing import NDArray

from fipy_seg.base.atomic import atomic_path
from fipy_seg.results.result import Bed, ChuteResult, LayerResult, Result
from fipy_seg.results.vtu import bed_boundaries, column_corners

DEPTHS = (-0.9, -0.5, -0.1)
"""Depths z/delta of the paper's figures 4-6."""

LEGEND_MAX = 6
"""Most classes drawn with a legend; more get a colour map over size and a colour bar."""

GEOMETRY_NAMES = {"chute": "chute", "heap": "bounded heap", "cone": "conical heap"}
"""How a title names each kind of result."""

_DEPTH_COLOURS = ("tab:blue", "tab:red", "tab:green")
_SIZE_MAP = "viridis"


def _along_label(result: LayerResult) -> str:
    return {"heap": "$x / L$", "cone": "$r / R$"}[result.kind]


def case_title(result: Result, case: str | None = None) -> str:
    """A figure's title: the case's name (if given), the geometry and how it was solved, e.g.
    ``heap_feed_switch: bounded heap, transient to t = 60 s``."""
    words = [GEOMETRY_NAMES[result.kind]]
    solve = str(result.parameters.get("solve", ""))
    time = result.diagnostics.get("time")
    if "transient" not in solve:
        words.append("steady")
    elif result.kind == "chute" or time is None:
        words.append("transient")
    else:
        words.append(f"transient to t = {float(time):.3g} s")
    text = ", ".join(words)
    return f"{case}: {text}" if case else text


def _title(target, result: Result, title: str | None, own: bool) -> None:
    """Title ``target`` (axes, or a figure: its suptitle) with ``title``, or with
    :func:`case_title` when the function made the figure itself (``own``)."""
    text = title if title is not None else (case_title(result) if own else None)
    if not text:
        return
    if isinstance(target, plt.Figure):
        target.suptitle(text, fontsize="medium")
    else:
        target.set_title(text, fontsize="medium")


def legend_outside(ax, **options):
    """The axes' legend to their right, outside the data (constrained layout makes room)."""
    return ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
                     frameon=False, fontsize="small", **options)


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


def _size_key(ax, result: Result, norm: Normalize | None) -> None:
    """A legend for a few classes, a colour bar over diameter for many."""
    if norm is None:
        legend_outside(ax)
        return
    unit = "mm" if result.grid.unit == "m" else "$d_0$"
    bar = ax.figure.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=_SIZE_MAP), ax=ax, pad=0.02)
    bar.set_label(f"diameter $a$ [{unit}]")


def chute_distributions(result: ChuteResult, depths: Sequence[float] = DEPTHS, ax=None,
                        title: str | None = None):
    """c(z, a) against a/d0 at the given depths (solid) with the overall f(a) (dashed):
    the paper's figures 4-6."""
    own = ax is None
    ax = ax or plt.subplots(figsize=(4.5, 3.4), layout="constrained")[1]
    a = result.classes.diameters
    for z, colour in zip(depths, _DEPTH_COLOURS * 3):
        ax.plot(a, result.density_at(z), color=colour, label=rf"$z/\delta$ = {z:g}")
    ax.plot(a, result.classes.density(), "k--", label="$f(a)$")
    ax.set_xlabel("$a / d_0$")
    ax.set_ylabel("$c(z, a)$")
    ax.set_xlim(a[0], a[-1])
    ax.set_ylim(bottom=0)
    _title(ax, result, title, own)
    ax.legend(frameon=False, fontsize="small")
    return ax


def chute_layer_averages(result: ChuteResult, axes=None, title: str | None = None):
    """The paper's figure 3: top- and bottom-half averages (eq. 3.10) with f(a) (left), and
    the mean diameter against depth (right)."""
    own = axes is None
    if own:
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
    _title(ax.figure, result, title, own)
    return axes


def heap_deposit(result: LayerResult, ax=None, reference: dict | None = None,
                 title: str | None = None):
    """Deposit composition c_i(x, z = -delta) against x/L (r/R for a cone), one curve per
    class: the paper's figure 1b. ``reference`` may map a class index to (x/L, c) points to
    overlay (e.g. DEM data)."""
    own = ax is None
    ax = ax or plt.subplots(figsize=(5.8, 3.6), layout="constrained")[1]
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
    _title(ax, result, title, own)
    return ax


_QUANTILES = (("d10", "v", "tab:blue"), ("d50", "o", "k"), ("d90", "^", "tab:red"))
"""How a discrete mixture's d10, d50, d90 are drawn: marker and colour."""

_MARKS = 16
"""Markers along the layer per quantile of a discrete mixture."""


def _levels(x: NDArray, edges: NDArray, values: NDArray, marks: NDArray
            ) -> tuple[NDArray, NDArray, NDArray]:
    """A piecewise-constant profile (``values`` on the columns between ``edges``) as level
    segments through the column centres ``x`` and the marker positions ``marks``: NaN where
    it jumps from one column to the next, so that no riser joins two classes (nothing lies
    between them). Returns the curve's x and y and the indices of its markers."""
    at = np.concatenate([x, marks])
    order = np.argsort(at, kind="stable")
    marked = (order >= x.size)
    at = at[order]
    level = values[np.clip(np.searchsorted(edges, at, side="right") - 1, 0, x.size - 1)]
    jumps = np.flatnonzero(np.diff(level)) + 1
    marked = np.insert(marked, jumps, False)
    return (np.insert(at, jumps, np.nan), np.insert(level, jumps, np.nan),
            np.flatnonzero(marked))


def deposit_diameters(result: LayerResult, ax=None, title: str | None = None):
    """The deposit's d10, d50, d90 and Sauter mean d32 [mm] along the layer.

    A binned distribution's quantiles vary continuously: the d10-d90 band about d50. A
    discrete mixture's are class diameters: each quantile a level at the class it is (the
    classes' diameters are the ticks), with its own marker, and no band, no risers.
    """
    own = ax is None
    ax = ax or plt.subplots(figsize=(6.4, 3.0), layout="constrained")[1]
    st = result.deposit_statistics
    s = result.along_over_length
    if result.classes.edges is None:
        edges = result.grid.edges[0] / result.grid.length
        for k, (name, marker, colour) in enumerate(_QUANTILES):
            values = 1e3 * getattr(st, name)
            # markers staggered between the quantiles: quantiles at one class stay apart
            marks = (np.arange(_MARKS) + (k + 1) / (len(_QUANTILES) + 1)) / _MARKS
            x, y, every = _levels(s, edges, values, marks)
            ax.plot(x, y, marker=marker, markevery=list(every), lw=1.0, ms=5, color=colour,
                    mfc="none", label=f"${name[0]}_{{{name[1:]}}}$")
        diameters = 1e3 * result.classes.diameters
        ax.set_yticks(diameters, [f"{d:.3g}" for d in diameters])
        pad = 0.06 * (diameters[-1] - diameters[0])
        ax.set_ylim(diameters[0] - pad, diameters[-1] + pad)
    else:
        ax.fill_between(s, 1e3 * st.d10, 1e3 * st.d90, color="tab:blue", alpha=0.25,
                        label="$d_{10}$ - $d_{90}$")
        ax.plot(s, 1e3 * st.d50, color="tab:blue", label="$d_{50}$")
    ax.plot(s, 1e3 * st.d32, "--", color="tab:orange", label="Sauter $d_{32}$")
    ax.set_ylabel("deposit diameter [mm]")
    ax.set_xlabel(_along_label(result))
    ax.set_xlim(0, 1)
    legend_outside(ax)
    _title(ax, result, title, own)
    return ax


def deposit_sizes(result: LayerResult, title: str | None = None):
    """What a polydisperse deposit is made of along the layer: :func:`deposit_diameters`
    above, below the segregation index against the feed entering at the result's time
    (:attr:`~fipy_seg.results.result.LayerResult.current_feed`)."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(6.4, 4.8), sharex=True,
                                      height_ratios=(1.6, 1.0), layout="constrained")
    deposit_diameters(result, ax=top)
    top.set_xlabel("")
    index = result.deposit_statistics.segregation_index
    bottom.plot(result.along_over_length, index, color="k")
    bottom.set_ylabel("segregation index\nagainst the feed")
    bottom.set_ylim(0, max(0.05, 1.1 * float(index.max())))
    bottom.set_xlabel(_along_label(result))
    _title(fig, result, title, own=True)
    return fig


def heap_field(result: LayerResult, index: int, ax=None, norm: Normalize | None = None,
               title: str | None = None):
    """The field c_i(x, z) of one class over the flowing layer (z stretched for legibility),
    titled with its class. Its colour scale is ``norm``, shared with other panels (their
    caller draws the one colour bar), or else fitted to the class's range with a colour
    bar of its own."""
    own = ax is None
    ax = ax or plt.subplots(figsize=(6.0, 2.4), layout="constrained")[1]
    values = result.phi[index]
    along, across = result.grid.edges
    mesh = ax.pcolormesh(along / result.grid.length, across * 1e3, values,
                         norm=norm or Normalize(float(values.min()), float(values.max())),
                         cmap="viridis", shading="flat")
    if norm is None:
        ax.figure.colorbar(mesh, ax=ax, label="$c_i$", pad=0.02)
    ax.set_xlabel(_along_label(result))
    ax.set_ylabel("$z$ [mm]")
    ax.set_title(f"class {class_label(result, index)}", fontsize="medium")
    _title(ax.figure, result, title, own)
    return ax


def layer_fields(result: LayerResult, most: int = 3, title: str | None = None):
    """Fields of up to ``most`` classes (smallest, middle, largest) stacked in one figure, on
    one colour scale (the range of the classes shown) with one colour bar."""
    n = result.classes.n
    shown = sorted({0, n // 2, n - 1}) if n > most else list(range(n))
    fig, axes = plt.subplots(len(shown), 1, figsize=(6.5, 0.4 + 1.9 * len(shown)),
                             squeeze=False, sharex=True, layout="constrained")
    values = result.phi[shown]
    norm = Normalize(float(values.min()), float(values.max()))
    for i, ax in zip(shown, axes[:, 0]):
        heap_field(result, i, ax=ax, norm=norm)
        ax.set_xlabel("")
    axes[-1, 0].set_xlabel(_along_label(result))
    fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap="viridis"), ax=axes[:, 0],
                 label="$c_i$", pad=0.02)
    _title(fig, result, title, own=True)
    return fig


def bed_section(result: LayerResult, bed: Bed | None = None, ax=None,
                title: str | None = None):
    """The bed's mean diameter against position and height: the layers a transient run (or
    a steady feed) deposited, each column's layers between their true lower and upper
    surfaces (:func:`~fipy_seg.results.vtu.bed_boundaries`, drawn as thin lines), each at
    the height it was laid down."""
    own = ax is None
    ax = ax or plt.subplots(figsize=(6.5, 3.4), layout="constrained")[1]
    bed = bed if bed is not None else (result.bed or result.steady_bed())
    X, Y = column_corners(result.grid.edges[0] / result.grid.length,
                          1e3 * bed_boundaries(bed))
    # the zero-width gaps between columns (odd cells) are masked
    d_mean = np.ma.masked_array(np.zeros((Y.shape[0] - 1, Y.shape[1] - 1)), mask=True)
    d_mean[:, ::2] = 1e3 * np.tensordot(result.classes.diameters, bed.phi, axes=1)
    mesh = ax.pcolormesh(X, Y, d_mean, cmap="cividis", shading="flat")
    ax.plot(X[0], Y.T, color="w", lw=0.4, alpha=0.6)
    ax.figure.colorbar(mesh, ax=ax, label=r"mean diameter $\langle a\rangle$ [mm]", pad=0.02)
    ax.set_xlabel(_along_label(result))
    ax.set_ylabel("height above the initial surface [mm]")
    ax.set_xlim(X[0, 0], X[0, -1])
    ax.set_ylim(0, float(Y.max()))
    _title(ax, result, title, own)
    return ax


def species_label(result: Result, index: int) -> str:
    """A species of a mixture as a reader reads it: ``1.5 mm, 4000 kg/m$^3$`` (a size class
    of a size-only result: :func:`class_label`)."""
    if result.densities is None:
        return class_label(result, index)
    return f"{class_label(result, index)}, {result.densities[index]:.4g} kg/m$^3$"


def deposit_shares(result: LayerResult, members: Sequence[int], basis: str = "mass"
                   ) -> tuple[NDArray, float]:
    """The share of the species ``members`` (indices) in the deposit along the layer
    (columns,) and in the feed entering at the result's time, by ``basis``: ``"mass"``
    (sum_i in members rho_i c_i / sum_k rho_k c_k; a mixture of species) or ``"volume"``
    (sum_i in members c_i)."""
    if basis not in ("mass", "volume"):
        raise ValueError(f"basis must be 'mass' or 'volume', got {basis!r}")
    deposit, feed = result.deposit, result.current_feed
    if basis == "mass":
        deposit, feed = result.mass_fractions_of(deposit), result.mass_fractions_of(feed)
    members = list(members)
    return deposit[members].sum(axis=0), float(feed[members].sum())


def _share_axes(ax, result: LayerResult, label: str, top: float = 1.0) -> None:
    s = result.along_over_length
    ax.set_xlabel(_along_label(result))
    ax.set_ylabel(label)
    ax.set_xlim(max(0.0, s[0] - 0.5 * (s[1] - s[0])), 1)
    ax.set_ylim(0, min(1.0, 1.1 * top))


def species_deposit(result: LayerResult, groups: dict[str, Sequence[int]] | None = None,
                    basis: str = "mass", ax=None, title: str | None = None):
    """The deposit's composition by mass (``basis="volume"``: by volume) against x/L (r/R
    for a cone) of a mixture of species: one solid curve per group of species (an
    ingredient binned in size: the indices of its species; by default each species on its
    own), and its share of the feed dashed in the same colour (:func:`deposit_shares`). At
    each position the groups' shares sum to 1."""
    own = ax is None
    ax = ax or plt.subplots(figsize=(6.4, 3.6), layout="constrained")[1]
    groups = groups if groups is not None else {
        species_label(result, i): [i] for i in range(result.classes.n)}
    top = 0.0
    for k, (name, members) in enumerate(groups.items()):
        deposit, feed = deposit_shares(result, members, basis)
        colour = f"C{k % 10}"
        ax.plot(result.along_over_length, deposit, color=colour, label=name)
        ax.axhline(feed, color=colour, ls="--", lw=0.9)
        top = max(top, float(deposit.max()), feed)
    ax.plot([], [], "k--", lw=0.9, label="feed")
    _share_axes(ax, result, f"share of the deposit by {basis}", top)
    legend_outside(ax)
    _title(ax, result, title, own)
    return ax


def deposit_share_by_feed(results: dict[str, LayerResult], members: Sequence[int],
                          name: str, title: str | None = None):
    """How the share of the species ``members`` (indices, called ``name``) in the deposit
    varies along the layer for several feeds: by mass (left) and by volume (right), one
    curve per result (the keys label them), each feed's share a dotted line in its colour.
    Returns the figure."""
    fig, axes = plt.subplots(1, 2, figsize=(10.4, 3.6), layout="constrained")
    for ax, basis in zip(axes, ("mass", "volume")):
        for k, (label, result) in enumerate(results.items()):
            deposit, feed = deposit_shares(result, members, basis)
            colour = f"C{k % 10}"
            ax.plot(result.along_over_length, deposit, color=colour, label=label)
            ax.axhline(feed, color=colour, ls=":", lw=1.2)
        _share_axes(ax, result, f"{name} in the deposit, by {basis}")
        ax.set_title(f"by {basis}", fontsize="medium")
    axes[1].plot([], [], "k:", lw=1.2, label="its feed")
    legend_outside(axes[1])
    if title:
        fig.suptitle(title, fontsize="medium")
    return fig


def overview(result: Result, title: str | None = None):
    """The figure that suits a result: the chute's distributions and layer averages, or a
    layer's deposit."""
    if isinstance(result, ChuteResult):
        fig, axes = plt.subplots(1, 3, figsize=(12.0, 3.4), width_ratios=(1.4, 1.4, 0.8),
                                 layout="constrained")
        chute_distributions(result, ax=axes[0])
        chute_layer_averages(result, axes=axes[1:])
        _title(fig, result, title, own=True)
        return fig
    return heap_deposit(result, title=title).figure


def panels(count: int, ncols: int = 2, size: tuple[float, float] = (4.2, 3.3),
           title: str | None = None):
    """A figure with ``count`` panels, titled ``title`` (the panels are the caller's to
    title); returns (figure, flat list of axes)."""
    nrows = int(np.ceil(count / ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(size[0] * ncols, size[1] * nrows),
                             squeeze=False, layout="constrained")
    for ax in axes.ravel()[count:]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title, fontsize="medium")
    return fig, list(axes.ravel()[:count])


def save(fig, path: str | PathLike) -> None:
    """Write a figure atomically (a temporary name, then rename) and close it."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=150, format=str(path).rsplit(".", 1)[-1])
    plt.close(fig)

