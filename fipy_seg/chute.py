"""Polydisperse chute flow (paper section 3): c(z, a) across a flowing layer of depth delta.

Dimensionless variables (eq. 3.6): zeta = z/delta in [-1, 0], a/d0, S/d0, and

    Gamma = d0 gammadot delta / D                   (see :func:`gamma_number` for SI inputs)

with gammadot the depth-averaged shear rate. The segregation-diffusion balance per class is

    d phi_i / d t + Gamma d/d zeta ( g(zeta) phi_i sum_j S_ij phi_j ) = d^2 phi_i / d zeta^2,

time in units of delta^2 / D, g the profile's shear factor (:mod:`fipy_seg.kinematics`).

Three solvers, all on the same discretisation (:mod:`fipy_seg.pairflux`):

* :func:`solve_steady`: direct Newton solve of the steady state with the mass (eq. 3.9) or
  flux (eq. 3.7) constraint; fast; second order in the cell size.
* :func:`solve_periodic`: FiPy transient from well mixed with no-flux walls (a periodic
  chute); its long-time limit satisfies the mass constraint.
* :func:`solve_marching`: FiPy march down a long chute from a well-mixed inlet, x playing the
  role of time, ``u(zeta) d phi/dx + ... = ...`` with x in units of u_s delta^2 / D (u_s the
  surface velocity); its far-downstream limit satisfies the flux constraint.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fipy_seg.kinematics import ChuteProfile, chute_profile, gamma_number
from fipy_seg.percolation import (LogRatioLaw, PercolationLaw, check_fit_range, check_monotonic,
                                  s_matrix)
from fipy_seg.problem import SegregationProblem
from fipy_seg.results import ChuteResult, mixture_diagnostics
from fipy_seg.sizes import SizeClasses, check_diameters, check_fractions
from fipy_seg.solvers import MarchReport, march
from fipy_seg.steady1d import solve_zero_flux
from fipy_seg.suite import fp, solver_suite

__all__ = ["solve_steady", "solve_periodic", "solve_marching", "gamma_number", "CONSTRAINTS",
           "MIN_CELLS"]

CONSTRAINTS = ("mass", "flux")
"""``"mass"``: eq. 3.9, a periodic chute; ``"flux"``: eq. 3.7, a long chute with inflow."""

MIN_CELLS = 8
"""Fewest cells across the layer any chute solver accepts."""

DEFAULT_CELLS = 100
"""Fewest cells of the automatic default (see :func:`default_cells`)."""


def default_cells(s: np.ndarray, Gamma: float, profile: ChuteProfile) -> int:
    """Cells for a given problem: at least :data:`DEFAULT_CELLS`, and enough that the largest
    pair Peclet number per cell, Gamma max|S_ij| max g / cells, is at most 1 (rounded up to a
    multiple of 8 so the grid sequence of the steady solver has several levels)."""
    g_max = float(np.max(profile.shear(np.linspace(-1.0, 0.0, 201))))
    need = int(np.ceil(Gamma * np.abs(s).max() * g_max))
    return max(DEFAULT_CELLS, _multiple_of_8(need))


def _multiple_of_8(cells: float) -> int:
    return -(-int(np.ceil(cells)) // 8) * 8


KRYLOV_FROM = 41
"""``method="auto"`` uses the Newton-Krylov path from this many classes up."""

KRYLOV_CELLS = 1.5
"""The Krylov path's shared face weight is more diffusive than per-pair weights (errors about
2.5x larger at equal cells, measured): its default cells are this factor more."""


def _choose_method(method: str, n: int, law: PercolationLaw, fitted: bool) -> str:
    if method not in ("auto", "direct", "krylov"):
        raise ValueError(f"method must be 'auto', 'direct' or 'krylov', got {method!r}")
    eligible = isinstance(law, LogRatioLaw) and fitted
    if method == "krylov" and not eligible:
        raise ValueError("method='krylov' needs the default law S = B min ln (LogRatioLaw) "
                         "and fitted=True")
    if method == "auto":
        return "krylov" if (eligible and n >= KRYLOV_FROM) else "direct"
    return method


def prepare(diameters: ArrayLike | SizeClasses, fractions: ArrayLike | None, Gamma: float,
            cells: int | None, constraint: str = "mass", profile: str | ChuteProfile = "linear",
            B: float = 0.26, law: PercolationLaw | None = None
            ) -> tuple[SizeClasses, np.ndarray, ChuteProfile, PercolationLaw, dict]:
    """Validate chute inputs before any work; return (classes, S matrix, profile, law,
    parameters).

    ``diameters`` may be a :class:`SizeClasses` (then ``fractions`` must be None); ``cells``
    None picks :func:`default_cells`, stored in ``parameters["cells"]``. Raises
    ``ValueError`` naming the argument and the expected range.
    """
    if isinstance(diameters, SizeClasses):
        if fractions is not None:
            raise ValueError("fractions must be None when diameters is a SizeClasses")
        classes = diameters
        check_fractions(classes.fractions, n=classes.n)
    else:
        a = check_diameters(diameters)
        classes = SizeClasses(a, check_fractions(fractions, n=a.size))
    if isinstance(Gamma, bool) or not np.isfinite(Gamma) or Gamma < 0:
        raise ValueError(f"Gamma must be a finite number >= 0, got {Gamma!r}")
    if cells is not None and (isinstance(cells, bool) or int(cells) != cells
                              or cells < MIN_CELLS):
        raise ValueError(f"cells must be an integer >= {MIN_CELLS} or None, got {cells!r}")
    if constraint not in CONSTRAINTS:
        raise ValueError(f"constraint must be one of {CONSTRAINTS}, got {constraint!r}")
    prof = chute_profile(profile)
    law = LogRatioLaw(B) if law is None else law
    if isinstance(law, LogRatioLaw):
        check_fit_range(classes.diameters)
    s = s_matrix(classes.diameters, law)
    check_monotonic(classes.diameters, s)
    cells = default_cells(s, float(Gamma), prof) if cells is None else int(cells)
    params = {"Gamma": float(Gamma), "cells": cells, "constraint": constraint,
              "profile": prof.name, "law": repr(law)}
    return classes, s, prof, law, params


def solve_steady(diameters: ArrayLike | SizeClasses, fractions: ArrayLike | None = None,
                 Gamma: float = 10.0, constraint: str = "mass", cells: int | None = None,
                 profile: str | ChuteProfile = "linear", B: float = 0.26,
                 law: PercolationLaw | None = None, fitted: bool = True,
                 tol: float = 1e-12, method: str = "auto") -> ChuteResult:
    """Steady, fully developed chute profile (eq. 3.6 with eq. 3.9 or 3.7).

    Parameters
    ----------
    diameters : array_like (n,) or SizeClasses
        Dimensionless diameters a_i/d0 (n >= 2), or binned classes from
        :func:`fipy_seg.sizes.bin_distribution`.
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
        Bound on the last Newton update of phi.
    method : {"auto", "direct", "krylov"}
        "direct": Newton with the sparse LU of the dense-block Jacobian (any law; cost grows
        as n^2-n^3 in classes). "krylov": for the default law only, one fitted weight per face
        (:class:`fipy_seg.pairflux.SharedWeightLogFlux`, still second order and identical for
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
                                            profile, B, law)
    method = _choose_method(method, classes.n, law, fitted)
    if method == "krylov" and cells is None:
        params["cells"] = _multiple_of_8(KRYLOV_CELLS * params["cells"])
    cells = params["cells"]
    weight = prof.velocity if constraint == "flux" else np.ones_like
    krylov = (classes.diameters, law.B) if method == "krylov" else None
    phi, report = solve_zero_flux(s, classes.fractions, float(Gamma), prof.shear, weight,
                                  cells, fitted=fitted, tol=tol, krylov_law=krylov)
    params.update(method=f"steady-newton-{method}", fitted=fitted, tol=tol)
    z = -1.0 + (np.arange(cells) + 0.5) / cells
    return _result(z, phi, classes, s, params, weight, newton_iterations=report.iterations,
                   residual=report.residual, continuation_steps=report.continuation_steps,
                   grids=report.grids)


def _result(z: np.ndarray, phi: np.ndarray, classes: SizeClasses, s: np.ndarray,
            params: dict, weight, **diagnostics) -> ChuteResult:
    w = np.asarray(weight(z), dtype=float) * np.ones_like(z)
    constraint_error = phi @ w / w.sum() - classes.fractions
    diagnostics.update(mixture_diagnostics(phi),
                       constraint_error=float(np.abs(constraint_error).max()))
    return ChuteResult(z=z, phi=phi, classes=classes, parameters=params,
                       diagnostics=diagnostics, s=s)


def _fipy_problem(classes: SizeClasses, s: np.ndarray, prof: ChuteProfile, Gamma: float,
                  cells: int, fitted: bool, transient: np.ndarray | float):
    mesh = fp.Grid1D(nx=cells, dx=1.0 / cells) + ((-1.0,),)
    shear = Gamma * prof.shear(np.asarray(mesh.faceCenters)[0])
    initial = np.repeat(classes.fractions[:, None], cells, axis=1)
    return SegregationProblem(mesh, s, initial, shear, 1.0, transient=transient, fitted=fitted)


def solve_periodic(diameters: ArrayLike | SizeClasses, fractions: ArrayLike | None = None,
                   Gamma: float = 10.0, cells: int | None = None,
                   profile: str | ChuteProfile = "linear",
                   B: float = 0.26, law: PercolationLaw | None = None, fitted: bool = True,
                   t_end: float | None = None, steady_tol: float | None = 1e-9,
                   dt0: float = 1e-4, dt_max: float = 0.05, tol: float = 1e-12,
                   record: bool = False, progress: bool | None = None,
                   checkpoint: str | None = None, checkpoint_every: int = 20,
                   resume: bool = False) -> ChuteResult:
    """Transient periodic chute on FiPy: well mixed at t = 0, no-flux base and surface.

    Time is in units of delta^2 / D. Runs to ``t_end`` or until max |dphi/dt| < ``steady_tol``
    (the default: steady state, which satisfies the mass constraint eq. 3.9). Other
    arguments as in :func:`solve_steady`; marching settings, ``checkpoint`` and ``resume``
    as in :func:`fipy_seg.solvers.march`. The mass of each class is conserved to round-off;
    ``diagnostics["mass_error"]`` reports the largest relative change.
    """
    classes, s, prof, law, params = prepare(diameters, fractions, Gamma, cells, "mass",
                                            profile, B, law)
    problem = _fipy_problem(classes, s, prof, float(Gamma), params["cells"], fitted, 1.0)
    rep = march(problem, t_end=t_end, steady_tol=steady_tol, dt0=dt0, dt_max=dt_max, tol=tol,
                record=record, progress=progress, checkpoint=checkpoint,
                checkpoint_every=checkpoint_every, resume=resume)
    phi = problem.global_values
    params.update(method="periodic-transient", fitted=fitted, tol=tol, steady_tol=steady_tol,
                  t_end=t_end)
    mass = phi.mean(axis=1)
    res = _result(problem.mesh.cellCenters.globalValue[0], phi, classes, s, params, np.ones_like,
                  mass_error=float(np.abs(mass / classes.fractions - 1.0).max()),
                  **_march_diagnostics(rep))
    return _with_history(res, rep, "t")


def solve_marching(diameters: ArrayLike | SizeClasses, fractions: ArrayLike | None = None,
                   Gamma: float = 10.0, cells: int | None = None,
                   profile: str | ChuteProfile = "linear",
                   B: float = 0.26, law: PercolationLaw | None = None, fitted: bool = True,
                   x_end: float | None = None, steady_tol: float | None = 1e-9,
                   development: float = 0.95, dx0: float = 1e-4, dx_max: float = 0.05,
                   tol: float = 1e-12, progress: bool | None = None) -> ChuteResult:
    """March down a long chute from a well-mixed inlet on FiPy (x plays the role of time).

    Solves u(z) d phi_i/dx + Gamma d/dz(g phi_i sum_j S_ij phi_j) = d^2 phi_i/dz^2 with x in
    units of u_s delta^2 / D (multiply by u_s delta^2 / D for metres). The flux of each class,
    sum_k u_k phi_i,k, is conserved along x, so the far-downstream profile satisfies the flux
    constraint eq. 3.7. The developing profile is in ``history`` (over ``history_axis`` = x);
    ``diagnostics["development_length"]`` is the distance at which the L1 distance to the
    fully developed profile (:func:`solve_steady` with ``constraint="flux"``) has fallen to
    ``1 - development`` of its inlet value (NaN if not reached by ``x_end``).
    """
    if not 0 < development < 1:
        raise ValueError(f"development must lie in (0, 1), got {development!r}")
    classes, s, prof, law, params = prepare(diameters, fractions, Gamma, cells, "flux",
                                            profile, B, law)
    cells = params["cells"]
    z = -1.0 + (np.arange(cells) + 0.5) / cells
    problem = _fipy_problem(classes, s, prof, float(Gamma), cells, fitted, prof.velocity(z))
    rep = march(problem, t_end=x_end, steady_tol=steady_tol, dt0=dx0, dt_max=dx_max, tol=tol,
                record=True, progress=progress)
    # The limit on the march's own discretisation (per-pair weights): the direct method.
    limit = solve_steady(classes, None, Gamma, "flux", cells, prof, law=law,
                         fitted=fitted, method="direct").phi
    distance = np.array([np.abs(f - limit).sum(axis=0).max() for f in rep.frames])
    params.update(method="marching", fitted=fitted, tol=tol, steady_tol=steady_tol,
                  x_end=x_end, development=development)
    weight = prof.velocity
    flux = np.array([f @ weight(z) for f in rep.frames])
    res = _result(z, problem.global_values, classes, s, params, weight,
                  flux_error=float(np.abs(flux / flux[0] - 1.0).max()),
                  development_length=_crossing(np.array(rep.times), distance / distance[0],
                                               1.0 - development),
                  **_march_diagnostics(rep))
    return _with_history(res, rep, "x")


def _crossing(x: np.ndarray, y: np.ndarray, level: float) -> float:
    """First x where the decreasing curve y(x) reaches level (linear interpolation), or NaN."""
    below = np.nonzero(y <= level)[0]
    if below.size == 0:
        return float("nan")
    k = below[0]
    if k == 0:
        return float(x[0])
    return float(np.interp(level, [y[k], y[k - 1]], [x[k], x[k - 1]]))


def _march_diagnostics(rep: MarchReport) -> dict:
    return {"steps": rep.steps, "rejected_steps": rep.rejected, "sweeps": rep.sweeps,
            "max_sweeps_per_step": rep.max_sweeps_used, "final_rate": rep.rate,
            "steady": rep.steady, "solver_suite": solver_suite()}


def _with_history(res: ChuteResult, rep: MarchReport, name: str) -> ChuteResult:
    if rep.frames:
        res.history = np.array(rep.frames)
        res.history_axis = np.array(rep.times)
        res.history_name = name
    return res
