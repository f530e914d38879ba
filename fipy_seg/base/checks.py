"""Argument checks shared by every public entry point, run before any work starts.

Each check takes the argument's name and value and returns the value in the form the code
uses (a float, an int, an array), or raises:

* ``TypeError`` when the value is of the wrong kind (a string, None, a bool or an array where
  a number belongs, something not callable where a function belongs);
* ``ValueError`` when it is of the right kind but outside its range (nan, inf, negative,
  too small, the wrong length, fractions that do not sum to 1).

Messages name the argument and say what was expected, e.g. ``"D must be a finite number > 0
[m^2/s], got -1.0"``.

Plain Python and numpy: this module never imports FiPy.
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

MAX_CELLS = 1_000_000
"""Most cells a solve builds unless the caller sets the grid explicitly."""

MAX_MEMORY = 4 * 2**30
"""Most memory [bytes] a solve may need before it is refused."""

FRACTION_TOLERANCE = 1e-6
"""Fractions whose sum is within this of 1 are renormalised (with a warning); beyond it, an
error."""


def _describe(value: Any) -> str:
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({type(value).__name__})"


def _unit(unit: str) -> str:
    return f" [{unit}]" if unit else ""


def is_number(value: Any) -> bool:
    """True for real numbers (int, float, numpy scalars), False for bools, strings, arrays."""
    return (isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
            and np.ndim(value) == 0)


def number(name: str, value: Any, unit: str = "") -> float:
    """A finite real number."""
    if not is_number(value):
        raise TypeError(f"{name} must be a number{_unit(unit)}, got {_describe(value)}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number{_unit(unit)}, got {value!r}")
    return v


def positive(name: str, value: Any, unit: str = "") -> float:
    """A finite number > 0."""
    v = number(name, value, unit)
    if v <= 0:
        raise ValueError(f"{name} must be a finite number > 0{_unit(unit)}, got {value!r}")
    return v


def nonnegative(name: str, value: Any, unit: str = "") -> float:
    """A finite number >= 0."""
    v = number(name, value, unit)
    if v < 0:
        raise ValueError(f"{name} must be a finite number >= 0{_unit(unit)}, got {value!r}")
    return v


def in_range(name: str, value: Any, low: float, high: float, unit: str = "",
             closed: tuple[bool, bool] = (False, False)) -> float:
    """A finite number between ``low`` and ``high`` (open ends unless ``closed`` says so)."""
    v = number(name, value, unit)
    lo_ok = v >= low if closed[0] else v > low
    hi_ok = v <= high if closed[1] else v < high
    if not (lo_ok and hi_ok):
        brackets = ("[" if closed[0] else "(") + f"{low:g}, {high:g}" + ("]" if closed[1] else ")")
        raise ValueError(f"{name} must lie in {brackets}{_unit(unit)}, got {value!r}")
    return v


def optional(check: Callable[..., Any], name: str, value: Any, *args: Any) -> Any:
    """None, or ``value`` passed through ``check(name, value, *args)``."""
    return None if value is None else check(name, value, *args)


def integer(name: str, value: Any, minimum: int | None = None) -> int:
    """An integer (int or numpy integer, or a float with an integral value) >= ``minimum``."""
    if not is_number(value) or float(value) != math.floor(float(value)) \
            or not math.isfinite(float(value)):
        raise TypeError(f"{name} must be an integer, got {_describe(value)}")
    v = int(value)
    if minimum is not None and v < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return v


def flag(name: str, value: Any) -> bool:
    """A bool (True/False, not 0/1 or a string)."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {_describe(value)}")
    return bool(value)


def choice(name: str, value: Any, options: Sequence[str]) -> str:
    """One of ``options``."""
    if not isinstance(value, str) or value not in options:
        raise ValueError(f"{name} must be one of {tuple(options)}, got {value!r}")
    return value


def function(name: str, value: Any) -> Callable:
    """A callable."""
    if not callable(value):
        raise TypeError(f"{name} must be a function, got {_describe(value)}")
    return value


def real_array(name: str, value: Any, ndim: int | None = None,
               shape: tuple[int, ...] | None = None, unit: str = "") -> NDArray:
    """A finite float array (of ``ndim`` dimensions or exactly ``shape``)."""
    if isinstance(value, (str, bytes)) or value is None:
        raise TypeError(f"{name} must be an array of numbers{_unit(unit)}, got "
                        f"{_describe(value)}")
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be an array of numbers{_unit(unit)}, got "
                        f"{_describe(value)}") from None
    if ndim is not None and a.ndim != ndim:
        raise ValueError(f"{name} must be a {ndim}-dimensional array, got shape {a.shape}")
    if shape is not None and a.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite{_unit(unit)}, got non-finite entries")
    return a


def fractions(name: str, value: Any, n: int | None = None,
              tol: float = FRACTION_TOLERANCE) -> NDArray:
    """Volume fractions: a 1D array of numbers >= 0 (``n`` of them) summing to 1.

    A sum within ``tol`` of 1 is renormalised, with a ``UserWarning`` if it is off by more
    than round-off; further off is a ``ValueError``. The returned array sums to 1 to
    round-off.
    """
    f = real_array(name, value, ndim=1)
    if n is not None and f.size != n:
        raise ValueError(f"{name} must have one entry per class ({n}), got {f.size}")
    if np.any(f < 0):
        raise ValueError(f"{name} must be >= 0, got {f.tolist()}")
    total = float(f.sum())
    if abs(total - 1.0) > tol:
        raise ValueError(f"{name} must sum to 1 (within {tol:g}), got sum {total:.12g}")
    if abs(total - 1.0) > 1e-14:
        warnings.warn(f"{name} summed to {total:.12g}; renormalised to 1", UserWarning,
                      stacklevel=3)
    return f / total


def diameters(name: str, value: Any, distinct: bool = True) -> NDArray:
    """Size-class diameters: at least 2 finite, positive values, distinct unless
    ``distinct`` is False (species that differ in density may share a size)."""
    a = real_array(name, value, ndim=1)
    if a.size < 2:
        raise ValueError(f"{name} must list at least 2 size classes, got {a.size}")
    if np.any(a <= 0):
        raise ValueError(f"{name} must be > 0, got {a.tolist()}")
    if distinct and np.unique(a).size != a.size:
        raise ValueError(f"{name} must be distinct (merge equal sizes into one class), got "
                         f"{a.tolist()}")
    return a


def problem_size(cells: int, classes: int, bytes_per_cell_class: float,
                 automatic: bool, hint: str) -> None:
    """Refuse a problem that is too large before it is built.

    ``cells`` cells with ``classes`` classes need about ``bytes_per_cell_class`` bytes per
    unknown (the caller's estimate for its solver). An automatic grid above
    :data:`MAX_CELLS` cells is refused with ``hint`` (how to set the grid explicitly); any
    grid whose estimate exceeds :data:`MAX_MEMORY` is refused.
    """
    memory = float(cells) * classes * bytes_per_cell_class
    what = f"about {cells:,} cells and {memory / 2**30:.3g} GiB"
    if automatic and cells > MAX_CELLS:
        raise ValueError(f"the automatic grid would need {what}; {hint}")
    if memory > MAX_MEMORY:
        raise ValueError(f"the problem would need {what} (more than "
                         f"{MAX_MEMORY / 2**30:g} GiB); use fewer cells or classes")
