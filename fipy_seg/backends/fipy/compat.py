"""The private parts of FiPy's meshes that fipy_seg relies on, in one place.

FiPy 4.0 exposes face areas and the cells a rank owns under MPI only through underscored
attributes. Everything that reads them goes through these
functions, so a FiPy release that renames them needs one edit here (the pin in
pyproject.toml, fipy >= 4.0, < 4.1, keeps them stable).
"""

from __future__ import annotations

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
