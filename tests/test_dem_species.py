"""DEM chutes of mixtures that differ in density as well as size: the
set-up's per-class densities reach the LIGGGHTS deck and the contact constants; the model
chute of the two species against the recorded runs, with no fitting and with one factor on
Duan et al.'s coefficients fitted (fipy_seg.dem.species_compare)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from fipy_seg.dem import compare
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
DENSITY_RECORDS = sorted(p.parent for base in ("density", "density_lattice")
                         for p in (ROOT / "validation" / "dem" / base).glob("*/summary.json"))
"""The size-and-density chutes: ``density/`` on a poured base of the large grains, without
sidewalls; ``density_lattice/`` on the paper's base (a lattice of 1.0-1.5 mm grains that do
not move) between its sidewalls."""


def _record(folder: Path) -> str:
    """A record's name: its set and regime, ``density/line`` say."""
    return f"{folder.parent.name}/{folder.name}"


RECORD_IDS = [_record(p) for p in DENSITY_RECORDS]
EXPECTED = {"size": "large species rises", "line": "large species sinks",
            "density": "large species sinks"}
PREDICTED = {"size": "large species rises", "line": "no segregation (on the line)",
             "density": "large species sinks"}
"""What each recorded regime's DEM showed (validation/dem/density/*/summary.json): on the
no-segregation line of Duan et al. (2021) for R_d = 1.5, R_rho = 4 the chute's heavy large
grains still sink (top half 0.31, bottom half 0.68), where the heap-fitted condition
predicts no segregation at c_l = 0.5."""


@pytest.mark.parametrize("folder", DENSITY_RECORDS, ids=RECORD_IDS)
def test_the_size_and_density_records_are_reproduced(folder):
    """Each recorded size-and-density chute: its set-up deck is what the package writes for
    its setup.json, and today's analysis of its profiles.npz gives its summary (to 1e-12):
    the large species' top- and bottom-half shares, the no-segregation concentration and
    the measured direction of segregation; the model at the recorded fits gives the recorded
    distances (to 1e-9), the one-factor fit finds its recorded k again, and the recorded
    two-coefficient fit is a minimum of the core's L1 max (its fit, 40 s a record, is
    tested on a profile the model made, below)."""
    from fipy_seg.dem.pipeline import species_shares
    from fipy_seg.dem.profiles import Profiles
    from fipy_seg.dem.species_compare import (
        FittedPair,
        calibrate,
        model_on_slabs,
        recorded_fits,
        species_models,
    )

    setup = ChuteSetup.from_dict(json.loads((folder / "run" / "setup.json").read_text())
                                 ["setup"])
    assert setup.densities is not None and len(set(setup.densities)) == 2
    assert setup_deck(setup, "restart/stage0.restart") == \
        (folder / "run" / "decks" / "setup.in").read_text()
    summary = json.loads((folder / "summary.json").read_text())
    with np.load(folder / "profiles.npz") as data:
        profiles = Profiles.from_arrays(data, frames=summary["frames_averaged"])
    new, old = species_shares(setup, profiles)["size_and_density"], summary["size_and_density"]
    for key in ("large_top_half", "large_bottom_half", "large_fraction", "size_ratio",
                "density_ratio"):
        assert new[key] == pytest.approx(old[key], rel=1e-12)
    assert new["no_segregation_concentration"] == old["no_segregation_concentration"]
    assert new["measured"] == old["measured"] == EXPECTED[folder.name]
    assert new["predicted"] == old["predicted"]
    assert new["predicted"].startswith(PREDICTED[folder.name])
    # the layer separates: 0.18 (size) to 0.37 (line) between the halves
    assert abs(new["large_top_half"] - new["large_bottom_half"]) > 0.1
    # the model against it: the same numbers from the profiles alone (the recorded summary
    # was written from the frames; the comparison uses no sub-window block)
    a, rho = setup.classes.diameters, setup.class_densities
    factor, pair = recorded_fits(old)
    models = species_models(profiles, a, rho, factor, pair)[0]
    for entry in ("model_no_fitting", "model_calibrated", "model_calibrated_pair"):
        for key in ("Gamma", "D", "shear_rate", "factor", "L1_max", "L1_max_core",
                    "top_half_max"):
            assert models[entry][key] == pytest.approx(old[entry][key], rel=1e-9), (entry, key)
    assert calibrate(profiles, a, rho).factor == pytest.approx(factor.factor, rel=1e-9)
    # no neighbour of the two-coefficient fit (B 1 % either way, c_l,eq 0.01 either way)
    # lies lower, by more than Nelder-Mead's tolerance 1e-4
    B = pair.coefficients.B
    c_eq = pair.no_segregation_concentration
    for b, ce in ((1.01 * B, c_eq), (0.99 * B, c_eq), (B, c_eq + 0.01), (B, c_eq - 0.01)):
        probe = model_on_slabs(profiles, a, rho, FittedPair(b * (ce - 1), b, (1.0, 2.0),
                                                            (1.0, 4.0)))
        assert compare.distances(probe, profiles, a)["L1_max_core"] > \
            old["model_calibrated_pair"]["L1_max_core"] - 1e-4


@pytest.mark.parametrize("folder", DENSITY_RECORDS, ids=RECORD_IDS)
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
    assert ratio == pytest.approx({"density/size": 1.039, "density/line": 0.806,
                                   "density/density": 0.618, "density_lattice/size": 1.049,
                                   "density_lattice/line": 0.818,
                                   "density_lattice/density": 0.625}[_record(folder)],
                                  abs=0.002)


# -- the model against the DEM (fipy_seg.dem.species_compare) ------------------------------

def _layer(slabs: int = 200, delta: float = 0.025, D: float = 4e-5,
           shear: float = 30.0):
    """A synthetic DEM layer, 2.5 cm deep, a Bagnold-like shear gammadot = 1.5 shear
    sqrt(-zeta) (mean ``shear`` [1/s]), uniform D [m^2/s], well mixed at 50:50 (Gamma =
    2e-3 m x 30/s x 0.025 m / 4e-5 m^2/s = 37.5 with d0 = 2 mm)."""
    from fipy_seg.dem.profiles import Profiles

    dz = delta / slabs
    z = (np.arange(slabs) + 0.5) * dz
    gammadot = 1.5 * shear * np.sqrt(1.0 - z / delta)
    u = 0.01 + np.concatenate([[0.0], np.cumsum(gammadot[:-1] * dz)])
    return Profiles(z=z, dz=dz, c=np.full((2, slabs), 0.5), phi=np.full(slabs, 0.58), u=u,
                    gammadot=gammadot, D=np.full(slabs, D), drift=np.zeros((2, slabs)),
                    w=np.zeros(slabs), bottom=0.0, top=delta, window=(0.0, 1.0), frames=1)


def test_scaled_coefficients_scale_S_and_keep_the_no_segregation_concentration():
    """k on both of Duan's coefficients is k S for every pair and concentration (so the
    calibration is a factor on Gamma), c_l,eq = 1 + A/B unchanged, the fitted ranges the
    base's."""
    from fipy_seg.dem.species_compare import ScaledCoefficients
    from fipy_seg.physics.species import Duan2021, SizeDensityLaw, no_segregation_concentration

    scaled = ScaledCoefficients(Duan2021(), 2.5)
    assert (scaled.size_range, scaled.density_range) == ((1.0, 2.0), (1.0, 4.0))
    c = np.random.default_rng(3).dirichlet([1.0, 1.0], 6).T
    base = SizeDensityLaw([1.0, 1.5], [1.0, 4.0]).s_matrix(c)
    np.testing.assert_allclose(SizeDensityLaw([1.0, 1.5], [1.0, 4.0], scaled).s_matrix(c),
                               2.5 * base, rtol=1e-15, atol=0)
    assert float(no_segregation_concentration(1.5, 4.0, scaled)) == pytest.approx(
        float(no_segregation_concentration(1.5, 4.0)), rel=1e-14)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="factor must be a finite number > 0"):
            ScaledCoefficients(Duan2021(), bad)


@pytest.mark.parametrize("diameters, densities", [
    ((2e-3, 3e-3), (2500.0, 3750.0)),        # size-dominated: the large species rises
    ((2e-3, 2.4e-3), (2500.0, 10000.0)),     # density-dominated: it sinks
])
@pytest.mark.parametrize("factor", [2.0, 0.5])
def test_calibration_recovers_the_factor_of_a_profile_made_by_the_model(
        diameters, densities, factor):
    """Same-model check (not a validation): the "DEM" profile is the model's own with
    k x Duan's coefficients on a synthetic layer of 200 slabs; the calibration finds k to
    1e-3 (measured 3e-5: the minimiser's tolerance in ln k is 1e-4, the rest the slabs'
    sampling of the model's fractions) with an L1 max below 1e-4 (measured 1.4e-5)."""
    import dataclasses

    from fipy_seg.dem.species_compare import ScaledCoefficients, calibrate, model_on_slabs
    from fipy_seg.physics.species import Duan2021

    a, rho = np.array(diameters), np.array(densities)
    layer = _layer()
    made = model_on_slabs(layer, a, rho, ScaledCoefficients(Duan2021(), factor))
    dem = dataclasses.replace(layer, c=made)
    assert abs(made[1, -1] - made[1, 0]) > 0.2         # the layer separates (0.23-0.9)
    cal = calibrate(dem, a, rho)
    assert cal.factor == pytest.approx(factor, rel=3e-4)                  # measured 3e-5
    assert cal.L1_max < 1e-4
    assert not cal.at_bound


def test_a_fitted_pair_is_the_law_of_its_two_numbers():
    """FittedPair's S = d_s (A + B c_s) for every ratio, against the pair formula written
    out (independent: Duan et al.'s eq. with A and B given), c_l,eq = 1 + A/B; bad numbers
    named."""
    from fipy_seg.dem.species_compare import FittedPair
    from fipy_seg.physics.species import SizeDensityLaw, no_segregation_concentration

    pair = FittedPair(0.1, -0.25, (1.0, 2.0), (1.0, 4.0))
    c = np.random.default_rng(5).dirichlet([1.0, 1.0], 7).T
    s = SizeDensityLaw([1.0, 1.5], [1.0, 4.0], pair).s_matrix(c)
    np.testing.assert_allclose(s[1, 0], 1.0 * (0.1 - 0.25 * c[0]), rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(s[0, 1], -s[1, 0], rtol=0, atol=0)
    assert pair.no_segregation_concentration == pytest.approx(0.6, rel=1e-15)
    assert float(no_segregation_concentration(1.5, 4.0, pair)) == pytest.approx(0.6, rel=1e-15)
    with pytest.raises(ValueError, match="A must be a finite number"):
        FittedPair(float("nan"), -0.25, (1.0, 2.0), (1.0, 4.0))


@pytest.mark.parametrize("factor, no_segregation", [(2.0, 0.3), (0.7, 1.2)])
def test_the_pair_calibration_recovers_a_profile_made_by_the_model(factor, no_segregation):
    """Same-model check (not a validation): the "DEM" profile is the model's own with B = k
    B_Duan and c_l,eq given (the large species rising from 0.30 at the base to 0.89 at the
    surface, and a one-way law, sinking) on the synthetic layer; from a coarse scan (7 x 9)
    the calibration finds k to 1e-4 relative and c_l,eq to 1e-4 (Nelder-Mead's tolerance;
    measured 1.1e-5 / 9e-6 and 2.2e-5 / 1.1e-5) with a core L1 max below 2e-4 (measured
    2.1e-5, 3.2e-6)."""
    import dataclasses

    from fipy_seg.dem.species_compare import FittedPair, calibrate_pair, model_on_slabs
    from fipy_seg.physics.species import Duan2021

    a, rho = np.array([2e-3, 3e-3]), np.array([2500.0, 10000.0])
    b = factor * float(Duan2021()(np.array(1.5), np.array(4.0))[1])
    made = model_on_slabs(_layer(), a, rho, FittedPair(b * (no_segregation - 1), b,
                                                       (1.0, 2.0), (1.0, 4.0)))
    assert abs(made[1, -1] - made[1, 0]) > 0.2                   # the layer separates
    cal = calibrate_pair(dataclasses.replace(_layer(), c=made), a, rho, scan=(7, 9))
    assert cal.factor == pytest.approx(factor, rel=1e-4)
    assert cal.no_segregation_concentration == pytest.approx(no_segregation, abs=1e-4)
    assert cal.measure == "L1_max_core" and cal.distance < 2e-4
    assert not cal.at_bound


RECORDED_L1 = {"density/size": (0.985, 0.382, 0.138), "density/line": (1.019, 0.994, 0.05),
               "density/density": (0.549, 0.496, 0.441),
               "density_lattice/size": (0.914, 0.331, 0.140),
               "density_lattice/line": (0.968, 0.968, 1.233),
               "density_lattice/density": (0.274, 0.223, 1.598)}
"""(L1 max with no fitting, calibrated, fitted k) of each recorded regime
(validation/dem/density*/*/summary.json, docs/density.md): on the line the model with
Duan's coefficients predicts no segregation where the DEM's heavy large grains sink, and
no factor helps (on the poured base k runs to its lower bound 0.05); on the paper's base the
density-dominated chute is within 0.3 with no fitting."""

RECORDED_PAIR = {"density/size": (0.118, 0.856, 2.10, 0.454),
                 "density/line": (0.120, 0.914, 1.03, 0.699),
                 "density/density": (0.069, 0.692, 0.880, 0.899),
                 "density_lattice/size": (0.142, 0.777, 1.552, 0.408),
                 "density_lattice/line": (0.104, 0.910, 1.089, 0.678),
                 "density_lattice/density": (0.054, 0.294, 1.050, 0.871)}
"""(L1 max over the core, over the whole layer, fitted k on Duan's B, fitted c_l,eq) with
both coefficients calibrated to the core: within 0.3 in every regime over the core, where
the whole layer's max is set by the slabs at the base and, on the line, at the surface
(docs/density.md)."""


@pytest.mark.parametrize("folder", DENSITY_RECORDS, ids=RECORD_IDS)
def test_the_recorded_summaries_hold_the_model_comparison(folder):
    sd = json.loads((folder / "summary.json").read_text())["size_and_density"]
    assert "model" not in sd                                   # no "not compared" string
    plain, fitted, pair = (sd[k] for k in ("model_no_fitting", "model_calibrated",
                                           "model_calibrated_pair"))
    for entry in (plain, fitted, pair):
        assert math.isfinite(entry["L1_max"]) and 0 <= entry["L1_max"] <= 2
        assert entry["L1_max_core"] <= entry["L1_max"]
        assert entry["d0"] == min(json.loads((folder / "run" / "setup.json").read_text())
                                  ["setup"]["diameters"])
    assert fitted["L1_max"] <= plain["L1_max"]
    assert pair["L1_max_core"] <= min(plain["L1_max_core"], fitted["L1_max_core"])
    assert plain["factor"] == 1.0 and fitted["factor_bounds"] == [0.05, 20.0]
    expected = RECORDED_L1[_record(folder)]
    assert (plain["L1_max"], fitted["L1_max"], fitted["factor"]) == pytest.approx(
        expected, abs=1e-3)
    assert fitted["factor_at_bound"] == (_record(folder) == "density/line")
    assert (pair["L1_max_core"], pair["L1_max"], pair["factor"],
            pair["no_segregation_concentration"]) == pytest.approx(RECORDED_PAIR[_record(folder)],
                                                                   abs=5e-3)
    assert pair["no_segregation_concentration"] == pytest.approx(1 + pair["A"] / pair["B"],
                                                                 rel=1e-12)
    assert not pair["at_bound"]


def test_the_species_figure_is_written(tmp_path):
    """The record's figure from its profiles: four panels, the large species last, its c_l
    panel marking the fitted pair's no-segregation concentration (recorded: 0.899)."""
    from fipy_seg.dem.figures import species_figure, species_panels
    from fipy_seg.dem.pipeline import species_shares
    from fipy_seg.dem.profiles import Profiles
    from fipy_seg.dem.species_compare import recorded_fits, species_models

    folder = ROOT / "validation" / "dem" / "density" / "density"
    setup = ChuteSetup.from_dict(json.loads((folder / "run" / "setup.json").read_text())
                                 ["setup"])
    with np.load(folder / "profiles.npz") as data:
        profiles = Profiles.from_arrays(data)
    entries = species_shares(setup, profiles)
    recorded = json.loads((folder / "summary.json").read_text())["size_and_density"]
    _, models = species_models(profiles, setup.classes.diameters, setup.class_densities,
                               *recorded_fits(recorded))
    assert list(models) == ["no fitting (Duan et al. 2021)", "calibrated (k = 0.441 x Duan)",
                            "A, B calibrated (c_l,eq = 0.899)"]
    assert all(m.shape == (2, int(profiles.inside.sum())) for m in models.values())
    sd = entries["size_and_density"]
    fitted = recorded["model_calibrated_pair"]["no_segregation_concentration"]
    species_figure(profiles, setup.classes.diameters, setup.class_densities, models,
                   sd["large_species"], tmp_path / "compare.png",
                   sd["no_segregation_concentration"], "density", fitted)
    assert (tmp_path / "compare.png").stat().st_size > 10_000
    # the c_l panel marks both no-segregation concentrations: Duan et al.'s and the fit's
    fig = species_panels(profiles, setup.classes.diameters, setup.class_densities, models,
                         sd["large_species"], sd["no_segregation_concentration"], "density",
                         fitted)
    marked = [line.get_xdata()[0] for line in fig.axes[3].get_lines()
              if len(set(line.get_xdata())) == 1]
    assert fitted == pytest.approx(0.899, abs=5e-4)
    assert any(x == pytest.approx(fitted, rel=1e-12) for x in marked)


def test_an_immovable_base_meets_a_heavy_grain_as_a_wall():
    """``base_contact="immovable"``: a grain hitting the base, which does not move, obeys
    m x'' + m_red gamma_n x' + k_n x = 0 (LIGGGHTS damps with the reduced mass m_red of the
    two atoms, the base grains being left out of the integration, not frozen): with the
    tables' k_n and gamma_n its collision lasts t_c with restitution e, as against a wall
    (closed form: t_c = pi / sqrt(k_n / m - (m_red gamma_n / m)^2 / 4), e = exp(-m_red
    gamma_n t_c / (2 m))). With the reduced mass (the default) 10,000 kg/m^3 grains on 1.0-1.5
    mm lattice grains at 2,500 met a spring 50 times softer and sank through the base
    (LIGGGHTS stopped on lost atoms); grain-grain contacts are the same either way."""
    setup = _setup(densities=(2500.0, 10000.0), base_contact="immovable")
    t = contact_tables(setup)
    reduced = contact_tables(_setup(densities=(2500.0, 10000.0)))
    for key in ("kn", "gamman"):
        np.testing.assert_array_equal(t[key][1:, 1:], reduced[key][1:, 1:])
        np.testing.assert_array_equal(t[key][1:, 0], t[key][0, 1:])
    m = setup.masses
    m_red = m[0] * m[1:] / (m[0] + m[1:])
    damping = m_red * t["gamman"][0, 1:] / m[1:]
    omega = np.sqrt(t["kn"][0, 1:] / m[1:] - damping**2 / 4)
    np.testing.assert_allclose(np.pi / omega, setup.t_c, rtol=1e-12)
    np.testing.assert_allclose(np.exp(-damping * setup.t_c / 2), setup.restitution, rtol=1e-12)
    # the default, the reduced mass with a base grain: 3 mm at 10,000 on a 3 mm base at 2,500
    assert reduced["kn"][2, 0] / t["kn"][2, 0] == pytest.approx(2500 / 12500, rel=1e-12)


def test_base_contact_is_checked():
    with pytest.raises(ValueError, match="base_contact must be one of"):
        _setup(base_contact="frozen")
    with pytest.raises(ValueError, match="contact='hooke' only"):
        _setup(base_contact="immovable", contact="hertz")
