"""Writing results to files: atomic writes, tables (CSV), and saved results (NPZ + JSON).

A saved result is an NPZ holding the fields, the grid (:class:`~fipy_seg.results.grid.Grid`), the
size classes, the S matrix, any history and bed, the closures at the cell centres
(segregation factor b, D [m^2/s]), and ``meta_json`` (format, kind, parameters,
diagnostics, versions), plus the same JSON beside it for reading. A mixture of species
(:attr:`~fipy_seg.results.result.Result.species_law`) adds each species' density and, in
``meta_json``, the coefficients of its size-and-density law. :func:`load_result` checks
every array against the format before it builds anything (shapes against the grid and the
number of classes, finiteness, ranges, sums, ordering, an antisymmetric S) and names the
file, the field and what was expected in one :class:`ResultFileError` (a ``ValueError``);
files of the first layout (format 1: no grid) still load, their grid rebuilt from the
parameters, and a chute of formats 1-3, which held D/D_ref, loads with D [m^2/s].
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
import zlib
from os import PathLike
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from fipy_seg.base import checks as check
from fipy_seg.base.atomic import atomic_path, with_suffix
from fipy_seg.physics.sizes import SizeClasses
from fipy_seg.physics.species import Duan2021, LogRatioSuperposition, SizeDensityLaw
from fipy_seg.results.grid import KINDS, Grid, uniform_edges
from fipy_seg.results.result import (BOUND_TOLERANCE, RESULT_TYPES, Bed, ChuteResult,
                                     LayerResult, Result)


def _write_table(path: str | PathLike, header: list[str], columns: list[np.ndarray]) -> Path:
    path = with_suffix(path, ".csv")
    with atomic_path(path) as tmp:
        np.savetxt(tmp, np.column_stack(columns), delimiter=",", header=",".join(header),
                   comments="", fmt="%.10g")
    return path


def _mass_columns(result: Result, deposit: bool = False) -> tuple[list[str], list[np.ndarray]]:
    """The columns ``m_<class>`` of a mixture of species: each species' local mass fraction in
    every cell, or (``deposit``) in the base row of a layer; none for a size-only result."""
    if result.species_law is None:
        return [], []
    m = result.mass_fractions
    if deposit:
        # the deposit is the base row of cells (phi[:, 0, :]), and mass fractions are per cell
        m = m.reshape(result.phi.shape)[:, 0, :]
    return [f"m_{n}" for n in result.class_names], list(m)


def write_chute_csv(result: ChuteResult, path: str | PathLike) -> Path:
    """One row per cell: z/delta, the mean diameter a/d0, then c of each class (and, for a
    mixture of species, the local mass fraction ``m_<class>`` of each)."""
    m_header, m_columns = _mass_columns(result)
    header = ["z_over_delta", "d_mean_over_d0"] + [f"c_{n}" for n in result.class_names]
    return _write_table(path, header + m_header,
                        [result.z, result.mean_diameter, *result.phi, *m_columns])


def write_deposit_csv(result: LayerResult, path: str | PathLike) -> Path:
    """Deposit profile: one row per column, x/L (or r/R), the position [m], the deposit's
    size statistics (d10, d50, d90, Sauter d32 and mean diameter [mm], segregation index
    against the feed: :class:`~fipy_seg.results.result.SizeStatistics`), then c of each class at
    the base (and, for a mixture of species, the mass fraction ``m_<class>`` of each)."""
    label = result.grid.along_label.replace(" / ", "_over_")
    stats = result.deposit_statistics.arrays()
    m_header, m_columns = _mass_columns(result, deposit=True)
    header = [label, f"{result.grid.axes[0]}_m", *stats] + [f"c_{n}" for n in
                                                            result.class_names]
    return _write_table(path, header + m_header,
                        [result.along_over_length, result.grid.along, *stats.values(),
                         *result.deposit, *m_columns])


# -- saved results -------------------------------------------------------------------------

_OPTIONAL = ("history", "history_axis", "s")
_BED = ("along", "time", "height", "thickness", "phi")

FORMAT = 4
"""The layout :func:`save_result` writes (``meta_json["format"]``) for a size-only result."""

SPECIES_FORMAT = 5
"""The layout :func:`save_result` writes for a mixture of species: a reader of format 2 or 4
only refuses it instead of loading it without its densities."""

FORMATS = {1: "the first release's: no grid, no format key; the grid is rebuilt from the "
              "parameters",
           2: "the grid, the deposition rate and any bed saved with the fields",
           3: "format 2 for a mixture of species: each species' density (``densities``) and "
              "the coefficients of its size-and-density law (``species_coefficients``)",
           4: "format 2 with a chute's diffusivity in m^2/s (formats 1-3 hold it as D/D_ref, "
              "converted on loading)",
           5: "format 3 with a chute's diffusivity in m^2/s"}
"""The layouts :func:`load_result` reads, by ``format`` number."""

_SPECIES_FORMATS = (3, SPECIES_FORMAT)
"""The formats of a mixture of species."""

_CHUTE_D_OVER_DREF_FORMATS = (1, 2, 3)
"""The formats whose chute ``diffusivity`` is D/D_ref: :func:`load_result` returns D
[m^2/s], D/D_ref times the record's ``D_ref_m2_s``."""

SPECIES_COEFFICIENTS: dict[str, type] = {cls.__name__: cls for cls in
                                         (Duan2021, LogRatioSuperposition)}
"""The pair coefficients of a :class:`~fipy_seg.physics.species.SizeDensityLaw` a saved result
can hold, by class name: dataclasses rebuilt from their fields (``meta_json
["species_coefficients"]``)."""


def _species_meta(law: SizeDensityLaw) -> dict[str, Any]:
    """``meta_json["species_coefficients"]`` of a law: its coefficients' class name and
    fields; a ``ValueError`` for coefficients no file can rebuild."""
    coefficients = law.coefficients
    name = type(coefficients).__name__
    # the exact class: a subclass or a look-alike of the same name may compute otherwise
    if SPECIES_COEFFICIENTS.get(name) is not type(coefficients):
        raise ValueError(f"cannot save a result whose species_law has coefficients of type "
                         f"{type(coefficients).__module__}.{type(coefficients).__qualname__}: a "
                         f"saved result rebuilds only {sorted(SPECIES_COEFFICIENTS)} from "
                         f"their fields")
    return {"name": name, "fields": dataclasses.asdict(coefficients)}


def save_result(result: Result, path: str | PathLike) -> Path:
    """Save a result as NPZ plus a readable JSON sidecar; returns the NPZ path (``.npz`` is
    appended when missing).

    Raises
    ------
    ValueError
        Before writing anything, for a mixture of species whose law's coefficients are not
        one of :data:`SPECIES_COEFFICIENTS`.
    """
    path = with_suffix(path, ".npz")
    law = result.species_law
    species = None if law is None else _species_meta(law)
    arrays: dict[str, Any] = {"phi": result.phi, **result.grid.to_arrays(),
                              "diameters": result.classes.diameters,
                              "fractions": result.classes.fractions,
                              "class_names": np.array(result.class_names)}
    arrays.update({name: getattr(result, name) for name in _OPTIONAL
                   if getattr(result, name) is not None})
    if result.classes.edges is not None:
        arrays["edges"] = result.classes.edges
    meta = {"kind": result.kind, "format": FORMAT if law is None else SPECIES_FORMAT,
            "parameters": result.parameters, "diagnostics": result.diagnostics,
            "versions": result.versions, "history_name": result.history_name}
    if law is not None:
        arrays["densities"] = law.densities
        meta["species_coefficients"] = species
    arrays.update({name: getattr(result, name) for name in result.CELL_CLOSURES
                   if getattr(result, name) is not None})
    if isinstance(result, LayerResult):
        meta["deposition_rate"] = result.deposition_rate
        if result.bed is not None:
            arrays.update({f"bed_{k}": getattr(result.bed, k) for k in _BED})
            if result.bed.fed is not None:
                arrays["bed_fed"] = result.bed.fed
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


# -- loading: every field checked against the format before anything is built -------------

CONCENTRATION_TOLERANCE = BOUND_TOLERANCE
"""How far a saved concentration may leave [0, 1], and its sum over the classes leave 1, in any
cell of ``phi``, ``history`` or ``bed_phi`` (1e-9). The solvers meet both to the Newton
tolerance (at most 3e-11 measured; the bed is normalised by construction) and warn beyond
:data:`~fipy_seg.results.result.BOUND_TOLERANCE`. A result kept despite that warning records
how far off it is in its diagnostics (``max_sum_error``, ``min_concentration``,
``max_concentration``; FiPy's class-by-class sweeps drift 2e-9): its file is held to what it
records instead, and never to more than :data:`RECORDED_ERROR_LIMIT`."""

RECORDED_ERROR_LIMIT = check.FRACTION_TOLERANCE
"""The most a file's own diagnostics widen :data:`CONCENTRATION_TOLERANCE` (1e-6): the package
refuses input fractions further than this from summing to 1, so a field further off is no
mixture, whatever its file says."""

SAVED_FRACTION_TOLERANCE = BOUND_TOLERANCE
"""How far saved overall or feed fractions may leave [0, 1] and their sum leave 1 (1e-9): every
solve renormalises its fractions on input, so they sum to 1 to round-off."""

ANTISYMMETRY_TOLERANCE = 1e-6
"""Largest |S_ij + S_ji| of a saved S matrix, relative to max |S|: what
:func:`~fipy_seg.physics.percolation.s_matrix` accepts of a law (it keeps the exactly
antisymmetric part, which is what is saved)."""

LENGTH_TOLERANCE = 1e-9
"""Relative agreement of a length saved twice (the last cell edge along a layer and L or R,
the bed's length and positions against the grid's): edges are built to end at L to round-off,
and cell sizes given by a user must add up to L within this."""


class ResultFileError(ValueError):
    """A file :func:`load_result` refuses: not a readable NPZ, or not a valid fipy_seg result.

    The message names the file, the field and what was expected. ``path`` is the file and
    ``field`` the NPZ array or ``meta_json`` entry at fault (None when the file is no
    readable NPZ at all).
    """

    def __init__(self, path: Path, field: str | None, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path = path
        self.field = field
        self.message = message

    def __reduce__(self) -> tuple[type, tuple[Path, str | None, str]]:
        # rebuilt from its three parts (a worker process hands it back pickled)
        return type(self), (self.path, self.field, self.message)


_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
"""The starts np.load takes for an NPZ (a zip archive, or an empty one)."""

_READ_ERRORS = (OSError, EOFError, ValueError, KeyError, RuntimeError, NotImplementedError,
                zipfile.BadZipFile, zlib.error)
"""What reading a damaged zip or .npy member raises (truncation, bad CRC, bad header,
encrypted or unknown compression, object arrays)."""


def _finite(value: Any) -> float | None:
    """``value`` as a float if it is a finite real number (not a bool), else None."""
    if not check.is_number(value):
        return None
    try:
        v = float(value)
    except OverflowError:                       # a JSON integer of 400 digits
        return None
    return v if np.isfinite(v) else None


def _reason(err: BaseException) -> str:
    """What went wrong reading an archive, without numpy's advice on pickles: loading an
    untrusted file with ``allow_pickle`` can run any code, so no message suggests it."""
    text = str(err) or type(err).__name__
    if "pickle" in text.lower():
        return "it holds pickled Python objects, which are never loaded from a file"
    return text


def _read_archive(path: Path) -> dict[str, np.ndarray]:
    """Every array of the NPZ at ``path``, read without unpickling anything."""
    def refuse(why: str) -> NoReturn:
        raise ResultFileError(path, None, f"not a readable NPZ file ({why})") from None

    try:
        with open(path, "rb") as fh:
            magic = fh.read(6)
    except OSError as err:
        refuse(f"cannot be opened: {err.strerror or err}")
    if not magic:
        refuse("the file is empty")
    if magic[:4] not in _ZIP_MAGIC:
        # np.load would take anything else for a pickle and suggest loading it unsafely
        refuse("a single .npy array, not an archive of them" if magic == b"\x93NUMPY"
               else "not a zip archive of .npy arrays")
    contents = {}
    try:
        with np.load(path, allow_pickle=False) as data:
            for name in data.files:
                try:
                    value = data[name]
                except _READ_ERRORS as err:
                    refuse(f"array {name!r} cannot be read: {_reason(err)}")
                if not isinstance(value, np.ndarray):
                    refuse(f"member {name!r} is not a .npy array")
                contents[name] = value
    except ResultFileError:
        raise
    except _READ_ERRORS as err:
        refuse(f"truncated or corrupt: {_reason(err)}")
    return contents


class _Reader:
    """The arrays of one file, checked a field at a time; every refusal names the file, the
    field and what was expected."""

    def __init__(self, path: Path, data: dict[str, np.ndarray]) -> None:
        self.path = path
        self.data = data

    def fail(self, field: str, text: str) -> NoReturn:
        raise ResultFileError(self.path, field,
                              f"not a valid fipy_seg result: {text}") from None

    def has(self, name: str) -> bool:
        return name in self.data

    def array(self, name: str, shape: tuple[int, ...] | None = None, ndim: int | None = None,
              what: str = "") -> np.ndarray:
        """The array ``name`` as floats: present, of real numbers, of ``shape`` (or ``ndim``
        dimensions) and finite. ``what`` says what it holds, for the messages."""
        about = f" ({what})" if what else ""
        if name not in self.data:
            self.fail(name, f"missing array {name!r}{about}")
        value = self.data[name]
        if value.dtype.kind not in "fiu":
            self.fail(name, f"{name} must hold real numbers{about}, got dtype {value.dtype}")
        if shape is not None and value.shape != tuple(shape):
            self.fail(name, f"{name} must have shape {tuple(shape)}{about}, got {value.shape}")
        if ndim is not None and value.ndim != ndim:
            self.fail(name, f"{name} must be a {ndim}-dimensional array{about}, got shape "
                            f"{value.shape}")
        value = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(value)):
            first = np.unravel_index(np.argmin(np.isfinite(value)), value.shape)
            self.fail(name, f"{name} holds non-finite values (nan or inf, first at index "
                            f"{tuple(int(i) for i in first)}); expected finite numbers")
        return value

    def text(self, name: str, what: str) -> str:
        """The 0-d string array ``name``."""
        if name not in self.data:
            self.fail(name, f"missing array {name!r} ({what})")
        value = self.data[name]
        if value.shape != () or value.dtype.kind != "U":
            self.fail(name, f"{name} must be a single string ({what}), got an array of dtype "
                            f"{value.dtype} and shape {value.shape}")
        return str(value)

    def number(self, field: str, value: Any, low: float, what: str,
               strict: bool = False) -> float:
        """A finite number >= ``low`` (> ``low`` when ``strict``) read from the metadata."""
        v = _finite(value)
        if v is None or not (v > low if strict else v >= low):
            self.fail(field, f"{field} must be a finite number {'>' if strict else '>='} "
                             f"{low:g} ({what}), got {value!r:.60}")
        return v

    def mixture(self, name: str, c: np.ndarray, tol: float, axis: int = 0,
                occupied: np.ndarray | None = None) -> None:
        """Volume fractions ``c`` along ``axis`` (the classes): each in [0, 1] and their sum 1,
        within ``tol``; where ``occupied`` is False (bed cells nothing was laid in) a sum of
        0 is allowed too."""
        low, high = float(c.min()), float(c.max())
        if low < -tol or high > 1.0 + tol:
            self.fail(name, f"{name} must lie in [0, 1] within {tol:.3g}, got values from "
                            f"{low:.6g} to {high:.6g}")
        total = c.sum(axis=axis)
        off = np.abs(total - 1.0)
        if occupied is not None:
            # a bed column where no grain was laid holds no volume, so its fractions are 0
            off = np.where(occupied, off, np.minimum(off, np.abs(total)))
        worst = np.unravel_index(np.argmax(off), off.shape)
        if off[worst] > tol:
            where = f" at cell {tuple(int(i) for i in worst)}" if off.ndim else ""
            self.fail(name, f"{name} must sum to 1 over the classes"
                            f"{' in every cell' if off.ndim else ''} within {tol:.3g}, got "
                            f"{total[worst]:.12g}{where}")


def load_result(path: str | PathLike) -> Result:
    """Read a result written by :func:`save_result` back into its Result object.

    Every array is checked against the format before anything is built: the format (one of
    :data:`FORMATS`), shapes against the grid and the number of classes, finiteness, ranges
    (0 <= concentrations and fractions <= 1, diameters > 0 and distinct, bin edges and cell
    edges increasing, bed thickness and a layer's per-cell segregation factor and D >= 0),
    sums over the classes (tolerances :data:`CONCENTRATION_TOLERANCE` and
    :data:`SAVED_FRACTION_TOLERANCE`), times in order and an antisymmetric S
    (:data:`ANTISYMMETRY_TOLERANCE`). A mixture of species (format 3 or 5) holds
    densities > 0, one per species, distinct (diameter, density) pairs in place of distinct
    diameters, no S, and coefficients of a class of :data:`SPECIES_COEFFICIENTS`. A chute of
    formats 1-3 held its diffusivity as D/D_ref: it is returned in m^2/s, times the
    record's ``D_ref_m2_s`` (a :class:`ResultFileError` if the record has none). Nothing is
    unpickled.

    Parameters
    ----------
    path : str or path-like
        The NPZ file.

    Returns
    -------
    Result
        A ChuteResult, HeapResult or ConeResult, as saved.

    Raises
    ------
    FileNotFoundError
        If there is no file at ``path``.
    ResultFileError
        A ``ValueError`` naming the file, the field and what was expected, if the file is
        not a readable NPZ (empty, truncated, random bytes, pickled objects) or not a valid
        fipy_seg result (a missing array, an unknown format or kind, a wrong shape, values
        that are not finite or out of range).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no saved result at {path}")
    reader = _Reader(path, _read_archive(path))
    try:
        return _build(reader)
    except ResultFileError:
        raise
    except (KeyError, ValueError, TypeError) as err:
        # something the checks let through and a constructor refused: still name the file
        text = f"missing {err}" if isinstance(err, KeyError) else str(err)
        raise ResultFileError(path, None, f"not a valid fipy_seg result ({text})") from None


def _build(r: _Reader) -> Result:
    meta, fmt = _metadata(r)
    kind = meta["kind"]
    species = fmt in _SPECIES_FORMATS
    classes = _classes(r, species)
    n = classes.n
    grid = _grid(r, kind, fmt, meta)
    tol = _concentration_tolerance(meta["diagnostics"])
    phi = r.array("phi", (n, *grid.shape), what=f"{n} classes on the grid's {grid.shape} cells")
    r.mixture("phi", phi, tol)
    optional: dict[str, Any] = {}
    if species:
        optional["species_law"] = _species_law(r, meta, classes)
        if r.has("s"):
            r.fail("s", "a mixture of species holds no S matrix (its law gives S from the "
                        "local concentrations)")
    elif r.has("s"):
        optional["s"] = _s_matrix(r, n)
    if r.has("history") or r.has("history_axis"):
        optional.update(_history(r, phi.shape, tol))
    extra: dict[str, Any] = {}
    if kind != "chute":
        if "deposition_rate" in meta:
            rate = meta["deposition_rate"]
        else:
            try:
                rate = _legacy_rate(kind, meta["parameters"], grid.length)
            except (KeyError, TypeError, ValueError) as err:
                why = f"missing {err}" if isinstance(err, KeyError) else str(err)
                r.fail('meta_json["deposition_rate"]', 'meta_json has no "deposition_rate" and '
                                                       f"its parameters give none ({why})")
        extra["deposition_rate"] = r.number('meta_json["deposition_rate"]', rate, 0.0,
                                            "the speed at which the bed rises [m/s]")
        if "bed_length" in meta or any(r.has(f"bed_{k}") for k in _BED):
            extra["bed"] = _bed(r, meta, grid, n, tol)
    extra.update(_cell_closures(r, grid))
    if kind == "chute" and fmt in _CHUTE_D_OVER_DREF_FORMATS and "diffusivity" in extra:
        extra["diffusivity"] = extra["diffusivity"] * _chute_reference(r, meta, fmt)
    return RESULT_TYPES[kind](classes=classes, phi=phi, grid=grid,
                              parameters=meta["parameters"], diagnostics=meta["diagnostics"],
                              versions=meta["versions"], history_name=meta["history_name"],
                              **optional, **extra)


def _metadata(r: _Reader) -> tuple[dict[str, Any], int]:
    """The JSON header (format, kind, parameters, diagnostics, versions, history name) and
    the format number (1 when the file names none: the first release wrote none)."""
    text = r.text("meta_json", "the JSON header every saved result holds: format, kind, "
                               "parameters, diagnostics, versions")
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as err:
        r.fail("meta_json", f"meta_json must be JSON, got {err}")
    if not isinstance(meta, dict):
        r.fail("meta_json", f"meta_json must be a JSON object, got {type(meta).__name__}")
    fmt = meta.get("format", 1)
    if isinstance(fmt, bool) or not isinstance(fmt, int) or fmt not in FORMATS:
        known = "; ".join(f"{k} ({about})" for k, about in FORMATS.items())
        r.fail('meta_json["format"]', f'meta_json["format"] {fmt!r:.60} is not a format this '
                                      f"version reads; expected one of {known}")
    kind = meta.get("kind")
    if not isinstance(kind, str) or kind not in RESULT_TYPES:
        r.fail('meta_json["kind"]', f'meta_json["kind"]: unknown kind {kind!r:.60}; expected '
                                    f"one of {sorted(RESULT_TYPES)}")
    for name in ("parameters", "diagnostics", "versions"):
        if not isinstance(meta.get(name), dict):
            r.fail(f'meta_json["{name}"]', f'meta_json["{name}"] must be a JSON object (a '
                                           f"mapping), got {meta.get(name)!r:.60}")
    meta.setdefault("history_name", "")
    if not isinstance(meta["history_name"], str):
        r.fail('meta_json["history_name"]', 'meta_json["history_name"] must be a string ("t", '
                                             f'"x" or ""), got {meta["history_name"]!r}')
    return meta, fmt


def _classes(r: _Reader, species: bool) -> SizeClasses:
    """Diameters (as :func:`~fipy_seg.base.checks.diameters` requires: >= 2, > 0, distinct;
    for a mixture of ``species`` they may repeat, :func:`_species_law` checking the
    (diameter, density) pairs), fractions in [0, 1] summing to 1, and bin edges (n + 1,
    increasing) if any."""
    a = r.array("diameters", ndim=1, what="one diameter per size class")
    if species:
        if a.size < 2 or np.any(a <= 0):
            r.fail("diameters", f"diameters must list at least 2 species, each > 0, got "
                                f"{a.tolist()}")
    else:
        try:
            check.diameters("diameters", a)
        except (TypeError, ValueError) as err:
            r.fail("diameters", str(err))
    n = a.size
    f = r.array("fractions", (n,), what="one volume fraction per class")
    r.mixture("fractions", f, SAVED_FRACTION_TOLERANCE)
    edges = None
    if r.has("edges"):
        edges = r.array("edges", (n + 1,), what=f"the bin edges of {n} classes")
        if edges[0] < 0 or np.any(np.diff(edges) <= 0):
            r.fail("edges", f"edges must be >= 0 and strictly increasing (bin edges), got "
                            f"{edges.tolist()}")
    if r.has("class_names") and r.data["class_names"].shape != (n,):
        r.fail("class_names", f"class_names must have shape ({n},) (one name per class), "
                              f"got {r.data['class_names'].shape}")
    return SizeClasses(a, f, edges)


def _species_law(r: _Reader, meta: dict[str, Any], classes: SizeClasses) -> SizeDensityLaw:
    """The size-and-density law of a mixture of species: one density > 0 per species, the
    (diameter, density) pairs distinct, and coefficients of a class of
    :data:`SPECIES_COEFFICIENTS` rebuilt from exactly its fields."""
    n = classes.n
    rho = r.array("densities", (n,), what="the material density of each species [kg/m^3]")
    if rho.min() <= 0:
        r.fail("densities", f"densities must be > 0 [kg/m^3], got {rho.min():.6g} for species "
                            f"{int(rho.argmin())}")
    pairs = list(zip(classes.diameters.tolist(), rho.tolist()))
    if len(set(pairs)) < n:
        twice = next(p for k, p in enumerate(pairs) if p in pairs[:k])
        r.fail("densities", f"densities must make the species' (diameter, density) pairs "
                            f"distinct, got {twice} twice")
    field = 'meta_json["species_coefficients"]'
    saved = meta.get("species_coefficients")
    if not isinstance(saved, dict) or not isinstance(saved.get("name"), str) \
            or not isinstance(saved.get("fields"), dict):
        r.fail(field, f'{field} must be a JSON object {{"name": <class name>, "fields": '
                      f"{{...}}}} (the coefficients of the species' law), got {saved!r:.80}")
    cls = SPECIES_COEFFICIENTS.get(saved["name"])
    if cls is None:
        r.fail(field, f"{field}: unknown coefficients {saved['name']!r:.60}; expected one of "
                      f"{sorted(SPECIES_COEFFICIENTS)}")
    expect = {f.name for f in dataclasses.fields(cls)}
    if set(saved["fields"]) != expect:
        # a missing field would silently take its default
        r.fail(field, f'{field}["fields"] of {saved["name"]} must hold exactly '
                      f"{sorted(expect)}, got {sorted(saved['fields'])}")
    try:
        coefficients = cls(**saved["fields"])
        return SizeDensityLaw(classes.diameters, rho, coefficients, warn=False)
    except (TypeError, ValueError) as err:
        r.fail(field, f"{field} gives no law for these species: {err}")


def _edges(r: _Reader, name: str, axis: str) -> np.ndarray:
    e = r.array(name, ndim=1, what=f"the cell edges along {axis}")
    if e.size < 2 or np.any(np.diff(e) <= 0):
        why = (f"they stop increasing after index {int(np.argmax(np.diff(e) <= 0))}"
               if e.size >= 2 else f"got {e.size}")
        r.fail(name, f"{name} (the cell edges along {axis}) must be >= 2 strictly increasing "
                     f"values (cells of positive width); {why}")
    return e


def _grid(r: _Reader, kind: str, fmt: int, meta: dict[str, Any]) -> Grid:
    """The saved grid (checked: kind, edges, finite velocity and shear, L > 0), or for a
    first-format file the grid rebuilt from the parameters."""
    if fmt == 1 and not r.has("grid_kind"):
        grid = _checked_legacy_grid(r, kind, meta)
    else:
        saved = r.text("grid_kind", "the kind of grid")
        if saved != kind:
            r.fail("grid_kind", f"grid_kind must be the result's kind {kind!r}, got {saved!r}")
        length = float(r.array("grid_length", (), what="L, R, or 1 for a chute"))
        if not length > 0:
            r.fail("grid_length", f"grid_length must be > 0 (L, R, or 1 for a chute), got "
                                  f"{length!r}")
        edges = tuple(_edges(r, f"grid_edges_{k}", axis) for k, axis in enumerate(KINDS[kind]))
        cells = int(np.prod([e.size - 1 for e in edges]))
        velocity = r.array("grid_velocity", (2, cells),
                           what="the along and across components at each cell centre")
        shear = r.array("grid_shear", (cells,), what="the shear rate at each cell centre")
        grid = Grid(kind, edges, velocity, shear, length)
    if grid.axisymmetric and grid.edges[0][0] < 0:
        r.fail("grid_edges_0", f"grid_edges_0 of a cone must start at r >= 0, got "
                               f"{float(grid.edges[0][0])!r}")
    if kind != "chute" and abs(grid.edges[0][-1] - grid.length) > LENGTH_TOLERANCE * grid.length:
        r.fail("grid_length", f"grid_length must equal the last cell edge along the layer "
                              f"{float(grid.edges[0][-1])!r} (L or R), got {grid.length!r}")
    return grid


def _checked_legacy_grid(r: _Reader, kind: str, meta: dict[str, Any]) -> Grid:
    """:func:`_legacy_grid` from checked coordinates, its velocity and shear finite."""
    coords = {"z": r.array("z", ndim=1, what="cell centres across the layer")}
    if kind != "chute":
        coords["x"] = r.array("x", ndim=1, what="cell centres along the layer")
    try:
        grid = _legacy_grid(kind, meta["parameters"], coords, meta)
    except (KeyError, TypeError, ValueError) as err:
        why = f"missing {err}" if isinstance(err, KeyError) else str(err)
        r.fail("meta_json", f"the grid of a format-1 {kind} file is rebuilt from meta_json, "
                            f"which cannot give it ({why})")
    if not (np.all(np.isfinite(grid.velocity)) and np.all(np.isfinite(grid.shear))):
        r.fail('meta_json["parameters"]', 'meta_json["parameters"] must give a finite velocity '
                                          "and shear for the rebuilt grid of a format-1 file")
    return grid


def _concentration_tolerance(diagnostics: dict[str, Any]) -> float:
    """:data:`CONCENTRATION_TOLERANCE`, or what the diagnostics record if that is more (a
    result that warned when made), never more than :data:`RECORDED_ERROR_LIMIT`."""
    worst = 0.0
    for key, sign, offset in (("max_sum_error", 1.0, 0.0), ("min_concentration", -1.0, 0.0),
                              ("max_concentration", 1.0, -1.0)):
        value = _finite(diagnostics.get(key))
        if value is not None:
            worst = max(worst, sign * value + offset)
    # the recorded numbers were computed from these very arrays; 1e-6 covers any re-summation
    return min(max(CONCENTRATION_TOLERANCE, worst * (1 + 1e-6)), RECORDED_ERROR_LIMIT)


def _s_matrix(r: _Reader, n: int) -> np.ndarray:
    s = r.array("s", (n, n), what="the S matrix, a row and a column per class")
    scale = max(float(np.abs(s).max()), 1e-300)
    asymmetry = float(np.abs(s + s.T).max())
    if asymmetry > ANTISYMMETRY_TOLERANCE * scale:
        r.fail("s", f"s must be antisymmetric, S_ij = -S_ji (within {ANTISYMMETRY_TOLERANCE:g} "
                    f"of max |S| = {scale:.3g}), got |S_ij + S_ji| up to {asymmetry:.3g}")
    return s


_CELL_CLOSURES = {"segregation_factor": "the segregation closure's factor b at each cell "
                                         "centre (S = b s)",
                  "diffusivity": "D at each cell centre [m^2/s] (a chute's D/D_ref before "
                                 "format 4)"}
"""What a result's per-cell closure arrays hold
(:attr:`~fipy_seg.results.result.Result.CELL_CLOSURES`), for the messages."""


def _cell_closures(r: _Reader, grid: Grid) -> dict[str, np.ndarray]:
    """The closures' arrays a file holds (results saved before them hold none, and a
    closure whose factor is 1 saves no factor): one finite value >= 0 per cell."""
    out = {}
    for name in Result.CELL_CLOSURES:
        if not r.has(name):
            continue
        value = r.array(name, (grid.cells,), what=_CELL_CLOSURES[name])
        if value.min() < 0:
            r.fail(name, f"{name} ({_CELL_CLOSURES[name]}) must be >= 0, got "
                         f"{value.min():.6g} at cell {int(value.argmin())}")
        out[name] = value
    return out


def _chute_reference(r: _Reader, meta: dict[str, Any], fmt: int) -> float:
    """D_ref [m^2/s] of a chute saved in a format whose ``diffusivity`` is D/D_ref."""
    where = 'meta_json["parameters"]["D_ref_m2_s"]'
    if "D_ref_m2_s" not in meta["parameters"]:
        r.fail(where, f"a chute of format {fmt} holds its diffusivity as D/D_ref, and without "
                      f"{where} it cannot be given in m^2/s")
    return r.number(where, meta["parameters"]["D_ref_m2_s"], 0.0,
                    "the chute's reference D_ref [m^2/s] (its diffusivity is D/D_ref)", True)


def _history(r: _Reader, shape: tuple[int, ...], tol: float) -> dict[str, np.ndarray]:
    """Saved frames (frames, *phi's shape), each a mixture, and their times or distances in
    order."""
    history = r.array("history", what="the saved frames; history_axis times them")
    if history.ndim != len(shape) + 1 or history.shape[1:] != shape or history.shape[0] < 1:
        r.fail("history", f"history must have shape (frames >= 1, {', '.join(map(str, shape))}) "
                          f"(frames of phi {shape}), got {history.shape}")
    frames = history.shape[0]
    axis = r.array("history_axis", (frames,), what="the time or distance of each frame")
    if np.any(np.diff(axis) < 0):
        r.fail("history_axis", f"history_axis must be non-decreasing (the frames in order), "
                               f"got a decrease after index {int(np.argmax(np.diff(axis) < 0))}")
    r.mixture("history", history, tol, axis=1)
    return {"history": history, "history_axis": axis}


def _bed(r: _Reader, meta: dict[str, Any], grid: Grid, n: int, tol: float) -> Bed:
    """The deposited layers: times in order, thicknesses >= 0, compositions that are mixtures
    (where anything was laid), positions and length those of the grid."""
    nx = grid.shape[1]
    time = r.array("bed_time", ndim=1, what="the times bounding each deposited layer")
    layers = time.size - 1
    if layers < 1:
        r.fail("bed_time", f"bed_time must hold >= 2 times (one more than the layers), got "
                           f"{time.size}")
    if np.any(np.diff(time) < 0):
        r.fail("bed_time", f"bed_time must be non-decreasing (layers laid one after another), "
                           f"got a decrease after index {int(np.argmax(np.diff(time) < 0))}")
    height = r.array("bed_height", (layers,), what="the mid-height of each layer")
    thickness = r.array("bed_thickness", (layers, nx), what="layers x columns")
    if thickness.min() < 0:
        r.fail("bed_thickness", f"bed_thickness must be >= 0, got {thickness.min():.6g}")
    phi = r.array("bed_phi", (n, layers, nx), what="classes x layers x columns")
    r.mixture("bed_phi", phi, tol, occupied=thickness > 0)
    along = r.array("bed_along", (nx,), what="the grid's column centres")
    if np.abs(along - grid.along).max() > LENGTH_TOLERANCE * grid.length:
        r.fail("bed_along", "bed_along must be the grid's column centres (within "
                            f"{LENGTH_TOLERANCE:g} of L), off by up to "
                            f"{np.abs(along - grid.along).max():.3g}")
    if "bed_length" not in meta:
        r.fail('meta_json["bed_length"]', 'meta_json has no "bed_length" (saved with every bed)')
    length = r.number('meta_json["bed_length"]', meta["bed_length"], 0.0, "L or R [m]", True)
    if abs(length - grid.length) > LENGTH_TOLERANCE * grid.length:
        r.fail('meta_json["bed_length"]', f'meta_json["bed_length"] must be the grid\'s length '
                                          f"{grid.length!r}, got {length!r}")
    fed = None
    if r.has("bed_fed"):
        fed = r.array("bed_fed", (n, layers), what="the volume of each class fed while each "
                                                  "layer was laid")
        if fed.min() < 0:
            r.fail("bed_fed", f"bed_fed must be >= 0, got {fed.min():.6g}")
    return Bed(along=along, length=length, time=time, height=height, thickness=thickness,
               phi=phi, fed=fed)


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
