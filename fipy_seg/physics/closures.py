"""Closures: the diffusivity D and the percolation length scales S_ij from the local flow state.

The transport equations (docs/model.md) need two closures at every point,

    w_p,i = gammadot * sum_j S_ij c_j        [m/s], S antisymmetric [m],
    flux_i = -D grad c_i                     D [m^2/s],

and this module gives both as objects that take the local state of the flow
(:class:`LocalState`: shear rate, lithostatic pressure, inertial number, gradients) and,
where a law needs them, the local concentrations c (shape (n, ...)) and the class diameters.

Diffusion: :class:`ConstantDiffusion` (the paper's constant D) and :class:`ShearDiffusion`
(D = C gammadot dbar^2, which follows the flow and vanishes where it stops).

Segregation, each returning S with shape (n, n) + the state's shape:

* :class:`ConstantB`: eq. 2.3 with a constant B (default 0.26): every figure of the paper;
* :class:`SizeLaw`: any size-only law S(a_i, a_j) (a measured table), state-independent;
* :class:`TrewhelaPressure`: the shear-rate and pressure scaling of Trewhela, Ancey & Gray
  (2021), concentration dependent;
* :class:`JingInertial`: the segregation force of Jing et al. (2021) over an
  inertial-number-dependent drag, in the single-intruder limit;
* :class:`TabulatedB`: eq. 2.3 with B(I) interpolated in a table measured by the DEM loop.

The heap and the cone take S in the form ``factored`` gives, S = b law(a_i, a_j): one
size-only law and a factor b per point, which multiplies the shear rate of each face in
their scheme (all but :class:`JingInertial`, whose drag couples size ratio and state).

Each closure has a ``fit_range`` and warns (:class:`~fipy_seg.physics.percolation.
PercolationWarning`) where the state or the size ratios leave it. The state-dependent laws
mix pressures [Pa] with diameters, so their diameters must be in metres. docs/model.md
("Closures") gives each law's formula, source, coefficients and range.

Plain numpy: this module never imports FiPy.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fipy_seg.base import checks as check
from fipy_seg.base.immutable import Immutable
from fipy_seg.physics.species import SizeDensityLaw
from fipy_seg.physics.percolation import (
    FIT_RANGE,
    LogRatioLaw,
    PercolationLaw,
    PercolationWarning,
    TabulatedLaw,
    check_fit_range,
    s_matrix,
)

# ---------------------------------------------------------------------------------------------
# The local state


def _readonly(a: NDArray) -> NDArray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _field(name: str, value: Any, unit: str, nonnegative: bool) -> NDArray:
    a = check.real_array(name, value, unit=unit)
    if nonnegative and np.any(a < 0):
        raise ValueError(f"{name} must be >= 0 [{unit}], got a minimum of {a.min()!r}")
    return a


def _gradient(f: NDArray, z: NDArray, axis: int) -> NDArray:
    """df/dz along ``axis`` with z given at every point: numpy.gradient's second-order
    central differences on a non-uniform grid (first order at the two ends), but with a
    coordinate that may differ from column to column (a heap whose surface is not flat)."""
    f = np.moveaxis(f, axis, -1)
    x = np.moveaxis(z, axis, -1)
    out = np.empty_like(f)
    hm = x[..., 1:-1] - x[..., :-2]
    hp = x[..., 2:] - x[..., 1:-1]
    out[..., 1:-1] = (hm**2 * f[..., 2:] - hp**2 * f[..., :-2]
                      + (hp**2 - hm**2) * f[..., 1:-1]) / (hm * hp * (hm + hp))
    out[..., 0] = (f[..., 1] - f[..., 0]) / (x[..., 1] - x[..., 0])
    out[..., -1] = (f[..., -1] - f[..., -2]) / (x[..., -1] - x[..., -2])
    return np.moveaxis(out, -1, axis)


@dataclass(frozen=True, eq=False)
class LocalState:
    """The local state of the flow a closure needs, at any set of points (all one shape).

    z is normal to the free surface, pointing out of the bed (docs/model.md). Only the shear
    rate is required; a closure that needs a missing field says so (``ValueError``).
    :meth:`lithostatic` builds the whole state from a shear-rate field.

    Parameters
    ----------
    shear_rate : array_like
        gammadot = |du/dz| >= 0 [1/s].
    pressure : array_like, optional
        Pressure p >= 0 [Pa]; 0 at the free surface.
    inertial_number : array_like, optional
        I = gammadot dbar / sqrt(p / rho) >= 0 [-].
    shear_rate_gradient : array_like, optional
        d gammadot / dz [1/(s m)].
    pressure_gradient : array_like, optional
        dp/dz [Pa/m] (negative under gravity: p grows into the bed).
    surface_pressure : array_like
        Pressure floor [Pa] >= 0 for laws undefined at p = 0 (see
        :attr:`regularised_pressure`); 0 (no floor) by default.
    density : float, optional
        Material density of the grains rho [kg/m^3].
    gravity : float, optional
        Component of gravity normal to the free surface, g cos(theta) [m/s^2].

    Notes
    -----
    Every array field is broadcast to one shape (:attr:`shape`) and stored read-only.
    """

    shear_rate: NDArray
    pressure: NDArray | None = None
    inertial_number: NDArray | None = None
    shear_rate_gradient: NDArray | None = None
    pressure_gradient: NDArray | None = None
    surface_pressure: NDArray | float = 0.0
    density: float | None = None
    gravity: float | None = None

    _ARRAYS: ClassVar[tuple[tuple[str, str, bool], ...]] = (
        ("shear_rate", "1/s", True), ("pressure", "Pa", True),
        ("inertial_number", "-", True), ("shear_rate_gradient", "1/(s m)", False),
        ("pressure_gradient", "Pa/m", False), ("surface_pressure", "Pa", True))

    def __post_init__(self) -> None:
        arrays = {name: _field(name, getattr(self, name), unit, nonneg)
                  for name, unit, nonneg in self._ARRAYS if getattr(self, name) is not None}
        try:
            shape = np.broadcast_shapes(*(a.shape for a in arrays.values()))
        except ValueError:
            shapes = {name: a.shape for name, a in arrays.items()}
            raise ValueError(f"the fields of a LocalState must broadcast to one shape, got "
                             f"{shapes}") from None
        for name, a in arrays.items():
            object.__setattr__(self, name, _readonly(np.broadcast_to(a, shape)))
        for name, unit in (("density", "kg/m^3"), ("gravity", "m/s^2")):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, check.positive(name, value, unit))

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of every field (the points)."""
        return self.shear_rate.shape

    @property
    def regularised_pressure(self) -> NDArray:
        """max(p, surface_pressure) [Pa]: the pressure laws that divide by p use, so that
        they stay finite at the free surface (p = 0)."""
        self.require("regularised_pressure", "pressure")
        return np.maximum(self.pressure, self.surface_pressure)

    def require(self, who: str, *names: str) -> None:
        """Raise ``ValueError`` naming ``who`` if any of the fields ``names`` is missing."""
        missing = [n for n in names if getattr(self, n) is None]
        if missing:
            raise ValueError(f"{who} needs the local {', '.join(missing)}: build the state "
                             f"with LocalState.lithostatic(...) or pass them to LocalState")

    @classmethod
    def lithostatic(cls, z: ArrayLike, surface: ArrayLike, gammadot: ArrayLike, *,
                    density: float, solid_fraction: float, angle: float,
                    mean_diameter: ArrayLike, gravity: float = 9.81,
                    axis: int = -1) -> "LocalState":
        """The state of a layer under its own weight below a free surface.

            p = phi rho g cos(theta) (h - z),           dp/dz = -phi rho g cos(theta),
            I = gammadot dbar / sqrt(max(p, p_s) / rho), p_s = phi rho g cos(theta) dbar / 2,

        with d gammadot/dz by second-order differences along ``axis`` (numpy.gradient's
        formula). p_s, the pressure half a mean diameter below the surface (where the centres
        of the surface grains lie), is the state's ``surface_pressure``: I and the laws that
        divide by p are finite at z = h, where the continuum pressure vanishes.

        Parameters
        ----------
        z : array_like
            Positions along the normal [m], strictly monotonic along ``axis``: either of the
            shape of ``gammadot`` or 1-D with one entry per point along ``axis``.
        surface : array_like
            Height h of the free surface [m], broadcasting against ``z``; z <= h.
        gammadot : array_like
            Shear rate >= 0 [1/s], at least 2 points along ``axis``.
        density : float
            Material density of the grains rho [kg/m^3] (> 0).
        solid_fraction : float
            Packing fraction phi in (0, 1].
        angle : float
            Inclination theta of the free surface [degrees], 0 <= theta < 90.
        mean_diameter : array_like
            Local mean diameter dbar [m] (> 0) for I, broadcasting against ``gammadot``.
        gravity : float
            g [m/s^2].
        axis : int
            Axis of ``gammadot`` along z.
        """
        gd = _field("gammadot", gammadot, "1/s", nonnegative=True)
        if gd.ndim == 0:
            raise ValueError("gammadot must be an array of at least 2 points along z")
        ax = axis + gd.ndim if axis < 0 else axis
        if not 0 <= ax < gd.ndim:
            raise ValueError(f"axis {axis} is out of range for gammadot of shape {gd.shape}")
        if gd.shape[ax] < 2:
            raise ValueError(f"gammadot needs at least 2 points along axis {axis} for its "
                             f"gradient, got shape {gd.shape}")
        zz = check.real_array("z", z, unit="m")
        if zz.ndim == 1 and gd.ndim > 1 and zz.size == gd.shape[ax]:
            zz = zz.reshape([-1 if k == ax else 1 for k in range(gd.ndim)])
        h = check.real_array("surface", surface, unit="m")
        dbar = check.real_array("mean_diameter", mean_diameter, unit="m")
        if np.any(dbar <= 0):
            raise ValueError(f"mean_diameter must be > 0 [m], got a minimum of {dbar.min()!r}")
        try:
            shape = np.broadcast_shapes(gd.shape, zz.shape, h.shape, dbar.shape)
        except ValueError:
            raise ValueError(f"z {zz.shape}, surface {h.shape}, gammadot {gd.shape} and "
                             f"mean_diameter {dbar.shape} do not broadcast together") from None
        if shape != gd.shape:
            raise ValueError(f"z, surface and mean_diameter must broadcast to the shape of "
                             f"gammadot {gd.shape}, not {shape}")
        rho = check.positive("density", density, "kg/m^3")
        phi = check.in_range("solid_fraction", solid_fraction, 0.0, 1.0, closed=(False, True))
        theta = check.in_range("angle", angle, 0.0, 90.0, "degrees", closed=(True, False))
        g = check.positive("gravity", gravity, "m/s^2")
        zf = np.broadcast_to(zz, shape)
        steps = np.diff(zf, axis=ax)
        if not (np.all(steps > 0) or np.all(steps < 0)):
            raise ValueError("z must be strictly monotonic along the gradient axis")
        depth = np.broadcast_to(h, shape) - zf
        # round-off only: a point on the surface computed as h - 1e-17 is on it
        tol = 1e-12 * max(1.0, float(np.abs(zf).max()), float(np.abs(h).max()))
        if np.any(depth < -tol):
            raise ValueError(f"{int(np.sum(depth < -tol))} points lie above the free surface "
                             f"(z > surface): the pressure there is undefined")
        gn = g * math.cos(math.radians(theta))
        weight = phi * rho * gn                              # [Pa/m]
        p = weight * np.maximum(depth, 0.0)
        p_s = 0.5 * weight * np.broadcast_to(dbar, shape)
        inertial = gd * dbar / np.sqrt(np.maximum(p, p_s) / rho)
        return cls(shear_rate=gd, pressure=p, inertial_number=inertial,
                   shear_rate_gradient=_gradient(gd, zf, ax),
                   pressure_gradient=np.full(shape, -weight), surface_pressure=p_s,
                   density=rho, gravity=gn)


# ---------------------------------------------------------------------------------------------
# Shared checks


def _diameters(diameters: ArrayLike, distinct: bool = True) -> NDArray:
    # the diffusion closures allow repeats: species of one size and two densities are two
    # classes; a size-only law needs distinct sizes
    return check.diameters("diameters", diameters, distinct)


def _concentrations(c: Any, n: int, state: LocalState | None, who: str
                    ) -> tuple[NDArray, tuple[int, ...]]:
    """c as an (n, ...) array and the shape of the points (c's broadcast with the state's)."""
    if c is None:
        raise ValueError(f"{who} depends on the local concentrations: pass c, shape (n, ...)")
    c = check.real_array("c", c)
    if c.ndim == 0 or c.shape[0] != n:
        raise ValueError(f"c must have one row per class ({n}), got shape {c.shape}")
    base = () if state is None else state.shape
    try:
        shape = np.broadcast_shapes(base, c.shape[1:])
    except ValueError:
        raise ValueError(f"c {c.shape} does not broadcast against the state's points "
                         f"{base}") from None
    return c, shape


def _range(name: str, value: Any) -> tuple[float, float] | None:
    if value is None:
        return None
    lo, hi = (check.number(f"{name}[{k}]", v) for k, v in enumerate(value))
    if not 0 <= lo < hi:
        raise ValueError(f"{name} must be (low, high) with 0 <= low < high, got {value!r}")
    return lo, hi


@dataclass(frozen=True)
class FitRange:
    """Where a closure was fitted: size ratios (large over small) and inertial numbers;
    None where the source states no range (nothing is checked then)."""

    size_ratio: tuple[float, float] | None = None
    inertial_number: tuple[float, float] | None = None


def _check_size_ratios(who: str, a: NDArray, bounds: tuple[float, float] | None) -> None:
    """Warn for the pairs whose size ratio large/small lies outside ``bounds``."""
    if bounds is None:
        return
    lo, hi = bounds
    r = np.maximum(a[:, None], a[None, :]) / np.minimum(a[:, None], a[None, :])
    # relative slack: a ratio built from rounded diameters sits on its bound, not beyond it
    i, j = np.nonzero(np.triu((r > hi * (1 + 1e-9)) | (r < lo * (1 - 1e-9)), k=1))
    if i.size:
        listed = ", ".join(f"({a[p]:.4g}, {a[q]:.4g})" for p, q in zip(i[:5], j[:5]))
        more = f" and {i.size - 5} more" if i.size > 5 else ""
        warnings.warn(f"{who}: {i.size} size pairs have ratios outside the fitted range "
                      f"{lo:.3g}..{hi:.3g}: {listed}{more}", PercolationWarning, stacklevel=3)


def _check_inertial(who: str, state: LocalState | None,
                    bounds: tuple[float, float] | None) -> None:
    """Warn for the flowing points (gammadot > 0) whose I lies outside ``bounds``; where the
    layer stands still w_p = gammadot S = 0 whatever S is."""
    if bounds is None or state is None or state.inertial_number is None:
        return
    lo, hi = bounds
    inertial = state.inertial_number[state.shear_rate > 0]
    out = (inertial < lo) | (inertial > hi)
    if np.any(out):
        warnings.warn(f"{who}: {int(out.sum())} of {inertial.size} flowing points have an "
                      f"inertial number outside the fitted range {lo:.3g}..{hi:.3g} (found "
                      f"{inertial.min():.3g}..{inertial.max():.3g})", PercolationWarning,
                      stacklevel=3)


def _points(s: NDArray, shape: tuple[int, ...]) -> NDArray:
    """An (n, n) matrix repeated at every point: shape (n, n) + shape, read-only."""
    return np.broadcast_to(s.reshape(s.shape + (1,) * len(shape)), s.shape + shape)


def _everywhere(law: PercolationLaw, diameters: ArrayLike, state: LocalState | None
                ) -> NDArray:
    """A size-only law's S at every point of ``state``: (n, n) + its shape ((n, n) for
    None)."""
    return _points(s_matrix(_diameters(diameters), law), () if state is None else state.shape)


def _pairs(a: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """For every pair (i, j): the index of its larger class, the size ratio large/small and
    the sign +1 (i larger), -1 (j larger), 0 (i == j)."""
    n = a.size
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    large = np.where(a[i] > a[j], i, j)
    small = np.where(a[i] > a[j], j, i)
    sign = np.sign(a[i] - a[j])
    return large, a[large] / a[small], sign


# ---------------------------------------------------------------------------------------------
# Diffusion


class DiffusionClosure(Protocol):
    """D(state, c) [m^2/s] at every point and dD/dc_k, shape (n, ...)."""

    fit_range: FitRange

    def value(self, state: LocalState | None, c: ArrayLike, diameters: ArrayLike) -> NDArray:
        ...

    def derivative(self, state: LocalState | None, c: ArrayLike,
                   diameters: ArrayLike) -> NDArray:
        ...


class ClosureWarning(UserWarning):
    """Closures evaluated on a state they do not follow (a feed whose composition changes,
    seen by closures taken at the feed's composition at t = 0)."""


def follows_the_composition(closures: "Closures") -> bool:
    """Whether any of the closures is evaluated at the feed's composition: a closure of the
    local state (through its mean diameter: I, D = C gammadot dbar^2, or through c, as
    ``TrewhelaPressure``). The constant laws are not, and neither is ``SpeciesLaw``, whose
    S the schemes evaluate at the local concentrations."""
    return not (isinstance(closures.diffusion, ConstantDiffusion)
                and isinstance(closures.segregation, (ConstantB, SizeLaw, SpeciesLaw)))


@dataclass(frozen=True)
class ConstantDiffusion:
    """D constant [m^2/s] (the paper's model: one D, the layer mean).

    Parameters
    ----------
    D : float
        Diffusivity > 0 [m^2/s].
    """

    D: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "D", check.positive("D", self.D, "m^2/s"))

    @property
    def fit_range(self) -> FitRange:
        return FitRange()

    def value(self, state: LocalState | None, c: ArrayLike, diameters: ArrayLike) -> NDArray:
        """D at every point [m^2/s], shape of the points (the state's broadcast with c's)."""
        a = _diameters(diameters, distinct=False)
        _, shape = _concentrations(c, a.size, state, "ConstantDiffusion")
        return np.full(shape, self.D)

    def derivative(self, state: LocalState | None, c: ArrayLike,
                   diameters: ArrayLike) -> NDArray:
        """dD/dc_k = 0, shape (n,) + the points' shape."""
        a = _diameters(diameters, distinct=False)
        _, shape = _concentrations(c, a.size, state, "ConstantDiffusion")
        return np.zeros((a.size,) + shape)


@dataclass(frozen=True)
class ShearDiffusion:
    """D = C gammadot dbar^2 [m^2/s], dbar = sum_i c_i a_i the local mean diameter [m].

    D follows the flow: it vanishes where gammadot = 0 and depends on the local composition
    (Utter & Behringer 2004; Fan et al. 2014 give C = 0.042 for heaps, the DEM here 0.040).
    dbar is not normalised by sum_i c_i (a Newton iterate need not sum to 1), so the
    derivative is exactly dD/dc_k = 2 C gammadot dbar a_k.

    Parameters
    ----------
    C : float
        Dimensionless prefactor > 0 (Fan et al. 2014: 0.042).
    """

    C: float = 0.042

    def __post_init__(self) -> None:
        object.__setattr__(self, "C", check.positive("C", self.C))

    @property
    def fit_range(self) -> FitRange:
        return FitRange()

    def _parts(self, state: LocalState | None, c: ArrayLike, diameters: ArrayLike
               ) -> tuple[NDArray, NDArray, NDArray]:
        if state is None:
            raise ValueError("ShearDiffusion needs the local state (its shear rate)")
        a = _diameters(diameters, distinct=False)
        c, shape = _concentrations(c, a.size, state, "ShearDiffusion")
        dbar = np.broadcast_to(np.tensordot(a, c, axes=1), shape)
        return a, np.broadcast_to(state.shear_rate, shape), dbar

    def value(self, state: LocalState | None, c: ArrayLike, diameters: ArrayLike) -> NDArray:
        """D = C gammadot dbar^2 [m^2/s], shape of the points; ``diameters`` in metres."""
        _, gd, dbar = self._parts(state, c, diameters)
        return self.C * gd * dbar**2

    def derivative(self, state: LocalState | None, c: ArrayLike,
                   diameters: ArrayLike) -> NDArray:
        """dD/dc_k = 2 C gammadot dbar a_k [m^2/s], shape (n,) + the points' shape."""
        a, gd, dbar = self._parts(state, c, diameters)
        return a.reshape((-1,) + (1,) * dbar.ndim) * (2.0 * self.C * gd * dbar)


# ---------------------------------------------------------------------------------------------
# Segregation


class SegregationClosure(Protocol):
    """S_ij [m] at every point, shape (n, n) + the points' shape, antisymmetric in (i, j)."""

    concentration_dependent: bool
    fit_range: FitRange

    def s_matrix(self, state: LocalState | None, diameters: ArrayLike,
                 c: ArrayLike | None = None, *, warn: bool = True) -> NDArray:
        ...

    def check(self, state: LocalState | None, diameters: ArrayLike) -> None:
        ...

    def factored(self, state: LocalState | None, diameters: ArrayLike,
                 c: ArrayLike | None = None, *, warn: bool = True
                 ) -> tuple[PercolationLaw, NDArray | None]:
        ...


@dataclass(frozen=True)
class ConstantB:
    """S_ij = B min(a_i, a_j) ln(a_i/a_j) with a constant B (paper eq. 2.3), at every point.

    Exactly :class:`~fipy_seg.physics.percolation.LogRatioLaw` (same arithmetic), repeated
    over the state's points: the default keeps every figure of the paper. Any length unit.

    Parameters
    ----------
    B : float
        Prefactor >= 0; 0.26 for glass spheres (Schlick et al. 2015), fitted over size
        ratios 1/3..3.
    """

    B: float = 0.26
    concentration_dependent: ClassVar[bool] = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "B", check.nonnegative("B", self.B))

    @property
    def fit_range(self) -> FitRange:
        return FitRange(size_ratio=FIT_RANGE)

    @property
    def law(self) -> LogRatioLaw:
        """The same law as a :data:`~fipy_seg.physics.percolation.PercolationLaw`."""
        return LogRatioLaw(self.B)

    def check(self, state: LocalState | None, diameters: ArrayLike) -> None:
        """Warn for size ratios outside 1/3..3."""
        check_fit_range(_diameters(diameters))

    def factored(self, state: LocalState | None, diameters: ArrayLike,
                 c: ArrayLike | None = None, *, warn: bool = True
                 ) -> tuple[LogRatioLaw, None]:
        """(:attr:`law`, None): S is the law's at every point (factor 1)."""
        if warn:
            self.check(state, diameters)
        return self.law, None

    def s_matrix(self, state: LocalState | None, diameters: ArrayLike,
                 c: ArrayLike | None = None, *, warn: bool = True) -> NDArray:
        """S [m, or the diameters' unit], shape (n, n) + the state's shape (read-only;
        (n, n) when ``state`` is None). ``c`` is not used."""
        law, _ = self.factored(state, diameters, warn=warn)
        return _everywhere(law, diameters, state)


@dataclass(frozen=True)
class SizeLaw:
    """S_ij = law(a_i, a_j) at every point: a size-only percolation law (any antisymmetric
    callable, e.g. a :class:`~fipy_seg.physics.percolation.TabulatedLaw` of measured S) as
    a state-independent closure, in the unit of its diameters. No range is known, so
    :meth:`check` warns of nothing (the geometries still warn of a non-monotonic S).

    Parameters
    ----------
    law : callable
        ``law(a_i, a_j) -> S``, broadcasting over numpy arrays.
    """

    law: PercolationLaw
    concentration_dependent: ClassVar[bool] = False

    def __post_init__(self) -> None:
        if not callable(self.law):
            raise TypeError(f"law must be a callable S(a_i, a_j), got {type(self.law).__name__}")

    @property
    def fit_range(self) -> FitRange:
        return FitRange()

    def check(self, state: LocalState | None, diameters: ArrayLike) -> None:
        """Nothing to check: the law states no range."""

    def factored(self, state: LocalState | None, diameters: ArrayLike,
                 c: ArrayLike | None = None, *, warn: bool = True
                 ) -> tuple[PercolationLaw, None]:
        """(``law``, None): S is the law's at every point (factor 1)."""
        return self.law, None

    def s_matrix(self, state: LocalState | None, diameters: ArrayLike,
                 c: ArrayLike | None = None, *, warn: bool = True) -> NDArray:
        """S, shape (n, n) + the state's shape ((n, n) when ``state`` is None)."""
        return _everywhere(self.law, diameters, state)


@dataclass(frozen=True)
class SpeciesLaw:
    """S_ij(c) of species that differ in size and density
    (:class:`~fipy_seg.physics.species.SizeDensityLaw`, Duan et al. 2021 by default), the same
    law at every point: S depends on the local concentrations, not on the flow's state. The
    law warned of pairs outside its fitted range when it was built, so :meth:`check` does
    not repeat it.

    Parameters
    ----------
    law : SizeDensityLaw
        The species' law (its diameters in the unit of the geometry's).
    """

    law: SizeDensityLaw
    concentration_dependent: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if not isinstance(self.law, SizeDensityLaw):
            raise TypeError(f"law must be a SizeDensityLaw, got {type(self.law).__name__}")

    @property
    def fit_range(self) -> FitRange:
        return FitRange(size_ratio=self.law.coefficients.size_range)

    def check(self, state: LocalState | None, diameters: ArrayLike) -> None:
        """Nothing more to check (the law warned when it was built)."""

    def factored(self, state: LocalState | None, diameters: ArrayLike,
                 c: ArrayLike | None = None, *, warn: bool = True
                 ) -> tuple[SizeDensityLaw, None]:
        """(``law``, None): S(c) is the law's at every point (factor 1); the schemes
        evaluate it at the local concentrations."""
        return self.law, None

    def s_matrix(self, state: LocalState | None, diameters: ArrayLike,
                 c: ArrayLike | None = None, *, warn: bool = True) -> NDArray:
        """S(c) at concentrations ``c`` (n, *state.shape), shape (n, n) + the state's shape
        (the mixture's own fractions when ``c`` is None would be a guess: ``c`` is
        required)."""
        if c is None:
            raise ValueError("SpeciesLaw.s_matrix needs the concentrations c: S depends on "
                             "them")
        return self.law.s_matrix(c)


class _FittedRanges:
    """The size-ratio and inertial-number ranges of a state-dependent law (fields
    ``size_range`` and ``inertial_range`` of the dataclass), checked once and warned on."""

    def _check_ranges(self) -> None:
        object.__setattr__(self, "size_range", _range("size_range", self.size_range))
        object.__setattr__(self, "inertial_range",
                           _range("inertial_range", self.inertial_range))

    @property
    def fit_range(self) -> FitRange:
        return FitRange(self.size_range, self.inertial_range)

    def check(self, state: LocalState | None, diameters: ArrayLike) -> None:
        """Warn for size ratios and flowing points' inertial numbers outside the ranges."""
        name = type(self).__name__
        _check_size_ratios(name, _diameters(diameters), self.size_range)
        _check_inertial(name, state, self.inertial_range)


@dataclass(frozen=True)
class TrewhelaPressure(_FittedRanges):
    """The shear-rate and pressure scaling of Trewhela, Ancey & Gray (2021, J. Fluid Mech.
    916 A55, eq. 4.9): for a bidisperse mixture the percolation velocities are
    w_l = f_sl phi_s and w_s = -f_sl phi_l with the segregation velocity magnitude

        f_sl = B rho* g gammadot dbar^2 / (C rho* g dbar + p) F(R, phi_l)      [m/s],
        F = (R - 1) + E phi_l (R - 1)^2,       R = d_l / d_s,

    dbar the local mean diameter [m], p the pressure [Pa], g the gravity normal to the
    surface (the state's). So S_ls = f_sl / gammadot. For n classes every pair (l larger,
    s smaller) is given the bidisperse form with phi_l the concentration of its larger class
    c_l and the mixture's dbar = sum_k c_k a_k (a generalisation, exact for n = 2):

        S_ls = B rho* g dbar^2 [(R - 1) + E c_l (R - 1)^2] / (C rho* g dbar + p),  S_sl = -S_ls.

    The law regularises the free surface itself: at p = 0, S_ls = B dbar F / C. At fixed
    pressure and composition it is a constant S, not eq. 2.3 (R - 1 where eq. 2.3 has ln R);
    the two agree to first order in R - 1 when E = 0 (B_2.3 = B rho* g dbar^2 /
    ((C rho* g dbar + p) a_s)).

    Parameters
    ----------
    density : float
        rho* [kg/m^3] > 0, the density scale of eq. 4.9 (required: the experiments were in
        an index-matched fluid, and whether a dry flow takes the grain density with B
        unchanged could not be checked against the paper's text; see docs/model.md).
    B, C, E : float
        0.3744, 0.2712, 2.0957 as reported for eq. 4.9 (two independent restatements; the
        paper's text was not reachable). B >= 0, C > 0, E >= 0.
    size_range : (float, float), optional
        Size ratios large/small to warn outside; none stated (no check) by default.
    inertial_range : (float, float), optional
        0.01..0.1: where Zhao et al. (2025) find this scaling holds in DEM.
    """

    density: float
    B: float = 0.3744
    C: float = 0.2712
    E: float = 2.0957
    size_range: tuple[float, float] | None = None
    inertial_range: tuple[float, float] | None = (0.01, 0.1)
    concentration_dependent: ClassVar[bool] = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "density", check.positive("density", self.density, "kg/m^3"))
        object.__setattr__(self, "B", check.nonnegative("B", self.B))
        object.__setattr__(self, "C", check.positive("C", self.C))
        object.__setattr__(self, "E", check.nonnegative("E", self.E))
        self._check_ranges()

    def _parts(self, state: LocalState | None, diameters: ArrayLike, c: ArrayLike | None
               ) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray]:
        """(a, c, dbar, p, sign, large, R - 1), c and the pair arrays broadcast over the
        points."""
        if state is None:
            raise ValueError("TrewhelaPressure needs the local state (pressure, gravity)")
        state.require("TrewhelaPressure", "pressure", "gravity")
        a = _diameters(diameters)
        c, shape = _concentrations(c, a.size, state, "TrewhelaPressure")
        c = np.broadcast_to(c, (a.size,) + shape)
        dbar = np.tensordot(a, c, axes=1)
        if np.any(dbar <= 0):
            raise ValueError("the local mean diameter sum_k c_k a_k must be > 0 at every point "
                             "(c is zero or negative somewhere)")
        p = np.broadcast_to(state.pressure, shape)
        large, ratio, sign = _pairs(a)
        extra = (1,) * len(shape)
        return (a, c, dbar, p, sign.reshape(sign.shape + extra), large,
                (ratio - 1.0).reshape(ratio.shape + extra))

    def s_matrix(self, state: LocalState | None, diameters: ArrayLike,
                 c: ArrayLike | None = None, *, warn: bool = True) -> NDArray:
        """S [m], shape (n, n) + the points' shape (the state's broadcast with ``c``'s,
        c of shape (n, ...)); ``diameters`` in metres."""
        a, c, dbar, p, sign, large, r1 = self._parts(state, diameters, c)
        if warn:
            self.check(state, a)
        rg = self.density * state.gravity                                  # rho* g [Pa/m]
        scale = self.B * rg * dbar**2 / (self.C * rg * dbar + p)
        return sign * scale * self._shape(c[large], r1)

    def _shape(self, c_large: NDArray, r1: NDArray) -> NDArray:
        """F = (R - 1) + E c_l (R - 1)^2 of every pair."""
        return r1 + self.E * c_large * r1**2

    def factored(self, state: LocalState | None, diameters: ArrayLike,
                 c: ArrayLike | None = None, *, warn: bool = True
                 ) -> tuple[TabulatedLaw, NDArray]:
        """S = b s0 for one composition ``c`` (n,) at every point (the fed layers pass the
        feed's, docs/model.md):

            s0_ls = B dbar F / C  (S at p = 0),     b = C rho* g dbar / (C rho* g dbar + p),

        dbar = sum_k c_k a_k. s0 is returned as a
        :class:`~fipy_seg.physics.percolation.TabulatedLaw` of the diameters, b with the
        state's shape (1 at the free surface, falling with the pressure). Exact for that
        composition: a field whose local composition differs from ``c`` is not represented.
        """
        if state is None:
            raise ValueError("TrewhelaPressure needs the local state (pressure, gravity)")
        state.require("TrewhelaPressure", "pressure", "gravity")
        a = _diameters(diameters)
        if c is None or np.shape(c) != (a.size,):
            raise ValueError(f"TrewhelaPressure.factored needs one composition c of shape "
                             f"({a.size},) for every point (S depends on c), got "
                             f"{None if c is None else np.shape(c)}")
        c = check.fractions("c", c, n=a.size)
        if warn:
            self.check(state, a)
        dbar = float(a @ c)
        large, ratio, sign = _pairs(a)
        r1 = ratio - 1.0
        s0 = sign * (self.B * dbar / self.C) * self._shape(c[large], r1)
        rg = self.density * state.gravity
        return TabulatedLaw(a, s0), self.C * rg * dbar / (self.C * rg * dbar + state.pressure)

    def s_matrix_derivative(self, state: LocalState | None, diameters: ArrayLike,
                            c: ArrayLike) -> NDArray:
        """dS_ij/dc_k [m], shape (n, n, n) + the points' shape (``[i, j, k]``):

            dS_ls/dc_k = B rho* g a_k dbar (C rho* g dbar + 2 p) / (C rho* g dbar + p)^2 F
                         + [k = l] B rho* g dbar^2 E (R - 1)^2 / (C rho* g dbar + p).
        """
        a, c, dbar, p, sign, large, r1 = self._parts(state, diameters, c)
        rg = self.density * state.gravity
        den = self.C * rg * dbar + p
        scale = self.B * rg * dbar**2 / den
        dscale = self.B * rg * dbar * (self.C * rg * dbar + 2.0 * p) / den**2     # / a_k
        f = self._shape(c[large], r1)
        n = a.size
        out = (sign * f)[:, :, None] * (a.reshape((1, 1, n) + (1,) * dbar.ndim) * dscale)
        onehot = (large[:, :, None] == np.arange(n)[None, None, :])
        out = out + (onehot.reshape(onehot.shape + (1,) * dbar.ndim)
                     * (sign * scale * self.E * r1**2)[:, :, None])
        return out


def _coefficients(name: str, value: Any, size: int) -> tuple[float, ...]:
    try:
        items = tuple(value)
    except TypeError:
        raise TypeError(f"{name} must be a tuple of {size} numbers, got {value!r}") from None
    if len(items) != size:
        raise ValueError(f"{name} must have {size} entries, got {len(items)}")
    return tuple(check.number(f"{name}[{k}]", v) for k, v in enumerate(items))


@dataclass(frozen=True)
class JingInertial(_FittedRanges):
    """Segregation force over drag, single-intruder limit, I-dependent drag.

    A grain of diameter a_i among grains of a_j < a_i (R = a_i/a_j >= 1) feels the net force
    (Jing, Ottino, Lueptow & Umbanhowar 2021, J. Fluid Mech. 925 A29)

        F_i = V_i [-f_g(R) dp/dz + f_k(R) (p/gammadot) d gammadot/dz] - m_i g cos(theta),
        f_g(R) = (1 - c1 e^{-R/R1}) (1 + c2 e^{-R/R2}),

    against a Stokes-like drag c_d pi eta a_i w with eta = mu(I) p / gammadot,
    mu(I) = mu_s + (mu_2 - mu_s) / (I_c/I + 1) and c_d = k1 - k2 e^{-k3 R} + s1 I R
    (the closure of Duan, Jing, Umbanhowar, Ottino & Lueptow). Then w_i = gammadot S_ij with

        S_ij = a_i^2 [f_g(R) (-dp/dz) - rho g cos(theta)] / (6 c_d mu(I) p)
             + a_i^2 f_k(R) (d gammadot/dz / gammadot) / (6 c_d mu(I)),     S_ji = -S_ij.

    The gravity part divides by p: it uses the state's regularised pressure (finite at the
    free surface for :meth:`LocalState.lithostatic`; a ``ValueError`` where it is 0 at a
    flowing point). Where gammadot = 0 the shear-gradient part is set to 0: the law's
    velocity tends to a finite a_i^2 f_k d gammadot/dz / (6 c_d mu_s) there, which
    w_p = gammadot S cannot carry. S is the single-intruder limit and does not depend on c:
    the concentration dependence of Duan et al. (2024, a tanh of c_s/c_l) and the small
    intruder's own velocity are not represented (one antisymmetric coefficient per pair).

    Parameters
    ----------
    kinematic : callable or float
        f_k(R), the shear-gradient coefficient, a function broadcasting over R >= 1 or a
        number. Required: its published fit could not be found (docs/model.md); 0 drops the
        term (exact where the shear is uniform).
    gravity_coefficients : (c1, R1, c2, R2)
        (1.43, 0.92, 3.55, 2.94).
    friction : (mu_s, mu_2, I_c)
        (0.364, 0.772, 0.434).
    drag : (k1, k2, k3, s1)
        (2.0, 7.0, 2.6, 0.57); c_d must be > 0 at R = 1.
    size_range : (float, float), optional
        Size ratios to warn outside; none stated (no check) by default.
    inertial_range : (float, float), optional
        0.01..0.1: where Zhao et al. (2025) find the scaling holds in DEM.
    """

    kinematic: Callable[[NDArray], NDArray] | float
    gravity_coefficients: tuple[float, float, float, float] = (1.43, 0.92, 3.55, 2.94)
    friction: tuple[float, float, float] = (0.364, 0.772, 0.434)
    drag: tuple[float, float, float, float] = (2.0, 7.0, 2.6, 0.57)
    size_range: tuple[float, float] | None = None
    inertial_range: tuple[float, float] | None = (0.01, 0.1)
    concentration_dependent: ClassVar[bool] = False

    def __post_init__(self) -> None:
        if not callable(self.kinematic):
            object.__setattr__(self, "kinematic", check.number("kinematic", self.kinematic))
        c1, r1, c2, r2 = _coefficients("gravity_coefficients", self.gravity_coefficients, 4)
        if r1 <= 0 or r2 <= 0:
            raise ValueError(f"gravity_coefficients R1 and R2 must be > 0, got {r1}, {r2}")
        mu_s, mu_2, i_c = _coefficients("friction", self.friction, 3)
        if not (0 < mu_s <= mu_2 and i_c > 0):
            raise ValueError(f"friction must satisfy 0 < mu_s <= mu_2 and I_c > 0, got "
                             f"{(mu_s, mu_2, i_c)}")
        k1, k2, k3, s1 = _coefficients("drag", self.drag, 4)
        if k3 < 0 or s1 < 0 or k1 - k2 * math.exp(-k3) <= 0:
            raise ValueError(f"drag must give c_d > 0 for R >= 1 (k3 >= 0, s1 >= 0, "
                             f"k1 - k2 exp(-k3) > 0), got {(k1, k2, k3, s1)}")
        object.__setattr__(self, "gravity_coefficients", (c1, r1, c2, r2))
        object.__setattr__(self, "friction", (mu_s, mu_2, i_c))
        object.__setattr__(self, "drag", (k1, k2, k3, s1))
        self._check_ranges()

    def f_g(self, ratio: ArrayLike) -> NDArray:
        """f_g(R) = (1 - c1 e^{-R/R1}) (1 + c2 e^{-R/R2})."""
        r = np.asarray(ratio, dtype=float)
        c1, r1, c2, r2 = self.gravity_coefficients
        return (1.0 - c1 * np.exp(-r / r1)) * (1.0 + c2 * np.exp(-r / r2))

    def f_k(self, ratio: ArrayLike) -> NDArray:
        """f_k(R), the coefficient given as ``kinematic``."""
        r = np.asarray(ratio, dtype=float)
        if callable(self.kinematic):
            out = np.broadcast_to(np.asarray(self.kinematic(r), dtype=float), r.shape)
            if not np.all(np.isfinite(out)):
                raise ValueError("kinematic(R) returned non-finite values")
            return out
        return np.full(r.shape, float(self.kinematic))

    def mu(self, inertial: ArrayLike) -> NDArray:
        """mu(I) = mu_s + (mu_2 - mu_s) / (I_c/I + 1), mu_s at I = 0."""
        i = np.asarray(inertial, dtype=float)
        mu_s, mu_2, i_c = self.friction
        return mu_s + (mu_2 - mu_s) * i / (i_c + i)

    def drag_coefficient(self, ratio: ArrayLike, inertial: ArrayLike) -> NDArray:
        """c_d(R, I) = k1 - k2 e^{-k3 R} + s1 I R (R >= 1)."""
        r = np.asarray(ratio, dtype=float)
        k1, k2, k3, s1 = self.drag
        return k1 - k2 * np.exp(-k3 * r) + s1 * np.asarray(inertial, dtype=float) * r

    def s_matrix(self, state: LocalState | None, diameters: ArrayLike,
                 c: ArrayLike | None = None, *, warn: bool = True) -> NDArray:
        """S [m], shape (n, n) + the state's shape; ``diameters`` in metres, ``c`` unused."""
        if state is None:
            raise ValueError("JingInertial needs the local state")
        needed = ["pressure", "pressure_gradient", "inertial_number", "density", "gravity"]
        if callable(self.kinematic) or self.kinematic != 0:
            needed.append("shear_rate_gradient")
        state.require("JingInertial", *needed)
        a = _diameters(diameters)
        if warn:
            self.check(state, a)
        gd = state.shear_rate
        p = state.regularised_pressure
        flowing = gd > 0
        if np.any(flowing & (p <= 0)):
            raise ValueError("JingInertial is undefined at zero pressure (the free surface) "
                             "where the layer flows: give the state a surface_pressure > 0 "
                             "(LocalState.lithostatic does)")
        large, ratio, sign = _pairs(a)
        extra = (1,) * gd.ndim
        r = ratio.reshape(ratio.shape + extra)
        al2 = (a[large] ** 2).reshape(ratio.shape + extra)
        denom = 6.0 * self.drag_coefficient(r, state.inertial_number) * self.mu(
            state.inertial_number)
        force = (self.f_g(r) * -state.pressure_gradient - state.density * state.gravity)
        gravity_part = np.divide(al2 * force, denom * p, out=np.zeros(denom.shape),
                                 where=np.broadcast_to(p > 0, denom.shape))
        s = gravity_part
        if callable(self.kinematic) or self.kinematic != 0:
            relative = np.divide(state.shear_rate_gradient, gd, out=np.zeros(gd.shape),
                                 where=flowing)
            s = s + al2 * self.f_k(r) * relative / denom
        return sign.reshape(sign.shape + extra) * s

    def factored(self, state: LocalState | None, diameters: ArrayLike,
                 c: ArrayLike | None = None, *, warn: bool = True
                 ) -> tuple[PercolationLaw, NDArray | None]:
        """Not available: the drag c_d(R, I) couples the size ratio and the inertial number,
        so S is not one size-only law times a factor per point (``ValueError``)."""
        raise ValueError("JingInertial cannot be written as a size-only law times a factor "
                         "per point (its drag c_d couples the size ratio and the inertial "
                         "number), which is the form the heap's and the cone's scheme takes; "
                         "use its s_matrix pointwise, or ConstantB, TabulatedB, "
                         "TrewhelaPressure or SizeLaw there")


class TabulatedB(Immutable):
    """S_ij = B(I) min(a_i, a_j) ln(a_i/a_j): eq. 2.3 with B a measured function of the
    local inertial number, interpolated in a table (I_k, B_k), e.g. the DEM loop's
    calibrations at several flow rates (docs/dem.md: B = 0.091, 0.063, 0.039 at
    I = 0.26, 0.41, 0.66).

    Outside the table B is clamped to its end values, with a
    :class:`~fipy_seg.physics.percolation.PercolationWarning` counting the flowing points
    concerned (a layer always reaches I beyond a table near its free surface and its base, so
    refusing would refuse every geometry).

    Parameters
    ----------
    inertial_numbers : array_like, shape (m,)
        I_k, strictly increasing, >= 0 (> 0 for ``"loglog"``), m >= 2.
    B : array_like, shape (m,)
        B_k >= 0 (> 0 for ``"loglog"``).
    interpolation : {"loglog", "linear"}
        Piecewise linear in (ln I, ln B), a power law between entries (the DEM's
        B ~ I^-0.9), or in (I, B).
    """

    concentration_dependent: ClassVar[bool] = False

    def __init__(self, inertial_numbers: ArrayLike, B: ArrayLike, *,
                 interpolation: str = "loglog") -> None:
        i = check.real_array("inertial_numbers", inertial_numbers, ndim=1)
        b = check.real_array("B", B, ndim=1)
        if i.size < 2 or b.size != i.size:
            raise ValueError(f"inertial_numbers and B need the same length >= 2, got {i.size} "
                             f"and {b.size}")
        if np.any(np.diff(i) <= 0):
            raise ValueError(f"inertial_numbers must be strictly increasing, got {i.tolist()}")
        self.interpolation = check.choice("interpolation", interpolation, ("loglog", "linear"))
        positive = self.interpolation == "loglog"
        if np.any(i < 0) or (positive and np.any(i <= 0)):
            raise ValueError(f"inertial_numbers must be {'> 0' if positive else '>= 0'} for "
                             f"{interpolation!r} interpolation, got {i.tolist()}")
        if np.any(b < 0) or (positive and np.any(b <= 0)):
            raise ValueError(f"B must be {'> 0' if positive else '>= 0'} for "
                             f"{interpolation!r} interpolation, got {b.tolist()}")
        self.inertial_numbers = _readonly(i)
        self.B = _readonly(b)
        self._freeze()

    def __repr__(self) -> str:
        return (f"TabulatedB(inertial_numbers={self.inertial_numbers.tolist()}, "
                f"B={self.B.tolist()}, interpolation={self.interpolation!r})")

    @property
    def fit_range(self) -> FitRange:
        return FitRange(FIT_RANGE, (float(self.inertial_numbers[0]),
                                    float(self.inertial_numbers[-1])))

    def value(self, inertial: ArrayLike) -> NDArray:
        """B(I), clamped to the table's ends (no warning here; see :meth:`check`)."""
        i = np.clip(np.asarray(inertial, dtype=float), self.inertial_numbers[0],
                    self.inertial_numbers[-1])
        if self.interpolation == "linear":
            return np.interp(i, self.inertial_numbers, self.B)
        return np.exp(np.interp(np.log(i), np.log(self.inertial_numbers), np.log(self.B)))

    def check(self, state: LocalState | None, diameters: ArrayLike) -> None:
        """Warn for size ratios outside 1/3..3 and flowing points outside the table."""
        check_fit_range(_diameters(diameters))
        lo, hi = self.fit_range.inertial_number
        if state is not None and state.inertial_number is not None:
            inertial = state.inertial_number[state.shear_rate > 0]
            out = (inertial < lo) | (inertial > hi)
            if np.any(out):
                warnings.warn(f"TabulatedB: {int(out.sum())} of {inertial.size} flowing points "
                              f"have an inertial number outside the table {lo:.3g}..{hi:.3g} "
                              f"(found {inertial.min():.3g}..{inertial.max():.3g}); B is "
                              f"clamped to the table's end values there", PercolationWarning,
                              stacklevel=2)

    def factored(self, state: LocalState | None, diameters: ArrayLike,
                 c: ArrayLike | None = None, *, warn: bool = True
                 ) -> tuple[LogRatioLaw, NDArray]:
        """(eq. 2.3 with B = 1, B(I) with the state's shape); ``c`` unused."""
        if state is None:
            raise ValueError("TabulatedB needs the local state (its inertial number)")
        state.require("TabulatedB", "inertial_number")
        if warn:
            self.check(state, diameters)
        return LogRatioLaw(1.0), self.value(state.inertial_number)

    def s_matrix(self, state: LocalState | None, diameters: ArrayLike,
                 c: ArrayLike | None = None, *, warn: bool = True) -> NDArray:
        """S [the diameters' unit], shape (n, n) + the state's shape; ``c`` unused."""
        law, b = self.factored(state, diameters, warn=warn)
        return _everywhere(law, diameters, state) * b


# ---------------------------------------------------------------------------------------------
# What a problem holds, and what a scheme calls


def as_segregation(closure: SegregationClosure | PercolationLaw | float | None = None
                   ) -> SegregationClosure:
    """A segregation closure from a user's choice: None -> :class:`ConstantB` (B = 0.26), a
    number -> ``ConstantB(B)``, a :class:`~fipy_seg.physics.percolation.LogRatioLaw` -> the
    same B, any other size-only law (a callable S(a_i, a_j)) -> :class:`SizeLaw`; a closure
    (anything with ``s_matrix`` and ``check``) passes through."""
    if closure is None:
        return ConstantB()
    if check.is_number(closure):
        return ConstantB(float(closure))
    if isinstance(closure, LogRatioLaw):
        return ConstantB(closure.B)
    if hasattr(closure, "s_matrix") and hasattr(closure, "check"):
        return closure
    if callable(closure):
        return SizeLaw(closure)
    raise TypeError(f"segregation must be a closure, a percolation law S(a_i, a_j), a number "
                    f"B or None, got {type(closure).__name__}")


def as_diffusion(closure: DiffusionClosure | float) -> DiffusionClosure:
    """A diffusion closure: a number -> :class:`ConstantDiffusion`; a closure (anything with
    ``value`` and ``derivative``) passes through."""
    if check.is_number(closure):
        return ConstantDiffusion(float(closure))
    if hasattr(closure, "value") and hasattr(closure, "derivative"):
        return closure
    raise TypeError(f"diffusion must be a closure or a number D [m^2/s], got "
                    f"{type(closure).__name__}")


@dataclass(frozen=True)
class Closures:
    """The closures of one problem, in one place: its segregation and diffusion laws.

    Parameters
    ----------
    diffusion : DiffusionClosure or float
        A closure, or a constant D [m^2/s].
    segregation : SegregationClosure, LogRatioLaw, float or None
        See :func:`as_segregation`; eq. 2.3 with B = 0.26 by default.
    """

    diffusion: DiffusionClosure | float
    segregation: SegregationClosure | PercolationLaw | float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "diffusion", as_diffusion(self.diffusion))
        object.__setattr__(self, "segregation", as_segregation(self.segregation))


def percolation_velocities(closure: SegregationClosure, state: LocalState,
                           diameters: ArrayLike, c: ArrayLike, *,
                           warn: bool = True) -> NDArray:
    """w_p,i = gammadot sum_j S_ij c_j [m/s], shape of ``c`` broadcast with the state's
    points; positive towards the free surface. sum_i w_p,i c_i = 0 (S antisymmetric)."""
    c = check.real_array("c", c)
    s = closure.s_matrix(state, diameters, c, warn=warn)
    return np.einsum("ij...,j...->i...", s, c) * state.shear_rate
