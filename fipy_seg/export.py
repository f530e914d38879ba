"""Export to VTK through meshio: FiPy meshes as VTU cells, time series as PVD, revolved 3D.

* :func:`meshio_mesh` turns any FiPy Grid1D, Grid2D, CylindricalGrid2D or Grid3D into a
  ``meshio.Mesh`` (lines, quads, hexahedra); points are padded to 3D (a 1D chute lies along x,
  which is z/delta; a 2D layer has x along the flow and y = z across it).
* :func:`write_vtu` writes one mesh with named cell arrays; :func:`write_series` writes one VTU
  per frame and a ``.pvd`` index listing every frame with its time, readable by ParaView.
* :func:`revolve` turns an axisymmetric (r, z) quad mesh into 3D hexahedra, with the radial
  positions scaled so that every revolved cell has exactly the volume 2 pi r dA of the
  axisymmetric cell (a polygon of m sides with the area of the circle).

Every file is written under a temporary name and renamed, so an interrupted export never
leaves a truncated file. This is the one module that reads FiPy mesh internals
(``_orderedCellVertexIDs``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from os import PathLike
from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np
from numpy.typing import NDArray

from fipy_seg.kinematics import (chute_profile, cone_shear_rate, cone_velocity, heap_shear_rate,
                                 heap_velocity)
from fipy_seg.output import atomic_path
from fipy_seg.percolation import percolation_velocities
from fipy_seg.results import ChuteResult, ConeResult, HeapResult

_VTK_HEX_ORDER = {(-1, -1, -1): 0, (1, -1, -1): 1, (1, 1, -1): 2, (-1, 1, -1): 3,
                  (-1, -1, 1): 4, (1, -1, 1): 5, (1, 1, 1): 6, (-1, 1, 1): 7}


def meshio_mesh(mesh) -> meshio.Mesh:
    """A ``meshio.Mesh`` with the cells of a FiPy mesh, in FiPy's cell order."""
    coords = np.asarray(mesh.vertexCoords, dtype=float)
    dim = coords.shape[0]
    points = np.zeros((coords.shape[1], 3))
    points[:, :dim] = coords.T
    ids = np.asarray(mesh._orderedCellVertexIDs).T                     # (cells, vertices)
    if dim == 1:
        return meshio.Mesh(points, [("line", ids[:, ::-1])])
    if dim == 2:
        return meshio.Mesh(points, [("quad", ids)])
    if ids.shape[1] != 8:
        raise ValueError("only hexahedral 3D meshes (Grid3D) can be exported")
    centre = points[ids].mean(axis=1, keepdims=True)
    signs = np.sign(points[ids] - centre).astype(int)                 # (cells, 8, 3)
    order = np.array([[_VTK_HEX_ORDER[tuple(s)] for s in cell] for cell in signs])
    hexes = np.empty_like(ids)
    np.put_along_axis(hexes, order, ids, axis=1)
    return meshio.Mesh(points, [("hexahedron", hexes)])


def _with_data(base: meshio.Mesh, cell_data: Mapping[str, NDArray]) -> meshio.Mesh:
    ncells = len(base.cells[0].data)
    data = {}
    for name, values in cell_data.items():
        values = np.asarray(values, dtype=float)
        if values.shape[0] != ncells:
            raise ValueError(f"cell array {name!r} has {values.shape[0]} rows, the mesh "
                             f"{ncells} cells")
        data[name] = [values]
    return meshio.Mesh(base.points, base.cells, cell_data=data)


def write_vtu(path: str | PathLike, mesh: meshio.Mesh,
              cell_data: Mapping[str, NDArray]) -> None:
    """Write ``mesh`` with named cell arrays (scalars (cells,) or vectors (cells, 3)) as VTU."""
    with atomic_path(path) as tmp:
        meshio.write(tmp, _with_data(mesh, cell_data), file_format="vtu")


def write_series(path: str | PathLike, mesh: meshio.Mesh, times: Sequence[float],
                 frames: Sequence[Mapping[str, NDArray]]) -> list[Path]:
    """One VTU per frame beside ``path`` (``<stem>_0000.vtu`` ...) and the PVD index ``path``.

    Returns the VTU paths. The index is written last, so a reader never sees an index that
    names a missing frame.
    """
    path = Path(path)
    if len(times) != len(frames):
        raise ValueError(f"{len(times)} times for {len(frames)} frames")
    files = []
    for k, frame in enumerate(frames):
        vtu = path.with_name(f"{path.stem}_{k:04d}.vtu")
        write_vtu(vtu, mesh, frame)
        files.append(vtu)
    entries = "\n".join(
        f'    <DataSet timestep="{float(t)!r}" group="" part="0" file={quoteattr(f.name)}/>'
        for t, f in zip(times, files))
    text = ('<?xml version="1.0"?>\n'
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
            f"  <Collection>\n{entries}\n  </Collection>\n</VTKFile>\n")
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)
    return files


def read_pvd(path: str | PathLike) -> list[tuple[float, Path]]:
    """(time, VTU path) of every frame listed in a PVD index."""
    import xml.etree.ElementTree as ET

    path = Path(path)
    root = ET.parse(path).getroot()
    return [(float(ds.get("timestep")), path.parent / ds.get("file"))
            for ds in root.iter("DataSet")]


def revolve(mesh: meshio.Mesh, cell_data: Mapping[str, NDArray], segments: int = 48,
            angle: float = 2 * np.pi) -> tuple[meshio.Mesh, dict[str, NDArray]]:
    """Revolve an axisymmetric quad mesh (x = r >= 0, y = z) about the z axis.

    Returns the hexahedral mesh and the cell arrays repeated for every segment (vectors
    (cells, 3) in (r, z, 0) components are rotated into (x, y, z) = (r cos, r sin, z)).
    Radial positions are scaled by sqrt(dtheta / sin dtheta) so that each revolved cell has
    exactly the volume dtheta/2 (r2^2 - r1^2) dz of the axisymmetric cell: the total volume is
    2 pi integral r dA (for a full turn) whatever ``segments`` is.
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
    data = {}
    for name, values in cell_data.items():
        values = np.asarray(values, dtype=float)
        if values.ndim == 2:
            mid = (np.arange(segments) + 0.5) * dtheta
            reps = []
            for t in mid:
                v = np.zeros((len(values), 3))
                v[:, 0] = values[:, 0] * np.cos(t)
                v[:, 1] = values[:, 0] * np.sin(t)
                v[:, 2] = values[:, 1]
                reps.append(v)
            data[name] = np.concatenate(reps)
        else:
            data[name] = np.tile(values, segments)
    return meshio.Mesh(pts.reshape(-1, 3), [("hexahedron", cells)]), data


def class_array_name(result, index: int) -> str:
    """Name of the cell array of class ``index``: ``c_a<a/d0>`` (chute) or ``c_<a>mm`` (heap)."""
    a = result.classes.diameters[index]
    return f"c_{a * 1e3:.6g}mm" if isinstance(result, HeapResult) else f"c_a{a:.6g}"


def result_mesh(result: ChuteResult | HeapResult):
    """The FiPy mesh a result lives on, rebuilt from its coordinates (uniform grids).

    Always whole (FiPy's serial communicator): under MPI a result holds the gathered field,
    and the rank that exports it needs every cell, not its partition.
    """
    if isinstance(result, ChuteResult):
        cells = result.z.size
        return _whole_grid(cells, 1.0 / cells, -1.0)
    nx, nz = result.x.size, result.z.size
    delta = float(result.parameters["delta"])
    if isinstance(result, ConeResult):
        r0 = float(result.parameters["r_feed"])
        return _whole_grid(nx, (result.L - r0) / nx, r0, nz, delta / nz, -delta, True)
    return _whole_grid(nx, result.L / nx, 0.0, nz, delta / nz, -delta)


def _whole_grid(nx: int, dx: float, x0: float, ny: int | None = None, dy: float = 1.0,
                y0: float = 0.0, cylindrical: bool = False):
    """A uniform FiPy grid with its origin at (x0, y0), never partitioned.

    Built with ``origin=`` rather than by translating (``mesh + offset``): FiPy 4.0's
    translation rebuilds the mesh with the default communicator, which partitions it under
    MPI whatever the original's communicator was.
    """
    from fipy_seg.suite import fp  # first: it chooses FiPy's solver suite

    from fipy.meshes.cylindricalUniformGrid2D import CylindricalUniformGrid2D
    from fipy.meshes.uniformGrid1D import UniformGrid1D
    from fipy.meshes.uniformGrid2D import UniformGrid2D

    whole = fp.tools.serialComm
    if ny is None:
        return UniformGrid1D(nx=nx, dx=dx, origin=((x0,),), communicator=whole)
    grid = CylindricalUniformGrid2D if cylindrical else UniformGrid2D
    return grid(nx=nx, dx=dx, ny=ny, dy=dy, origin=((x0,), (y0,)), communicator=whole)


def result_cell_data(result: ChuteResult | HeapResult, phi: NDArray | None = None
                     ) -> dict[str, NDArray]:
    """Named cell arrays of a result (or of one of its frames ``phi``), in FiPy cell order.

    One concentration array per class, ``mean_diameter``, ``sauter_d32``,
    ``segregation_index`` = (1/2) sum_i |c_i - f_i| (0 mixed, 1 fully segregated from the
    overall or feed composition f), the mean ``velocity`` and one percolation velocity
    ``w_p_<class>`` per class, as 3-vectors. Chute: the mesh axis x is z/delta, so the
    percolation velocities (units D/delta) point along x and the streamwise velocity
    (units u_s) along y. Heap: x along the flow, y = z across the layer, SI units.
    """
    phi = result.phi if phi is None else np.asarray(phi)
    n = result.classes.n
    a = result.classes.diameters
    flat = phi.reshape(n, -1)
    data = {class_array_name(result, i): flat[i] for i in range(n)}
    data["mean_diameter"] = a @ flat
    data["sauter_d32"] = 1.0 / ((1.0 / a) @ flat)
    data["segregation_index"] = 0.5 * np.abs(flat - result.classes.fractions[:, None]).sum(0)
    s = result.s if result.s is not None else np.zeros((n, n))
    cells = flat.shape[1]
    if isinstance(result, ChuteResult):
        prof = chute_profile(result.parameters.get("profile", "linear"))
        shear = result.parameters["Gamma"] * prof.shear(result.z)
        velocity = np.zeros((cells, 3))
        velocity[:, 1] = prof.velocity(result.z)
        axis = 0
    else:
        p = result.parameters
        xc = np.tile(result.x, result.z.size)
        zc = np.repeat(result.z, result.x.size)
        if isinstance(result, ConeResult):
            args = (p["Q"], p["R"], p["delta"], p["k"])
            u, w = cone_velocity(xc, zc, *args)
            shear = cone_shear_rate(xc, zc, *args)
        else:
            args = (p["q"], p["L"], p["delta"], p["k"])
            u, w = heap_velocity(xc, zc, *args)
            shear = heap_shear_rate(xc, zc, *args)
        velocity = np.column_stack([u, w, np.zeros(cells)])
        axis = 1
    data["velocity"] = velocity
    wp = percolation_velocities(s, flat, shear)
    for i in range(n):
        vec = np.zeros((cells, 3))
        vec[:, axis] = wp[i]
        data["w_p_" + class_array_name(result, i)[2:]] = vec
    return data


def export_result(result: ChuteResult | HeapResult, path: str | PathLike) -> list[Path]:
    """Write a result for ParaView: ``<path>.vtu``, or with a history ``<path>.pvd`` plus one
    VTU per saved frame. Returns the files written (the index last)."""
    path = Path(path)
    mesh = meshio_mesh(result_mesh(result))
    if result.history is None:
        vtu = path.with_suffix(".vtu")
        write_vtu(vtu, mesh, result_cell_data(result))
        return [vtu]
    frames = [result_cell_data(result, f) for f in result.history]
    pvd = path.with_suffix(".pvd")
    return write_series(pvd, mesh, list(result.history_axis), frames) + [pvd]


def export_cone_3d(result: ConeResult, path: str | PathLike, segments: int = 48,
                   angle: float = 2 * np.pi, bed_depth: float | None = None) -> list[Path]:
    """Revolved 3D views of a cone result: ``<path>_layer3d.vtu`` (the flowing layer, every
    cell array of :func:`result_cell_data`) and ``<path>_bed3d.vtu`` (the deposited bed below
    it, to ``bed_depth`` [m], default 5 delta: at steady state each radius of the bed holds the
    deposit composition laid down there). ``angle`` < 2 pi gives a cut-away."""
    path = Path(path)
    layer, data = revolve(meshio_mesh(result_mesh(result)), result_cell_data(result),
                          segments, angle)
    delta = float(result.parameters["delta"])
    depth = 5.0 * delta if bed_depth is None else float(bed_depth)
    if not np.isfinite(depth) or depth <= 0:
        raise ValueError(f"bed_depth must be finite and > 0, got {bed_depth!r}")
    nr, r0 = result.x.size, float(result.parameters["r_feed"])
    rows = 2        # the bed is uniform along z at steady state: no need for more rows
    bed_mesh = _whole_grid(nr, (result.L - r0) / nr, r0, rows, depth / rows, -delta - depth,
                           cylindrical=True)
    bed_data = {class_array_name(result, i): np.tile(result.deposit[i], rows)
                for i in range(result.classes.n)}
    flat = np.tile(result.deposit, rows)
    bed_data["mean_diameter"] = result.classes.diameters @ flat
    bed, bed_data = revolve(meshio_mesh(bed_mesh), bed_data, segments, angle)
    files = [path.with_name(path.name + "_layer3d.vtu"), path.with_name(path.name + "_bed3d.vtu")]
    write_vtu(files[0], layer, data)
    write_vtu(files[1], bed, bed_data)
    return files
