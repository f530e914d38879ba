"""Many independent tridiagonal systems: factorised by one LAPACK call and solved all at
once (:class:`Tridiagonals`), or factorised side by side and solved one group after another,
each group's right-hand side depending on the two solved before it (:class:`TridiagonalChain`).

The Krylov preconditioners of :mod:`fipy_seg.schemes.flowing_layer` solve one tridiagonal
system across the layer per class and column, and one per column for the mixture. Stacked
end to end with zero coupling between neighbours, the systems are one tridiagonal matrix,
which ``dgttrf`` factorises and ``dgttrs`` solves in one call each: that serves a column's
solve and the mixture's. The whole layer's preconditioner is a forward substitution along
the layer, one column's systems after another; there the elimination is LAPACK's
(``dgttrf``'s partial pivoting, ``dgtts2``'s solve) run by compiled loops over a column's
classes side by side. LAPACK eliminates one system at a time, each step waiting for the one
before: on a 224-column, 50-class layer the factorisation took 29-50 ms stacked and 16-20 ms
side by side; the solve, which streams a dozen arrays of the layer's size, 12-15 ms either
way.

Plain numpy/scipy/numba: this module never imports FiPy.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray
from scipy.linalg import lapack

from fipy_seg.linalg.newton import ConvergenceError


class Tridiagonals:
    """Independent tridiagonal systems along axis -2 of arrays (..., size, groups).

    Parameters
    ----------
    lower, upper : ndarray (..., size - 1, groups)
        Sub- and super-diagonals: ``lower[..., j, :]`` couples unknown j + 1 to unknown j
        (row j + 1), ``upper[..., j, :]`` unknown j to j + 1 (row j).
    main : ndarray (..., size, groups)
        Diagonals; one system per leading index and group (the last axis).
    """

    def __init__(self, lower: NDArray, main: NDArray, upper: NDArray) -> None:
        self.shape = main.shape
        # group-major, then the leading axes, then the system: one long tridiagonal
        # matrix whose couplings between consecutive systems are zero
        off = np.zeros((2,) + main.shape)
        off[0][..., :-1, :] = lower
        off[1][..., :-1, :] = upper
        dl, du = (self._flat(o)[:-1] for o in off)
        self._factors = lapack.dgttrf(dl, self._flat(main), du)
        info = self._factors[-1]
        if info != 0:
            # info - 1 is the zero pivot's flat index, groups first (:meth:`_flat`)
            shape = (main.shape[-1],) + main.shape[:-1]
            group, *where = (int(i) for i in np.unravel_index(info - 1, shape))
            raise ConvergenceError(f"a tridiagonal operator is singular (zero pivot at "
                                   f"{tuple(where)} of group {group}, the systems' "
                                   f"(leading..., row) of shape {main.shape[:-1]})")

    @staticmethod
    def _flat(a: NDArray) -> NDArray:
        """a (..., size, groups) flat in group-major order (a copy only for several groups,
        the moving of the axis is not free on a column's small arrays)."""
        return a.ravel() if a.shape[-1] == 1 else np.moveaxis(a, -1, 0).ravel()

    def solve(self, b: NDArray) -> NDArray:
        """All systems at once, for right-hand sides b shaped like ``main``."""
        x = lapack.dgttrs(*self._factors[:5], self._flat(b))[0]
        if self.shape[-1] == 1:
            return x.reshape(self.shape)
        return np.moveaxis(x.reshape((self.shape[-1],) + self.shape[:-1]), 0, -1)


class TridiagonalChain:
    """Independent tridiagonal systems in groups, solved one group after another.

    The factors are held group-major, ``(groups, leading, size)``, each group's values
    contiguous as the solve reads them (a column's: 25 kB an array for 50 classes of 63
    cells, about ten such arrays read and written while the loop runs across its systems).

    Parameters
    ----------
    lower, upper : ndarray (leading, size - 1, groups)
        Sub- and super-diagonals (row j + 1 and row j), as :class:`Tridiagonals` takes them.
    main : ndarray (leading, size, groups)
        Diagonals; one system per leading index (a class) and group (a column).
    """

    def __init__(self, lower: NDArray, main: NDArray, upper: NDArray) -> None:
        leading, size, groups = main.shape
        self._inverse = np.ascontiguousarray(main.transpose(2, 0, 1), dtype=float)
        self._dl, self._du, self._du2 = np.zeros((3, groups, leading, size))
        self._dl[..., :-1] = lower.transpose(2, 0, 1)
        self._du[..., :-1] = upper.transpose(2, 0, 1)
        self._swapped = np.zeros((groups, leading, size), dtype=np.bool_)
        info = _factor(self._dl, self._inverse, self._du, self._du2, self._swapped)
        if info != 0:
            where = tuple(int(i) for i in np.unravel_index(info - 1, self._inverse.shape))
            raise ConvergenceError(f"a tridiagonal operator is singular (zero pivot at "
                                   f"{where} of (column, class, cell))")

    def solve_chain(self, first: NDArray, second: NDArray, rhs: NDArray) -> NDArray:
        """x with, for every group m,

            T_m x[m] = rhs[m] + first[m] x[m - 1] + second[m] x[m - 2]

        (products element by element; ``first[0]`` and ``second[:2]`` are not used), T_m the
        systems of group m; every array in the factors' layout, (groups, leading, size)."""
        out = np.empty(self._inverse.shape)
        _chain(self._dl, self._inverse, self._du, self._du2, self._swapped,
               *(np.ascontiguousarray(a, dtype=float) for a in (first, second, rhs)), out)
        return out


@njit(cache=True)
def _factor(dl, d, du, du2, swapped):
    """LAPACK dgttrf's LU with partial pivoting of each system (groups, leading, size), the
    systems of a group side by side (the innermost loop runs across them: its iterations
    are independent, where one system's elimination waits on each step), in place:
    ``dl`` the multipliers, ``du``/``du2`` the first and second super-diagonals of U,
    ``swapped`` where rows i and i + 1 were interchanged; ``d`` becomes the reciprocal of
    U's diagonal (the solve multiplies: a division's latency was half of its loop).
    Returns 0, or 1 + the flat index of the first zero pivot of U (in the arrays' order)."""
    groups, leading, size = d.shape
    for m in range(groups):
        for i in range(size - 1):
            for k in range(leading):
                if abs(d[m, k, i]) >= abs(dl[m, k, i]):
                    if d[m, k, i] != 0.0:
                        fact = dl[m, k, i] / d[m, k, i]
                        dl[m, k, i] = fact
                        d[m, k, i + 1] = d[m, k, i + 1] - fact * du[m, k, i]
                else:
                    fact = d[m, k, i] / dl[m, k, i]
                    d[m, k, i] = dl[m, k, i]
                    dl[m, k, i] = fact
                    temp = du[m, k, i]
                    du[m, k, i] = d[m, k, i + 1]
                    d[m, k, i + 1] = temp - fact * d[m, k, i + 1]
                    if i < size - 2:
                        du2[m, k, i] = du[m, k, i + 1]
                        du[m, k, i + 1] = -fact * du[m, k, i + 1]
                    swapped[m, k, i] = True
        for k in range(leading):
            for i in range(size):
                if d[m, k, i] == 0.0:
                    return 1 + (m * leading + k) * size + i
                d[m, k, i] = 1.0 / d[m, k, i]
    return 0


@njit(cache=True)
def _chain(dl, inverse, du, du2, swapped, first, second, rhs, out):
    """:meth:`TridiagonalChain.solve_chain` into ``out``: each group's right-hand side, then
    LAPACK dgtts2's steps (L with the row interchanges, then U with its second
    super-diagonal, multiplied by the ``inverse`` of its diagonal), the group's systems
    side by side as in :func:`_factor`."""
    groups, leading, size = rhs.shape
    for m in range(groups):
        b = out[m]
        for k in range(leading):
            for i in range(size):
                v = rhs[m, k, i]
                if m > 0:
                    v += first[m, k, i] * out[m - 1, k, i]
                if m > 1:
                    v += second[m, k, i] * out[m - 2, k, i]
                b[k, i] = v
        for i in range(size - 1):                        # L, with the row interchanges
            for k in range(leading):
                if swapped[m, k, i]:
                    t = b[k, i] - dl[m, k, i] * b[k, i + 1]
                    b[k, i] = b[k, i + 1]
                    b[k, i + 1] = t
                else:
                    b[k, i + 1] -= dl[m, k, i] * b[k, i]
        for k in range(leading):                         # U
            b[k, size - 1] *= inverse[m, k, size - 1]
        if size > 1:
            for k in range(leading):
                b[k, size - 2] = ((b[k, size - 2] - du[m, k, size - 2] * b[k, size - 1])
                                  * inverse[m, k, size - 2])
        for i in range(size - 3, -1, -1):
            for k in range(leading):
                b[k, i] = ((b[k, i] - du[m, k, i] * b[k, i + 1] - du2[m, k, i] * b[k, i + 2])
                           * inverse[m, k, i])
