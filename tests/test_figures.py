"""The figures: titles that name the case, one colour scale per multi-panel figure, legends
clear of the data, discrete mixtures drawn as discrete, beds between their true layer
boundaries, math text in the DEM comparison."""

import json
from pathlib import Path

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import PolyCollection, QuadMesh  # noqa: E402

from fipy_seg import cone, heap  # noqa: E402
from fipy_seg.base.paper import CONE, FIGURE1_HEAP, FIGURE1_MIXTURE  # noqa: E402
from fipy_seg.physics.sizes import bin_distribution, distribution  # noqa: E402
from fipy_seg.results import figures as plots  # noqa: E402
from fipy_seg.results.result import Bed  # noqa: E402
from fipy_seg.results.vtu import bed_boundaries  # noqa: E402

A = list(FIGURE1_MIXTURE["diameters"])
RECORD = Path(__file__).resolve().parents[1] / "validation" / "dem"


@pytest.fixture(scope="module")
def transient():
    """A tridisperse heap fed for 2 s, a bed layer and a frame every 0.5 s."""
    return heap.solve_transient(A, [0.2, 0.3, 0.5], **FIGURE1_HEAP, t_end=2.0, nx=16, nz=6,
                                output_every=0.5, record=True, progress=False)


@pytest.fixture(scope="module")
def steady():
    """The figure-1 heap at steady state: its deposit runs from small to large grains."""
    return heap.solve_steady(A, [1 / 3] * 3, **FIGURE1_HEAP, nx=30, nz=6)


@pytest.fixture(scope="module")
def binned():
    """A steady heap fed a log-normal distribution in 8 bins of 1.5-3.5 mm (its quantiles
    vary continuously; the sizes stay inside the percolation law's fit range)."""
    classes = bin_distribution(distribution("lognormal", sigma=0.3, median=2.2), 8, 1.5,
                               3.5).scaled(1e-3)
    return heap.solve_steady(classes, None, **FIGURE1_HEAP, nx=16, nz=6)


@pytest.fixture(scope="module")
def steady_cone():
    return cone.solve_steady(A, [1 / 3] * 3, **CONE, nr=16, nz=6)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _figure(obj):
    return obj if isinstance(obj, plt.Figure) else obj.figure


def _titles(fig) -> list[str]:
    texts = [ax.get_title() for ax in fig.axes]
    return texts + ([fig._suptitle.get_text()] if fig._suptitle else [])


FIGURES = {"deposit": lambda r, **k: plots.heap_deposit(r, **k),
           "deposit_sizes": lambda r, **k: plots.deposit_sizes(r, **k),
           "fields": lambda r, **k: plots.layer_fields(r, **k),
           "bed": lambda r, **k: plots.bed_section(r, **k)}


@pytest.mark.parametrize("name", sorted(FIGURES))
def test_every_heap_and_cone_figure_names_its_case(name, transient, steady_cone):
    """Given the case's title, each figure carries it; without one, each still says what it
    shows: the geometry and the solve."""
    fig = _figure(FIGURES[name](transient, title=plots.case_title(transient,
                                                                  "heap_feed_switch")))
    assert "heap_feed_switch: bounded heap, transient to t = 2 s" in _titles(fig)
    assert "conical heap, steady" in _titles(_figure(FIGURES[name](steady_cone)))


def test_the_figures_a_case_writes_name_it_and_plot_keeps_the_title(tmp_path, monkeypatch,
                                                                     transient, capsys):
    """Every figure write_layer_outputs draws during a case's run carries the case's name
    (and a stem that is not the geometry's: ``case1``); ``fipy-seg plot`` draws it again
    with that title."""
    import dataclasses

    from fipy_seg.apps import cli
    from fipy_seg.apps.casekit import FIGURE_TITLE, write_layer_outputs
    from fipy_seg.apps.cases import case_run
    from fipy_seg.results.storage import load_result

    titles = {}
    save = plots.save
    monkeypatch.setattr(plots, "save", lambda fig, path: (
        titles.__setitem__(Path(path).name, _titles(fig)), save(fig, path)))
    result = dataclasses.replace(transient, parameters=dict(transient.parameters))
    title = "heap_feed_switch: bounded heap, transient to t = 2 s"
    with case_run("heap_feed_switch", tmp_path):
        write_layer_outputs(result, tmp_path, "heap", paraview="none")
        for name in ("deposit", "deposit_sizes", "fields", "bed"):
            assert title in titles.pop(f"heap_{name}.png"), name
        # in a sub-folder of the case's, under a stem of its own
        write_layer_outputs(result, tmp_path / "gamma", "case1", paraview="none",
                            figures=False)
    assert load_result(tmp_path / "gamma" / "case1.npz").parameters[FIGURE_TITLE] == \
        "heap_feed_switch gamma case1: bounded heap, transient to t = 2 s"
    assert not titles
    assert cli.main(["plot", str(tmp_path / "heap.npz")]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / "heap.png")
    assert titles == {"heap.png": [title]}


def test_a_panel_drawn_into_given_axes_is_titled_only_when_asked(transient):
    _, (bare, named) = plt.subplots(1, 2)
    plots.deposit_diameters(transient, ax=bare)
    plots.deposit_diameters(transient, ax=named, title="Table 1, A")
    assert bare.get_title() == "" and named.get_title() == "Table 1, A"


def test_the_fields_figure_has_one_colour_scale_and_one_colour_bar(transient):
    """Every class panel on the same (vmin, vmax), the range of the classes shown, and one
    colour bar for all of them (there was one per panel, each on its class's range)."""
    fig = plots.layer_fields(transient)
    bars = [ax for ax in fig.axes if hasattr(ax, "_colorbar")]
    panels = [ax for ax in fig.axes if ax not in bars]
    assert len(bars) == 1 and len(panels) == 3
    meshes = [c for ax in panels for c in ax.collections if isinstance(c, QuadMesh)]
    assert len(meshes) == 3
    scale = (float(transient.phi.min()), float(transient.phi.max()))
    assert {(m.norm.vmin, m.norm.vmax) for m in meshes} == {scale}
    assert (bars[0]._colorbar.norm.vmin, bars[0]._colorbar.norm.vmax) == scale


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


@pytest.mark.parametrize("which", ["discrete", "binned"])
def test_legends_cover_no_data(which, transient, binned):
    """Each legend of the deposit figures lies outside every data axes (the deposit's band
    had its legend on it)."""
    result = transient if which == "discrete" else binned
    for fig in (plots.deposit_sizes(result), plots.heap_deposit(transient).figure):
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        legends = [ax.get_legend() for ax in fig.axes if ax.get_legend()]
        assert legends
        for legend in legends:
            box = legend.get_window_extent(renderer)
            assert not any(_overlap(box, ax.get_window_extent(renderer)) for ax in fig.axes)
    band, = [c for c in plots.deposit_sizes(binned).axes[0].collections
             if isinstance(c, PolyCollection)]
    assert band.get_paths()          # the binned distribution keeps its d10-d90 band


def test_a_discrete_mixture_is_drawn_as_discrete(steady):
    """d10, d50, d90 of three classes are class diameters: drawn as levels at those
    diameters (the ticks), never a band, and no line joins two levels."""
    ax = plots.deposit_diameters(steady)
    assert not [c for c in ax.collections if isinstance(c, PolyCollection)]
    mm = 1e3 * np.asarray(A)
    np.testing.assert_allclose(ax.get_yticks(), mm)
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert set(lines) == {"$d_{10}$", "$d_{50}$", "$d_{90}$", "Sauter $d_{32}$"}
    for name in ("$d_{10}$", "$d_{50}$", "$d_{90}$"):
        y = np.asarray(lines[name].get_ydata(), float)
        assert np.isin(y[np.isfinite(y)], mm).all()
        # between two finite neighbours the value never changes: no risers
        pairs = np.isfinite(y[1:]) & np.isfinite(y[:-1])
        assert (y[1:][pairs] == y[:-1][pairs]).all()
        assert len(lines[name].get_markevery()) == 16 and lines[name].get_marker() != "None"
    # the deposit segregates: its d50 is each of the three classes somewhere
    np.testing.assert_array_equal(np.unique(steady.deposit_statistics.d50), A)


def test_the_bed_is_drawn_between_its_true_layer_boundaries(transient):
    """A bed whose layers thin towards the end wall (thickness 1 mm at the inlet to 0.5 mm
    at the wall, 3 layers): the mesh's y-edges of every column are its layers' cumulative
    thicknesses in that column, not values averaged onto the column edges, and the gaps
    between the columns are masked."""
    nx = transient.grid.shape[1]
    thickness = np.outer([1.0, 2.0, 1.0], np.linspace(1.0, 0.5, nx)) * 1e-3
    bed = Bed(along=transient.x, length=transient.L, time=np.arange(4.0),
              height=np.cumsum(thickness.mean(1)), thickness=thickness,
              phi=np.repeat(transient.deposit[:, None, :], 3, axis=1))
    ax = plots.bed_section(transient, bed=bed)
    mesh, = [c for c in ax.collections if isinstance(c, QuadMesh)]
    corners = mesh.get_coordinates()                    # (rows + 1, 2 nx, 2)
    edges = transient.grid.edges[0] / transient.L
    np.testing.assert_array_equal(corners[0, 0::2, 0], edges[:-1])
    np.testing.assert_array_equal(corners[0, 1::2, 0], edges[1:])
    for side in (0, 1):
        np.testing.assert_allclose(corners[:, side::2, 1], 1e3 * bed_boundaries(bed),
                                   rtol=1e-15)
    assert mesh.get_array().mask[:, 1::2].all() and not mesh.get_array().mask[:, 0::2].any()
    # and a transient's own bed: its 4 layers, 0.557 mm each
    ax = plots.bed_section(transient)
    mesh, = [c for c in ax.collections if isinstance(c, QuadMesh)]
    np.testing.assert_allclose(mesh.get_coordinates()[:, 0::2, 1],
                               1e3 * bed_boundaries(transient.bed), rtol=1e-15)
    assert mesh.get_coordinates().shape[0] == 5


def test_the_dem_figure_writes_math_and_keeps_its_key_off_the_data():
    """The calibrated model's name says ``gd dbar^2``: the figure writes
    $\\dot\\gamma\\,\\bar d^2$; the one key sits below the four panels."""
    from fipy_seg.dem.figures import compare_panels
    from fipy_seg.dem.presets import preset
    from fipy_seg.dem.profiles import Profiles

    summary = json.loads((RECORD / "summary.json").read_text())
    with np.load(RECORD / "profiles.npz") as data:
        profiles = Profiles.from_arrays(data, frames=summary["frames_averaged"])
    setup, _ = preset("validation")
    dem = np.nan_to_num(profiles.c[:, profiles.inside])
    models = {"no fitting (B = 0.26, DEM D)": dem,
              "calibrated (B = 0.0168, D = 0.0396 gd dbar^2)": 0.5 * (dem + 1 / 3)}
    fig = compare_panels(profiles, setup.classes, models, title="DEM periodic chute")
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    legend, = fig.legends
    texts = [t.get_text() for t in legend.get_texts()]
    assert r"calibrated (B = 0.0168, D = 0.0396 $\dot\gamma\,\bar d^2$)" in texts
    assert not any("gd dbar" in t for t in texts)
    assert not any(ax.get_legend() for ax in fig.axes)
    box = legend.get_window_extent(renderer)
    assert not any(_overlap(box, ax.get_window_extent(renderer)) for ax in fig.axes)
