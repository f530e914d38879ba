"""Percolation laws: the length scale S(a_i, a_j), the S matrix and percolation velocities.

The percolation velocity of class i (paper eq. 2.4) is

    w_p,i = gammadot * sum_j S(a_i, a_j) c_j            [m/s]

with S a length [m] (or dimensionless, S/d0, when the diameters are scaled by d0).
The default law is eq. 2.3, S = B min(a_i, a_j) ln(a_i / a_j), fitted for glass with
B = 0.26 over 1/3 < a_i/a_j < 3. A law is any callable ``law(a_i, a_j) -> S`` that
broadcasts over numpy arrays; :class:`TabulatedLaw` wraps a measured S table.

Plain numpy: this module never imports FiPy.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fipy_seg.base import checks as check

PercolationLaw = Callable[[NDArray, NDArray], NDArray]

FIT_RANGE = (1.0 / 3.0, 3.0)
"""Size ratios a_i/a_j over which eq. 2.3 was fitted (Schlick et al. 2015)."""


class PercolationWarning(UserWarning):
    """A size distribution leaves the range where the percolation law is trusted."""


@dataclass(frozen=True)
class LogRatioLaw:
    """S(a_i, a_j) = B min(a_i, a_j) ln(a_i / a_j) (paper eq. 2.3).

    Parameters
    ----------
    B : float
        Dimensionless prefactor; 0.26 for cohesionless glass spheres. B = 0 switches
        segregation off.
    """

    B: float = 0.26

    def __post_init__(self) -> None:
        object.__setattr__(self, "B", check.nonnegative("B", self.B))

    def __call__(self, a_i: NDArray, a_j: NDArray) -> NDArray:
        a_i = np.asarray(a_i, dtype=float)
        a_j = np.asarray(a_j, dtype=float)
        return self.B * np.minimum(a_i, a_j) * np.log(a_i / a_j)


class TabulatedLaw:
    """A measured S table for a fixed set of diameters.

    Calling the law with diameters outside ``diameters`` raises ``ValueError``: a measured
    table does not extrapolate.

    Parameters
    ----------
    diameters : array_like, shape (n,)
        Diameters the table was measured for (same units as S).
    table : array_like, shape (n, n)
        ``table[i, j] = S(a_i, a_j)``; must be antisymmetric.
    """

    def __init__(self, diameters: ArrayLike, table: ArrayLike) -> None:
        d = np.asarray(diameters, dtype=float)
        t = np.asarray(table, dtype=float)
        if d.ndim != 1 or t.shape != (d.size, d.size):
            raise ValueError(
                f"table must have shape (n, n) = ({d.size}, {d.size}) for {d.size} diameters, "
                f"got {t.shape}")
        if not np.allclose(t, -t.T, atol=1e-12 * max(1.0, np.abs(t).max())):
            raise ValueError("table must be antisymmetric: table[i, j] == -table[j, i]")
        # copies, read-only: the law's repr (and so a problem's fingerprint) is its values
        self.diameters = d.copy()
        self.table = t.copy()
        self.diameters.flags.writeable = self.table.flags.writeable = False

    def __repr__(self) -> str:
        # built from the values (a problem's record and checkpoint fingerprint hold it):
        # equal tables give equal text, float repr round-trips exactly
        return f"TabulatedLaw(diameters={self.diameters.tolist()}, table={self.table.tolist()})"

    def _index(self, a: NDArray) -> NDArray:
        match = np.isclose(a[..., None], self.diameters, rtol=1e-9, atol=0.0)
        if not np.all(match.any(axis=-1)):
            raise ValueError("TabulatedLaw was called with diameters that are not in its table")
        return match.argmax(axis=-1)

    def __call__(self, a_i: NDArray, a_j: NDArray) -> NDArray:
        a_i, a_j = np.broadcast_arrays(np.asarray(a_i, float), np.asarray(a_j, float))
        return self.table[self._index(a_i), self._index(a_j)]


def as_law(law: PercolationLaw | float | None = None) -> PercolationLaw:
    """Normalise a user's choice into a law: ``None`` -> eq. 2.3 with B = 0.26, a number -> B."""
    if law is None:
        return LogRatioLaw()
    if isinstance(law, (int, float)) and not isinstance(law, bool):
        return LogRatioLaw(float(law))
    if not callable(law):
        raise ValueError(f"law must be a callable S(a_i, a_j), a number B, or None; got {law!r}")
    return law


def s_matrix(diameters: ArrayLike, law: PercolationLaw | float | None = None) -> NDArray:
    """The antisymmetric matrix S_ij = S(a_i, a_j).

    Parameters
    ----------
    diameters : array_like, shape (n,)
        Class diameters (any length unit; S comes out in the same unit).
    law : callable, float or None
        Percolation law; see :func:`as_law`.

    Returns
    -------
    ndarray, shape (n, n)
        Raises ``ValueError`` if the law's matrix is not antisymmetric or not finite.
    """
    a = np.asarray(diameters, dtype=float)
    s = np.asarray(as_law(law)(a[:, None], a[None, :]), dtype=float)
    if s.shape != (a.size, a.size) or not np.all(np.isfinite(s)):
        raise ValueError("the percolation law must return a finite (n, n) matrix")
    # round-off: ln(a_i/a_j) and ln(a_j/a_i) of nearly equal sizes are not exact negatives
    # (1e-7 relative at a ratio of 1 + 1e-9); a law off by more is not antisymmetric
    scale = max(np.abs(s).max(), 1e-300)
    if not np.allclose(s, -s.T, atol=1e-6 * scale, rtol=0):
        raise ValueError("the percolation law must be antisymmetric: S(a_i, a_j) = -S(a_j, a_i)")
    return 0.5 * (s - s.T)


def percolation_velocities(s: NDArray, c: NDArray, shear: NDArray | float) -> NDArray:
    """w_p,i = gammadot * sum_j S_ij c_j (eq. 2.4).

    Parameters
    ----------
    s : ndarray, shape (n, n)
        S matrix [m] (or dimensionless).
    c : ndarray, shape (n, ...)
        Concentrations (volume fractions) of each class at any set of points.
    shear : float or ndarray broadcasting against ``c[0]``
        Local shear rate gammadot [1/s].

    Returns
    -------
    ndarray, shape (n, ...)
        Percolation velocity of each class [m/s]; positive is towards the free surface.
    """
    c = np.asarray(c, dtype=float)
    return np.tensordot(s, c, axes=(1, 0)) * shear


def _pairs_text(pairs: list[tuple[float, ...]], total: int) -> str:
    """The pairs or triples listed, then how many more of ``total`` there are."""
    listed = ", ".join("(" + ", ".join(f"{v:.4g}" for v in p) + ")" for p in pairs)
    return listed + (f" and {total - len(pairs)} more" if total > len(pairs) else "")


def check_fit_range(diameters: ArrayLike, fit_range: tuple[float, float] = FIT_RANGE,
                    max_listed: int = 5) -> None:
    """Warn (:class:`PercolationWarning`, naming the pairs) where size ratios a_i/a_j leave
    the range over which eq. 2.3 was fitted (1/3..3)."""
    a = np.sort(np.asarray(diameters, dtype=float))
    lo, hi = fit_range
    i, j = np.nonzero(np.triu(a[None, :] / a[:, None] > hi, k=1))
    if i.size:
        pairs = [(a[p], a[q]) for p, q in zip(i[:max_listed], j[:max_listed])]
        warnings.warn(
            f"{i.size} size pairs have ratios outside the percolation law's fit range "
            f"{lo:.3g}..{hi:.3g}: {_pairs_text(pairs, i.size)}", PercolationWarning,
            stacklevel=2)


def check_monotonic(diameters: ArrayLike, s: NDArray, max_listed: int = 5) -> None:
    """Warn (:class:`PercolationWarning`) where percolation rates are non-monotonic in size.

    For eq. 2.3, S(a_i, a_j) < S(a_k, a_j) for a_k < a_i < a_j / e: among grains of size a_j
    a slightly larger small grain sinks faster (possible once the size ratio exceeds
    e ~ 2.72). Gray & Ancey (2011) show that such rates can make the diffusion-free problem
    ill-posed. The check runs on the S matrix itself, so it applies to any law, in O(n^2);
    the warning names the triples (a_k, a_i, a_j).
    """
    a = np.asarray(diameters, dtype=float)
    order = np.argsort(a)
    a, s = a[order], s[np.ix_(order, order)]
    # each class against the next larger one, among grains of every third size
    k, j = np.nonzero(s[1:, :] < s[:-1, :] - 1e-14 * np.abs(s).max())
    if k.size:
        triples = [(a[p], a[p + 1], a[q]) for p, q in zip(k[:max_listed], j[:max_listed])]
        warnings.warn(
            "the classes enter the non-monotonic regime of S: a larger grain sinks faster than "
            f"a smaller one among grains of a third size; (smaller, larger, third): "
            f"{_pairs_text(triples, k.size)}", PercolationWarning, stacklevel=2)
