"""The benchmark command runs at a tiny size and writes its table."""

import csv

import numpy as np

import pytest

from fipy_seg.apps import bench


def test_bench_tiny(tmp_path):
    lines = []
    path = tmp_path / "bench.csv"
    rows = bench.run(tiny=True, csv_path=path, echo=lines.append)
    assert len(rows) == 14
    text = "\n".join(lines)
    assert "wall s" in text and "exponent of wall time" in text and "fipy 4.0" in text
    with open(path) as fh:
        table = list(csv.DictReader(fh))
    assert [r["solver"] for r in table] == [r["solver"] for r in rows]
    for r in rows:
        assert r["wall_s"] > 0 and r["iterations"] > 0
    # the chute errors are those of a converged second-order scheme at these sizes
    assert all(r["error"] < 1e-4 for r in rows if r["solver"].startswith("chute steady"))
    heap_row = next(r for r in rows if r["group"] == "heap grid")
    assert 1e-3 < heap_row["error"] < 0.5          # 20 x 6 cells: coarse
    # the species rows solve four species beside four size classes, timed against them
    species = [r for r in rows if r["group"] == "species cost"]
    assert [r["n"] for r in species] == [4] * 4
    assert [("speedup" in r) for r in species] == [False, True, False, True]


def test_exponent_fit():
    assert abs(bench.exponent([10, 20, 40], [1.0, 2.83, 8.0]) - 1.5) < 0.01


def test_targets_are_reported_met_or_missed():
    rows = [dict(solver="heap steady, 50 bins", wall_s=0.5),
            dict(solver="heap steady, 100 bins", wall_s=3.0),
            dict(solver="chute steady, 50 classes", speedup=25.0)]
    lines = bench.check_targets(rows)
    assert lines == ["target heap steady, 50 bins: wall_s <= 0.25, measured 0.5: MISSED",
                     "target heap steady, 100 bins: wall_s <= 2, measured 3: MISSED",
                     "target chute steady, 50 classes: speedup >= 20, measured 25: met"]


def test_closure_rows_time_the_state_dependent_closure_beside_the_constant_one():
    rows = bench.closure_rows((50, 10), (20, 6), 1.0)
    measured = [fn(*args, **kwargs) for fn, args, kwargs in rows]
    bench.compare_pairs(measured)
    assert [r["solver"] for r in measured] == [
        "heap steady 50x10, paper closure", "heap steady 50x10, B(I) of the study",
        "heap transient 1 s 20x6, paper closure", "heap transient 1 s 20x6, B(I) of the study"]
    for constant, variable in (measured[:2], measured[2:]):
        # the same cells (uniform grids), both timed; the ratio of the two in speedup
        assert constant["cells"] == variable["cells"] and "speedup" not in constant
        assert constant["wall_s"] > 0 and variable["wall_s"] > 0
        assert variable["speedup"] == constant["wall_s"] / variable["wall_s"]
    # B(I) segregates less: the transient's deposit 0.43 from the steady one at 1 s against
    # the paper closure's 0.65 (measured 0.432, 0.645)
    assert measured[3]["error"] == pytest.approx(0.432, abs=0.01)
    assert measured[2]["error"] == pytest.approx(0.645, abs=0.01)
    table = bench.format_table(measured)
    assert "B(I) of the study" in table and "paper closure" in table


@pytest.mark.parametrize("n, gamma, cells, measured", [(6, 50.0, 40, 1.4e-10),
                                                       (10, 175.0, 100, 1.2e-9)])
def test_the_reference_fixed_point_iteration_finds_the_direct_solvers_profile(
        n, gamma, cells, measured):
    """The chute target's reference solver (frozen pair-flux coefficients, each class
    solved exactly per iteration) and the direct Newton solve are two solvers of the same
    discrete equations: their profiles agree to the stopping tolerance's reach (measured
    1.4e-10 and 1.2e-9; bound 10x)."""
    from fipy_seg.geometries.chute import solve_steady

    classes = bench._chute_classes(n)
    phi, iterations = bench.fixed_point_chute(classes, gamma, cells)
    direct = solve_steady(classes, None, Gamma=gamma, constraint="mass", cells=cells,
                          method="direct")
    assert np.abs(phi - direct.phi).max() < 10 * measured
    assert 1 < iterations < 200                       # measured 21 and 58


def test_the_reference_fixed_point_iteration_stops_where_it_has_no_next_iterate():
    """Each class scaled on its own overshoots at a strong Peclet number (10 classes, Gamma
    1000): the iteration says so at once instead of iterating on NaN."""
    from fipy_seg.linalg.newton import ConvergenceError

    with pytest.raises(ConvergenceError, match="no next iterate at iteration"):
        bench.fixed_point_chute(bench._chute_classes(10), 1000.0, 100)


def test_a_group_runs_alone_and_an_unknown_group_is_named(tmp_path, capsys):
    """``--group`` keeps only that group's rows of the plan (here the tiny plan's heap
    transient, one row); an unknown group is refused before any row runs, listing the
    groups there are; the full plan holds the switching heaps' and cone's target rows and
    the 50-bin cone's second."""
    lines = []
    rows = bench.run(tiny=True, csv_path=None, echo=lines.append, groups=["heap transient"])
    assert [r["group"] for r in rows] == ["heap transient"]
    with pytest.raises(SystemExit):
        bench.main(["--tiny", "--group", "heap targets", "--csv", str(tmp_path / "b.csv")])
    err = capsys.readouterr().err
    assert ("no benchmark group 'heap targets': the groups of the --tiny plan are "
            "'chute classes'") in err
    assert not (tmp_path / "b.csv").exists()
    planned = {kwargs.get("label") for _, _, kwargs in bench.plan(tiny=False, fipy=False)}
    assert {bench.switch_label(g, n) for g, n, _ in bench.SWITCH_TARGETS} <= planned
    assert bench.CONE_50_LABEL in planned
