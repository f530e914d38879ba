"""The figure-1 heap with the paper's closures and with closures that follow the flow.

Two closures side by side on the tridisperse heap of figure 1: the paper's (eq. 2.3 with
B = 0.26 and a constant D = 1.4e-6 m^2/s) and the DEM loop's best predictor from well mixed,
"B(I) of the study" (:data:`fipy_seg.dem.presets.RECORDED_CLOSURES`: B falling with the
inertial number I, and D = C gammadot dbar^2 with C = 0.039, so D follows the shear). Each is
solved (a) steady and (b) in time with a feed that runs at the figure-1 rate until
``stop_s`` and stops: with the constant D the standing layer remixes by diffusion, with the
shear-dependent D it stands still, D vanishing with the shear. Writes steady_closures.png
(the layer's mean diameter, steady, per closure) and feed_stop_closures.png (per closure at
the stop and at ``t_end``), each result's NPZ, deposit CSV and ParaView views, and in
summary.json per closure its steady ``deposit_segregation_index_mean`` and ``remix``, the
largest change of any class's concentration in the layer from the stop to ``t_end``.
Runtime: about 10 s.
Run: python cases/heap_closures.py   (writes out/heap_closures/)
"""

import sys
from pathlib import Path
from typing import Any

from fipy_seg.apps.casekit import (
    DIAMETERS,
    FEED_STOP,
    HEAP,
    closure_figure_title,
    diameters_m,
    feed_stop_pair,
    fractions,
    grid_parameters,
    heap_geometry,
    mean_diameter_fields,
    mean_diameter_mm,
    output_parameters,
)
from fipy_seg.apps.cases import main
from fipy_seg.backends.fipy.parallel import is_root
from fipy_seg.geometries import heap
from fipy_seg.results import figures as plots
from fipy_seg.results.result import LayerResult

PARAMETERS = dict(
    **DIAMETERS, feed=fractions((1 / 3, 1 / 3, 1 / 3)),
    **FEED_STOP,
    **HEAP, **grid_parameters("nx", cells=100, across=20), **output_parameters("views"),
)
QUICK = dict(nx=50, nz=10, stop_s=2.0, t_end=6.0)


def comparison_figure(panels: dict[str, tuple[LayerResult, Any]], path: Path,
                      caption: str) -> None:
    """Two panels a row, each a result's grid coloured by the layer's mean diameter."""
    fig, axes = plots.panels(len(panels), ncols=2, size=(4.6, 2.2),
                             title=closure_figure_title(path, caption))
    mean_diameter_fields(axes, panels, fig)
    plots.save(fig, path)


def run(out: Path, diameters_mm, feed, stop_s, t_end, output_every, engine, D_m2_s, B,
        paraview, **values) -> dict:
    grid = {key: values.pop(key) for key in ("nx", "nz", "grading")}
    flow = {k: v for k, v in heap_geometry(D_m2_s=D_m2_s, B=B, **values).items()
            if k not in ("D", "B")}
    mixture = dict(diameters=diameters_m(diameters_mm, feed=feed), feed_fractions=feed)
    runs, steady, stop_panels = feed_stop_pair(
        heap, out, {**mixture, **flow, **grid}, D_m2_s, B, stop_s, t_end, output_every,
        engine, dict(paraview=paraview, figures=False))
    if is_root():
        comparison_figure({label: (r, mean_diameter_mm(r)) for label, r in steady.items()},
                          out / "steady_closures.png",
                          "steady layer, paper closure and B(I) of the study")
        comparison_figure(stop_panels, out / "feed_stop_closures.png",
                          "the feed stops: constant D remixes, D(gammadot) stands still")
    return {"q_m2_s": flow["q"], **runs}


if __name__ == "__main__":
    main(sys.modules[__name__])
