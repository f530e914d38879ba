"""Saved results, VTU/PVD export read back with meshio and pyvista (z vertical in every file,
the lab-frame series of a growing heap), revolve, checkpoints."""

import json
import os

import meshio
import numpy as np
import pytest
import pyvista as pv

from fipy_seg import cone, heap
from fipy_seg.base.atomic import atomic_path
from fipy_seg.base.paper import CONE, FIGURE1_HEAP, FIGURE1_MIXTURE
from fipy_seg.geometries.chute import solve_periodic, solve_steady
from fipy_seg.results import vtkview as view
from fipy_seg.results import vtu as export
from fipy_seg.results.pvd import SeriesWriter, read_pvd
from fipy_seg.results.storage import load_result, save_result

FIG1 = FIGURE1_HEAP
A = list(FIGURE1_MIXTURE["diameters"])


@pytest.fixture(scope="module")
def heap_result():
    return heap.solve_steady(A, [1 / 3] * 3, **FIG1, nx=30, nz=6)


@pytest.fixture(scope="module")
def chute_series():
    return solve_periodic([1.0, 2.0], [0.5, 0.5], Gamma=10.0, cells=16, t_end=0.01, steady_tol=None,
                          record=True, progress=False)


@pytest.mark.fipy
def test_result_grids_order_cells_as_fipy_does(heap_result):
    """A result's own grid (no FiPy) has FiPy's cell order: its VTK cell centres are the
    FiPy mesh's cell centres, graded grids included."""
    from fipy_seg.backends.fipy.engine import LayerMesh

    widths = np.geomspace(1.0, 3.0, 12)
    geom = heap.HeapGeometry(FIG1["L"], FIG1["delta"], FIG1["q"], 2.3, None, 5,
                             widths * FIG1["L"] / widths.sum())
    mesh = LayerMesh(geom.edges, geom.z_edges, cylindrical=False).mesh
    fipy_centres = np.asarray(mesh.cellCenters).T + [0.0, -FIG1["delta"]]
    vtk_centres = pv.wrap(geom.grid().meshio()).cell_centers().points[:, :2]
    np.testing.assert_allclose(vtk_centres, fipy_centres, atol=1e-12)


def test_revolved_volume_is_two_pi_r_da():
    r_edges, z_edges = np.linspace(0.3, 1.3, 6), np.linspace(-0.3, 0.0, 4)
    X, Y = np.meshgrid(r_edges, z_edges)
    points, quads = export._quads(X, Y)
    m = meshio.Mesh(points, [("quad", quads)])
    cells = quads.shape[0]
    area_r = 0.5 * (r_edges[1:] ** 2 - r_edges[:-1] ** 2) * 0.1          # per radian
    for segments, angle in ((12, 2 * np.pi), (7, np.pi / 2)):
        rev, data = export.revolve(m, {"c": np.ones(cells), "u": np.ones((cells, 3))},
                                   segments=segments, angle=angle)
        grid = pv.UnstructuredGrid({pv.CellType.HEXAHEDRON: rev.cells[0].data}, rev.points)
        volume = grid.compute_cell_sizes(length=False, area=False).cell_data["Volume"]
        assert volume.min() > 0                                 # hexahedra not inverted
        assert volume.sum() == pytest.approx(angle * area_r.sum() * 3, rel=1e-9)
        assert data["c"].shape == (cells * segments,)
        assert data["u"].shape == (cells * segments, 3)


def test_result_export_has_named_arrays_with_units(tmp_path, heap_result):
    files = export.export_result(heap_result, tmp_path / "heap")
    grid = pv.read(files[0])
    assert view.class_names(grid) == ["c_1mm", "c_2mm", "c_3mm"]
    np.testing.assert_array_equal(view.pick_class(grid, 0), heap_result.phi[0].ravel())
    for name in ("d_mean_mm", "d32_mm", "segregation_index", "velocity_m_s", "w_p_1mm_m_s"):
        assert name in grid.cell_data
    np.testing.assert_allclose(grid.cell_data["d_mean_mm"],
                               1e3 * np.tensordot(heap_result.classes.diameters, heap_result.phi,
                                                  1).ravel())
    # the deposit probed at the centres of the base cells (of the graded grid) matches the
    # result's deposit
    z_base = heap_result.grid.centres(1)[0]
    probe = pv.PolyData(np.column_stack([heap_result.x, np.zeros(heap_result.x.size),
                                         np.full(heap_result.x.size, z_base)])).sample(grid)
    np.testing.assert_allclose(probe["c_1mm"], heap_result.deposit[0], atol=1e-12)
    assert heap_result.x.size > 30                      # graded towards the inlet


@pytest.fixture(scope="module")
def heap_growing():
    """A tridisperse heap fed for 2 s, a frame and a bed layer every 0.5 s."""
    return heap.solve_transient(A, [0.2, 0.3, 0.5], **FIG1, t_end=2.0, nx=16, nz=6,
                                output_every=0.5, record=True, progress=False)


def _flat_in_y(mesh) -> bool:
    return not np.asarray(mesh.points)[:, 1].any()


def test_every_file_has_z_vertical(tmp_path, heap_result, chute_series):
    """2D files lie in the x-z plane (every point's y is 0), z across the layer from
    -delta to 0 (the chute: z/delta from -1 to 0), the velocity (u, 0, w); the x10 view is
    10 delta thick in z; a series streamed on a solver grid (as a run streams it) too."""
    delta = FIG1["delta"]
    grid = pv.read(export.export_result(heap_result, tmp_path / "heap")[0])
    assert _flat_in_y(grid)
    assert grid.bounds[4:] == pytest.approx((-delta, 0.0), abs=1e-15)
    assert grid.bounds[:2] == pytest.approx((0.0, FIG1["L"]), abs=1e-15)
    velocity = grid.cell_data["velocity_m_s"]
    np.testing.assert_array_equal(velocity[:, 1], 0.0)
    np.testing.assert_array_equal(velocity[:, [0, 2]], heap_result.grid.velocity.T)
    for _, frame in view.load(export.export_result(chute_series, tmp_path / "chute")[-1]):
        assert _flat_in_y(frame) and frame.bounds[4:] == pytest.approx((-1.0, 0.0))
    views = {f.name: pv.read(f) for f in export.export_layer_views(heap_result,
                                                                  tmp_path / "heap")}
    assert set(views) == {"heap_layer_x10.vtu", "heap_bed.vtu", "heap_lab.vtu"}
    assert all(_flat_in_y(v) for v in views.values())
    assert views["heap_layer_x10.vtu"].bounds[4:] == pytest.approx((-10 * delta, 0.0))
    # the lab view's top falls from the inlet to the wall at the angle of repose
    top = views["heap_lab.vtu"].bounds[5]
    assert top == pytest.approx(delta + heap_result.steady_bed().thickness.sum(0).max())
    writer = SeriesWriter(tmp_path / "run")
    assert _flat_in_y(pv.read(writer.write_frame(0.0, heap_result.grid.meshio(),
                                                  heap_result.cell_data(heap_result.phi))))


def _areas(mesh) -> tuple[float, float]:
    """Areas [m^2] of a lab-frame frame's bed and flowing layer."""
    area = mesh.compute_cell_sizes(length=False, volume=False).cell_data["Area"]
    flowing = mesh.cell_data["flowing"] == 1
    return float(area[~flowing].sum()), float(area[flowing].sum())


def test_the_lab_series_grows_the_heap_as_it_is_fed(tmp_path, heap_growing):
    """Each frame of the lab-frame series holds the bed deposited by its time under the
    flowing layer: frames at the history's times, the bed's area (per unit gap width) the
    volume fed by then, q t (measured to 2.3e-15 relative), under a layer of area L delta
    (to 4e-18 m^2), the heap's top rising by the bed's thickness, points in the x-z
    plane."""
    files = export.export_lab_series(heap_growing, path=tmp_path / "heap_lab_series")
    assert files[-1].name == "heap_lab_series.pvd"
    frames = view.load(files[-1])
    np.testing.assert_array_equal([t for t, _ in frames], heap_growing.history_axis)
    fed = sum(heap_growing.diagnostics["fed_volume"])        # q t_end, per unit gap width
    assert fed == pytest.approx(FIG1["q"] * 2.0, rel=1e-12)
    tops = []
    for t, mesh in frames:
        bed, layer = _areas(mesh)
        assert bed == pytest.approx(fed * t / 2.0, rel=1e-12, abs=1e-18)
        assert layer == pytest.approx(FIG1["L"] * FIG1["delta"], rel=1e-12)
        assert _flat_in_y(mesh)
        tops.append(mesh.bounds[5])
    np.testing.assert_allclose(np.diff(tops), heap_growing.bed.thickness[:, 0], rtol=1e-12)
    assert np.isnan(mesh.cell_data["deposited_at_s"][mesh.cell_data["flowing"] == 1]).all()
    moving = mesh.cell_data["velocity_m_s"][mesh.cell_data["flowing"] == 0]
    assert not moving.any()                                   # the bed does not move


def test_a_steady_heap_grows_its_steady_bed(tmp_path, heap_result):
    """Without history, the series lays down the steady bed layer by layer: frame k's bed
    area is the deposition rate times L times its time (measured to 4e-16)."""
    frames = view.load(export.export_lab_series(heap_result, path=tmp_path / "s")[-1])
    bed = heap_result.steady_bed()
    np.testing.assert_allclose([t for t, _ in frames], bed.time[1:])
    for t, mesh in frames:
        assert _areas(mesh)[0] == pytest.approx(heap_result.deposition_rate * FIG1["L"] * t,
                                                rel=1e-12)


def test_a_revolved_cone_series_holds_the_volume_fed(tmp_path):
    """The cone's frames revolved into 3D: the bed's volume at frame k is the volume fed by
    then onto the annulus the layer covers (2 pi times the fed volume per radian, measured
    to 3.3e-15 relative), the flowing layer's pi (R^2 - r_feed^2) delta throughout (to
    2.4e-15)."""
    result = cone.solve_transient(A, [0.2, 0.3, 0.5], **CONE, t_end=1.0, nr=12, nz=4,
                                  output_every=0.5, record=True, progress=False)
    files = export.export_lab_series(result, path=tmp_path / "cone_lab", segments=16,
                                     turn=2 * np.pi)
    fed = 2 * np.pi * sum(result.diagnostics["fed_volume"])
    for t, mesh in view.load(files[-1]):
        volume = mesh.compute_cell_sizes(length=False, area=False).cell_data["Volume"]
        flowing = mesh.cell_data["flowing"] == 1
        assert volume[~flowing].sum() == pytest.approx(fed * t / 1.0, rel=1e-12, abs=1e-18)
        assert volume[flowing].sum() == pytest.approx(
            np.pi * (CONE["R"] ** 2 - CONE["r_feed"] ** 2) * CONE["delta"], rel=1e-12)


def test_a_transient_without_history_has_no_lab_series(tmp_path):
    r = heap.solve_transient(A, [1 / 3] * 3, **FIG1, t_end=0.5, nx=8, nz=4, output_every=0.25,
                             progress=False)
    with pytest.raises(ValueError, match="record=True"):
        export.export_lab_series(r, path=tmp_path / "none")


def test_every_frame_and_layer_is_measured_against_the_feed_entering_then(tmp_path):
    """A feed of 60/30/10 % that stops on [0.5, 1) s and resumes as 10/30/60 %: the bed's
    layers (the pause one empty) and the history's frames each take the feed entering
    while they were laid or reached, a pause the feed before it (what the pause feeds
    measures 4e-19, round-off, not a composition), and every file's segregation_index
    follows: the layer's time series, the lab-frame series' bed and flowing layer."""
    from fipy_seg.results.result import segregation_index

    old, new = [0.6, 0.3, 0.1], [0.1, 0.3, 0.6]
    r = heap.solve_transient(A, lambda t: old if t < 1.0 else new, **FIG1, t_end=1.5, nx=12,
                             nz=4, grading="uniform", breakpoints=(0.5, 1.0),
                             rate=lambda t: 0.0 if 0.5 <= t < 1.0 else 1.0,
                             output_every=0.25, record=True, progress=False)
    np.testing.assert_array_equal(r.bed.time, [0, 0.25, 0.5, 1.0, 1.25, 1.5])
    assert not r.bed.thickness[2].any()                              # the pause
    layers = np.array([old, old, old, new, new]).T
    frames = np.array([old] * 5 + [new] * 2).T                       # 0, 0.25 .. 1.5 s
    # what was fed per interval is accounted to the stages' tolerance (1e-8 by default)
    np.testing.assert_allclose(r.layer_feed(), layers, rtol=0, atol=1e-7)  # measured 1.3e-8
    np.testing.assert_allclose(r.frame_feed(), frames, rtol=0, atol=1e-7)  # 1.3e-8
    series = view.load(export.export_result(r, tmp_path / "heap")[-1])
    for k, (_, mesh) in enumerate(series):
        np.testing.assert_allclose(mesh.cell_data["segregation_index"],
                                   segregation_index(r.history[k].reshape(3, -1),
                                                     frames[:, k]), atol=1e-7)
    lab = view.load(export.export_lab_series(r, path=tmp_path / "lab")[-1])
    # the pause's empty layer holds no grains: NaN statistics
    bed = np.where(r.bed.thickness > 0, segregation_index(r.bed.phi, layers[:, :, None]),
                   np.nan).ravel()
    for k, (t, mesh) in enumerate(lab):
        flowing = mesh.cell_data["flowing"] == 1
        index = mesh.cell_data["segregation_index"]
        np.testing.assert_allclose(index[flowing], segregation_index(
            r.history[k].reshape(3, -1), frames[:, k]), atol=1e-7)        # 1.3e-8
        np.testing.assert_allclose(index[~flowing], bed[:(~flowing).sum()], atol=1e-7)


def test_export_keeps_the_whole_file_name(tmp_path, heap_result):
    first = export.export_result(heap_result, tmp_path / "run_Gamma-0.5")[0]
    second = export.export_result(heap_result, tmp_path / "run_Gamma-0.7")[0]
    assert first.name == "run_Gamma-0.5.vtu" and second.name == "run_Gamma-0.7.vtu"


def test_pvd_lists_every_frame_with_its_time(tmp_path, chute_series):
    files = export.export_result(chute_series, tmp_path / "chute")
    pvd = files[-1]
    frames = read_pvd(pvd)
    np.testing.assert_array_equal([t for t, _ in frames], chute_series.history_axis)
    reader = pv.get_reader(pvd)
    np.testing.assert_allclose(reader.time_values, chute_series.history_axis)
    for (t, mesh), t_saved, phi in zip(view.load(pvd), chute_series.history_axis,
                                       chute_series.history):
        assert t == t_saved
        np.testing.assert_array_equal(mesh.cell_data["c_a1"], phi[0])


def test_interrupted_write_leaves_no_partial_file(tmp_path, monkeypatch, heap_result):
    def broken(path, mesh, file_format=None):
        with open(path, "w") as fh:
            fh.write("<VTKFile")            # a truncated file ...
        raise KeyboardInterrupt             # ... and the run is interrupted

    monkeypatch.setattr(meshio, "write", broken)
    with pytest.raises(KeyboardInterrupt):
        export.export_result(heap_result, tmp_path / "heap")
    assert os.listdir(tmp_path) == []


def test_stale_temporary_files_of_a_killed_write_are_cleaned(tmp_path):
    target = tmp_path / "table.csv"
    stale = tmp_path / ".table.csv.abc123.part"
    stale.write_text("half a table")
    old = os.path.getmtime(stale) - 2 * 3600
    os.utime(stale, (old, old))
    fresh = tmp_path / ".table.csv.def456.part"      # a concurrent writer's: left alone
    fresh.write_text("being written")
    with atomic_path(target) as tmp:
        open(tmp, "w").write("x,y\n")
    assert target.exists() and not stale.exists() and fresh.exists()


def test_saved_result_round_trip(tmp_path, heap_result, chute_series):
    for result in (heap_result, chute_series, solve_steady([1, 2], [0.5, 0.5], Gamma=5.0)):
        path = save_result(result, tmp_path / type(result).__name__)
        back = load_result(path)
        assert type(back) is type(result)
        np.testing.assert_array_equal(back.phi, result.phi)
        np.testing.assert_array_equal(back.grid.edges[0], result.grid.edges[0])
        np.testing.assert_array_equal(back.classes.diameters, result.classes.diameters)
        assert back.parameters == result.parameters
        assert back.versions["fipy_seg"] == result.versions["fipy_seg"]
        if result.history is not None:
            np.testing.assert_array_equal(back.history, result.history)
        assert path.with_suffix(".json").exists()


def test_a_transient_with_its_bed_round_trips(tmp_path):
    r = heap.solve_transient(A, [1 / 3] * 3, **FIG1, t_end=0.5, nx=12, nz=4, output_every=0.25,
                             progress=False)
    back = load_result(save_result(r, tmp_path / "heap"))
    np.testing.assert_array_equal(back.bed.phi, r.bed.phi)
    np.testing.assert_array_equal(back.bed.thickness, r.bed.thickness)


def test_files_of_the_earlier_layout_still_load(tmp_path, heap_result):
    """A result saved without its grid (the first format) gets one rebuilt from its
    parameters; the cone kept R in its "L"."""
    meta = {"kind": "cone", "parameters": {"R": 0.5, "r_feed": 0.03, "delta": 0.01,
                                           "Q": 8.7e-4, "k": 2.3},
            "diagnostics": {}, "versions": {"fipy_seg": "0.1.0"}, "L": 0.5}
    x = np.linspace(0.03, 0.5, 9)[:-1] + 0.47 / 16
    z = -0.01 + (np.arange(4) + 0.5) * 0.0025
    phi = np.full((2, 4, 8), 0.5)
    path = tmp_path / "old.npz"
    np.savez(path, x=x, z=z, phi=phi, diameters=[1e-3, 2e-3], fractions=[0.5, 0.5],
             meta_json=np.array(json.dumps(meta)))
    back = load_result(path)
    assert type(back).__name__ == "ConeResult" and back.R == 0.5
    np.testing.assert_allclose(back.r, x)
    assert back.deposition_rate == pytest.approx(8.7e-4 / (np.pi * 0.25))


@pytest.mark.parametrize("content, match", [
    (b"not a zip file at all", "not a readable NPZ"),
    (None, "missing"),
    ("kind", "unknown kind 'table'"),
    ("shape", "phi must have shape"),
    ("nan", "non-finite"),
])
def test_load_rejects_files_that_are_not_results(tmp_path, heap_result, content, match):
    path = tmp_path / "bad.npz"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        good = save_result(heap_result, tmp_path / "good")
        with np.load(good) as data:
            arrays = dict(data)
        if content is None:
            del arrays["meta_json"]
        elif content == "kind":
            meta = json.loads(str(arrays["meta_json"]))
            arrays["meta_json"] = np.array(json.dumps({**meta, "kind": "table"}))
        elif content == "shape":
            arrays["phi"] = arrays["phi"][:, :, :5]
        else:
            arrays["phi"] = arrays["phi"] * np.nan
        np.savez(path, **arrays)
    with pytest.raises(ValueError, match=match) as err:
        load_result(path)
    assert str(path) in str(err.value)


def test_stopped_and_resumed_run_matches_the_uninterrupted_run(tmp_path):
    args = dict(diameters=A, feed_fractions=[0.2, 0.3, 0.5], **FIG1, t_end=0.4, nx=10, nz=4,
                progress=False)
    full = heap.solve_transient(**args)
    ckpt = tmp_path / "ckpt.npz"

    from fipy_seg.geometries.fed_layer import LayerTransient

    stage = LayerTransient.stage

    def crashing(self, sigma, rhs, guess, t):     # a crash part-way through the run
        if t > 0.2:
            raise KeyboardInterrupt
        return stage(self, sigma, rhs, guess, t)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(LayerTransient, "stage", crashing)
        with pytest.raises(KeyboardInterrupt):
            heap.solve_transient(**args, checkpoint=ckpt, checkpoint_every=3)
    assert ckpt.exists()
    resumed = heap.solve_transient(**args, checkpoint=ckpt, checkpoint_every=3, resume=True)
    np.testing.assert_allclose(resumed.phi, full.phi, rtol=0, atol=1e-12)
    assert resumed.diagnostics["steps"] == full.diagnostics["steps"]
    # the bed's layers and what was fed while each was laid survive the checkpoint
    np.testing.assert_allclose(resumed.bed.fed, full.bed.fed, rtol=0, atol=4e-14)  # 4.1e-15
    np.testing.assert_allclose(resumed.bed.thickness, full.bed.thickness, rtol=0,
                               atol=2e-13)                                 # 1.8e-14


def test_resuming_a_finished_run_returns_it_unchanged(tmp_path):
    ckpt = tmp_path / "done.npz"
    args = dict(diameters=[1.0, 2.0], fractions=[0.5, 0.5], Gamma=10.0, cells=16, t_end=0.05,
                steady_tol=None, checkpoint=ckpt, progress=False)
    first = solve_periodic(**args)
    again = solve_periodic(**args, resume=True)
    np.testing.assert_array_equal(again.phi, first.phi)
    assert again.diagnostics["time"] == pytest.approx(0.05)
    assert again.diagnostics["steps"] == first.diagnostics["steps"]
    with pytest.raises(ValueError, match="after t_end"):
        solve_periodic(**{**args, "t_end": 0.02}, resume=True)


def test_resuming_with_another_problem_is_an_error(tmp_path):
    ckpt = tmp_path / "c.npz"
    args = dict(diameters=[1.0, 2.0], fractions=[0.5, 0.5], cells=16, t_end=0.02,
                steady_tol=None, checkpoint=ckpt, progress=False)
    solve_periodic(**args, Gamma=10.0)
    with pytest.raises(ValueError, match="belongs to another problem"):
        solve_periodic(**args, Gamma=20.0, resume=True)
    with pytest.raises(ValueError, match="belongs to another problem"):
        solve_periodic(**{**args, "fractions": [0.4, 0.6]}, Gamma=10.0, resume=True)


def test_the_bed_views_lie_at_the_problems_angle(tmp_path):
    """The lab-coordinate views take the slope the problem was solved with (its recorded
    ``angle``, kept through a save): the bed's lower surface (the initial surface) and its
    upper surface both fall at -tan(35 degrees) against the closed form (measured 3.3e-16
    and 1.1e-16 relative, a least-squares line through the points read back; 27 degrees
    would be 0.37 off); a result
    recording no angle (saved before problems had one) lies at ANGLE_OF_REPOSE, 27 degrees,
    and an angle given overrides the record."""
    import dataclasses

    r = heap.solve_steady(A, [1 / 3] * 3, **FIG1, nx=16, nz=4, grading="uniform", angle=35.0)
    assert r.parameters["angle"] == 35.0

    def slopes(result, name, **kw):
        files = export.export_layer_views(result, tmp_path / name, **kw)
        points = meshio.read(files[1]).points                          # <name>_bed.vtu
        x = np.unique(points[:, 0])
        ends = [[f(points[points[:, 0] == v, 2]) for v in x] for f in (np.min, np.max)]
        return [np.polyfit(x, z, 1)[0] for z in ends]

    back = load_result(save_result(r, tmp_path / "heap35"))
    for result in (r, back):
        np.testing.assert_allclose(slopes(result, "a35"), -np.tan(np.radians(35.0)),
                                   rtol=3e-15)
    old = dataclasses.replace(r, parameters={k: v for k, v in r.parameters.items()
                                             if k != "angle"})
    np.testing.assert_allclose(slopes(old, "old"), -np.tan(np.radians(export.ANGLE_OF_REPOSE)),
                               rtol=3e-15)
    np.testing.assert_allclose(slopes(r, "given", angle=20.0), -np.tan(np.radians(20.0)),
                               rtol=3e-15)
