"""Polydisperse chute flow (paper section 3): c(z, a) across a flowing layer of depth delta.

Dimensionless variables (eq. 3.6): zeta = z/delta in [-1, 0], a/d0, S/d0, and

    Gamma = d0 gammadot delta / D                   (see :func:`gamma_number` for SI inputs)

with gammadot the depth-averaged shear rate. The segregation-diffusion balance per class is

    d phi_i / d t + Gamma d/d zeta ( g(zeta) phi_i sum_j S_ij phi_j ) = d^2 phi_i / d zeta^2,

time in units of delta^2 / D, g the profile's shear factor (:mod:`fipy_seg.physics.kinematics`).

Three solvers, all on the same discretisation (:mod:`fipy_seg.schemes.pairflux`):

* :func:`solve_steady`: direct Newton solve of the steady state with the mass (eq. 3.9) or
  flux (eq. 3.7) constraint; fast; second order in the cell size.
* :func:`solve_periodic`: a transient from well mixed with no-flux walls (a periodic chute);
  its long-time limit satisfies the mass constraint.
* :func:`solve_marching`: a march down a long chute from a well-mixed inlet, x playing the
  role of time, ``u(zeta) d phi/dx + ... = ...`` with x in units of u_s delta^2 / D (u_s the
  surface velocity); its far-downstream limit satisfies the flux constraint.

A :class:`ChuteProblem` holds the mixture, the closures, the profile, the grid and the
scheme options, validated once; :func:`steady` and :func:`transient` solve it, and the three
functions above are conveniences that build it. The transients take adaptive TR-BDF2 steps
(:mod:`fipy_seg.stepping.trbdf2`) whose implicit stages are solved by the numpy cell solver
(``engine="numpy"``, the default) or by FiPy sweeps (``engine="fipy"``,
:mod:`fipy_seg.backends.fipy.engine`; the MPI route). Only the FiPy engine imports FiPy.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, fields
from functools import cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from fipy_seg.base import checks as check
from fipy_seg.base.immutable import Immutable
from fipy_seg.physics.closures import (
    DiffusionClosure,
    LocalState,
    SegregationClosure,
    SpeciesLaw,
    as_diffusion,
    as_segregation,
)
from fipy_seg.physics.kinematics import (
    GRAIN_DENSITY,
    SOLID_FRACTION,
    ChuteProfile,
    chute_profile,
    gamma_number,
)
from fipy_seg.physics.mixture import mixture_classes, prepare_mixture, prepare_species
from fipy_seg.physics.percolation import LogRatioLaw, PercolationLaw, check_monotonic, s_matrix
from fipy_seg.physics.sizes import SizeClasses
from fipy_seg.physics.species import SizeDensityLaw, SpeciesMixture
from fipy_seg.results.grid import Grid, uniform_edges
from fipy_seg.results.result import ChuteResult, mixture_diagnostics
from fipy_seg.schemes.chute_cells import (
    ChuteCells,
    KrylovZeroFluxSystem,
    ZeroFluxSystem,
    layer_peclet,
    solve_zero_flux,
)
from fipy_seg.stepping.engines import Engine, NumpyEngine
from fipy_seg.stepping.settings import (
    MarchSettings,
    check_run_length,
    march_settings,
    resolved_rate,
    run_settings,
    split_run_options,
)
from fipy_seg.stepping.trackers import Tracker
from fipy_seg.stepping.trbdf2 import StageCounts, fingerprint, integrate

__all__ = ["ChuteProblem", "steady", "transient", "solve_steady", "solve_periodic",
           "solve_marching", "gamma_number", "CONSTRAINTS", "MIN_CELLS"]

CONSTRAINTS = ("mass", "flux")
"""``"mass"``: eq. 3.9, a periodic chute; ``"flux"``: eq. 3.7, a long chute with inflow."""

MIN_CELLS = 8
"""Fewest cells across the layer any chute solver accepts."""

DEFAULT_CELLS = 100
"""Fewest cells of the automatic default (see :func:`default_cells`)."""

BYTES_PER_UNKNOWN = 64.0
"""Memory per cell and class, times the classes for the direct solver (its Jacobian holds
dense n x n blocks, and the banded LU of a Newton step about 4-5 n entries of 12 bytes per
unknown: measured for 3-50 classes)."""


def default_cells(s: np.ndarray | SizeDensityLaw, Gamma: float,
                  shear: Callable[[np.ndarray], np.ndarray],
                  diffusivity: Callable[[np.ndarray], np.ndarray] | None = None) -> int:
    """Cells for a given problem: at least :data:`DEFAULT_CELLS`, and enough that the largest
    pair Peclet number per cell, Gamma max|S_ij| max g / cells (for S(c), the largest over
    0 <= c <= 1)
    (:func:`~fipy_seg.schemes.chute_cells.layer_peclet` / cells), is at most 1 (rounded up to
    a multiple of 8 so the grid sequence of the steady solver has several levels)."""
    need = float(np.ceil(layer_peclet(s, Gamma, shear, diffusivity)))
    return max(DEFAULT_CELLS, _multiple_of_8(need))


def _multiple_of_8(cells: float) -> int:
    return -(-int(np.ceil(cells)) // 8) * 8


KRYLOV_FROM = 41
"""``method="auto"`` uses the Newton-Krylov path from this many classes up."""

KRYLOV_CELLS = 1.5
"""The Krylov path's shared face weight is more diffusive than per-pair weights (errors about
2.5x larger at equal cells, measured): its default cells are this factor more."""


CHUTE_ANGLE = 28.0
"""Inclination of the paper's DEM chute [degrees] (section 3.2), :class:`ChuteFlow`'s
default."""


@dataclass(frozen=True)
class ChuteFlow:
    """The dimensional flow a chute's closures see (:class:`ChuteProblem` ``flow=``).

    At z/delta = zeta the state is lithostatic from the free surface,
    p = phi rho g cos(theta) delta (-zeta), with the shear rate gammadot_m g(zeta) of the
    problem's profile (:meth:`~fipy_seg.physics.closures.LocalState.lithostatic`) and the
    mixture's mean diameter d0 sum_i f_i a_i.

    Attributes
    ----------
    depth : float
        Layer depth delta [m].
    shear_rate : float
        Depth-averaged shear rate gammadot_m [1/s].
    d0 : float
        The length the problem's diameters are in units of [m].
    density, solid_fraction, angle : float
        Material density of the grains [kg/m^3], their packing fraction, the inclination
        [degrees] (2500, 0.6, 28: the paper's chute).
    """

    depth: float
    shear_rate: float
    d0: float
    density: float = GRAIN_DENSITY
    solid_fraction: float = SOLID_FRACTION
    angle: float = CHUTE_ANGLE

    def __post_init__(self) -> None:
        for name, unit in (("depth", "m"), ("shear_rate", "1/s"), ("d0", "m"),
                           ("density", "kg/m^3")):
            object.__setattr__(self, name, check.positive(name, getattr(self, name), unit))
        object.__setattr__(self, "solid_fraction", check.in_range(
            "solid_fraction", self.solid_fraction, 0.0, 1.0, closed=(False, True)))
        object.__setattr__(self, "angle", check.in_range("angle", self.angle, 0.0, 90.0,
                                                         "degrees", closed=(True, False)))

    def state(self, zeta: ArrayLike, profile: ChuteProfile, mean_diameter: float
              ) -> LocalState:
        """The state at zeta = z/delta in [-1, 0]: one point (a scalar or a 1-point array)
        or a strictly monotonic 1-D array, the state of zeta's shape.

        d gammadot/dz is a difference between neighbouring points
        (:meth:`~fipy_seg.physics.closures.LocalState.lithostatic`); a lone point takes it
        against a partner :data:`LONE_POINT_STEP` deeper (higher at the base).
        """
        zeta = np.asarray(zeta, float)
        if zeta.size != 1:
            return self._lithostatic(zeta, profile, mean_diameter)
        z = float(zeta.item())
        step = LONE_POINT_STEP if z - LONE_POINT_STEP >= -1.0 else -LONE_POINT_STEP
        pair = self._lithostatic(np.array([z, z - step]), profile, mean_diameter)
        return LocalState(**{f.name: _first_point(getattr(pair, f.name), zeta.shape)
                             for f in fields(LocalState)})

    def _lithostatic(self, zeta: np.ndarray, profile: ChuteProfile, mean_diameter: float
                     ) -> LocalState:
        return LocalState.lithostatic(zeta * self.depth, 0.0,
                                      self.shear_rate * np.asarray(profile.shear(zeta), float)
                                      * np.ones_like(zeta),
                                      density=self.density, solid_fraction=self.solid_fraction,
                                      angle=self.angle, mean_diameter=mean_diameter)


LONE_POINT_STEP = 1e-6
"""Distance in z/delta from a lone point of :meth:`ChuteFlow.state` to the partner its
d gammadot/dz is taken against (only a closure that reads the shear-rate gradient sees it;
none of the built-in closures a chute takes does)."""


def _first_point(value: Any, shape: tuple[int, ...]) -> Any:
    """A field of a two-point state at its first point, in ``shape``; a number as it is."""
    return value[0].reshape(shape) if isinstance(value, np.ndarray) else value


REFERENCE_NODES = 64
"""Gauss-Legendre nodes of the layer mean that gives a diffusion closure's reference D_ref
(the D of Gamma; :func:`_layer_mean`)."""


def _layer_mean(f: Callable[[np.ndarray], Any]) -> float:
    """The mean of f(zeta) over the layer, int_{-1}^{0} f dzeta, with zeta = -(1 + cos t)/2:
    Gauss-Legendre in t over [0, pi] (:data:`REFERENCE_NODES` nodes, f called once on all of
    them). The substitution clusters the nodes at both ends and makes the square-root
    singularity of the Bagnold shear at the surface, sqrt(-zeta) = sin((pi - t)/2), smooth
    in t, so the rule converges spectrally on smooth profiles (1.6e-15 at 64 nodes on
    Bagnold); a kinked profile of the user's (tabulated, plug flow) gets about 1e-4, which
    cancels in a steady profile (Gamma and D/D_ref carry the same D_ref)."""
    zeta, weights = _layer_rule()
    return float(np.sum(weights * np.asarray(f(zeta), float)))


@cache
def _layer_rule() -> tuple[np.ndarray, np.ndarray]:
    """The nodes zeta and weights of :func:`_layer_mean` (computed once: numpy finds the
    Gauss-Legendre nodes as eigenvalues, 10 ms)."""
    nodes, weights = np.polynomial.legendre.leggauss(REFERENCE_NODES)
    t = 0.5 * np.pi * (nodes + 1.0)
    zeta, w = -0.5 * (1.0 + np.cos(t)), 0.25 * np.pi * weights * np.sin(t)
    zeta.setflags(write=False)
    w.setflags(write=False)
    return zeta, w


@dataclass(frozen=True)
class _ChuteClosures:
    """A chute's closures as functions of zeta = z/delta (a scalar or points, each result
    of zeta's shape) at the feed's composition: the segregation closure's factor
    :meth:`factor` b(zeta) (None: 1) and the diffusion closure's :meth:`diffusivity` D(zeta)
    [m^2/s] and :meth:`relative_diffusivity` D(zeta)/D_ref (what the diffusion fluxes carry).

    ``d_ref`` is D_ref [m^2/s], the D of Gamma; None (with a diffusion closure) computes it
    as the layer mean of the closure's D (:func:`_layer_mean`)."""

    flow: ChuteFlow
    profile: ChuteProfile
    classes: SizeClasses
    segregation: SegregationClosure
    diffusion: DiffusionClosure | None
    d_ref: float | None = None

    def __post_init__(self) -> None:
        if self.d_ref is None:
            object.__setattr__(self, "d_ref", _layer_mean(self.diffusivity))

    def _state(self, zeta: ArrayLike) -> LocalState:
        mean = self.flow.d0 * float(self.classes.diameters @ self.classes.fractions)
        return self.flow.state(zeta, self.profile, mean)

    def factor(self, zeta: ArrayLike) -> np.ndarray | None:
        """b(zeta), the segregation closure's factor (None where it has none)."""
        a = self.classes.diameters * self.flow.d0
        return self.segregation.factored(self._state(zeta), a, self.classes.fractions,
                                         warn=False)[1]

    def diffusivity(self, zeta: ArrayLike) -> np.ndarray:
        """D(zeta) [m^2/s] of the diffusion closure."""
        a = self.classes.diameters * self.flow.d0
        return self.diffusion.value(self._state(zeta), self.classes.fractions, a)

    def relative_diffusivity(self, zeta: ArrayLike) -> np.ndarray:
        """D(zeta)/D_ref of the diffusion closure."""
        return self.diffusivity(zeta) / self.d_ref


def _chute_closures(classes: SizeClasses, profile: ChuteProfile, flow: ChuteFlow | None,
                    segregation: Any, diffusion: Any, B: Any, law: Any, Gamma: Any,
                    species_law: SizeDensityLaw | None = None
                    ) -> tuple[_ChuteClosures, Any, Any, float]:
    """(closures, S/d0, the size-only law [m], Gamma) of a chute given closures; for
    species (``species_law``, then only ``diffusion`` is a closure) S is that law."""
    if flow is None:
        raise ValueError("segregation= and diffusion= need flow=ChuteFlow(depth=..., "
                         "shear_rate=..., d0=...): the dimensional state they see")
    if not isinstance(flow, ChuteFlow):
        raise TypeError(f"flow must be a ChuteFlow, got {type(flow).__name__}")
    if segregation is not None and (B is not None or law is not None):
        raise ValueError("give segregation= (a closure) or B= / law= (eq. 2.3's prefactor, "
                         "a size-only law), not both")
    closure = SpeciesLaw(species_law) if species_law is not None else as_segregation(
        segregation if segregation is not None else law if law is not None else B)
    a = classes.diameters * flow.d0
    faces = np.linspace(-1.0, 0.0, 201)
    mean = flow.d0 * float(classes.diameters @ classes.fractions)
    state = flow.state(faces, profile, mean)
    closure.check(state, a)
    size_law, _ = closure.factored(state, a, classes.fractions, warn=False)
    if diffusion is not None:
        if Gamma is not None:
            raise ValueError("Gamma is d0 gammadot delta / D: with diffusion= (a closure) it "
                             "follows from the closure's D; give one of the two")
        diffusion = as_diffusion(diffusion)
        closures = _ChuteClosures(flow, profile, classes, closure, diffusion)
        if not closures.d_ref > 0:
            raise ValueError(f"the diffusion closure's D averages {closures.d_ref!r} over the "
                             "layer: it must be > 0 somewhere")
        gamma = flow.d0 * flow.shear_rate * flow.depth / closures.d_ref
        inside = faces[1:-1]
        d_inside = closures.diffusivity(inside)
        if np.any(d_inside <= 0):
            raise ValueError(f"the diffusion closure {diffusion!r} vanishes inside the layer "
                             f"(at z/delta = {inside[np.argmax(d_inside <= 0)]:.3g}): with no "
                             "diffusion there the steady chute is singular; choose a profile "
                             "that shears the whole layer or another closure")
    else:
        gamma = 10.0 if Gamma is None else check.positive("Gamma", Gamma)
        closures = _ChuteClosures(flow, profile, classes, closure, None,
                                  flow.d0 * flow.shear_rate * flow.depth / gamma)
    s = species_law if species_law is not None else s_matrix(a, size_law) / flow.d0
    return closures, s, size_law, gamma


def _choose_method(method: str, n: int, law: PercolationLaw, fitted: bool) -> str:
    check.choice("method", method, ("auto", "direct", "krylov"))
    eligible = isinstance(law, LogRatioLaw) and fitted
    if method == "krylov" and not eligible:
        raise ValueError("method='krylov' needs the default law S = B min ln (LogRatioLaw) "
                         "and fitted=True")
    if method == "auto":
        return "krylov" if (eligible and n >= KRYLOV_FROM) else "direct"
    return method


class ChuteProblem(Immutable):
    """A chute (module docstring): mixture, closures, velocity profile, grid and scheme
    options, validated on construction and immutable (assigning an attribute raises
    ``AttributeError``).

    Parameters
    ----------
    diameters : array_like (n,), SizeClasses or SpeciesMixture
        Dimensionless diameters a_i/d0 (n >= 2), or binned classes from
        :func:`fipy_seg.physics.sizes.bin_distribution` (then ``fractions`` is None), or
        species that differ in size and density
        (:class:`~fipy_seg.physics.species.SpeciesMixture`, diameters in units of d0, then
        ``fractions`` and ``B`` are None): each species is a class, S_ij(c) comes from
        its :class:`~fipy_seg.physics.species.SizeDensityLaw` (``law``).
    fractions : array_like (n,)
        Overall volume fractions f_i (sum 1; renormalised with a warning within 1e-6).
    Gamma : float or None
        d0 gammadot delta / D, >= 0 (> 0 with closures); None is 10, or with a diffusion
        closure d0 gammadot_m delta / D_ref with D_ref its mean over the layer (giving both
        is an error).
    constraint : {"mass", "flux"}
        Mass of each class fixed (periodic chute, eq. 3.9) or its flux (long chute, eq. 3.7).
    cells : int or None
        Cells across the layer; None (default) picks :func:`default_cells`: 100, or more
        where Gamma max|S| exceeds 100. The scheme is second order; at the default the L1
        distance between distributions, max over depth of sum_i |phi_i - phi_i,exact|,
        is about 1e-3 for 50 log-normal classes at Gamma = 200 and below 0.01 for every
        distribution of Table 1 at Gamma <= 200, n <= 50 (tested). For species whose pair
        S changes sign with the concentration, a grid much coarser than the default can
        stall Newton at the flux's kink (m = 0): keep the default or more cells.
    profile : {"linear", "bagnold"} or ChuteProfile
        Velocity profile: sets the shear factor and the flux-constraint weight.
    B : float or None
        Prefactor of the default law S = B min(a_i, a_j) ln(a_i/a_j) (eq. 2.3); None is
        0.26.
    law : callable or SizeDensityLaw, optional
        Any antisymmetric S(a_i, a_j) (dimensionless, in units of d0); overrides ``B``. For a
        SpeciesMixture, a SizeDensityLaw on its species (default: Duan et al. 2021).
    segregation : SegregationClosure, optional
        A segregation closure of the local flow (:mod:`fipy_seg.physics.closures`,
        docs/model.md "How the chute uses them"): S = b(z) s with its size-only law s (in
        units of d0) and factor b on each face; instead of ``B`` or ``law``. Needs ``flow``.
    diffusion : DiffusionClosure or float, optional
        A diffusion closure (e.g. ``ShearDiffusion()``; a number is a constant D [m^2/s]):
        D(z)/D_ref on each face, Gamma from D_ref. Needs ``flow``.
    flow : ChuteFlow, optional
        The dimensional flow the closures see (depth, shear rate, d0, density, packing,
        angle); only with ``segregation`` or ``diffusion``.
    fitted : bool
        Exponentially fitted pair fluxes (second order) or pair upwinding (first order).
    method : {"auto", "direct", "krylov"}
        "direct": Newton with the sparse LU of the dense-block Jacobian (any law; cost grows
        as n^2-n^3 in classes). "krylov": for the default law only, one fitted weight per
        face (:class:`fipy_seg.schemes.pairflux.SharedWeightLogFlux`, still second order and
        identical for two classes) and Newton-Krylov with O(n) flux and Jacobian products;
        its default cells are :data:`KRYLOV_CELLS` times more for the same accuracy. "auto"
        (default): "krylov" from :data:`KRYLOV_FROM` classes up where the law allows it,
        else "direct". ``column_solver`` holds what it resolved to.

    Raises
    ------
    TypeError, ValueError
        Naming the argument and the expected range, also for a problem too large to build
        (:func:`fipy_seg.base.checks.problem_size`).
    """

    def __init__(self, diameters: ArrayLike | SizeClasses, fractions: ArrayLike | None = None,
                 *, Gamma: float | None = None, constraint: str = "mass",
                 cells: int | None = None, profile: str | ChuteProfile = "linear",
                 B: float | None = None, law: PercolationLaw | SizeDensityLaw | None = None,
                 segregation: SegregationClosure | None = None,
                 diffusion: DiffusionClosure | float | None = None,
                 flow: ChuteFlow | None = None, fitted: bool = True,
                 method: str = "auto") -> None:
        self.profile = chute_profile(profile)
        self.closures: _ChuteClosures | None = None
        closed = segregation is not None or diffusion is not None
        if not closed and flow is not None:
            raise ValueError("flow is the state the closures see: give segregation= or "
                             "diffusion= with it")
        if isinstance(diameters, SpeciesMixture):
            if segregation is not None:
                raise ValueError("a SpeciesMixture's segregation is its SizeDensityLaw (law=); "
                                 "segregation= closures take size classes")
            self.species: SpeciesMixture | None = diameters
            self.classes, self.law = prepare_species(diameters, fractions, B, law)
            # S(c): the schemes take the law where they take a constant S matrix
            self.s: np.ndarray | SizeDensityLaw = self.law
            if diffusion is not None:
                self.closures, _, _, Gamma = _chute_closures(
                    self.classes, self.profile, flow, None, diffusion, None, None, Gamma,
                    species_law=self.law)
        elif closed:
            self.species = None
            self.classes = mixture_classes(diameters, fractions)
            self.closures, self.s, self.law, Gamma = _chute_closures(
                self.classes, self.profile, flow, segregation, diffusion, B, law, Gamma)
            check_monotonic(self.classes.diameters, self.s)
        else:
            self.species = None
            self.classes, self.s, self.law = prepare_mixture(diameters, fractions, B, law)
        self.Gamma = check.nonnegative("Gamma", 10.0 if Gamma is None else Gamma)
        if cells is not None:
            cells = check.integer("cells", cells, MIN_CELLS)
        self.constraint = check.choice("constraint", constraint, CONSTRAINTS)
        self.fitted = check.flag("fitted", fitted)
        self.method = check.choice("method", method, ("auto", "direct", "krylov"))
        self.column_solver = _choose_method(method, self.classes.n, self.law, self.fitted)
        automatic = cells is None
        if automatic:
            cells = default_cells(self.s, self.Gamma, self.shear, self.diffusion_profile)
            if self.column_solver == "krylov":
                cells = _multiple_of_8(KRYLOV_CELLS * cells)
        check.problem_size(cells, self.classes.n,
                           BYTES_PER_UNKNOWN * (self.classes.n
                                                if self.column_solver == "direct" else 1),
                           automatic, "pass cells= to set the grid explicitly")
        self.cells = int(cells)
        self._freeze()

    def shear(self, z: ArrayLike) -> np.ndarray:
        """What multiplies Gamma S in the pair fluxes at z/delta (a scalar or points): the
        profile's shear factor g(z), times the segregation closure's factor b(z) where it has
        one."""
        g = np.asarray(self.profile.shear(z), float)
        factor = None if self.closures is None else self.closures.factor(np.asarray(z, float))
        return g if factor is None else g * factor

    @property
    def diffusion_profile(self) -> Callable[[ArrayLike], np.ndarray] | None:
        """D(z)/D_ref (dimensionless) of the diffusion closure as a function of z/delta, what
        the diffusion fluxes carry on the faces, or None where D is the constant D_ref of
        Gamma."""
        if self.closures is None or self.closures.diffusion is None:
            return None
        return self.closures.relative_diffusivity

    @property
    def record(self) -> dict[str, Any]:
        """The problem's parameters as plain values (a result's ``parameters``)."""
        out = {"Gamma": self.Gamma, "cells": self.cells, "constraint": self.constraint,
               "profile": self.profile.name, "law": repr(self.law), "method": self.method,
               "column_solver": self.column_solver, "fitted": self.fitted}
        if self.closures is not None:
            c = self.closures
            out.update(segregation=repr(c.segregation), diffusion=repr(c.diffusion),
                       flow=asdict(c.flow), D_ref_m2_s=c.d_ref)
        return out

    def fingerprint(self) -> str:
        """A hash of the record and the mixture (checkpoints of another problem are
        refused)."""
        densities = None if self.species is None else self.species.densities.tolist()
        return fingerprint({"kind": "chute", **self.record,
                            "diameters": self.classes.diameters.tolist(),
                            "fractions": self.classes.fractions.tolist(),
                            **({} if densities is None else {"densities": densities})})

    @property
    def z(self) -> np.ndarray:
        """Cell centres across the layer, z/delta in (-1, 0)."""
        return -1.0 + (np.arange(self.cells) + 0.5) / self.cells

    def weight(self, constraint: str | None = None) -> np.ndarray:
        """Per-cell weight of the constraint (and the transient coefficient): 1 for the
        mass constraint, u(z)/u_s for the flux constraint."""
        if (constraint or self.constraint) == "flux":
            return np.asarray(self.profile.velocity(self.z), float)
        return np.ones(self.cells)

    def cell_system(self, weight: np.ndarray, tol: float, rate: float = 0.0) -> ChuteCells:
        """The chute's cell balances (numpy engine) with transient coefficient ``weight``,
        each stage solved to the scaled residual ``tol`` and the rate ``rate``
        (:class:`~fipy_seg.schemes.chute_cells.ChuteCells`)."""
        c = self.classes
        if self.column_solver == "krylov":
            faces = KrylovZeroFluxSystem(c.diameters, self.law.B, c.fractions, self.Gamma,
                                         self.shear, np.ones_like, self.cells,
                                         diffusivity=self.diffusion_profile)
        else:
            faces = ZeroFluxSystem(self.s, c.fractions, self.Gamma, self.shear, np.ones_like,
                                   self.cells, self.fitted, self.diffusion_profile)
        return ChuteCells(faces, weight, tol, rate=rate)

    def result(self, phi: np.ndarray, parameters: dict, weight: np.ndarray,
               **diagnostics: Any) -> ChuteResult:
        """A result of this problem, with the error of the constraint that ``weight``
        defines."""
        grid = chute_grid(phi.shape[1], self.Gamma, self.profile)
        constraint_error = phi @ weight / weight.sum() - self.classes.fractions
        diagnostics.update(mixture_diagnostics(phi),
                           constraint_error=float(np.abs(constraint_error).max()))
        law = {"s": self.s} if self.species is None else {"species_law": self.law}
        closures = {}
        if self.closures is not None:
            z = grid.centres(0)
            closures["segregation_factor"] = self.closures.factor(z)
            if self.closures.diffusion is not None:
                closures["diffusivity"] = np.asarray(self.closures.diffusivity(z), float)
        return ChuteResult(grid=grid, phi=phi, classes=self.classes, parameters=parameters,
                           diagnostics=diagnostics, **law, **closures)


def chute_grid(cells: int, Gamma: float, profile: ChuteProfile) -> Grid:
    """The chute's grid: ``cells`` equal cells over z/delta in [-1, 0], velocity u/u_s and
    shear Gamma g(z) (units D/delta^2) at the cell centres."""
    edges = uniform_edges(-1.0, 0.0, cells)
    z = 0.5 * (edges[1:] + edges[:-1])
    return Grid("chute", (edges,), np.stack([profile.velocity(z), np.zeros(cells)]),
                Gamma * profile.shear(z))


def steady(problem: ChuteProblem, tol: float = 1e-10) -> ChuteResult:
    """The steady profile of ``problem`` (direct Newton solve with grid sequencing and
    continuation in Gamma, :func:`fipy_seg.schemes.chute_cells.solve_zero_flux`); ``tol``:
    every equation's residual relative to the size of its terms."""
    tol = check.positive("tol", tol)
    p, c = problem, problem.classes
    weight = p.profile.velocity if p.constraint == "flux" else np.ones_like
    krylov = (c.diameters, p.law.B) if p.column_solver == "krylov" else None
    phi, report = solve_zero_flux(p.s, c.fractions, float(p.Gamma), p.shear, weight,
                                  p.cells, fitted=p.fitted, tol=tol, krylov_law=krylov,
                                  diffusivity=p.diffusion_profile)
    parameters = dict(p.record, solve="steady-newton", tol=tol)
    return p.result(phi, parameters, p.weight(), newton_iterations=report.iterations,
                    residual=report.residual, continuation_steps=report.continuation_steps,
                    grids=report.grids)


def _no_settle(engine: Engine) -> None:
    """Refuse a ``settle`` the chute would not use: its stages always go to ``tol``."""
    if isinstance(engine, NumpyEngine) and engine.settle != NumpyEngine().settle:
        raise TypeError(f"settle={engine.settle!r} applies to heaps and cones (their first "
                        f"stages); the chute's stages are always solved to tol")


def transient(problem: ChuteProblem, t_end: Any = None, steady_tol: Any = 1e-9,
              engine: str | Engine = "numpy", settings: MarchSettings | None = None,
              trackers: Iterable[Tracker] = (), **options: Any) -> ChuteResult:
    """A transient of ``problem`` from well mixed: with the mass constraint a periodic chute
    in time t [delta^2/D] (no-flux walls; :func:`solve_periodic`), with the flux constraint a
    march down a long chute in x [u_s delta^2/D] (:func:`solve_marching`, without its
    development length)."""
    marching = problem.constraint == "flux"
    unit, name = ("u_s delta^2/D", "x_end") if marching else ("delta^2/D", "t_end")
    t_end, steady_tol = check_run_length(t_end, steady_tol, unit, name)
    engine, settings = run_settings(engine, settings, options)
    _no_settle(engine)
    p, n = problem, problem.classes.n
    weight = p.weight()
    initial = np.repeat(p.classes.fractions[:, None], p.cells, axis=1)
    stage_tol = engine.stage_tol(settings.rtol, settings.atol)
    if isinstance(engine, NumpyEngine):
        system = p.cell_system(weight, stage_tol, resolved_rate(steady_tol))
    else:
        from fipy_seg.backends.fipy.engine import chute_stages

        system = chute_stages(p.classes, p.s, p.shear, p.Gamma, p.cells, weight, p.fitted,
                              p.column_solver == "krylov", engine.sweep_tol,
                              engine.max_sweeps, p.diffusion_profile)
    label = "x" if marching else "t"
    phi, rep = integrate(system, initial, t_end, steady_tol, settings, engine,
                         key=p.fingerprint(), label=label, trackers=trackers)
    parameters = dict(p.record, solve=f"{'marching' if marching else 'periodic'}-transient",
                      engine=engine.name, **{name: t_end}, steady_tol=steady_tol,
                      tol=stage_tol)
    counts = (StageCounts(newton_iterations=system.iterations)
              if isinstance(engine, NumpyEngine)
              else system.counts())
    diagnostics = rep.diagnostics(counts)
    if marching and rep.frames:
        flux = np.array([f @ weight for f in rep.frames])
        diagnostics["flux_error"] = float(np.abs(flux / flux[0] - 1.0).max())
    else:
        diagnostics["mass_error"] = float(np.abs(phi.mean(axis=1) / p.classes.fractions
                                                 - 1.0).max())
    res = p.result(phi, parameters, weight, **diagnostics)
    if rep.frames:
        res.history = np.array(rep.frames).reshape(-1, n, p.cells)
        res.history_axis = np.array(rep.times)
        res.history_name = label
    return res


def solve_steady(diameters: ArrayLike | SizeClasses, fractions: ArrayLike | None = None, *,
                 tol: float = 1e-10, **problem: Any) -> ChuteResult:
    """Steady, fully developed chute profile (eq. 3.6 with eq. 3.9 or 3.7): the
    :class:`ChuteProblem` of these arguments (``Gamma``, ``constraint``, ``cells``,
    ``profile``, ``B``, ``law``, ``segregation``, ``diffusion``, ``flow``, ``fitted``,
    ``method``) solved by :func:`steady`.

    Returns
    -------
    ChuteResult
        ``.z`` cell centres (-1 base .. 0 surface), ``.phi`` (n, cells), ``.mean_diameter``,
        ``.top_average``/``.bottom_average`` (eq. 3.10), and diagnostics.
    """
    return steady(ChuteProblem(diameters, fractions, **problem), tol)


def _fixed_constraint(problem: dict, name: str, constraint: str) -> None:
    if "constraint" in problem:
        raise TypeError(f"{name} solves the {constraint} constraint and takes no constraint "
                        "argument; transient(ChuteProblem(..., constraint=...)) takes either")


def solve_periodic(diameters: ArrayLike | SizeClasses, fractions: ArrayLike | None = None, *,
                   t_end: float | None = None, steady_tol: float | None = 1e-9,
                   engine: str | Engine = "numpy", settings: MarchSettings | None = None,
                   **options: Any) -> ChuteResult:
    """Transient periodic chute: well mixed at t = 0, no-flux base and surface.

    Time is in units of delta^2 / D. Runs to ``t_end`` or until the steady residual
    max |dphi/dt| falls below ``steady_tol`` (the default: steady state, which satisfies the
    mass constraint eq. 3.9). ``engine``: the stage solver of the adaptive TR-BDF2 steps,
    "numpy" (the default) or "fipy" (FiPy sweeps), or an engine object with its settings
    (:mod:`fipy_seg.stepping.engines`). ``options``: the :class:`ChuteProblem`'s
    parameters (``Gamma``, ``cells``, ``profile``, ``B``, ``law``, ``segregation``,
    ``diffusion``, ``flow``, ``fitted``, ``method``;
    the constraint is "mass"), the engine's settings (``tol``; ``sweep_tol``,
    ``max_sweeps``) and the fields of
    :class:`~fipy_seg.stepping.settings.MarchSettings` (``record``, ``output_every``,
    ``dt0``, ``checkpoint``, ``resume``, ``progress`` ...). The mass of each class is
    conserved to round-off; ``diagnostics["mass_error"]`` reports the largest relative
    change.
    """
    problem, options = split_run_options(ChuteProblem, options)
    _fixed_constraint(problem, "solve_periodic", "mass")
    p = ChuteProblem(diameters, fractions, **problem, constraint="mass")
    return transient(p, t_end, steady_tol, engine, settings, **options)


def solve_marching(diameters: ArrayLike | SizeClasses, fractions: ArrayLike | None = None, *,
                   x_end: float | None = None, steady_tol: float | None = 1e-9,
                   development: float = 0.95, engine: str | Engine = "numpy",
                   settings: MarchSettings | None = None, **options: Any) -> ChuteResult:
    """March down a long chute from a well-mixed inlet (x plays the role of time).

    Solves u(z) d phi_i/dx + Gamma d/dz(g phi_i sum_j S_ij phi_j) = d^2 phi_i/dz^2 with x in
    units of u_s delta^2 / D (multiply by u_s delta^2 / D for metres). The flux of each class,
    sum_k u_k phi_i,k, is conserved along x, so the far-downstream profile satisfies the flux
    constraint eq. 3.7. The developing profile is in ``history`` (over ``history_axis`` = x,
    every step unless ``output_every`` is set); ``diagnostics["development_length"]`` is the
    distance at which the L1 distance to the fully developed profile (:func:`solve_steady`
    with ``constraint="flux"``) has fallen to ``1 - development`` of its inlet value (0 when
    the inlet is already developed, NaN if not reached by ``x_end``). Engines and options as
    in :func:`solve_periodic` (the constraint is "flux").
    """
    development = check.in_range("development", development, 0.0, 1.0)
    problem, options = split_run_options(ChuteProblem, options)
    _fixed_constraint(problem, "solve_marching", "flux")
    p = ChuteProblem(diameters, fractions, **problem, constraint="flux")
    trackers = options.pop("trackers", ())
    # transient() refuses a settle the chute does not use
    engine, settings = run_settings(engine, settings, options)
    res = transient(p, x_end, steady_tol, engine, march_settings(settings, record=True),
                    trackers)
    # the limit on the march's own discretisation
    limit = steady(p).phi
    distance = np.array([np.abs(f - limit).sum(axis=0).max() for f in res.history])
    res.parameters["development"] = development
    res.diagnostics["development_length"] = (
        0.0 if distance[0] == 0 else
        _crossing(res.history_axis, distance / distance[0], 1.0 - development))
    return res


def _crossing(x: np.ndarray, y: np.ndarray, level: float) -> float:
    """First x where the decreasing curve y(x) reaches level (linear interpolation), or NaN."""
    below = np.nonzero(y <= level)[0]
    if below.size == 0:
        return float("nan")
    k = below[0]
    if k == 0:
        return float(x[0])
    return float(np.interp(level, [y[k], y[k - 1]], [x[k], x[k - 1]]))
