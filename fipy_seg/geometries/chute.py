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

The transients run on the adaptive TR-BDF2 engine (:mod:`fipy_seg.stepping.trbdf2`,
``engine="numpy"``, the default) or on FiPy (``engine="fipy"``: implicit Euler with sweeps,
:mod:`fipy_seg.backends.fipy.terms`; the reference path and the MPI route). Only the FiPy engine
imports
FiPy.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from fipy_seg.base import checks as check
from fipy_seg.physics.kinematics import ChuteProfile, chute_profile, gamma_number
from fipy_seg.physics.mixture import prepare_mixture
from fipy_seg.physics.percolation import LogRatioLaw, PercolationLaw
from fipy_seg.physics.sizes import SizeClasses
from fipy_seg.results.grid import Grid, uniform_edges
from fipy_seg.results.result import ChuteResult, mixture_diagnostics
from fipy_seg.schemes.chute_cells import (
    ChuteCells,
    KrylovZeroFluxSystem,
    ZeroFluxSystem,
    solve_zero_flux,
)
from fipy_seg.stepping.settings import MarchSettings, check_run_length, march_settings
from fipy_seg.stepping.trbdf2 import integrate

__all__ = ["solve_steady", "solve_periodic", "solve_marching", "gamma_number", "CONSTRAINTS",
           "MIN_CELLS", "ENGINES"]

CONSTRAINTS = ("mass", "flux")
"""``"mass"``: eq. 3.9, a periodic chute; ``"flux"``: eq. 3.7, a long chute with inflow."""

ENGINES = ("numpy", "fipy")
"""Transient engines: the adaptive TR-BDF2 engine, or FiPy's sweeps."""

MIN_CELLS = 8
"""Fewest cells across the layer any chute solver accepts."""

DEFAULT_CELLS = 100
"""Fewest cells of the automatic default (see :func:`default_cells`)."""

BYTES_PER_UNKNOWN = 64.0
"""Memory per cell and class, times the classes for the direct solver (its Jacobian holds
dense n x n blocks and the band LU fills about 8 n entries per unknown)."""


def default_cells(s: np.ndarray, Gamma: float, profile: ChuteProfile) -> int:
    """Cells for a given problem: at least :data:`DEFAULT_CELLS`, and enough that the largest
    pair Peclet number per cell, Gamma max|S_ij| max g / cells, is at most 1 (rounded up to a
    multiple of 8 so the grid sequence of the steady solver has several levels)."""
    g_max = float(np.max(profile.shear(np.linspace(-1.0, 0.0, 201))))
    need = float(np.ceil(Gamma * np.abs(s).max() * g_max))
    return max(DEFAULT_CELLS, _multiple_of_8(need))


def _multiple_of_8(cells: float) -> int:
    return -(-int(np.ceil(cells)) // 8) * 8


KRYLOV_FROM = 41
"""``method="auto"`` uses the Newton-Krylov path from this many classes up."""

KRYLOV_CELLS = 1.5
"""The Krylov path's shared face weight is more diffusive than per-pair weights (errors about
2.5x larger at equal cells, measured): its default cells are this factor more."""


def _choose_method(method: str, n: int, law: PercolationLaw, fitted: bool) -> str:
    check.choice("method", method, ("auto", "direct", "krylov"))
    eligible = isinstance(law, LogRatioLaw) and fitted
    if method == "krylov" and not eligible:
        raise ValueError("method='krylov' needs the default law S = B min ln (LogRatioLaw) "
                         "and fitted=True")
    if method == "auto":
        return "krylov" if (eligible and n >= KRYLOV_FROM) else "direct"
    return method


def prepare(diameters: ArrayLike | SizeClasses, fractions: ArrayLike | None, Gamma: Any,
            cells: Any, constraint: str = "mass", profile: str | ChuteProfile = "linear",
            B: Any = 0.26, law: PercolationLaw | None = None, fitted: Any = True,
            method: str = "auto") -> tuple[SizeClasses, np.ndarray, ChuteProfile,
                                           PercolationLaw, dict]:
    """Validate chute inputs before any work; return (classes, S matrix, profile, law,
    parameters).

    ``diameters`` may be a :class:`SizeClasses` (then ``fractions`` must be None); ``cells``
    None picks :func:`default_cells` (times :data:`KRYLOV_CELLS` on the Krylov path), stored
    in ``parameters["cells"]`` with the method. Raises ``TypeError``/``ValueError`` naming
    the argument and the expected range, also for a problem too large to build
    (:func:`fipy_seg.base.checks.problem_size`).
    """
    classes, s, law = prepare_mixture(diameters, fractions, B, law)
    Gamma = check.nonnegative("Gamma", Gamma)
    if cells is not None:
        cells = check.integer("cells", cells, MIN_CELLS)
    check.choice("constraint", constraint, CONSTRAINTS)
    prof = chute_profile(profile)
    method = _choose_method(method, classes.n, law, check.flag("fitted", fitted))
    automatic = cells is None
    if automatic:
        cells = default_cells(s, Gamma, prof)
        if method == "krylov":
            cells = _multiple_of_8(KRYLOV_CELLS * cells)
    check.problem_size(cells, classes.n, BYTES_PER_UNKNOWN * (classes.n if method == "direct"
                                                               else 1), automatic,
                       "pass cells= to set the grid explicitly")
    params = {"Gamma": Gamma, "cells": int(cells), "constraint": constraint,
              "profile": prof.name, "law": repr(law), "method": method, "fitted": fitted}
    return classes, s, prof, law, params


def solve_steady(diameters: ArrayLike | SizeClasses, fractions: ArrayLike | None = None,
                 Gamma: float = 10.0, constraint: str = "mass", cells: int | None = None,
                 profile: str | ChuteProfile = "linear", B: float = 0.26,
                 law: PercolationLaw | None = None, fitted: bool = True,
                 tol: float = 1e-10, method: str = "auto") -> ChuteResult:
    """Steady, fully developed chute profile (eq. 3.6 with eq. 3.9 or 3.7).

    Parameters
    ----------
    diameters : array_like (n,) or SizeClasses
        Dimensionless diameters a_i/d0 (n >= 2), or binned classes from
        :func:`fipy_seg.physics.sizes.bin_distribution`.
    fractions : array_like (n,)
        Overall volume fractions f_i (sum 1; renormalised with a warning within 1e-6).
    Gamma : float
        d0 gammadot delta / D, >= 0.
    constraint : {"mass", "flux"}
        Mass of each class fixed (periodic chute, eq. 3.9) or its flux (long chute, eq. 3.7).
    cells : int or None
        Cells across the layer; None (default) picks :func:`default_cells`: 100, or more
        where Gamma max|S| exceeds 100. The scheme is second order; at the default the L1
        distance between distributions, max over depth of sum_i |phi_i - phi_i,exact|,
        is about 1e-3 for 50 log-normal classes at Gamma = 200 and below 0.01 for every
        distribution of Table 1 at Gamma <= 200, n <= 50 (tested).
    profile : {"linear", "bagnold"} or ChuteProfile
        Velocity profile: sets the shear factor and the flux-constraint weight.
    B : float
        Prefactor of the default law S = B min(a_i, a_j) ln(a_i/a_j) (eq. 2.3).
    law : callable, optional
        Any antisymmetric S(a_i, a_j) (dimensionless, in units of d0); overrides ``B``.
    fitted : bool
        Exponentially fitted pair fluxes (second order) or pair upwinding (first order).
    tol : float
        Newton converges when every equation's residual, relative to the size of its terms,
        is below this; otherwise ``ConvergenceError``.
    method : {"auto", "direct", "krylov"}
        "direct": Newton with the sparse LU of the dense-block Jacobian (any law; cost grows
        as n^2-n^3 in classes). "krylov": for the default law only, one fitted weight per face
        (:class:`fipy_seg.schemes.pairflux.SharedWeightLogFlux`, still second order and identical
        for
        two classes) and Newton-Krylov with O(n) flux and Jacobian products; its default
        cells are :data:`KRYLOV_CELLS` times more for the same accuracy. "auto" (default):
        "krylov" from :data:`KRYLOV_FROM` classes up where the law allows it, else "direct".

    Returns
    -------
    ChuteResult
        ``.z`` cell centres (-1 base .. 0 surface), ``.phi`` (n, cells), ``.mean_diameter``,
        ``.top_average``/``.bottom_average`` (eq. 3.10), and diagnostics.
    """
    classes, s, prof, law, params = prepare(diameters, fractions, Gamma, cells, constraint,
                                            profile, B, law, fitted, method)
    tol = check.positive("tol", tol)
    cells, method = params["cells"], params["method"]
    weight = prof.velocity if constraint == "flux" else np.ones_like
    krylov = (classes.diameters, law.B) if method == "krylov" else None
    phi, report = solve_zero_flux(s, classes.fractions, float(Gamma), prof.shear, weight,
                                  cells, fitted=fitted, tol=tol, krylov_law=krylov)
    params.update(method=f"steady-newton-{method}", tol=tol)
    return _result(phi, classes, s, params, weight, prof, newton_iterations=report.iterations,
                   residual=report.residual, continuation_steps=report.continuation_steps,
                   grids=report.grids)


def chute_grid(cells: int, Gamma: float, profile: ChuteProfile) -> Grid:
    """The chute's grid: ``cells`` equal cells over z/delta in [-1, 0], velocity u/u_s and
    shear Gamma g(z) (units D/delta^2) at the cell centres."""
    edges = uniform_edges(-1.0, 0.0, cells)
    z = 0.5 * (edges[1:] + edges[:-1])
    return Grid("chute", (edges,), np.stack([profile.velocity(z), np.zeros(cells)]),
                Gamma * profile.shear(z))


def _result(phi: np.ndarray, classes: SizeClasses, s: np.ndarray, params: dict, weight,
            prof: ChuteProfile, **diagnostics) -> ChuteResult:
    grid = chute_grid(phi.shape[1], params["Gamma"], prof)
    w = np.asarray(weight(grid.along), dtype=float) * np.ones(phi.shape[1])
    constraint_error = phi @ w / w.sum() - classes.fractions
    diagnostics.update(mixture_diagnostics(phi),
                       constraint_error=float(np.abs(constraint_error).max()))
    return ChuteResult(grid=grid, phi=phi, classes=classes, parameters=params,
                       diagnostics=diagnostics, s=s)


def _cell_system(classes: SizeClasses, s: np.ndarray, prof: ChuteProfile, law, params: dict,
                 weight: np.ndarray, tol: float) -> ChuteCells:
    """The chute's cell balances on the method's discretisation."""
    cells, gamma = params["cells"], params["Gamma"]
    if params["method"] == "krylov":
        faces = KrylovZeroFluxSystem(classes.diameters, law.B, classes.fractions, gamma,
                                     prof.shear, np.ones_like, cells)
    else:
        faces = ZeroFluxSystem(s, classes.fractions, gamma, prof.shear, np.ones_like, cells,
                               params["fitted"])
    return ChuteCells(faces, weight, tol)


def _transient(classes, s, prof, law, params: dict, weight: np.ndarray, t_end, steady_tol,
               engine: str, settings: MarchSettings, label: str):
    """Run a chute transient on either engine; returns (phi, report-like diagnostics,
    times, frames)."""
    cells = params["cells"]
    initial = np.repeat(classes.fractions[:, None], cells, axis=1)
    if engine == "numpy":
        system = _cell_system(classes, s, prof, law, params, weight, settings.tol)
        phi, rep = integrate(system, initial, t_end, steady_tol, settings,
                             problem={"kind": "chute", **params,
                                      "fractions": classes.fractions.tolist()}, label=label)
        return phi, rep.diagnostics(), rep.times, rep.frames
    from fipy_seg.backends.fipy.engine import run_chute_fipy

    return run_chute_fipy(classes, s, prof, params, weight, t_end, steady_tol, settings)


def solve_periodic(diameters: ArrayLike | SizeClasses, fractions: ArrayLike | None = None,
                   Gamma: float = 10.0, cells: int | None = None,
                   profile: str | ChuteProfile = "linear",
                   B: float = 0.26, law: PercolationLaw | None = None, fitted: bool = True,
                   t_end: float | None = None, steady_tol: float | None = 1e-9,
                   engine: str = "numpy", method: str = "auto",
                   settings: MarchSettings | None = None, **options: Any) -> ChuteResult:
    """Transient periodic chute: well mixed at t = 0, no-flux base and surface.

    Time is in units of delta^2 / D. Runs to ``t_end`` or until the steady residual
    max |dphi/dt| falls below ``steady_tol`` (the default: steady state, which satisfies the
    mass constraint eq. 3.9). ``engine`` "numpy" (adaptive TR-BDF2, the default) or "fipy"
    (FiPy sweeps, the reference path); ``settings`` and ``options`` (any field of
    :class:`~fipy_seg.stepping.settings.MarchSettings`: ``record``, ``output_every``, ``dt0``,
    ``checkpoint``, ``resume``, ``progress`` ...) set how it marches. Other arguments as in
    :func:`solve_steady`. The mass of each class is conserved to round-off;
    ``diagnostics["mass_error"]`` reports the largest relative change.
    """
    classes, s, prof, law, params = prepare(diameters, fractions, Gamma, cells, "mass",
                                            profile, B, law, fitted, method)
    t_end, steady_tol = check_run_length(t_end, steady_tol, "delta^2/D")
    check.choice("engine", engine, ENGINES)
    settings = march_settings(settings, **options)
    weight = np.ones(params["cells"])
    phi, diag, times, frames = _transient(classes, s, prof, law, params, weight, t_end,
                                          steady_tol, engine, settings, "t")
    params.update(method=f"periodic-transient-{engine}", t_end=t_end, steady_tol=steady_tol)
    res = _result(phi, classes, s, params, np.ones_like, prof,
                  mass_error=float(np.abs(phi.mean(axis=1) / classes.fractions - 1.0).max()),
                  **diag)
    return _with_history(res, times, frames, "t")


def solve_marching(diameters: ArrayLike | SizeClasses, fractions: ArrayLike | None = None,
                   Gamma: float = 10.0, cells: int | None = None,
                   profile: str | ChuteProfile = "linear",
                   B: float = 0.26, law: PercolationLaw | None = None, fitted: bool = True,
                   x_end: float | None = None, steady_tol: float | None = 1e-9,
                   development: float = 0.95, engine: str = "numpy", method: str = "auto",
                   settings: MarchSettings | None = None, **options: Any) -> ChuteResult:
    """March down a long chute from a well-mixed inlet (x plays the role of time).

    Solves u(z) d phi_i/dx + Gamma d/dz(g phi_i sum_j S_ij phi_j) = d^2 phi_i/dz^2 with x in
    units of u_s delta^2 / D (multiply by u_s delta^2 / D for metres). The flux of each class,
    sum_k u_k phi_i,k, is conserved along x, so the far-downstream profile satisfies the flux
    constraint eq. 3.7. The developing profile is in ``history`` (over ``history_axis`` = x,
    every step unless ``output_every`` is set); ``diagnostics["development_length"]`` is the
    distance at which the L1 distance to the fully developed profile (:func:`solve_steady`
    with ``constraint="flux"``) has fallen to ``1 - development`` of its inlet value (NaN if
    not reached by ``x_end``). Engines and marching options as in :func:`solve_periodic`.
    """
    development = check.in_range("development", development, 0.0, 1.0)
    classes, s, prof, law, params = prepare(diameters, fractions, Gamma, cells, "flux",
                                            profile, B, law, fitted, method)
    x_end, steady_tol = check_run_length(x_end, steady_tol, "u_s delta^2/D", "x_end")
    check.choice("engine", engine, ENGINES)
    settings = march_settings(settings, **options)
    settings = march_settings(settings, record=True)
    cells = params["cells"]
    z = -1.0 + (np.arange(cells) + 0.5) / cells
    weight = prof.velocity(z)
    phi, diag, times, frames = _transient(classes, s, prof, law, params, weight, x_end,
                                          steady_tol, engine, settings, "x")
    # the limit on the march's own discretisation
    limit = solve_steady(classes, None, Gamma, "flux", cells, prof, law=law, fitted=fitted,
                         method=params["method"]).phi
    distance = np.array([np.abs(f - limit).sum(axis=0).max() for f in frames])
    params.update(method=f"marching-{engine}", x_end=x_end, steady_tol=steady_tol,
                  development=development)
    flux = np.array([f @ weight for f in frames])
    res = _result(phi, classes, s, params, prof.velocity, prof,
                  flux_error=float(np.abs(flux / flux[0] - 1.0).max()),
                  development_length=_crossing(np.array(times), distance / distance[0],
                                               1.0 - development), **diag)
    return _with_history(res, times, frames, "x")


def _crossing(x: np.ndarray, y: np.ndarray, level: float) -> float:
    """First x where the decreasing curve y(x) reaches level (linear interpolation), or NaN."""
    below = np.nonzero(y <= level)[0]
    if below.size == 0:
        return float("nan")
    k = below[0]
    if k == 0:
        return float(x[0])
    return float(np.interp(level, [y[k], y[k - 1]], [x[k], x[k - 1]]))


def _with_history(res: ChuteResult, times, frames, name: str) -> ChuteResult:
    if len(frames):
        res.history = np.array(frames)
        res.history_axis = np.array(times)
        res.history_name = name
    return res
