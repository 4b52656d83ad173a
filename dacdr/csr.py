"""Sparse products over a graph's CSR rows, compiled (numba), and the small dense product of
the model's matrices on every agent's state.

scipy's sparse product costs some 10 us a call whatever the size, more than the rest of a
period's sensing at 100 agents; these loops are what the sensing and communication layers, the
compiled loop of whole periods, the reference's right-hand side and the linear-sampled period
share.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
import scipy.sparse as sp
from numba import njit

__all__ = ["csr_product", "csr_arrays", "CSR", "matmul_t", "ADD", "SET"]

#: a sparse matrix's CSR arrays (int64, int64, float64), as the compiled code takes them
CSR = namedtuple("CSR", "indptr indices data")

#: ``accumulate`` of :func:`csr_product` and :func:`matmul_t` from compiled code: out += and
#: out =.  A literal True or False there would have numba compile the function once for each
#: (its type is the literal value); these are bools of the run time, one compile for both.
ADD, SET = np.bool_(True), np.bool_(False)


@njit(cache=True, error_model="numpy")
def csr_product(indptr, indices, data, X, out, accumulate):
    """out (+)= A @ X for A in CSR form and X (cols, d) dense."""
    d = X.shape[1]
    for i in range(indptr.shape[0] - 1):
        for c in range(d):
            acc = out[i, c] if accumulate else 0.0
            for k in range(indptr[i], indptr[i + 1]):
                acc += data[k] * X[indices[k], c]
            out[i, c] = acc


@njit(cache=True, nogil=True, error_model="numpy")
def matmul_t(X, W, out, accumulate):
    """out (+)= X @ W.T for small dense X (k, c) and W (r, c), summed over W's columns in order
    (out must not be X): the model's matrices on every agent's state."""
    for i in range(X.shape[0]):
        for r in range(W.shape[0]):
            acc = out[i, r] if accumulate else 0.0
            for c in range(W.shape[1]):
                acc += X[i, c] * W[r, c]
            out[i, r] = acc


def csr_arrays(A) -> CSR:
    """:class:`CSR` (indptr, indices, data) of A as contiguous int64, int64, float64 arrays (duplicates summed)."""
    A = sp.csr_matrix(A)
    A.sum_duplicates()
    return CSR(np.ascontiguousarray(A.indptr, np.int64), np.ascontiguousarray(A.indices, np.int64),
               np.ascontiguousarray(A.data, float))
