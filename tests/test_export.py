"""Saved results, VTU/PVD export read back with meshio and pyvista, revolve, checkpoints, CLI."""

import os
import subprocess
import sys

import fipy as fp
import meshio
import numpy as np
import pytest
import pyvista as pv

from fipy_seg import export, heap
from fipy_seg import inspect as ins
from fipy_seg.chute import solve_periodic, solve_steady
from fipy_seg.output import load_result, save_result

FIG1 = dict(L=0.467, delta=0.01, q=5.2e-4, D=1.4e-6)
A = [1e-3, 2e-3, 3e-3]


@pytest.fixture(scope="module")
def heap_result():
    return heap.solve_steady(A, [1 / 3] * 3, **FIG1, nx=30, nz=6)


@pytest.fixture(scope="module")
def chute_series():
    return solve_periodic([1.0, 2.0], [0.5, 0.5], 10.0, cells=16, t_end=0.01, steady_tol=None,
                          record=True, progress=False)


@pytest.mark.parametrize("make", [
    lambda: fp.Grid1D(nx=5, dx=0.2) + ((-1.0,),),
    lambda: fp.Grid2D(nx=4, ny=3, dx=0.5, dy=0.25),
    lambda: fp.CylindricalGrid2D(nr=3, nz=2, dr=0.5, dz=1.0) + ((0.5,), (0.0,)),
    lambda: fp.Grid3D(nx=3, ny=2, nz=2, dx=1.0, dy=0.5, dz=0.25),
])
def test_mesh_round_trip_through_vtu(tmp_path, make):
    mesh = make()
    m = export.meshio_mesh(mesh)
    values = np.arange(mesh.numberOfCells, dtype=float) ** 2
    vectors = np.column_stack([values, -values, 2 * values])
    path = tmp_path / "m.vtu"
    export.write_vtu(path, m, {"v": values, "vec": vectors})
    back = meshio.read(path)
    np.testing.assert_array_equal(back.points, m.points)
    np.testing.assert_array_equal(back.cells[0].data, m.cells[0].data)
    np.testing.assert_array_equal(back.cell_data["v"][0], values)
    grid = pv.read(path)
    np.testing.assert_array_equal(grid.cell_data["v"], values)
    np.testing.assert_array_equal(grid.cell_data["vec"], vectors)
    # cells come back in FiPy order: the VTK cell centres are FiPy's cell centres
    dim = mesh.dim
    np.testing.assert_allclose(np.asarray(grid.cell_centers().points)[:, :dim],
                               np.asarray(mesh.cellCenters).T, atol=1e-12)
    # cell sizes (length, area, volume) are FiPy's (CylindricalGrid2D volumes are per radian)
    sizes = grid.compute_cell_sizes(length=dim == 1, area=dim == 2, volume=dim == 3)
    key = {1: "Length", 2: "Area", 3: "Volume"}[dim]
    expect = np.asarray(mesh.cellVolumes)
    if "Cylindrical" in type(mesh).__name__:
        expect = expect / np.asarray(mesh.cellCenters)[0]
    np.testing.assert_allclose(np.abs(sizes.cell_data[key]), expect, rtol=1e-12)


def test_revolved_volume_is_two_pi_r_da():
    mesh = fp.CylindricalGrid2D(nr=5, nz=3, dr=0.2, dz=0.1) + ((0.3,), (-0.3,))
    m = export.meshio_mesh(mesh)
    cells = mesh.numberOfCells
    for segments, angle in ((12, 2 * np.pi), (7, np.pi / 2)):
        rev, data = export.revolve(m, {"c": np.ones(cells), "u": np.ones((cells, 2))},
                                   segments=segments, angle=angle)
        grid = pv.UnstructuredGrid({pv.CellType.HEXAHEDRON: rev.cells[0].data}, rev.points)
        volume = grid.compute_cell_sizes(length=False, area=False).cell_data["Volume"]
        assert volume.min() > 0                                 # hexahedra not inverted
        exact = angle * np.asarray(mesh.cellVolumes).sum()      # FiPy volumes are per radian
        assert volume.sum() == pytest.approx(exact, rel=1e-6)
        assert data["c"].shape == (cells * segments,)
        assert data["u"].shape == (cells * segments, 3)


def test_result_export_has_named_arrays(tmp_path, heap_result):
    files = export.export_result(heap_result, tmp_path / "heap")
    grid = pv.read(files[0])
    assert ins.class_names(grid) == ["c_1mm", "c_2mm", "c_3mm"]
    np.testing.assert_array_equal(ins.pick_class(grid, 0), heap_result.phi[0].ravel())
    for name in ("mean_diameter", "sauter_d32", "segregation_index", "velocity", "w_p_1mm"):
        assert name in grid.cell_data
    np.testing.assert_allclose(grid.cell_data["mean_diameter"],
                               np.tensordot(heap_result.classes.diameters, heap_result.phi, 1).ravel())
    # the deposit sampled just above the base matches the result's deposit
    line = ins.sample_line(grid, (heap_result.x[0], -0.0099, 0), (heap_result.x[-1], -0.0099, 0),
                           resolution=29)
    np.testing.assert_allclose(line["c_1mm"], heap_result.deposit[0], atol=1e-12)


def test_pvd_lists_every_frame_with_its_time(tmp_path, chute_series):
    files = export.export_result(chute_series, tmp_path / "chute")
    pvd = files[-1]
    frames = export.read_pvd(pvd)
    np.testing.assert_array_equal([t for t, _ in frames], chute_series.history_axis)
    reader = pv.get_reader(pvd)
    np.testing.assert_allclose(reader.time_values, chute_series.history_axis)
    for (t, mesh), t_saved, phi in zip(ins.load(pvd), chute_series.history_axis,
                                       chute_series.history):
        assert t == t_saved
        np.testing.assert_array_equal(mesh.cell_data["c_a1"], phi[0])


def test_interrupted_write_leaves_no_partial_file(tmp_path, monkeypatch, heap_result):
    target = tmp_path / "heap.vtu"

    def broken(path, mesh, file_format=None):
        with open(path, "w") as fh:
            fh.write("<VTKFile")            # a truncated file ...
        raise KeyboardInterrupt             # ... and the run is interrupted

    monkeypatch.setattr(meshio, "write", broken)
    with pytest.raises(KeyboardInterrupt):
        export.export_result(heap_result, tmp_path / "heap")
    assert not target.exists()
    assert os.listdir(tmp_path) == []


def test_saved_result_round_trip(tmp_path, heap_result, chute_series):
    for result in (heap_result, chute_series, solve_steady([1, 2], [0.5, 0.5], 5.0)):
        path = save_result(result, tmp_path / type(result).__name__)
        back = load_result(path)
        assert type(back) is type(result)
        np.testing.assert_array_equal(back.phi, result.phi)
        np.testing.assert_array_equal(back.classes.diameters, result.classes.diameters)
        assert back.parameters == result.parameters
        assert back.versions["fipy_seg"] == result.versions["fipy_seg"]
        if result.history is not None:
            np.testing.assert_array_equal(back.history, result.history)
        assert path.with_suffix(".json").exists()
    assert load_result(tmp_path / "HeapResult.npz").versions["fipy"]


def test_stopped_and_resumed_run_matches_the_uninterrupted_run(tmp_path):
    args = dict(diameters=A, feed_fractions=[0.2, 0.3, 0.5], **FIG1, t_end=0.4, nx=10, nz=4,
                progress=False)
    full = heap.solve_transient(**args)
    ckpt = tmp_path / "ckpt.npz"

    def stop_at(t):                          # simulate a crash part-way through the run
        if t > 0.2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        heap.solve_transient(**args, rate=lambda t: (stop_at(t), 1.0)[1], checkpoint=str(ckpt),
                             checkpoint_every=3)
    assert ckpt.exists()
    resumed = heap.solve_transient(**args, checkpoint=str(ckpt), checkpoint_every=3,
                                   resume=True)
    np.testing.assert_allclose(resumed.phi, full.phi, rtol=0, atol=1e-12)
    assert resumed.diagnostics["steps"] == full.diagnostics["steps"]


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "fipy_seg.cli", *args], capture_output=True,
                          text=True, cwd=cwd)


def test_cli(tmp_path):
    assert "run a case" in _cli("--help").stdout
    assert "heap_tridisperse" in _cli("list").stdout
    assert "solver_suite" in _cli("versions").stdout
    out = tmp_path / "fig3"
    ok = _cli("run", "chute_fig3", "--quick", "--out", str(out))
    assert ok.returncode == 0, ok.stderr
    npz = out / "profile.npz"
    assert npz.exists() and (out / "fig3.png").stat().st_size > 10_000
    assert _cli("plot", str(npz), "--out", str(tmp_path / "re.png")).returncode == 0
    assert (tmp_path / "re.png").stat().st_size > 10_000
    assert _cli("export", str(npz), "--out", str(tmp_path / "p")).returncode == 0
    assert (tmp_path / "p.vtu").exists()
    bad = _cli("run", "no_such_case")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "unknown case 'no_such_case'" in bad.stderr
    bad = _cli("run", "chute_fig3", "--set", "gama=3")
    assert bad.returncode == 2 and "unknown parameter 'gama'" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    bad = _cli("run", "chute_fig3", "--quick", "--set", "Gamma=-1", "--out", str(tmp_path / "x"))
    assert bad.returncode == 2 and "Gamma must be" in bad.stderr
    assert _cli("plot", str(tmp_path / "missing.npz")).returncode == 2
