"""Size classes: discrete mixtures and binned continuous size distributions.

A mixture is a set of n classes with diameters a_i and volume fractions f_i, sum f_i = 1.
A continuous distribution f(a) (a probability density per unit diameter, paper eq. 3.1)
is discretised into bins (eq. 3.2): bin i covers [e_i, e_{i+1}], its fraction is the exact
integral of f over the bin after truncation to [a_min, a_max] and renormalisation,

    f_i = (F(e_{i+1}) - F(e_i)) / (F(a_max) - F(a_min)),

with F the cumulative distribution, and its diameter is the bin midpoint (the paper's
midpoint rule) unless another rule is asked for. Diameters may be in any length unit
(dimensionless a/d0 for the chute, metres for the heap); fractions are dimensionless.

Plain numpy/scipy: this module never imports FiPy.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from os import PathLike
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import integrate, stats

from fipy_seg.base import checks as check


class Distribution(Protocol):
    """Anything with a cumulative distribution ``cdf`` and density ``pdf`` over diameter."""

    def cdf(self, x: ArrayLike) -> NDArray: ...

    def pdf(self, x: ArrayLike) -> NDArray: ...


@dataclass(frozen=True)
class SizeClasses:
    """n size classes.

    Attributes
    ----------
    diameters : ndarray, shape (n,)
        Class diameters (length unit of the caller).
    fractions : ndarray, shape (n,)
        Volume fractions of the overall mixture, summing to 1.
    edges : ndarray, shape (n + 1,) or None
        Bin edges when the classes discretise a continuous distribution.
    """

    diameters: NDArray
    fractions: NDArray
    edges: NDArray | None = None

    @property
    def n(self) -> int:
        return self.diameters.size

    @property
    def widths(self) -> NDArray:
        """Bin widths; ones for a discrete mixture (so densities equal fractions)."""
        return np.ones(self.n) if self.edges is None else np.diff(self.edges)

    def density(self, phi: ArrayLike | None = None) -> NDArray:
        """Density per unit diameter, c(a_i) = phi_i / width_i (paper's c(z, a)).

        ``phi`` (shape (n, ...)) defaults to the overall fractions, giving f(a_i).
        """
        phi = self.fractions if phi is None else np.asarray(phi, dtype=float)
        return phi / self.widths.reshape((-1,) + (1,) * (phi.ndim - 1))

    def scaled(self, factor: float) -> "SizeClasses":
        """The same classes with diameters and edges times ``factor`` (mm to m: 1e-3)."""
        factor = check.positive("factor", factor)
        return SizeClasses(self.diameters * factor, self.fractions,
                           None if self.edges is None else self.edges * factor)

    def quantile(self, phi: ArrayLike, p: float) -> NDArray:
        """Diameter below which the volume fraction ``p`` (0 < p < 1) of a mixture lies:
        d10, d50, d90 for p = 0.1, 0.5, 0.9. ``phi`` (n, ...) holds the classes' volume
        fractions of each mixture; returns shape (...).

        With bin edges (a binned distribution), the cumulative volume is linear inside
        each bin; a discrete mixture's quantile is the smallest class diameter at which
        the cumulative volume reaches p.
        """
        if not 0.0 < p < 1.0:
            raise ValueError(f"p must lie strictly between 0 and 1, got {p!r}")
        phi = np.asarray(phi, dtype=float)
        order = np.argsort(self.diameters)
        share = phi[order] / phi.sum(axis=0)
        cum = np.cumsum(share, axis=0)
        k = np.minimum((cum < p).sum(axis=0), self.n - 1)      # first class reaching p
        if self.edges is None:
            return self.diameters[order][k]
        below = np.take_along_axis(cum, k[None], axis=0)[0] - np.take_along_axis(
            share, k[None], axis=0)[0]
        inside = np.take_along_axis(share, k[None], axis=0)[0]
        lo, hi = self.edges[:-1][order][k], self.edges[1:][order][k]
        t = np.clip((p - below) / np.where(inside > 0, inside, 1.0), 0.0, 1.0)
        return lo + t * (hi - lo)

    def sauter(self, phi: ArrayLike) -> NDArray:
        """Sauter mean diameter d32 = 1 / sum_i (phi_i / a_i) of each mixture (phi (n, ...)
        of volume fractions summing to 1): the diameter of the grains with the mixture's
        volume-to-surface ratio."""
        phi = np.asarray(phi, dtype=float)
        return phi.sum(axis=0) / np.tensordot(1.0 / self.diameters, phi, axes=1)


def discrete(diameters: ArrayLike, fractions: ArrayLike) -> SizeClasses:
    """A discrete mixture of n classes: diameters (>= 2, finite, > 0, distinct) and volume
    fractions (>= 0, summing to 1 within 1e-6; renormalised, with a warning beyond
    round-off)."""
    a = check.diameters("diameters", diameters)
    return SizeClasses(a, check.fractions("fractions", fractions, n=a.size))


def lognormal(sigma: float = 0.4, median: float = 1.0) -> Distribution:
    """Log-normal by volume,
    f = exp(-(ln(a/median))^2 / 2 sigma^2) / (a sigma sqrt(2 pi)) (eq. 3.8)."""
    return stats.lognorm(s=check.positive("sigma", sigma), scale=check.positive("median", median))


def normal(mu: float = 3.0, sigma: float = 0.7) -> Distribution:
    """Normal, f = exp(-(a - mu)^2 / 2 sigma^2) / (sigma sqrt(2 pi)) (Table 1: mu 3, sigma 0.7)."""
    return stats.norm(loc=float(mu), scale=check.positive("sigma", sigma))


def uniform(low: float = 1.0, high: float = 5.0) -> Distribution:
    """Uniform on [low, high] (Table 1: 1..5)."""
    if not high > low:
        raise ValueError(f"uniform needs high > low, got low={low!r}, high={high!r}")
    return stats.uniform(loc=float(low), scale=float(high - low))


def exponential(lam: float = 1.0) -> Distribution:
    """Exponential, f = lam exp(-lam a) (Table 1: lam 1; the table's sign of the exponent
    is a typo)."""
    return stats.expon(scale=1.0 / check.positive("lam", lam))


def triangle(low: float = 1.0, mode: float = 3.0, high: float = 5.0) -> Distribution:
    """Triangular on [low, high] with peak at mode (Table 1: 1, 3, 5)."""
    if not low <= mode <= high or not high > low:
        raise ValueError(f"triangle needs low <= mode <= high and low < high, got {low}, "
                         f"{mode}, {high}")
    return stats.triang(c=(mode - low) / (high - low), loc=float(low), scale=float(high - low))


def gamma(k: float = 2.0, theta: float = 1.0) -> Distribution:
    """Gamma, f = a^(k-1) exp(-a/theta) / (theta^k (k-1)!) (Table 1: k 2, theta 1)."""
    return stats.gamma(a=check.positive("k", k), scale=check.positive("theta", theta))


DISTRIBUTIONS = {
    "lognormal": lognormal,
    "normal": normal,
    "uniform": uniform,
    "exponential": exponential,
    "triangle": triangle,
    "gamma": gamma,
}
"""The six distributions of the paper's Table 1, by name; defaults are the table's parameters."""


def distribution(name: str, **params: float) -> Distribution:
    """One of :data:`DISTRIBUTIONS` by name, with its parameters as keywords."""
    if name not in DISTRIBUTIONS:
        raise ValueError(f"unknown distribution {name!r}; expected one of {sorted(DISTRIBUTIONS)}")
    return DISTRIBUTIONS[name](**params)


class TabulatedDistribution:
    """A distribution from sieve data: size edges and the mass (volume) fraction in each interval.

    The density is taken uniform inside each sieve interval, so the cumulative distribution
    is piecewise linear and bin integrals are exact for that density.

    Parameters
    ----------
    edges : array_like, shape (m + 1,)
        Increasing sieve sizes.
    mass_fractions : array_like, shape (m,)
        Fraction retained in each interval; renormalised if within tolerance of summing to 1.
    """

    def __init__(self, edges: ArrayLike, mass_fractions: ArrayLike) -> None:
        e = np.asarray(edges, dtype=float)
        if e.ndim != 1 or e.size < 2 or not np.all(np.isfinite(e)) or np.any(np.diff(e) <= 0):
            raise ValueError("edges must be a finite, strictly increasing sequence of >= 2 sizes")
        if e[0] < 0:
            raise ValueError(f"edges must be >= 0, got first edge {e[0]!r}")
        self.edges = e
        self.mass_fractions = check.fractions("mass_fractions", mass_fractions, n=e.size - 1)
        self._cum = np.concatenate([[0.0], np.cumsum(self.mass_fractions)])

    def cdf(self, x: ArrayLike) -> NDArray:
        return np.interp(np.asarray(x, dtype=float), self.edges, self._cum, left=0.0, right=1.0)

    def pdf(self, x: ArrayLike) -> NDArray:
        x = np.asarray(x, dtype=float)
        i = np.clip(np.searchsorted(self.edges, x, side="right") - 1, 0, self.edges.size - 2)
        inside = (x >= self.edges[0]) & (x <= self.edges[-1])
        return np.where(inside, self.mass_fractions[i] / np.diff(self.edges)[i], 0.0)

    @classmethod
    def from_csv(cls, path: str | PathLike) -> "TabulatedDistribution":
        """Read a CSV with columns ``size_low, size_high, fraction`` (a header row is allowed).

        Intervals must be contiguous (each ``size_low`` equals the previous ``size_high``).
        """
        rows = []
        with open(path, newline="") as fh:
            for row in csv.reader(fh):
                if not row or row[0].strip().startswith("#"):
                    continue
                try:
                    rows.append([float(v) for v in row[:3]])
                except ValueError:
                    if rows:
                        raise ValueError(f"{path}: non-numeric row {row!r}") from None
        if not rows or any(len(r) != 3 for r in rows):
            raise ValueError(f"{path}: expected rows of size_low, size_high, fraction")
        data = np.array(rows)
        if not np.allclose(data[1:, 0], data[:-1, 1]):
            raise ValueError(f"{path}: sieve intervals must be contiguous")
        return cls(np.append(data[:, 0], data[-1, 1]), data[:, 2])


_DIAMETER_RULES = ("midpoint", "geometric", "mean")


def bin_distribution(dist: Distribution, bins: int | ArrayLike, a_min: float, a_max: float,
                     spacing: str = "linear", diameter: str = "midpoint") -> SizeClasses:
    """Discretise a continuous distribution truncated to [a_min, a_max] into size classes.

    Parameters
    ----------
    dist : Distribution
        Anything with ``cdf`` and ``pdf`` (a scipy.stats frozen distribution, one of
        :data:`DISTRIBUTIONS`, a :class:`TabulatedDistribution`).
    bins : int or array_like
        Number of equal bins (>= 2), or the bin edges themselves (then ``a_min``/``a_max``
        must equal the first and last edge, or be given as None).
    a_min, a_max : float
        Truncation range (> 0: the percolation law takes log size ratios).
    spacing : {"linear", "log"}
        Equal bins in a or in ln a.
    diameter : {"midpoint", "geometric", "mean"}
        Class diameter: bin midpoint (the paper's midpoint rule), geometric mean of the edges,
        or the distribution's mean diameter inside the bin.

    Returns
    -------
    SizeClasses
        With ``edges``; fractions are the exact bin integrals, renormalised after truncation.
    """
    if np.ndim(bins) == 0:
        if isinstance(bins, bool) or int(bins) != bins or bins < 2:
            raise ValueError(f"bins must be an integer >= 2 or a sequence of edges, got {bins!r}")
        lo = check.positive("a_min", a_min)
        hi = check.positive("a_max", a_max)
        if not hi > lo:
            raise ValueError(f"a_max must exceed a_min, got a_min={a_min!r}, a_max={a_max!r}")
        if spacing == "linear":
            edges = np.linspace(lo, hi, int(bins) + 1)
        elif spacing == "log":
            edges = np.geomspace(lo, hi, int(bins) + 1)
        else:
            raise ValueError(f"spacing must be 'linear' or 'log', got {spacing!r}")
    else:
        edges = np.asarray(bins, dtype=float)
        if edges.ndim != 1 or edges.size < 3 or np.any(np.diff(edges) <= 0) or edges[0] <= 0:
            raise ValueError("bin edges must be > 0, strictly increasing, and define >= 2 bins")
        for name, v, e in (("a_min", a_min, edges[0]), ("a_max", a_max, edges[-1])):
            if v is not None and not np.isclose(v, e):
                raise ValueError(f"{name}={v!r} disagrees with the bin edges ({e!r})")
    if diameter not in _DIAMETER_RULES:
        raise ValueError(f"diameter must be one of {_DIAMETER_RULES}, got {diameter!r}")
    cum = np.asarray(dist.cdf(edges), dtype=float)
    mass = np.diff(cum)
    if not np.all(np.isfinite(mass)) or mass.sum() <= 0:
        raise ValueError(f"the distribution has no mass in [{edges[0]:g}, {edges[-1]:g}]")
    fractions = np.clip(mass, 0.0, None) / mass.sum()
    if diameter == "midpoint":
        d = 0.5 * (edges[1:] + edges[:-1])
    elif diameter == "geometric":
        d = np.sqrt(edges[1:] * edges[:-1])
    else:
        d = np.array([
            integrate.quad(lambda x: x * float(dist.pdf(x)), lo_, hi_)[0] / m if m > 0
            else 0.5 * (lo_ + hi_)
            for lo_, hi_, m in zip(edges[:-1], edges[1:], mass)])
    return SizeClasses(d, fractions, edges)
