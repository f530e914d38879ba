"""Saved results that refuse to lie: ``load_result`` checks every field of a file against the
format before it builds a result, and refuses a bad one with a ``ValueError`` naming the file,
the field and what was expected (never numpy's advice to load with ``allow_pickle``); every
file ``save_result`` writes, and the first release's layout, loads back unchanged."""

from __future__ import annotations

import json
import re
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from fipy_seg.geometries import chute, cone, heap
from fipy_seg.physics.closures import ShearDiffusion, TabulatedB
from fipy_seg.physics.percolation import PercolationWarning
from fipy_seg.physics.sizes import bin_distribution, lognormal
from fipy_seg.results.result import BoundsWarning, Result, mixture_diagnostics
from fipy_seg.results.storage import (CONCENTRATION_TOLERANCE, RECORDED_ERROR_LIMIT,
                                      ResultFileError, load_result, save_result)

MIXTURE = ([1e-3, 2e-3, 3e-3], [1 / 3] * 3)
HEAP = dict(L=0.4, delta=0.01, q=5e-4, D=1.4e-6, grading="uniform")
DEM_B = TabulatedB([0.26, 0.41, 0.66], [0.091, 0.063, 0.039])    # docs/dem.md
Arrays = dict[str, np.ndarray]


@pytest.fixture(scope="module")
def results() -> dict[str, Result]:
    """One small result of every layout the loader must take (each solves in ~0.05 s): a
    steady heap, a heap with closures that vary (a segregation factor and D per cell), a
    heap transient with its bed and history, a cone, a chute with a history, and a chute of
    binned classes (with bin edges)."""
    with warnings.catch_warnings():
        # most cells lie outside the DEM table's I: B is clamped there (tested elsewhere)
        warnings.simplefilter("ignore", PercolationWarning)
        closures = heap.solve_steady(*MIXTURE, **{**HEAP, "D": None}, nx=20, nz=6,
                                     diffusion=ShearDiffusion(), segregation=DEM_B)
    return {
        "heap": heap.solve_steady(*MIXTURE, **HEAP, nx=20, nz=6),
        "closures": closures,
        "bed": heap.solve_transient(*MIXTURE, **HEAP, t_end=0.2, nx=10, nz=4,
                                    output_every=0.1, record=True, progress=False),
        "cone": cone.solve_steady(*MIXTURE, R=0.5, r_feed=0.03, delta=0.01, Q=8.7e-4,
                                  D=1.4e-6, nr=20, nz=6, grading="uniform"),
        "chute": chute.solve_periodic([1.0, 2.0], [0.5, 0.5], Gamma=10.0, cells=16,
                                      t_end=0.01, steady_tol=None, record=True,
                                      progress=False),
        "bins": chute.solve_steady(bin_distribution(lognormal(), 5, 0.5, 2.0), Gamma=5.0,
                                   cells=20),
    }


@pytest.fixture(scope="module")
def saved(results: dict[str, Result], tmp_path_factory: pytest.TempPathFactory
          ) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("saved")
    return {name: save_result(r, folder / name) for name, r in results.items()}


def _arrays(path: Path) -> Arrays:
    with np.load(path) as data:
        return dict(data)


def _rewrite(source: Path, target: Path, change: Callable[[Arrays], object]) -> Path:
    """``source`` with ``change`` applied to its arrays, written to ``target`` by numpy (as a
    user editing a saved file would)."""
    arrays = _arrays(source)
    change(arrays)
    np.savez(target, **arrays)
    return target


def _meta(**entries: object) -> Callable[[Arrays], None]:
    """A change that sets entries of the JSON header."""
    def change(arrays: Arrays) -> None:
        meta = json.loads(str(arrays["meta_json"]))
        meta.update(entries)
        arrays["meta_json"] = np.array(json.dumps(meta))
    return change


def _set(name: str, value: Callable[[np.ndarray], np.ndarray]) -> Callable[[Arrays], None]:
    """A change that replaces one array by ``value(old)``."""
    def change(arrays: Arrays) -> None:
        arrays[name] = value(arrays[name])
    return change


def _poke(index: tuple[int, ...], value: float) -> Callable[[np.ndarray], np.ndarray]:
    def new(old: np.ndarray) -> np.ndarray:
        out = old.astype(float).copy()
        out[index] = value
        return out
    return new


def _negative_phi(arrays: Arrays) -> None:
    # one class negative in one cell, another raised so that the sum still is 1: only the
    # range check can find it
    phi = arrays["phi"].copy()
    phi[0, 0, 0] -= 0.5
    phi[1, 0, 0] += 0.5
    arrays["phi"] = phi


def _repeat_diameter(a: np.ndarray) -> np.ndarray:
    return np.array([a[0], a[0], a[2]])


# (source, change, field the message must name, what it must say was expected)
CORRUPTIONS = {
    "format 99": ("heap", _meta(format=99), 'meta_json["format"]',
                  r"99 is not a format this version reads; expected one of 1 \(.*2 \("),
    "format abc": ("heap", _meta(format="abc"), 'meta_json["format"]', "'abc' is not a format"),
    "format true": ("heap", _meta(format=True), 'meta_json["format"]', "True is not a format"),
    "NaN fraction": ("heap", _set("fractions", _poke((0,), np.nan)), "fractions",
                     "non-finite values .* expected finite numbers"),
    "fractions summing to 2": ("heap", _set("fractions", lambda f: 2 * f), "fractions",
                               "must sum to 1 over the classes within 1e-09, got 2$"),
    "negative diameter": ("heap", _set("diameters", _poke((0,), -1e-3)), "diameters",
                          "must be > 0"),
    "repeated diameter": ("heap", _set("diameters", _repeat_diameter), "diameters",
                          "must be distinct"),
    "phi doubled": ("heap", _set("phi", lambda p: 2 * p), "phi", r"must lie in \[0, 1\]"),
    "phi negative": ("heap", _negative_phi, "phi", r"must lie in \[0, 1\] within 1e-09"),
    "phi sum off by 1e-8": ("heap", _set("phi", lambda p: p * (1 + 1e-8)), "phi",
                            "must sum to 1 over the classes in every cell within 1e-09"),
    "phi of strings": ("heap", _set("phi", lambda p: p.astype(str)), "phi",
                       "must hold real numbers"),
    "phi of the wrong shape": ("heap", _set("phi", lambda p: p[:, :, :-1]), "phi",
                               r"must have shape \(3, 6, 20\)"),
    "symmetric S": ("heap", _set("s", np.abs), "s", "must be antisymmetric"),
    "NaN velocity": ("heap", _set("grid_velocity", _poke((0, 3), np.nan)), "grid_velocity",
                     "non-finite values"),
    "inf shear": ("heap", _set("grid_shear", _poke((2,), np.inf)), "grid_shear",
                  "non-finite values"),
    "NaN length": ("heap", _set("grid_length", lambda v: np.array(np.nan)), "grid_length",
                   "non-finite values"),
    "length not the last edge": ("heap", _set("grid_length", lambda v: 2 * v), "grid_length",
                                 "must equal the last cell edge along the layer"),
    "inverted cells": ("heap", _set("grid_edges_1", lambda e: e[::-1]), "grid_edges_1",
                       "strictly increasing"),
    "a grid of another kind": ("heap", _set("grid_kind", lambda k: np.array("cone")),
                               "grid_kind", "must be the result's kind 'heap'"),
    "a cone reaching past the axis": ("cone", _set("grid_edges_0", lambda e: e - 0.1),
                                      "grid_edges_0", "must start at r >= 0"),
    "negative deposition rate": ("heap", _meta(deposition_rate=-1.0),
                                 'meta_json["deposition_rate"]', "must be a finite number >= 0"),
    "a segregation factor per column": ("closures", _set("segregation_factor",
                                                         lambda b: b[:20]),
                                        "segregation_factor", r"must have shape \(120,\)"),
    "a NaN segregation factor": ("closures", _set("segregation_factor", _poke((7,), np.nan)),
                                 "segregation_factor", "non-finite values"),
    "a negative segregation factor": ("closures", _set("segregation_factor",
                                                       _poke((7,), -0.01)),
                                      "segregation_factor", "must be >= 0, got -0.01 at cell 7"),
    "a negative D": ("closures", _set("diffusivity", _poke((3,), -1e-7)), "diffusivity",
                     "must be >= 0"),
    "an infinite D": ("closures", _set("diffusivity", _poke((3,), np.inf)), "diffusivity",
                      "non-finite values"),
    "bed_phi of the wrong shape": ("bed", _set("bed_phi", lambda p: p[:, :, :-1]), "bed_phi",
                                   r"must have shape \(3, 2, 10\)"),
    "bed_phi summing to 2": ("bed", _set("bed_phi", lambda p: 2 * p), "bed_phi",
                             r"must (lie in \[0, 1\]|sum to 1)"),
    "negative bed thickness": ("bed", _set("bed_thickness", _poke((0, 0), -1e-4)),
                               "bed_thickness", "must be >= 0"),
    "decreasing bed_time": ("bed", _set("bed_time", lambda t: t[::-1]), "bed_time",
                            "must be non-decreasing"),
    "bed elsewhere than the grid": ("bed", _set("bed_along", lambda x: x + 0.01), "bed_along",
                                    "must be the grid's column centres"),
    "bed of another length": ("bed", _meta(bed_length=1.0), 'meta_json["bed_length"]',
                              "must be the grid's length"),
    "history not summing to 1": ("chute", _set("history", lambda h: 0.9 * h), "history",
                                 "must sum to 1"),
    "history of the wrong shape": ("chute", _set("history", lambda h: h[:, :, :-1]), "history",
                                   r"must have shape \(frames >= 1, 2, 16\)"),
    "decreasing history_axis": ("chute", _set("history_axis", lambda t: t[::-1]),
                                "history_axis", "must be non-decreasing"),
    "bin edges one short": ("bins", _set("edges", lambda e: e[:-1]), "edges",
                            r"must have shape \(6,\)"),
    "decreasing bin edges": ("bins", _set("edges", lambda e: e[::-1]), "edges",
                             "strictly increasing"),
    "unknown kind": ("heap", _meta(kind="table"), 'meta_json["kind"]', "unknown kind 'table'"),
    "a kind that is a list": ("heap", _meta(kind=["heap"]), 'meta_json["kind"]',
                              r"unknown kind \['heap'\]"),
    "a rate of 400 digits": ("heap", _meta(deposition_rate=10**400),
                             'meta_json["deposition_rate"]', "must be a finite number"),
    "parameters not a mapping": ("heap", _meta(parameters=[1, 2]), 'meta_json["parameters"]',
                                 "must be a JSON object"),
    "a header that is no JSON": ("heap", _set("meta_json", lambda m: np.array("{kind: heap")),
                                 "meta_json", "must be JSON"),
    "a header that is a list": ("heap", _set("meta_json", lambda m: np.array("[1, 2]")),
                                "meta_json", "must be a JSON object"),
}


@pytest.mark.parametrize("case", list(CORRUPTIONS))
def test_a_corrupted_field_is_refused_naming_the_file_and_the_field(
        case: str, saved: dict[str, Path], tmp_path: Path) -> None:
    """Each kind of invalid file (one field of a valid file changed) gives a ValueError whose
    message names the file, then the field, then what was expected; ``field`` says it too."""
    source, change, field, expected = CORRUPTIONS[case]
    bad = _rewrite(saved[source], tmp_path / "bad.npz", change)
    pattern = re.escape(str(bad)) + ".*" + re.escape(field) + ".*" + expected
    with pytest.raises(ResultFileError, match=pattern) as err:
        load_result(bad)
    assert isinstance(err.value, ValueError) and err.value.field == field
    assert err.value.path == bad and "allow_pickle" not in str(err.value)


@pytest.mark.parametrize("source, key", [
    ("heap", "meta_json"), ("heap", "phi"), ("heap", "diameters"), ("heap", "fractions"),
    ("heap", "grid_kind"), ("heap", "grid_edges_1"), ("heap", "grid_velocity"),
    ("heap", "grid_shear"), ("bed", "bed_thickness"), ("bed", "bed_along"),
    ("chute", "history"), ("chute", "history_axis")])
def test_a_missing_array_is_named(source: str, key: str, saved: dict[str, Path],
                                  tmp_path: Path) -> None:
    """An NPZ without one of the arrays its layout needs says which one (not a bare
    KeyError). A history without its axis (and the reverse) and a bed without one of its
    arrays are incomplete too."""
    bad = _rewrite(saved[source], tmp_path / "bad.npz", lambda arrays: arrays.pop(key))
    with pytest.raises(ResultFileError, match=re.escape(str(bad)) + f".*missing array '{key}'"):
        load_result(bad)


def _flip_a_byte_of_phi(path: Path) -> bytes:
    # a bit flipped inside the stored phi: only the zip's CRC can tell
    data = bytearray(path.read_bytes())
    start = bytes(data).find(_arrays(path)["phi"].tobytes()[:64])
    data[start + 10] ^= 0xFF
    return bytes(data)


def _zip(members: dict[str, bytes]) -> bytes:
    import io

    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as z:
        for name, content in members.items():
            z.writestr(name, content)
    return buffer.getvalue()


def _npy() -> bytes:
    import io

    buffer = io.BytesIO()
    np.save(buffer, np.ones(3))
    return buffer.getvalue()


def _pickled(path: Path) -> bytes:
    # an object array (pickled by np.savez): loading it would unpickle, which can run code
    import io

    arrays = _arrays(path)
    arrays["phi"] = np.array([{"not": "numbers"}], dtype=object)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


UNREADABLE: dict[str, Callable[[Path], bytes]] = {
    "random bytes": lambda good: np.random.default_rng(1).bytes(512),
    "empty": lambda good: b"",
    "truncated": lambda good: good.read_bytes()[: len(good.read_bytes()) // 2],
    "cut at the end": lambda good: good.read_bytes()[:-10],
    "a flipped byte": _flip_a_byte_of_phi,
    "a .npy array": lambda good: _npy(),
    "pickled objects": _pickled,
    "a member that is no .npy": lambda good: _zip({"meta_json.npy": b"hello"}),
}


@pytest.mark.parametrize("case", list(UNREADABLE))
def test_a_file_that_is_no_readable_npz_is_refused_by_name(case: str, saved: dict[str, Path],
                                                           tmp_path: Path) -> None:
    """Random bytes, an empty or truncated file, a damaged member, a bare .npy and pickled
    objects each give a ValueError naming the file; none repeats numpy's advice to load with
    ``allow_pickle`` (unsafe for a file from elsewhere)."""
    bad = tmp_path / "bad.npz"
    bad.write_bytes(UNREADABLE[case](saved["heap"]))
    with pytest.raises(ResultFileError, match=re.escape(str(bad)) + ": not a readable NPZ") \
            as err:
        load_result(bad)
    assert "allow_pickle" not in str(err.value) and err.value.field is None
    assert err.value.__cause__ is None and err.value.__suppress_context__


def test_an_empty_archive_says_what_is_missing(tmp_path: Path) -> None:
    """A valid but empty NPZ is a readable file without a header: the header is named."""
    bad = tmp_path / "empty.npz"
    np.savez(bad)
    with pytest.raises(ResultFileError, match=re.escape(str(bad)) + ".*missing array "
                                              "'meta_json'"):
        load_result(bad)


@pytest.mark.parametrize("name", ["heap", "closures", "bed", "cone", "chute", "bins"])
def test_every_saved_result_round_trips_exactly(name: str, results: dict[str, Result],
                                                saved: dict[str, Path],
                                                tmp_path: Path) -> None:
    """The checks reject nothing save_result writes: each result loads back with every array
    equal, and saving the loaded result writes the same arrays again."""
    result, back = results[name], load_result(saved[name])
    assert type(back) is type(result)
    for attr in ("phi", "s", "history", "history_axis"):
        if getattr(result, attr) is None:
            assert getattr(back, attr) is None
        else:
            np.testing.assert_array_equal(getattr(back, attr), getattr(result, attr))
    for attr in ("diameters", "fractions", "edges"):
        if getattr(result.classes, attr) is None:
            assert getattr(back.classes, attr) is None
        else:
            np.testing.assert_array_equal(getattr(back.classes, attr),
                                          getattr(result.classes, attr))
    assert back.grid.kind == result.grid.kind and back.grid.length == result.grid.length
    for e_back, e in zip(back.grid.edges, result.grid.edges, strict=True):
        np.testing.assert_array_equal(e_back, e)
    np.testing.assert_array_equal(back.grid.velocity, result.grid.velocity)
    np.testing.assert_array_equal(back.grid.shear, result.grid.shear)
    assert back.parameters == json.loads(json.dumps(result.parameters, default=repr))
    assert back.history_name == result.history_name
    if name in ("heap", "closures", "bed", "cone"):
        assert back.deposition_rate == result.deposition_rate
        for attr in result.CELL_CLOSURES:
            if getattr(result, attr) is None:
                assert getattr(back, attr) is None
            else:
                np.testing.assert_array_equal(getattr(back, attr), getattr(result, attr))
        assert (back.bed is None) == (result.bed is None)
        if result.bed is not None:
            for k in ("along", "time", "height", "thickness", "phi"):
                np.testing.assert_array_equal(getattr(back.bed, k), getattr(result.bed, k))
            assert back.bed.length == result.bed.length
    first, again = _arrays(saved[name]), _arrays(save_result(back, tmp_path / "again"))
    assert sorted(first) == sorted(again)
    for key in first:
        np.testing.assert_array_equal(again[key], first[key], err_msg=key)


def test_a_bed_column_where_nothing_was_laid_loads(saved: dict[str, Path],
                                                   tmp_path: Path) -> None:
    """The bed of a column that received nothing has zero thickness and all fractions 0
    (what the solvers write for it): that is no sum error."""
    def empty_first_column(arrays: Arrays) -> None:
        arrays["bed_thickness"] = arrays["bed_thickness"].copy()
        arrays["bed_thickness"][:, 0] = 0.0
        arrays["bed_phi"] = arrays["bed_phi"].copy()
        arrays["bed_phi"][:, :, 0] = 0.0

    path = _rewrite(saved["bed"], tmp_path / "empty_column.npz", empty_first_column)
    assert load_result(path).bed.phi[:, :, 0].sum() == 0.0


def _off_by(result: Result, error: float) -> Result:
    """The result with its phi's sums off by ``error`` in one cell and diagnostics saying so,
    as a solve that warned would return it."""
    phi = result.phi.copy()
    phi[:, 0, 0] *= 1 + error
    with pytest.warns(BoundsWarning):
        diagnostics = {**result.diagnostics, **mixture_diagnostics(phi)}
    return type(result)(classes=result.classes, phi=phi, grid=result.grid,
                        parameters=result.parameters, diagnostics=diagnostics,
                        versions=result.versions, s=result.s,
                        deposition_rate=result.deposition_rate)


def test_a_result_that_warned_loads_to_the_error_it_records(results: dict[str, Result],
                                                            tmp_path: Path) -> None:
    """Sums within 1e-9 of 1 is what the solvers guarantee; a result kept after its
    BoundsWarning (FiPy's sweeps drift by 2e-9) records its error and loads, held to it. The
    same field with diagnostics that say it is bounded is refused, and no record widens the
    tolerance beyond 1e-6."""
    warned = _off_by(results["heap"], 3e-9)
    path = save_result(warned, tmp_path / "warned")
    np.testing.assert_array_equal(load_result(path).phi, warned.phi)
    assert CONCENTRATION_TOLERANCE < 3e-9 < RECORDED_ERROR_LIMIT
    honest = _meta(diagnostics=results["heap"].diagnostics)
    lying = _rewrite(path, tmp_path / "lying.npz", honest)
    with pytest.raises(ResultFileError, match=re.escape(str(lying)) + ".*phi must sum to 1"):
        load_result(lying)
    far = save_result(_off_by(results["heap"], 1e-4), tmp_path / "far")
    with pytest.raises(ResultFileError, match=re.escape(str(far)) + ".*phi must sum to 1 .* "
                                              "within 1e-06"):
        load_result(far)


def _first_format_chute(path: Path, gamma: float) -> Path:
    """A chute as the first release saved it: cell centres z, no grid, no format."""
    z = -1.0 + (np.arange(8) + 0.5) / 8
    meta = {"kind": "chute", "parameters": {"Gamma": gamma, "profile": "linear"},
            "diagnostics": {"max_sum_error": 0.0, "min_concentration": 0.25},
            "versions": {"fipy_seg": "0.1.0"}, "history_name": ""}
    np.savez(path, z=z, phi=np.full((2, 8), 0.5), diameters=[1, 2], fractions=[0.5, 0.5],
             s=np.array([[0.0, 0.1], [-0.1, 0.0]]), meta_json=np.array(json.dumps(meta)))
    return path


def test_the_first_format_still_loads_and_is_checked(tmp_path: Path) -> None:
    """A file of the first layout (integer diameters, no grid) gets its grid rebuilt; a
    parameter that makes that grid non-finite is refused, naming the parameters."""
    back = load_result(_first_format_chute(tmp_path / "old.npz", 10.0))
    np.testing.assert_allclose(back.z, -1.0 + (np.arange(8) + 0.5) / 8)
    assert back.grid.shear.max() > 0
    bad = _first_format_chute(tmp_path / "old_nan.npz", float("nan"))
    with pytest.raises(ResultFileError, match=re.escape(str(bad)) + r'.*meta_json\["parameters'
                                              r'"\] must give a finite velocity and shear'):
        load_result(bad)


def test_a_missing_file_is_file_not_found(tmp_path: Path) -> None:
    """No file is not a bad file: FileNotFoundError, as open() would say."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(FileNotFoundError, match="missing.npz"):
            load_result(tmp_path / "missing.npz")


def test_the_error_survives_a_trip_between_processes(saved: dict[str, Path],
                                                     tmp_path: Path) -> None:
    """A sweep's worker hands errors back pickled: the refusal arrives whole, file and field
    included."""
    import pickle

    bad = _rewrite(saved["heap"], tmp_path / "bad.npz", _set("grid_shear", _poke((0,), np.nan)))
    with pytest.raises(ResultFileError) as err:
        load_result(bad)
    back = pickle.loads(pickle.dumps(err.value))
    assert type(back) is ResultFileError and str(back) == str(err.value)
    assert (back.path, back.field) == (bad, "grid_shear")


def test_a_reloaded_result_keeps_its_percolation_velocities(results: dict[str, Result],
                                                             saved: dict[str, Path],
                                                             tmp_path: Path) -> None:
    """A heap whose B(I) and D vary: the reloaded result gives the w_p and D of the one saved
    (equal: the same arrays), D = C gammadot dbar_feed^2 at the cell centres against the
    closed-form shear rate (measured 0 apart), and b varies within the table's B (0.039 to
    0.091: measured 0.0394 to 0.091, clamped where I is below the table). A file saved before
    the closures' arrays were kept loads with b = 1 and no D (the paper's closures: its w_p is
    then that of its S)."""
    from fipy_seg.physics.kinematics import heap_shear_rate

    result, back = results["closures"], load_result(saved["closures"])
    np.testing.assert_array_equal(back.percolation_velocity(), result.percolation_velocity())
    np.testing.assert_array_equal(back.cell_data()["D_m2_s"], result.cell_data()["D_m2_s"])
    X, Z = np.meshgrid(result.x, result.z)
    gd = heap_shear_rate(X, Z, HEAP["q"], HEAP["L"], HEAP["delta"]).ravel()
    np.testing.assert_allclose(back.diffusivity, 0.042 * gd * 2e-3**2, rtol=1e-15, atol=0)
    assert 0.039 <= back.segregation_factor.min() < 0.045
    assert back.segregation_factor.max() == pytest.approx(0.091, rel=1e-15)

    def before(arrays: Arrays) -> None:
        for name in result.CELL_CLOSURES:
            del arrays[name]

    old = load_result(_rewrite(saved["closures"], tmp_path / "old.npz", before))
    assert old.segregation_factor is None and old.diffusivity is None
    assert "D_m2_s" not in old.cell_data()
    np.testing.assert_array_equal(old.percolation_shear, old.grid.shear)
