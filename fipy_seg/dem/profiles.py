"""Depth profiles of a DEM chute: concentrations, packing, velocity, shear, diffusion, drift.

Over an averaging window of frames (:class:`~fipy_seg.dem.frames.Frames`), in horizontal
slabs of thickness ``dz`` across the bed:

* c_i(z), phi(z): the volume of every sphere inside every slab is exact (a sphere of radius
  R centred at z_c holds pi (R^2 u - u^3/3) below z_c + u), so the class volumes in a slab
  divided by their sum are the volume concentrations, divided by the slab volume the
  packing fraction;
* u(z): the volume-weighted mean downslope velocity; gammadot(z) = du/dz (central
  differences);
* drift w_i(z): the volume-weighted mean bed-normal velocity of class i, minus the
  mixture's w(z);
* D(z): from the mean-square bed-normal displacement of the grains that start in a slab,
  D = <(dz - <dz>)^2> / (2 tau), taken as the median over lags in a plateau (0.04-0.2 s by
  default);
* steadiness: the window cut into quarters; the mean flow speed and each class's mean height
  must not drift between the first and the last quarter by more than their tolerances.

The flowing layer runs from where the packing fraction of the flowing grains first reaches
half its bulk value above the frozen base to where it falls to half of it at the free
surface; its depth is delta.

Plain numpy: this module never imports FiPy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fipy_seg.base import checks as check
from fipy_seg.dem.deck import ChuteSetup
from fipy_seg.dem.frames import Frames

LAGS = (0.04, 0.2)
"""Range of lags [s] over which the mean-square displacement gives D."""

STEADY_SPEED = 0.05
"""Largest relative change of the mean flow speed across a window that counts as steady."""

STEADY_HEIGHT = 0.03
"""Largest change of a class's mean height across a window, relative to the flow depth."""


@dataclass
class Profiles:
    """Window-averaged profiles of a DEM chute, on slab centres ``z``.

    Attributes
    ----------
    z : ndarray (nz,)
        Slab centres [m] above the floor of the box.
    dz : float
        Slab thickness [m].
    c : ndarray (n, nz)
        Volume concentration of each class (NaN where the slab holds no flowing grain).
    phi : ndarray (nz,)
        Packing fraction of the flowing grains.
    u : ndarray (nz,)
        Mean downslope velocity [m/s].
    gammadot : ndarray (nz,)
        Shear rate du/dz [1/s].
    D : ndarray (nz,)
        Bed-normal diffusion coefficient [m^2/s] (NaN where too few grains).
    drift : ndarray (n, nz)
        Bed-normal velocity of each class relative to the mixture [m/s].
    w : ndarray (nz,)
        Bed-normal velocity of the mixture [m/s].
    bottom, top : float
        Base and free surface of the flowing layer [m].
    window : (float, float)
        Averaging window [s of flow].
    frames : int
    blocks : list of Profiles
        The same profiles over sub-windows (for uncertainties).
    steadiness : dict
        What the steadiness test measured and whether it passed.
    """

    z: NDArray
    dz: float
    c: NDArray
    phi: NDArray
    u: NDArray
    gammadot: NDArray
    D: NDArray
    drift: NDArray
    w: NDArray
    bottom: float
    top: float
    window: tuple[float, float]
    frames: int
    blocks: list["Profiles"] = field(default_factory=list)
    steadiness: dict[str, Any] = field(default_factory=dict)

    @property
    def delta(self) -> float:
        """Depth of the flowing layer [m]."""
        return self.top - self.bottom

    @property
    def inside(self) -> NDArray:
        """Slabs whose centres lie inside the flowing layer."""
        return (self.z > self.bottom) & (self.z < self.top)

    @property
    def zeta(self) -> NDArray:
        """z/delta measured from the free surface: -1 at the base, 0 at the surface."""
        return (self.z - self.top) / self.delta

    def mean_diameter(self, diameters: NDArray) -> NDArray:
        """Volume-weighted mean diameter in every slab [m]."""
        return np.asarray(diameters) @ np.nan_to_num(self.c)

    def grain_density(self, density: float | NDArray) -> NDArray:
        """rho_s(z) [kg/m^3] in every slab: ``density`` itself, or for one density per
        class (n,) the local mean sum_i rho_i c_i (the mixture's mean density where a slab
        holds no grains)."""
        rho = np.asarray(density, dtype=float)
        if rho.ndim == 0:
            return np.full(self.z.shape, float(rho))
        c = np.nan_to_num(self.c)
        total = c.sum(axis=0)
        mean = float(rho @ c.sum(axis=1) / total.sum())
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(total > 0, (rho @ c) / total, mean)

    def pressure(self, density: float | NDArray, angle: float,
                 gravity: float = 9.81) -> NDArray:
        """Lithostatic pressure p(z) = g cos(angle) int_z^inf rho_s phi dz' [Pa] at the slab
        centres: the weight, per unit bed area, of every grain above the centre (the
        measured packing fraction integrated from the top of the bed, half of the slab's
        own). ``density``: rho_s [kg/m^3], or one per class (:meth:`grain_density`: a
        mixture that differs in density weighs what its local composition weighs);
        ``angle`` [degrees]. The grains above the free surface ``top`` count: their weight
        is borne by the layer below them. Sidewall friction, which carries part of the
        weight in a walled chute, is neglected."""
        weight = self.grain_density(density) * np.nan_to_num(self.phi)
        weight *= gravity * np.cos(np.radians(angle)) * self.dz
        return np.cumsum(weight[::-1])[::-1] - 0.5 * weight

    def inertial_number(self, diameters: NDArray, density: float | NDArray, angle: float,
                        mean_diameter: NDArray | float | None = None) -> NDArray:
        """I(z) = |gammadot| dbar / sqrt(p / rho_s), the ratio of the time a grain takes to
        fall into a gap under the pressure p (:meth:`pressure`) to the shear time; dbar the
        local mean diameter [m] unless ``mean_diameter`` is given; ``density`` as for
        :meth:`pressure`. Dense flows have I below
        about 0.1; the heaps the percolation law was fitted on, I of order 0.01-0.1."""
        dbar = self.mean_diameter(diameters) if mean_diameter is None else mean_diameter
        p = np.maximum(self.pressure(density, angle), 1e-12)       # 0 only above the bed
        return np.abs(self.gammadot) * dbar / np.sqrt(p / self.grain_density(density))

    def shear_coefficient(self, diameters: NDArray,
                          mean_diameter: NDArray | float | None = None) -> NDArray:
        """C(z) = D / (|gammadot| dbar^2), the prefactor of the diffusion closure
        D = C gammadot dbar^2 slab by slab; dbar the local mean diameter [m] unless
        ``mean_diameter`` is given (NaN where D is not measured or nothing shears)."""
        dbar = self.mean_diameter(diameters) if mean_diameter is None else mean_diameter
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.gammadot != 0, self.D / (np.abs(self.gammadot) * dbar**2),
                            np.nan)

    @classmethod
    def from_arrays(cls, data: Any, frames: int = 0) -> "Profiles":
        """Profiles back from :meth:`arrays` (a loaded ``profiles.npz``), without the
        sub-window blocks (fits from them have no error bars)."""
        z = np.asarray(data["z"], float)
        bottom, top = (float(v) for v in data["layer"])
        return cls(z=z, dz=float(z[1] - z[0]), c=np.asarray(data["c"], float),
                   phi=np.asarray(data["phi"], float), u=np.asarray(data["u"], float),
                   gammadot=np.asarray(data["gammadot"], float),
                   D=np.asarray(data["D"], float), drift=np.asarray(data["drift"], float),
                   w=np.asarray(data["w"], float), bottom=bottom, top=top,
                   window=tuple(float(v) for v in data["window"]), frames=frames)

    def arrays(self) -> dict[str, NDArray]:
        """The profiles as named arrays (for ``profiles.npz``)."""
        return {"z": self.z, "c": self.c, "phi": self.phi, "u": self.u,
                "gammadot": self.gammadot, "D": self.D, "drift": self.drift, "w": self.w,
                "zeta": self.zeta, "layer": np.array([self.bottom, self.top]),
                "window": np.array(self.window)}


def sphere_volume_below(z_edges: NDArray, centres: NDArray, radii: NDArray) -> NDArray:
    """Volume of each sphere below each height (grains, edges): pi (R^2 u - u^3/3) + 2/3 pi
    R^3 with u = clip(z - z_c, -R, R)."""
    u = np.clip(z_edges[None, :] - centres[:, None], -radii[:, None], radii[:, None])
    r2 = (radii**2)[:, None]
    return np.pi * (r2 * u - u**3 / 3.0) + (2.0 / 3.0) * np.pi * (radii**3)[:, None]


def _slab_sums(frames: Frames, radii: NDArray, edges: NDArray, n: int):
    """Per class and slab, summed over frames: volume, volume x vx, volume x vz.

    Each grain overlaps at most ceil(2 R / dz) + 1 slabs from the one holding its bottom, so
    the exact slice volumes are computed on that stencil only and binned.
    """
    nz = edges.size - 1
    dz = float(edges[1] - edges[0])
    reach = int(np.ceil(2 * radii.max() / dz)) + 1
    offsets = np.arange(reach)
    r = radii[:, None]
    sums = np.zeros((3, n * nz))
    for k in range(frames.count):
        z = frames.z[k].astype(float)[:, None]
        first = np.floor((z - r) / dz).astype(int)
        slab = first + offsets                                         # (grains, reach)
        lo = np.clip(slab * dz - z, -r, r)
        hi = np.clip((slab + 1) * dz - z, -r, r)
        vol = np.pi * (r**2 * (hi - lo) - (hi**3 - lo**3) / 3.0)
        ok = (slab >= 0) & (slab < nz)
        index = (frames.types[:, None] * nz + slab)[ok]
        v = vol[ok]
        vx = np.broadcast_to(frames.vx[k][:, None], vol.shape)[ok]
        vz = np.broadcast_to(frames.vz[k][:, None], vol.shape)[ok]
        for row, weight in enumerate((v, v * vx, v * vz)):
            sums[row] += np.bincount(index, weights=weight, minlength=n * nz)
    vol, vvx, vvz = sums.reshape(3, n, nz)
    return vol, vvx, vvz


def _diffusion(frames: Frames, edges: NDArray, lags: tuple[float, float]) -> NDArray:
    """D(z) per slab from the mean-square bed-normal displacement (NaN with < 20 grains)."""
    nz = edges.size - 1
    if frames.count < 2:
        return np.full(nz, np.nan)
    dt = float(np.median(np.diff(frames.time)))
    steps = [s for s in range(1, frames.count) if lags[0] <= s * dt <= lags[1] + 1e-9]
    if not steps:
        return np.full(nz, np.nan)
    estimates = []
    for s in steps:
        start = frames.z[:-s].astype(float)
        disp = frames.z[s:].astype(float) - start
        slab = np.clip(np.searchsorted(edges, start) - 1, -1, nz)
        num = np.zeros(nz)
        sq = np.zeros(nz)
        tot = np.zeros(nz)
        ok = (slab >= 0) & (slab < nz)
        np.add.at(num, slab[ok], 1.0)
        np.add.at(tot, slab[ok], disp[ok])
        np.add.at(sq, slab[ok], disp[ok] ** 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = tot / num
            var = sq / num - mean**2
        estimates.append(np.where(num >= 20, var / (2 * s * dt), np.nan))
    estimates = np.array(estimates)
    finite = np.isfinite(estimates)
    out = np.full(nz, np.nan)
    has = finite.any(axis=0)
    out[has] = [np.median(col[ok]) for col, ok in zip(estimates[:, has].T, finite[:, has].T)]
    return out


def _layer(phi: NDArray, z: NDArray) -> tuple[float, float]:
    """Base and surface of the flowing layer: where phi crosses half its bulk value."""
    bulk = float(np.median(phi[phi > 0.5 * phi.max()]))
    half = 0.5 * bulk
    above = np.nonzero(phi >= half)[0]
    lo, hi = above[0], above[-1]

    def cross(k0: int, k1: int) -> float:
        return float(np.interp(half, sorted([phi[k0], phi[k1]]),
                               [z[k0], z[k1]] if phi[k0] < phi[k1] else [z[k1], z[k0]]))

    bottom = cross(lo - 1, lo) if lo > 0 else float(z[0])
    top = cross(hi, hi + 1) if hi + 1 < z.size else float(z[-1])
    return bottom, top


def _profiles(frames: Frames, setup: ChuteSetup, edges: NDArray, lags) -> Profiles:
    n = setup.n
    radii = setup.classes.diameters[frames.types] / 2
    vol, vvx, vvz = _slab_sums(frames, radii, edges, n)
    dz = float(edges[1] - edges[0])
    total = vol.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = vol / total
        u = vvx.sum(axis=0) / total
        w = vvz.sum(axis=0) / total
        drift = vvz / vol - w
    phi = total / (setup.box[0] * setup.box[1] * dz * frames.count)
    z = 0.5 * (edges[1:] + edges[:-1])
    gammadot = np.gradient(u, z)
    bottom, top = _layer(phi, z)
    return Profiles(z=z, dz=dz, c=c, phi=phi, u=u, gammadot=gammadot,
                    D=_diffusion(frames, edges, lags), drift=drift, w=w, bottom=bottom,
                    top=top, window=(float(frames.time[0]), float(frames.time[-1])),
                    frames=frames.count)


def measure(frames: Frames, setup: ChuteSetup, window: tuple[float, float],
            dz: float | None = None, blocks: int = 4, lags: tuple[float, float] = LAGS
            ) -> Profiles:
    """Profiles over ``window`` = (start, end) [s of flow], in slabs ``dz`` thick (default:
    a third of the smallest diameter), with ``blocks`` sub-window profiles and the
    steadiness test.

    ``ValueError`` if the window holds fewer than 2 frames per block or lies outside the run.
    """
    t0 = check.nonnegative("window[0]", window[0], "s")
    t1 = check.positive("window[1]", window[1], "s")
    if not t1 > t0:
        raise ValueError(f"window must be (start, end) with end > start, got {window}")
    if t1 > frames.time[-1] + 1e-9:
        raise ValueError(f"window ends at {t1:g} s but the run holds frames to "
                         f"{frames.time[-1]:g} s")
    blocks = check.integer("blocks", blocks, 1)
    part = frames.window(t0, t1)
    if part.count < 2 * blocks:
        raise ValueError(f"the window {window} holds {part.count} frames; need at least "
                         f"{2 * blocks}")
    d_min = float(setup.classes.diameters.min())
    dz = check.positive("dz", dz, "m") if dz is not None else d_min / 3
    height = float(np.nanmax(part.z)) + setup.classes.diameters.max()
    edges = np.arange(0.0, height + dz, dz)
    whole = _profiles(part, setup, edges, lags)
    cut = np.array_split(np.arange(part.count), blocks)
    whole.blocks = [_profiles(part.select(np.isin(np.arange(part.count), idx)), setup, edges,
                              lags) for idx in cut]
    whole.steadiness = steadiness(whole, setup.classes.diameters)
    return whole


def steadiness(profiles: Profiles, diameters: NDArray) -> dict[str, Any]:
    """Whether the flow and the segregation were steady over the window: the change of the
    depth-averaged speed, and of each class's mean height, between the first and last
    block."""
    first, last = profiles.blocks[0], profiles.blocks[-1]
    inside = profiles.inside

    def speed(p: Profiles) -> float:
        return float(np.nanmean(p.u[inside]))

    def heights(p: Profiles) -> NDArray:
        weight = np.nan_to_num(p.c[:, inside]) * p.phi[inside]
        return (weight @ profiles.z[inside]) / weight.sum(axis=1)

    speed_change = abs(speed(last) - speed(first)) / abs(speed(profiles))
    height_change = float(np.abs(heights(last) - heights(first)).max() / profiles.delta)
    return {"speed_change": speed_change, "height_change": height_change,
            "speed_tolerance": STEADY_SPEED, "height_tolerance": STEADY_HEIGHT,
            "steady": bool(speed_change <= STEADY_SPEED and height_change <= STEADY_HEIGHT)}
