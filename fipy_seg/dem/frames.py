"""Frames of a DEM run: LIGGGHTS custom dumps read into arrays, stored compactly per chunk.

A frame is the state of every flowing grain at one instant: id, atom type, position and
velocity. :func:`read_dump` parses one LIGGGHTS ``dump custom`` file (columns ``id type x y
z vx vy vz``, sorted by id); :class:`Frames` holds many frames of the same grains as
(frames, grains) arrays and saves them as an NPZ (float32: positions to 1e-7 m, enough for
displacements of 1e-5 m and more).
"""

from __future__ import annotations

from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

COLUMNS = ("id", "type", "x", "y", "z", "vx", "vy", "vz")
"""Columns a dump must carry, in this order."""

FIELDS = ("x", "z", "vx", "vz")
"""Per-grain fields kept in :class:`Frames` (the chute is uniform in y)."""


def read_dump(path: str | PathLike) -> tuple[int, NDArray]:
    """(time step, table (grains, 8) in :data:`COLUMNS` order) of one dump file.

    Raises ``ValueError`` naming the file if it is not a custom dump with these columns.
    """
    path = Path(path)
    with open(path) as fh:
        head = [fh.readline() for _ in range(9)]
        if not head[0].startswith("ITEM: TIMESTEP") or not head[8].startswith("ITEM: ATOMS"):
            raise ValueError(f"{path}: not a LIGGGHTS custom dump")
        columns = tuple(head[8].split()[2:])
        if columns != COLUMNS:
            raise ValueError(f"{path}: dump columns {columns}, expected {COLUMNS}")
        table = np.loadtxt(fh, ndmin=2)
    count = int(head[3])
    if table.shape != (count, len(COLUMNS)):
        raise ValueError(f"{path}: {table.shape[0]} rows for {count} grains (truncated?)")
    return int(head[1]), table


@dataclass
class Frames:
    """Frames of the same grains.

    Attributes
    ----------
    time : ndarray (frames,)
        Flow time [s] (0 when gravity is tilted).
    ids, types : ndarray (grains,)
        Grain ids and class indices (0..n-1).
    x, z, vx, vz : ndarray (frames, grains)
        Downslope and bed-normal positions [m] and velocities [m/s].
    """

    time: NDArray
    ids: NDArray
    types: NDArray
    x: NDArray
    z: NDArray
    vx: NDArray
    vz: NDArray

    @classmethod
    def from_dumps(cls, paths: list[Path], dt: float) -> "Frames":
        """Read dumps (any order; sorted by step) of a run with time step ``dt`` [s]."""
        if not paths:
            raise ValueError("no dump files to read")
        steps, tables = zip(*sorted((read_dump(p) for p in paths), key=lambda st: st[0]))
        ids = tables[0][:, 0].astype(np.int64)
        for p, t in zip(paths, tables):
            if t.shape[0] != ids.size or np.any(t[:, 0] != ids):
                raise ValueError(f"{p}: the grains differ between dumps (lost grains?)")
        stack = np.stack(tables).astype(np.float32)
        col = {name: k for k, name in enumerate(COLUMNS)}
        return cls(time=np.asarray(steps, float) * dt, ids=ids,
                   types=tables[0][:, 1].astype(np.int64) - 2,
                   **{name: stack[:, :, col[name]] for name in FIELDS})

    def save(self, path: str | PathLike) -> None:
        from fipy_seg.base.atomic import atomic_path

        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, time=self.time, ids=self.ids, types=self.types,
                     **{name: getattr(self, name) for name in FIELDS})

    @classmethod
    def load(cls, path: str | PathLike) -> "Frames":
        with np.load(path) as data:
            return cls(**{name: data[name] for name in ("time", "ids", "types") + FIELDS})

    @classmethod
    def concatenate(cls, parts: list["Frames"]) -> "Frames":
        """Frames of consecutive chunks as one; a frame repeated at a chunk boundary is
        kept once."""
        if not parts:
            raise ValueError("no frames")
        keep = [parts[0]]
        for p in parts[1:]:
            if p.ids.size != parts[0].ids.size or np.any(p.ids != parts[0].ids):
                raise ValueError("chunks hold different grains")
            new = p.time > keep[-1].time[-1] + 1e-12
            keep.append(p.select(new))
        return cls(time=np.concatenate([k.time for k in keep]), ids=parts[0].ids,
                   types=parts[0].types,
                   **{name: np.concatenate([getattr(k, name) for k in keep])
                      for name in FIELDS})

    def select(self, mask: NDArray) -> "Frames":
        """The frames where ``mask`` (frames,) is true."""
        return Frames(time=self.time[mask], ids=self.ids, types=self.types,
                      **{name: getattr(self, name)[mask] for name in FIELDS})

    def window(self, start: float, end: float) -> "Frames":
        """Frames with start <= time <= end [s]."""
        return self.select((self.time >= start - 1e-9) & (self.time <= end + 1e-9))

    @property
    def count(self) -> int:
        return int(self.time.size)
