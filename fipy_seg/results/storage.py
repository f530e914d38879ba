"""Writing results to files: atomic writes, tables (CSV), and saved results (NPZ + JSON).

A saved result is an NPZ holding the fields, the grid (:class:`~fipy_seg.results.grid.Grid`), the
size classes, the S matrix, any history and bed, and ``meta_json`` (kind, parameters,
diagnostics, versions), plus the same JSON beside it for reading. :func:`load_result` checks
all of it and names the file and the problem in one ``ValueError``; files of the earlier
layout (no grid) still load, their grid rebuilt from the parameters.
"""

from __future__ import annotations

import json
import zipfile
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np

from fipy_seg.base.atomic import atomic_path, with_suffix
from fipy_seg.physics.sizes import SizeClasses
from fipy_seg.results.grid import Grid, uniform_edges
from fipy_seg.results.result import RESULT_TYPES, Bed, ChuteResult, LayerResult, Result


def _write_table(path: str | PathLike, header: list[str], columns: list[np.ndarray]) -> Path:
    path = with_suffix(path, ".csv")
    with atomic_path(path) as tmp:
        np.savetxt(tmp, np.column_stack(columns), delimiter=",", header=",".join(header),
                   comments="", fmt="%.10g")
    return path


def write_chute_csv(result: ChuteResult, path: str | PathLike) -> Path:
    """One row per cell: z/delta, the mean diameter a/d0, then c of each class."""
    header = ["z_over_delta", "d_mean_over_d0"] + [f"c_{n}" for n in result.class_names]
    return _write_table(path, header, [result.z, result.mean_diameter, *result.phi])


def write_deposit_csv(result: LayerResult, path: str | PathLike) -> Path:
    """Deposit profile: one row per column, x/L (or r/R), the position [m], the deposit's
    size statistics (d10, d50, d90, Sauter d32 and mean diameter [mm], segregation index
    against the feed: :class:`~fipy_seg.results.result.SizeStatistics`), then c of each class at
    the base."""
    label = result.grid.along_label.replace(" / ", "_over_")
    stats = result.deposit_statistics.arrays()
    header = [label, f"{result.grid.axes[0]}_m", *stats] + [f"c_{n}" for n in
                                                            result.class_names]
    return _write_table(path, header, [result.along_over_length, result.grid.along,
                                       *stats.values(), *result.deposit])


# -- saved results -------------------------------------------------------------------------

_OPTIONAL = ("history", "history_axis", "s")
_BED = ("along", "time", "height", "thickness", "phi")


def save_result(result: Result, path: str | PathLike) -> Path:
    """Save a result as NPZ plus a readable JSON sidecar; returns the NPZ path (``.npz`` is
    appended when missing)."""
    path = with_suffix(path, ".npz")
    arrays: dict[str, Any] = {"phi": result.phi, **result.grid.to_arrays(),
                              "diameters": result.classes.diameters,
                              "fractions": result.classes.fractions,
                              "class_names": np.array(result.class_names)}
    arrays.update({name: getattr(result, name) for name in _OPTIONAL
                   if getattr(result, name) is not None})
    if result.classes.edges is not None:
        arrays["edges"] = result.classes.edges
    meta = {"kind": result.kind, "format": 2, "parameters": result.parameters,
            "diagnostics": result.diagnostics, "versions": result.versions,
            "history_name": result.history_name}
    if isinstance(result, LayerResult):
        meta["deposition_rate"] = result.deposition_rate
        if result.bed is not None:
            arrays.update({f"bed_{k}": getattr(result.bed, k) for k in _BED})
            meta["bed_length"] = result.bed.length
    text = json.dumps(meta, default=_jsonable, indent=1)
    arrays["meta_json"] = np.array(text)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    with atomic_path(path.with_suffix(".json")) as tmp:
        Path(tmp).write_text(text)
    return path


def _legacy_grid(kind: str, params: dict, data, meta: dict) -> Grid:
    """The grid of a file saved before results carried one (uniform cells, kinematics from
    the parameters)."""
    from fipy_seg.physics.kinematics import chute_profile, cone_velocity, heap_velocity

    if kind == "chute":
        z = data["z"]
        prof = chute_profile(params.get("profile", "linear"))
        velocity = np.stack([prof.velocity(z), np.zeros_like(z)])
        return Grid("chute", (uniform_edges(-1.0, 0.0, z.size),), velocity,
                    params["Gamma"] * prof.shear(z))
    x, z = data["x"], data["z"]
    delta, k, length = float(params["delta"]), float(params["k"]), float(meta["L"])
    start = float(params["r_feed"]) if kind == "cone" else 0.0
    X, Z = np.meshgrid(x, z)
    if kind == "cone":
        u, w = cone_velocity(X, Z, params["Q"], length, delta, k)
    else:
        u, w = heap_velocity(X, Z, params["q"], length, delta, k)
    return Grid(kind, (uniform_edges(start, length, x.size), uniform_edges(-delta, 0.0, z.size)),
                np.stack([u.ravel(), w.ravel()]), (k / delta * u).ravel(), length)


def load_result(path: str | PathLike) -> Result:
    """Read a result written by :func:`save_result` back into its Result object.

    ``FileNotFoundError`` if there is no file; ``ValueError`` naming the file and the
    problem if it is not a readable fipy_seg result (not an NPZ, truncated, no metadata, an
    unknown kind, arrays of the wrong shape or not finite).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no saved result at {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            contents = {name: data[name] for name in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise ValueError(f"{path}: not a readable NPZ file ({err})") from None
    try:
        return _build(contents)
    except (KeyError, ValueError, TypeError, json.JSONDecodeError) as err:
        text = f"missing {err}" if isinstance(err, KeyError) else str(err)
        raise ValueError(f"{path}: not a valid fipy_seg result ({text})") from None


def _build(data: dict[str, np.ndarray]) -> Result:
    meta = json.loads(str(data["meta_json"]))
    kind = meta.get("kind")
    if kind not in RESULT_TYPES:
        raise ValueError(f"unknown kind {kind!r}; expected one of {sorted(RESULT_TYPES)}")
    for name in ("parameters", "diagnostics", "versions"):
        if not isinstance(meta.get(name), dict):
            raise ValueError(f"metadata {name!r} must be a mapping")
    classes = SizeClasses(np.asarray(data["diameters"], float),
                          np.asarray(data["fractions"], float),
                          np.asarray(data["edges"], float) if "edges" in data else None)
    n = classes.n
    if classes.fractions.shape != (n,) or n < 2:
        raise ValueError("diameters and fractions must list the same >= 2 classes")
    grid = (Grid.from_arrays(data) if "grid_kind" in data
            else _legacy_grid(kind, meta["parameters"], data, meta))
    phi = np.asarray(data["phi"], float)
    optional = {name: np.asarray(data[name], float) for name in _OPTIONAL if name in data}
    for name, value in [("phi", phi)] + list(optional.items()):
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{name} holds non-finite values")
    if "history" in optional:
        frames = optional["history"].shape[0]
        if optional["history"].shape[1:] != phi.shape or \
                optional.get("history_axis", np.empty(0)).shape != (frames,):
            raise ValueError(f"history {optional['history'].shape} does not match phi "
                             f"{phi.shape} and its axis")
    if "s" in optional and optional["s"].shape != (n, n):
        raise ValueError(f"s must be ({n}, {n}), got {optional['s'].shape}")
    extra: dict[str, Any] = {}
    if kind != "chute":
        extra["deposition_rate"] = float(meta.get("deposition_rate",
                                                  _legacy_rate(kind, meta["parameters"],
                                                               grid.length)))
        if "bed_phi" in data:
            extra["bed"] = Bed(length=float(meta["bed_length"]),
                               **{k: np.asarray(data[f"bed_{k}"], float) for k in _BED})
    return RESULT_TYPES[kind](classes=classes, phi=phi, grid=grid,
                              parameters=meta["parameters"], diagnostics=meta["diagnostics"],
                              versions=meta["versions"],
                              history_name=meta.get("history_name", ""), **optional, **extra)


def _legacy_rate(kind: str, params: dict, length: float) -> float:
    """Deposition rate of an old file: q/L (heap) or Q / (pi R^2) (cone)."""
    return float(params["Q"]) / (np.pi * length**2) if kind == "cone" else \
        float(params["q"]) / length


def _jsonable(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return repr(value)
