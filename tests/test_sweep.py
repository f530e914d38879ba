"""Parameter sweeps: grids, the same answers on a pool as one by one, and resuming."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from fipy_seg.apps.cases import Parameter
from fipy_seg.apps.sweep import (
    LOCK,
    folder_lock,
    grid_points,
    load_index,
    parse_grid,
    point_id,
    run_sweep,
)

CASE = Path(__file__).resolve().parents[1] / "cases" / "chute_lognormal.py"
GRID = {"Gamma": [3.0, 30.0], "sigma": [0.2, 0.4]}


def test_grid_points_are_the_cartesian_product_in_order():
    points = grid_points({"a": [1, 2], "b": ["x", "y", "z"]})
    assert len(points) == 6
    assert points[0] == {"a": 1, "b": "x"} and points[-1] == {"a": 2, "b": "z"}
    assert point_id({"Gamma": 10.0, "sigma": 0.4}) == "Gamma-10.0_sigma-0.4"


def test_parse_grid_reads_literals_and_checks_names_and_values():
    params = {"Gamma": Parameter(1.0), "feed": Parameter((0.5, 0.5)),
              "constraint": Parameter("flux", choices=("flux", "mass"))}
    grid = parse_grid(["Gamma=3,10", "feed=[(0.2, 0.8), (0.5, 0.5)]", "constraint=flux,mass"],
                      params)
    assert grid == {"Gamma": [3.0, 10.0], "feed": [(0.2, 0.8), (0.5, 0.5)],
                    "constraint": ["flux", "mass"]}
    assert point_id({"Gamma": grid["Gamma"][1]}) == "Gamma-10.0"   # as the figure cases name it
    with pytest.raises(ValueError, match="unknown parameter 'Gammo'"):
        parse_grid(["Gammo=3"], params)
    with pytest.raises(ValueError, match="name=v1"):
        parse_grid(["Gamma"], params)
    with pytest.raises(ValueError, match="Gamma must be a number"):
        parse_grid(["Gamma=abc"], params)
    with pytest.raises(ValueError, match="constraint must be one of flux, mass"):
        parse_grid(["constraint=volume"], params)


def test_bad_sweep_input_fails_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="unknown parameter 'Gammo'"):
        run_sweep(CASE, {"Gammo": [1.0]}, tmp_path)
    with pytest.raises(ValueError, match="executor must be one of"):
        run_sweep(CASE, GRID, tmp_path, executor="slurm")
    with pytest.raises(ValueError, match="workers must be an integer"):
        run_sweep(CASE, GRID, tmp_path, workers=0)
    with pytest.raises(ValueError, match="grid\\['Gamma'\\] is empty"):
        run_sweep(CASE, {"Gamma": []}, tmp_path)
    assert not list(tmp_path.iterdir())


def _profiles(report):
    with_phi = {}
    for row in report.rows:
        with np.load(report.out / row["folder"] / "profile.npz") as data:
            with_phi[row["id"]] = data["phi"]
    return with_phi


def test_sweep_on_two_workers_matches_running_the_points_one_by_one(tmp_path):
    pool = run_sweep(CASE, GRID, tmp_path / "pool", quick=True, executor="process", workers=2)
    one_by_one = run_sweep(CASE, GRID, tmp_path / "serial", quick=True, executor="serial")
    assert (pool.ran, pool.skipped, pool.failed) == (4, 0, 0)
    assert [r["id"] for r in pool.rows] == [r["id"] for r in one_by_one.rows]
    a, b = _profiles(pool), _profiles(one_by_one)
    for pid in a:
        np.testing.assert_allclose(a[pid], b[pid], rtol=0, atol=1e-14)
    index = load_index(pool.out)
    assert [row["status"] for row in index] == ["done"] * 4
    assert {float(row["Gamma"]) for row in index} == {3.0, 30.0}
    # fine grains sink: the base is finer than the surface
    for row in index:
        assert float(row["mean_diameter_base"]) < float(row["mean_diameter_surface"])
    again = run_sweep(CASE, GRID, tmp_path / "pool", quick=True, workers=2)
    assert (again.ran, again.skipped) == (0, 4)


def test_sweep_on_dask_matches_the_process_pool(tmp_path):
    pytest.importorskip("distributed")
    grid = {"Gamma": [3.0, 30.0]}
    dask = run_sweep(CASE, grid, tmp_path / "dask", quick=True, executor="dask", workers=2)
    pool = run_sweep(CASE, grid, tmp_path / "pool", quick=True, executor="serial")
    assert (dask.ran, dask.failed) == (2, 0)
    a, b = _profiles(dask), _profiles(pool)
    for pid in a:
        np.testing.assert_allclose(a[pid], b[pid], rtol=0, atol=1e-14)


SLOW_CASE = '''
"""A case that takes a while per point (for interrupting sweeps)."""
import time
from fipy_seg.apps.cases import Parameter
PARAMETERS = dict(k=Parameter(0), seconds=Parameter(0.6))
QUICK = {}
def run(out, k, seconds):
    time.sleep(seconds)
    (out / "value.txt").write_text(str(k * k))
    return {"square": k * k}
'''


def test_interrupted_sweep_reruns_only_the_missing_points(tmp_path):
    case = tmp_path / "slow_case.py"
    case.write_text(textwrap.dedent(SLOW_CASE))
    out = tmp_path / "sweep"
    command = [sys.executable, "-m", "fipy_seg.apps.cli", "sweep", str(case), "--grid",
               "k=0,1,2,3,4,5", "--executor", "serial", "--out", str(out)]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline:
        if (out / "index.csv").exists() and len(load_index(out)) >= 2:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = sorted(p.parent.name for p in out.glob("*/summary.json"))
    assert 2 <= len(finished) < 6, finished
    stamps = {name: (out / name / "summary.json").stat().st_mtime_ns for name in finished}

    report = run_sweep(case, {"k": [0, 1, 2, 3, 4, 5]}, out, executor="serial")
    assert report.skipped == len(finished)
    assert report.ran == 6 - len(finished)
    assert not list(out.glob("*.partial"))
    for name, stamp in stamps.items():
        assert (out / name / "summary.json").stat().st_mtime_ns == stamp    # not rerun
    squares = [json.loads((out / f"k-{k}" / "summary.json").read_text())["summary"]["square"]
               for k in range(6)]
    assert squares == [k * k for k in range(6)]


def test_a_failing_point_is_recorded_and_rerun_next_time(tmp_path):
    case = tmp_path / "flaky_case.py"
    case.write_text(textwrap.dedent('''
        """Fails for k = 1 while a marker file exists."""
        from pathlib import Path
        from fipy_seg.apps.cases import Parameter
        PARAMETERS = dict(k=Parameter(0), marker=Parameter(""))
        QUICK = {}
        def run(out, k, marker):
            if k == 1 and Path(marker).exists():
                raise RuntimeError("bad point")
            return {"k": k}
    '''))
    marker = tmp_path / "fail"
    marker.write_text("")
    out = tmp_path / "sweep"
    first = run_sweep(case, {"k": [0, 1, 2]}, out, fixed={"marker": str(marker)},
                      executor="serial")
    assert (first.ran, first.failed) == (2, 1)
    assert "RuntimeError: bad point" in first.errors["k-1"]
    assert [r["status"] for r in load_index(out)] == ["done", "failed", "done"]
    assert not (out / "k-1").exists() and not list(out.glob("*.partial"))
    marker.unlink()
    second = run_sweep(case, {"k": [0, 1, 2]}, out, fixed={"marker": str(marker)},
                       executor="serial")
    assert (second.ran, second.skipped, second.failed) == (1, 2, 0)


def test_a_second_sweep_in_the_same_folder_fails_at_once(tmp_path):
    out = tmp_path / "sweep"
    out.mkdir()
    with folder_lock(out):
        assert (out / LOCK).read_text() == str(os.getpid())
        with pytest.raises(RuntimeError, match="another sweep .* is running in"):
            run_sweep(CASE, {"Gamma": [3.0]}, out, quick=True, executor="serial")
    assert not (out / LOCK).exists()
    (out / LOCK).write_text("999999999")           # left by a sweep that was killed
    report = run_sweep(CASE, {"Gamma": [3.0]}, out, quick=True, executor="serial")
    assert report.ran == 1 and not (out / LOCK).exists()


def test_a_killed_pool_sweep_leaves_no_workers_behind(tmp_path):
    case = tmp_path / "slow_case.py"
    case.write_text(textwrap.dedent(SLOW_CASE).replace("seconds=Parameter(0.6)",
                                                       "seconds=Parameter(30.0)"))
    out = tmp_path / "sweep"
    command = [sys.executable, "-m", "fipy_seg.apps.cli", "sweep", str(case), "--grid",
               "k=0,1", "--workers", "2", "--out", str(out)]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and len(list(out.glob("*.partial"))) < 2:
        time.sleep(0.1)
    children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True,
                              text=True).stdout.split()
    assert children, "the pool started no workers"
    proc.kill()
    proc.wait()
    deadline = time.time() + 10
    while time.time() < deadline and any(os.path.exists(f"/proc/{c}") for c in children):
        time.sleep(0.2)
    alive = [c for c in children if os.path.exists(f"/proc/{c}")
             and "zombie" not in open(f"/proc/{c}/status").read().lower()]
    assert not alive, f"workers {alive} outlived the sweep"
