"""DEM chutes of mixtures that differ in density as well as size (issue 22, item 4): the
set-up's per-class densities reach the LIGGGHTS deck and the contact constants."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from fipy_seg.dem.deck import ChuteSetup, contact_tables, setup_deck
from fipy_seg.dem.presets import preset


def _setup(**changes) -> ChuteSetup:
    setup, _ = preset("tiny", diameters=(2e-3, 3e-3), fractions=(0.5, 0.5), **changes)
    return setup


def test_each_class_is_inserted_with_its_own_density():
    setup = _setup(densities=(2500.0, 10000.0))
    deck = setup_deck(setup, "stage0.restart")
    templates = {line.split()[6]: line for line in deck.splitlines()
                 if "particletemplate/sphere" in line}
    assert "density constant 2500 radius constant 0.001" in templates["2"]
    assert "density constant 10000 radius constant 0.0015" in templates["3"]
    # the base keeps ``density``
    assert "density constant 2500 " in templates["1"]
    # masses, independent of the deck: rho pi d^3 / 6 per atom type (base, small, large)
    expected = np.array([2500 * 3e-3**3, 2500 * 2e-3**3, 10000 * 3e-3**3]) * math.pi / 6
    np.testing.assert_allclose(setup.masses, expected, rtol=1e-15)
    assert setup.bulk_density == pytest.approx(6250.0, rel=1e-15)
    # hooke stiffness follows the effective mass of each pair: heavy-heavy is 4x light-light
    # at equal size (here: large-large against base-base, both 3 mm)
    kn = contact_tables(setup)["kn"]
    assert kn[2, 2] / kn[0, 0] == pytest.approx(4.0, rel=1e-12)


def test_equal_densities_give_the_same_deck_as_none():
    assert setup_deck(_setup(densities=(2500.0, 2500.0)), "r") == setup_deck(_setup(), "r")


def test_densities_round_trip_through_the_record():
    setup = _setup(densities=(2500.0, 7500.0))
    again = ChuteSetup.from_dict(setup.to_dict())
    assert again.densities == (2500.0, 7500.0)
    assert again.to_dict() == setup.to_dict()


@pytest.mark.parametrize("densities, match", [
    ((2500.0,), r"one density per class \(2\), got 1"),
    ((2500.0, -1.0), r"densities\[1\] \(class 3 mm\) must be a finite number > 0 \[kg/m\^3\]"),
    ((2500.0, float("nan")), r"densities\[1\] \(class 3 mm\) must be a finite number"),
])
def test_bad_densities_are_refused_naming_the_class(densities, match):
    with pytest.raises(ValueError, match=match):
        _setup(densities=densities)


ROOT = Path(__file__).resolve().parents[1]
DENSITY_RECORDS = sorted(p.parent for p in (ROOT / "validation" / "dem" / "density")
                         .glob("*/summary.json"))
EXPECTED = {"size": "large species rises", "line": "large species sinks",
            "density": "large species sinks"}
PREDICTED = {"size": "large species rises", "line": "no segregation (on the line)",
             "density": "large species sinks"}
"""What each recorded regime's DEM showed (validation/dem/density/*/summary.json): on the
no-segregation line of Duan et al. (2021) for R_d = 1.5, R_rho = 4 the chute's heavy large
grains still sink (top half 0.31, bottom half 0.68), where the heap-fitted condition
predicts no segregation at c_l = 0.5."""


@pytest.mark.parametrize("folder", DENSITY_RECORDS, ids=[p.name for p in DENSITY_RECORDS])
def test_the_size_and_density_records_are_reproduced(folder):
    """Each recorded size-and-density chute: its set-up deck is what the package writes for
    its setup.json, and today's analysis of its profiles.npz gives its summary (to 1e-12):
    the large species' top- and bottom-half shares, the no-segregation concentration and
    the measured direction of segregation."""
    from fipy_seg.dem.pipeline import analyse_species
    from fipy_seg.dem.profiles import Profiles

    setup = ChuteSetup.from_dict(json.loads((folder / "run" / "setup.json").read_text())
                                 ["setup"])
    assert setup.densities is not None and len(set(setup.densities)) == 2
    assert setup_deck(setup, "restart/stage0.restart") == \
        (folder / "run" / "decks" / "setup.in").read_text()
    summary = json.loads((folder / "summary.json").read_text())
    with np.load(folder / "profiles.npz") as data:
        profiles = Profiles.from_arrays(data, frames=summary["frames_averaged"])
    new, old = analyse_species(setup, profiles)["size_and_density"], summary["size_and_density"]
    for key in ("large_top_half", "large_bottom_half", "large_fraction", "size_ratio",
                "density_ratio"):
        assert new[key] == pytest.approx(old[key], rel=1e-12)
    assert new["no_segregation_concentration"] == old["no_segregation_concentration"]
    assert new["measured"] == old["measured"] == EXPECTED[folder.name]
    assert new["predicted"] == old["predicted"]
    assert new["predicted"].startswith(PREDICTED[folder.name])
    # the layer separates: 0.18 (size) to 0.37 (line) between the halves
    assert abs(new["large_top_half"] - new["large_bottom_half"]) > 0.1


@pytest.mark.parametrize("folder", DENSITY_RECORDS, ids=[p.name for p in DENSITY_RECORDS])
def test_the_lithostatic_pressure_weighs_each_class_at_its_own_density(folder):
    """p(z) with one density per class: at the base it carries the weight of every grain,
    sum_i N_i m_i g cos(theta) / (Lx Ly), from the set-up's counts and masses (independent
    of the profiles; measured 2e-16..6.6e-5 apart, the half slab at the base); inside the
    layer it differs from the bulk-density estimate where the heavy grains have sunk (0.62
    at mid-depth in the density-dominated run); with equal densities it is the scalar
    path to round-off (1e-15)."""
    from fipy_seg.dem.profiles import Profiles

    setup = ChuteSetup.from_dict(json.loads((folder / "run" / "setup.json").read_text())
                                 ["setup"])
    with np.load(folder / "profiles.npz") as data:
        profiles = Profiles.from_arrays(data)
    p = profiles.pressure(setup.class_densities, setup.angle)
    mass = float(np.array(setup.counts) @ setup.masses[1:1 + setup.n])
    weight = mass * 9.81 * math.cos(math.radians(setup.angle)) / (setup.box[0] * setup.box[1])
    assert p.max() == pytest.approx(weight, rel=3e-4)
    same = profiles.pressure(np.full(setup.n, 2500.0), setup.angle)
    np.testing.assert_allclose(same, profiles.pressure(2500.0, setup.angle), rtol=1e-15)
    mid = np.argmin(np.abs(profiles.zeta + 0.5))
    ratio = p[mid] / profiles.pressure(setup.bulk_density, setup.angle)[mid]
    assert ratio == pytest.approx({"size": 1.039, "line": 0.806, "density": 0.618}
                                  [folder.name], abs=0.002)
