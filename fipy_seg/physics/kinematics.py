"""Mean-flow kinematics of each geometry: velocity and shear rate, in plain numpy.

Chute (paper section 3.1), dimensionless depth zeta = z/delta in [-1, 0]:

* linear:  u/u_s = 1 + zeta,               gammadot/gammadot_m = 1
* bagnold: u/u_s = 1 - (-zeta)^(3/2),      gammadot/gammadot_m = (3/2) sqrt(-zeta)

u_s is the surface velocity and gammadot_m = u_s/delta the depth-averaged shear rate, which
is the shear rate in Gamma = d0 gammadot_m delta / D for both profiles.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fipy_seg.base import checks as check

GRAIN_DENSITY = 2500.0
"""Material density of the glass beads of the paper's experiments [kg/m^3]."""

SOLID_FRACTION = 0.6
"""Packing fraction of their flowing layer (with :data:`GRAIN_DENSITY`, the bulk density
1500 kg/m^3 of the feed rate q = mdot / (rho_b T))."""


@dataclass(frozen=True)
class ChuteProfile:
    """A chute velocity profile in dimensionless form.

    Attributes
    ----------
    name : str
    velocity : callable
        u(zeta)/u_s, zeta = z/delta in [-1, 0].
    shear : callable
        gammadot(zeta) / (u_s/delta); integrates to 1 over the depth.
    """

    name: str
    velocity: Callable[[NDArray], NDArray]
    shear: Callable[[NDArray], NDArray]


CHUTE_PROFILES = {
    "linear": ChuteProfile("linear", lambda z: 1.0 + np.asarray(z, float),
                           lambda z: np.ones_like(np.asarray(z, float))),
    "bagnold": ChuteProfile("bagnold", lambda z: 1.0 - np.abs(np.asarray(z, float)) ** 1.5,
                            lambda z: 1.5 * np.sqrt(np.abs(np.asarray(z, float)))),
}


def chute_profile(profile: str | ChuteProfile) -> ChuteProfile:
    """Look up a chute profile by name ("linear" or "bagnold") or pass one through."""
    if isinstance(profile, ChuteProfile):
        return profile
    if profile not in CHUTE_PROFILES:
        raise ValueError(f"profile must be one of {sorted(CHUTE_PROFILES)}, got {profile!r}")
    return CHUTE_PROFILES[profile]


def gamma_number(d0: float, shear_rate: float, depth: float, diffusivity: float) -> float:
    """Gamma = d0 gammadot delta / D (paper eq. 3.6), from SI inputs.

    Parameters
    ----------
    d0 : float
        Reference diameter [m] (the median d50 of a log-normal distribution).
    shear_rate : float
        Depth-averaged shear rate u_s/delta [1/s].
    depth : float
        Flowing depth delta [m].
    diffusivity : float
        Diffusion coefficient D [m^2/s].
    """
    for name, v, unit in (("d0", d0, "m"), ("shear_rate", shear_rate, "1/s"),
                          ("depth", depth, "m"), ("diffusivity", diffusivity, "m^2/s")):
        check.positive(name, v, unit)
    return d0 * shear_rate * depth / diffusivity


def _layer_checks(flow: tuple[str, float], length: tuple[str, float], delta: float,
                  k: float) -> None:
    """The flow (q or Q) may be 0 (an interrupted feed: the layer stands still); the
    lengths and k must be positive."""
    check.nonnegative(*flow)
    for name, v in (length, ("delta", delta), ("k", k)):
        check.positive(name, v)


def heap_stream_function(x: NDArray, z: NDArray, q: float, L: float, delta: float,
                         k: float = 2.3) -> NDArray:
    """Stream function psi [m^2/s] of the bounded-heap flowing layer (frame rising with the heap).

    psi = q [(1 - x/L) e^{k z/delta} + x/L] / (1 - e^{-k}), so that u = dpsi/dz and
    w = -dpsi/dx reproduce (docs/model.md; Fan et al. 2014)

        u = k q / (delta (1 - e^{-k})) (1 - x/L) e^{k z/delta},
        w = (q/L) (e^{k z/delta} - 1) / (1 - e^{-k}).

    Differences of psi between the ends of a face give its exact integrated flux, so a
    velocity field built from them is divergence-free cell by cell.
    """
    _layer_checks(("q", q), ("L", L), delta, k)
    x = np.asarray(x, dtype=float)
    e = np.exp(k * np.asarray(z, dtype=float) / delta)
    return q * ((1.0 - x / L) * e + x / L) / -np.expm1(-k)


def heap_velocity(x: NDArray, z: NDArray, q: float, L: float, delta: float,
                  k: float = 2.3) -> tuple[NDArray, NDArray]:
    """Point velocities (u, w) [m/s] of the heap flowing layer; see :func:`heap_stream_function`."""
    _layer_checks(("q", q), ("L", L), delta, k)
    e = np.exp(k * np.asarray(z, dtype=float) / delta)
    u = k * q / (delta * -np.expm1(-k)) * (1.0 - np.asarray(x, dtype=float) / L) * e
    w = (q / L) * (e - 1.0) / -np.expm1(-k)
    return u, w


def heap_shear_rate(x: NDArray, z: NDArray, q: float, L: float, delta: float,
                    k: float = 2.3) -> NDArray:
    """gammadot = du/dz = (k/delta) u [1/s]."""
    return (k / delta) * heap_velocity(x, z, q, L, delta, k)[0]


def heap_feed_rate(mdot: float, gap: float,
                   bulk_density: float = SOLID_FRACTION * GRAIN_DENSITY) -> float:
    """q = mdot / (rho_b T) [m^2/s] from a mass feed rate mdot [kg/s], the gap T [m] and the
    bulk density rho_b [kg/m^3] (default 0.6 x 2500, glass at packing fraction 0.6)."""
    for name, v, unit in (("mdot", mdot, "kg/s"), ("gap", gap, "m"),
                          ("bulk_density", bulk_density, "kg/m^3")):
        check.positive(name, v, unit)
    return mdot / (bulk_density * gap)


def cone_stream_function(r: NDArray, z: NDArray, Q: float, R: float, delta: float,
                         k: float = 2.3) -> NDArray:
    """Stokes stream function of the conical-heap flowing layer, per radian [m^3/s/rad].

    Psi = Q [(1 - r^2/R^2) e^{k z/delta} + r^2/R^2] / (2 pi (1 - e^{-k})): differences between
    the ends of a face give its volumetric flux per radian, for (docs/model.md, derived)

        q(r) = Q (1 - r^2/R^2) / (2 pi r),   u = k q(r) / (delta (1 - e^{-k})) e^{k z/delta},
        w = (Q / (pi R^2)) (e^{k z/delta} - 1) / (1 - e^{-k}),

    which satisfy (1/r) d(r u)/dr + dw/dz = 0.
    """
    _layer_checks(("Q", Q), ("R", R), delta, k)
    r2 = (np.asarray(r, dtype=float) / R) ** 2
    e = np.exp(k * np.asarray(z, dtype=float) / delta)
    return Q * ((1.0 - r2) * e + r2) / (2.0 * np.pi * -np.expm1(-k))


def cone_velocity(r: NDArray, z: NDArray, Q: float, R: float, delta: float,
                  k: float = 2.3) -> tuple[NDArray, NDArray]:
    """Point velocities (u, w) [m/s] of the conical-heap flowing layer (r > 0)."""
    _layer_checks(("Q", Q), ("R", R), delta, k)
    r = np.asarray(r, dtype=float)
    e = np.exp(k * np.asarray(z, dtype=float) / delta)
    q = Q * (1.0 - (r / R) ** 2) / (2.0 * np.pi * r)
    u = k * q / (delta * -np.expm1(-k)) * e
    w = Q / (np.pi * R**2) * (e - 1.0) / -np.expm1(-k)
    return u, w


def cone_shear_rate(r: NDArray, z: NDArray, Q: float, R: float, delta: float,
                    k: float = 2.3) -> NDArray:
    """gammadot = du/dz = (k/delta) u [1/s]."""
    return (k / delta) * cone_velocity(r, z, Q, R, delta, k)[0]
