"""The conical heap with the paper's closures and with closures that follow the flow.

The cone counterpart of heap_closures: the README's conical heap (R = 0.5 m, r_feed = 3 cm,
delta = 1 cm, Q = 8.7e-4 m^3/s) fed the tridisperse 1, 2, 3 mm glass, with two closures side
by side: the paper's (eq. 2.3 with B = 0.26 and a constant D = 1.4e-6 m^2/s) and the DEM
loop's best predictor from well mixed, "B(I) of the study"
(:data:`fipy_seg.dem.presets.RECORDED_CLOSURES`: B falling with the inertial number I, and
D = C gammadot dbar^2 with C = 0.039, so D follows the shear). Each is solved (a) steady
and (b) in time with a feed that runs at the cone's rate until ``stop_s`` and stops: with
the constant D the standing layer remixes by diffusion, with the shear-dependent D it
stands still, D vanishing with the shear. Writes steady_closures.png (per closure the
layer's mean diameter against r/R and the deposit along r/R, steady) and
feed_stop_closures.png (per closure the layer at the stop and at ``t_end``), each result's
NPZ, deposit CSV and ParaView views (the bed and layer in lab coordinates, the x10 layer,
the revolved 3D pile), and in summary.json per closure its steady
``deposit_segregation_index_mean`` and ``remix``, the largest change of any class's
concentration in the layer from the stop to ``t_end``.
Runtime: about 15 s (``--quick``: uniform 50 x 10 cells, about 3 s).
Run: python cases/cone_closures.py   (writes out/cone_closures/)
"""

import sys
from pathlib import Path
from typing import Any

from fipy_seg.apps.casekit import (
    CONE,
    DIAMETERS,
    FEED_STOP,
    closure_figure_title,
    cone_geometry,
    diameters_m,
    feed_stop_pair,
    fractions,
    grid_parameters,
    mean_diameter_fields,
    mean_diameter_mm,
    output_parameters,
)
from fipy_seg.apps.cases import main
from fipy_seg.backends.fipy.parallel import is_root
from fipy_seg.geometries import cone
from fipy_seg.results import figures as plots
from fipy_seg.results.result import LayerResult

PARAMETERS = dict(
    **DIAMETERS, feed=fractions((1 / 3, 1 / 3, 1 / 3)),
    **FEED_STOP,
    **CONE, **grid_parameters("nr", cells=100, across=20),
    **output_parameters("views", segments=True),
)
# the graded grid refines the feed zone to the paper closure's 18 um sublayer (47 x 126
# cells at the defaults), which the transient pays for; the smoke run takes equal cells
QUICK = dict(nr=50, nz=10, grading="uniform", stop_s=2.0, t_end=6.0, segments=12)


def steady_figure(steady: dict[str, LayerResult], path: Path) -> None:
    """Per closure (a column): the layer's mean diameter over r/R and z, and below it the
    deposit of each class against r/R with the feed."""
    fig, axes = plots.panels(2 * len(steady), ncols=len(steady), size=(4.6, 2.4),
                             title=closure_figure_title(path, "steady, paper closure and "
                                                        "B(I) of the study"))
    fields, deposits = axes[:len(steady)], axes[len(steady):]
    mean_diameter_fields(fields, {label: (r, mean_diameter_mm(r))
                                  for label, r in steady.items()}, fig)
    top = max(float(r.deposit.max()) for r in steady.values())
    for (label, result), ax in zip(steady.items(), deposits):
        for a, c, f in zip(result.classes.diameters, result.deposit, result.current_feed):
            line, = ax.plot(result.r_over_R, c, label=f"{a * 1e3:g} mm")
            ax.axhline(f, color=line.get_color(), lw=0.8, ls=":")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.05 * top)
        ax.set_xlabel("$r / R$")
        ax.set_ylabel("deposit $c_i$ (dotted: feed)")
        ax.set_title(f"deposit, {label.split(',')[0]}", fontsize="medium")
        ax.legend(fontsize="small", loc="upper left")
    plots.save(fig, path)


def stop_figure(panels: dict[str, tuple[LayerResult, Any]], path: Path) -> None:
    """The layer's mean diameter per closure (a row) at the stop and at the end."""
    fig, axes = plots.panels(len(panels), ncols=2, size=(4.6, 2.2),
                             title=closure_figure_title(path, "the feed stops: constant D "
                                                        "remixes, D(gammadot) stands still"))
    mean_diameter_fields(axes, panels, fig)
    plots.save(fig, path)


def run(out: Path, diameters_mm, feed, stop_s, t_end, output_every, engine, D_m2_s, B,
        paraview, segments, **values) -> dict:
    grid = {key: values.pop(key) for key in ("nr", "nz", "grading")}
    flow = {k: v for k, v in cone_geometry(D_m2_s=D_m2_s, B=B, **values).items()
            if k not in ("D", "B")}
    mixture = dict(diameters=diameters_m(diameters_mm, feed=feed), feed_fractions=feed)
    runs, steady, stop_panels = feed_stop_pair(
        cone, out, {**mixture, **flow, **grid}, D_m2_s, B, stop_s, t_end, output_every,
        engine, dict(paraview=paraview, segments=segments, figures=False))
    if is_root():
        steady_figure(steady, out / "steady_closures.png")
        stop_figure(stop_panels, out / "feed_stop_closures.png")
    return {"Q_m3_s": flow["Q"], **runs}


if __name__ == "__main__":
    main(sys.modules[__name__])
