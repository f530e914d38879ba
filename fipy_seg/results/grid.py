"""Where a result lives: a structured grid with its mean flow and shear, carried by results.

A :class:`Grid` is plain data (cell edges, cell-centre velocity and shear rate), so a saved
result can be exported, plotted or compared without rebuilding its geometry, and without
FiPy. Three kinds:

* ``"chute"``: one axis, z/delta from -1 (base) to 0 (free surface); velocities in units of
  the surface velocity u_s, shear in units of D/delta^2 (Gamma times the profile's shear
  factor, so that w_p = shear sum_j S_ij c_j in units of D/delta with S in units of d0).
* ``"heap"``: axes (x, z) [m], x along the free surface from the inlet, z normal to it
  (-delta..0), per unit gap width; SI velocities [m/s] and shear [1/s].
* ``"cone"``: axes (r, z) [m], axisymmetric (volumes per radian, r dr dz).

Cell arrays are ordered as FiPy orders the cells of its grids: the first axis fastest, so a
field (n, nz, nx) flattens to (n, nz nx).

Plain numpy: this module never imports FiPy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import meshio
import numpy as np
from numpy.typing import NDArray

KINDS = {"chute": ("z",), "heap": ("x", "z"), "cone": ("r", "z")}
"""Axis names of each kind of grid."""


@dataclass(frozen=True, eq=False)
class Grid:
    """A structured grid and the mean flow on it.

    Attributes
    ----------
    kind : {"chute", "heap", "cone"}
    edges : tuple of ndarray
        Cell edges along each axis, increasing: ``(z,)`` for the chute, ``(s, z)`` for a layer
        (s = x or r) [m, or delta for the chute]. Graded spacings are allowed.
    velocity : ndarray (2, cells)
        Mean velocity at cell centres: the component along the flow (u) and across the layer
        (w).
    shear : ndarray (cells,)
        Shear rate du/dz at cell centres.
    length : float
        Length that scales the along-flow coordinate: L (heap), R (cone); 1 for the chute.
    """

    kind: str
    edges: tuple[NDArray, ...]
    velocity: NDArray
    shear: NDArray
    length: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {tuple(KINDS)}, got {self.kind!r}")
        edges = tuple(np.asarray(e, dtype=float) for e in self.edges)
        if len(edges) != len(KINDS[self.kind]):
            raise ValueError(f"a {self.kind} grid has {len(KINDS[self.kind])} axes, got "
                             f"{len(edges)} edge arrays")
        for name, e in zip(self.axes, edges):
            if e.ndim != 1 or e.size < 2 or np.any(np.diff(e) <= 0) or not np.all(np.isfinite(e)):
                raise ValueError(f"edges along {name} must be finite and increasing")
        object.__setattr__(self, "edges", edges)
        cells = self.cells
        velocity = np.asarray(self.velocity, dtype=float)
        shear = np.asarray(self.shear, dtype=float)
        if velocity.shape != (2, cells) or shear.shape != (cells,):
            raise ValueError(f"velocity must be (2, {cells}) and shear ({cells},), got "
                             f"{velocity.shape} and {shear.shape}")
        object.__setattr__(self, "velocity", velocity)
        object.__setattr__(self, "shear", shear)

    @property
    def axes(self) -> tuple[str, ...]:
        return KINDS[self.kind]

    @property
    def unit(self) -> str:
        """Length unit of the coordinates: ``"delta"`` (chute) or ``"m"``."""
        return "delta" if self.kind == "chute" else "m"

    @property
    def axisymmetric(self) -> bool:
        return self.kind == "cone"

    @property
    def shape(self) -> tuple[int, ...]:
        """Cells per axis in field order: (nz,) or (nz, ns)."""
        return tuple(e.size - 1 for e in self.edges[::-1])

    @property
    def cells(self) -> int:
        return int(np.prod(self.shape))

    def centres(self, axis: int) -> NDArray:
        e = self.edges[axis]
        return 0.5 * (e[1:] + e[:-1])

    def widths(self, axis: int) -> NDArray:
        return np.diff(self.edges[axis])

    @property
    def along(self) -> NDArray:
        """Cell centres along the flow (x or r) [m]; the chute's z for a chute."""
        return self.centres(0)

    @property
    def across(self) -> NDArray:
        """Cell centres across the layer (z)."""
        return self.centres(len(self.edges) - 1)

    @property
    def along_label(self) -> str:
        return {"chute": "z / delta", "heap": "x / L", "cone": "r / R"}[self.kind]

    @property
    def volumes(self) -> NDArray:
        """Cell volumes (cells,) in field order: dz (chute), dx dz per unit gap (heap),
        r dr dz per radian (cone)."""
        if self.kind == "chute":
            return self.widths(0)
        measure = self.centres(0) if self.axisymmetric else np.ones(self.shape[1])
        return np.outer(self.widths(1), measure * self.widths(0)).ravel()

    def meshio(self) -> meshio.Mesh:
        """Quads in the x-y plane: a layer's (s, z), or for the chute a slab one depth long
        (x from 0 to 1, y = z/delta); cells in field order."""
        if self.kind == "chute":
            xs, ys = np.array([0.0, 1.0]), self.edges[0]
        else:
            xs, ys = self.edges
        nx = xs.size
        X, Y = np.meshgrid(xs, ys)
        points = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
        i, j = np.meshgrid(np.arange(nx - 1), np.arange(ys.size - 1))
        base = (j * nx + i).ravel()
        quads = np.column_stack([base, base + 1, base + nx + 1, base + nx])
        return meshio.Mesh(points, [("quad", quads)])

    # -- saving ------------------------------------------------------------------------
    def to_arrays(self, prefix: str = "grid_") -> dict[str, Any]:
        """Arrays for an NPZ (``kind`` and ``length`` as 0-d arrays)."""
        out = {f"{prefix}kind": np.array(self.kind), f"{prefix}length": np.array(self.length),
               f"{prefix}velocity": self.velocity, f"{prefix}shear": self.shear}
        out.update({f"{prefix}edges_{k}": e for k, e in enumerate(self.edges)})
        return out

    @classmethod
    def from_arrays(cls, data: Any, prefix: str = "grid_") -> "Grid":
        """Inverse of :meth:`to_arrays` (``data`` maps names to arrays, e.g. an NpzFile)."""
        kind = str(data[f"{prefix}kind"])
        axes = range(len(KINDS.get(kind, ())))
        edges = tuple(np.asarray(data[f"{prefix}edges_{k}"]) for k in axes)
        return cls(kind, edges, np.asarray(data[f"{prefix}velocity"]),
                   np.asarray(data[f"{prefix}shear"]), float(data[f"{prefix}length"]))


def uniform_edges(start: float, stop: float, cells: int) -> NDArray:
    """``cells + 1`` equally spaced edges from ``start`` to ``stop``."""
    return np.linspace(start, stop, int(cells) + 1)
