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
