"""Sparse-times-dense products on SciPy's compiled kernels, without the dispatch of ``@``.

At N = 512 the arrays are small enough that ``A @ x`` spends about as long in SciPy's
Python-level dispatch (type checks, shape checks, result allocation) as in the product
itself.  These functions call the same compiled routines (``scipy.sparse._sparsetools``)
directly, so the results are bit-identical to ``A @ x``; where the private module is
missing they fall back to ``@``.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

try:  # SciPy's compiled sparse kernels (private, stable for many releases)
    from scipy.sparse import _sparsetools as _st
    _st.csc_matvec, _st.csr_matvec, _st.csr_matvecs  # noqa: B018
except Exception:  # pragma: no cover - a SciPy without them
    _st = None


class RawCSR:
    """CSR arrays ``(indptr, indices, data)`` of shape ``(m, n)``, without SciPy's format checks.

    For matrices built internally (structure correct by construction) that are only ever
    multiplied with :func:`csr_matvec` / :func:`csr_matvecs`; constructing a
    ``scipy.sparse.csr_matrix`` validates every index, which at N = 512 costs more than the
    products it serves between pair-list rebuilds.
    """

    __slots__ = ("indptr", "indices", "data", "shape")

    def __init__(self, data, indices, indptr, shape):
        idx = np.int64 if max(shape) >= 2 ** 31 - 1 or len(data) >= 2 ** 31 - 1 else np.int32
        self.indptr = np.ascontiguousarray(indptr, dtype=idx)
        self.indices = np.ascontiguousarray(indices, dtype=idx)
        self.data = np.ascontiguousarray(data, dtype=np.float64)
        self.shape = (int(shape[0]), int(shape[1]))

    def tocsr(self) -> sp.csr_matrix:
        return sp.csr_matrix((self.data, self.indices, self.indptr), shape=self.shape)

    def __matmul__(self, x):
        return csr_matvec(self, x) if np.ndim(x) == 1 else csr_matvecs(self, x)


def _scipy(A):
    return A.tocsr() if isinstance(A, RawCSR) else A


def csr_matvec(A: sp.csr_matrix | RawCSR, x: np.ndarray) -> np.ndarray:
    """``A @ x`` for a CSR matrix ``(m, n)`` of float64 and a contiguous ``(n,)`` float64 vector."""
    if _st is None:  # pragma: no cover
        return _scipy(A) @ x
    m, n = A.shape
    y = np.zeros(m)
    _st.csr_matvec(m, n, A.indptr, A.indices, A.data, x, y)
    return y


def csr_matvecs(A: sp.csr_matrix | RawCSR, X: np.ndarray) -> np.ndarray:
    """``A @ X`` for a CSR matrix ``(m, n)`` and a C-contiguous ``(n, k)`` float64 array."""
    if _st is None:  # pragma: no cover
        return _scipy(A) @ X
    m, n = A.shape
    k = X.shape[1]
    Y = np.zeros((m, k))
    _st.csr_matvecs(m, n, k, A.indptr, A.indices, A.data, X.ravel(), Y.ravel())
    return Y


def lower_symmetric_matvec(H: sp.csc_matrix):
    """``x -> A x`` for the symmetric ``A`` whose lower triangle (diagonal included) is ``H``.

    ``A x = L x + L^T x - diag(H) x``; the CSC arrays of ``H`` read as CSR are those of
    ``H^T``, so both products run on the same arrays without a transpose.  Valid while
    ``H``'s data are unchanged in place or only overwritten with the same pattern.
    """
    n = H.shape[0]
    indptr, indices, data = H.indptr, H.indices, H.data
    d = data[indptr[:-1]]  # sorted lower CSC: each column starts at its diagonal
    if _st is None:  # pragma: no cover
        HT = H.T
        return lambda x: H @ x + HT @ x - d * x

    def mv(x):
        y = np.zeros(n)
        _st.csc_matvec(n, n, indptr, indices, data, x, y)
        _st.csr_matvec(n, n, indptr, indices, data, x, y)
        y -= d * x
        return y
    return mv
