"""Results of a solve: fields, coordinates, size classes, parameters and diagnostics."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fipy_seg.sizes import SizeClasses


def mixture_diagnostics(phi: NDArray) -> dict[str, float]:
    """Invariants of a concentration field, shape (n, ...): max |sum_i c_i - 1| and min, max c."""
    return {
        "max_sum_error": float(np.abs(phi.sum(axis=0) - 1.0).max()),
        "min_concentration": float(phi.min()),
        "max_concentration": float(phi.max()),
    }


def _versions() -> dict[str, str]:
    """fipy_seg, FiPy and its solver suite, numpy, scipy."""
    import scipy

    import fipy_seg
    from fipy_seg.suite import fp, solver_suite

    return {"fipy_seg": fipy_seg.__version__, "fipy": str(fp.__version__),
            "solver_suite": solver_suite(), "numpy": np.__version__,
            "scipy": scipy.__version__}


@dataclass(kw_only=True)
class Result:
    """What every result carries besides its fields (see :class:`ChuteResult`,
    :class:`HeapResult`): inputs, diagnostics, versions, any saved history and the S matrix.
    Construct results with keywords."""

    classes: SizeClasses
    phi: NDArray
    parameters: dict[str, Any]
    diagnostics: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=_versions)
    history: NDArray | None = None
    history_axis: NDArray | None = None
    s: NDArray | None = None


@dataclass(kw_only=True)
class ChuteResult(Result):
    """A chute concentration profile.

    Attributes
    ----------
    z : ndarray (cells,)
        Cell centres, z/delta, from -1 (base) to 0 (free surface).
    phi : ndarray (n, cells)
        Volume fraction of each class; every column sums to 1.
    classes : SizeClasses
        Diameters (a/d0) and overall fractions f_i.
    parameters : dict
        Gamma, constraint, profile, law, cells, method and solver settings.
    diagnostics : dict
        Iterations, residuals, invariants (``max_sum_error``, ``min_concentration``), the
        per-class constraint error and, for FiPy runs, the solver suite.
    versions : dict
        fipy_seg, FiPy and its solver suite, numpy, scipy.
    history : ndarray (steps, n, cells) or None
        Saved states of a transient (over time t) or marching (over distance x) solve.
    history_axis : ndarray (steps,) or None
        Times or distances of ``history``.
    history_name : str
        ``"t"`` (units delta^2/D) or ``"x"`` (units u_s delta^2/D).
    s : ndarray (n, n) or None
        The S matrix used (units of d0).
    """

    z: NDArray
    history_name: str = ""

    @property
    def mean_diameter(self) -> NDArray:
        """Volume-weighted mean diameter sum_i a_i phi_i at each depth (a/d0)."""
        return self.classes.diameters @ self.phi

    @property
    def sauter_diameter(self) -> NDArray:
        """Sauter mean d32 = 1 / sum_i (phi_i / a_i) at each depth (a/d0)."""
        return 1.0 / ((1.0 / self.classes.diameters) @ self.phi)

    def _layer_average(self, z_lo: float, z_hi: float) -> NDArray:
        # Cell values are piecewise constant, so the running integral is exact and piecewise
        # linear between faces.
        cells = self.z.size
        faces = np.linspace(-1.0, 0.0, cells + 1)
        running = np.concatenate([np.zeros((self.phi.shape[0], 1)),
                                  np.cumsum(self.phi, axis=1) / cells], axis=1)
        at = np.array([[np.interp(v, faces, row) for v in (z_lo, z_hi)] for row in running])
        return (at[:, 1] - at[:, 0]) / (z_hi - z_lo)

    @property
    def top_average(self) -> NDArray:
        """<phi>_t = 2 int_{-1/2}^0 phi dz (eq. 3.10), shape (n,)."""
        return self._layer_average(-0.5, 0.0)

    @property
    def bottom_average(self) -> NDArray:
        """<phi>_b = 2 int_{-1}^{-1/2} phi dz (eq. 3.10), shape (n,)."""
        return self._layer_average(-1.0, -0.5)

    def at_depth(self, z: float) -> NDArray:
        """phi_i at depth z (linear interpolation between cell centres), shape (n,)."""
        if not -1.0 <= z <= 0.0:
            raise ValueError(f"z must lie in [-1, 0], got {z!r}")
        return np.array([np.interp(z, self.z, row) for row in self.phi])

    def density_at(self, z: float) -> NDArray:
        """c(z, a_i) = phi_i(z) / bin width: the paper's probability density per unit a/d0."""
        return self.classes.density(self.at_depth(z))


@dataclass(kw_only=True)
class HeapResult(Result):
    """A bounded-heap (or other 2D layer) concentration field and its deposit.

    Attributes
    ----------
    x : ndarray (nx,)
        Cell-centre positions along the layer [m].
    z : ndarray (nz,)
        Cell-centre positions across it [m], -delta (base) .. 0 (surface).
    L : float
        Layer length [m].
    phi : ndarray (n, nz, nx)
        Volume fraction of each class.
    classes : SizeClasses
        Diameters [m] and feed fractions.
    parameters, diagnostics, versions : dict
        Inputs; steps, sweeps, rates, per-class mass balance and invariants; versions.
    history : ndarray (steps, n, nz, nx) or None
        Saved states of a transient run, at ``history_axis`` [s].
    s : ndarray (n, n) or None
        The S matrix used [m].
    """

    x: NDArray
    z: NDArray
    L: float

    @property
    def x_over_L(self) -> NDArray:
        """Scaled position of the bottom cells along the layer, shape (nx,)."""
        return self.x / self.L

    @property
    def deposit(self) -> NDArray:
        """Composition leaving into the static bed, c_i(x, -delta), shape (n, nx)."""
        return self.phi[:, 0, :]


@dataclass(kw_only=True)
class ConeResult(HeapResult):
    """An axisymmetric conical-heap field: as :class:`HeapResult` with x = r [m] from the
    feed-zone radius to the wall R (``L`` holds R), volumes per radian."""

    @property
    def r(self) -> NDArray:
        """Cell-centre radii [m], shape (nr,)."""
        return self.x

    @property
    def r_over_R(self) -> NDArray:
        """Scaled radius of the bottom cells, shape (nr,)."""
        return self.x / self.L

    def deposit_average(self) -> NDArray:
        """Deposit averaged over the base area (weights r dr), shape (n,)."""
        w = self.x / self.x.sum()
        return self.deposit @ w
