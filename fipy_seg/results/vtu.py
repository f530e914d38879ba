"""Export for ParaView through meshio: results as VTU cells, time series as PVD, 3D views.

Everything is built from what a result carries (its :class:`~fipy_seg.results.grid.Grid`, classes,
S matrix, bed, and its named cell arrays :meth:`~fipy_seg.results.result.Result.cell_data`), so a
saved result exports without FiPy and without its geometry's code. Every file has z vertical
(:func:`~fipy_seg.results.pvd.upright`): a 2D file has its points at (x, 0, z).

* :func:`export_result`: the result on its own grid (``<path>.vtu``, or with a history a
  ``<path>.pvd`` index and one VTU per frame), in the layer's frame: x along the flow, z
  across it (-delta..0); the chute is a slab one depth long with z = z/delta.
* :func:`export_layer_views`: for heaps and cones, what a viewer wants without a transform: the
  layer with its thickness exaggerated (``<path>_layer_x10.vtu``), the deposited bed in lab
  coordinates (``<path>_bed.vtu``) with the flowing layer on it (``<path>_lab.vtu``), and
  for a cone the bed and the layer revolved into the 3D pile (``<path>_bed3d.vtu``,
  ``<path>_layer3d.vtu``).
* :func:`export_lab_series`: the heap or cone growing, a PVD time series in lab
  coordinates: at each saved time the bed deposited by then with the flowing layer on it.
* :func:`revolve`: an axisymmetric (r, z) quad mesh turned into 3D hexahedra whose volumes are
  exactly 2 pi r dA (a polygon of m sides with the area of the circle).

Lab coordinates: horizontal X is the position along the layer (x or r) [m], vertical Z the
height above the initial surface, a plane at the slope of the heap's or cone's surface
through the inlet (the problem's ``angle``, :func:`view_angle`), Z = h - X tan(angle) [m].
That shear keeps areas (and a cone's volumes of revolution), so a bed holds in the file
exactly the volume deposited. Each column is drawn on points of its own,
every layer between its own lower and upper surface in that column (its true boundaries:
the cumulative thicknesses, :func:`bed_boundaries`), so neighbouring columns need not meet.
Vectors map with the same shear: (u, w) along and across the layer to (u, 0, w - u tan(angle)).

Every file is written under a temporary name and renamed, so an interrupted export never
leaves a truncated file.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import meshio
import numpy as np
from numpy.typing import NDArray

from fipy_seg.base.atomic import with_suffix
from fipy_seg.results.pvd import SeriesWriter, write_vtu
from fipy_seg.results.result import Bed, LayerResult, Result, SizeStatistics

EXAGGERATION = 10.0
"""Factor on the layer thickness of the ``_layer_x10`` view."""

ANGLE_OF_REPOSE = 27.0
"""Default slope of the free surface [degrees]: of a heap's or cone's problem, and of the
lab-coordinate views of a result that records none (saved before problems had an angle)."""


def export_result(result: Result, path: str | PathLike, history: bool = True) -> list[Path]:
    """Write a result for ParaView in its layer's frame (x along the flow, z across the
    layer): ``<path>.vtu``, or with a history (and ``history``) a ``<path>.pvd`` index plus
    one VTU per saved frame. Returns the files written (an index
    last). A run that streamed its series while it went passes ``history=False``: one copy
    of each series. Each frame's ``segregation_index`` is measured against the feed entering
    at its time (:meth:`~fipy_seg.results.result.LayerResult.frame_feed`)."""
    mesh = result.grid.meshio()
    if result.history is None or not history:
        return [write_vtu(with_suffix(path, ".vtu"), mesh, result.cell_data())]
    writer = SeriesWriter(path)
    for t, phi, feed in zip(result.history_axis, result.history, _frame_references(result)):
        writer.write_frame(t, mesh, result.cell_data(phi, feed))
    return writer.files


def _frame_references(result: Result) -> NDArray:
    """The fractions each frame of a result's history is measured against (frames, n): the
    feed entering at its time for a heap or cone, the overall fractions of a chute."""
    if isinstance(result, LayerResult):
        return result.frame_feed().T
    return np.repeat(result.reference_fractions[None, :], len(result.history), axis=0)


# -- heaps and cones in lab coordinates --------------------------------------------------

def _quads(xs: NDArray, zs: NDArray) -> tuple[NDArray, NDArray]:
    """Points (rows of zs, columns of xs) of a structured quad mesh in the x-z plane whose
    vertex (j, i) is (xs[j, i], 0, zs[j, i]), and its quads in field order."""
    rows, cols = xs.shape
    points = np.column_stack([xs.ravel(), np.zeros(xs.size), zs.ravel()])
    i, j = np.meshgrid(np.arange(cols - 1), np.arange(rows - 1))
    base = (j * cols + i).ravel()
    return points, np.column_stack([base, base + 1, base + cols + 1, base + cols])


def column_corners(along_edges: NDArray, boundaries: NDArray) -> tuple[NDArray, NDArray]:
    """Corners (rows + 1, 2 columns) of cells stacked in columns that share no points: the
    x of column i's two edges side by side, each row at its column's height ``boundaries``
    (rows + 1, columns). The cells between neighbouring columns have zero width: every
    even cell is a column's, every odd one a gap to leave out (or mask)."""
    x = np.repeat(np.asarray(along_edges, dtype=float), 2)[1:-1]
    heights = np.repeat(np.asarray(boundaries, dtype=float), 2, axis=1)
    return np.broadcast_to(x, heights.shape), heights


def lab_section(along_edges: NDArray, boundaries: NDArray, angle: float) -> meshio.Mesh:
    """Quads of cells stacked in columns, in lab coordinates: column i spans
    ``along_edges[i]..[i + 1]`` horizontally (X [m]), its cell j the heights
    ``boundaries[j, i]..[j + 1, i]`` [m] above the surface Z = -X tan(angle) through the
    inlet, on points of its own (:func:`column_corners`); cells in field order (rows of
    columns)."""
    X, H = column_corners(along_edges, boundaries)
    points, quads = _quads(X, H - X * math.tan(math.radians(angle)))
    rows, cols = H.shape[0] - 1, H.shape[1] // 2
    return meshio.Mesh(points, [("quad", quads.reshape(rows, 2 * cols - 1, 4)[:, ::2]
                                 .reshape(-1, 4))])


def _stacked(thickness: NDArray) -> NDArray:
    """Heights (rows + 1, columns) of the boundaries of cells of ``thickness`` (rows,
    columns) stacked from 0 in each column: the cumulative thicknesses."""
    return np.concatenate([np.zeros((1, thickness.shape[1])), np.cumsum(thickness, axis=0)])


def bed_boundaries(bed: Bed) -> NDArray:
    """Heights (layers + 1, nx) [m] above the initial surface of the lower and upper surface
    of each deposited layer in each column: its true boundaries, the cumulative
    thicknesses."""
    return _stacked(bed.thickness)


def bed_data(result: LayerResult, bed: Bed) -> dict[str, NDArray]:
    """Cell arrays of a bed section (layers x columns, field order); each layer's
    ``segregation_index`` against the feed it was laid from
    (:meth:`~fipy_seg.results.result.LayerResult.layer_feed`). A mixture of species adds,
    as :meth:`~fipy_seg.results.result.Result.cell_data` does, each species' local mass
    fraction ``m_<class>`` and the volume-weighted material density ``rho_mean_kg_m3``. The
    cells of a layer laid while nothing was fed (zero thickness, no grains) have NaN size
    statistics (and mass fractions and mean density)."""
    flat = bed.phi.reshape(result.classes.n, -1)
    data = {f"c_{name}": flat[i] for i, name in enumerate(result.class_names)}
    feed = np.repeat(result.layer_feed(bed), bed.phi.shape[2], axis=1)
    empty = ~(bed.thickness > 0).ravel()
    with np.errstate(invalid="ignore", divide="ignore"):     # 0/0 in the empty cells
        statistics = SizeStatistics.of(result.classes, flat, feed).arrays()
        statistics.update(_species_arrays(result, flat))
    for values in statistics.values():
        values[empty] = np.nan
    data.update(statistics)
    mid = 0.5 * (bed.time[1:] + bed.time[:-1])
    data["deposited_at_s"] = np.repeat(mid, bed.phi.shape[2])
    return data


def _species_arrays(result: LayerResult, flat: NDArray) -> dict[str, NDArray]:
    """For a mixture of species, each species' mass fraction ``m_<class>`` in the mixtures
    ``flat`` (n, cells) and their ``rho_mean_kg_m3``; nothing for a size-only result."""
    rho = result.densities
    if rho is None:
        return {}
    m = result.mass_fractions_of(flat)
    return {**{f"m_{name}": m[i] for i, name in enumerate(result.class_names)},
            "rho_mean_kg_m3": rho @ flat}


@dataclass
class _Stack:
    """Cells stacked in the columns of a heap or cone: the bed, or the flowing layer on it.

    ``edges`` (columns + 1) along the layer [m]; ``base`` (columns,) the height of the
    stack's bottom above the initial surface [m]; ``thickness`` (rows, columns) [m];
    ``data`` its cell arrays in field order (rows of columns)."""

    edges: NDArray
    base: NDArray
    thickness: NDArray
    data: dict[str, NDArray]

    @property
    def boundaries(self) -> NDArray:
        """Heights (rows + 1, columns) of the cells' lower and upper surfaces [m]."""
        return self.base + _stacked(self.thickness)

    @property
    def top(self) -> NDArray:
        return self.base + self.thickness.sum(axis=0)

    def section(self, angle: float) -> meshio.Mesh:
        return lab_section(self.edges, self.boundaries, angle)

    def coarse(self, measure: NDArray, rows: NDArray, cols: NDArray) -> "_Stack":
        """The stack on a coarser grid, between the kept edge indices ``rows`` (of the
        boundaries) and ``cols`` (of the column edges): base and thickness averaged over the
        merged columns' base areas ``measure`` (columns,), so each coarse cell keeps the
        merged cells' volume, and cell arrays averaged over the merged cells' volumes."""
        area = np.add.reduceat(measure, cols[:-1])
        volume = np.add.reduceat(np.add.reduceat(self.thickness * measure, rows[:-1], axis=0),
                                 cols[:-1], axis=1)
        return _Stack(self.edges[cols], np.add.reduceat(self.base * measure, cols[:-1]) / area,
                      volume / area, _block_means(self.data, self.thickness * measure, rows,
                                                  cols))


    def first(self, rows: int) -> "_Stack":
        """The stack's lowest ``rows`` rows of cells."""
        cells = rows * self.thickness.shape[1]
        return _Stack(self.edges, self.base, self.thickness[:rows],
                      {k: v[:cells] for k, v in self.data.items()})


def _bed_stack(result: LayerResult, bed: Bed | None) -> _Stack:
    """The layers of ``bed`` (None: no bed) as a stack."""
    edges, nx = result.grid.edges[0], result.grid.shape[1]
    if bed is None:
        return _Stack(edges, np.zeros(nx), np.zeros((0, nx)), {})
    return _Stack(edges, np.zeros(nx), bed.thickness, bed_data(result, bed))


def _lab_vectors(data: Mapping[str, NDArray], angle: float) -> dict[str, NDArray]:
    """Cell arrays with the vectors (cells, 3) in the layer's (along, across, 0) components
    mapped into lab coordinates by the shear of the sections: (u, 0, w - u tan(angle))."""
    slope = math.tan(math.radians(angle))
    out = {}
    for name, values in data.items():
        v = np.asarray(values, dtype=float)
        out[name] = (np.column_stack([v[:, 0], np.zeros(len(v)), v[:, 1] - slope * v[:, 0]])
                     if v.ndim == 2 else v)
    return out


def _layer_stack(result: LayerResult, base: NDArray, phi: NDArray, feed: NDArray,
                 angle: float) -> _Stack:
    """The flowing layer with the state ``phi`` at its true thickness on the heights
    ``base`` (the bed's top), carrying the view arrays (:func:`_view_arrays`), its
    segregation index against ``feed`` (n,), the feed entering at its time."""
    dz = result.grid.widths(1)
    data = _lab_vectors(_view_arrays(result.cell_data(phi, feed), result.classes.n), angle)
    return _Stack(result.grid.edges[0], base, np.repeat(dz[:, None], base.size, axis=1), data)


def _revolved(result: LayerResult, stack: _Stack, rows: NDArray, angle: float, segments: int,
              turn: float) -> tuple[meshio.Mesh, dict[str, NDArray]]:
    """A stack of a cone on the views' coarser grid (at most :data:`VIEW_CELLS` columns, the
    kept boundary indices ``rows``) revolved through ``turn`` radians."""
    cols = _view_edges(result.grid.edges[0], VIEW_CELLS[0])
    coarse = stack.coarse(result.base_measure, rows, cols)
    return revolve(coarse.section(angle), _view_arrays(coarse.data, result.classes.n),
                   segments, turn)


def _layer_rows(result: LayerResult) -> NDArray:
    """Boundary indices of the flowing layer kept in the revolved views."""
    return _view_edges(result.grid.edges[1], VIEW_CELLS[1])


def view_angle(result: LayerResult, angle: float | None = None) -> float:
    """The slope [degrees] of the surface the lab-coordinate views lie on: ``angle`` when
    given, else the problem's ``angle`` recorded in the result's parameters, else
    :data:`ANGLE_OF_REPOSE` (a result saved before problems had one). Checked as the
    problems check it: 0 <= angle < 90."""
    from fipy_seg.base.checks import in_range

    if angle is None:
        angle = result.parameters.get("angle", ANGLE_OF_REPOSE)
    return in_range("angle", angle, 0.0, 90.0, "degrees", closed=(True, False))


def _check_view(result: LayerResult, angle: float | None, segments: int | None) -> float:
    """The views' :func:`view_angle`, ``segments`` checked."""
    from fipy_seg.base.checks import integer

    if segments is not None:
        integer("segments", segments, 3)
    return view_angle(result, angle)


def export_layer_views(result: LayerResult, path: str | PathLike,
                       angle: float | None = None, bed: Bed | None = None,
                       segments: int = 48, turn: float = 1.5 * np.pi) -> list[Path]:
    """Views of a heap or cone a viewer can read without a transform.

    Writes ``<path>_layer_x10.vtu`` (the layer in its own frame, thickness x
    :data:`EXAGGERATION`), and in lab coordinates (module docstring), on a surface at
    ``angle`` degrees (default: the problem's, :func:`view_angle`), the bed
    ``<path>_bed.vtu`` (``bed``, default: the result's own
    :attr:`~fipy_seg.results.result.LayerResult.bed`, else the bed a steady feed lays down in
    the time it takes to build 5 layer depths,
    :meth:`~fipy_seg.results.result.LayerResult.steady_bed`), each layer between its true
    boundaries, with the flowing layer on top of it at its true thickness
    (``<path>_lab.vtu``). For a cone, the bed and the layer revolved through ``turn``
    radians in ``segments`` pieces (``<path>_bed3d.vtu``, ``<path>_layer3d.vtu``, on a grid
    of at most :data:`VIEW_CELLS` cells; arrays: :func:`_view_arrays`). The bed's
    ``segregation_index`` is measured against the feed each layer was laid from, the
    layer's against the feed entering at the result's time. Returns the files written.
    """
    angle = _check_view(result, angle, segments)
    bed = bed if bed is not None else (result.bed or result.steady_bed())
    base = Path(path)
    thick = result.grid.meshio()
    # the layer's own frame has y across the layer; write_vtu turns it upright (z)
    thick.points[:, 1] *= EXAGGERATION
    # the views are for looking: size statistics and a few classes (the whole field is in
    # the result's own VTU and NPZ)
    ldata = _view_arrays(result.cell_data(), result.classes.n)
    files = [write_vtu(base.with_name(base.name + "_layer_x10.vtu"), thick, ldata)]
    bed_stack = _bed_stack(result, bed)
    layer = _layer_stack(result, bed_stack.top, result.phi, result.current_feed, angle)
    for stack, suffix in ((bed_stack, "_bed.vtu"), (layer, "_lab.vtu")):
        files.append(write_vtu(base.with_name(base.name + suffix), stack.section(angle),
                               stack.data))
    if result.grid.axisymmetric:
        for stack, rows, suffix in ((bed_stack, np.arange(bed.thickness.shape[0] + 1),
                                     "_bed3d.vtu"),
                                    (layer, _layer_rows(result), "_layer3d.vtu")):
            mesh, data = _revolved(result, stack, rows, angle, segments, turn)
            files.append(write_vtu(base.with_name(base.name + suffix), mesh, data))
    return files


def _merge(parts: Sequence[tuple[meshio.Mesh, Mapping[str, NDArray]]]
           ) -> tuple[meshio.Mesh, dict[str, NDArray]]:
    """Meshes of one cell type joined into one, with the union of their cell arrays: a part
    without a vector array has zero vectors there (the bed does not move), one without a
    scalar NaN (the flowing layer was not deposited)."""
    offsets = np.cumsum([0] + [len(m.points) for m, _ in parts])
    cells = np.concatenate([m.cells[0].data + o for (m, _), o in zip(parts, offsets)])
    shapes = {name: np.shape(v)[1:] for _, d in parts for name, v in d.items()}
    data = {}
    for name, shape in shapes.items():
        fill = 0.0 if shape else np.nan
        data[name] = np.concatenate([
            np.asarray(d[name], dtype=float) if name in d
            else np.full((len(m.cells[0].data),) + shape, fill) for m, d in parts])
    points = np.concatenate([m.points for m, _ in parts])
    return meshio.Mesh(points, [(parts[0][0].cells[0].type, cells)]), data


def export_lab_series(result: LayerResult, *, path: str | PathLike,
                      angle: float | None = None, bed: Bed | None = None,
                      segments: int | None = None, turn: float = 1.5 * np.pi) -> list[Path]:
    """The heap or cone growing, as ParaView plays it: a PVD time series ``<path>.pvd`` and
    one VTU per frame (``<path>_0000.vtu`` ...), in lab coordinates (module docstring).

    Each frame, at a time of the result's history [s], holds the bed deposited by then (its
    layers that ended at or before the frame, between their true boundaries) and the
    flowing layer of that time on it; the cell array ``flowing`` is 1 in the layer, 0 in the
    bed. A steady result without history grows its
    :meth:`~fipy_seg.results.result.LayerResult.steady_bed` (or ``bed``) layer by layer under
    its steady layer, one frame at each layer's end. The surface is at ``angle`` degrees
    (default: the problem's, :func:`view_angle`); with ``segments``, a cone's frames are
    revolved through ``turn`` radians into the 3D pile on the views' coarser grid
    (:data:`VIEW_CELLS`). Returns the files written, the index last. ``ValueError`` for a
    transient without a history (solved without ``record=True``): its flowing layer at
    earlier times is not known.

    Cell arrays: those of the views (:func:`_view_arrays`: at most :data:`VIEW_CLASSES`
    concentrations ``c_...``, the size statistics in mm, ``segregation_index``: in the bed
    against the feed each layer was laid from, in the flowing layer against the feed
    entering at the frame's time), ``velocity_m_s`` [m/s] in lab components (zero in the
    bed), ``D_m2_s`` [m^2/s] where the result holds D (NaN in the bed), ``deposited_at_s``
    [s] (NaN in the flowing layer) and ``flowing``.
    """
    angle = _check_view(result, angle, segments)
    if result.history is not None:
        bed = bed if bed is not None else result.bed
        times, states = np.asarray(result.history_axis, dtype=float), result.history
        feeds = _frame_references(result)
    elif "transient" not in str(result.parameters.get("solve", "")):
        bed = bed if bed is not None else result.steady_bed()
        times, states = bed.time[1:], [result.phi] * (bed.time.size - 1)
        feeds = [result.current_feed] * len(states)
    else:
        raise ValueError("a lab-frame series needs the flowing layer at each frame: solve the "
                         "transient with record=True (its history)")
    ends = np.empty(0) if bed is None else bed.time[1:]
    revolved = segments is not None and result.grid.axisymmetric
    deposited = _bed_stack(result, bed)
    writer = SeriesWriter(path)
    for t, phi, feed in zip(times, states, feeds):
        layers = int(np.searchsorted(ends, t + 1e-9 * max(1.0, abs(t)), side="right"))
        below = deposited.first(layers)
        layer = _layer_stack(result, below.top, phi, feed, angle)
        # the flowing layer has not been deposited: every frame lists the array (its first
        # frames may have no bed)
        layer.data["deposited_at_s"] = np.full(layer.thickness.size, np.nan)
        parts = []
        for stack, rows, flowing in ((below, np.arange(layers + 1), 0.0),
                                     (layer, _layer_rows(result), 1.0)):
            if not stack.thickness.size:
                continue                    # no bed yet
            mesh, data = (_revolved(result, stack, rows, angle, segments, turn) if revolved
                          else (stack.section(angle),
                                _view_arrays(stack.data, result.classes.n)))
            parts.append((mesh, {**data, "flowing": np.full(len(mesh.cells[0].data),
                                                            flowing)}))
        writer.write_frame(t, *_merge(parts))
    return writer.files


VIEW_CELLS = (100, 16)
"""Most columns and rows of a revolved 3D view (merged cells carry volume averages): the
view is for the eye, the 2D files keep the solver's grid."""


def _view_edges(edges: NDArray, most: int) -> NDArray:
    """Indices of the edges a coarser view keeps: those nearest ``most`` equal divisions
    (all of them if there are no more cells than that)."""
    if edges.size - 1 <= most:
        return np.arange(edges.size)
    targets = np.linspace(edges[0], edges[-1], most + 1)
    return np.unique(np.abs(edges[None, :] - targets[:, None]).argmin(axis=1))


def _block_means(data: Mapping[str, NDArray], weight: NDArray, rows: NDArray,
                 cols: NDArray) -> dict[str, NDArray]:
    """Cell arrays (field order: rows of columns, ``weight``'s shape) averaged, weighted,
    over the blocks between the kept edge indices ``rows`` and ``cols``. A species' mass
    fraction ``m_<class>`` is averaged over the cells' masses (``weight`` times
    ``rho_mean_kg_m3``), so that the block holds the merged cells' mass of each species."""
    def block_sum(x: NDArray) -> NDArray:
        return np.add.reduceat(np.add.reduceat(x, rows[:-1], axis=0), cols[:-1], axis=1)

    total = block_sum(weight)
    mass = None
    if "rho_mean_kg_m3" in data:
        rho = np.asarray(data["rho_mean_kg_m3"], float).reshape(weight.shape)
        mass = np.where(weight > 0, weight * np.where(np.isfinite(rho), rho, 0.0), 0.0)
        total_mass = block_sum(mass)
    out = {}
    for name, values in data.items():
        v = np.asarray(values, float).reshape(weight.shape + np.shape(values)[1:])
        by_mass = mass is not None and name.startswith("m_")
        w = (mass if by_mass else weight).reshape(weight.shape + (1,) * (v.ndim - 2))
        t = (total_mass if by_mass else total).reshape(total.shape + (1,) * (v.ndim - 2))
        # an empty cell (NaN statistics, no volume) adds nothing
        summed = block_sum(np.where(w > 0, v * w, 0.0))
        # a block of no volume (the bed's layers while the feed paused) holds nothing
        mean = np.divide(summed, t, out=np.zeros(summed.shape), where=t > 0)
        out[name] = mean.reshape((-1,) + np.shape(values)[1:])
    return out


VIEW_CLASSES = 6
"""The views (x10 layer, lab coordinates, revolved 3D) carry the concentrations of at most
this many classes, spread over the sizes (for a mixture of species, their mass fractions
too, of the same classes), and the size statistics; the result's own VTU and NPZ keep every
class."""


def _view_arrays(data: Mapping[str, NDArray], n: int) -> dict[str, NDArray]:
    """What a view keeps: never the per-class percolation velocities (a vector per class and
    cell), the concentrations of at most :data:`VIEW_CLASSES` classes spread over the sizes,
    smallest and largest included (30 classes on the cone at 48 segments would write
    150 MB), for a mixture of species the mass fractions ``m_<class>`` of the same classes,
    and the size statistics (and a mixture's ``rho_mean_kg_m3``) always."""
    classes = [k[2:] for k in data if k.startswith("c_")]
    keep = {classes[int(i)] for i in np.unique(np.linspace(0, len(classes) - 1,
                                                           min(n, VIEW_CLASSES)).round())}
    return {k: v for k, v in data.items()
            if not k.startswith("w_p_")
            and (not k.startswith(("c_", "m_")) or k[2:] in keep)}


def revolve(mesh: meshio.Mesh, data: Mapping[str, NDArray], segments: int = 48,
            angle: float = 2 * np.pi) -> tuple[meshio.Mesh, dict[str, NDArray]]:
    """Revolve an axisymmetric quad mesh in the x-z plane (x = r >= 0, z vertical, y = 0)
    about the vertical axis.

    Returns the hexahedral mesh and the cell arrays repeated for every segment (vectors
    (cells, 3) in (r, 0, z) components are rotated into (x, y, z) = (r cos, r sin, z)).
    Radial positions are scaled by sqrt(dtheta / sin dtheta) so that each revolved cell
    has exactly the volume dtheta/2 (r2^2 - r1^2) dz of the axisymmetric cell: the total
    volume is 2 pi integral r dA (for a full turn) whatever ``segments`` is.
    """
    if segments < 3 and np.isclose(angle, 2 * np.pi):
        raise ValueError(f"segments must be >= 3 for a full revolution, got {segments}")
    if not 0 < angle <= 2 * np.pi:
        raise ValueError(f"angle must lie in (0, 2 pi], got {angle!r}")
    quads = mesh.cells[0].data
    r, z = mesh.points[:, 0], mesh.points[:, 2]
    if np.any(r < -1e-12):
        raise ValueError("an axisymmetric mesh needs x = r >= 0")
    dtheta = angle / segments
    scale = np.sqrt(dtheta / np.sin(dtheta))
    full = np.isclose(angle, 2 * np.pi)
    rings = segments if full else segments + 1
    theta = np.arange(rings) * dtheta
    npts = len(r)
    pts = np.empty((rings, npts, 3))
    pts[:, :, 0] = scale * r[None, :] * np.cos(theta)[:, None]
    pts[:, :, 1] = scale * r[None, :] * np.sin(theta)[:, None]
    pts[:, :, 2] = z[None, :]
    hexes = []
    for k in range(segments):
        a, b = k * npts, ((k + 1) % rings) * npts
        # The (r, z) quads run counter-clockwise, so their right-hand normal is -theta: the
        # copy at angle k+1 is the hexahedron's first face, the copy at k its opposite face.
        hexes.append(np.column_stack([quads + b, quads + a]))
    cells = np.concatenate(hexes)
    mid = (np.arange(segments) + 0.5) * dtheta
    out = {}
    for name, values in data.items():
        values = np.asarray(values, dtype=float)
        if values.ndim == 2:
            v = np.zeros((segments, len(values), 3))
            v[:, :, 0] = values[None, :, 0] * np.cos(mid)[:, None]
            v[:, :, 1] = values[None, :, 0] * np.sin(mid)[:, None]
            v[:, :, 2] = values[None, :, 2]
            out[name] = v.reshape(-1, 3)
        else:
            out[name] = np.tile(values, segments)
    return meshio.Mesh(pts.reshape(-1, 3), [("hexahedron", cells)]), out
