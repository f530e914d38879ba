"""The benchmark command runs at a tiny size and writes its table."""

import csv

from fipy_seg import bench


def test_bench_tiny(tmp_path):
    lines = []
    path = tmp_path / "bench.csv"
    rows = bench.run(tiny=True, csv_path=path, echo=lines.append)
    assert len(rows) == 5
    text = "\n".join(lines)
    assert "wall s" in text and "exponent of wall time" in text and "fipy 4.0" in text
    with open(path) as fh:
        table = list(csv.DictReader(fh))
    assert [r["solver"] for r in table] == [r["solver"] for r in rows]
    for r in rows:
        assert r["wall_s"] > 0 and r["iterations"] > 0 and r["error_L1"] >= 0
    # the chute errors are those of a converged second-order scheme at these sizes
    assert all(r["error_L1"] < 1e-4 for r in rows if r["solver"].startswith("chute"))


def test_exponent_fit():
    assert abs(bench.exponent([10, 20, 40], [1.0, 2.83, 8.0]) - 1.5) < 0.01
