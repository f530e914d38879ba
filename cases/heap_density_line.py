"""The figure-1 heap fed grains of two sizes and densities on both sides of the line of no
segregation.

Two species in the heap of figure 1 (W = L = 46.7 cm, T = 15 mm, 11.7 g/s at a bulk density
of 1500 kg/m^3, so q = 5.2e-4 m^2/s for every feed; delta = 1 cm, D = 1.4e-6 m^2/s,
k = 2.3), S_ij(c) from Duan et al. (2021) (:class:`fipy_seg.physics.species.SizeDensityLaw`):
small light grains (1 mm, 1000 kg/m^3) and large heavy ones (1.5 mm, 4000 kg/m^3), a size
ratio R_d = 1.5 and a density ratio R_rho = 4, large over small. Size drives the large
grains up, density drives the heavy grains down: the two oppose, and they balance at one
composition, the no-segregation concentration c_eq = 1 + A_l/B_l = 0.495 of the large
species by volume (0.797 by mass;
:func:`~fipy_seg.physics.species.no_segregation_concentration`). Three feeds, one steady
run each: the large species' volume fraction c_eq + ``offsets`` (below the line the heavy
grains sink and deposit near the feed, above it the large grains rise and ride to the end
wall, on the line the deposit is the feed everywhere).

Why not large light over small heavy grains: those pairs have size and density pushing the
same way (the large light grains rise on both counts), so they segregate at every
composition and have no line; they also lie outside the law's fitted range, 1 <= R_d <= 2
and 1 <= R_rho <= 4 with R_rho = rho_l/rho_s (Duan et al. fit only heavy large grains, where
the effects compete). The line runs through large heavy grains, and the defaults keep inside
the fitted range. R_d = 1.5 rather than 2: at R_d = 2, R_rho = 4 the line lies at
c_eq = 0.376, and a feed 0.2 below it holds so few large grains (0.176) that the deposit's
segregation index cannot exceed 0.18.

Writes deposit_by_feed.png (the large species' share of the deposit by mass and by volume
along the heap, each feed's share dotted), each run's NPZ, deposit CSV, deposit, size, field
and bed figures and ParaView views (``<run>_...``: below_0.2, on_line, above_0.2), and in
summary.json c_eq and, per run, its feed, the deposit's segregation index against the feed
(largest along the heap and mean over it, by volume and by mass) and each species' mass
fraction in the feed and its range in the deposit. Runtime: about 5 s, most of it
the 13 figures (the three solves take under a second).
Run: python cases/heap_density_line.py   (writes out/heap_density_line/)
"""

import sys
from pathlib import Path
from typing import Any

from fipy_seg.apps.casekit import (
    SPECIES_HEAP,
    case_label,
    diameters_m,
    grid_parameters,
    output_parameters,
    species_geometry,
    species_summary,
    write_layer_outputs,
)
from fipy_seg.apps.cases import Parameter as P
from fipy_seg.apps.cases import main
from fipy_seg.geometries import heap
from fipy_seg.physics.species import SpeciesMixture, no_segregation_concentration
from fipy_seg.results import figures as plots

PARAMETERS = dict(
    diameters_mm=P((1.0, 1.5), "mm", "diameters of the small and the large species",
                   bounds="(0, 100]"),
    densities_kg_m3=P((1000.0, 4000.0), "kg/m^3", "material densities of the small and the "
                      "large species", bounds="[100, 30000]"),
    offsets=P((-0.2, 0.0, 0.2), "", "the feeds, one run each: the large species' volume "
              "fraction minus the no-segregation concentration c_eq", bounds="[-1, 1]"),
    **SPECIES_HEAP, **grid_parameters("nx"), **output_parameters("views"),
)
QUICK = dict(nx=50, nz=10)


def run_name(offset: float) -> str:
    """How a feed's files are named: ``on_line``, ``below_0.2``, ``above_0.2``."""
    if offset == 0:
        return "on_line"
    return f"{'below' if offset < 0 else 'above'}_{abs(offset):g}"


def line(diameters_mm, densities_kg_m3) -> tuple[float, float, float]:
    """(R_d, R_rho, c_eq) of the pair, large over small; ValueError in the case's names when
    the pair has no no-segregation line."""
    if len(diameters_mm) != 2 or len(densities_kg_m3) != 2:
        raise ValueError(f"diameters_mm and densities_kg_m3 must each list 2 values (the "
                         f"small, then the large species), got {len(diameters_mm)} and "
                         f"{len(densities_kg_m3)}")
    small, large = diameters_mm
    if not large > small:
        raise ValueError(f"diameters_mm must list the small species first, then the large, "
                         f"got {tuple(diameters_mm)} mm")
    size_ratio, density_ratio = large / small, densities_kg_m3[1] / densities_kg_m3[0]
    c_eq = float(no_segregation_concentration(size_ratio, density_ratio))
    if c_eq != c_eq:                                                    # NaN: no line
        raise ValueError(
            f"these species have no no-segregation line: at a size ratio {size_ratio:.3g} "
            f"and a density ratio {density_ratio:.3g} (large over small) they segregate the "
            f"same way at every composition; the line runs through large heavy grains "
            f"(densities_kg_m3 with the large species' the heavier: at a size ratio 1.5 a "
            f"density ratio above 1.9)")
    return size_ratio, density_ratio, c_eq


def run(out: Path, diameters_mm, densities_kg_m3, offsets, paraview, **values) -> dict:
    size_ratio, density_ratio, c_eq = line(diameters_mm, densities_kg_m3)
    feeds = [c_eq + offset for offset in offsets]
    if not all(0 < f < 1 for f in feeds):
        raise ValueError(f"offsets must keep the large species' feed fraction c_eq + offset "
                         f"inside (0, 1) (c_eq = {c_eq:.4f}), got feeds "
                         f"{tuple(round(f, 4) for f in feeds)}")
    if len({run_name(o) for o in offsets}) != len(offsets):
        raise ValueError(f"offsets must be distinct, got {tuple(offsets)}")
    grid = {key: values.pop(key) for key in ("nx", "nz", "grading")}
    geometry = species_geometry("heap", **values)
    diameters = diameters_m(diameters_mm, densities_kg_m3=densities_kg_m3)
    on_line = SpeciesMixture(diameters, densities_kg_m3, [1 - c_eq, c_eq])
    summary: dict[str, Any] = {
        "size_ratio": size_ratio, "density_ratio": density_ratio,
        "c_eq": c_eq, "c_eq_by_mass": float(on_line.mass_fractions[1]),
        "q_m2_s": geometry["q"], "runs": {}}
    results = {}
    for offset, feed in zip(offsets, feeds):
        mixture = SpeciesMixture(diameters, densities_kg_m3, [1 - feed, feed])
        result = heap.solve_steady(mixture, None, **geometry, **grid)
        name = run_name(offset)
        layer = write_layer_outputs(result, out, name, paraview=paraview)
        summary["runs"][name] = {
            "offset": offset, "feed_large": feed,
            "feed_large_by_mass": float(mixture.mass_fractions[1]),
            **species_summary(result, {"small": [0], "large": [1]}), "layer": layer}
        where = ("on the line" if offset == 0 else
                 f"{'below' if offset < 0 else 'above'} the line "
                 f"(c_eq {'-' if offset < 0 else '+'} {abs(offset):g})")
        results[f"{where}: feed {feed:.3f},\n{mixture.mass_fractions[1]:.3f} by mass"] = \
            result
    title = ": ".join(filter(None, (case_label(out), f"the large species in the deposit, "
                                    f"c_eq = {c_eq:.3f} by volume")))
    plots.save(plots.deposit_share_by_feed(results, [1], "large species", title=title),
               out / "deposit_by_feed.png")
    return summary


if __name__ == "__main__":
    main(sys.modules[__name__])
