"""VTU files and their PVD time-series index (ParaView's collection).

meshio writes the VTU files (atomically, :mod:`fipy_seg.base.atomic`); a PVD index is a few
lines of XML. Every file has z vertical: a planar mesh handed over in the x-y plane (a
solver grid's (along, across) coordinates, :meth:`~fipy_seg.results.grid.Grid.meshio`) is
written turned a quarter turn about the x axis (:func:`upright`), points (x, 0, y).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from os import PathLike
from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np
from numpy.typing import NDArray

from fipy_seg.base.atomic import atomic_path, with_suffix


UPRIGHT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""The quarter turn about the x axis that takes the x-y plane to the x-z plane: (x, y, 0)
to (x, 0, y)."""


def in_xy_plane(mesh: meshio.Mesh) -> bool:
    """Whether every point of ``mesh`` has z = 0 and some has y != 0: a planar mesh in the
    x-y plane, which :func:`write_vtu` turns upright."""
    points = np.asarray(mesh.points, dtype=float)
    return points.shape[1] == 3 and not points[:, 2].any() and bool(points[:, 1].any())


def upright(mesh: meshio.Mesh, data: Mapping[str, NDArray] | None = None
            ) -> tuple[meshio.Mesh, dict[str, NDArray]]:
    """``mesh`` and its cell arrays turned by :data:`UPRIGHT` if the mesh lies in the x-y
    plane (:func:`in_xy_plane`), else unchanged: z vertical. Vectors (cells, 3) turn with
    the points, scalars are kept."""
    data = dict(data or {})
    if not in_xy_plane(mesh):
        return mesh, data
    turned = {name: np.asarray(v, dtype=float) @ UPRIGHT.T if np.ndim(v) == 2 else v
              for name, v in data.items()}
    return meshio.Mesh(np.asarray(mesh.points, dtype=float) @ UPRIGHT.T, mesh.cells), turned


def _with_data(base: meshio.Mesh, data: Mapping[str, NDArray]) -> meshio.Mesh:
    ncells = len(base.cells[0].data)
    cell_data = {}
    for name, values in data.items():
        values = np.asarray(values, dtype=float)
        if values.shape[0] != ncells:
            raise ValueError(f"cell array {name!r} has {values.shape[0]} rows, the mesh "
                             f"{ncells} cells")
        cell_data[name] = [values]
    return meshio.Mesh(base.points, base.cells, cell_data=cell_data)


def write_vtu(path: str | PathLike, mesh: meshio.Mesh,
              data: Mapping[str, NDArray]) -> Path:
    """Write ``mesh`` with named cell arrays (scalars (cells,) or vectors (cells, 3)) as VTU,
    z vertical (:func:`upright`)."""
    path = Path(path)
    mesh, data = upright(mesh, data)
    with atomic_path(path) as tmp:
        meshio.write(tmp, _with_data(mesh, data), file_format="vtu")
    return path


def _pvd_text(entries: Sequence[tuple[float, Path]]) -> str:
    rows = "\n".join(
        f'    <DataSet timestep="{float(t)!r}" group="" part="0" file={quoteattr(f.name)}/>'
        for t, f in entries)
    return ('<?xml version="1.0"?>\n'
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
            f"  <Collection>\n{rows}\n  </Collection>\n</VTKFile>\n")


class SeriesWriter:
    """A VTU per frame beside ``path`` (``<stem>_0000.vtu`` ...) and the PVD index ``path``,
    rewritten after every frame, so a series can be opened while the run goes on.

    Each frame is a mesh and its cell arrays (:meth:`write_frame`; the mesh may change from
    frame to frame, as a growing heap's does; the arrays those of
    :meth:`~fipy_seg.results.result.Result.cell_data`). With ``resume=True`` an existing
    index at ``path`` is continued rather than replaced (a run resumed from a checkpoint):
    its frames stay listed, and each new frame first drops the listed frames at or after its
    own time (those the interrupted run wrote after its last checkpoint, which the resumed
    run writes again), so the index lists every time once, in order. Without an index at
    ``path`` (or with ``resume=False``) the series starts empty.
    """

    def __init__(self, path: str | PathLike, resume: bool = False) -> None:
        self.path = with_suffix(path, ".pvd")
        self.entries: list[tuple[float, Path]] = []
        self.resume = resume
        if resume and self.path.exists():
            try:
                self.entries = read_pvd(self.path)
            # ElementTree's ParseError is a SyntaxError; a missing timestep a TypeError
            except (OSError, SyntaxError, TypeError, ValueError) as exc:
                raise ValueError(f"cannot continue the series {self.path}: its index does "
                                 f"not read as a PVD collection ({exc}); remove it or write "
                                 f"the series elsewhere") from exc

    def write_frame(self, time: float, mesh: meshio.Mesh, data: Mapping[str, NDArray]
                    ) -> Path:
        """Write ``mesh`` with the cell arrays ``data`` as the frame at ``time`` and rewrite
        the index; returns the VTU written."""
        time = float(time)
        if self.resume:
            # listed frames at or after this time belong to the stretch being redone
            self.entries = [(t, f) for t, f in self.entries
                            if t < time - 1e-12 * max(1.0, abs(time))]
        vtu = self._next_file()
        write_vtu(vtu, mesh, data)
        self.entries.append((time, vtu))
        with atomic_path(self.path) as tmp:
            Path(tmp).write_text(_pvd_text(self.entries))
        return vtu

    def _next_file(self) -> Path:
        """``<stem>_<k>.vtu`` for the first k from the number of listed frames that no listed
        frame uses (a continued index may list files under other numbers)."""
        used = {f.name for _, f in self.entries}
        k = len(self.entries)
        while f"{self.path.stem}_{k:04d}.vtu" in used:
            k += 1
        return self.path.with_name(f"{self.path.stem}_{k:04d}.vtu")

    @property
    def files(self) -> list[Path]:
        """The VTUs written so far and the index (last)."""
        return [f for _, f in self.entries] + [self.path]


def read_pvd(path: str | PathLike) -> list[tuple[float, Path]]:
    """(time, VTU path) of every frame listed in a PVD index."""
    import xml.etree.ElementTree as ET

    path = Path(path)
    root = ET.parse(path).getroot()
    return [(float(ds.get("timestep")), path.parent / ds.get("file"))
            for ds in root.iter("DataSet")]
