"""Many independent tridiagonal systems, factorised by one LAPACK call and solved all at once
or one group at a time.

The Krylov preconditioners of :mod:`fipy_seg.schemes.flowing_layer` solve one tridiagonal
system across the layer per class and column. Stacked end to end with zero coupling between
neighbours, they are one tridiagonal matrix: ``dgttrf`` factorises all of them in one call
and, because a zero sub-diagonal never triggers a row interchange, its factors split into the
factors of each system (pivot indices shifted by the system's offset). A forward
substitution along the layer (:meth:`Tridiagonals.solve_chain`) then solves one column's
systems after another: a compiled loop (numba) applies LAPACK's own factors as ``dgttrs``
would (its ``dgtts2`` elimination), because one ``dgttrs`` call per column from Python cost
more in the calls than in the arithmetic (224 columns of 50 classes: 27 ms an application
against 5 ms).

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
            raise ConvergenceError(f"a tridiagonal operator is singular (LAPACK info {info})")
        self._reciprocal: NDArray | None = None      # 1 / U's diagonal, for solve_chain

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

    def solve_chain(self, first: NDArray, second: NDArray, rhs: NDArray) -> NDArray:
        """The groups one after another, each coupled to the two before it: x with, for
        every group m,

            T_m x[m] = rhs[m] + first[m] x[m - 1] + second[m] x[m - 2]

        (products element by element; ``first[0]`` and ``second[:2]`` are not used), T_m the
        systems of group m. The arrays are group-major, (groups, ..., size): the transpose
        of ``main``'s layout, each group's values contiguous as the loop reads them (in
        ``main``'s layout the same loop took 1.4x the time of 224 ``dgttrs`` calls)."""
        flat = (self.shape[-1], -1)
        out = np.empty_like(rhs, dtype=float)
        if self._reciprocal is None:
            self._reciprocal = 1.0 / self._factors[1]
        dl, _, du, du2, piv, _ = self._factors
        arrays = (np.ascontiguousarray(a, dtype=float).reshape(flat)
                  for a in (first, second, rhs))
        _chain(dl, self._reciprocal, du, du2, piv, *arrays, out.reshape(flat))
        return out


@njit(cache=True)
def _chain(dl, inverse, du, du2, piv, first, second, rhs, out):
    """:meth:`Tridiagonals.solve_chain` on arrays (groups, leading x size): each group's
    right-hand side one segment of the stacked factors (group-major, then leading, then
    size: the order of ``Tridiagonals._flat``), solved by LAPACK's dgtts2 steps (the row
    interchanges of ``piv``, 1-based, then the upper factor with its second super-diagonal
    ``du2``, multiplied by the ``inverse`` of its diagonal: a division's latency was half
    the loop's time) in place in ``out``."""
    groups, seg = rhs.shape
    for m in range(groups):
        b = out[m]
        for i in range(seg):
            v = rhs[m, i]
            if m > 0:
                v += first[m, i] * out[m - 1, i]
            if m > 1:
                v += second[m, i] * out[m - 2, i]
            b[i] = v
        o = m * seg
        for i in range(seg - 1):                  # L, with the row interchanges
            g = o + i
            if piv[g] - 1 == g:
                b[i + 1] -= dl[g] * b[i]
            else:
                t = b[i] - dl[g] * b[i + 1]
                b[i] = b[i + 1]
                b[i + 1] = t
        b[seg - 1] *= inverse[o + seg - 1]        # U
        if seg > 1:
            b[seg - 2] = (b[seg - 2] - du[o + seg - 2] * b[seg - 1]) * inverse[o + seg - 2]
        for i in range(seg - 3, -1, -1):
            g = o + i
            b[i] = (b[i] - du[g] * b[i + 1] - du2[g] * b[i + 2]) * inverse[g]
