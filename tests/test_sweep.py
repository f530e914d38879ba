"""Parameter sweeps: grids, the same answers on a pool as one by one, and resuming."""

import csv
import json
import os
import re
import shutil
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
    GUARD_EXAMPLE,
    LOCK,
    POINT,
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


def test_point_ids_are_readable_and_unique():
    pid = point_id({"Gamma": 10.0, "sigma": 0.4})
    assert re.fullmatch(r"Gamma-10\.0_sigma-0\.4_[0-9a-f]{8}", pid), pid
    assert point_id({"sigma": 0.4, "Gamma": 10.0}) == pid         # the order does not matter
    assert point_id({"Gamma": 10}) != point_id({"Gamma": 10.0})    # the exact values count
    assert point_id({"feed": (0.5, 0.5), "label": "a b/c"}).startswith(
        "feed-0.5,0.5_label-a~b~c_")
    assert re.fullmatch(r"defaults_[0-9a-f]{8}", point_id({}))
    # the old rule dropped the brackets, commas and spaces: both were diameters_mm-1.011.5
    a, b = point_id({"diameters_mm": (1.0, 11.5)}), point_id({"diameters_mm": (1.01, 1.5)})
    assert a.startswith("diameters_mm-1.0,11.5_") and b.startswith("diameters_mm-1.01,1.5_")
    long = [point_id({"label": "x" * 300 + tail}) for tail in "ab"]
    assert long[0] != long[1] and max(map(len, long)) < 120    # cut, still apart


def test_parse_grid_reads_literals_and_checks_names_and_values():
    params = {"Gamma": Parameter(1.0), "feed": Parameter((0.5, 0.5)),
              "constraint": Parameter("flux", choices=("flux", "mass"))}
    grid = parse_grid(["Gamma=3,10", "feed=[(0.2, 0.8), (0.5, 0.5)]", "constraint=flux,mass"],
                      params)
    assert grid == {"Gamma": [3.0, 10.0], "feed": [(0.2, 0.8), (0.5, 0.5)],
                    "constraint": ["flux", "mass"]}
    assert point_id({"Gamma": grid["Gamma"][1]}).startswith("Gamma-10.0_")   # a float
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
    squares = [json.loads((out / point_id({"k": k}) / "summary.json").read_text())
               ["summary"]["square"] for k in range(6)]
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
    assert "RuntimeError: bad point" in first.errors[point_id({"k": 1})]
    assert [r["status"] for r in load_index(out)] == ["done", "failed", "done"]
    assert not (out / point_id({"k": 1})).exists() and not list(out.glob("*.partial"))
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


TINY_CASE = '''
"""Instant points (for the folder ids, the index and the pool's errors)."""
import os
from fipy_seg.apps.cases import Parameter
PARAMETERS = dict(k=Parameter(0), j=Parameter(0), scale=Parameter(1),
                  diameters_mm=Parameter((1.0, 1.5)), crash=Parameter(-1))
QUICK = {}
def run(out, k, j, scale, diameters_mm, crash):
    if k == crash:
        os._exit(3)                      # as a worker killed (out of memory, a segfault) ends
    return {"value": k * scale + j, "largest": max(diameters_mm)}
'''


@pytest.fixture
def tiny(tmp_path):
    case = tmp_path / "tiny_case.py"
    case.write_text(textwrap.dedent(TINY_CASE))
    return case


def _columns(out):
    with open(out / "index.csv", newline="") as fh:
        return next(csv.reader(fh))


def test_points_whose_values_read_alike_get_two_folders_and_two_rows(tiny, tmp_path):
    out = tmp_path / "sweep"
    grid = {"diameters_mm": [(1.0, 11.5), (1.01, 1.5)]}
    report = run_sweep(tiny, grid, out, executor="serial")
    assert (report.ran, report.failed) == (2, 0)
    ids = [row["id"] for row in report.rows]
    assert len(set(ids)) == 2 and all((out / pid / "summary.json").exists() for pid in ids)
    index = load_index(out)
    assert [row["id"] for row in index] == ids
    assert [json.loads(row["diameters_mm"]) for row in index] == [[1.0, 11.5], [1.01, 1.5]]
    assert [float(row["largest"]) for row in index] == [11.5, 1.5]    # neither overwritten
    again = run_sweep(tiny, grid, out, executor="serial")
    assert (again.ran, again.skipped) == (0, 2)
    # one after the other, as reported: the second used to overwrite the first
    apart = tmp_path / "apart"
    for value in grid["diameters_mm"]:
        run_sweep(tiny, {"diameters_mm": [value]}, apart, executor="serial")
    index = load_index(apart)
    assert [row["id"] for row in index] == ids
    assert [float(row["largest"]) for row in index] == [11.5, 1.5]
    assert all((apart / pid / "summary.json").exists() for pid in ids)


def test_each_point_folder_says_what_it_holds(tiny, tmp_path):
    out = tmp_path / "sweep"
    report = run_sweep(tiny, {"k": [2], "diameters_mm": [(1.0, 2.0)]}, out,
                       fixed={"scale": 10}, executor="serial")
    pid = report.rows[0]["id"]
    holds = json.loads((out / pid / POINT).read_text())
    assert holds == {"id": pid, "case": "tiny_case", "point": {"k": 2, "diameters_mm": [1.0, 2.0]},
                     "parameters": {"k": 2, "j": 0, "scale": 10, "diameters_mm": [1.0, 2.0],
                                    "crash": -1}}


def test_a_finished_point_is_recognised_by_its_parameters_not_its_folder_name(tiny, tmp_path):
    out = tmp_path / "sweep"
    first = run_sweep(tiny, {"k": [0, 1]}, out, executor="serial")
    # a folder under the name of k = 2 that holds k = 1 is not k = 2's result, and is not
    # overwritten either
    (out / first.rows[1]["id"]).rename(out / point_id({"k": 2}))
    with pytest.raises(ValueError, match="holds the point .* not {'k': 2}"):
        run_sweep(tiny, {"k": [2]}, out, executor="serial")
    # the right name but other parameters (a fixed value changed): run again
    shutil.rmtree(out / point_id({"k": 2}))
    rerun = run_sweep(tiny, {"k": [0]}, out, fixed={"scale": 5}, executor="serial")
    assert (rerun.ran, rerun.skipped) == (1, 0)


def test_a_second_sweep_into_the_same_folder_appends_to_the_index(tiny, tmp_path):
    out = tmp_path / "sweep"
    first = run_sweep(tiny, {"k": [0, 1]}, out, executor="serial")
    second = run_sweep(tiny, {"j": [7, 8]}, out, executor="serial")
    assert [row["j"] for row in second.rows] == [7, 8]                  # this sweep's points
    index = load_index(out)
    assert [row["id"] for row in index] == [r["id"] for r in first.rows + second.rows]
    assert [(row["k"], row["j"]) for row in index] == [("0", ""), ("1", ""), ("", "7"),
                                                        ("", "8")]
    assert [row["value"] for row in index] == ["0", "1", "7", "8"]
    # the union of the parameters, before the results; error and folder last
    assert _columns(out) == ["id", "status", "k", "j", "wall_time_s", "value", "largest",
                             "error", "folder"]
    assert all((out / row["folder"] / POINT).exists() for row in index)


def test_a_point_run_again_replaces_its_own_row(tiny, tmp_path):
    out = tmp_path / "sweep"
    run_sweep(tiny, {"k": [0, 1]}, out, executor="serial")
    same = run_sweep(tiny, {"k": [1, 2]}, out, executor="serial")
    assert (same.ran, same.skipped) == (1, 1)
    assert [row["k"] for row in load_index(out)] == ["0", "1", "2"]
    # k = 1 with another fixed scale runs again, into its folder and its row
    changed = run_sweep(tiny, {"k": [1]}, out, fixed={"scale": 100}, executor="serial")
    assert changed.ran == 1
    index = load_index(out)
    assert [(row["k"], row["value"]) for row in index] == [("0", "0"), ("1", "100"),
                                                            ("2", "2")]
    assert len({row["id"] for row in index}) == 3


NOISY_CASE = '''
"""A point that reports its BLAS threads and warns."""
import warnings
from threadpoolctl import threadpool_info
from fipy_seg.apps.cases import Parameter
from fipy_seg.physics.percolation import PercolationWarning
PARAMETERS, QUICK = dict(k=Parameter(0)), {}
def run(out, k):
    warnings.warn("sizes beyond the percolation law's fit range", PercolationWarning)
    if k:
        warnings.warn("overflow encountered in exp", RuntimeWarning)
    return {"threads": max(p["num_threads"] for p in threadpool_info()
                           if p["user_api"] == "blas")}
'''


def test_pool_workers_run_on_one_blas_thread_and_print_no_warning(tmp_path, capfd,
                                                                 monkeypatch):
    """The issue: a point on the process pool ran with OpenBLAS's default threads and its
    warnings reached the terminal as raw Python warnings, from every worker. Each point now
    runs as a case does: one BLAS thread (the workers start with the machine's default,
    here more than one), its warnings in its summary.json with what they mean, and the
    sweep says once what they mean for the results."""
    from threadpoolctl import threadpool_info

    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    case = tmp_path / "noisy_case.py"
    case.write_text(NOISY_CASE)
    out = tmp_path / "sweep"
    report = run_sweep(case, {"k": [0, 1, 2]}, out, workers=2)
    assert (report.ran, report.failed) == (3, 0)
    assert [float(row["threads"]) for row in report.rows] == [1.0] * 3
    assert max(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas") > 1
    captured = capfd.readouterr()
    assert "Warning" not in captured.err and "Warning" not in captured.out
    saved = [json.loads((out / row["folder"] / "summary.json").read_text())
             for row in report.rows]
    assert [sum(w["count"] for w in p["warnings"]) for p in saved] == [1, 2, 2]
    assert all(w["meaning"] and w["source"] for p in saved for w in p["warnings"])
    kinds = {w["category"]: w for w in report.warnings}
    assert kinds["PercolationWarning"]["count"] == 3 and kinds["RuntimeWarning"]["count"] == 2
    assert sorted(kinds["RuntimeWarning"]["points"]) == sorted(r["id"] for r in report.rows[1:])
    text = report.warning_text()
    assert text.startswith("5 warnings in 3 of 3 points, explained below")
    assert "[3x] sizes beyond the percolation law's fitted range" in " ".join(text.split())
    assert "[2x] unexpected RuntimeWarning: overflow encountered in exp" in text
    assert not re.search(r"\.py:\d+", text) and "warnings.warn" not in text
    # a rerun skips the points and still reports what they raised
    again = run_sweep(case, {"k": [0, 1, 2]}, out, executor="serial")
    assert again.skipped == 3 and again.warning_text() == text


GUARDLESS = '''
from fipy_seg.apps.sweep import run_sweep
report = run_sweep({case!r}, {{"k": [0, 1]}}, {out!r}, workers=1)
print("ran", report.ran)
'''


def test_a_pool_sweep_from_a_script_without_the_main_guard_says_how_to_fix_it(tiny, tmp_path):
    out = tmp_path / "sweep"
    script = tmp_path / "unguarded.py"
    script.write_text(GUARDLESS.format(case=str(tiny), out=str(out)))
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 1
    message = run.stderr.strip().splitlines()
    assert message[-1].strip() == "run_sweep(...)"
    assert message[-2].strip() == 'if __name__ == "__main__":'
    assert f"{script}, line 3, outside an `if __name__ == \"__main__\":` block" in run.stderr
    assert "BrokenProcessPool" not in run.stderr and not out.exists()    # before any work
    assert GUARD_EXAMPLE.splitlines()[0] == message[-2].strip()

    # the same script under the guard runs
    body = GUARDLESS.format(case=str(tiny), out=str(out)).strip().splitlines()
    guarded = "\n".join(body[:1] + ['if __name__ == "__main__":'] + ["    " + line
                                                                     for line in body[1:]])
    script.write_text(guarded + "\n")
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0 and run.stdout.strip() == "ran 2", run.stderr


def test_a_broken_pool_stops_the_sweep_with_one_error(tiny, tmp_path):
    out = tmp_path / "sweep"
    with pytest.raises(RuntimeError, match="process pool broke: a worker process ended "
                                           "abruptly") as err:
        run_sweep(tiny, {"k": [0, 1, 2]}, out, fixed={"crash": 1}, workers=1)
    assert 'if __name__ == "__main__":' in str(err.value)
    finished = load_index(out) if (out / "index.csv").exists() else []
    assert all(row["status"] == "done" for row in finished)        # no row per broken point
    assert len(finished) < 3
