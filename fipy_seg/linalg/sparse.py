"""A fixed sparsity pattern: assemble CSC matrices from COO values without re-sorting."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray


class SparsePattern:
    """COO positions (rows, cols), duplicates allowed (they are summed), of a square matrix.

    The sort into CSC order is done once; :meth:`matrix` then only bins the values.
    """

    def __init__(self, rows: NDArray, cols: NDArray, size: int) -> None:
        keys = np.asarray(cols, dtype=np.int64) * size + np.asarray(rows, dtype=np.int64)
        unique, self._inverse = np.unique(keys, return_inverse=True)
        self._indices = (unique % size).astype(np.int32)
        counts = np.bincount(unique // size, minlength=size)
        self._indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        self._nnz = unique.size
        self.size = size

    def matrix(self, values: NDArray) -> sp.csc_matrix:
        data = np.bincount(self._inverse, weights=values, minlength=self._nnz)
        return sp.csc_matrix((data, self._indices, self._indptr), shape=(self.size, self.size))


def block_tridiagonal(n: int, cells: int, cell_blocks: bool = False) -> SparsePattern:
    """Sparsity of the balances of a column of cells with n classes each (class k of cell j
    is unknown j n + k): the four n x n blocks coupling the two cells of every face, the
    diagonal, and with ``cell_blocks`` a full n x n block per cell. Values are given in that
    order: the (lower, lower), (lower, upper), (upper, lower), (upper, upper) blocks of the
    faces (faces, n, n) each, the diagonal (cells, n), the cell blocks (cells, n, n)."""
    faces = cells - 1
    base = np.arange(cells)[:, None] * n + np.arange(n)[None, :]        # (cells, n)
    rows, cols = [], []
    for dr, dc in ((0, 0), (0, 1), (1, 0), (1, 1)):
        r = base[dr:faces + dr]
        c = base[dc:faces + dc]
        rows.append(np.broadcast_to(r[:, :, None], (faces, n, n)).ravel())
        cols.append(np.broadcast_to(c[:, None, :], (faces, n, n)).ravel())
    rows.append(base.ravel())
    cols.append(base.ravel())
    if cell_blocks:
        rows.append(np.broadcast_to(base[:, :, None], (cells, n, n)).ravel())
        cols.append(np.broadcast_to(base[:, None, :], (cells, n, n)).ravel())
    return SparsePattern(np.concatenate(rows), np.concatenate(cols), n * cells)
