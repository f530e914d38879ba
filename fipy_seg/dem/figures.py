"""The DEM figures: the paper's figure 3 for a DEM run with the calibration, the closures
measured depth by depth with their cross table (:func:`closures_figure`), and a two-species
(size and density) run against the species model (:func:`species_figure`).

One key for the four panels, below them, where it covers no data: colours are the size
classes (and the top and bottom halves of the layer), open markers the DEM, line styles the
models; the labels are math text (:func:`math_label`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from os import PathLike
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.ticker import NullFormatter
from numpy.typing import NDArray

from fipy_seg.dem import compare
from fipy_seg.dem.profiles import Profiles
from fipy_seg.physics.closures import LocalState, TrewhelaPressure
from fipy_seg.physics.sizes import SizeClasses
from fipy_seg.results.figures import save

_STYLES = ("-", "--", ":")
_HALVES = ((r"top half $\langle c_i\rangle_t$", "tab:purple"),
           (r"bottom half $\langle c_i\rangle_b$", "tab:olive"))
"""The half-layer averages' colours: none a class's (C0, C1, ...)."""
_B_LINES = (("B = 0.26 (paper)", dict(ls="-.", lw=1.5, color="0.3")),
            ("fit B = {:.3g}", dict(ls="-", lw=3.0, color="0.6")))
"""The lines of slope B in the calibration panel: grey, apart from the models' black."""

_CROSS_MAX = 1.5
"""Top of the cross table's colour scale (an L1 distance between distributions is at most
2)."""

_MATH = {"gd dbar^2": r"$\dot\gamma\,\bar d^2$", "gammadot dbar^2": r"$\dot\gamma\,\bar d^2$"}
"""Plain-text symbols in the models' names and what the figure writes for them."""


def math_label(label: str) -> str:
    """A model's name with its plain-text symbols written as math text:
    ``D = 0.0396 gd dbar^2`` reads D = 0.0396 (gamma dot)(d bar)^2."""
    for plain, math in _MATH.items():
        label = label.replace(plain, math)
    return label


def _concentrations_panel(p: Profiles, models: Mapping[str, NDArray]):
    """A 2 x 2 figure whose first panel holds each class's concentration against depth,
    the DEM's (circles) and each model's; returns (figure, axes, depth zeta and the DEM's
    concentrations over the layer, the models' line styles)."""
    zeta = p.zeta[p.inside]
    dem = np.nan_to_num(p.c[:, p.inside])
    styles = dict(zip(models, _STYLES))
    fig, axes = plt.subplots(2, 2, figsize=(10.5, 8.4), layout="constrained")
    ax = axes[0, 0]
    for i in range(dem.shape[0]):
        ax.plot(dem[i], zeta, "o", ms=3, color=f"C{i}", mfc="none")
        for name, model in models.items():
            ax.plot(model[i], zeta, styles[name], color=f"C{i}")
    ax.set_xlabel("volume concentration $c_i$")
    ax.set_ylabel(r"$z / \delta$")
    ax.set_ylim(-1, 0)
    return fig, axes, zeta, dem, styles


def compare_panels(p: Profiles, classes: SizeClasses, models: Mapping[str, NDArray],
                   title: str = ""):
    """The figure of :func:`compare_figure`, returned rather than written."""
    a = classes.diameters
    fig, axes, zeta, dem, styles = _concentrations_panel(p, models)
    ax = axes[0, 1]
    top = zeta > -0.5
    for half, (_, colour) in zip((top, ~top), _HALVES):
        ax.plot(a * 1e3, dem[:, half].mean(1), "o", color=colour, mfc="none")
        for name, model in models.items():
            ax.plot(a * 1e3, model[:, half].mean(1), styles[name], color=colour)
    ax.plot(a * 1e3, dem.mean(1), "k^", mfc="none")
    ax.set_xlabel("diameter $a$ [mm]")
    ax.set_ylabel(r"half-layer average $\langle c_i\rangle$")
    ax = axes[1, 0]
    ax.plot(a @ dem * 1e3, zeta, "o", ms=3, color="k", mfc="none")
    for name, model in models.items():
        ax.plot(a @ model * 1e3, zeta, styles[name], color="k")
    ax.set_xlabel(r"mean diameter $\langle a\rangle$ [mm]")
    ax.set_ylabel(r"$z / \delta$")
    ax.set_ylim(-1, 0)
    ax = axes[1, 1]
    core = compare.core(p, a)
    wp = compare.percolation_estimate(p)[:, core]
    c = np.nan_to_num(p.c[:, core])
    x = p.gammadot[core] * (compare._pair_matrix(a) @ c)
    for i in range(classes.n):
        ok = c[i] >= compare.MIN_CONCENTRATION
        ax.plot(x[i, ok] * 1e3, wp[i, ok] * 1e3, "o", ms=3, color=f"C{i}")
    span = np.array([np.nanmin(x), np.nanmax(x)]) * 1e3
    fit = compare._fit_B_once(p, a)
    lines = [(label.format(fit), style, slope)
             for (label, style), slope in zip(_B_LINES, (0.26, fit))]
    for _, style, slope in lines:
        ax.plot(span, slope * span, zorder=1, **style)        # under the DEM points
    ax.set_xlabel(r"$\dot\gamma \sum_j \min(a_i, a_j) \ln(a_i/a_j)\, c_j$ [mm/s]")
    ax.set_ylabel(r"$w_{p,i} = w_i + D\, \partial_z c_i / c_i$ [mm/s]")
    key = [Line2D([], [], color=f"C{i}", lw=2, label=f"{a[i] * 1e3:.3g} mm")
           for i in range(classes.n)]
    key += [Line2D([], [], color=colour, lw=2, label=half) for half, colour in _HALVES]
    key += [Line2D([], [], ls="none", marker="o", mfc="none", color="k", label="DEM"),
            Line2D([], [], ls="none", marker="^", mfc="none", color="k",
                   label="DEM, whole layer")]
    key += [Line2D([], [], ls=styles[name], color="k", label=math_label(name))
            for name in models]
    key += [Line2D([], [], label=label, **style) for label, style, _ in lines]
    fig.legend(handles=key, loc="outside lower center", ncol=3, frameon=False,
               fontsize="small")
    if title:
        fig.suptitle(title, fontsize="medium")
    return fig


def compare_figure(p: Profiles, classes: SizeClasses, models: Mapping[str, NDArray],
                   path: str | PathLike, title: str = "") -> None:
    """Four panels written to ``path``: c_i against depth (DEM points, model lines); top-
    and bottom-half averages against diameter; the mean diameter against depth; the
    percolation velocity estimated from the DEM against gammadot sum_j m_ij c_j (its slope
    is B)."""
    save(compare_panels(p, classes, models, title), path)


def _array(values: Sequence[float | None]) -> NDArray:
    """A record's list (null for NaN) as an array."""
    return np.array([np.nan if v is None else v for v in values], float)


def closures_panels(record: Mapping[str, Any]):
    """The figure of :func:`closures_figure`, returned rather than written."""
    fig, axes = plt.subplots(2, 3, figsize=(15.5, 9.5), layout="constrained")
    runs = record["runs"]
    colour = {name: f"C{k}" for k, name in enumerate(runs)}
    depth = {name: {key: _array(v) for key, v in run["depth_by_depth"].items()}
             for name, run in runs.items()}
    ax = axes[0, 0]
    for name, d in depth.items():
        ax.plot(np.clip(d["B"], -0.1, 0.4), d["zeta"], ".", ms=2, color=colour[name],
                alpha=0.4)
        ax.plot(d["band_B"], d["band_zeta"], "o-", color=colour[name])
    ax.axvline(0.26, ls="-.", color="0.3", lw=1)
    ax.set_xlim(-0.1, 0.4)
    ax.set_xlabel(r"$B$ (dots: slabs; line: bands one $a_{max}$ thick; dash-dot: 0.26)")
    ax.set_ylabel(r"$z / \delta$")
    ax = axes[0, 1]
    for name, d in depth.items():
        ax.semilogx(d["inertial_number"], d["zeta"], "-", color=colour[name])
        ax.semilogx(d["inertial_number_d0"], d["zeta"], "--", color=colour[name])
    ax.set_xlabel(r"$I = \dot\gamma\,\bar d / \sqrt{p/\rho_s}$ (solid: local $\bar d$; "
                  r"dashed: $d_0$)")
    ax.set_ylabel(r"$z / \delta$")
    ax = axes[0, 2]
    for name, d in depth.items():
        ax.plot(d["C"], d["zeta"], "-", color=colour[name])
    ax.axvline(0.042, ls="-.", color="0.3", lw=1)
    ax.set_xlim(0.0, 0.1)
    ax.set_xlabel(r"$C = D / (\dot\gamma\,\bar d^2)$ (dash-dot: 0.042, Fan et al. 2014)")
    ax.set_ylabel(r"$z / \delta$")
    ax = axes[1, 0]
    for name, d in depth.items():
        ax.semilogx(d["band_inertial_number_d0"], d["band_B"], "o", color=colour[name])
    for closure in record["closures"]:
        if "I" in closure:
            ax.semilogx(closure["I"], closure["B"], "--" if closure["fitted_on"] in runs
                        else "-", color=colour.get(closure["fitted_on"], "k"))
    ax.set_ylim(-0.05, 0.4)
    ax.set_xlabel(r"$I$ with $d_0$, band mean")
    ax.set_ylabel(r"$B$ (points: bands; dashed: fitted $B(I)$ tables; black: the study)")
    ax = axes[1, 1]
    pressure = np.geomspace(min(np.nanmin(d["band_pressure_Pa"]) for d in depth.values()),
                            max(np.nanmax(d["band_pressure_Pa"]) for d in depth.values()), 100)
    for name, d in depth.items():
        ax.semilogx(d["band_pressure_Pa"], d["band_B"], "o", color=colour[name])
    for closure in record["closures"]:
        if "C" in closure:
            ax.semilogx(pressure, _log_ratio_equivalent(closure, runs[closure["fitted_on"]],
                                                        pressure),
                        "--", color=colour[closure["fitted_on"]])
    ax.set_ylim(-0.05, 0.4)
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel(r"lithostatic pressure $p$ [Pa], band mean")
    ax.set_ylabel(r"$B$ (points: bands; dashed: Trewhela fits, as eq. 2.3's $B$)")
    _cross_panel(axes[1, 2], list(runs), record["cross_table"])
    key = [Line2D([], [], color=colour[name], lw=2, label=name) for name in runs]
    key.append(Line2D([], [], color="k", lw=2, label="bidisperse study"))
    fig.legend(handles=key, loc="outside lower center", ncol=len(key), frameon=False)
    return fig


def _log_ratio_equivalent(closure: Mapping[str, Any], run: Mapping[str, Any],
                          pressure: NDArray) -> NDArray:
    """The B of eq. 2.3 closest to a fitted pressure law's S at each pressure (least squares
    over the pairs), for the mixture of the run it was fitted on, at its mean diameter."""
    law = TrewhelaPressure(closure["density"], B=closure["B"], C=closure["C"],
                           E=closure["E"])
    state = LocalState(shear_rate=np.ones_like(pressure), pressure=pressure,
                       gravity=run["gravity_normal_m_s2"], density=closure["density"])
    a = np.asarray(run["diameters_m"])
    c = np.broadcast_to(np.asarray(run["fractions"])[:, None], (a.size, pressure.size))
    pair = compare._pair_matrix(a)
    return np.einsum("ijk,ij->k", law.s_matrix(state, a, c, warn=False), pair) / np.sum(
        pair**2)


def _cross_panel(ax, names: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> None:
    """The cross table as a map of l1_max_transient, steady / transient written in each
    cell, framed where the closure was fitted on the run judged."""
    keys = list(dict.fromkeys((r["closure"], r["fitted_on"]) for r in rows))
    values = np.full((len(keys), len(names)), np.nan)
    for r in rows:
        k, j = keys.index((r["closure"], r["fitted_on"])), names.index(r["evaluated_on"])
        values[k, j] = r["l1_max_transient"]
        ax.text(j, k, f"{r['l1_max']:.2f} / {r['l1_max_transient']:.2f}", ha="center",
                va="center", fontsize="small",
                color="w" if r["l1_max_transient"] > 0.7 * _CROSS_MAX else "k",
                bbox=None if r["prediction"] else dict(fc="none", ec="r", lw=1.5))
    image = ax.imshow(values, cmap="viridis_r", aspect="auto", vmin=0.0, vmax=_CROSS_MAX)
    ax.figure.colorbar(image, ax=ax, label=r"$L_1$ max, from well mixed over the window")
    ax.set_xticks(range(len(names)), [_short(n).replace("/", "/\n") for n in names])
    ax.set_yticks(range(len(keys)), [f"{c} [{_short(f.split(' (')[0])}]" for c, f in keys],
                  fontsize="small")
    ax.set_xlabel("run judged (cells: steady / from well mixed; framed: fitted on it)")


def _short(name: str) -> str:
    """A run's folder without its leading ``validation/``."""
    return name.removeprefix("validation/")


def closures_figure(record: Mapping[str, Any], path: str | PathLike) -> None:
    """Six panels of a cross-fit record (:func:`fipy_seg.dem.crossfit.crossfit`) written to
    ``path``: B(z), I(z) and C(z) against depth for each run; B against I with the fitted
    B(I) tables and the study's; B against the pressure with the fitted pressure laws; the
    cross table."""
    save(closures_panels(record), path)


def species_panels(p: Profiles, diameters: NDArray, densities: NDArray,
                   models: Mapping[str, NDArray], large: int,
                   no_segregation: float | None = None, title: str = "",
                   fitted_no_segregation: float | None = None):
    """The figure of :func:`species_figure`, returned rather than written."""
    a, rho = np.asarray(diameters, float), np.asarray(densities, float)
    n = a.size
    names = [f"{a[i] * 1e3:.3g} mm, {rho[i]:g} kg/m$^3$" for i in range(n)]
    fig, axes, zeta, dem, styles = _concentrations_panel(p, models)
    ax = axes[0, 1]
    top = zeta > -0.5
    x = np.arange(n)
    for half, (_, colour) in zip((top, ~top), _HALVES):
        ax.plot(x, dem[:, half].mean(1), "o", color=colour, mfc="none")
        for name, model in models.items():
            ax.plot(x, model[:, half].mean(1), styles[name], color=colour)
    ax.plot(x, dem.mean(1), "k^", mfc="none")
    ax.set_xticks(x, names)
    ax.set_xlim(-0.3, n - 0.7)
    ax.set_xlabel("species")
    ax.set_ylabel(r"half-layer average $\langle c_i\rangle$")
    ax = axes[1, 0]
    for name, model in models.items():
        ax.plot(np.abs(model - dem).sum(axis=0), zeta, styles[name], color="k")
    ax.set_xlabel(r"$L_1$ distance $\sum_i |c_i - c_{i,\mathrm{DEM}}|$")
    ax.set_xlim(0, 2)
    ax.set_ylabel(r"$z / \delta$")
    ax.set_ylim(-1, 0)
    ax = axes[1, 1]
    ax.plot(dem[large], zeta, "o", ms=3, color=f"C{large}", mfc="none")
    for name, model in models.items():
        ax.plot(model[large], zeta, styles[name], color=f"C{large}")
    share = float(dem[large].mean() / dem.sum(axis=0).mean())
    ax.axvline(share, ls="-.", lw=1, color="0.5")
    if no_segregation is not None:
        ax.axvline(no_segregation, ls=(0, (1, 3)), lw=1.5, color="0.2")
    if fitted_no_segregation is not None:
        ax.axvline(fitted_no_segregation, ls=(0, (5, 2, 1, 2)), lw=1.5, color="C3")
    ax.set_xlim(0, 1)
    ax.set_xlabel(f"large species ({names[large]}): $c_l$")
    ax.set_ylabel(r"$z / \delta$")
    ax.set_ylim(-1, 0)
    key = [Line2D([], [], color=f"C{i}", lw=2, label=names[i]) for i in range(n)]
    key += [Line2D([], [], color=colour, lw=2, label=half) for half, colour in _HALVES]
    key += [Line2D([], [], ls="none", marker="o", mfc="none", color="k", label="DEM"),
            Line2D([], [], ls="none", marker="^", mfc="none", color="k",
                   label="DEM, whole layer")]
    key += [Line2D([], [], ls=styles[name], color="k", label=name) for name in models]
    key.append(Line2D([], [], ls="-.", lw=1, color="0.5", label=r"layer's $c_l$"))
    key.append(Line2D([], [], ls=(0, (1, 3)), lw=1.5, color="0.2",
                      label=r"$c_{l,\mathrm{eq}}$ (Duan et al. 2021)"
                      if no_segregation is not None else
                      r"$c_{l,\mathrm{eq}}$: none (large rises at every $c_l$)"))
    if fitted_no_segregation is not None:
        key.append(Line2D([], [], ls=(0, (5, 2, 1, 2)), lw=1.5, color="C3",
                          label=r"$c_{l,\mathrm{eq}}$ of A, B fitted to the DEM"))
    fig.legend(handles=key, loc="outside lower center", ncol=3, frameon=False,
               fontsize="small")
    if title:
        fig.suptitle(title, fontsize="medium")
    return fig


def species_figure(p: Profiles, diameters: NDArray, densities: NDArray,
                   models: Mapping[str, NDArray], large: int, path: str | PathLike,
                   no_segregation: float | None = None, title: str = "",
                   fitted_no_segregation: float | None = None) -> None:
    """Four panels of a two-species (size and density) DEM chute written to ``path``: c_i
    against depth (DEM points, model lines); each species' top- and bottom-half averages;
    the L1 distance between the model's and the DEM's distributions against depth; the
    large species' concentration against depth with the layer's share, Duan et al.'s
    no-segregation concentration c_l,eq and, if given, the c_l,eq = 1 + A/B of the pair
    coefficients fitted to the DEM (:mod:`fipy_seg.dem.species_compare`)."""
    save(species_panels(p, diameters, densities, models, large, no_segregation, title,
                        fitted_no_segregation), path)
