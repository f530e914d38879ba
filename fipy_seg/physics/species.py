"""Species that differ in size and density, and the percolation laws that act on both.

A species is a grain type with a diameter d_i [m], a material density rho_i [kg/m^3] and a
volume fraction f_i of the mixture (sum f_i = 1). Its mass fraction is

    m_i = rho_i f_i / sum_k rho_k f_k.

Segregation velocities keep the shape of the size model (paper eq. 2.4),

    w_i = gammadot * sum_j S_ij(c) c_j                 [m/s], positive towards the free surface,

but S_ij [m] now depends on both ratios and, for Duan et al. (2021), on the local
concentrations c. For a bidisperse mixture of a large species l and a small species s
(R_d = d_l/d_s >= 1, R_rho = rho_l/rho_s), Duan, Umbanhowar, Ottino & Lueptow (2021, J. Fluid
Mech. 918 A20, eqs. 1.3 and 3.1) fit heap-flow DEM with

    w_l = [A_l + B_l (1 - c_l)] d_s gammadot (1 - c_l),
    w_s = [A_s + B_s (1 - c_s)] d_s gammadot (1 - c_s),   A_s = -(A_l + B_l),  B_s = B_l,

    A_l = 0.35 exp(-2 R_rho) + 0.4 R_d - 0.4474,
    B_l = (0.43 exp(-0.2 R_rho) - 0.2) R_d - A_l - 0.1342 R_d^2 + 0.3514 R_d - 0.3646,

stated for 1 <= R_d <= 2 and 1 <= R_rho <= 4. Written pairwise,
S_ls(c) = d_s (A_l + B_l c_s) = -S_sl(c), which is the generalisation used here for n
species (:class:`SizeDensityLaw`): every pair acts as the bidisperse law with the
concentration of the pair's smaller species. See docs/density.md for the choices made.

Plain numpy: this module never imports FiPy.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fipy_seg.base import checks as check
from fipy_seg.base.immutable import Immutable
from fipy_seg.physics.percolation import FIT_RANGE, PercolationWarning
from fipy_seg.physics.sizes import SizeClasses

# ---------------------------------------------------------------------------------------------
# Input checks that name the species


def _per_species(name: str, value: Any, n: int | None, unit: str,
                 allow_scalar: bool = False) -> NDArray:
    """One finite value > 0 per species, the errors naming the species by index.

    ``None`` entries mean a value given for some species only; a scalar is broadcast to every
    species when ``allow_scalar`` (one density for a whole mixture).
    """
    if value is None or isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be an array of numbers [{unit}], one per species, got "
                        f"{value!r}")
    if np.ndim(value) == 0:
        if not allow_scalar:
            raise ValueError(f"{name} must list one value [{unit}] per species, got the "
                             f"single value {value!r}")
        if n is None:
            raise ValueError(f"{name} given as one value needs the number of species")
        value = [value] * n
    items = list(np.asarray(value, dtype=object).ravel()) if np.ndim(value) == 1 else None
    if items is None:
        raise ValueError(f"{name} must be a 1-dimensional list, one value per species, got "
                         f"shape {np.shape(value)}")
    missing = [i for i, v in enumerate(items) if v is None]
    if missing:
        raise ValueError(f"{name} is missing for species {missing} (given for "
                         f"{len(items) - len(missing)} of {len(items)}): give one for every "
                         f"species")
    try:
        a = np.array(items, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be numbers [{unit}], got {items!r}") from None
    if n is not None and a.size != n:
        raise ValueError(f"{name} has {a.size} entries for {n} species: give one per species")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ValueError(f"{name} must be finite [{unit}]; species {bad.tolist()} have "
                         f"{a[bad].tolist()}")
    bad = np.flatnonzero(a <= 0)
    if bad.size:
        raise ValueError(f"{name} must be > 0 [{unit}]; species {bad.tolist()} have "
                         f"{a[bad].tolist()}")
    return a


def _distinct_species(d: NDArray, rho: NDArray) -> None:
    """Two species with the same diameter and density are one species."""
    keys: dict[tuple[float, float], int] = {}
    for i, key in enumerate(zip(d.tolist(), rho.tolist())):
        if key in keys:
            raise ValueError(f"species {keys[key]} and {i} have the same diameter and density "
                             f"{key}: merge them into one species")
        keys[key] = i


def _species_arrays(diameters: Any, densities: Any) -> tuple[NDArray, NDArray]:
    d = _per_species("diameters", diameters, None, "m")
    if d.size < 2:
        raise ValueError(f"a mixture needs at least 2 species, got {d.size}")
    rho = _per_species("densities", densities, d.size, "kg/m^3", allow_scalar=True)
    _distinct_species(d, rho)
    return d, rho


def _listed(items: list[tuple[float, ...]], total: int) -> str:
    """The tuples listed, then how many more of ``total`` there are."""
    text = ", ".join("(" + ", ".join(f"{v:.4g}" for v in item) + ")" for item in items)
    return text + (f" and {total - len(items)} more" if total > len(items) else "")


def _readonly(a: NDArray) -> NDArray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


# ---------------------------------------------------------------------------------------------
# The mixture


@dataclass(frozen=True, eq=False)
class SpeciesMixture:
    """n species, each a (diameter, density) with its volume fraction of the mixture.

    Parameters
    ----------
    diameters : array_like, shape (n,)
        Species diameters [m] (any length unit; S comes out in it); finite, > 0, n >= 2.
    densities : array_like, shape (n,) or float
        Material densities rho_i [kg/m^3] (only ratios enter the laws); finite, > 0, one per
        species or one for all. The (diameter, density) pairs must be distinct; equal
        diameters with different densities are allowed.
    fractions : array_like, shape (n,)
        Volume fractions f_i >= 0 summing to 1 (within 1e-6; renormalised).
    bin_edges : array_like, shape (n, 2), optional
        [low, high] diameter of each species' size bin when the species discretise size
        distributions (NaN for a species that is not a bin).

    Raises
    ------
    ValueError, TypeError
        Naming the species at fault (``TypeError`` for values that are not numbers).
    """

    diameters: NDArray
    densities: NDArray
    fractions: NDArray
    bin_edges: NDArray | None = None

    def __post_init__(self) -> None:
        d, rho = _species_arrays(self.diameters, self.densities)
        f = check.fractions("fractions", self.fractions, n=d.size)
        edges = self.bin_edges
        if edges is not None:
            edges = np.asarray(edges, dtype=float)
            if edges.shape != (d.size, 2):
                raise ValueError(f"bin_edges must have shape ({d.size}, 2), got {edges.shape}")
            binned = np.isfinite(edges).all(axis=1)
            bad = np.flatnonzero(binned & ~((edges[:, 0] <= d) & (d <= edges[:, 1])))
            if bad.size:
                raise ValueError(f"species {bad.tolist()} have diameters outside their bins")
            edges = _readonly(edges)
        object.__setattr__(self, "diameters", _readonly(d))
        object.__setattr__(self, "densities", _readonly(rho))
        object.__setattr__(self, "fractions", _readonly(f))
        object.__setattr__(self, "bin_edges", edges)

    @property
    def n(self) -> int:
        """Number of species."""
        return self.diameters.size

    @property
    def mass_fractions(self) -> NDArray:
        """Mass fractions m_i = rho_i f_i / sum_k rho_k f_k of the mixture."""
        return self.local_mass_fractions(self.fractions)

    def local_mass_fractions(self, c: ArrayLike) -> NDArray:
        """Mass fractions of local volume concentrations ``c`` (n, ...), same shape."""
        c = _concentrations(c, self.n)
        m = self.densities.reshape((-1,) + (1,) * (c.ndim - 1)) * c
        return m / m.sum(axis=0)

    def mean_density(self, c: ArrayLike | None = None) -> NDArray:
        """Volume-weighted material density sum_i rho_i c_i [kg/m^3] of local concentrations
        ``c`` (n, ...), the mixture's own by default."""
        c = self.fractions if c is None else _concentrations(c, self.n)
        return np.tensordot(self.densities, c, axes=1)

    @property
    def material_densities(self) -> NDArray:
        """The distinct densities, ascending."""
        return np.unique(self.densities)

    def size_classes(self, density: float) -> SizeClasses:
        """The species of one density as size classes, their fractions renormalised within
        that density (volume = mass there), with bin edges when all of them are bins."""
        rho = check.positive("density", density, "kg/m^3")
        pick = np.flatnonzero(np.isclose(self.densities, rho, rtol=1e-12, atol=0.0))
        if pick.size == 0:
            raise ValueError(f"no species has density {rho!r}; the densities are "
                             f"{self.material_densities.tolist()}")
        order = pick[np.argsort(self.diameters[pick])]
        f = self.fractions[order]
        if f.sum() <= 0:
            raise ValueError(f"the species of density {rho!r} have no volume in the mixture")
        edges = None
        if self.bin_edges is not None and np.isfinite(self.bin_edges[order]).all():
            e = self.bin_edges[order]
            if np.allclose(e[1:, 0], e[:-1, 1]):         # contiguous bins: SizeClasses edges
                edges = np.append(e[:, 0], e[-1, 1])
        return SizeClasses(self.diameters[order].copy(), f / f.sum(), edges)

    def summary(self) -> str:
        """A table of the species: diameter, density, volume and mass fraction."""
        lines = [f"{'species':>7} {'diameter':>11} {'density':>9} {'volume':>8} {'mass':>8}"]
        for i, (d, rho, f, m) in enumerate(zip(self.diameters, self.densities, self.fractions,
                                               self.mass_fractions)):
            lines.append(f"{i:>7} {d:>11.4g} {rho:>9.4g} {f:>8.4f} {m:>8.4f}")
        return "\n".join(lines)


def volume_fractions(mass_fractions: ArrayLike, densities: ArrayLike) -> NDArray:
    """Volume fractions f_i = (m_i / rho_i) / sum_k (m_k / rho_k) from mass fractions m_i."""
    m = check.fractions("mass_fractions", mass_fractions)
    rho = _per_species("densities", densities, m.size, "kg/m^3", allow_scalar=True)
    v = m / rho
    return v / v.sum()


def from_size_classes(components: Sequence[tuple[float, SizeClasses]], shares: ArrayLike,
                      basis: str = "volume") -> SpeciesMixture:
    """A mixture of materials, each binned in size (:func:`fipy_seg.physics.sizes.bin_distribution`
    or :func:`~fipy_seg.physics.sizes.discrete`).

    Parameters
    ----------
    components : sequence of (density, SizeClasses)
        Each material's density [kg/m^3] and its size classes (fractions within it).
    shares : array_like, shape (len(components),)
        Each material's share of the mixture, summing to 1.
    basis : {"volume", "mass"}
        Whether ``shares`` are volume or mass fractions.

    Returns
    -------
    SpeciesMixture
        One species per (material, size class), f = volume share x fraction in the material.
    """
    check.choice("basis", basis, ("volume", "mass"))
    if len(components) < 1:
        raise ValueError("components must list at least one (density, SizeClasses)")
    for k, comp in enumerate(components):
        if len(comp) != 2 or not isinstance(comp[1], SizeClasses):
            raise TypeError(f"components[{k}] must be (density, SizeClasses), got {comp!r}")
    rho = _per_species("densities of the components", [c[0] for c in components],
                       len(components), "kg/m^3")
    share = check.fractions("shares", shares, n=len(components))
    if basis == "mass":
        share = volume_fractions(share, rho)
    d, dens, f, edges = [], [], [], []
    for (_, classes), r, s in zip(components, rho, share):
        d.append(classes.diameters)
        dens.append(np.full(classes.n, r))
        f.append(s * classes.fractions)
        e = classes.edges
        edges.append(np.full((classes.n, 2), np.nan) if e is None
                     else np.column_stack([e[:-1], e[1:]]))
    return SpeciesMixture(np.concatenate(d), np.concatenate(dens), np.concatenate(f),
                          np.concatenate(edges))


# ---------------------------------------------------------------------------------------------
# Pair coefficients: what a bidisperse law says for one (size ratio, density ratio)


class PairCoefficients(Protocol):
    """(A, B) = coefficients(R_d, R_rho) of the bidisperse law w_l = [A + B c_s] d_s gammadot c_s,
    for R_d = d_l/d_s >= 1 (l the larger, or at equal sizes the heavier) and R_rho = rho_l/rho_s;
    broadcasting over arrays. ``size_range`` and ``density_range`` are the fitted ranges."""

    size_range: tuple[float, float]
    density_range: tuple[float, float]

    def __call__(self, size_ratio: NDArray, density_ratio: NDArray) -> tuple[NDArray, NDArray]:
        ...


def duan2021_coefficients(size_ratio: ArrayLike, density_ratio: ArrayLike
                          ) -> tuple[NDArray, NDArray]:
    """A_l and B_l of Duan et al. (2021, J. Fluid Mech. 918 A20, section 3), dimensionless:

        A_l = 0.35 exp(-2 R_rho) + f1,
        B_l = (0.43 exp(-0.2 R_rho) - 0.2) R_d - A_l + f2,
        f1 = 0.4 R_d - 0.4474,   f2 = -0.1342 R_d^2 + 0.3514 R_d - 0.3646,

    stated for 1 <= R_d <= 2 and 1 <= R_rho <= 4 (no check here; see :class:`Duan2021`).
    At R_d = R_rho = 1 the fit leaves A_l = -3e-5 and B_l = 4.7e-3 rather than 0.
    """
    rd = np.asarray(size_ratio, dtype=float)
    rr = np.asarray(density_ratio, dtype=float)
    a = 0.35 * np.exp(-2.0 * rr) + 0.4 * rd - 0.4474
    b = (0.43 * np.exp(-0.2 * rr) - 0.2) * rd - a + (-0.1342 * rd**2 + 0.3514 * rd - 0.3646)
    return a, b


@dataclass(frozen=True)
class Duan2021:
    """The quadratic size-density law of Duan et al. (2021), :func:`duan2021_coefficients`."""

    size_range: ClassVar[tuple[float, float]] = (1.0, 2.0)
    density_range: ClassVar[tuple[float, float]] = (1.0, 4.0)

    def __call__(self, size_ratio: NDArray, density_ratio: NDArray) -> tuple[NDArray, NDArray]:
        return duan2021_coefficients(size_ratio, density_ratio)


@dataclass(frozen=True)
class LogRatioSuperposition:
    """A concentration-independent law: size term of eq. 2.3 plus a density term,

        A = B_S ln R_d - C_D ln R_rho,   B = 0,   so S_ls = d_s A,

    with B_S = 0.26 (Schlick et al. 2015, fitted over size ratios 1/3..3) and C_D = 0.081
    (Xiao et al. 2016, as restated by Duan et al. 2020, Phys. Rev. Fluids 5 044301, eq. 26:
    S_D = C_D d ln R_rho for equal sizes, heap DEM over about 0.1 < R_rho < 10). At equal
    densities it is eq. 2.3 exactly; at equal sizes heavy grains sink. Duan et al. (2021,
    figure 8) show that size and density effects do not simply add when they oppose, so the
    combination is a baseline, not a fit.

    Parameters
    ----------
    size_prefactor : float
        B_S >= 0 (the B of :class:`~fipy_seg.physics.percolation.LogRatioLaw`).
    density_prefactor : float
        C_D >= 0.
    """

    size_prefactor: float = 0.26
    density_prefactor: float = 0.081
    size_range: ClassVar[tuple[float, float]] = (1.0, FIT_RANGE[1])
    density_range: ClassVar[tuple[float, float]] = (0.1, 10.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "size_prefactor",
                           check.nonnegative("size_prefactor", self.size_prefactor))
        object.__setattr__(self, "density_prefactor",
                           check.nonnegative("density_prefactor", self.density_prefactor))

    def __call__(self, size_ratio: NDArray, density_ratio: NDArray) -> tuple[NDArray, NDArray]:
        a = (self.size_prefactor * np.log(np.asarray(size_ratio, dtype=float))
             - self.density_prefactor * np.log(np.asarray(density_ratio, dtype=float)))
        return a, np.zeros_like(a)


def _coefficients(coefficients: PairCoefficients | None) -> PairCoefficients:
    if coefficients is None:
        return Duan2021()
    check.function("coefficients", coefficients)
    for attr in ("size_range", "density_range"):
        if not hasattr(coefficients, attr):
            raise TypeError(f"coefficients must have a {attr} (low, high) attribute")
    return coefficients


def _outside(value: NDArray, bounds: tuple[float, float]) -> NDArray:
    # relative slack: a ratio built from rounded diameters sits on its bound, not beyond it
    lo, hi = bounds
    return (value < lo * (1 - 1e-9)) | (value > hi * (1 + 1e-9))


# ---------------------------------------------------------------------------------------------
# The n-species law


def _concentrations(c: ArrayLike, n: int) -> NDArray:
    c = check.real_array("c", c)
    if c.ndim == 0 or c.shape[0] != n:
        raise ValueError(f"c must have one row per species ({n}), got shape {c.shape}")
    return c


class SizeDensityLaw(Immutable):
    """S_ij(c) for n species from a bidisperse law applied to every pair.

    For the pair (i, j) let l be the larger species (at equal sizes the heavier), s the
    other, R_d = d_l/d_s, R_rho = rho_l/rho_s and (A, B) = coefficients(R_d, R_rho). Then

        S_ls(c) = d_s (A + B c_s),     S_sl(c) = -S_ls(c),     S_ii = 0       [m],
        w_i = gammadot * sum_j S_ij(c) c_j                                    [m/s],

    antisymmetric for every c, so sum_i w_i c_i = 0. For two species with c_l + c_s = 1 this
    is Duan et al.'s eq. 1.3 exactly; with :class:`LogRatioSuperposition` and equal densities
    it is eq. 2.3, B min(d_i, d_j) ln(d_i/d_j). S is linear in c, so dS/dc is constant.

    Parameters
    ----------
    diameters : array_like, shape (n,)
        Species diameters [m] (S comes out in their unit).
    densities : array_like, shape (n,) or float
        Material densities [kg/m^3].
    coefficients : PairCoefficients, optional
        The bidisperse law; :class:`Duan2021` by default.
    warn : bool
        Warn (:class:`~fipy_seg.physics.percolation.PercolationWarning`, naming the species)
        for pairs outside the coefficients' fitted ranges.

    Attributes
    ----------
    size_ratios, density_ratios : ndarray, shape (n, n)
        R_d and R_rho of each pair, large species over small (ones on the diagonal).
    small : ndarray of int, shape (n, n)
        Index of each pair's smaller species, whose concentration enters S.
    """

    def __init__(self, diameters: ArrayLike, densities: ArrayLike | float,
                 coefficients: PairCoefficients | None = None, warn: bool = True) -> None:
        d, rho = _species_arrays(diameters, densities)
        self.coefficients = _coefficients(coefficients)
        n = d.size
        i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        # i is the pair's large species where it is larger, or as large and heavier
        i_large = (d[i] > d[j]) | ((d[i] == d[j]) & (rho[i] > rho[j]))
        large = np.where(i_large, i, j)
        small = np.where(i_large, j, i)
        ratio_d = d[large] / d[small]
        ratio_rho = rho[large] / rho[small]
        a, b = self.coefficients(ratio_d, ratio_rho)
        a = np.broadcast_to(np.asarray(a, dtype=float), (n, n))
        b = np.broadcast_to(np.asarray(b, dtype=float), (n, n))
        off = i != j
        if not (np.all(np.isfinite(a[off])) and np.all(np.isfinite(b[off]))):
            raise ValueError("the coefficients returned non-finite values for some pairs")
        sign = np.where(off, np.where(i_large, 1.0, -1.0), 0.0)
        self.diameters = _readonly(d)
        self.densities = _readonly(rho)
        self.size_ratios = _readonly(ratio_d)
        self.density_ratios = _readonly(ratio_rho)
        small.setflags(write=False)
        self.small = small
        # S_ij(c) = s0_ij + s1_ij c_small(ij), both antisymmetric
        self._s0 = _readonly(sign * d[small] * a)
        self._s1 = _readonly(sign * d[small] * b)
        ds = np.zeros((n, n, n))
        ds[i, j, small] = self._s1
        self._ds = _readonly(ds)
        self._freeze()
        if check.flag("warn", warn):
            self.check_fit_range()

    @classmethod
    def from_mixture(cls, mixture: SpeciesMixture, coefficients: PairCoefficients | None = None,
                     warn: bool = True) -> "SizeDensityLaw":
        """The law for a :class:`SpeciesMixture`'s species."""
        return cls(mixture.diameters, mixture.densities, coefficients, warn)

    @property
    def n(self) -> int:
        return self.diameters.size

    def check_fit_range(self, max_listed: int = 5) -> None:
        """Warn (:class:`~fipy_seg.physics.percolation.PercolationWarning`) for the pairs of
        species whose size or density ratio lies outside the coefficients' fitted range."""
        upper = np.triu(np.ones((self.n, self.n), dtype=bool), k=1)
        out = upper & (_outside(self.size_ratios, self.coefficients.size_range)
                       | _outside(self.density_ratios, self.coefficients.density_range))
        p, q = np.nonzero(out)
        if p.size:
            listed = [(a, b, self.size_ratios[a, b], self.density_ratios[a, b])
                      for a, b in zip(p[:max_listed], q[:max_listed])]
            lo_d, hi_d = self.coefficients.size_range
            lo_r, hi_r = self.coefficients.density_range
            warnings.warn(
                f"{p.size} species pairs lie outside the fitted range of "
                f"{type(self.coefficients).__name__} (size ratio {lo_d:.3g}..{hi_d:.3g}, "
                f"density ratio {lo_r:.3g}..{hi_r:.3g}, large over small); "
                f"(species, species, size ratio, density ratio): "
                f"{_listed(listed, p.size)}", PercolationWarning, stacklevel=3)

    def __repr__(self) -> str:
        species = ", ".join(f"({d:.6g}, {r:.6g})" for d, r in zip(self.diameters,
                                                                  self.densities))
        return f"SizeDensityLaw({self.coefficients!r}, species [(diameter, density)]: {species})"

    @property
    def s_parts(self) -> tuple[NDArray, NDArray]:
        """(s0, s1), each (n, n) antisymmetric [m]: S_ij(c) = s0_ij + s1_ij c_small(ij)
        with small = :attr:`small`."""
        return self._s0, self._s1

    @property
    def s_bound(self) -> NDArray:
        """max |S_ij(c)| over 0 <= c <= 1 [m], (n, n): S is linear in c, so the larger of
        |s0| and |s0 + s1| (what sets a face's largest Peclet number)."""
        return np.maximum(np.abs(self._s0), np.abs(self._s0 + self._s1))

    def _expand(self, m: NDArray, extra: int) -> NDArray:
        return m.reshape(m.shape + (1,) * extra)

    def s_matrix(self, c: ArrayLike) -> NDArray:
        """S_ij(c) [m], shape (n, n) + c.shape[1:], for concentrations ``c`` (n, ...).

        ``c`` need not sum to 1 (a Newton iterate); S is antisymmetric for every c.
        """
        c = _concentrations(c, self.n)
        extra = c.ndim - 1
        return self._expand(self._s0, extra) + self._expand(self._s1, extra) * c[self.small]

    def s_matrix_derivative(self, c: ArrayLike | None = None) -> NDArray:
        """dS_ij/dc_k [m], shape (n, n, n) (``[i, j, k]``), broadcast to (n, n, n) +
        c.shape[1:] when ``c`` is given. Constant: S is linear in c."""
        if c is None:
            return self._ds
        c = _concentrations(c, self.n)
        return np.broadcast_to(self._expand(self._ds, c.ndim - 1),
                               self._ds.shape + c.shape[1:])

    def velocities(self, c: ArrayLike, shear: ArrayLike) -> NDArray:
        """w_i = gammadot sum_j S_ij(c) c_j [m/s], shape of ``c``; ``shear`` gammadot [1/s]
        broadcasts against ``c[0]``."""
        c = _concentrations(c, self.n)
        return np.einsum("ij...,j...->i...", self.s_matrix(c), c) * np.asarray(shear, float)

    def velocity_jacobian(self, c: ArrayLike, shear: ArrayLike) -> NDArray:
        """dw_i/dc_k = gammadot [S_ik(c) + sum_j (dS_ij/dc_k) c_j] (m/s), shape (n, n) +
        c.shape[1:] (``[i, k]``): the exact Jacobian of :meth:`velocities`."""
        c = _concentrations(c, self.n)
        jac = self.s_matrix(c) + np.einsum("ijk,j...->ik...", self._ds, c)
        return jac * np.asarray(shear, float)


# ---------------------------------------------------------------------------------------------
# The bidisperse no-segregation condition


def _check_pair_ranges(rd: NDArray, rr: NDArray, coefficients: PairCoefficients) -> None:
    out = _outside(rd, coefficients.size_range) | _outside(rr, coefficients.density_range)
    if np.any(out):
        listed = list(zip(rd[out].ravel()[:5], rr[out].ravel()[:5]))
        warnings.warn(
            f"{int(out.sum())} (size ratio, density ratio) pairs lie outside the fitted range "
            f"of {type(coefficients).__name__} (size {coefficients.size_range}, density "
            f"{coefficients.density_range}): {_listed(listed, int(out.sum()))}",
            PercolationWarning, stacklevel=3)


def no_segregation_concentration(size_ratio: ArrayLike, density_ratio: ArrayLike,
                                 coefficients: PairCoefficients | None = None) -> NDArray:
    """Concentration c_l,eq of the large species at which a bidisperse mixture does not
    segregate (Duan et al. 2021, section 3, figures 10-11):

        w_l = [A_l + B_l (1 - c_l)] d_s gammadot (1 - c_l) = 0   at   c_l,eq = 1 + A_l / B_l.

    Large grains rise where c_l > c_l,eq and sink where c_l < c_l,eq when B_l < 0 (the
    fitted sign wherever the root lies in (0, 1)).

    Parameters
    ----------
    size_ratio : array_like
        R_d = d_l / d_s >= 1.
    density_ratio : array_like
        R_rho = rho_l / rho_s > 0, broadcasting against ``size_ratio``.
    coefficients : PairCoefficients, optional
        :class:`Duan2021` by default; warns outside its fitted range.

    Returns
    -------
    ndarray
        c_l,eq in [0, 1]; NaN where there is none: segregation is one-way at every
        concentration (or absent at every concentration, A_l = B_l = 0).
    """
    coefficients = _coefficients(coefficients)
    rd = check.real_array("size_ratio", size_ratio)
    rr = check.real_array("density_ratio", density_ratio)
    if np.any(rd < 1):
        raise ValueError(f"size_ratio must be >= 1 (large over small), got {rd.tolist()}")
    if np.any(rr <= 0):
        raise ValueError(f"density_ratio must be > 0, got {rr.tolist()}")
    rd, rr = np.broadcast_arrays(rd, rr)
    _check_pair_ranges(rd, rr, coefficients)
    a, b = coefficients(rd, rr)
    a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    with np.errstate(divide="ignore", invalid="ignore"):
        root = 1.0 + a / b
    return np.where((b != 0) & (root >= 0) & (root <= 1), root, np.nan)[()]

