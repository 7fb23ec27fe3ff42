"""Sparse symmetric positive-definite solves: CHOLMOD (fast path) or SciPy SuperLU.

:class:`SPDSolver` keeps CHOLMOD's symbolic analysis while the matrix pattern
(identified by a key the caller provides) stays the same, and refactorises in
place.  Without scikit-sparse it falls back to SuperLU in symmetric mode with
diagonal pivots, ``P A P^T = L U`` with ``U = D L^T``, whose pivots then give the
inertia, the most negative pivot and its direction of negative curvature as
CHOLMOD's LDL^T does (until the eighteenth session only the first: Newton without
CHOLMOD stayed on saddles that it leaves with CHOLMOD), and says so once with a warning.
"""
from __future__ import annotations

import warnings

from ..errors import InputError
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..spkernels import lower_symmetric_matvec  # noqa: F401  (re-exported for the solvers)

try:  # pragma: no cover - depends on the installation
    from sksparse import cholmod as _cholmod
except Exception:  # ImportError, or a broken shared library
    _cholmod = None

HAVE_CHOLMOD = _cholmod is not None
_warned = False
SIMPLICIAL_BELOW = 50000  # unknowns; simplicial LDL^T (with a sign check of D) below, supernodal above


class NotPositiveDefinite(Exception):
    """The (shifted) matrix is not positive definite."""


def default_backend() -> str:
    return "cholmod" if HAVE_CHOLMOD else "scipy"


class SPDSolver:
    """Factorise ``H + shift*I`` and solve; reuse the symbolic analysis per pattern key.

    Parameters
    ----------
    backend : {"auto", "cholmod", "scipy"}
    """

    def __init__(self, backend: str = "auto"):
        global _warned
        if backend == "auto":
            backend = default_backend()
            if backend == "scipy" and not _warned:
                warnings.warn("scikit-sparse (CHOLMOD) is not available: using SciPy SuperLU, "
                              "which is slower", RuntimeWarning, stacklevel=2)
                _warned = True
        if backend == "cholmod" and not HAVE_CHOLMOD:
            raise InputError("backend 'cholmod' requested but scikit-sparse is not installed")
        if backend not in ("cholmod", "scipy"):
            raise InputError(f"unknown linear-algebra backend {backend!r}; choose from auto, cholmod, scipy")
        self.backend = backend
        self.lower_only = backend == "cholmod"
        self._key = None
        self._factor = None
        self._valid = False
        self._simplicial = False
        self.n_analyze = 0
        self.last_min_pivot = None  # most negative LDL^T pivot of the last failed factorisation
        self._failed_lu = None  # SciPy: that factorisation, for negative_curvature
        self.n_factor = 0
        self.n_solve = 0

    def factorize(self, H: sp.csc_matrix, key, shift: float = 0.0) -> None:
        """Raise :class:`NotPositiveDefinite` if ``H + shift*I`` is not SPD."""
        self.n_factor += 1
        self.last_min_pivot = None
        if self.backend == "cholmod":
            if key is None or key != self._key or self._factor is None:
                # simplicial is faster than supernodal for these sparse 2-D networks up to ~10^5
                # unknowns (measured at 1e3 and 4e3: 20-25%); supernodal (BLAS) beyond
                mode = "simplicial" if H.shape[0] < SIMPLICIAL_BELOW else "supernodal"
                self._factor = _cholmod.analyze(H, mode=mode)
                self._simplicial = mode == "simplicial"
                self._key = key
                self.n_analyze += 1
            self._valid = False
            try:
                self._factor.cholesky_inplace(H, beta=shift)
            except _cholmod.CholmodNotPositiveDefiniteError as exc:
                self._valid = False  # the numeric factor is not usable; the analysis still is
                raise NotPositiveDefinite(str(exc)) from None
            if self._simplicial:
                # simplicial CHOLMOD computes LDL^T, which succeeds for indefinite matrices: the
                # signs of D are the inertia (Sylvester), so positive definite iff all D > 0
                d = self._factor.D()
                if not (np.all(np.isfinite(d)) and np.all(d > 0)):
                    self.last_min_pivot = float(np.min(d)) if np.all(np.isfinite(d)) else -np.inf
                    raise NotPositiveDefinite(f"LDL^T pivot {float(np.min(d)):.3e} is not positive")
            self._valid = True
            return
        A = H if shift == 0.0 else H + shift * sp.identity(H.shape[0], format="csc")
        self._failed_lu = None
        try:
            lu = spla.splu(A.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options={"SymmetricMode": True})
        except RuntimeError as exc:  # exactly singular
            self._factor = None
            raise NotPositiveDefinite(str(exc)) from None
        piv = lu.U.diagonal()
        if not np.all(np.isfinite(piv)) or np.any(piv <= 0):
            self._factor = None
            if np.all(np.isfinite(piv)) and np.array_equal(lu.perm_r, lu.perm_c):
                # diagonal pivots in a symmetric order: P A P^T = L D L^T with D = diag(U), so the
                # pivots are the inertia, as with CHOLMOD (the shift guess and negative_curvature)
                self.last_min_pivot = float(np.min(piv))
                self._failed_lu = lu
            raise NotPositiveDefinite(f"pivot {float(np.min(piv)):.3e} is not positive")
        self._factor = lu
        self._key = key
        self._valid = True
        self.n_analyze += 1

    def negative_curvature(self) -> np.ndarray | None:
        """A direction ``x`` with ``x^T A x = d_k < 0``, from the last failed factorisation of ``A``.

        Simplicial CHOLMOD computes ``P A P^T = L D L^T`` also for an indefinite ``A``; for the
        most negative pivot ``d_k``, ``x = P^T L^-T e_k`` has ``x^T A x = d_k``.  None when
        there is no such factorisation (the last one succeeded, supernodal, SciPy backend).
        Valid only until the next :meth:`factorize`.
        """
        piv = self.last_min_pivot
        if piv is None or not np.isfinite(piv):
            return None
        if self.backend == "scipy":
            return self._superlu_negative_curvature()
        if not (self._simplicial and self._factor is not None):
            return None
        d = self._factor.D()
        e = np.zeros(len(d))
        e[int(np.argmin(d))] = 1.0
        x = self._factor.apply_Pt(self._factor.solve_Lt(e, use_LDLt_decomposition=True))
        return x if np.all(np.isfinite(x)) else None

    def _superlu_negative_curvature(self) -> np.ndarray | None:
        """The same direction from SuperLU's failed ``P A P^T = L U`` (diagonal pivots, a
        symmetric order: ``U = D L^T``): ``x = P^T L^-T e_k``, ``k`` the most negative pivot."""
        lu = self._failed_lu
        if lu is None:
            return None
        d = lu.U.diagonal()
        e = np.zeros(len(d))
        e[int(np.argmin(d))] = 1.0
        y = spla.spsolve_triangular(lu.L.T.tocsr(), e, lower=False, unit_diagonal=True)
        x = y[lu.perm_c]  # P A P^T has A[i, j] at (perm_c[i], perm_c[j]): x = P^T y
        return x if np.all(np.isfinite(x)) else None

    @property
    def key(self):
        """Pattern key of the current factorisation (None if there is none)."""
        return self._key if self._factor is not None and self._valid else None

    def solve(self, b: np.ndarray) -> np.ndarray:
        self.n_solve += 1
        if self.backend == "cholmod":
            return self._factor(b)
        return self._factor.solve(b)

    def stats(self) -> dict:
        return {"backend": self.backend, "analyses": self.n_analyze,
                "factorizations": self.n_factor, "solves": self.n_solve}

