"""Jammed bidisperse disk packings (paper, Appendix C.1; Gao, Blawzdziewicz & O'Hern 2006).

Disks are placed at random in a periodic square box and the packing fraction is
bisected: at each trial ``phi`` the configuration is rescaled affinely and the
purely repulsive energy is minimised: L-BFGS removes the large overlaps (to max|F| <= 1e-6),
then Newton with Cholesky solves, shifted where rattlers make the Hessian
singular, converges to max|F| <= 1e-13.  A state is *jammed* when its minimised
energy per disk is above ``e_low``, and the search stops when it lies in the
window ``[e_low, e_high]`` (defaults 1e-14 and 2e-14, in units of eps: mean
overlaps of order 1e-7 diameters), or when the bracket on phi is below round-off.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .box import Box
from .errors import InputError
from .network import Network
from .solvers.lbfgs import LBFGSSolver
from .solvers.newton import NewtonSolver


@dataclass
class Packing:
    pos: np.ndarray
    diam: np.ndarray
    box: Box
    phi: float
    energy_per_disk: float
    minimizations: int
    seconds: float
    converged: bool

    def network(self, cutoff: float = 1.1, periodic=(True, False)) -> Network:
        """The bonded network of this packing: bonds for ``r_ij <= cutoff * d_ij``.

        ``periodic`` sets the network's boundary: ``(True, False)`` (the paper's:
        periodic x, free y; pairs that are neighbours only through the y edge get
        no bond) or ``(True, True)``.
        """
        from .network import build_bonds

        box = Box(self.box.lengths, periodic)
        return Network(self.pos, self.diam, build_bonds(self.pos, self.diam, box, cutoff), box)


def bidisperse_diameters(n: int, ratio: float = 1.1, fraction_small: float = 0.5) -> np.ndarray:
    """First ``round(n * fraction_small)`` disks of diameter 1, the rest ``ratio``."""
    ns = int(round(n * fraction_small))
    return np.concatenate([np.ones(ns), np.full(n - ns, ratio)])


def box_length(diam: np.ndarray, phi: float) -> float:
    return math.sqrt(float(np.sum(np.pi * diam**2 / 4.0)) / phi)


def jammed_packing(n: int = 512, rng: np.random.Generator | None = None, ratio: float = 1.1,
                   fraction_small: float = 0.5, phi_start: float = 0.80, dphi: float = 0.01,
                   e_low: float = 1e-14, e_high: float = 2e-14, max_minimizations: int = 80,
                   progress=None) -> Packing:
    """A just-jammed packing of ``n`` disks in a fully periodic square box.

    Parameters
    ----------
    n : int
        Number of disks (>= 16).
    rng : numpy.random.Generator
        Source of the random initial positions (same seed, same packing).
    ratio, fraction_small : float
        Diameter ratio and fraction of small disks.
    phi_start, dphi : float
        First trial packing fraction and initial compression step.
    e_low, e_high : float
        Window of the residual energy per disk that counts as just jammed.

    Returns
    -------
    Packing
        ``pos`` (n, 2) in ``[0, L)``, ``diam`` (n,), ``box`` (fully periodic), ``phi``.
    """
    if n < 16:
        raise InputError(f"a packing needs at least 16 disks, got {n}")
    if rng is None:
        raise InputError("jammed_packing needs an explicit numpy.random.Generator")
    t0 = time.perf_counter()
    diam = bidisperse_diameters(n, ratio, fraction_small)
    L0 = box_length(diam, phi_start)
    unit = rng.random((n, 2))  # positions in units of the box length
    phi, lo, hi = phi_start, 0.0, math.inf
    best = None
    coarse = LBFGSSolver(ftol=1e-6, maxiter=20000)
    solver = NewtonSolver(ftol=1e-13, maxiter=200, max_step=0.25, shift_floor=1e-10)
    count = 0
    e_per = math.nan
    while count < max_minimizations:
        count += 1
        L = box_length(diam, phi)
        box = Box([L, L], [True, True])
        net = Network(unit * L, diam, np.zeros((0, 2), np.int64), box)
        res = solver.minimize(coarse.minimize(net).network)
        e_per = res.energy / n
        pos = res.network.pos
        unit = box.wrap(pos) / L
        if progress is not None:
            progress(count, phi, e_per)
        if e_per > e_high:
            hi = phi
            best = (pos, box, phi, e_per, res.converged)
        elif e_per < e_low:
            lo = phi
        else:
            best = (pos, box, phi, e_per, res.converged)
            break
        if hi - lo < 1e-13 * phi:
            break
        phi = 0.5 * (lo + hi) if math.isfinite(hi) else phi + dphi
    if best is None:
        raise InputError("packing did not jam: raise phi_start or max_minimizations")
    pos, box, phi, e_per, ok = best
    in_window = e_low <= e_per <= e_high
    return Packing(box.wrap(pos), diam, box, phi, e_per, count, time.perf_counter() - t0,
                   bool(ok and in_window))
