"""Scalar pair law of the AGF model (paper, Sec. III.D: the repulsive and attractive potentials).

Both the repulsion and the adhesion are the same harmonic expression
``V(r) = (eps/2) (1 - r/d)^2``; what differs is *where* it acts (bonded pairs at
all r, non-bonded pairs only for r < d).  That selection is made where the law
is mapped over pairs (:mod:`agf_net.mechanics`), not here.
"""
from __future__ import annotations

import numpy as np


def harmonic(r: np.ndarray, d: np.ndarray, eps: float = 1.0):
    """Energy and its first two radial derivatives.

    Parameters
    ----------
    r, d : (P,) float
        Pair distances and contact distances ``d_ij = (d_i + d_j)/2``.

    Returns
    -------
    e, de, d2e : (P,) float
        ``V``, ``dV/dr`` and ``d2V/dr2``.

    Examples
    --------
    >>> harmonic(np.array([0.9]), np.array([1.0]))[0]
    array([0.005])
    """
    e, de = harmonic_force(r, d, eps)
    return e, de, harmonic_curvature(d, eps)


def harmonic_force(r: np.ndarray, d: np.ndarray, eps: float = 1.0):
    """``V`` and ``dV/dr`` only (what forces need; :func:`harmonic` adds ``d2V/dr2``)."""
    x = 1.0 - r / d
    return 0.5 * eps * x * x, -eps * x / d


def strain(r: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``r/d - 1``: a pair's contribution to the particle stress of Eq. (5).

    Eq. (5) reads ``sigma(i) = -sum_j (d_ij/eps) f_ij`` with ``f_ij = -dV/dr``;
    for the harmonic law this is exactly ``sum_j (r_ij/d_ij - 1)``.
    """
    return r / d - 1.0


def harmonic_slope(r: np.ndarray, d: np.ndarray, eps: float = 1.0) -> np.ndarray:
    """``dV/dr`` alone (the same bits as :func:`harmonic_force`'s second result)."""
    return -eps * (1.0 - r / d) / d


def harmonic_curvature(d: np.ndarray, eps: float = 1.0) -> np.ndarray:
    """``d2V/dr2 = eps / d^2``: constant in ``r`` (a function of the contact distances only)."""
    return eps / (d * d)
