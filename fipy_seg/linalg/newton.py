"""Newton's method for concentrations, and the compact GMRES its Krylov variants use.

:func:`newton` solves F(x) = 0 for non-negative x: each step is limited component-wise so
that no entry falls by more than 90 % (a class nearly absent somewhere cannot stall the whole
step, and iterates stay positive), then halved until the residual norm falls (down to a
thousandth of the step; a step that lowers it not even then ends the solve). It declares
convergence only when the residual, divided by a scale the caller gives (the magnitude of the
terms that make it up), is at most ``rtol`` in every equation, and otherwise raises
:class:`ConvergenceError` with the numbers.

Plain numpy, with numba for GMRES's small Hessenberg updates: this module never imports FiPy.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
from numba import njit
from numpy.typing import NDArray


class ConvergenceError(RuntimeError):
    """A nonlinear or linear solve did not reach its tolerance."""


RESOLVABLE = 1e-14
"""The smallest residual, relative to the terms of its equation, that :func:`rate_scale`
asks for: about fifty roundings of those terms."""


def rate_scale(scale: NDArray, mass: NDArray, rate: float, tol: float) -> NDArray:
    """A stage's residual ``scale`` (the terms of each equation) capped so that max |r /
    scale| <= ``tol`` also means |r| <= ``rate`` ``mass`` in every equation, down to
    :data:`RESOLVABLE` of its terms (a stage of a short step, whose terms sigma M y are
    large, cannot resolve a small rate: its round-off alone is eps sigma M y); unchanged for
    ``rate`` 0."""
    if rate <= 0:
        return scale
    return np.minimum(scale, np.maximum((rate / tol) * mass, (RESOLVABLE / tol) * scale))


def _measure(r: NDArray, scale: NDArray) -> tuple[float, float]:
    """max |r / scale| and the 2-norm of r / scale, without overflow: scaled residuals of
    classes that have all but vanished can reach 1e200, whose squares overflow. One
    compiled pass (:func:`_scaled_norms`; in numpy the quotient, its maximum and its norm
    cost a column's Newton iteration more than its residual)."""
    r = np.asarray(r, dtype=float)
    scale = np.asarray(scale, dtype=float)
    if scale.shape != r.shape:
        scale = np.broadcast_to(scale, r.shape)
    return _scaled_norms(r.reshape(-1), np.ascontiguousarray(scale).reshape(-1))


@njit(cache=True)
def _scaled_norms(r, scale):
    """(max |r / scale|, |r / scale|_2), the norm summed in units of the maximum; NaN if any
    quotient is."""
    big = 0.0
    for k in range(r.size):
        x = abs(r[k] / scale[k])
        if x != x:
            return x, x
        big = max(big, x)
    if not 0.0 < big < np.inf:
        return big, big
    total = 0.0
    for k in range(r.size):
        x = r[k] / scale[k] / big
        total += x * x
    return big, big * np.sqrt(total)


def newton(residual: Callable[[NDArray], NDArray],
           step: Callable[[NDArray, NDArray, float], NDArray],
           x0: NDArray, scale: NDArray | Callable[[NDArray], NDArray], rtol: float,
           max_iter: int, what: str, also: Callable[[NDArray], bool] | None = None,
           settled: Callable[[NDArray, NDArray], bool] | None = None
           ) -> tuple[NDArray, int, float]:
    """Damped Newton from ``x0``; returns (x, Newton steps, max |F / scale|).

    ``step(x, F(x), err)`` returns the Newton update, err the max |F / scale| at x just
    measured (an inexact step's tolerance follows it: :func:`gmres_tolerance`); ``scale``
    is an array or a function of x;
    ``what`` names the system in the error; ``also(x)``, if given, must hold too for
    convergence (a constraint the residual hardly sees), unless the residual is below
    ``rtol`` and no step lowers it further. ``settled(x, F(x))``, if given, is asked after
    every step whose residual is still above ``rtol``: True ends the solve there (the
    caller's own estimate of the distance from the solution is small enough for its use).
    """
    size = scale if callable(scale) else (lambda _: scale)  # noqa: E731
    x = np.array(x0, dtype=float)
    r = residual(x)
    err, norm = _measure(r, size(x))
    for it in range(max_iter + 1):
        done = err <= rtol or (it > 0 and settled is not None and settled(x, r))
        if done and (also is None or also(x)):
            return x, it, err
        if it == max_iter or not np.isfinite(err):
            break
        dx = step(x, r, err)
        lam = 1.0
        while True:
            trial = np.maximum(x + lam * dx, 0.1 * x)
            r_t = residual(trial)
            err_t, norm_t = _measure(r_t, size(trial))
            if norm_t < norm or lam < 1e-3:
                break
            lam *= 0.5
        if not norm_t < norm:
            if err <= rtol:
                # the residual is solved and no step lowers it: ``also`` is then held off by
                # round-off, which the caller's own checks report (a sum of classes 1.8e-9
                # off 1 by a feed zone smaller than a grain, say)
                return x, it, err
            # not even a thousandth of the step lowers the residual: the iterations that
            # remain would repeat this search from the same point (measured: no solve of the
            # package ever converged after one; a stage that did this ran to max_iter, 40
            # Newton steps and 400 residuals, before its time step was retried shorter)
            raise ConvergenceError(f"{what}: Newton stalled at the scaled residual {err:.3g} "
                                   f"after {it + 1} iterations (no step lowers it)")
        x, r, err, norm = trial, r_t, err_t, norm_t
    raise ConvergenceError(f"{what}: Newton did not reach the scaled residual {rtol:g} in "
                           f"{max_iter} iterations (residual {err:.3g})")


GMRES_FLOOR = 1e-10
"""The most accurate GMRES solve a Krylov Newton step asks for."""

GMRES_NONLINEAR = 10.0
"""Far from the solution a Krylov Newton step's GMRES is asked for a relative residual of
this many times the scaled residual (:func:`gmres_tolerance`)."""


def gmres_tolerance(error: float, tol: float) -> float:
    """Relative residual asked of the GMRES solve of a Krylov Newton step (inexact Newton),
    from the current scaled residual ``error`` and Newton's tolerance ``tol``.

    Far from the solution the step's linearisation error, about C error^2, outweighs any
    linear residual below C error: on the transients' stages C is 25-35 (a stage predicted
    to 1.5e-4 lands at 8e-7 after one step, whatever GMRES is asked), so the step asks
    :data:`GMRES_NONLINEAR` (10) times ``error``. Near the solution a linear residual of
    ``0.1 tol / error`` (relative) is enough to land below ``tol``. The larger of the two,
    kept in [:data:`GMRES_FLOOR`, 1e-2]: asking ``error`` instead took 45 % fewer GMRES
    iterations than a fixed 1e-8 for 3 % more Newton steps (the figure-1 heap, 50 bins);
    10 ``error`` instead of ``error`` took 9-11 % fewer again on the transients (a 20-bin
    heap whose feed switches, 4 s: 1328 -> 1203, Newton steps 417 -> 420, 16.4 -> 14.9 s; a
    50-bin cone, 0.2 s: 485 -> 433) and as many on the steady march; 30 ``error`` took more
    Newton steps for fewer GMRES iterations and no less time.
    """
    return float(np.clip(max(GMRES_NONLINEAR * error, 0.1 * tol / max(error, 1e-300)),
                         GMRES_FLOOR, 1e-2))


def gmres(matvec: Callable[[NDArray], NDArray], precondition: Callable[[NDArray], NDArray],
          b: NDArray, rtol: float, max_iter: int = 200) -> tuple[NDArray, int]:
    """Right-preconditioned GMRES without restarts: x with |A x - b| <= rtol |b|.

    The Arnoldi basis is one array, so each iteration's orthogonalisation is two matrix-vector
    products (classical Gram-Schmidt applied twice), not a Python loop over the basis (the
    second pass is needed: with these preconditioners the first cancels most of the vector
    in every iteration measured, below the 1/sqrt(2) of its norm at which Daniel, Gragg,
    Kaufman & Stewart's criterion asks for it); Givens rotations keep the least-squares
    residual up to date at no cost.
    The preconditioned basis vectors are kept too, so the solution is their combination
    rather than one more preconditioner solve (a quarter of them in a typical 3-iteration
    solve of a layer). The bases of long vectors live in buffers kept between the solves of
    one thread (:func:`_bases`). Returns (x, iterations); raises ConvergenceError if
    ``max_iter`` is not enough.
    """
    beta = float(np.linalg.norm(b))
    if beta == 0.0:
        return np.zeros_like(b), 0
    # the basis and the Hessenberg matrix grow as needed: most solves take a few
    # iterations, and allocating for max_iter cost more than the iterations of a column
    rows = min(max_iter, 16)
    # long vectors: the thread's kept buffers, taken out while this solve runs (a solve
    # inside its own operators finds none and makes its own)
    keep = b.size >= _KEPT_FROM
    buffers = [_BUFFERS.__dict__.pop("held", None) if keep else None]
    try:
        basis, solved = _bases(rows, b.size, buffers)   # solved: the preconditioned basis
        basis[0] = b / beta
        hess = np.zeros((rows + 1, rows))
        cs, sn = np.zeros(max_iter), np.zeros(max_iter)
        g = np.zeros(max_iter + 1)
        g[0] = beta
        for j in range(max_iter):
            if j == rows:
                rows = min(2 * rows, max_iter)
                basis, solved = _bases(rows, b.size, buffers, basis, solved)
                hess = np.pad(hess, ((0, rows + 1 - hess.shape[0]),
                                     (0, rows - hess.shape[1])))
            solved[j] = precondition(basis[j])
            w = matvec(solved[j])
            for _ in range(2):
                coef = basis[: j + 1] @ w
                w -= coef @ basis[: j + 1]
                hess[: j + 1, j] += coef
            h_next = float(np.linalg.norm(w))
            _rotate(hess, cs, sn, g, j, h_next)
            if abs(g[j + 1]) <= rtol * beta or h_next == 0.0:
                return _back_substitute(hess, g, j + 1) @ solved[: j + 1], j + 1
            basis[j + 1] = w / h_next
    finally:
        if keep and buffers[0] is not None and len(buffers[0][1]) <= _KEPT_ROWS:
            _BUFFERS.held = buffers[0]
    raise ConvergenceError(f"GMRES did not reach rtol {rtol:g} in {max_iter} iterations "
                           f"(residual {abs(g[max_iter]) / beta:.3g})")


_BUFFERS = threading.local()
_KEPT_FROM = 1 << 16          # vectors this long and longer: their bases are kept
_KEPT_ROWS = 32               # ... when no longer than this (a solve of 200 iterations
#                               of a layer's vectors would hold 2 GB)


def _bases(rows: int, size: int, buffers: list, basis: NDArray | None = None,
           solved: NDArray | None = None) -> tuple[NDArray, NDArray]:
    """GMRES's two bases, (rows + 1, size) and (rows, size): views of ``buffers[0]`` (a
    pair of arrays, or None) where they fit, else of a new pair put there, holding what
    ``basis`` and ``solved`` (the smaller bases of the same solve, if given) hold.

    A layer's basis vector is megabytes (a 50-class cone: 5.6 MB); arrays that large come
    fresh from the operating system at each allocation, and touching their pages cost
    about 1.7 ms a vector, a tenth of an iteration: :func:`gmres` keeps the buffers of
    long vectors between its solves, per thread, so that solves in threads of one process
    never share a basis. Short vectors (a column's) come from the heap at no such cost.
    """
    held = buffers[0]
    if held is None or held[0].shape[0] < rows + 1 or held[0].shape[1] != size:
        held = np.empty((rows + 1, size)), np.empty((rows, size))
        if basis is not None:
            held[0][: basis.shape[0]], held[1][: solved.shape[0]] = basis, solved
        buffers[0] = held
    return held[0][: rows + 1], held[1][:rows]


@njit(cache=True)
def _rotate(hess, cs, sn, g, j, h_next):
    """Column j of the Hessenberg matrix ``hess``: the earlier Givens rotations (cs, sn)
    applied to it, then the rotation that zeroes its subdiagonal ``h_next``, applied to it
    and to the least-squares right-hand side ``g`` (whose entry j + 1 is then the residual
    norm). Compiled: a Python loop over the rotations and a dozen scalar numpy calls per
    iteration cost more than a column's preconditioner."""
    for k in range(j):
        a, c = hess[k, j], hess[k + 1, j]
        hess[k, j] = cs[k] * a + sn[k] * c
        hess[k + 1, j] = -sn[k] * a + cs[k] * c
    r = np.hypot(hess[j, j], h_next)
    if r != 0.0:
        cs[j], sn[j] = hess[j, j] / r, h_next / r
    else:
        cs[j], sn[j] = 1.0, 0.0
    hess[j, j] = r
    first = g[j]
    g[j + 1] = -sn[j] * first
    g[j] = cs[j] * first


@njit(cache=True)
def _back_substitute(hess, g, k):
    """y with triu(hess[:k, :k]) y = g[:k] (the rotated Hessenberg matrix is upper
    triangular)."""
    y = np.empty(k)
    for i in range(k - 1, -1, -1):
        total = g[i]
        for m in range(i + 1, k):
            total -= hess[i, m] * y[m]
        y[i] = total / hess[i, i]
    return y
