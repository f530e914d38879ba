"""Fed flowing layers on a structured (along, z) grid: what the bounded heap and the cone share.

A geometry (:class:`LayerGeometry`) supplies cell edges along the flow (graded spacings
allowed) and across the layer, a stream function Psi(s, z) giving the volumetric flux between
two points in the grid's area measure (per unit gap width, or per radian), the point velocity
and the shear rate. From them come the face-integrated fluxes of
:class:`~fipy_seg.schemes.flowing_layer.LayerFluxes` (differences of Psi: the discrete flow is
divergence-free cell by cell, the inflow equals the outflow), the one set of arrays both
engines consume, and the :class:`~fipy_seg.results.grid.Grid` a result carries.

A :class:`LayerProblem` (:class:`~fipy_seg.geometries.heap.HeapProblem`,
:class:`~fipy_seg.geometries.cone.ConeProblem`) is the geometry, the mixture, the closures
(:class:`~fipy_seg.physics.closures.Closures`: segregation and diffusion, evaluated on the
faces across the layer from the local state of the flow at the feed rate in force) and the
scheme options, validated once and immutable, with a record (the result's parameters) and a
fingerprint (checkpoints). :func:`solve_layer_steady`
marches its steady state column by column; :func:`solve_layer_transient` steps it with the
adaptive TR-BDF2 controller of :mod:`fipy_seg.stepping.trbdf2`, each implicit stage solved by
the numpy column solver (:mod:`fipy_seg.schemes.flowing_layer`, ``engine="numpy"``) or by FiPy
sweeps (:mod:`fipy_seg.backends.fipy.engine`, ``engine="fipy"``).

Plain numpy: this module never imports FiPy (the FiPy engine is imported when asked for).
"""

from __future__ import annotations

from functools import lru_cache
from collections.abc import Iterable
from typing import Any, ClassVar
import warnings

import numpy as np
from numpy.typing import NDArray

from fipy_seg.base import checks as check
from fipy_seg.base.immutable import Immutable
from fipy_seg.physics.closures import (
    ClosureWarning,
    Closures,
    ConstantB,
    ConstantDiffusion,
    DiffusionClosure,
    LocalState,
    SegregationClosure,
    SpeciesLaw,
    as_segregation,
    follows_the_composition,
)
from fipy_seg.physics.mixture import mixture_classes, prepare_species
from fipy_seg.physics.percolation import LogRatioLaw, PercolationLaw, check_monotonic, s_matrix
from fipy_seg.physics.sizes import SizeClasses
from fipy_seg.physics.species import SizeDensityLaw, SpeciesMixture
from fipy_seg.results.grid import Grid
from fipy_seg.results.pvd import SeriesWriter
from fipy_seg.results.result import Bed, LayerResult, mixture_diagnostics
from fipy_seg.schemes.flowing_layer import FaceClosures, LayerFluxes, LayerScheme, MarchReport
from fipy_seg.schemes.grading import refined_sizes
from fipy_seg.schemes.pairflux import s_bound
from fipy_seg.stepping.engines import Engine, FipyEngine, NumpyEngine
from fipy_seg.stepping.settings import (MarchSettings, check_run_length, resolved_rate,
                                       run_settings)
from fipy_seg.stepping.trackers import LaidLayer, Tracker
from fipy_seg.stepping.trbdf2 import StageCounts, fingerprint, integrate

MIN_CELLS = 4
"""Fewest cells accepted along each axis."""

METHODS = ("auto", "direct", "krylov")
"""Column solvers (``"auto"``: :func:`choose_method`)."""
GRADINGS = ("auto", "uniform")

KRYLOV_FROM = 20
"""``method="auto"`` uses the Newton-Krylov column solver from this many classes up (the
log-ratio law only; measured on the figure-1 heap: the two cost the same at 20 classes in a
transient, at 30 in a steady march)."""

BYTES_PER_UNKNOWN = 8.0 * 40
"""Memory per cell and class of the layer solvers (fields, fluxes, one column's Jacobian)."""


class LayerGeometry:
    """Base class of a fed layer's geometry; subclasses set ``kind``, ``edges`` (along the
    flow, [m]), ``z_edges`` (across the layer from -delta to 0, [m]), ``delta`` and
    ``length`` (L or R), and implement :meth:`psi`, :meth:`velocity_at` and
    :meth:`shear_at`."""

    kind: str
    edges: NDArray
    z_edges: NDArray
    delta: float
    length: float

    def psi(self, s: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        raise NotImplementedError

    def velocity_at(self, s: NDArray, z: NDArray, rate: float = 1.0
                    ) -> tuple[NDArray, NDArray]:
        raise NotImplementedError

    def shear_at(self, s: NDArray, z: NDArray, rate: float = 1.0) -> NDArray:
        raise NotImplementedError

    def measure(self, s: NDArray) -> NDArray:
        """Weight of the area measure at coordinate s along the layer: 1 for a planar layer
        (per unit gap width), r for an axisymmetric one (per radian)."""
        return np.ones_like(np.asarray(s, dtype=float))

    @property
    def nx(self) -> int:
        return self.edges.size - 1

    @property
    def widths(self) -> NDArray:
        return np.diff(self.edges)

    @property
    def x(self) -> NDArray:
        """Cell centres along the layer (x or r) [m]."""
        return 0.5 * (self.edges[1:] + self.edges[:-1])

    @property
    def nz(self) -> int:
        return self.z_edges.size - 1

    @property
    def heights(self) -> NDArray:
        """Cell heights across the layer [m], from the base up."""
        return np.diff(self.z_edges)

    @property
    def z(self) -> NDArray:
        return 0.5 * (self.z_edges[1:] + self.z_edges[:-1])

    @property
    def area(self) -> NDArray:
        """Area of the z faces of each column in the area measure (dx, or r dr)."""
        return self.measure(self.x) * self.widths

    @property
    def volumes(self) -> NDArray:
        """Cell volumes (nx, nz) in the area measure: exact integrals over each cell."""
        return np.outer(self.area, self.heights)

    def fluxes(self, rate: float = 1.0) -> LayerFluxes:
        """The flow as face-integrated fluxes per column and row."""
        ze = self.z_edges
        psi = self.psi(self.edges[:, None], ze[None, :], rate)             # (nx+1, nz+1)
        return LayerFluxes(qx=psi[:, 1:] - psi[:, :-1], qz=-(psi[1:, :] - psi[:-1, :]),
                           area_z=self.area, volume=self.volumes, dz=np.diff(self.z),
                           shear=self.shear_at(self.x[:, None], ze[None, 1:-1], rate),
                           widths=self.widths)

    def grid(self, rate: float = 1.0) -> Grid:
        """The result's description of this geometry: edges, and velocity and shear at the
        cell centres."""
        S, Z = np.meshgrid(self.x, self.z)
        u, w = self.velocity_at(S, Z, rate)
        return Grid(self.kind, (self.edges, self.z_edges), np.stack([u.ravel(), w.ravel()]),
                    self.shear_at(S, Z, rate).ravel(), self.length)

    def inlet_shear(self) -> NDArray:
        """gammadot [1/s] at the points of the inlet face, its cell edges ``z_edges``."""
        z = self.z_edges
        return self.shear_at(np.full(z.size, self.edges[0]), z)

    def sublayer_length(self, s_max: float | NDArray, D: float | NDArray) -> float:
        """The inlet sublayer thickness l = min D / (s_max gammadot) [m] over the points of
        the inlet face (:meth:`inlet_shear`) where grains percolate, with s_max [m] the
        largest |S_ij| and D [m^2/s], each a number or one value per point: where the feed
        enters, percolation and diffusion balance over this length (for constant closures,
        D / (s_max gammadot_max))."""
        speed = np.broadcast_to(s_max * self.inlet_shear(), self.z_edges.shape)
        moving = speed > 0
        return float(np.min(np.broadcast_to(D, speed.shape)[moving] / speed[moving]))

    def deposition_rate(self, rate: float = 1.0) -> float:
        """Speed at which the bed rises [m/s]: the outflow through the base per unit base
        area."""
        base = -self.delta
        outflow = self.psi(self.edges[-1], base, rate) - self.psi(self.edges[0], base, rate)
        return float(outflow / (self.measure(self.x) * self.widths).sum())


def cell_edges(start: float, stop: float, cells: Any, sizes: Any, name: str,
               sizes_name: str, extent: str) -> NDArray:
    """Cell edges from ``start`` to ``stop`` [m]: ``cells`` equal cells, or the given cell
    ``sizes`` [m] (any positive sizes, at least :data:`MIN_CELLS`, adding up to
    stop - start, which the error messages call ``extent``)."""
    if sizes is None:
        return np.linspace(start, stop, check.integer(name, cells, MIN_CELLS) + 1)
    w = check.real_array(sizes_name, sizes, ndim=1, unit="m")
    if w.size < MIN_CELLS or np.any(w <= 0):
        raise ValueError(f"{sizes_name} must hold at least {MIN_CELLS} positive cell sizes")
    if not np.isclose(w.sum(), stop - start, rtol=1e-9, atol=0):
        raise ValueError(f"{sizes_name} must add up to {extent} {stop - start:g} m, got "
                         f"{w.sum():g} m")
    return _edges(start, w * ((stop - start) / w.sum()))


def grade(geom: LayerGeometry, grading: Any, s_max: float | NDArray, D: float | NDArray,
          along: bool, across: bool) -> float | None:
    """Refine ``geom``'s grid where the sublayers form; returns the first cell size asked
    for [m] (None for a uniform grid; :func:`~fipy_seg.schemes.grading.refined_sizes` keeps
    each axis's first cell at least a thousandth of its bulk spacing).

    ``grading``: "auto" (first cell = :meth:`LayerGeometry.sublayer_length` of ``s_max``
    and ``D``, numbers or one value per point of the inlet face), "uniform", or a first cell
    size [m]. ``along``: refine towards the inlet; ``across``: towards the base and the free
    surface (:func:`fipy_seg.schemes.grading.refined_sizes`; the bulk spacing stays that of
    the uniform grid, so the grid gains cells and never coarsens).
    """
    if isinstance(grading, str):
        if check.choice("grading", grading, GRADINGS) == "uniform":
            return None
        if not np.any(np.asarray(s_max) > 0):    # one size: nothing segregates, no sublayers
            return None
        first = geom.sublayer_length(s_max, D)
    else:
        first = check.positive("grading", grading, "m")
    if along:
        start, stop = geom.edges[0], geom.edges[-1]
        geom.edges = _edges(start, refined_sizes(stop - start, geom.nx, first))
    if across:
        geom.z_edges = _edges(-geom.delta, refined_sizes(geom.delta, geom.nz, first,
                                                         start=True, end=True))
    return first


def _edges(start: float, sizes: NDArray) -> NDArray:
    return start + np.concatenate([[0.0], np.cumsum(sizes)])


DIRECT_UP_TO = 30
"""The most classes ``method="direct"`` takes where the Krylov solver could do the same
equations: its band factorisation of every column costs O(n^3) per cell. Measured on the
figure-1 heap (loaded machine): at 30 classes 4x the Krylov solver (steady 9.4 against
2.3 s, 0.05 s of flow 130 against 35 s); at 50 classes 0.5 s of flow did not end in 400 s.
Larger mixtures are refused before any work."""


def choose_method(method: str, n: int, law: PercolationLaw) -> str:
    """The column solver: "direct", or "krylov" for the log-ratio law (``"auto"``: from
    :data:`KRYLOV_FROM` classes up; ``"direct"`` refused above :data:`DIRECT_UP_TO` classes
    where ``"krylov"`` applies, and a RuntimeWarning where it is the only solver)."""
    check.choice("method", method, METHODS)
    eligible = isinstance(law, LogRatioLaw)
    if method == "krylov" and not eligible:
        raise ValueError("method='krylov' needs the default law S = B min ln (LogRatioLaw)")
    if method == "direct" and eligible and n > DIRECT_UP_TO:
        raise ValueError(f"method='direct' with {n} classes factors {n} x {n} blocks in every "
                         f"cell (cost ~ n^3; up to {DIRECT_UP_TO} classes accepted): use "
                         "method='krylov' (the same equations at O(n) per cell) or 'auto'")
    if method == "auto":
        method = "krylov" if (eligible and n >= KRYLOV_FROM) else "direct"
    if method == "direct" and not eligible and n > DIRECT_UP_TO:
        warnings.warn(f"{n} classes with a law other than S = B min ln: the direct column "
                      f"solver (the only one for this law) costs ~ n^3 per cell, minutes "
                      f"for a transient above {DIRECT_UP_TO} classes; fewer classes or the "
                      "log-ratio law run faster", RuntimeWarning, stacklevel=3)
    return method


def layer_closures(D: Any = None, diffusion: DiffusionClosure | float | None = None,
                   B: Any = None, law: PercolationLaw | SizeDensityLaw | None = None,
                   segregation: SegregationClosure | None = None,
                   species: SpeciesMixture | None = None) -> Closures:
    """A fed layer's closures from its keywords, one meaning each.

    For a mixture of ``species`` (size and density) the segregation closure is
    :class:`~fipy_seg.physics.closures.SpeciesLaw` of ``law``, a SizeDensityLaw on those
    species (by default Duan et al. 2021); ``B`` and ``segregation`` are refused.

    Diffusion: ``D`` [m^2/s], a constant (:class:`~fipy_seg.physics.closures.
    ConstantDiffusion`), or ``diffusion``, a closure (or a number, the same constant);
    exactly one of the two. Segregation: ``segregation``, a closure; or else ``law``, a
    size-only law S(a_i, a_j) [m] (a :class:`~fipy_seg.physics.percolation.LogRatioLaw` is
    :class:`~fipy_seg.physics.closures.ConstantB`, any other callable
    :class:`~fipy_seg.physics.closures.SizeLaw`; it overrides ``B``); or else ``B``, the
    prefactor of eq. 2.3 (``ConstantB(B)``, 0.26 when None).
    """
    if diffusion is None:
        if D is None:
            raise TypeError("D must be a number [m^2/s] (a constant diffusivity), or give "
                            "diffusion= (a closure); got neither")
        diffusion = ConstantDiffusion(D)
    elif D is not None:
        raise ValueError("give D= (a constant diffusivity) or diffusion= (a closure), not both")
    if species is not None:
        if segregation is not None:
            raise ValueError("segregation= takes a closure of the size-only law; a "
                             "SpeciesMixture's segregation is its SizeDensityLaw (law=)")
        segregation = SpeciesLaw(prepare_species(species, None, B, law)[1])
    elif segregation is not None:
        if B is not None or law is not None:
            raise ValueError("give segregation= (a closure) or B= / law= (eq. 2.3's prefactor, "
                             "a size-only law), not both")
    elif law is not None:
        if not callable(law):
            raise TypeError(f"law must be a callable S(a_i, a_j), got {type(law).__name__}")
        segregation = as_segregation(law)
    else:
        segregation = ConstantB() if B is None else ConstantB(B)
    return Closures(diffusion, segregation)


ALONG = ("linear", "upwind")
"""Face values along the layer: the positive linear upwind extrapolation (second order), or
upwinding (first order)."""

PROBE_TIMES = tuple(np.concatenate([[0.0], np.geomspace(1e-4, 1e6, 61),
                                    np.arange(1, 1201) * 0.05]).tolist())
"""Times [s] at which a feed or rate given as a function is evaluated for the problem's
fingerprint: a checkpoint made with one function is refused with another that differs at any
of these times (every 0.05 s up to 60 s, and from 1e-4 s to 1e6 s on a log scale)."""


class LayerProblem(Immutable):
    """A fed flowing layer: geometry, mixture, closures and scheme options, validated once.

    Subclasses (:class:`~fipy_seg.geometries.heap.HeapProblem`,
    :class:`~fipy_seg.geometries.cone.ConeProblem`) build the geometry from their own
    parameters and call :meth:`_setup`; afterwards the problem cannot be changed (assigning
    an attribute raises ``AttributeError``).

    Attributes
    ----------
    geometry : LayerGeometry
        The (graded) grid and kinematics.
    classes : SizeClasses
        Diameters [m] and the feed's volume fractions at t = 0.
    closures : Closures
        The segregation and diffusion closures (:func:`layer_closures`).
    law : PercolationLaw
        The size-only law of the segregation closure's factored form S = b law(a_i, a_j)
        [m] (``factored``); ``s`` is its matrix. b, like D, is evaluated on the faces
        across the layer (:meth:`face_closures`).
    density, solid_fraction, angle : float
        The grains' material density [kg/m^3], their packing fraction in the layer and the
        slope of its free surface [degrees]: the lithostatic state the closures see.
    fitted : bool
        Fitted shared weights across the layer (second order) or upwinding.
    along : {"linear", "upwind"}
        Face values along the layer (:data:`ALONG`).
    column_solver : {"direct", "krylov"}
        The column solver ``method`` resolved to.
    """

    kind: ClassVar[str]
    result_type: ClassVar[type[LayerResult]]
    columns_name: ClassVar[str]
    """The name of the cells along the layer in the record ("nx", "nr")."""
    geometry: LayerGeometry

    def _setup(self, geometry: LayerGeometry, diameters: Any, feed_fractions: Any,
               closures: Closures, rate: Any, grading: Any, widths: Any, heights: Any,
               fitted: Any, along: Any, method: Any, inputs: dict[str, Any], *,
               density: Any, solid_fraction: Any, angle: Any, streamwise: Any = False) -> None:
        first = feed_fractions(0.0) if callable(feed_fractions) else feed_fractions
        if isinstance(diameters, SpeciesMixture):
            # one class per species (diameters may repeat); its law is the closure's
            self.species: SpeciesMixture | None = diameters
            if feed_fractions is not None and not callable(feed_fractions):
                raise ValueError("feed_fractions must be None (the SpeciesMixture's own "
                                 "fractions) or a function of time for a SpeciesMixture")
            if first is not None:
                first = check.fractions("feed_fractions(0)", first, n=diameters.n)
            self.classes = SizeClasses(diameters.diameters.copy(),
                                       diameters.fractions.copy() if first is None else first)
        else:
            self.species = None
            # the segregation closure gives S below
            self.classes = mixture_classes(
                diameters, first,
                "feed_fractions(0)" if callable(feed_fractions) else "feed_fractions")
        self.closures = closures
        if not callable(getattr(closures.segregation, "factored", None)):
            raise TypeError(f"segregation {type(closures.segregation).__name__} has no "
                            "factored(state, diameters, c): the heap and the cone need S as a "
                            "size-only law times a factor per point")
        self.density = check.positive("density", density, "kg/m^3")
        self.solid_fraction = check.in_range("solid_fraction", solid_fraction, 0.0, 1.0,
                                             closed=(False, True))
        self.angle = check.in_range("angle", angle, 0.0, 90.0, "degrees", closed=(True, False))
        if rate is not None:
            check.function("rate", rate)
        self.fitted = check.flag("fitted", fitted)
        self.along = check.choice("along", along, ALONG)
        self.method = check.choice("method", method, METHODS)
        # the inlet face of the grid as given (uniform unless the user's), for the grading
        self.law, inlet = self._closures(self._state(geometry.z_edges, geometry.inlet_shear()))
        if isinstance(self.law, SizeDensityLaw):
            # S(c): the schemes take the law where they take a constant S matrix
            self.s: NDArray | SizeDensityLaw = self.law
        else:
            self.s = s_matrix(self.classes.diameters, self.law)
            check_monotonic(self.classes.diameters, self.s)
        self.column_solver = choose_method(method, self.classes.n, self.law)
        self.streamwise = check.flag("streamwise", streamwise)
        if self.streamwise:
            if not isinstance(closures.diffusion, ConstantDiffusion):
                raise ValueError("streamwise=True takes a constant D (D=...), got the "
                                 f"diffusion closure {closures.diffusion!r}")
            if self.column_solver != "direct":
                raise ValueError("streamwise=True takes method='direct' (the Krylov column "
                                 f"solver has no streamwise coupling); {self.classes.n} "
                                 f"classes chose {self.column_solver!r}")
        s_max = float(s_bound(self.s).max())
        self.first_cell = grade(geometry, grading,
                                s_max if inlet.factor is None else s_max * inlet.factor,
                                inlet.diffusivity, widths is None, heights is None)
        check.problem_size(geometry.nx * geometry.nz, self.classes.n, BYTES_PER_UNKNOWN,
                           False, "")
        self.geometry = geometry
        self._feed, self._rate = feed_fractions, rate
        self._fluxes = lru_cache(maxsize=8)(geometry.fluxes)
        self._faces = lru_cache(maxsize=8)(self._face_closures)
        # the fitted ranges, once: on the nominal feed's state (rate 1), not per face or rate
        closures.segregation.check(self._face_state(1.0), self.classes.diameters)
        if callable(feed_fractions) and follows_the_composition(closures):
            self._warn_of_a_changing_feed()
        diffusion = closures.diffusion
        # the grid's cells as graded: the record says what was solved
        self._record = dict(inputs, **{self.columns_name: geometry.nx},
                            D=diffusion.D if isinstance(diffusion, ConstantDiffusion) else None,
                            diffusion=repr(diffusion), segregation=repr(closures.segregation),
                            law=repr(self.law), density=self.density,
                            solid_fraction=self.solid_fraction, angle=self.angle,
                            nz=geometry.nz,
                            grading=grading if isinstance(grading, str) else float(grading),
                            first_cell=self.first_cell, own_widths=widths is not None,
                            own_heights=heights is not None, fitted=self.fitted,
                            along=self.along, method=self.method,
                            column_solver=self.column_solver,
                            time_dependent_feed=self.time_dependent,
                            **({"streamwise": True} if self.streamwise else {}))
        self._freeze()

    def _warn_of_a_changing_feed(self) -> None:
        """ClosureWarning where the feed's composition at :data:`PROBE_TIMES` leaves its
        composition at t = 0, which the closures are evaluated at (docs/model.md)."""
        first = self.classes.fractions
        moved = max(float(np.abs(self.feed(t) - first).max()) for t in PROBE_TIMES)
        if moved > 1e-12:
            warnings.warn(f"the feed's composition changes in time (by up to {moved:.3g} in a "
                          f"volume fraction) but the closures "
                          f"{type(self.closures.segregation).__name__} and "
                          f"{type(self.closures.diffusion).__name__} are evaluated at its "
                          "composition at t = 0 (docs/model.md, 'At the feed's composition')",
                          ClosureWarning, stacklevel=4)

    # -- the closures on the faces -----------------------------------------------------
    def _state(self, z: NDArray, gammadot: NDArray) -> LocalState:
        """The layer's state at points z [m] (the last axis of ``gammadot`` [1/s]) under
        its own weight: lithostatic from the free surface z = 0 with the grains' density,
        packing and slope, and the mean diameter of the feed, sum_i f_i a_i (docs/model.md:
        the closures see the feed's composition, not the local one)."""
        a = self.classes.diameters
        return LocalState.lithostatic(z, 0.0, gammadot, density=self.density,
                                      solid_fraction=self.solid_fraction, angle=self.angle,
                                      mean_diameter=float(a @ self.classes.fractions))

    def _closures(self, state: LocalState) -> tuple[PercolationLaw, FaceClosures]:
        """The segregation closure's size-only law, and b and D at the state's points, all
        at the feed's composition (at t = 0)."""
        a, f = self.classes.diameters, self.classes.fractions
        law, factor = self.closures.segregation.factored(state, a, f, warn=False)
        c = f.reshape((-1,) + (1,) * len(state.shape))
        return law, FaceClosures(self.closures.diffusion.value(state, c, a), factor)

    def _face_state(self, rate: float) -> LocalState:
        """The state on the interior z faces (nx, nz - 1) at feed-rate factor ``rate``: the
        shear rate scales with it, the pressure does not."""
        return self._state(self.geometry.z_edges[1:-1], self._fluxes(rate).shear)

    def _face_closures(self, rate: float) -> FaceClosures:
        return self._closures(self._face_state(rate))[1]

    def face_closures(self, t: float) -> FaceClosures:
        """b and D on the interior z faces at time t: they follow the feed rate in force
        (a shear-rate closure's D vanishes with it)."""
        return self._faces(self.rate(t))

    # -- the feed ----------------------------------------------------------------------
    @property
    def time_dependent(self) -> bool:
        """Whether the feed composition or rate is a function of time."""
        return callable(self._feed) or self._rate is not None

    def feed(self, t: float) -> NDArray:
        """The feed's volume fractions at time t [s] (checked when given as a function)."""
        if callable(self._feed):
            return check.fractions(f"feed_fractions({t:g})", self._feed(t), n=self.classes.n)
        return self.classes.fractions

    def rate(self, t: float) -> float:
        """The factor on the nominal feed rate at time t [s] (1 without ``rate``)."""
        if self._rate is None:
            return 1.0
        return check.nonnegative(f"rate({t:g})", self._rate(t))

    def fluxes(self, t: float) -> LayerFluxes:
        """The scheme's face fluxes at time t: the kinematics follow the feed rate."""
        return self._fluxes(self.rate(t))

    def inflow(self, t: float) -> NDArray:
        """Volume flux of each class fed in at time t (n,) [m^3/s per unit width/radian]."""
        return self.fluxes(t).qx[0].sum() * self.feed(t)

    def outflow(self, y: NDArray, t: float) -> NDArray:
        """Volume flux of each class into the bed per column (n, nx) at state y."""
        return self.fluxes(t).base_outflow(y)

    # -- record and fingerprint ------------------------------------------------------------
    @property
    def record(self) -> dict[str, Any]:
        """The problem's parameters as plain values (a result's ``parameters``); a record,
        never read to decide anything."""
        return dict(self._record)

    def fingerprint(self) -> str:
        """A hash of the record, the grid and the feed (a function's values at
        :data:`PROBE_TIMES`): checkpoints of another problem are refused."""
        feed = [self.feed(t).tolist() for t in PROBE_TIMES] if callable(self._feed) \
            else self.classes.fractions.tolist()
        rate = [self.rate(t) for t in PROBE_TIMES] if self._rate is not None else None
        key = {"kind": self.kind, **self._record, "feed": feed, "rate": rate,
               "edges": self.geometry.edges.tolist(), "z_edges": self.geometry.z_edges.tolist(),
               "diameters": self.classes.diameters.tolist()}
        if self.species is not None:
            key["densities"] = self.species.densities.tolist()
        return fingerprint(key)

    # -- pieces of the solves --------------------------------------------------------------
    def scheme(self, rate: float = 1.0, tol: float = 1e-11) -> LayerScheme:
        """The numpy scheme of the layer at feed-rate factor ``rate``."""
        krylov = (self.classes.diameters, self.law.B) if self.column_solver == "krylov" \
            else None
        faces = self._faces(rate)
        return LayerScheme(self._fluxes(rate), self.s, faces.diffusivity.T,
                           method=self.column_solver, law=krylov, rtol=tol, fitted=self.fitted,
                           second_order=self.along == "linear",
                           factor=None if faces.factor is None else faces.factor.T,
                           streamwise=self.streamwise_conductances())

    def streamwise_conductances(self) -> NDArray | None:
        """K = D A / d of the x faces between neighbouring columns (nz, nx - 1): A the face
        area in the area measure (height, times r for the cone), d the distance of the two
        column centres; None without streamwise diffusion."""
        if not self.streamwise:
            return None
        g = self.geometry
        x = g.x
        area = np.outer(g.heights, g.measure(g.edges[1:-1]))              # (nz, nx - 1)
        return self.closures.diffusion.D * area / np.diff(x)[None, :]

    def initial_state(self, initial: Any) -> NDArray:
        """``initial`` checked (volume fractions on the grid's cells), or the feed at t = 0
        everywhere; shape (n, nz, nx)."""
        g, n = self.geometry, self.classes.n
        if initial is None:
            return np.broadcast_to(self.classes.fractions[:, None, None],
                                   (n, g.nz, g.nx)).copy()
        initial = check.real_array("initial", initial).reshape(-1)
        if initial.size != n * g.nz * g.nx:
            raise ValueError(f"initial must hold (classes, rows, columns) = {(n, g.nz, g.nx)} "
                             f"values (the grid's cells: a result's .phi has this shape; "
                             f"grading='uniform' gives nz x nx), got {initial.size}")
        initial = initial.reshape(n, g.nz, g.nx)
        if initial.min() < 0 or np.abs(initial.sum(axis=0) - 1).max() > 1e-8:
            raise ValueError("initial must be volume fractions: >= 0 and summing to 1 in every "
                             f"cell (min {initial.min():.3g}, largest sum error "
                             f"{np.abs(initial.sum(axis=0) - 1).max():.3g})")
        return initial

    def result(self, phi: NDArray, parameters: dict, diagnostics: dict,
               **extra: Any) -> LayerResult:
        """A result of this problem: the grid with the nominal feed's kinematics (rate 1),
        and the closures at its cell centres, evaluated on the lithostatic state the faces
        are given (:meth:`_state`) with the grid's shear rate: the segregation factor b
        (S = b s; None when it is 1) and D [m^2/s], one value per cell in the grid's order."""
        g = self.geometry
        phi = np.asarray(phi).reshape(self.classes.n, g.nz, g.nx)
        grid = g.grid()
        # the grid's cells flatten (nz, nx); the state has z on its last axis, (nx, nz)
        cells = self._closures(self._state(g.z, grid.shear.reshape(g.nz, g.nx).T))[1]
        return self.result_type(grid=grid, phi=phi, classes=self.classes,
                                parameters=parameters,
                                diagnostics={**diagnostics, **mixture_diagnostics(phi)},
                                **({"s": self.s} if self.species is None
                                   else {"species_law": self.law}),
                                deposition_rate=g.deposition_rate(),
                                segregation_factor=None if cells.factor is None
                                else cells.factor.T.ravel(),
                                diffusivity=cells.diffusivity.T.ravel(), **extra)


def solve_layer_steady(problem: LayerProblem, tol: float = 1e-11) -> LayerResult:
    """The steady state of a fed layer, marched column by column with Newton's method
    (:meth:`~fipy_seg.schemes.flowing_layer.LayerScheme.march`); ``tol`` is each column's
    scaled Newton residual."""
    tol = check.positive("tol", tol)
    scheme = problem.scheme(1.0, tol)
    phi, rep = scheme.march(problem.classes.fractions)
    inflow = problem.inflow(0.0)
    outflow = scheme.base_outflow(phi).sum(axis=1)
    diagnostics = {"newton_iterations": rep.iterations,
                   "max_newton_iterations_per_column": rep.max_iterations,
                   "residual": rep.residual, "repaired_columns": rep.repaired_columns,
                   "gmres_iterations": rep.gmres_iterations,
                   **({"streamwise_sweeps": rep.sweeps} if problem.streamwise else {}),
                   "mass_balance": ((outflow - inflow) / np.maximum(inflow, 1e-300)).tolist()}
    parameters = dict(problem.record, solve=f"{problem.kind}-steady-march", tol=tol)
    return problem.result(phi, parameters, diagnostics)


class LayerTransient:
    """A fed layer on the numpy engine, as a :class:`fipy_seg.stepping.trbdf2.TransientSystem`:
    V dc/dt + R(c, t) = 0 with the feed composition and rate of time t; each implicit stage
    is one Newton solve of the layer (:meth:`~fipy_seg.schemes.flowing_layer.LayerScheme.stage`)
    to the scaled residual ``tol`` and, with ``rate`` > 0, to a residual of at most ``rate``
    V in every cell (:func:`~fipy_seg.stepping.settings.resolved_rate`); with ``tolerances``
    (atol, rtol: the engine's ``settle`` times the run's), each step's first stage may stop
    once it is within them
    (:meth:`~fipy_seg.schemes.flowing_layer.LayerScheme.settled_stage`)."""

    is_root = True

    def __init__(self, problem: LayerProblem, tol: float, rate: float = 0.0,
                 tolerances: tuple[float, float] | None = None) -> None:
        g = problem.geometry
        self.problem, self.rate, self.tolerances = problem, rate, tolerances
        self.time_dependent_feed = problem.time_dependent
        self.mass = np.broadcast_to(g.volumes.T, (problem.classes.n, g.nz, g.nx))
        # the kinematics scale with the feed rate: one scheme per rate met (cached)
        self._scheme = lru_cache(maxsize=8)(lambda r: problem.scheme(r, tol))
        self.report = MarchReport()

    def residual(self, y: NDArray, t: float) -> NDArray:
        p = self.problem
        return self._scheme(p.rate(t)).residual(y, p.feed(t))

    def stage(self, sigma: float, rhs: NDArray, guess: NDArray, t: float) -> NDArray:
        p = self.problem
        return self._scheme(p.rate(t)).stage(p.feed(t), sigma, rhs, guess, self.report,
                                             self.rate)

    def settled_stage(self, sigma: float, rhs: NDArray, guess: NDArray, t: float
                      ) -> tuple[NDArray, NDArray]:
        """(y, R(y, t)) of a stage that may stop within ``tolerances`` of its solution; the
        exact stage and its stage equation's R without them."""
        p = self.problem
        return self._scheme(p.rate(t)).settled_stage(p.feed(t), sigma, rhs, guess,
                                                     self.tolerances, self.report, self.rate)

    def outflow(self, y: NDArray, t: float) -> NDArray:
        return self.problem.outflow(y, t)

    def inflow(self, t: float) -> NDArray:
        return self.problem.inflow(t)

    def counts(self) -> StageCounts:
        return StageCounts(newton_iterations=self.report.iterations,
                           gmres_iterations=self.report.gmres_iterations)


def _fipy_system(problem: LayerProblem, engine: FipyEngine):
    from fipy_seg.backends.fipy.engine import layer_stages

    g = problem.geometry
    system = layer_stages(g.edges, g.z_edges, problem.kind == "cone", problem.s,
                          problem.fluxes, problem.face_closures, problem.feed, problem.fitted,
                          problem.along, engine.sweep_tol, engine.max_sweeps,
                          problem.outflow, problem.inflow,
                          problem.closures.diffusion.D if problem.streamwise else None)
    system.time_dependent_feed = problem.time_dependent
    return system


def bed_from_layers(geom: LayerGeometry, layers: list[LaidLayer]) -> Bed | None:
    """The deposited bed from the run's layers (start, end, volume (n, nx), fed (n,));
    None without deposit.

    Layers with nothing in them before the first deposit and after the last are left out;
    those between (the feed paused) stay, with zero thickness and zero fractions, so that
    every layer keeps its own start and end time. The bed keeps what was fed while each
    layer was laid where the run knew it for every layer."""
    filled = [k for k, x in enumerate(layers) if np.asarray(x.volume).sum() > 0]
    if not filled:
        return None
    layers = layers[filled[0]:filled[-1] + 1]
    volume = np.stack([x.volume for x in layers], axis=1)               # (n, layers, nx)
    fed = None
    if all(x.fed is not None for x in layers):
        fed = np.stack([x.fed for x in layers], axis=1)                  # (n, layers)
        fed = fed if np.isfinite(fed).all() else None
    base = geom.measure(geom.x) * geom.widths
    thickness = volume.sum(axis=0) / base                                # (layers, nx)
    phi = volume / np.maximum(volume.sum(axis=0), 1e-300)
    top = np.cumsum(thickness, axis=0)
    mid = (top - 0.5 * thickness) @ base / base.sum()
    times = np.array([layers[0].start] + [x.end for x in layers])
    return Bed(along=geom.x, length=geom.length, time=times, height=mid, thickness=thickness,
               phi=phi, fed=fed)


def solve_layer_transient(problem: LayerProblem, t_end: Any, steady_tol: Any = None,
                          initial: Any = None, engine: str | Engine = "numpy",
                          settings: MarchSettings | None = None,
                          trackers: Iterable[Tracker] = (), **options: Any) -> LayerResult:
    """Transient of a fed layer from ``initial`` (default: the feed everywhere) to ``t_end``
    [s] or until max |dc/dt| < ``steady_tol`` [1/s], on the ``engine``'s stage solver
    ("numpy" or "fipy", or an engine object of :mod:`fipy_seg.stepping.engines`), with
    ``settings`` and ``options`` (the engine's settings and fields of
    :class:`~fipy_seg.stepping.settings.MarchSettings`) and a user's own ``trackers``
    (:class:`~fipy_seg.stepping.trackers.Tracker`). The result's grid holds the kinematics
    of the nominal feed (rate 1)."""
    t_end, steady_tol = check_run_length(t_end, steady_tol, "s")
    engine, settings = run_settings(engine, settings, options)
    g, n = problem.geometry, problem.classes.n
    y0 = problem.initial_state(initial)
    stage_tol = engine.stage_tol(settings.rtol, settings.atol)
    parameters = dict(problem.record, solve=f"{problem.kind}-transient", engine=engine.name,
                      tol=stage_tol, t_end=t_end, steady_tol=steady_tol,
                      **({"settle": engine.settle} if isinstance(engine, NumpyEngine) else {}))
    system = (LayerTransient(problem, stage_tol, resolved_rate(steady_tol),
                             (engine.settle * settings.atol, engine.settle * settings.rtol)
                             if engine.settle > 0 else None)
              if isinstance(engine, NumpyEngine)
              else _fipy_system(problem, engine))
    writer = None
    if settings.series is not None and system.is_root:
        template = problem.result(y0, parameters, {})
        mesh = g.grid().meshio()
        # a resumed run continues its series: the frames before the checkpoint stay
        writer = SeriesWriter(settings.series, resume=settings.resume)

    def on_output(t: float, y: NDArray) -> None:
        # each frame's segregation index against the feed entering at its time
        if writer is not None:
            writer.write_frame(t, mesh, template.cell_data(y, problem.feed(t)))

    y, rep = integrate(system, y0, t_end, steady_tol, settings, engine,
                       key=problem.fingerprint(), on_output=on_output, trackers=trackers)
    diagnostics = rep.diagnostics(system.counts())
    inventory = [(v * g.volumes.T).sum(axis=(1, 2)) for v in (y0, y)]
    fed = np.array(diagnostics["fed_volume"])
    gain = np.array(diagnostics["deposited_volume"]) + inventory[1] - inventory[0]
    diagnostics["conservation_error"] = ((gain - fed) / np.maximum(fed, 1e-300)).tolist()
    result = problem.result(y, parameters, diagnostics, bed=bed_from_layers(g, rep.layers))
    if writer is not None:
        result.diagnostics["series"] = str(writer.path)
    if rep.frames:
        result.history = np.array(rep.frames).reshape(-1, n, g.nz, g.nx)
        result.history_axis = np.array(rep.times)
        result.history_name = "t"
    return result
