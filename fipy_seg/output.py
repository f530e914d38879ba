"""Writing results to files: atomic writes, plain tables (CSV), and saved results (NPZ + JSON)."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from os import PathLike
from pathlib import Path

import numpy as np

from fipy_seg.results import ChuteResult, ConeResult, HeapResult
from fipy_seg.sizes import SizeClasses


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


# The most derived type first: a ConeResult is also a HeapResult.
_KINDS = {"chute": ChuteResult, "cone": ConeResult, "heap": HeapResult}
_ARRAYS = {"chute": ("z", "phi"), "cone": ("x", "z", "phi"), "heap": ("x", "z", "phi")}
_OPTIONAL = ("history", "history_axis", "s")


def _kind(result) -> str:
    for kind, cls in _KINDS.items():
        if isinstance(result, cls):
            return kind
    raise TypeError(f"cannot save a {type(result).__name__}")


def save_result(result: ChuteResult | HeapResult | ConeResult, path: str | PathLike) -> Path:
    """Save a result as NPZ (arrays and an embedded JSON header) plus a readable JSON sidecar.

    The NPZ holds the fields, coordinates, size classes (diameters, fractions, bin edges), the
    S matrix, any history, and ``meta_json``: kind, parameters, diagnostics and versions
    (fipy_seg, FiPy, its solver suite, numpy, scipy). :func:`load_result` reads it back.
    Returns the NPZ path (``.npz`` is appended if missing).
    """
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    kind = _kind(result)
    arrays = {name: getattr(result, name) for name in _ARRAYS[kind]}
    arrays.update({name: getattr(result, name) for name in _OPTIONAL
                   if getattr(result, name) is not None})
    arrays["diameters"] = result.classes.diameters
    arrays["fractions"] = result.classes.fractions
    if result.classes.edges is not None:
        arrays["edges"] = result.classes.edges
    meta = {"kind": kind, "parameters": result.parameters, "diagnostics": result.diagnostics,
            "versions": result.versions}
    if kind != "chute":
        meta["L"] = result.L
    if kind == "chute":
        meta["history_name"] = result.history_name
    text = json.dumps(meta, default=_jsonable, indent=1)
    arrays["meta_json"] = np.array(text)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
    with atomic_path(path.with_suffix(".json")) as tmp:
        Path(tmp).write_text(text)
    return path


def load_result(path: str | PathLike) -> ChuteResult | HeapResult:
    """Read a result written by :func:`save_result` back into its Result object."""
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta_json"]))
        kind = meta.get("kind")
        if kind not in _KINDS:
            raise ValueError(f"{path}: not a fipy_seg result (kind {kind!r})")
        classes = SizeClasses(data["diameters"], data["fractions"],
                              data["edges"] if "edges" in data else None)
        fields = {name: data[name] for name in _ARRAYS[kind]}
        optional = {name: data[name] for name in _OPTIONAL if name in data}
    extra = {"history_name": meta["history_name"]} if kind == "chute" else {"L": meta["L"]}
    return _KINDS[kind](classes=classes, parameters=meta["parameters"],
                        diagnostics=meta["diagnostics"], versions=meta["versions"],
                        **fields, **optional, **extra)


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
