"""Writing results to files: atomic writes and plain tables (CSV, NPZ)."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from os import PathLike
from pathlib import Path

import numpy as np

from fipy_seg.results import ChuteResult, HeapResult


@contextlib.contextmanager
def atomic_path(path: str | PathLike) -> Iterator[str]:
    """Yield a temporary file name beside ``path``; rename it to ``path`` only on success.

    An interrupted or failing write never leaves a file under the final name.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        # mkstemp makes the file private; give it the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_chute_csv(result: ChuteResult, path: str | PathLike) -> None:
    """One row per cell: z, mean diameter, then phi_i for each class (header names a_i)."""
    header = ["z", "mean_diameter"] + [f"phi_a{a:.6g}" for a in result.classes.diameters]
    table = np.column_stack([result.z, result.mean_diameter, result.phi.T])
    with atomic_path(path) as tmp:
        np.savetxt(tmp, table, delimiter=",", header=",".join(header), comments="")


def write_chute_npz(result: ChuteResult, path: str | PathLike) -> None:
    """Fields, classes, layer averages, parameters, diagnostics and versions in one NPZ."""
    arrays = {
        "z": result.z, "phi": result.phi, "diameters": result.classes.diameters,
        "fractions": result.classes.fractions, "mean_diameter": result.mean_diameter,
        "top_average": result.top_average, "bottom_average": result.bottom_average,
    }
    if result.classes.edges is not None:
        arrays["edges"] = result.classes.edges
    _write_npz(path, arrays, result)


def _write_npz(path: str | PathLike, arrays: dict, result) -> None:
    meta = {"parameters": result.parameters, "diagnostics": result.diagnostics,
            "versions": result.versions}
    arrays = {**arrays, "meta_json": np.array(json.dumps(meta, default=_jsonable))}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def _jsonable(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return repr(value)


def write_heap_csv(result: HeapResult, path: str | PathLike) -> None:
    """Deposit profile: one row per column, x/L then c_i(x, -delta) per class (named by a_i [m])."""
    header = ["x_over_L"] + [f"deposit_a{a:.6g}" for a in result.classes.diameters]
    table = np.column_stack([result.x_over_L, result.deposit.T])
    with atomic_path(path) as tmp:
        np.savetxt(tmp, table, delimiter=",", header=",".join(header), comments="")


def write_heap_npz(result: HeapResult, path: str | PathLike) -> None:
    """Fields (n, nz, nx), coordinates, deposit, classes, parameters, diagnostics, versions."""
    _write_npz(path, {"x": result.x, "z": result.z, "L": np.array(result.L), "phi": result.phi,
                      "deposit": result.deposit, "diameters": result.classes.diameters,
                      "fractions": result.classes.fractions}, result)
