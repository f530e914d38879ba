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
from fipy_seg.physics.species import SizeDensityLaw, SpeciesMixture

DEFAULT_B = 0.26
"""B of the size law S = B min(a_i, a_j) ln(a_i/a_j) when none is given (paper eq. 2.3)."""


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


def prepare_mixture(diameters: Any, fractions: Any, B: Any = None,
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
    B : float or None
        Prefactor of the default law S = B min(a_i, a_j) ln(a_i/a_j) (>= 0); None is
        :data:`DEFAULT_B`.
    law : callable, optional
        Any antisymmetric S(a_i, a_j), in the unit of the diameters; overrides ``B``.
    fractions_name, unit : str
        How errors name the fractions, and the unit of the diameters.
    """
    classes = mixture_classes(diameters, fractions, fractions_name)
    a = classes.diameters
    if law is None:
        law = LogRatioLaw(check.nonnegative("B", DEFAULT_B if B is None else B))
    elif isinstance(law, SizeDensityLaw):
        raise TypeError("a SizeDensityLaw takes species of a size and a density: pass the "
                        "mixture as a SpeciesMixture (fractions None)")
    elif not callable(law):
        raise TypeError(f"law must be a callable S(a_i, a_j), got {type(law).__name__}")
    if isinstance(law, LogRatioLaw):
        check_fit_range(a)
    s = s_matrix(a, law)
    check_monotonic(a, s)
    return classes, s, law


def prepare_species(mixture: SpeciesMixture, fractions: Any = None, B: Any = None,
                    law: SizeDensityLaw | None = None) -> tuple[SizeClasses, SizeDensityLaw]:
    """Validated (classes, law) of a mixture of species: one class per species (diameters
    may repeat where densities differ), and their size-and-density law S_ij(c).

    Parameters
    ----------
    mixture : SpeciesMixture
        The species (diameters in the unit the law's S takes, densities, volume fractions).
    fractions, B : None
        Given by the mixture and its law; anything else is refused.
    law : SizeDensityLaw, optional
        A law on exactly these species (other coefficients, e.g.
        :class:`~fipy_seg.physics.species.LogRatioSuperposition`); by default
        ``SizeDensityLaw.from_mixture(mixture)`` (Duan et al. 2021), which warns for pairs
        outside its fitted range.
    """
    if fractions is not None:
        raise ValueError("fractions must be None when the mixture is a SpeciesMixture "
                         "(its fractions are the species' volume fractions)")
    if B is not None:
        raise ValueError("B is the prefactor of the size-only law; a SpeciesMixture's law is "
                         "a SizeDensityLaw (pass law=SizeDensityLaw(..., coefficients=...))")
    if law is None:
        law = SizeDensityLaw.from_mixture(mixture)
    elif not isinstance(law, SizeDensityLaw):
        raise TypeError(f"law must be a SizeDensityLaw for a SpeciesMixture, got "
                        f"{type(law).__name__}")
    elif not (np.array_equal(law.diameters, mixture.diameters)
              and np.array_equal(law.densities, mixture.densities)):
        raise ValueError("law must be built on the mixture's species (same diameters and "
                         "densities, same order): SizeDensityLaw.from_mixture(mixture, ...)")
    return SizeClasses(mixture.diameters.copy(), mixture.fractions.copy()), law
