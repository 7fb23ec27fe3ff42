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


def csr_matvec(A: sp.csr_matrix, x: np.ndarray) -> np.ndarray:
    """``A @ x`` for a CSR matrix ``(m, n)`` of float64 and a contiguous ``(n,)`` float64 vector."""
    if _st is None:  # pragma: no cover
        return A @ x
    m, n = A.shape
    y = np.zeros(m)
    _st.csr_matvec(m, n, A.indptr, A.indices, A.data, x, y)
    return y


def csr_matvecs(A: sp.csr_matrix, X: np.ndarray) -> np.ndarray:
    """``A @ X`` for a CSR matrix ``(m, n)`` and a C-contiguous ``(n, k)`` float64 array."""
    if _st is None:  # pragma: no cover
        return A @ X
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
