"""Conical heap of a three-ingredient blend of two densities: the deposit's composition by mass.

The cone of cone_tridisperse (R = 0.5 m, feed-zone radius 3 cm, 1.305 kg/s at a bulk
density of 1500 kg/m^3, Q = 8.7e-4 m^3/s; delta = 1 cm, D = 1.4e-6 m^2/s, k = 2.3) fed a
blend, 60 % excipient, 10 % active and 30 % filler by mass
(:func:`fipy_seg.physics.species.from_size_classes`, shares by mass): a light excipient
(1500 kg/m^3, granules log-normal about 1.2 mm, sigma 0.15, 1.0-1.45 mm in 4 bins), and an
active (one size, 1.6 mm) and a filler (uniform 1.7-2.0 mm in 2 bins), both at
3000 kg/m^3: 7 species, S_ij(c) from Duan et al. (2021)
(:class:`fipy_seg.physics.species.SizeDensityLaw`). The dense ingredients are the larger
ones, so size lifts them and density sinks them; every pair lies inside the law's fitted
range (size ratio 1-2, density ratio 1-4, large over small), which holds no pair whose
larger grain is the lighter: a blend with dense grains finer than the excipient's is
extrapolated (the case then says so once in its closing lines).

Writes cone_deposit_mass.png (each ingredient's and each species' share of the deposit by
mass against r/R, the feed's dashed), the usual files of a cone (NPZ, deposit CSV with each
species' mass fraction, the deposit, size, field and bed figures, the r-z VTU with every
species, the bed in lab coordinates and the pile revolved in 3D, whose views keep at most 6
species' concentrations and mass fractions), and in summary.json each ingredient's mass
fraction in the feed, its least and most in the deposit along r and its average over the
base (the feed's at steady state), the deposit's segregation index, and
``deposit_mass_sum_error``, the largest |sum_i m_i - 1| over the deposit.
Runtime: about 4 s.
Run: python cases/cone_density_blend.py   (writes out/cone_density_blend/)
"""

import sys
from pathlib import Path
from typing import Any

import numpy as np

from fipy_seg.apps.casekit import (
    SPECIES_CONE,
    case_label,
    deposit_mass_fractions,
    grid_parameters,
    output_parameters,
    species_geometry,
    species_summary,
    write_layer_outputs,
)
from fipy_seg.apps.cases import Parameter as P
from fipy_seg.apps.cases import main
from fipy_seg.geometries import cone
from fipy_seg.physics.sizes import SizeClasses, bin_distribution, distribution
from fipy_seg.physics.species import SpeciesMixture, from_size_classes
from fipy_seg.results import figures as plots

INGREDIENTS = ("excipient", "active", "filler")
"""The blend's ingredients, in the order of ``mass_shares``."""

PARAMETERS = dict(
    mass_shares=P((0.6, 0.1, 0.3), "", "mass shares of the excipient, the active and the "
                  "filler", bounds="[0, 1]", total=1.0),
    excipient_mm=P((1.0, 1.45), "mm", "size range of the excipient (log-normal, binned)",
                   bounds="(0, 100]"),
    excipient_d50_mm=P(1.2, "mm", "median diameter of the excipient's log-normal",
                       bounds="(0, 100]"),
    excipient_sigma=P(0.15, "", "width sigma of the excipient's log-normal", bounds="(0, 5]"),
    excipient_bins=P(4, "", "size classes (bins) of the excipient", bounds="[2, 50]"),
    excipient_density_kg_m3=P(1500.0, "kg/m^3", "material density of the excipient",
                              bounds="[100, 30000]"),
    active_mm=P(1.6, "mm", "diameter of the active (one size)", bounds="(0, 100]"),
    filler_mm=P((1.7, 2.0), "mm", "size range of the filler (uniform, binned)",
                bounds="(0, 100]"),
    filler_bins=P(2, "", "size classes (bins) of the filler", bounds="[2, 50]"),
    dense_density_kg_m3=P(3000.0, "kg/m^3", "material density of the active and the filler",
                          bounds="[100, 30000]"),
    **SPECIES_CONE, **grid_parameters("nr"), **output_parameters("all", segments=True),
)
QUICK = dict(nr=50, nz=10, segments=12)


def _range(name: str, bounds) -> tuple[float, float]:
    if len(bounds) != 2 or not bounds[0] < bounds[1]:
        raise ValueError(f"{name} must be (smallest, largest) with smallest < largest, got "
                         f"{tuple(bounds)} mm")
    return float(bounds[0]), float(bounds[1])


def blend(mass_shares, excipient_mm, excipient_d50_mm, excipient_sigma, excipient_bins,
          excipient_density_kg_m3, active_mm, filler_mm, filler_bins, dense_density_kg_m3
          ) -> tuple[SpeciesMixture, dict[str, list[int]]]:
    """The blend as species (diameters [m]) and each ingredient's species (indices)."""
    low, high = _range("excipient_mm", excipient_mm)
    excipient = bin_distribution(distribution("lognormal", sigma=excipient_sigma,
                                              median=excipient_d50_mm),
                                 excipient_bins, low, high).scaled(1e-3)
    active = SizeClasses(np.array([active_mm * 1e-3]), np.array([1.0]))
    low, high = _range("filler_mm", filler_mm)
    filler = bin_distribution(distribution("uniform", low=low, high=high), filler_bins,
                              low, high).scaled(1e-3)
    parts = [(excipient_density_kg_m3, excipient), (dense_density_kg_m3, active),
             (dense_density_kg_m3, filler)]
    mixture = from_size_classes(parts, mass_shares, basis="mass")
    ends = np.cumsum([0] + [classes.n for _, classes in parts])
    groups = {name: list(range(a, b)) for name, a, b in zip(INGREDIENTS, ends[:-1], ends[1:])}
    return mixture, groups


def run(out: Path, mass_shares, excipient_mm, excipient_d50_mm, excipient_sigma,
        excipient_bins, excipient_density_kg_m3, active_mm, filler_mm, filler_bins,
        dense_density_kg_m3, paraview, segments, **values) -> dict:
    mixture, groups = blend(mass_shares, excipient_mm, excipient_d50_mm, excipient_sigma,
                            excipient_bins, excipient_density_kg_m3, active_mm, filler_mm,
                            filler_bins, dense_density_kg_m3)
    grid = {key: values.pop(key) for key in ("nr", "nz", "grading")}
    geometry = species_geometry("cone", **values)
    result = cone.solve_steady(mixture, None, **geometry, **grid)
    layer = write_layer_outputs(result, out, "cone", paraview=paraview, segments=segments)
    mass = deposit_mass_fractions(result)
    summary: dict[str, Any] = {
        "Q_m3_s": geometry["Q"], "species": mixture.n,
        "ingredients": {name: {"species": [result.class_names[i] for i in members],
                               "volume_share": float(mixture.fractions[members].sum())}
                        for name, members in groups.items()},
        **species_summary(result, groups),
        "deposit_mass_sum_error": float(np.abs(mass.sum(axis=0) - 1).max()),
        "layer": layer}
    title = ": ".join(filter(None, (case_label(out), "the deposit by mass")))
    fig, axes = plots.panels(2, ncols=2, size=(5.4, 3.4), title=title)
    plots.species_deposit(result, groups, "mass", ax=axes[0], title="ingredients")
    plots.species_deposit(result, None, "mass", ax=axes[1], title="species")
    plots.save(fig, out / "cone_deposit_mass.png")
    return summary


if __name__ == "__main__":
    main(sys.modules[__name__])
