"""FiPy's parallel path: the heap case under mpirun -np 2 with PETSc against the serial run.

Needs the parallel environment (scripts/setup-mpi.sh); skipped with a message without it,
unless FIPY_SEG_REQUIRE_MPI is set (CI sets it), when a missing stack fails the test.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fipy_seg import heap
from fipy_seg.apps import mpirun
from fipy_seg.physics.kinematics import heap_feed_rate
from fipy_seg.results.storage import load_result

CASE = Path(__file__).resolve().parent.parent / "cases" / "heap_tridisperse.py"
# uniform cells: the step sequence (which adapts to the sweep counts) is then the same on
# one and two ranks, so the runs agree to the solver tolerance
GRID = dict(nx=40, nz=8, grading="uniform")
T_END = 1.0

pytestmark = [pytest.mark.mpi, pytest.mark.fipy]


def _launcher(ranks):
    try:
        return mpirun.launcher(ranks)
    except LookupError as err:
        if os.environ.get("FIPY_SEG_REQUIRE_MPI"):
            pytest.fail(f"FIPY_SEG_REQUIRE_MPI is set but MPI is not usable: {err}")
        pytest.skip(f"MPI not available ({err})")


def test_heap_case_under_mpirun_matches_the_serial_transient(tmp_path):
    command, env = _launcher(2)
    sets = [f"--set={k}={v}" for k, v in dict(method="transient", engine="fipy", t_end=T_END,
                                                 **GRID).items()]
    run = subprocess.run(command + [str(CASE), "--out", str(tmp_path), *sets], env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    # only the root rank prints and writes
    assert run.stdout.count("heap_tridisperse:") == 1
    parallel = load_result(tmp_path / "heap.npz")
    assert parallel.diagnostics["ranks"] == 2
    assert parallel.versions["solver_suite"] == "petsc"

    q = heap_feed_rate(11.7e-3, 0.015, 0.6 * 2500.0)
    serial = heap.solve_transient([1e-3, 2e-3, 3e-3], [1 / 3] * 3, L=0.467, delta=0.01, q=q,
                                  D=1.4e-6, t_end=T_END, dt_max=5.0, progress=False,
                                  engine="fipy", **GRID)
    assert serial.diagnostics["ranks"] == 1
    assert serial.diagnostics["steps"] == parallel.diagnostics["steps"]
    # each stage's sweeps stop at an estimated distance below 1e-10, GMRES at a relative residual of
    # 1e-12 against LU serially: the two runs take the same steps and part by less than
    # 5e-7 (6.8e-8 measured with the former class-by-class sweeps; the Newton sweeps
    # converge faster, so a stage's error is at most its last change)
    np.testing.assert_allclose(parallel.deposit, serial.deposit, rtol=0, atol=5e-7)
    np.testing.assert_allclose(parallel.phi, serial.phi, rtol=0, atol=5e-7)
    assert parallel.diagnostics["max_sum_error"] < 1e-8


def test_scaling_benchmark_prints_a_table_whose_rows_agree(tmp_path, capsys):
    _launcher(1)
    from fipy_seg.apps.scaling import main

    csv_path = tmp_path / "scaling.csv"
    assert main(["--nx", "8", "--nz", "4", "--t-end", "0.05", "--csv", str(csv_path)]) == 0
    table = capsys.readouterr().out
    assert "speed-up" in table and table.count("petsc") == 2
    import csv

    rows = list(csv.DictReader(open(csv_path)))
    assert [(r["suite"], r["ranks"]) for r in rows] == [("scipy", "1"), ("petsc", "1"),
                                                       ("petsc", "2")]
    assert max(float(r["max_deposit_diff"]) for r in rows) < 1e-8
    assert len({r["steps"] for r in rows}) == 1


def test_cone_case_under_mpirun_exports_whole_meshes_once(tmp_path):
    """The exported VTUs hold every cell (not rank 0's partition) and the serial deposit."""
    from fipy_seg import cone
    from fipy_seg.results.vtkview import load

    command, env = _launcher(2)
    case = CASE.with_name("cone_tridisperse.py")
    grid = dict(nr=40, nz=8, grading="uniform")
    sets = [f"--set={k}={v}" for k, v in dict(method="transient", engine="fipy", t_end=0.5,
                                                 segments=8, **grid).items()]
    run = subprocess.run(command + [str(case), "--out", str(tmp_path), *sets], env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    parallel = load_result(tmp_path / "cone.npz")
    assert parallel.diagnostics["ranks"] == 2
    [(_, layer)] = load(tmp_path / "cone.vtu")
    assert layer.n_cells == 40 * 8
    np.testing.assert_allclose(layer.cell_data["c_1mm"].reshape(8, 40), parallel.phi[0],
                               atol=1e-12)
    [(_, layer3d)] = load(tmp_path / "cone_layer3d.vtu")
    assert layer3d.n_cells == 40 * 8 * 8
    # the TR-BDF2 stages on FiPy keep the sum within the bound tolerance (the implicit Euler
    # sweeps of before drifted by 2e-9 here and warned): no warning on either run
    serial = cone.solve_transient([1e-3, 2e-3, 3e-3], [1 / 3] * 3, R=0.5, r_feed=0.03,
                                  delta=0.01, Q=8.7e-4, D=1.4e-6, t_end=0.5, dt_max=5.0,
                                  progress=False, engine="fipy", **grid)
    assert max(parallel.diagnostics["max_sum_error"], serial.diagnostics["max_sum_error"]) < 1e-9
    np.testing.assert_allclose(parallel.deposit, serial.deposit, rtol=0, atol=5e-7)


GRADED_CONE = """
import sys
import numpy as np
from fipy_seg import cone
r = cone.solve_transient([1e-3, 2e-3, 3e-3], [1 / 3] * 3, R=0.5, r_feed=0.03, delta=0.01,
                         Q=8.7e-4, D=1.4e-6, t_end=0.003, dt_max=5.0, nr=40, nz=8,
                         progress=False, engine="fipy")
d = r.diagnostics
np.savez(sys.argv[1], deposit=r.deposit, phi=r.phi, steps=d["steps"], sweeps=d["sweeps"],
         sum_error=d["max_sum_error"], ranks=d["ranks"])
"""


def test_graded_cone_on_two_ranks_sweeps_as_the_serial_run(tmp_path):
    """On the automatically graded cone (cells of very different volumes near the feed) the
    partitioned GMRES must solve every sweep: a criterion scaled by the right-hand side let
    it return after zero iterations, so the sweeps 'converged' early (30 steps instead of 43,
    sum errors of 1e-8). The runs may part by a sweep in a stage."""
    command, env = _launcher(2)
    files = tmp_path / "parallel.npz", tmp_path / "serial.npz"
    run = subprocess.run(command + ["-c", GRADED_CONE, str(files[0])], env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    subprocess.run([sys.executable, "-c", GRADED_CONE, str(files[1])], check=True,
                   capture_output=True, timeout=600)
    with np.load(files[0]) as p, np.load(files[1]) as s:
        assert int(p["ranks"]) == 2 and int(s["ranks"]) == 1
        assert p["phi"].shape == s["phi"].shape and p["phi"].shape[1:] != (8, 40)
        assert int(p["steps"]) == int(s["steps"])
        # GMRES against LU: a stage may take one Newton sweep more or less (measured 100
        # against 100 sweeps; 518 against 514 while the face values along the layer were a
        # deferred correction)
        assert abs(int(p["sweeps"]) - int(s["sweeps"])) <= 0.02 * int(s["sweeps"])
        assert float(p["sum_error"]) < 2 * float(s["sum_error"]) + 1e-12
        # sweeps stop at a change of 1e-10 per step: deposits part by up to 6e-8 over 41 steps
        np.testing.assert_allclose(p["deposit"], s["deposit"], rtol=0, atol=1e-7)


def test_serial_runs_keep_scipy_where_the_parallel_stack_is_installed():
    """FiPy alone takes PETSc whenever petsc4py imports; fipy_seg keeps serial runs on SciPy
    and picks PETSc under mpirun, unless the user chose a suite."""
    command, env = _launcher(2)
    python = command[-1]
    env = {k: v for k, v in env.items() if k != "FIPY_SOLVERS"}
    code = "import fipy_seg.backends.fipy.suite, fipy; print(fipy.solvers.solver_suite)"
    serial = subprocess.run([python, "-c", code], env=env, capture_output=True, text=True)
    assert serial.stdout.split() == ["scipy"], serial.stderr[-2000:]
    chosen = subprocess.run([python, "-c", code], env=dict(env, FIPY_SOLVERS="petsc"),
                            capture_output=True, text=True)
    assert chosen.stdout.split() == ["petsc"], chosen.stderr[-2000:]
    parallel = subprocess.run(command + ["-c", code], env=env, capture_output=True, text=True,
                              timeout=300)
    # each rank prints its suite; the two lines may interleave
    assert parallel.stdout.count("petsc") == 2 and "scipy" not in parallel.stdout, \
        parallel.stderr[-2000:]


CHECKPOINTED = """
import sys
from fipy_seg import heap
heap.solve_transient([1e-3, 2e-3, 3e-3], [1 / 3] * 3, L=0.467, delta=0.01, q=5.2e-4,
                     D=1.4e-6, t_end=0.5, dt_max=5.0, nx=40, nz=8, progress=False,
                     engine="fipy", grading="uniform", checkpoint=sys.argv[1],
                     checkpoint_every=5)
"""


def test_checkpoint_written_on_two_ranks_resumes_serially(tmp_path):
    """Rank 0 saves the gathered state, the same as a serial run saves; a serial run resumes
    from it exactly as from the serial checkpoint."""
    command, env = _launcher(2)
    parallel_file, serial_file = tmp_path / "parallel.npz", tmp_path / "serial.npz"
    run = subprocess.run(command + ["-c", CHECKPOINTED, str(parallel_file)], env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    subprocess.run([sys.executable, "-c", CHECKPOINTED, str(serial_file)], check=True,
                   capture_output=True, timeout=600)
    with np.load(parallel_file) as p, np.load(serial_file) as s:
        assert p["y"].shape == s["y"].shape == (3, 8, 40)
        np.testing.assert_allclose(p["y"], s["y"], rtol=0, atol=5e-7)
        assert float(p["t"]) == pytest.approx(0.5) and int(p["steps"]) == int(s["steps"])
    args = dict(L=0.467, delta=0.01, q=5.2e-4, D=1.4e-6, t_end=1.0, dt_max=5.0, nx=40, nz=8,
                grading="uniform", progress=False, resume=True, engine="fipy")
    from_parallel = heap.solve_transient([1e-3, 2e-3, 3e-3], [1 / 3] * 3, **args,
                                         checkpoint=str(parallel_file))
    from_serial = heap.solve_transient([1e-3, 2e-3, 3e-3], [1 / 3] * 3, **args,
                                       checkpoint=str(serial_file))
    assert from_parallel.diagnostics["time"] == pytest.approx(1.0)
    np.testing.assert_allclose(from_parallel.phi, from_serial.phi, rtol=0, atol=5e-7)
