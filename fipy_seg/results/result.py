"""Results of a solve: fields on their grid, size classes, parameters and diagnostics.

Every result carries its :class:`~fipy_seg.results.grid.Grid` (cell edges, mean velocity, shear), so
saving, export, plots and the command line ask the result what it is and where it lives.
Three kinds, one class each: :class:`ChuteResult` (a profile across a chute),
:class:`HeapResult` (a planar bounded heap) and :class:`ConeResult` (an axisymmetric conical
heap); the last two share :class:`LayerResult`.

Plain numpy: this module never imports FiPy.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from fipy_seg.base.versions import versions as _versions
from fipy_seg.physics.percolation import percolation_velocities
from fipy_seg.physics.sizes import SizeClasses
from fipy_seg.physics.species import SizeDensityLaw
from fipy_seg.results.grid import Grid

BOUND_TOLERANCE = 1e-9
"""The solvers keep 0 <= c <= 1 and sum c = 1 exactly for the discrete equations; a computed
field meets them to the Newton tolerance (the sum within 1e-10, each Newton solve's own
check, unless round-off holds it off: 1.8e-9 by a feed zone smaller than a grain). Beyond
this a result warns."""

SPECIES_DIAMETER_TOLERANCE = 1e-12
"""Relative agreement of a result's ``species_law`` diameters with its classes' (the same
numbers, up to the round-off of a unit conversion)."""


class BoundsWarning(UserWarning):
    """A result's concentrations leave [0, 1], or their sum leaves 1, by more than
    :data:`BOUND_TOLERANCE`."""


def mixture_diagnostics(phi: NDArray) -> dict[str, Any]:
    """Invariants of a concentration field, shape (n, ...): max |sum_i c_i - 1|, min and max c,
    and ``bounded`` (all three within :data:`BOUND_TOLERANCE`; if not, a
    :class:`BoundsWarning` says by how much)."""
    out = {
        "max_sum_error": float(np.abs(phi.sum(axis=0) - 1.0).max()),
        "min_concentration": float(phi.min()),
        "max_concentration": float(phi.max()),
    }
    worst = max(out["max_sum_error"], -out["min_concentration"], out["max_concentration"] - 1)
    out["bounded"] = bool(worst <= BOUND_TOLERANCE)
    if not out["bounded"]:
        warnings.warn(f"concentrations are off their bounds by up to {worst:.3g} (min "
                      f"{out['min_concentration']:.3g}, max {out['max_concentration']:.12g}, sum "
                      f"error {out['max_sum_error']:.3g}): more than the solver tolerance "
                      f"{BOUND_TOLERANCE:g}", BoundsWarning, stacklevel=3)
    return out


def segregation_index(phi: NDArray, reference: NDArray) -> NDArray:
    """(1/2) sum_i |phi_i - f_i| over the classes (axis 0): 0 where the mixtures ``phi``
    (n, ...) are the ``reference`` fractions f (shape (n,), or (n, ...) broadcasting
    against ``phi`` from the left), 1 where they hold none of f's classes."""
    f = np.asarray(reference, dtype=float)
    f = f.reshape(f.shape + (1,) * (np.ndim(phi) - f.ndim))
    return 0.5 * np.abs(phi - f).sum(axis=0)


def class_name(diameter: float, unit: str, density: float | None = None) -> str:
    """The name of a size class in every output (CSV columns, NPZ, VTU arrays): ``1.5mm`` for
    diameters in metres, ``a0.75`` for diameters in units of d0 (the chute). A species of a
    mixture that differs in density also carries its density [kg/m^3], since diameters may
    repeat there: ``1.5mm_rho2500``, ``a0.75_rho2500``."""
    size = f"{diameter * 1e3:.6g}mm" if unit == "m" else f"a{diameter:.6g}"
    return size if density is None else f"{size}_rho{density:.6g}"


@dataclass(frozen=True)
class SizeStatistics:
    """What a user of a polydisperse deposit reads, for each of a set of mixtures.

    Attributes
    ----------
    d10, d50, d90 : ndarray
        Diameters below which 10, 50 and 90 % of the volume lies
        (:meth:`~fipy_seg.physics.sizes.SizeClasses.quantile`) [the classes' length unit: m, or
        d0 for the chute].
    d32 : ndarray
        Sauter mean diameter 1 / sum_i (c_i / a_i).
    d_mean : ndarray
        Volume-weighted mean diameter sum_i a_i c_i.
    segregation_index : ndarray
        (1/2) sum_i |c_i - f_i| (:func:`segregation_index`) against the reference fractions
        f: 0 where the mixture is as fed, 1 where it holds none of the feed's classes.
    """

    d10: NDArray
    d50: NDArray
    d90: NDArray
    d32: NDArray
    d_mean: NDArray
    segregation_index: NDArray

    DIAMETERS: ClassVar[tuple[str, ...]] = ("d10", "d50", "d90", "d32", "d_mean")

    @classmethod
    def of(cls, classes: SizeClasses, phi: NDArray, reference: NDArray | None = None
           ) -> "SizeStatistics":
        """The statistics of the mixtures phi (n, ...), the segregation index against
        ``reference`` (fractions (n,) or one set per mixture, (n, ...); default the classes'
        own: the feed or overall fractions)."""
        return cls(d10=classes.quantile(phi, 0.1), d50=classes.quantile(phi, 0.5),
                   d90=classes.quantile(phi, 0.9), d32=classes.sauter(phi),
                   d_mean=np.tensordot(classes.diameters, phi, axes=1),
                   segregation_index=segregation_index(
                       phi, classes.fractions if reference is None else reference))

    def arrays(self, metres: bool = True) -> dict[str, NDArray]:
        """Named arrays as in every output: diameters in mm (``d50_mm``), or in d0 for a
        chute's dimensionless classes (``d50_over_d0``), and ``segregation_index``."""
        suffix, scale = ("_mm", 1e3) if metres else ("_over_d0", 1.0)
        out = {f"{name}{suffix}": scale * getattr(self, name) for name in self.DIAMETERS}
        out["segregation_index"] = self.segregation_index
        return out


@dataclass(kw_only=True)
class Bed:
    """The bed a heap or cone lays down: layers deposited one after another.

    Attributes
    ----------
    along : ndarray (nx,)
        Cell centres along the layer (x or r) [m].
    length : float
        L or R [m]; ``along / length`` is x/L or r/R.
    time : ndarray (layers + 1,)
        Times [s] bounding each deposited layer.
    height : ndarray (layers,)
        Mid-height of each layer above the initial surface [m].
    thickness : ndarray (layers, nx)
        Thickness of each layer at each position [m].
    phi : ndarray (n, layers, nx)
        Composition of each layer (volume fractions, summing to 1).
    fed : ndarray (n, layers) or None
        Volume of each class fed while each layer was laid [m^3 per unit gap width, or per
        radian for the cone], from the run's own integral of the feed; None for a bed not
        laid by a run that kept it (a steady bed, an older file).
    """

    along: NDArray
    length: float
    time: NDArray
    height: NDArray
    thickness: NDArray
    phi: NDArray
    fed: NDArray | None = None

    @property
    def x_over_L(self) -> NDArray:
        return self.along / self.length

    r_over_R = x_over_L

    def layer_volumes(self, measure: NDArray) -> NDArray:
        """Volume of each class in each layer (n, layers), for cell widths times the area
        measure ``measure`` (nx,) (dx per unit gap, r dr per radian)."""
        return np.einsum("nlx,lx,x->nl", self.phi, self.thickness, measure)

    def volume(self, measure: NDArray) -> NDArray:
        """Volume of each class in the bed (n,), as :meth:`layer_volumes`."""
        return self.layer_volumes(measure).sum(axis=1)


@dataclass(kw_only=True)
class Result:
    """What every result carries: classes, the field ``phi`` on ``grid``, inputs,
    diagnostics, versions, any saved history and the S matrix. Construct with keywords.

    Attributes
    ----------
    classes : SizeClasses
        Diameters (metres, or units of d0 for the chute) and overall or feed fractions.
    phi : ndarray (n, *grid.shape)
        Volume fraction of each class; sums to 1 over the classes in every cell.
    grid : Grid
        Cell edges, mean velocity and shear.
    parameters : dict
        Inputs and solver settings.
    diagnostics : dict
        Iterations, residuals, invariants (``max_sum_error``, ``min_concentration``,
        ``max_concentration``), conservation errors, the solver suite.
    versions : dict
        fipy_seg, FiPy and its solver suite, numpy, scipy, Python.
    history : ndarray (frames, n, *grid.shape) or None
        Saved states of a transient (over time) or marching (over distance) solve.
    history_axis : ndarray (frames,) or None
        Times or distances of ``history``.
    history_name : str
        ``"t"`` or ``"x"``; empty without history.
    s : ndarray (n, n) or None
        The S matrix used (same length unit as the diameters); for a heap or cone the
        matrix of the segregation closure's size-only law, S = b s in each cell
        (:attr:`LayerResult.segregation_factor`).
    species_law : SizeDensityLaw or None
        The size-and-density law of a mixture of species
        (:mod:`fipy_seg.physics.species`); then ``s`` is None and each class is a species
        with a diameter and a density (diameters may repeat), the law's diameters those of
        ``classes`` in the same order.
    segregation_factor, diffusivity : ndarray (cells,) or None
        The closures at the cell centres (of a heap or cone at the nominal feed, rate 1;
        of a chute at its overall composition), in the grid's order: b >= 0, the factor of
        the segregation closure, S_ij = b s_ij with s = ``s`` (None: b = 1 everywhere, as
        for ``ConstantB``; ``TabulatedB`` gives b = B(I)), and D >= 0 [m^2/s], the
        diffusion closure's (None where D is a constant the result does not keep: a chute
        without a diffusion closure, or a result saved before D was kept). A chute's D
        needs its reference D_ref (``parameters["D_ref_m2_s"]``, the D of Gamma).
    """

    kind: ClassVar[str] = ""
    classes: SizeClasses
    phi: NDArray
    grid: Grid
    parameters: dict[str, Any]
    diagnostics: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=_versions)
    history: NDArray | None = None
    history_axis: NDArray | None = None
    history_name: str = ""
    s: NDArray | None = None
    species_law: SizeDensityLaw | None = None
    segregation_factor: NDArray | None = None
    diffusivity: NDArray | None = None

    CELL_CLOSURES: ClassVar[tuple[str, ...]] = ("segregation_factor", "diffusivity")
    """The closures' per-cell arrays (each (cells,); a saved file's are checked finite and
    >= 0 by :func:`~fipy_seg.results.storage.load_result`)."""

    def __post_init__(self) -> None:
        if self.grid.kind != self.kind:
            raise ValueError(f"a {type(self).__name__} needs a {self.kind} grid, got "
                             f"{self.grid.kind}")
        expect = (self.classes.n,) + self.grid.shape
        if np.shape(self.phi) != expect:
            raise ValueError(f"phi must have shape {expect}, got {np.shape(self.phi)}")
        if self.species_law is not None:
            self._check_species_law()
        for name in self.CELL_CLOSURES:
            value = getattr(self, name)
            if value is not None and np.shape(value) != (self.grid.cells,):
                raise ValueError(f"{name} must hold one value per cell, shape "
                                 f"({self.grid.cells},), got {np.shape(value)}")

    def _check_species_law(self) -> None:
        law = self.species_law
        if not isinstance(law, SizeDensityLaw):
            raise TypeError(f"species_law must be a SizeDensityLaw, got {type(law).__name__}")
        a = self.classes.diameters
        if law.diameters.shape != a.shape or not np.allclose(
                law.diameters, a, rtol=SPECIES_DIAMETER_TOLERANCE, atol=0.0):
            raise ValueError(f"species_law's diameters {law.diameters.tolist()} must be the "
                             f"classes' diameters {np.asarray(a).tolist()}, in the same order")
        if self.s is not None:
            raise ValueError("s must be None for a result with a species_law (the law gives "
                             "S from the local concentrations)")

    @property
    def densities(self) -> NDArray | None:
        """Material density of each species [kg/m^3], (n,); None for a size-only result."""
        return None if self.species_law is None else self.species_law.densities

    @property
    def class_names(self) -> list[str]:
        """One name per class, the same in CSV columns, NPZ files and VTU arrays; a species
        name carries its density too (:func:`class_name`)."""
        unit = self.grid.unit
        if self.species_law is None:
            return [class_name(a, unit) for a in self.classes.diameters]
        return [class_name(a, unit, rho) for a, rho in zip(self.classes.diameters,
                                                            self.species_law.densities)]

    @property
    def mass_fractions(self) -> NDArray:
        """Local mass fraction of each species, rho_i c_i / sum_k rho_k c_k, in every cell
        (n, cells) in the grid's order.

        Raises
        ------
        ValueError
            For a size-only result (no :attr:`species_law`).
        """
        return self.mass_fractions_of(self.phi.reshape(self.classes.n, -1))

    def mass_fractions_of(self, c: NDArray) -> NDArray:
        """Mass fractions rho_i c_i / sum_k rho_k c_k of volume fractions ``c`` (n, ...) of
        this result's species (the deposit, the feed, a frame), same shape.

        Raises
        ------
        ValueError
            For a size-only result (no :attr:`species_law`).
        """
        if self.species_law is None:
            raise ValueError("a size-only result has no densities, so no mass fractions")
        c = np.asarray(c, dtype=float)
        m = self.species_law.densities.reshape((-1,) + (1,) * (c.ndim - 1)) * c
        return m / m.sum(axis=0)

    @property
    def mean_diameter(self) -> NDArray:
        """Volume-weighted mean diameter sum_i a_i phi_i in every cell."""
        return np.tensordot(self.classes.diameters, self.phi, axes=1)

    @property
    def sauter_diameter(self) -> NDArray:
        """Sauter mean d32 = 1 / sum_i (phi_i / a_i) in every cell."""
        return self.classes.sauter(self.phi)

    @property
    def reference_fractions(self) -> NDArray:
        """The fractions (n,) the segregation index of ``phi`` is measured against: the
        overall fractions of a chute, the feed of a heap or cone (for a feed that changes,
        the feed entering at the result's time: :attr:`LayerResult.current_feed`)."""
        return self.classes.fractions

    @property
    def segregation_index(self) -> NDArray:
        """(1/2) sum_i |phi_i - f_i| in every cell against :attr:`reference_fractions`: 0
        where the mixture is as fed (or as overall), up to 1 where it holds none of its
        share."""
        return segregation_index(self.phi, self.reference_fractions)

    def cell_data(self, phi: NDArray | None = None, reference: NDArray | None = None
                  ) -> dict[str, NDArray]:
        """Named cell arrays of the result (or of one frame ``phi``), in the grid's order,
        as exported for ParaView. Names carry their units.

        One volume fraction per class (``c_<class>``: ``c_1mm``; ``c_a0.5`` for the chute),
        the size statistics of :class:`SizeStatistics` (``d10_mm``, ``d50_mm``, ``d90_mm``,
        ``d32_mm``, ``d_mean_mm``; chute ``d50_over_d0`` ...), the segregation index
        (1/2) sum_i |c_i - f_i| against ``reference`` (fractions (n,): for a frame of a heap
        or cone, the feed entering at its time; default :attr:`reference_fractions`), the
        mean velocity
        (``velocity_m_s``; chute ``velocity_over_us``) as 3-vectors in the x-y plane of the
        mesh (y across the layer), each class's percolation velocity across the layer,
        positive upwards (``w_p_1mm_m_s``; chute ``w_p_a0.5_D_over_delta``), a scalar, and
        where the result holds :attr:`diffusivity` the diffusivity (``D_m2_s``; chute
        ``D_over_Dref``, D/D_ref).

        A mixture of species (:attr:`species_law`) adds each species' local mass fraction
        rho_i c_i / sum_k rho_k c_k (``m_<class>``: ``m_a1.5_rho2500``) and the
        volume-weighted material density sum_i rho_i c_i (``rho_mean_kg_m3``).
        """
        phi = self.phi if phi is None else np.asarray(phi)
        flat = phi.reshape(self.classes.n, -1)
        metres = self.grid.unit == "m"
        v_unit, wp_unit = ("_m_s", "_m_s") if metres else ("_over_us", "_D_over_delta")
        data = {f"c_{name}": flat[i] for i, name in enumerate(self.class_names)}
        reference = self.reference_fractions if reference is None else reference
        data.update(SizeStatistics.of(self.classes, flat, reference).arrays(metres))
        cells = flat.shape[1]
        vel = np.zeros((cells, 3))
        vel[:, :2] = self.grid.velocity.T
        data[f"velocity{v_unit}"] = vel
        wp = self.percolation_velocity(phi)
        for i, name in enumerate(self.class_names):
            data[f"w_p_{name}{wp_unit}"] = wp[i]
        if self.diffusivity is not None:
            data.update(self._diffusivity_arrays())
        if self.species_law is not None:
            rho = self.species_law.densities
            m = self.mass_fractions_of(flat)
            data.update({f"m_{name}": m[i] for i, name in enumerate(self.class_names)})
            data["rho_mean_kg_m3"] = rho @ flat
        return data

    def _diffusivity_arrays(self) -> dict[str, NDArray]:
        """:meth:`cell_data`'s arrays of the :attr:`diffusivity`."""
        return {"D_m2_s": self.diffusivity}

    @property
    def percolation_shear(self) -> NDArray:
        """What multiplies sum_j s_ij c_j in the percolation velocity, in every cell
        (cells,): the shear rate gammadot [1/s] (the chute: in D_ref/delta^2) times the
        :attr:`segregation_factor` (the shear rate alone without one)."""
        if self.segregation_factor is None:
            return self.grid.shear
        return self.grid.shear * self.segregation_factor

    def percolation_velocity(self, phi: NDArray | None = None) -> NDArray:
        """w_p,i = gammadot b sum_j s_ij c_j (eq. 2.4 with S = b s) in every cell, shape
        (n, cells): gammadot b the :attr:`percolation_shear`, s the matrix :attr:`s`; for a
        mixture of species gammadot sum_j S_ij(c) c_j with the :attr:`species_law`'s S."""
        phi = self.phi if phi is None else np.asarray(phi)
        flat = phi.reshape(self.classes.n, -1)
        if self.species_law is not None:
            return self.species_law.velocities(flat, self.percolation_shear)
        s = np.zeros((self.classes.n,) * 2) if self.s is None else self.s
        return percolation_velocities(s, flat, self.percolation_shear)


@dataclass(kw_only=True)
class ChuteResult(Result):
    """A chute concentration profile, phi (n, cells) over z/delta from -1 (base) to 0.

    Diameters are a/d0; velocities in u_s; with history, ``history_name`` is ``"t"`` (time in
    delta^2/D) or ``"x"`` (distance down the chute in u_s delta^2/D). A result with a
    :attr:`diffusivity` has its reference D_ref > 0 [m^2/s] in ``parameters["D_ref_m2_s"]``
    (``ValueError`` if not).
    """

    kind: ClassVar[str] = "chute"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.diffusivity is not None:
            d_ref = self.parameters.get("D_ref_m2_s")
            if isinstance(d_ref, bool) or not isinstance(d_ref, (int, float)) or not (
                    np.isfinite(d_ref) and d_ref > 0):
                raise ValueError(f"a chute result with a diffusivity [m^2/s] needs its "
                                 f"reference D_ref, parameters['D_ref_m2_s'] a finite number "
                                 f"> 0 [m^2/s], got {d_ref!r:.60}")

    def _diffusivity_arrays(self) -> dict[str, NDArray]:
        return {"D_over_Dref": self.diffusivity / self.parameters["D_ref_m2_s"]}

    @property
    def z(self) -> NDArray:
        """Cell centres, z/delta, from -1 (base) to 0 (free surface)."""
        return self.grid.centres(0)

    def _layer_average(self, z_lo: float, z_hi: float) -> NDArray:
        # Cell values are piecewise constant, so the running integral is exact and piecewise
        # linear between faces.
        faces = self.grid.edges[0]
        running = np.concatenate([np.zeros((self.classes.n, 1)),
                                  np.cumsum(self.phi * self.grid.widths(0), axis=1)], axis=1)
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
class LayerResult(Result):
    """A fed flowing layer (heap or cone): phi (n, nz, nx) and the deposit it lays down.

    ``deposition_rate`` [m/s] is the speed at which the bed rises (the outflow through the
    base per unit base area: q/L for the heap, Q/(pi R^2) for the cone); ``bed`` (transient
    runs) holds the layers deposited (:class:`Bed`).
    """

    deposition_rate: float
    bed: Bed | None = None

    @property
    def z(self) -> NDArray:
        """Cell centres across the layer [m], -delta (base) .. 0 (surface)."""
        return self.grid.across

    @property
    def along_over_length(self) -> NDArray:
        """x/L (heap) or r/R (cone) of every column."""
        return self.grid.along / self.grid.length

    @property
    def deposit(self) -> NDArray:
        """Composition leaving into the static bed, c_i(s, -delta), shape (n, nx)."""
        return self.phi[:, 0, :]

    @property
    def base_measure(self) -> NDArray:
        """Base area of each column: dx (per unit gap) or r dr (per radian), shape (nx,)."""
        measure = self.grid.along if self.grid.axisymmetric else 1.0
        return measure * self.grid.widths(0)

    def steady_bed(self, duration: float | None = None, layers: int = 10) -> Bed:
        """The bed this steady state lays down in ``duration`` seconds (default: the time to
        build 5 layer depths), as ``layers`` equal layers of the deposit's composition."""
        from fipy_seg.base.checks import integer, optional, positive

        delta = float(self.grid.edges[1][-1] - self.grid.edges[1][0])
        duration = optional(positive, "duration", duration, "s") or 5 * delta / self.deposition_rate
        layers = integer("layers", layers, 1)
        time = np.linspace(0.0, duration, layers + 1)
        step = self.deposition_rate * duration / layers
        nx = self.grid.shape[1]
        return Bed(along=self.grid.along, length=self.grid.length, time=time,
                   height=(np.arange(layers) + 0.5) * step,
                   thickness=np.full((layers, nx), step),
                   phi=np.repeat(self.deposit[:, None, :], layers, axis=1))

    @property
    def deposit_statistics(self) -> SizeStatistics:
        """d10, d50, d90, d32, mean diameter [m] and segregation index (against the
        :attr:`current_feed`) of the deposit along the layer, each shape (nx,)."""
        return SizeStatistics.of(self.classes, self.deposit, self.current_feed)

    # -- the feed each part of the deposit was laid from ----------------------------------
    @property
    def _feed_varies(self) -> bool:
        """Whether the feed's composition or rate was a function of time (the record says)."""
        return bool(self.parameters.get("time_dependent_feed", False))

    def _cumulative_fed(self) -> NDArray | None:
        """Volume of each class fed from the first frame of the history to each frame,
        (frames, n), or None when the history cannot tell (no history in time, or a bed
        whose layers do not start and end on its frames).

        What was fed by then is what the bed holds by then plus what the flowing layer
        gained: the scheme conserves volume to its ``conservation_error`` (1e-11 measured),
        so this is the controller's own integral of the feed, interval by interval. Bed
        layers run between output times, where the history has its frames. The whole must
        be the run's recorded ``fed_volume`` to :data:`FED_AGREEMENT` (else None).
        """
        if self.history is None or self.history_name != "t":
            return None
        times = np.asarray(self.history_axis, dtype=float)
        frames = self.history.reshape(times.size, self.classes.n, -1)
        gained = frames @ self.grid.volumes
        laid = np.zeros_like(gained)
        if self.bed is not None:
            at = _frame_indices(times, self.bed.time)
            if at is None:
                return None
            # each layer counts from the frame at its end on
            ended = np.arange(times.size)[:, None] >= at[None, 1:]
            laid = ended @ self.bed.layer_volumes(self.base_measure).T
        fed = laid - laid[0] + gained - gained[0]
        recorded = np.asarray(self.diagnostics.get("fed_volume") or (), dtype=float)
        # a bed or history that is not the run's own (replaced, edited) fails to account
        # for what the controller fed
        if recorded.size != fed.shape[1] or \
                np.abs(fed[-1] - recorded).sum() > FED_AGREEMENT * recorded.sum():
            return None
        return fed

    @property
    def average_feed(self) -> NDArray:
        """The run's feed averaged over time, weighted by the volume fed (n,): the fed volume
        of each class (``diagnostics["fed_volume"]``) over their sum; the feed itself when it
        does not change (or nothing was fed)."""
        fed = np.asarray(self.diagnostics.get("fed_volume") or (), dtype=float)
        if not self._feed_varies or fed.size != self.classes.n or fed.sum() <= 0:
            return self.classes.fractions
        return fed / fed.sum()

    def frame_feed(self) -> NDArray:
        """The feed entering at each frame of the history (n, frames): what was fed between
        the frame before and this one (the first frame: the feed at t = 0), or, for an
        interval that fed nothing (a pause), the feed entering before it. Without a
        history in time, or with a bed the history cannot account for, every frame gets
        :attr:`average_feed`; a feed that does not change is the feed at every frame."""
        frames = 0 if self.history is None else len(self.history)
        fed = self._cumulative_fed() if self._feed_varies else None
        if fed is None:
            return np.repeat(self.average_feed[:, None], frames, axis=1)
        shares, fed_some = _compositions(np.diff(fed, axis=0), fed[-1].sum())
        out = [self.classes.fractions]
        for share, some in zip(shares, fed_some):
            out.append(share if some else out[-1])
        return np.array(out).T

    @property
    def current_feed(self) -> NDArray:
        """The feed entering at the result's time (n,), which the deposit along the layer and
        the flowing layer are measured against: the feed of a steady state or of a feed that
        does not change; for one that changes, the feed of the last frame
        (:meth:`frame_feed`; without a history, :attr:`average_feed`)."""
        frames = self.frame_feed()
        return frames[:, -1] if frames.shape[1] else self.average_feed

    @property
    def reference_fractions(self) -> NDArray:
        """:attr:`current_feed`."""
        return self.current_feed

    def layer_feed(self, bed: Bed | None = None) -> NDArray:
        """The feed each layer of ``bed`` (default the result's own, else its
        :meth:`steady_bed`) was laid from, (n, layers): what was fed while the layer was laid
        (a layer laid while nothing was fed: the feed entering before it), from the bed's own
        ``fed`` volumes where it has them, else from the history's frames. A feed that does
        not change is the feed of every layer; a layer whose start and end are not frames
        of the history (or a run without one) gets :attr:`average_feed`."""
        bed = bed if bed is not None else (self.bed or self.steady_bed())
        layers = bed.thickness.shape[0]
        if self._feed_varies and bed.fed is not None:
            # what the run fed while each layer was laid; a pause: the feed before it
            shares, fed_some = _compositions(bed.fed.T, bed.fed.sum())
            out = np.empty((self.classes.n, layers))
            before = self.classes.fractions
            for k in range(layers):
                before = shares[k] if fed_some[k] else before
                out[:, k] = before
            return out
        fed = self._cumulative_fed() if self._feed_varies else None
        at = None if fed is None else _frame_indices(np.asarray(self.history_axis), bed.time)
        if at is None:
            return np.repeat(self.average_feed[:, None], layers, axis=1)
        shares, fed_some = _compositions(fed[at[1:]] - fed[at[:-1]], fed[-1].sum())
        return np.where(fed_some[None, :], shares.T, self.frame_feed()[:, at[:-1]])

    def deposit_average(self) -> NDArray:
        """Deposit averaged over the base area, shape (n,); equals the feed at steady state."""
        w = self.base_measure
        return self.deposit @ (w / w.sum())


FED_AGREEMENT = 1e-6
"""How closely the volume a history and bed account for must match a run's recorded
``fed_volume`` (relative to it) for :meth:`LayerResult.frame_feed` and
:meth:`LayerResult.layer_feed` to use them (measured: 1e-11 on a run's own)."""

FED_NOTHING = 1e-9
"""An interval of a run fed nothing when it fed less than this share of the run's whole
fed volume (the inventory differences that measure it round off at 1e-16 of the layer's
volume, so a pause reads as nothing, not as noise of some composition)."""


def _frame_indices(frames: NDArray, times: NDArray) -> NDArray | None:
    """The index of the frame at each of ``times`` (to 1e-9 of the time, relative), or None
    if one of them is no frame's time."""
    at = np.clip(np.searchsorted(frames, times), 0, frames.size - 1)
    below = np.maximum(at - 1, 0)
    near = np.where(np.abs(frames[below] - times) < np.abs(frames[at] - times), below, at)
    tol = 1e-9 * np.maximum(1.0, np.abs(times))
    return near if np.all(np.abs(frames[near] - times) <= tol) else None


def _compositions(fed: NDArray, total: float) -> tuple[NDArray, NDArray]:
    """The volume fractions of what was fed in each interval, ``fed`` (intervals, n), and
    whether the interval fed anything (more than :data:`FED_NOTHING` of ``total``, the
    run's whole fed volume); an interval that fed nothing has zero fractions."""
    fed = np.clip(fed, 0.0, None)
    amount = fed.sum(axis=1)
    fed_some = amount > FED_NOTHING * total
    return fed / np.where(fed_some, amount, 1.0)[:, None], fed_some


@dataclass(kw_only=True)
class HeapResult(LayerResult):
    """A quasi-2D bounded heap: x along the surface from the inlet to the end wall x = L."""

    kind: ClassVar[str] = "heap"

    @property
    def x(self) -> NDArray:
        """Cell-centre positions along the layer [m]."""
        return self.grid.along

    @property
    def L(self) -> float:
        """Layer length [m]."""
        return self.grid.length

    @property
    def x_over_L(self) -> NDArray:
        return self.along_over_length


@dataclass(kw_only=True)
class ConeResult(LayerResult):
    """An axisymmetric conical heap: r from the feed-zone radius to the wall R; volumes per
    radian."""

    kind: ClassVar[str] = "cone"

    @property
    def r(self) -> NDArray:
        """Cell-centre radii [m]."""
        return self.grid.along

    @property
    def R(self) -> float:
        """Wall radius [m]."""
        return self.grid.length

    @property
    def r_over_R(self) -> NDArray:
        return self.along_over_length


RESULT_TYPES: dict[str, type[Result]] = {cls.kind: cls for cls in
                                         (ChuteResult, HeapResult, ConeResult)}
"""Result classes by kind (what saved files record)."""
