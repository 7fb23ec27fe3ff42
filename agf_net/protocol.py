"""Constriction probabilities and exact sampling of the AGF protocol (paper, Sec. III.F).

Pure functions of stresses and a ``numpy.random.Generator``; the loop that
equilibrates and constricts lives in :mod:`agf_net.run`.

Probability (Eq. 7, ``probability="paper"``)::

    P(i, n) = alpha * (1 + beta * (sigma_i / sigma_max^A)^p) / ((1 + |beta|) * N_A)
    sigma_max^A = max_{i in A} sign(beta) * sigma_i                       (Eq. 8)

Values below 0 (possible whenever ``beta * (sigma_i/sigma_max^A)^p < -1``) are
set to 0, values above 1 (only if ``alpha > N_A``) to 1.  For ``beta != 0`` the
normalisation requires ``sigma_max^A > 0``: when it is not, the run stops (the
paper's limit for beta > 0).

The authors' later code (``probability="floored"``)::

    P(i) = alpha * max(floor, 1 + beta * (sigma_i / stress_scale)^p) / ((1 + beta) * N_A)

with a fixed ``stress_scale`` (never below the baseline for ``floor = 1``),
also clipped to [0, 1].

Idle steps
----------
A step in which no disk constricts leaves the state unchanged, so the
probabilities stay the same until something happens.  :func:`next_event`
draws, exactly, the number of idle steps ``K`` (geometric with success
probability ``1 - prod(1 - P_i)``) and the set that constricts in the first
non-idle step (independent Bernoullis conditioned on at least one success:
the first successful index from its exact distribution, every later index
independently).  :func:`literal_step` is the step-by-step original, kept for
the equivalence test.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError


def constriction_probability(sigma_active: np.ndarray, beta: float, alpha: float = 1.0, p: int = 3,
                             probability: str = "paper", stress_scale: float = 0.464676666,
                             floor: float = 1.0):
    """Constriction probability of each active disk.

    Parameters
    ----------
    sigma_active : (N_A,) float
        Particle stress of the active disks.
    beta, alpha, p : float, float, odd int
    probability : {"paper", "floored"}

    Returns
    -------
    P : (N_A,) float or None
        ``None`` when the paper's normalisation ``sigma_max^A`` is not positive
        (``beta != 0``): the run must stop.
    sigma_norm : float
        The normalising stress: ``sigma_max^A`` of Eq. (8), or ``stress_scale``.

    Examples
    --------
    >>> P, smax = constriction_probability(np.array([1.0, -1.0, 0.5]), beta=1.0)
    >>> smax, P.round(4).tolist()
    (1.0, [0.3333, 0.0, 0.1875])
    """
    sigma_active = np.asarray(sigma_active, dtype=np.float64)
    n_active = sigma_active.size
    if n_active == 0:
        return np.zeros(0), 0.0
    if not np.all(np.isfinite(sigma_active)):
        raise InputError("an active disk's stress is NaN or inf: no constriction probability")
    if probability == "floored":
        with np.errstate(over="ignore", invalid="ignore"):  # saturation is clipped, 0 * inf checked
            s = sigma_active / stress_scale
            term = beta * s**p if beta != 0 else np.zeros_like(s)  # (overflowed s^p times 0 is 0)
            P = alpha * np.maximum(floor, 1.0 + term) / ((1.0 + beta) * n_active)
        return _clipped(P, "activity.stress_scale"), float(stress_scale)
    if probability != "paper":
        raise ValueError(f"unknown probability {probability!r}")
    # Eq. (8); with beta = 0 (sign 0) exactly 0.0, not the -0.0 a max over -0.0 entries gives
    smax = float(np.max(np.sign(beta) * sigma_active)) if beta != 0 else 0.0
    if beta == 0:
        return np.full(n_active, min(1.0, alpha / n_active)), smax
    if not smax > 0:
        return None, smax
    with np.errstate(over="ignore", invalid="ignore"):
        P = alpha * (1.0 + beta * (sigma_active / smax) ** p) / ((1.0 + abs(beta)) * n_active)
    return _clipped(P, "activity.alpha, activity.beta"), smax


def _clipped(P: np.ndarray, keys: str) -> np.ndarray:
    """``P`` clipped to [0, 1] (overflow to +-inf saturates); InputError where it is NaN.

    With finite stresses, a validated scene (``alpha > 0``) and the ``beta = 0`` case
    taken apart, overflow gives only +-inf; a NaN would be ``0 * inf`` from parameters
    outside the scene's ranges.
    """
    if np.isnan(P).any():
        raise InputError(f"constriction probabilities are not numbers ({keys} and activity.p give "
                         "0 * inf in double precision)")
    return np.clip(P, 0.0, 1.0)


def next_event(P: np.ndarray, rng: np.random.Generator):
    """Idle steps before the next step in which something constricts, and who constricts then.

    Parameters
    ----------
    P : (K,) float
        Per-step probabilities, fixed while nothing happens.
    rng : numpy.random.Generator

    Returns
    -------
    idle : int
        Number of steps in which nothing constricted (>= 0).
    chosen : (m,) int
        Indices into ``P`` that constrict in the step after them (m >= 1).
        Empty (with ``idle = -1``) if every ``P`` is 0: nothing can ever happen.
    """
    P = np.asarray(P, dtype=np.float64)
    if P.size == 0 or not np.any(P > 0):
        return -1, np.zeros(0, dtype=np.int64)
    with np.errstate(divide="ignore"):
        log_stay = np.log1p(-np.minimum(P, 1.0))  # log(1 - P_i), -inf where P_i = 1
    log_q = float(np.sum(log_stay))  # log probability of an idle step
    p_event = -np.expm1(log_q) if np.isfinite(log_q) else 1.0
    idle = int(rng.geometric(p_event)) - 1 if p_event < 1.0 else 0
    # first successful index: P(first = i) = prod_{j<i} (1 - P_j) * P_i / p_event
    prefix = np.concatenate([[0.0], np.cumsum(log_stay)[:-1]])
    w = np.exp(prefix) * P
    cdf = np.cumsum(w)
    u = rng.random() * cdf[-1]
    first = int(np.searchsorted(cdf, u, side="right"))
    first = min(first, P.size - 1)
    while w[first] == 0.0:  # guard against u landing on a zero-width bin by round-off
        first -= 1
    rest = first + 1 + np.flatnonzero(rng.random(P.size - first - 1) < P[first + 1:])
    return idle, np.concatenate([[first], rest]).astype(np.int64)


def literal_step(P: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One literal protocol step: every disk constricts independently with probability ``P_i``."""
    return np.flatnonzero(rng.random(np.asarray(P).size) < P).astype(np.int64)
