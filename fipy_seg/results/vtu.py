"""Export for ParaView through meshio: results as VTU cells, time series as PVD, 3D views.

Everything is built from what a result carries (its :class:`~fipy_seg.results.grid.Grid`, classes,
S matrix, and its named cell arrays :meth:`~fipy_seg.results.result.Result.cell_data`), so a saved
result exports without FiPy and without its geometry's code.

* :func:`export_result`: the result on its own grid (``<path>.vtu``, or with a history a
  ``<path>.pvd`` index and one VTU per frame). Layers lie in the x-y plane (x along the flow,
  y = z across it); the chute is a slab one depth long with y = z/delta.
* :func:`export_layer_views`: for heaps and cones, what a viewer wants without a transform: the
  layer with its thickness exaggerated (``<path>_layer_x10.vtu``), the deposited bed in lab
  coordinates (``<path>_bed.vtu``, layers parallel to a surface at the angle of repose), and
  for a cone the bed and the layer revolved into the 3D pile (``<path>_bed3d.vtu``,
  ``<path>_layer3d.vtu``).
* :func:`revolve`: an axisymmetric (r, z) quad mesh turned into 3D hexahedra whose volumes are
  exactly 2 pi r dA (a polygon of m sides with the area of the circle).

Every file is written under a temporary name and renamed, so an interrupted export never
leaves a truncated file.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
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
"""Default slope of the free surface in the lab-coordinate bed views [degrees]."""


def export_result(result: Result, path: str | PathLike, history: bool = True) -> list[Path]:
    """Write a result for ParaView: ``<path>.vtu``, or with a history (and ``history``) a
    ``<path>.pvd`` index plus one VTU per saved frame. Returns the files written (an index
    last). A run that streamed its series while it went passes ``history=False``: one copy
    of each series."""
    mesh = result.grid.meshio()
    if result.history is None or not history:
        return [write_vtu(with_suffix(path, ".vtu"), mesh, result.cell_data())]
    writer = SeriesWriter(path, mesh, lambda phi: result.cell_data(phi))
    for t, phi in zip(result.history_axis, result.history):
        writer.write(t, phi)
    return writer.files


# -- views of heaps and cones --------------------------------------------------------------

def _quads(xs: NDArray, ys: NDArray) -> tuple[NDArray, NDArray]:
    """Points (rows of ys, columns of xs) of a structured quad mesh whose vertex (j, i) is
    (xs[j, i], ys[j, i]), and its quads in field order."""
    rows, cols = xs.shape
    points = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)])
    i, j = np.meshgrid(np.arange(cols - 1), np.arange(rows - 1))
    base = (j * cols + i).ravel()
    return points, np.column_stack([base, base + 1, base + cols + 1, base + cols])


def lab_section(along_edges: NDArray, heights: NDArray, angle: float) -> meshio.Mesh:
    """Quads of a deposit in lab coordinates: columns at the along-flow edges (horizontal
    position X [m]), rows at the given heights above a surface Y = -X tan(angle) (a surface at
    the angle of repose through the inlet); ``heights`` (rows + 1, columns + 1) [m]."""
    X = np.broadcast_to(along_edges, heights.shape)
    Y = heights - X * math.tan(math.radians(angle))
    points, quads = _quads(X, Y)
    return meshio.Mesh(points, [("quad", quads)])


def bed_heights(bed: Bed, along_edges: NDArray) -> NDArray:
    """Heights (layers + 1, nx + 1) of the layer boundaries above the initial surface at the
    column edges (thicknesses averaged onto the edges)."""
    top = np.concatenate([np.zeros((1, bed.thickness.shape[1])),
                          np.cumsum(bed.thickness, axis=0)])
    padded = np.concatenate([top[:, :1], top, top[:, -1:]], axis=1)
    return 0.5 * (padded[:, 1:] + padded[:, :-1])


def bed_data(result: LayerResult, bed: Bed) -> dict[str, NDArray]:
    """Cell arrays of a bed section (layers x columns, field order)."""
    flat = bed.phi.reshape(result.classes.n, -1)
    data = {f"c_{name}": flat[i] for i, name in enumerate(result.class_names)}
    data.update(SizeStatistics.of(result.classes, flat).arrays())
    mid = 0.5 * (bed.time[1:] + bed.time[:-1])
    data["deposited_at_s"] = np.repeat(mid, bed.phi.shape[2])
    return data


def export_layer_views(result: LayerResult, path: str | PathLike,
                       angle: float = ANGLE_OF_REPOSE, bed: Bed | None = None,
                       segments: int = 48, turn: float = 1.5 * np.pi) -> list[Path]:
    """Views of a heap or cone a viewer can read without a transform.

    Writes ``<path>_layer_x10.vtu`` (the layer, thickness x :data:`EXAGGERATION`), and the
    bed in lab coordinates, ``<path>_bed.vtu``: ``bed`` (default: the result's own
    :attr:`~fipy_seg.results.result.LayerResult.bed`, else the bed a steady feed lays down in the
    time it takes to build 5 layer depths, :meth:`~fipy_seg.results.result.LayerResult.steady_bed`)
    on a surface at ``angle`` degrees, with the flowing layer on top of it at its true
    thickness (``<path>_lab.vtu``). For a cone, the bed and the layer revolved through
    ``turn`` radians in ``segments`` pieces (``<path>_bed3d.vtu``, ``<path>_layer3d.vtu``,
    on a grid of at most :data:`VIEW_CELLS` cells; arrays: :func:`_view_arrays`).
    Returns the files written.
    """
    from fipy_seg.base.checks import in_range, integer

    in_range("angle", angle, 0.0, 60.0, "degrees")
    integer("segments", segments, 3)
    bed = bed if bed is not None else (result.bed or result.steady_bed())
    base = Path(path)
    files = []
    thick = result.grid.meshio()
    thick.points[:, 1] *= EXAGGERATION
    # the views are for looking: size statistics and a few classes (the whole field is in
    # the result's own VTU and NPZ)
    n = result.classes.n
    ldata = _view_arrays(result.cell_data(), n)
    files.append(write_vtu(base.with_name(base.name + "_layer_x10.vtu"), thick, ldata))
    along = result.grid.edges[0]
    heights = bed_heights(bed, along)
    section = lab_section(along, heights, angle)
    bdata = bed_data(result, bed)
    files.append(write_vtu(base.with_name(base.name + "_bed.vtu"), section, bdata))
    z_edges = result.grid.edges[1]
    layer_h = heights[-1][None, :] + (z_edges - z_edges[0])[:, None]
    layer = lab_section(along, layer_h, angle)
    files.append(write_vtu(base.with_name(base.name + "_lab.vtu"), layer, ldata))
    if result.grid.axisymmetric:
        # the 3D views on a coarser grid (at most VIEW_CELLS), with cell averages
        cols = _view_edges(along, VIEW_CELLS[0])
        rows = _view_edges(z_edges, VIEW_CELLS[1])
        measure = result.base_measure
        bweight = bed.thickness * measure[None, :]
        lweight = np.outer(np.diff(z_edges), measure)
        views = (
            (lab_section(along[cols], heights[:, cols], angle),
             _block_means(_view_arrays(bdata, n), bweight, np.arange(heights.shape[0]), cols),
             "_bed3d.vtu"),
            (lab_section(along[cols], layer_h[np.ix_(rows, cols)], angle),
             _block_means(ldata, lweight, rows, cols), "_layer3d.vtu"))
        for mesh, data, suffix in views:
            rev, rdata = revolve(mesh, data, segments, turn)
            files.append(write_vtu(base.with_name(base.name + suffix), rev, rdata))
    return files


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
    over the blocks between the kept edge indices ``rows`` and ``cols``."""
    def block_sum(x: NDArray) -> NDArray:
        return np.add.reduceat(np.add.reduceat(x, rows[:-1], axis=0), cols[:-1], axis=1)

    total = block_sum(weight)
    out = {}
    for name, values in data.items():
        v = np.asarray(values, float).reshape(weight.shape + np.shape(values)[1:])
        w = weight.reshape(weight.shape + (1,) * (v.ndim - 2))
        mean = block_sum(v * w) / total.reshape(total.shape + (1,) * (v.ndim - 2))
        out[name] = mean.reshape((-1,) + np.shape(values)[1:])
    return out


VIEW_CLASSES = 6
"""The views (x10 layer, lab coordinates, revolved 3D) carry the concentrations of at most
this many classes, spread over the sizes, and the size statistics; the result's own VTU and
NPZ keep every class."""


def _view_arrays(data: Mapping[str, NDArray], n: int) -> dict[str, NDArray]:
    """What a view keeps: never the per-class percolation velocities (a vector per class and
    cell), the concentrations of at most :data:`VIEW_CLASSES` classes spread over the sizes,
    smallest and largest included (30 classes on the cone at 48 segments would write
    150 MB), and the size statistics always."""
    classes = [k for k in data if k.startswith("c_")]
    keep = {classes[int(i)] for i in np.unique(np.linspace(0, len(classes) - 1,
                                                           min(n, VIEW_CLASSES)).round())}
    return {k: v for k, v in data.items()
            if not k.startswith("w_p_") and (not k.startswith("c_") or k in keep)}


def revolve(mesh: meshio.Mesh, data: Mapping[str, NDArray], segments: int = 48,
            angle: float = 2 * np.pi) -> tuple[meshio.Mesh, dict[str, NDArray]]:
    """Revolve an axisymmetric quad mesh (x = r >= 0, y = z) about the vertical axis.

    Returns the hexahedral mesh, with z up, and the cell arrays repeated for every segment
    (vectors (cells, 3) in (r, z, 0) components are rotated into (x, y, z) = (r cos, r sin,
    z)). Radial positions are scaled by sqrt(dtheta / sin dtheta) so that each revolved cell
    has exactly the volume dtheta/2 (r2^2 - r1^2) dz of the axisymmetric cell: the total
    volume is 2 pi integral r dA (for a full turn) whatever ``segments`` is.
    """
    if segments < 3 and np.isclose(angle, 2 * np.pi):
        raise ValueError(f"segments must be >= 3 for a full revolution, got {segments}")
    if not 0 < angle <= 2 * np.pi:
        raise ValueError(f"angle must lie in (0, 2 pi], got {angle!r}")
    quads = mesh.cells[0].data
    r, z = mesh.points[:, 0], mesh.points[:, 1]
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
            v[:, :, 2] = values[None, :, 1]
            out[name] = v.reshape(-1, 3)
        else:
            out[name] = np.tile(values, segments)
    return meshio.Mesh(pts.reshape(-1, 3), [("hexahedron", cells)]), out
