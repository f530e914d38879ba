"""The private parts of FiPy's meshes that fipy_seg relies on, in one place.

FiPy 4.0 exposes face areas, the cells a rank owns under MPI and the vertex order of each
cell only through underscored attributes. Everything that reads them goes through these
functions, so a FiPy release that renames them needs one edit here (the pin in
pyproject.toml, fipy >= 4.0, < 4.1, keeps them stable).
"""

from __future__ import annotations

import meshio
import numpy as np
from numpy.typing import NDArray


def face_areas(mesh) -> NDArray:
    """Area of every face (per radian on cylindrical grids)."""
    return np.asarray(mesh._faceAreas)


def global_overlapping_cells(mesh) -> NDArray:
    """Global ids of the cells this rank holds, ghosts included, in local order."""
    return np.asarray(mesh._globalOverlappingCellIDs)


def local_owned_cells(mesh) -> NDArray:
    """Local ids of the cells this rank owns (no ghosts)."""
    return np.asarray(mesh._localNonOverlappingCellIDs)


_VTK_HEX_ORDER = {(-1, -1, -1): 0, (1, -1, -1): 1, (1, 1, -1): 2, (-1, 1, -1): 3,
                  (-1, -1, 1): 4, (1, -1, 1): 5, (1, 1, 1): 6, (-1, 1, 1): 7}


def meshio_mesh(mesh) -> meshio.Mesh:
    """A ``meshio.Mesh`` with the cells of a FiPy Grid1D, Grid2D, CylindricalGrid2D or Grid3D
    (lines, quads, hexahedra), in FiPy's cell order; points padded to 3D."""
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
        raise ValueError("only hexahedral 3D meshes (Grid3D) can be converted")
    centre = points[ids].mean(axis=1, keepdims=True)
    signs = np.sign(points[ids] - centre).astype(int)                 # (cells, 8, 3)
    order = np.array([[_VTK_HEX_ORDER[tuple(s)] for s in cell] for cell in signs])
    hexes = np.empty_like(ids)
    np.put_along_axis(hexes, order, ids, axis=1)
    return meshio.Mesh(points, [("hexahedron", hexes)])
