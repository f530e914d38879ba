"""Each case script runs at its QUICK settings and writes its numbers, figures and ParaView
files; the case command line checks names, values and ranges before anything runs, speaks
the case's names and units, explains warnings in plain words and pins BLAS to one thread."""

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import pyvista as pv

from fipy_seg.apps.casekit import sieve_classes, write_layer_outputs
from fipy_seg.apps.cases import (load_case, parameter_table, run_case, run_cases,
                                  warning_meaning)

CASES = Path(__file__).resolve().parents[1] / "cases"

EXPECT = {
    "chute_fig3": ["fig3.png", "fig3.vtu", "fig3.csv"],
    "chute_fig4": ["fig4.png"],
    "chute_fig5": ["fig5.png"],
    "chute_fig6": ["fig6.png", "lognormal.vtu"],
    "chute_lognormal": ["profile.png", "profile.vtu"],
    "heap_tridisperse": ["heap_deposit.png", "heap_fields.png", "heap_bed.png", "heap.vtu",
                         "heap_layer_x10.vtu", "heap_bed.vtu", "heap_lab.vtu"],
    "heap_bidisperse_fan2014": ["case1_deposit.png", "case2.vtu"],
    "cone_tridisperse": ["cone_deposit.png", "cone.vtu", "cone_bed3d.vtu", "cone_layer3d.vtu"],
    "cone_polydisperse": ["cone_fields.png", "cone_bed3d.vtu", "cone_deposit_sizes.png"],
    "heap_lognormal": ["heap_deposit.png", "heap_deposit_sizes.png", "heap_deposit.csv",
                       "heap_bed.vtu"],
    "heap_feed_switch": ["heap_bed.png", "heap.npz", "heap_bed.vtu", "heap_lab.vtu"],
    "heap_interrupted_feed": ["heap_bed.png", "heap.npz", "heap_bed.vtu"],
    "heap_closures": ["steady_closures.png", "feed_stop_closures.png", "steady_study.npz",
                      "feed_stop_paper_bed.vtu"],
    "cone_closures": ["steady_closures.png", "feed_stop_closures.png", "steady_study.npz",
                      "feed_stop_paper_bed3d.vtu", "steady_paper_deposit.csv"],
    "cone_drifting_feed": ["cone_bed.png", "cone.npz", "cone_bed3d.vtu"],
    "cone_table1": ["table1_deposit_sizes.png", "gamma/cone.npz", "lognormal/cone_deposit.csv",
                    "exponential/cone_deposit.csv"],
    "heap_density_line": ["deposit_by_feed.png", "on_line.npz", "below_0.2_deposit.png",
                          "above_0.2_deposit_sizes.png", "on_line_deposit.csv",
                          "below_0.2_bed.vtu", "above_0.2_lab.vtu"],
    "cone_density_blend": ["cone_deposit_mass.png", "cone_deposit.png", "cone.npz", "cone.vtu",
                           "cone_deposit.csv", "cone_bed.vtu", "cone_bed3d.vtu",
                           "cone_layer3d.vtu"],
}

HEAVY = {
    "heap_lognormal": ["heap.vtu"],
    "cone_polydisperse": ["cone.vtu"],
    "heap_feed_switch": ["heap.vtu", "heap_series*"],
    "heap_interrupted_feed": ["heap.vtu", "heap_series*"],
    "cone_drifting_feed": ["cone.vtu", "cone_series*"],
    "cone_table1": ["**/*.vtu", "*/cone_deposit.png"],
}
"""What the main job's heavy cases leave to ``--set paraview=all`` (or ``figures=True``): the
result's VTU with every class, a transient's time series, each Table 1 distribution's own
ParaView files and figures."""


@pytest.mark.parametrize("name", sorted(EXPECT))
def test_case_runs_quick_and_writes_its_files(tmp_path, name):
    record = run_case(load_case(CASES / f"{name}.py"), ["--quick", "--out", str(tmp_path)],
                      echo=False)
    for file in EXPECT[name]:
        path = tmp_path / file
        assert path.stat().st_size > (10_000 if file.endswith(".png") else 500), file
    for pattern in HEAVY.get(name, []):
        assert not list(tmp_path.glob(pattern)), pattern
    for vtu in tmp_path.glob("**/*.vtu"):
        grid = pv.read(vtu)
        assert grid.n_cells > 0 and any(n.startswith("c_") for n in grid.cell_data)
    for npz in tmp_path.glob("**/*.npz"):
        with np.load(npz) as data:
            np.testing.assert_allclose(data["phi"].sum(axis=0), 1.0, atol=1e-10)
        # its figure's title names the case that wrote it (figures 4, 5: a sweep's points)
        writer = "chute_lognormal" if "sweep" in npz.relative_to(tmp_path).parts else name
        title = json.loads(npz.with_suffix(".json").read_text())["parameters"]["figure_title"]
        assert title.startswith(writer), title
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["case"] == name and saved["wall_time_s"] > 0
    assert set(EXPECT[name]) <= set(saved["files"])
    assert json.loads(json.dumps(record["parameters"])) == saved["parameters"]
    assert not list(tmp_path.glob("**/*.part")) and not list(tmp_path.glob("**/*.partial"))


def _switched_feed(series: Path | None = None):
    """A heap fed fine-rich then coarse-rich (the heap_feed_switch case on a 12 x 4 grid,
    2 s of flow), with a bed layer and a frame every 0.5 s."""
    from fipy_seg import heap

    def feed(t):
        return [0.6, 0.3, 0.1] if t < 1.0 else [0.1, 0.3, 0.6]

    return heap.solve_transient([1e-3, 2e-3, 3e-3], feed, L=0.467, delta=0.01, q=5.2e-4,
                                D=1.4e-6, t_end=2.0, nx=12, nz=4, grading="uniform",
                                breakpoints=(1.0,), output_every=0.5, record=True,
                                series=series, progress=False)


def test_a_time_series_is_written_once_and_only_when_asked(tmp_path):
    """The issue: heap_feed_switch wrote its series twice (heap_NNNN.vtu beside
    heap_series_NNNN.vtu) and the main job 272 MB. paraview=views (that case's default)
    writes no frames: the history is in the NPZ (21 kB here, the frames 39 kB);
    paraview=all streams one series, each frame once, and the final state beside it
    (heap.vtu, as the last frame: docs/output.md)."""
    sizes = {}
    for paraview in ("views", "all"):
        out = tmp_path / paraview
        out.mkdir()
        series = out / "heap_series" if paraview == "all" else None
        write_layer_outputs(_switched_feed(series), out, "heap", paraview=paraview,
                            figures=False)
        sizes[paraview] = sum(p.stat().st_size for p in out.iterdir())
    frames = sorted((tmp_path / "all").glob("heap_series_*.vtu"))
    assert len(frames) == 5                                      # 0, 0.5 .. 2 s
    digests = {hashlib.sha256(p.read_bytes()).hexdigest() for p in frames}
    assert len(digests) == len(frames)
    assert not list((tmp_path / "all").glob("heap_0*.vtu"))
    assert not list((tmp_path / "views").glob("*series*"))
    assert not (tmp_path / "views" / "heap.vtu").exists()
    # measured: 45 kB against 94 kB
    assert sizes["views"] < 0.6 * sizes["all"]


def test_warnings_are_summarised_once_per_case_in_plain_words(tmp_path, capsys):
    """The issue: raw Python warnings, per case, for the figure-3 case too, and no word on
    whether the result is compromised. Now one line per kind of warning says what it means
    for the result; summary.json has the messages, counts and where they came from."""
    record = run_case(load_case(CASES / "chute_fig6.py"), ["--quick", "--out", str(tmp_path)])
    captured = capsys.readouterr()
    lines = captured.out.strip().splitlines()
    count = sum(w["count"] for w in record["warnings"])
    assert count == 12                            # 2 kinds for each of the 6 distributions
    assert f"{count} warnings" in lines[0] and "summary.json" in lines[0]
    assert captured.err == ""
    items = [line for line in lines if line.startswith("  - ")]
    assert len(items) == 2                        # fit range, non-monotonic: once each
    text = " ".join(captured.out.split())
    assert "solution is computed correctly" in text and "the solution stands" in text
    assert "Warning" not in text and ".py:" not in text
    assert all(w["category"] == "PercolationWarning" and w["count"] >= 1
               and w["source"].startswith("fipy_seg/") and w["meaning"]
               for w in record["warnings"])


OUTER_CASE = """
import warnings
from fipy_seg.apps.cases import Parameter, report_warnings
from fipy_seg.apps.sweep import run_sweep
PARAMETERS, QUICK = {}, {}
def run(out):
    warnings.warn("sizes beyond the percolation law's fit range", UserWarning)
    report = run_sweep(%r, {"k": [0, 1, 2]}, out / "sweep", executor="serial")
    report_warnings(report.warnings)
    return {"points": len(report.rows)}
"""

INNER_CASE = """
import warnings
from fipy_seg.apps.cases import Parameter
PARAMETERS, QUICK = {"k": Parameter(0)}, {}
def run(out, k):
    if k:
        warnings.warn("overflow encountered in exp", RuntimeWarning)
    return {"k": k}
"""


def test_warnings_of_a_sweep_inside_a_case_join_the_case_summary(tmp_path, capsys):
    """chute_fig4 and 5 sweep chute_lognormal point by point inside their run: each point
    keeps its own warnings, and the case's summary counts and explains them with its own,
    once; nothing is printed as a raw warning."""
    inner, outer = tmp_path / "inner.py", tmp_path / "outer.py"
    inner.write_text(INNER_CASE)
    outer.write_text(OUTER_CASE % str(inner))
    record = run_case(load_case(outer), ["--out", str(tmp_path / "out")])
    kinds = {w["category"]: w for w in record["warnings"]}
    assert set(kinds) == {"UserWarning", "RuntimeWarning"}
    assert kinds["RuntimeWarning"]["count"] == 2                 # points k = 1 and 2
    assert len(kinds["RuntimeWarning"]["points"]) == 2
    assert kinds["UserWarning"]["count"] == 1 and "points" not in kinds["UserWarning"]
    captured = capsys.readouterr()
    assert captured.err == "" and "3 warnings" in captured.out
    assert "unexpected RuntimeWarning: overflow encountered in exp" in captured.out
    points = [json.loads(p.read_text()) for p in (tmp_path / "out" / "sweep").glob(
        "*/summary.json")]
    assert sorted(sum(w["count"] for w in p["warnings"]) for p in points) == [0, 1, 1]


def test_an_unexpected_warning_says_so():
    meaning = warning_meaning("RuntimeWarning", "overflow encountered in exp; more")
    assert meaning.startswith("unexpected RuntimeWarning: overflow encountered in exp;")
    assert "before trusting the result" in meaning


def test_the_runs_use_one_blas_thread(tmp_path, monkeypatch):
    """OpenBLAS's second thread spins on the small LAPACK calls (heap_feed_switch ran 1.8x
    slower with two); a case runs with one unless OPENBLAS_NUM_THREADS says otherwise."""
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    case = tmp_path / "threads.py"
    case.write_text("from threadpoolctl import threadpool_info\n"
                    "PARAMETERS, QUICK = {}, {}\n"
                    "def run(out):\n"
                    "    return {'threads': [p['num_threads'] for p in threadpool_info()\n"
                    "                        if p['user_api'] == 'blas']}\n")
    record = run_case(load_case(case), ["--out", str(tmp_path / "out")], echo=False)
    assert record["summary"]["threads"] and set(record["summary"]["threads"]) == {1}


@pytest.mark.parametrize("case, override, message", [
    ("chute_fig3", "gama=3", "unknown parameter 'gama'"),
    ("chute_fig3", "Gamma=abc", "Gamma must be a number"),
    ("chute_fig3", "bins=2.5", "bins must be an integer"),
    ("chute_fig3", "constraint=volume", "constraint must be one of mass, flux"),
    ("heap_tridisperse", "diameters_mm=-1,2,3",
     "diameters_mm must be a list of numbers each in (0, 100] mm, got (-1, 2, 3) mm"),
    ("heap_tridisperse", "delta_m=1e9", "delta_m must be in (0, 0.5] m, got 1e+09 m"),
    ("heap_tridisperse", "feed=0.5,0.6,0.2", "feed must be a list summing to 1 (sum 1.3)"),
    ("heap_tridisperse", "bulk_density_kg_m3=1.5",
     "bulk_density_kg_m3 must be in [100, 20000] kg/m^3, got 1.5 kg/m^3"),
    ("cone_tridisperse", "D_m2_s=1.4", "D_m2_s must be in (0, 0.01] m^2/s"),
])
def test_case_rejects_bad_overrides_in_its_names_and_units(tmp_path, capsys, case, override,
                                                           message):
    module = load_case(CASES / f"{case}.py")
    with pytest.raises(SystemExit) as exc:
        run_case(module, ["--set", override, "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "summary.json").exists()


@pytest.mark.parametrize("case, overrides, message", [
    ("heap_tridisperse", ["feed=0.5,0.5"],
     "feed must have one fraction per class of diameters_mm (3), got 2"),
    ("heap_tridisperse", ["diameters_mm=1,1,2"], "diameters_mm must be distinct"),
    ("cone_tridisperse", ["feed_radius_m=0.6"], "feed_radius_m must be smaller than radius_m"),
    ("heap_lognormal", ["a_min_mm=5"], "a_max_mm must exceed a_min_mm"),
])
def test_checks_across_parameters_speak_the_case_names(tmp_path, case, overrides, message):
    args = ["--quick", "--out", str(tmp_path)]
    for item in overrides:
        args += ["--set", item]
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        run_case(load_case(CASES / f"{case}.py"), args, echo=False)


def test_every_default_and_quick_value_passes_its_own_checks():
    for path in sorted(CASES.glob("*.py")):
        if path.stem == "run_all":
            continue
        module = load_case(path)
        for name, p in module.PARAMETERS.items():
            p.check(name, p.default)
        for name, value in module.QUICK.items():
            module.PARAMETERS[name].check(name, value)


def test_parameter_names_are_one_per_meaning_across_geometries():
    heap, cone = (load_case(CASES / f"{c}_tridisperse.py").PARAMETERS for c in ("heap", "cone"))
    shared = ("diameters_mm", "feed", "psd", "feed_rate_kg_s", "bulk_density_kg_m3", "delta_m",
              "D_m2_s", "B", "k", "nz", "method", "t_end", "paraview")
    for name in shared:
        assert heap[name].help == cone[name].help and heap[name].unit == cone[name].unit, name
    assert {"width_m", "gap_m"} <= set(heap) and {"radius_m", "feed_radius_m"} <= set(cone)
    assert not {"R", "r_feed", "delta", "Q", "D", "bulk_density"} & (set(heap) | set(cone))


SIEVES = """# sieve analysis of a glass-bead sample
sieve_mm,retained,note
2.8,25,
1.0,10,smallest sieve
4.0,0,every grain passes
2.0,40,
1.4,25,
"""


def test_a_sieve_analysis_becomes_the_classes_computed_by_hand(tmp_path):
    path = tmp_path / "sieves.csv"
    path.write_text(SIEVES)
    classes = sieve_classes(path)
    # retained on 1.0, 1.4, 2.0, 2.8 mm: 10, 25, 40, 25 of 100 g; each class between its sieve
    # and the next larger one, at the midpoint
    np.testing.assert_allclose(classes.edges, [1e-3, 1.4e-3, 2e-3, 2.8e-3, 4e-3])
    np.testing.assert_allclose(classes.diameters, [1.2e-3, 1.7e-3, 2.4e-3, 3.4e-3])
    np.testing.assert_allclose(classes.fractions, [0.10, 0.25, 0.40, 0.25], atol=1e-15)


def test_a_case_fed_a_sieve_csv_deposits_that_feed(tmp_path):
    path = tmp_path / "sieves.csv"
    path.write_text(SIEVES)
    record = run_case(load_case(CASES / "heap_tridisperse.py"),
                      ["--quick", "--out", str(tmp_path / "out"), "--set", f"psd={path}"],
                      echo=False)
    # at steady state the deposit averaged over the base is the feed: here to 1e-6
    np.testing.assert_allclose(record["summary"]["deposit_average"], [0.10, 0.25, 0.40, 0.25],
                               atol=1e-6)
    with np.load(tmp_path / "out" / "heap.npz") as data:
        np.testing.assert_allclose(data["diameters"], [1.2e-3, 1.7e-3, 2.4e-3, 3.4e-3])


@pytest.mark.parametrize("text, message", [
    ("size,mass\n1,1\n2,0\n", "needs a header row with the columns sieve_mm, retained"),
    ("sieve_mm,retained\n1,0.5\n2,0.5\n3,0.2\n", "the largest sieve, 3 mm, retains 0.2"),
    ("sieve_mm,retained\n1,0.5\n2,x\n3,0\n", "row 3: expected numbers"),
    ("sieve_mm,retained\n1,0.5\n3,0\n", "at least 3 sieves"),
    ("sieve_mm,retained\n1,0.5\n1,0.5\n3,0\n", "two rows share the sieve 1 mm"),
    ("sieve_mm,retained\n0,0.5\n1,0.5\n3,0\n", "sieve_mm must be finite and > 0"),
])
def test_a_bad_sieve_csv_is_refused_naming_psd_and_the_problem(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match="psd: ") as err:
        sieve_classes(path)
    assert message in str(err.value)


OLD, NEW = [0.6, 0.3, 0.1], [0.1, 0.3, 0.6]


def test_the_segregation_index_is_measured_against_the_feed_each_part_was_laid_from(tmp_path):
    """The issue: after a feed switch the inlet deposit was the current feed yet read 0.496,
    measured against the feed at t = 0. The heap_feed_switch situation (1, 2, 3 mm fed
    60/30/10 %, 10/30/60 % from t = 1 s, 2 s of flow, a bed layer every 0.2 s, the default
    grading refining the inlet): each layer is measured against the feed entering while it
    was laid, the deposit and the layer against the feed entering now, and the whole bed
    against the fed-volume average 35/30/35 %; the CSV, the VTUs, the figure and
    summary.json all read these numbers."""
    import csv

    from fipy_seg import heap
    from fipy_seg.results.result import segregation_index

    r = heap.solve_transient([1e-3, 2e-3, 3e-3], lambda t: OLD if t < 1.0 else NEW,
                             L=0.467, delta=0.01, q=5.2e-4, D=1.4e-6, t_end=2.0, nx=12, nz=4,
                             breakpoints=(1.0,), output_every=0.2, record=True,
                             progress=False)
    layers = np.array([OLD] * 5 + [NEW] * 5).T
    np.testing.assert_allclose(r.layer_feed(), layers, atol=1e-12)      # measured 2.1e-14
    np.testing.assert_allclose(r.current_feed, NEW, atol=1e-12)         # 2.1e-14
    np.testing.assert_allclose(r.average_feed, [0.35, 0.3, 0.35], atol=1e-14)   # 2.8e-16
    summary = write_layer_outputs(r, tmp_path, "heap", paraview="views")
    with open(tmp_path / "heap_deposit.csv", newline="") as fh:
        column = np.array([float(row["segregation_index"]) for row in csv.DictReader(fh)])
    # the inlet column, laid from the new feed: 0.0089 (against feed(0): 0.4963)
    assert column[0] == pytest.approx(0.00894, abs=1e-4)
    assert segregation_index(r.deposit[:, 0], r.classes.fractions) == pytest.approx(0.4963,
                                                                                   abs=1e-4)
    np.testing.assert_allclose(column, r.deposit_statistics.segregation_index, rtol=1e-9)
    np.testing.assert_allclose(r.deposit_statistics.segregation_index,
                               segregation_index(r.deposit, np.array(NEW)), atol=1e-12)
    bed = pv.read(tmp_path / "heap_bed.vtu").cell_data["segregation_index"]
    expected = segregation_index(r.bed.phi, layers[:, :, None])
    np.testing.assert_allclose(bed.reshape(expected.shape), expected, atol=1e-12)
    # the inlet column of the last layer, laid from the new feed: 0.0089 (was 0.4963)
    assert expected[-1, 0] == pytest.approx(0.00894, abs=1e-4)
    layer = pv.read(tmp_path / "heap_layer_x10.vtu").cell_data["segregation_index"]
    np.testing.assert_allclose(layer, segregation_index(r.phi.reshape(3, -1), np.array(NEW)),
                               atol=1e-12)
    # measured: the deposit 0.582 along the layer (the flowing layer has not yet turned
    # over: old grains still reach the bed downstream), the bed 0.309 against each layer's
    # feed and 0.311 against the average
    volume = r.bed.thickness * r.base_measure
    assert summary["current_feed"] == pytest.approx(NEW, abs=1e-12)
    assert summary["average_feed"] == pytest.approx([0.35, 0.3, 0.35], abs=1e-14)
    assert summary["deposit_segregation_index_mean"] == pytest.approx(
        column @ r.base_measure / r.base_measure.sum(), rel=1e-9)
    assert summary["bed_segregation_index_mean"] == pytest.approx(
        (expected * volume).sum() / volume.sum(), rel=1e-12)
    assert summary["bed_segregation_index_vs_average_feed"] == pytest.approx(
        (segregation_index(r.bed.phi, r.average_feed) * volume).sum() / volume.sum(),
        rel=1e-12)
    assert summary["bed_segregation_index_mean"] == pytest.approx(0.309, abs=1e-3)
    # the bed keeps what was fed while each layer was laid: without the history the layers
    # are measured against their own feed all the same (the run's integral of the feed)
    bare = dataclasses.replace(r, history=None)
    np.testing.assert_allclose(bare.layer_feed(), layers, atol=1e-12)   # measured 2.2e-14
    # a bed without those volumes (an older file) and no history cannot tell the layers
    # apart: each is measured against the average feed rather than feed(0)
    unknown = dataclasses.replace(bare, bed=dataclasses.replace(r.bed, fed=None))
    np.testing.assert_allclose(unknown.layer_feed(),
                               np.repeat(unknown.average_feed[:, None], 10, 1))
    np.testing.assert_allclose(bare.current_feed, [0.35, 0.3, 0.35], atol=1e-14)
    swapped = dataclasses.replace(r, bed=dataclasses.replace(r.bed, fed=None,
                                                             thickness=2 * r.bed.thickness))
    np.testing.assert_allclose(swapped.layer_feed()[:, -1], [0.35, 0.3, 0.35], atol=1e-14)


def test_help_lists_every_parameter_with_unit_default_and_range():
    module = load_case(CASES / "heap_tridisperse.py")
    table = parameter_table(module.PARAMETERS)
    for name, p in module.PARAMETERS.items():
        assert name in table and repr(p.default) in table
    assert "[m^2/s]" in table and "[kg/s]" in table and "in (0, 0.5]" in table


def test_heap_closures_a_stopped_layer_stands_still_only_when_d_follows_the_shear(tmp_path):
    record = run_case(load_case(CASES / "heap_closures.py"),
                      ["--quick", "--out", str(tmp_path)], echo=False)
    summary = record["summary"]
    paper, study = summary["paper"], summary["study"]
    # D = C gammadot dbar^2 vanishes with the shear when the feed stops: nothing moves
    # (measured 0 exactly); the constant D remixes the standing layer (measured 0.573 over 4 s)
    assert study["remix"] == 0.0
    assert paper["remix"] == pytest.approx(0.573, abs=0.02)
    # the weaker B(I) leaves a less segregated deposit (measured 0.390 and 0.145)
    assert paper["deposit_segregation_index_mean"] == pytest.approx(0.390, abs=0.005)
    assert study["deposit_segregation_index_mean"] == pytest.approx(0.145, abs=0.005)
    for name in ("paper", "study"):
        assert summary[name]["steady"]["deposit_segregation_index_mean"] == \
            summary[name]["deposit_segregation_index_mean"]
        np.testing.assert_allclose(summary[name]["steady"]["deposit_average"], [1 / 3] * 3,
                                   atol=1e-6)
        for stem in (f"steady_{name}", f"feed_stop_{name}"):
            assert (tmp_path / f"{stem}.npz").is_file()
            assert pv.read(tmp_path / f"{stem}_layer_x10.vtu").n_cells > 0
    for figure in ("steady_closures.png", "feed_stop_closures.png"):
        assert (tmp_path / figure).stat().st_size > 10_000


def test_cone_closures_a_stopped_layer_stands_still_only_when_d_follows_the_shear(tmp_path):
    """The cone counterpart of the heap's: the README's cone, 1/2/3 mm, --quick (uniform
    50 x 10 cells, the feed stopping at 2 s, 6 s of flow)."""
    record = run_case(load_case(CASES / "cone_closures.py"),
                      ["--quick", "--out", str(tmp_path)], echo=False)
    summary = record["summary"]
    paper, study = summary["paper"], summary["study"]
    # D = C gammadot dbar^2 vanishes with the shear when the feed stops: nothing moves
    # (measured 0 exactly); the constant D remixes the standing layer (measured 0.496 over 4 s)
    assert study["remix"] == 0.0
    assert paper["remix"] == pytest.approx(0.496, abs=0.02)
    # the weaker B(I) leaves a less segregated deposit (measured 0.433 and 0.158)
    assert paper["deposit_segregation_index_mean"] == pytest.approx(0.433, abs=0.005)
    assert study["deposit_segregation_index_mean"] == pytest.approx(0.158, abs=0.005)
    for name in ("paper", "study"):
        steady = summary[name]["steady"]
        assert steady["deposit_segregation_index_mean"] == \
            summary[name]["deposit_segregation_index_mean"]
        # steady: the deposit averaged over the base area (r dr) is the feed (to 2e-16)
        np.testing.assert_allclose(steady["deposit_average"], [1 / 3] * 3, atol=1e-6)
        for stem in (f"steady_{name}", f"feed_stop_{name}"):
            assert (tmp_path / f"{stem}.npz").is_file()
            assert (tmp_path / f"{stem}_deposit.csv").is_file()
            for view in ("layer_x10", "bed3d", "layer3d"):
                assert pv.read(tmp_path / f"{stem}_{view}.vtu").n_cells > 0, (stem, view)
    for figure in ("steady_closures.png", "feed_stop_closures.png"):
        assert (tmp_path / figure).stat().st_size > 10_000


def test_heap_density_line_stays_mixed_on_the_line_and_segregates_off_it(tmp_path):
    """Small light (1 mm, 1000 kg/m^3) and large heavy (1.5 mm, 4000 kg/m^3) grains on the
    figure-1 heap, fed at Duan et al.'s no-segregation concentration and 0.2 below and above
    it (by volume of the large species)."""
    record = run_case(load_case(CASES / "heap_density_line.py"),
                      ["--quick", "--out", str(tmp_path)], echo=False)
    summary = record["summary"]
    assert not record["warnings"]              # R_d 1.5, R_rho 4: inside the fitted range
    # c_eq = 1 + A_l/B_l at R_d 1.5, R_rho 4: 0.4949 by volume, 0.7967 by mass
    assert summary["c_eq"] == pytest.approx(0.4949, abs=1e-4)
    assert summary["c_eq_by_mass"] == pytest.approx(0.7967, abs=1e-4)
    runs = summary["runs"]
    on, below, above = runs["on_line"], runs["below_0.2"], runs["above_0.2"]
    assert on["feed_large"] == pytest.approx(summary["c_eq"], abs=1e-15)
    # measured at --quick (50 x 10 bulk cells): the largest deposit segregation index along
    # the heap is 0.0 on the line (w = 0 at c_eq: the deposit is the feed everywhere), 0.267
    # below it and 0.276 above (defaults 200 x 40: 0.0, 0.271, 0.280); means 0.0, 0.099, 0.101
    # the target is < 0.02 on the line; the law's S is 0 there, so 0.0 exactly
    assert on["deposit_segregation_index_max"] < 1e-12
    assert on["deposit_segregation_index_by_mass_max"] < 1e-12
    assert below["deposit_segregation_index_max"] > 0.2
    assert above["deposit_segregation_index_max"] > 0.2
    # below the line the heavy grains sink and deposit near the feed: the large species'
    # mass share of the deposit runs from 0.725 (x/L = 0.4) to 0.103 (the end wall) about
    # its feed's 0.626; above it the large grains rise and ride to the end wall (0.993)
    large = below["mass"]["large"]
    assert large["deposit_max"] > below["feed_large_by_mass"] + 0.05
    assert large["deposit_min"] < below["feed_large_by_mass"] - 0.3
    assert above["mass"]["large"]["deposit_max"] > 0.98
    for name, result in runs.items():
        for group in result["mass"].values():
            # steady: the deposit's mass averaged over the base is the feed's (to 1e-15)
            assert group["deposit_average"] == pytest.approx(group["feed"], abs=1e-13), name
        assert result["layer"]["max_sum_error"] < 1e-12                 # measured 9.7e-14
    assert (tmp_path / "deposit_by_feed.png").stat().st_size > 30_000


def summary_indices(summary, result, name):
    """The species (indices into the result) of one ingredient in a case's summary."""
    return [result.class_names.index(s) for s in summary["ingredients"][name]["species"]]


def test_cone_density_blend_deposits_a_mass_composition_that_varies_along_r(tmp_path):
    """The three-ingredient blend (excipient 1500 kg/m^3 in 4 bins, active and filler
    3000 kg/m^3, 60/10/30 % by mass) on the cone: the deposit's mass fractions sum to 1 and
    differ from the feed's along r; the views carry the mass fractions of the classes they
    keep, averaged by mass where they merge cells."""
    from fipy_seg.results.storage import load_result

    record = run_case(load_case(CASES / "cone_density_blend.py"),
                      ["--quick", "--out", str(tmp_path)], echo=False)
    summary = record["summary"]
    assert summary["species"] == 7 and not record["warnings"]    # every pair fitted
    assert summary["deposit_mass_sum_error"] < 1e-12                  # measured 3.3e-16
    result = load_result(tmp_path / "cone.npz")
    rho = result.densities
    mass = rho[:, None] * result.deposit / (rho @ result.deposit)   # by hand
    np.testing.assert_allclose(mass.sum(axis=0), 1.0, rtol=0, atol=1e-12)
    feed = {"excipient": 0.6, "active": 0.1, "filler": 0.3}
    # measured at --quick: excipient 0.117..0.915 (rich from the feed zone to r/R = 0.7),
    # active 0.049..0.159, filler 0.034..0.804 (at the wall)
    for name, share in feed.items():
        along = mass[summary_indices(summary, result, name)].sum(axis=0)
        group = summary["mass"][name]
        assert group["feed"] == pytest.approx(share, abs=1e-12)
        assert along.min() == pytest.approx(group["deposit_min"], abs=1e-12)
        assert along.max() == pytest.approx(group["deposit_max"], abs=1e-12)
        assert along.min() < share - 0.04 and along.max() > share + 0.05, name
        assert group["deposit_average"] == pytest.approx(share, abs=1e-11)  # 3e-12, steady
    assert np.argmax(mass[summary_indices(summary, result, "filler")].sum(axis=0)) \
        == result.deposit.shape[1] - 1                                      # at the wall
    # the bed in lab coordinates keeps every species; the revolved views 6 of the 7, their
    # mass fractions rho_i c_i / rho_mean of the merged cells' mass (to round-off: 2e-16)
    bed = pv.read(tmp_path / "cone_bed.vtu").cell_data
    masses = [k for k in bed if k.startswith("m_")]
    assert len(masses) == 7
    np.testing.assert_allclose(sum(bed[k] for k in masses), 1.0, atol=1e-12)
    for view in ("cone_layer3d.vtu", "cone_bed3d.vtu", "cone_lab.vtu"):
        data = pv.read(tmp_path / view).cell_data
        kept = [k[2:] for k in data if k.startswith("c_")]
        assert len(kept) == 6 and sorted(kept) == sorted(k[2:] for k in data
                                                         if k.startswith("m_")), view
        for name in kept:
            i = result.class_names.index(name)
            np.testing.assert_allclose(data[f"m_{name}"],
                                       rho[i] * data[f"c_{name}"] / data["rho_mean_kg_m3"],
                                       rtol=1e-12, atol=1e-15)


def test_cases_side_by_side_give_what_they_give_one_at_a_time(tmp_path, monkeypatch, capsys):
    # independent reference: the same case run here, in this process (the workers are
    # fresh interpreters); the records come back in the order asked, each case's lines
    # printed once and whole
    monkeypatch.chdir(tmp_path)
    names = ["chute_fig3", "heap_tridisperse"]
    records = run_cases([CASES / f"{n}.py" for n in names], ["--quick"], jobs=2)
    assert [r["case"] for r in records] == names
    printed = capsys.readouterr().out
    for name, record in zip(names, records):
        assert printed.count(f"{name}: ") == 1
        saved = json.loads((tmp_path / "out" / name / "summary.json").read_text())
        assert saved["files"] == record["files"] and saved["case"] == name
    here = run_case(load_case(CASES / "heap_tridisperse.py"),
                    ["--quick", "--out", str(tmp_path / "here")], echo=False)
    assert here["summary"] == records[1]["summary"]


FAILING = """\"\"\"A case that fails after a moment.\"\"\"
import time
PARAMETERS, QUICK = {}, {}


def run(out):
    time.sleep(1.0)
    raise RuntimeError("this case fails")
"""


def test_a_failing_case_among_several_stops_them_and_says_which(tmp_path, monkeypatch, capfd):
    # two at a time: the failing case beside one that finishes (and prints); the third,
    # not started when the failure came, never starts
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match="jobs must be a positive integer"):
        run_cases([CASES / "chute_fig3.py"], jobs=0)
    failing = tmp_path / "failing_case.py"
    failing.write_text(FAILING)
    with pytest.raises(RuntimeError, match="this case fails") as err:
        run_cases([failing, CASES / "chute_fig3.py", CASES / "chute_fig6.py"], ["--quick"],
                  jobs=2)
    assert any("while running case failing_case" in note for note in err.value.__notes__)
    assert capfd.readouterr().out.count("chute_fig3: ") == 1
    assert (tmp_path / "out" / "chute_fig3" / "summary.json").is_file()
    assert not (tmp_path / "out" / "chute_fig6").exists()
    with pytest.raises(SystemExit):                      # bad input, from the workers
        run_cases([CASES / "chute_fig3.py", CASES / "chute_fig6.py"],
                  ["--quick", "--set", "no_such=1"], jobs=2)
    assert "unknown parameter 'no_such'" in capfd.readouterr().err


def test_under_mpirun_the_cases_run_here_one_after_another(tmp_path, monkeypatch):
    # every rank of an MPI launch must take part in each case: no worker processes
    import fipy_seg.apps.cases as cases
    from fipy_seg.backends.fipy.parallel import launched_ranks

    ran = []
    monkeypatch.setattr(cases, "run_case", lambda module, argv: ran.append(module.__name__))
    monkeypatch.setenv("OMPI_COMM_WORLD_SIZE", "2")
    assert launched_ranks() == 2
    cases.run_cases([CASES / "chute_fig3.py", CASES / "chute_fig6.py"], ["--quick"], jobs=2)
    assert ran == ["chute_fig3", "chute_fig6"]
    monkeypatch.delenv("OMPI_COMM_WORLD_SIZE")
    assert launched_ranks() == 1
    for name in ("PMI_SIZE", "MPI_LOCALNRANKS"):
        monkeypatch.setenv(name, "3")
        assert launched_ranks() == 3
        monkeypatch.delenv(name)


def test_run_all_refuses_one_output_folder_for_every_case(capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("run_all", CASES / "run_all.py")
    run_all = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run_all)
    with pytest.raises(SystemExit):
        run_all.main(["--out", "somewhere"])
    assert "--out would send every case into one folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run_all.main(["--jobs", "0"])
    assert "--jobs must be at least 1" in capsys.readouterr().err
