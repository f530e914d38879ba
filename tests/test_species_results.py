"""Results of a mixture of species (size and density): names that carry the density, local
mass fractions and mean density, the percolation velocity of the size-and-density law, CSV
and VTU columns, and saved files that keep the law (or refuse what they cannot rebuild)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
import pyvista as pv

from fipy_seg.geometries.chute import chute_grid
from fipy_seg.physics.kinematics import chute_profile
from fipy_seg.physics.sizes import SizeClasses
from fipy_seg.physics.species import Duan2021, LogRatioSuperposition, SizeDensityLaw
from fipy_seg.results import vtu
from fipy_seg.results.result import ChuteResult, class_name
from fipy_seg.results.storage import (ResultFileError, load_result, save_result,
                                      write_chute_csv)

GAMMA = 10.0
DIAMETERS = np.array([1.0, 1.5, 1.5])            # a/d0: the two large species share a size
DENSITIES = np.array([2500.0, 2500.0, 5000.0])   # kg/m^3
# one column per cell (4 cells), each summing to 1; the last holds none of species 1
PHI = np.array([[0.2, 0.5, 0.1, 0.6],
                [0.3, 0.25, 0.8, 0.0],
                [0.5, 0.25, 0.1, 0.4]])
# rho_i c_i / sum_k rho_k c_k worked by hand, cell by cell:
#   (500, 750, 2500) / 3750, (1250, 625, 1250) / 3125, (250, 2000, 500) / 2750,
#   (1500, 0, 2000) / 3500
MASS = np.array([[2 / 15, 0.4, 1 / 11, 3 / 7],
                 [1 / 5, 0.2, 8 / 11, 0.0],
                 [2 / 3, 0.4, 2 / 11, 4 / 7]])
RHO_MEAN = np.array([3750.0, 3125.0, 2750.0, 3500.0])   # sum_i rho_i c_i [kg/m^3]
NAMES = ["a1_rho2500", "a1.5_rho2500", "a1.5_rho5000"]


def species_result(coefficients=None, s: np.ndarray | None = None,
                   diameters: np.ndarray = DIAMETERS) -> ChuteResult:
    """A chute result of the three species on 4 cells, built as the chute builds one."""
    law = SizeDensityLaw(diameters, DENSITIES, coefficients)
    classes = SizeClasses(DIAMETERS, PHI.mean(axis=1), None)
    return ChuteResult(classes=classes, phi=PHI.copy(),
                       grid=chute_grid(PHI.shape[1], GAMMA, chute_profile("linear")),
                       parameters={"Gamma": GAMMA, "profile": "linear"}, s=s,
                       species_law=law)


@pytest.fixture
def result() -> ChuteResult:
    return species_result()


def test_species_names_carry_the_density(result: ChuteResult) -> None:
    assert result.class_names == NAMES
    assert len(set(result.class_names)) == 3
    assert class_name(1.5e-3, "m", 2500.0) == "1.5mm_rho2500"
    # size-only names as before
    assert class_name(1.5e-3, "m") == "1.5mm" and class_name(0.75, "delta") == "a0.75"
    np.testing.assert_array_equal(result.densities, DENSITIES)


def test_mass_fractions_and_mean_density_by_hand(result: ChuteResult) -> None:
    # measured: 0 from the hand values
    np.testing.assert_allclose(result.mass_fractions, MASS, rtol=0, atol=1e-15)
    data = result.cell_data()
    for i, name in enumerate(NAMES):
        # measured: 0 from the hand values
        np.testing.assert_allclose(data[f"m_{name}"], MASS[i], rtol=0, atol=1e-15)
    # measured: 0 from the hand values (sums of exact products)
    np.testing.assert_allclose(data["rho_mean_kg_m3"], RHO_MEAN, rtol=1e-15, atol=0)


def test_a_size_only_result_has_no_mass_fractions() -> None:
    classes = SizeClasses(np.array([1.0, 2.0]), np.array([0.5, 0.5]), None)
    phi = np.array([[0.4, 0.6], [0.6, 0.4]])
    plain = ChuteResult(classes=classes, phi=phi, grid=chute_grid(2, GAMMA,
                                                                  chute_profile("linear")),
                        parameters={}, s=np.zeros((2, 2)))
    assert plain.class_names == ["a1", "a2"] and plain.densities is None
    assert not any(k.startswith("m_") or k.startswith("rho_") for k in plain.cell_data())
    with pytest.raises(ValueError, match="a size-only result has no densities"):
        plain.mass_fractions


def test_a_law_that_is_not_the_classes_is_refused() -> None:
    with pytest.raises(ValueError, match="species_law's diameters"):
        species_result(diameters=np.array([1.0, 1.5, 2.0]))
    with pytest.raises(ValueError, match="s must be None"):
        species_result(s=np.zeros((3, 3)))


def test_percolation_velocity_is_the_law_s(result: ChuteResult) -> None:
    law = result.species_law
    z = result.z
    expect = law.velocities(PHI, GAMMA * chute_profile("linear").shear(z))
    # measured: 0 apart (the same products)
    np.testing.assert_allclose(result.percolation_velocity(), expect, rtol=0, atol=1e-15)
    # sum_i w_i c_i = 0 (S antisymmetric); measured: at most 2.1e-17
    np.testing.assert_allclose((expect * PHI).sum(axis=0), 0.0, rtol=0, atol=1e-14)
    assert np.abs(expect).max() > 0.1            # measured: 1.65: the law acts


@pytest.mark.parametrize("coefficients", [Duan2021(), LogRatioSuperposition(0.3, 0.1)],
                         ids=["Duan2021", "LogRatioSuperposition"])
def test_a_saved_species_result_round_trips(coefficients, tmp_path: Path) -> None:
    result = species_result(coefficients)
    path = save_result(result, tmp_path / "species")
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["species_coefficients"]["name"] == type(coefficients).__name__
    back = load_result(path)
    assert type(back) is ChuteResult and back.s is None
    np.testing.assert_array_equal(back.phi, result.phi)
    np.testing.assert_array_equal(back.densities, DENSITIES)
    np.testing.assert_array_equal(back.classes.diameters, DIAMETERS)
    assert back.species_law.coefficients == coefficients
    assert back.class_names == NAMES
    # measured: 0 apart (the same law rebuilt from the same numbers)
    np.testing.assert_allclose(back.percolation_velocity(), result.percolation_velocity(),
                               rtol=0, atol=1e-15)


@dataclass(frozen=True)
class _Constant:
    """Pair coefficients no saved file knows: A = 0.1, B = 0."""

    size_range: ClassVar[tuple[float, float]] = (1.0, 2.0)
    density_range: ClassVar[tuple[float, float]] = (0.5, 4.0)

    def __call__(self, size_ratio, density_ratio):
        a = np.full(np.shape(size_ratio), 0.1)
        return a, np.zeros_like(a)


def test_unknown_coefficients_are_refused_before_anything_is_written(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"_Constant.*rebuilds only \['Duan2021', "
                                         r"'LogRatioSuperposition'\]"):
        save_result(species_result(_Constant()), tmp_path / "custom")
    assert list(tmp_path.iterdir()) == []


def _tampered(source: Path, target: Path, **changes) -> Path:
    with np.load(source) as data:
        arrays = dict(data)
    meta = json.loads(str(arrays["meta_json"]))
    for name, value in changes.items():
        if name in meta:
            meta[name] = value
        else:
            arrays[name] = value
    arrays["meta_json"] = np.array(json.dumps(meta))
    np.savez(target, **arrays)
    return target


def test_a_tampered_species_file_names_the_field(result: ChuteResult, tmp_path: Path) -> None:
    path = save_result(result, tmp_path / "species")
    cases = [("densities", dict(densities=-DENSITIES), "must be > 0"),
             # species 1 and 2 then share diameter 1.5 and density 5000
             ("densities", dict(densities=np.array([2500.0, 5000.0, 5000.0])),
              r"pairs distinct, got \(1.5, 5000.0\) twice"),
             ('meta_json["species_coefficients"]',
              dict(species_coefficients={"name": "Unknown", "fields": {}}),
              "unknown coefficients 'Unknown'")]
    for k, (field, change, says) in enumerate(cases):
        with pytest.raises(ResultFileError, match=says) as err:
            load_result(_tampered(path, tmp_path / f"bad{k}.npz", **change))
        assert err.value.field == field and field in str(err.value)


def test_csv_and_vtu_carry_the_mass_fractions(result: ChuteResult, tmp_path: Path) -> None:
    table = write_chute_csv(result, tmp_path / "profile")
    header = table.read_text().splitlines()[0].split(",")
    assert header[-3:] == [f"m_{n}" for n in NAMES]
    # measured: at most 3.3e-11 (10 significant digits written)
    np.testing.assert_allclose(np.loadtxt(table, delimiter=",", skiprows=1)[:, -3:], MASS.T,
                               rtol=0, atol=1e-10)
    (file,) = vtu.export_result(result, tmp_path / "profile")
    grid = pv.read(file)
    masses = np.array([grid.cell_data[f"m_{n}"] for n in NAMES])
    # measured: 0 from 1
    np.testing.assert_allclose(masses.sum(axis=0), 1.0, rtol=0, atol=1e-12)
    # measured: 0 from the hand values
    np.testing.assert_allclose(masses, MASS, rtol=0, atol=1e-12)
    assert "rho_mean_kg_m3" in grid.cell_data
