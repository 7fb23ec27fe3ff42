"""Linear-response variants of the equilibrium (cheaper, approximate).

``OneStepSolver`` (method ``"linear"``)
    One Newton step from the given state: the linear response of the current
    state to its residual forces.  Neglects everything beyond first order in
    the displacement (geometric nonlinearity of the 0.6 constriction, contacts
    opening or closing during the step).  ``converged`` is honest: True only if
    the step happens to reach ``max_i |F_i| <= ftol``.

``LinearElasticNetwork`` (run solver ``"linear-elastic"``)
    Springs linearised about the reference equilibrium before any constriction:
    ``H0 u = f(d)``, with ``H0`` the Hessian at the reference (one Cholesky
    factorisation for the whole run) and the load ``f`` the force imbalance that
    each constriction creates at the reference positions.  Loads superpose:
    constricting disk i adds ``H0^{-1} f_i`` to the displacement (one
    triangular-solve pair, then O(N)).  Neglects: geometric nonlinearity (bond
    directions and lengths enter only to first order), the coupling of two
    constricted ends of one bond (each end's load is computed with the other at
    its reference size), any change of the contact set (contacts of the
    reference are kept, new ones are ignored), and the change of a constricted pair's
    stiffness (``H0`` keeps ``1 / d0^2``).  Stresses are from the
    linearised pair distances ``r = r0 + n0 . (u_j - u_i)``.
"""
from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from .. import mechanics as mech
from .. import pair as pairlaw
from ..errors import InputError
from ..network import Network
from .linalg import NotPositiveDefinite, SPDSolver
from .newton import NewtonSolver
from .result import MinimizeResult


class OneStepSolver(NewtonSolver):
    """Exactly one (unshifted if possible) Newton step, no line search."""

    method = "linear"
    approximate = True

    def __init__(self, ftol: float = 1e-12, backend: str = "auto", **kw):
        v = kw.pop("maxiter", 1)
        if isinstance(v, bool) or v != 1:
            raise InputError(f"method 'linear' takes exactly one step: maxiter = {v!r} does not apply")
        if kw.pop("chord", False):
            raise InputError("method 'linear' takes one full Newton step: chord does not apply")
        kw.setdefault("negative_curvature", False)  # the linear response is the Newton step itself
        super().__init__(ftol=ftol, maxiter=1, backend=backend, chord=False, **kw)

    def minimize(self, net: Network) -> MinimizeResult:
        t0 = time.perf_counter()
        plist = self._pair_list(net)
        pos = net.pos.copy()
        fixed = self._fixed_dofs(net, pos, plist)
        _, F = mech.energy_forces(pos, net, plist)
        f0 = mech.max_force(F)
        stats = {"shifts": [], "pinned_dofs": list(fixed), "residual_before": f0, "step_taken": f0 > self.ftol,
                 "negative_curvature_steps": 0}
        if f0 > self.ftol:
            H, pat = self._hessian(pos, net, plist, fixed)
            g = -F.ravel()[pat.keep]
            step, _ = self._newton_step(H, g, pat, 0.0, stats)
            stats["step_taken"] = step is not None
            if step is not None:
                full = np.zeros(2 * net.n)
                full[pat.keep] = step
                pos = pos + full.reshape(-1, 2)
                plist.update(pos)
        E, F = mech.energy_forces(pos, net, plist)
        fmax = mech.max_force(F)
        stats["seconds"] = time.perf_counter() - t0
        ok = fmax <= self.ftol
        res = MinimizeResult(net.with_positions(pos), E, fmax, 1 if f0 > self.ftol else 0, ok,
                             ("already at equilibrium" if f0 <= self.ftol else "converged")
                             if ok else ("one linear-response step (approximate)" if stats["step_taken"]
                                         else "no step: no descent direction (Hessian shifts exhausted)"),
                             [f0, fmax], self.method, stats)
        if ok and (f0 > self.ftol or self.certify_start) and not self.certify(res):  # (may be a saddle)
            res.converged = False
            res.message = ("stationary point is not a minimum: the Hessian is not positive definite "
                           f"there (a saddle; max|F| = {fmax:.3e})")
        return res


class LinearElasticNetwork:
    """The linear-elastic network of a reference equilibrium; constrictions as superposed loads.

    Parameters
    ----------
    reference : Network
        An equilibrium (max|F| small) with the reference diameters.
    backend : str
        Linear-algebra backend (one factorisation).
    """

    def __init__(self, reference: Network, backend: str = "auto"):
        t0 = time.perf_counter()
        self.ref = reference
        plist = mech.PairList(reference)
        _, r, dij, on = mech._geometry(reference.pos, reference, plist)
        self.i = plist.i[on]
        self.j = plist.j[on]
        dr = reference.box.minimum_image(reference.pos[self.j] - reference.pos[self.i])
        self.r0 = np.hypot(dr[:, 0], dr[:, 1])
        self.n0 = dr / self.r0[:, None]
        self.bonded = plist.bonded[on]
        # frozen pair list: exactly the interacting pairs of the reference
        self._plist = plist
        self._on = on
        K = mech.pair_stiffness(reference.pos, reference, plist)[on]
        fixed = () if reference.has_tethers else self._pin(reference)
        pat = mech.HessianPattern(self.i, self.j, reference.n, fixed, lower=True)
        self.linear = SPDSolver(backend)
        if not self.linear.lower_only:
            pat = mech.HessianPattern(self.i, self.j, reference.n, fixed, lower=False)
        # the same regularisation of exact zero modes (dangling disks, unstressed mechanisms) as
        # the Newton solver: a local shift of dangling disks and a 1e-10 relative diagonal floor
        from .newton import ZERO_MODE_SHIFT, floppy_diagonal

        extra = mech.tether_diagonal(reference)
        fl = floppy_diagonal(reference.pos, reference, plist)
        if fl is not None:
            extra = fl if extra is None else extra + fl
        H = pat.assemble(K, extra)
        self.shift = 0.0
        try:
            self.linear.factorize(H, key=0)
        except NotPositiveDefinite:  # exact zero modes: the floor (a relative change of the response
            self.shift = ZERO_MODE_SHIFT * float(np.max(np.abs(H.diagonal())))  # ~1e-10/lambda_min)
            self.linear.factorize(H, key=0, shift=self.shift)
        self.keep = pat.keep
        self.u = np.zeros_like(reference.pos)
        self.applied = reference.diam.copy()  # diameters whose loads are in u
        self.d0 = reference.diam.copy()
        # pairs of each disk, for local load evaluation
        ends = np.concatenate([self.i, self.j])
        order = np.argsort(ends, kind="stable")
        bounds = np.searchsorted(ends[order], np.arange(reference.n + 1))
        pair_index = np.tile(np.arange(len(self.i)), 2)[order]
        self._pairs_of = [pair_index[bounds[k]:bounds[k + 1]] for k in range(reference.n)]
        # sparse maps for the stress: projected relative displacement of each pair, G (P, 2N),
        # and the pair-to-disk incidence A (N, P)
        npair = len(self.i)
        rows = np.repeat(np.arange(npair), 4)
        cols = np.stack([2 * self.j, 2 * self.j + 1, 2 * self.i, 2 * self.i + 1], axis=1).ravel()
        vals = np.stack([self.n0[:, 0], self.n0[:, 1], -self.n0[:, 0], -self.n0[:, 1]], axis=1).ravel()
        self._G = sp.csr_matrix((vals, (rows, cols)), shape=(npair, 2 * reference.n))
        self._A = sp.csr_matrix((np.ones(2 * npair), (np.concatenate([self.i, self.j]),
                                                       np.tile(np.arange(npair), 2))),
                                shape=(reference.n, npair))
        self.solves = 0
        self.seconds_setup = time.perf_counter() - t0

    @staticmethod
    def _pin(net):
        deg = np.bincount(net.bonds.ravel(), minlength=net.n)
        p = int(np.argmax(deg))
        return (2 * p, 2 * p + 1)

    def load(self, k: int, new_diam: float) -> np.ndarray:
        """Force imbalance (N, 2) at the reference positions when disk k alone takes ``new_diam``."""
        p = self._pairs_of[k]
        ii, jj = self.i[p], self.j[p]
        d_old = 0.5 * (self.d0[ii] + self.d0[jj])
        d_new = d_old + 0.5 * (new_diam - self.d0[k])  # k is one end of each of its pairs
        _, de_new, _ = pairlaw.harmonic(self.r0[p], d_new)
        _, de_old, _ = pairlaw.harmonic(self.r0[p], d_old)
        df = (de_new - de_old)[:, None] * self.n0[p]  # change of the force on i of each pair
        f = np.zeros_like(self.u)
        np.add.at(f, ii, df)
        np.add.at(f, jj, -df)
        return f

    def respond(self, diam: np.ndarray) -> np.ndarray:
        """Positions (N, 2) of the linear-elastic network with diameters ``diam`` (superposition)."""
        changed = np.flatnonzero(diam != self.applied)
        for k in changed:
            if self.applied[k] != self.d0[k]:
                raise ValueError("a disk's diameter changed twice: superposition of one load per disk")
            f = self.load(int(k), float(diam[k]))
            du = np.zeros(2 * self.ref.n)
            du[self.keep] = self.linear.solve(f.ravel()[self.keep])
            self.solves += 1
            self.u += du.reshape(-1, 2)
            self.applied[k] = diam[k]
        return self.ref.pos + self.u

    def stress(self, diam: np.ndarray) -> np.ndarray:
        """Particle stress from the linearised pair distances with diameters ``diam``: O(N).

        ``r_p = r0_p + n0_p . (u_j - u_i)`` (two sparse products), then Eq. (5).
        """
        r = self.r0 + self._G @ self.u.ravel()
        dij = 0.5 * (diam[self.i] + diam[self.j])
        return self._A @ pairlaw.strain(r, dij)
