"""The mixture every solver takes: size classes and a percolation law, checked once.

:func:`prepare_mixture` turns what a user passes (diameters and fractions, or a
:class:`~fipy_seg.physics.sizes.SizeClasses`; a prefactor B or a law) into validated classes whose
fractions sum to 1 to round-off, the law, and its S matrix, and raises the
:class:`~fipy_seg.physics.percolation.PercolationWarning` s that apply (size ratios outside the fit
range of eq. 2.3, the non-monotonic regime).

Plain numpy: this module never imports FiPy.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from fipy_seg.base import checks as check
from fipy_seg.physics.percolation import (
    LogRatioLaw,
    PercolationLaw,
    check_fit_range,
    check_monotonic,
    s_matrix,
)
from fipy_seg.physics.sizes import SizeClasses


def mixture_classes(diameters: Any, fractions: Any, fractions_name: str = "fractions"
                    ) -> SizeClasses:
    """Validated classes: diameters (>= 2, finite, > 0, distinct) with their volume
    fractions (>= 0, summing to 1 within 1e-6; renormalised), or a SizeClasses (then
    ``fractions`` must be None); ``fractions_name`` names the fractions in errors."""
    if isinstance(diameters, SizeClasses):
        if fractions is not None:
            raise ValueError(f"{fractions_name} must be None when diameters is a SizeClasses")
        edges = diameters.edges
        fractions = diameters.fractions
        diameters = diameters.diameters
    else:
        edges = None
    a = check.diameters("diameters", diameters)
    f = check.fractions(fractions_name, fractions, n=a.size)
    return SizeClasses(a, f, None if edges is None else np.asarray(edges, float))


def prepare_mixture(diameters: Any, fractions: Any, B: Any = 0.26,
                    law: PercolationLaw | None = None, fractions_name: str = "fractions",
                    unit: str = "") -> tuple[SizeClasses, NDArray, PercolationLaw]:
    """Validated (classes, S matrix, law).

    Parameters
    ----------
    diameters : array_like (n,) or SizeClasses
        Class diameters (>= 2, finite, > 0, distinct); or classes, then ``fractions`` must
        be None.
    fractions : array_like (n,) or None
        Volume fractions (>= 0, summing to 1 within 1e-6; renormalised).
    B : float
        Prefactor of the default law S = B min(a_i, a_j) ln(a_i/a_j) (>= 0).
    law : callable, optional
        Any antisymmetric S(a_i, a_j), in the unit of the diameters; overrides ``B``.
    fractions_name, unit : str
        How errors name the fractions, and the unit of the diameters.
    """
    classes = mixture_classes(diameters, fractions, fractions_name)
    a = classes.diameters
    if law is None:
        law = LogRatioLaw(check.nonnegative("B", B))
    elif not callable(law):
        raise TypeError(f"law must be a callable S(a_i, a_j), got {type(law).__name__}")
    if isinstance(law, LogRatioLaw):
        check_fit_range(a)
    s = s_matrix(a, law)
    check_monotonic(a, s)
    return classes, s, law
