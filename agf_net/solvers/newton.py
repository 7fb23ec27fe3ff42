"""Newton's method on the sparse Hessian with Cholesky solves (the default solver).

One :class:`NewtonSolver` serves a whole run: it keeps the pair list, the
Hessian pattern and CHOLMOD's symbolic analysis between equilibria as long as
the network's bonds and the candidate pairs stay the same.

Zero modes and indefiniteness
-----------------------------
Without tethers a network has two rigid-translation zero modes.  They are
removed exactly by pinning one disk (its two rows/columns are dropped); because
the forces sum to zero, the pinned disk is in balance when all others are.
If the pinned Hessian is still not positive definite (floppy or buckling
directions, compressed bonds), the solver shifts it, ``H + mu I``, escalating
``mu`` by 10x until the factorisation succeeds and the step descends; each
shift is recorded in ``stats["shifts"]``.  Tethered networks have no zero
modes: nothing is pinned.

Line search
-----------
Backtracking on the energy (Armijo).  Near round-off the predicted decrease
is below the energy's own precision; there a step is accepted when the energy
did not rise beyond round-off and ``max_i |F_i|`` decreased.
"""
from __future__ import annotations

import time

import numpy as np

from .. import mechanics as mech
from ..network import Network
from .linalg import NotPositiveDefinite, SPDSolver
from .result import MinimizeResult

EPS = np.finfo(float).eps


class NewtonSolver:
    """Reusable Newton minimiser.

    Parameters
    ----------
    ftol : float
        Convergence when ``max_i |F_i| <= ftol``.
    maxiter : int
    backend : {"auto", "cholmod", "scipy"}
    max_step : float
        Largest displacement of any disk in one step (a trust radius), in
        small-disk diameters.
    skin : float
        Verlet skin of the candidate pair list.
    """

    method = "newton"

    def __init__(self, ftol: float = 1e-12, maxiter: int = 100, backend: str = "auto",
                 max_step: float = 0.5, skin: float = 0.6, shift_floor: float = 0.0,
                 contact_margin: float = 0.15,
                 chord: bool = True, chord_ratio: float = 0.05,
                 floppy_shift: bool = True, krylov: bool = True):
        self.ftol = float(ftol)
        self.floppy_shift = bool(floppy_shift)
        self.krylov = bool(krylov)
        self.shift_floor = float(shift_floor)
        self.maxiter = int(maxiter)
        self.max_step = float(max_step)
        self.skin = float(skin)
        self.linear = SPDSolver(backend)
        self._plist = None
        self._pattern = None
        self._topology = None
        self._pinned = None
        self._pattern_id = 0
        self._extra_keys = np.zeros(0, np.int64)
        self.contact_margin = float(contact_margin)
        self.chord = bool(chord)
        self.warm_start = True
        self._last_shifted = False
        self.chord_ratio = float(chord_ratio)

    @property
    def pair_list(self):
        """The pair list of the last minimisation (valid for its final positions)."""
        return self._plist

    # ------------------------------------------------------------------
    def _pair_list(self, net: Network) -> mech.PairList:
        topo = (net.n, tuple(net.box.lengths), tuple(net.box.periodic))
        if self._plist is None or topo != self._topology or not np.array_equal(self._plist.bonds, net.bonds):
            self._plist = mech.PairList(net, skin=self.skin)
            self._topology = topo
            self._pattern = None
        else:
            self._plist.update(net.pos, net.diam)
        return self._plist

    def _fixed_dofs(self, net: Network, pos, plist) -> tuple:
        """Pin the disk with most interacting partners (never a rattler), unless tethered."""
        if net.has_tethers:
            return ()
        if self._pinned is not None and self._pinned[0] == plist.epoch:
            return self._pinned[1]
        _, _, _, on = mech._geometry(pos, net, plist)
        degree = np.bincount(plist.pairs[on].ravel(), minlength=net.n)
        p = int(np.argmax(degree))
        self._pinned = (plist.epoch, (2 * p, 2 * p + 1))
        return self._pinned[1]

    def _hessian(self, pos, net, plist, fixed):
        """Assemble H on a pattern of bonds + non-bonded contacts seen so far.

        The pattern (and CHOLMOD's symbolic analysis) changes only when a new
        non-bonded contact appears, not when the candidate list is rebuilt.
        """
        K = mech.pair_stiffness(pos, net, plist)
        nb = np.flatnonzero(~plist.bonded & mech._geometry(pos, net, plist)[3])
        keys = plist.i[nb] * net.n + plist.j[nb]
        pat = self._pattern
        if pat is not None and pat.fixed == fixed:
            slot = np.searchsorted(self._extra_keys, keys)
            slot = np.minimum(slot, max(len(self._extra_keys) - 1, 0))
            if len(keys) and (len(self._extra_keys) == 0 or np.any(self._extra_keys[slot] != keys)):
                pat = None
        else:
            pat = None
        if pat is None:
            old = self._extra_keys if self._pattern is not None and self._pattern.fixed == fixed else np.zeros(0, np.int64)
            # also near contacts (gap < contact_margin), so that new contacts rarely change the pattern
            _, r, dij, _ = mech._geometry(pos, net, plist)
            near = np.flatnonzero(~plist.bonded & (r < dij + self.contact_margin))
            near_keys = plist.i[near] * net.n + plist.j[near]
            self._extra_keys = np.union1d(old, np.union1d(keys, near_keys)).astype(np.int64)
            ei, ej = np.divmod(self._extra_keys, net.n)
            nbond = net.n_bonds
            pat = mech.HessianPattern(np.concatenate([plist.i[:nbond], ei]),
                                      np.concatenate([plist.j[:nbond], ej]), net.n, fixed,
                                      lower=self.linear.lower_only)
            self._pattern = pat
            self._pattern_id += 1
            slot = np.searchsorted(self._extra_keys, keys)
        Kp = np.zeros((pat.n_pairs, 2, 2))
        Kp[: net.n_bonds] = K[: net.n_bonds]
        Kp[net.n_bonds + slot] = K[nb]
        H = pat.assemble(Kp, mech.tether_diagonal(net))
        return H, pat

    # ------------------------------------------------------------------
    def minimize(self, net: Network) -> MinimizeResult:
        t0 = time.perf_counter()
        plist = self._pair_list(net)
        pos = net.pos.copy()
        fixed = self._fixed_dofs(net, pos, plist)
        E, F = mech.energy_forces(pos, net, plist)
        fmax = mech.max_force(F)
        history = [fmax]
        stats = {"shifts": [], "line_search_backtracks": 0, "pinned_dofs": list(fixed),
                 "unshifted_last": None, "pair_list_rebuilds": 0, "chord_steps": 0}
        nfac0 = self.linear.n_factor
        message = ""
        it = 0
        floor = self.shift_floor
        shift = floor
        pat = self._pattern
        # start with a chord step on the previous equilibrium's factorisation when it is still valid
        # (same pattern and pinning): after a local change such as one constriction it is an
        # excellent preconditioner; a poor step simply triggers a fresh factorisation.
        reuse = (self.chord and self.warm_start and pat is not None and pat.fixed == fixed
                 and self.linear.key == self._pattern_id and not self._last_shifted)
        while not fmax <= self.ftol:  # also entered (and stopped) for NaN
            if not np.isfinite(fmax):
                message = "non-finite forces"
                break
            if it >= self.maxiter:
                message = f"no convergence in {self.maxiter} Newton iterations (max|F| = {fmax:.3e})"
                break
            it += 1
            if reuse and (pat is not self._pattern or self.linear.key != self._pattern_id):
                reuse = False
            if reuse:
                g = -F.ravel()[pat.keep]
                step = self.linear.solve(-g)
                stats["chord_steps"] += 1
                if not (np.all(np.isfinite(step)) and float(g @ step) < 0):
                    reuse = False
                    it -= 1
                    continue
            else:
                H, pat = self._hessian(pos, net, plist, fixed)
                g = -F.ravel()[pat.keep]
                step, shift = self._newton_step(H, g, pat, shift, stats)
                if step is None:
                    message = "could not find a descent direction (Hessian shift escalation exhausted)"
                    break
            full = np.zeros(2 * net.n)
            full[pat.keep] = step
            full = full.reshape(-1, 2)
            longest = float(np.sqrt(np.max(np.einsum("ij,ij->i", full, full))))
            alpha = min(1.0, self.max_step / longest) if longest > 0 else 1.0
            slope = float(g @ step)
            accepted = False
            for _ in range(40):
                trial = pos + alpha * full
                if plist.update(trial):
                    stats["pair_list_rebuilds"] += 1
                Et, Ft = mech.energy_forces(trial, net, plist)
                ft = mech.max_force(Ft)
                noise = 64 * EPS * max(abs(E), abs(Et), 1e-300)
                armijo = Et <= E + 1e-4 * alpha * slope
                roundoff = abs(alpha * slope) < noise and Et - E <= noise and ft < fmax
                if np.isfinite(Et) and (armijo or roundoff):
                    accepted = True
                    break
                alpha *= 0.5
                stats["line_search_backtracks"] += 1
            if not accepted:
                if reuse:
                    reuse = False  # stale factorisation: refactorise and retry
                    it -= 1
                    continue
                if shift <= floor:
                    # the Newton direction failed: retry this iteration with a shifted Hessian
                    shift = max(self._initial_shift(H), 10 * floor)
                    stats["shifts"].append({"iteration": it, "shift": shift, "why": "line search failed"})
                    continue
                message = f"line search failed at max|F| = {fmax:.3e}"
                break
            contraction = ft / fmax if fmax > 0 else 0.0
            pos, E, F, fmax = trial, Et, Ft, ft
            history.append(fmax)
            # chord steps while the last step contracted the residual strongly and no shift is active
            reuse = self.chord and alpha == 1.0 and contraction < self.chord_ratio and shift <= floor
            self._last_shifted = shift > 0
            shift = max(floor, 0.1 * shift)  # relax the shift after success
            if shift < 1e-14:
                shift = floor
        converged = bool(fmax <= self.ftol)
        if converged:
            message = "converged" if it else "already at equilibrium"
        stats["factorizations"] = self.linear.n_factor - nfac0
        stats["seconds"] = time.perf_counter() - t0
        stats["backend"] = self.linear.backend
        return MinimizeResult(net.with_positions(pos), float(E), float(fmax), it, converged,
                              message, history, self.method, stats)

    @staticmethod
    def _initial_shift(H) -> float:
        return 1e-8 * float(np.max(np.abs(H.diagonal()))) + 1e-12

    def _newton_step(self, H, g, pat, shift, stats):
        """Solve ``(H + shift I) p = -g`` with shift escalation; return (p, shift)."""
        key = self._pattern_id
        for _ in range(30):
            try:
                self.linear.factorize(H, key, shift)
                p = self.linear.solve(-g)
                if np.all(np.isfinite(p)) and float(g @ p) < 0:
                    stats["unshifted_last"] = shift == 0.0
                    stats["last_shift"] = shift
                    return p, shift
                why = "not a descent direction"
            except NotPositiveDefinite:
                why = "not positive definite"
            shift = max(self._initial_shift(H), 10.0 * shift)
            stats["shifts"].append({"shift": shift, "why": why})
        return None, shift
