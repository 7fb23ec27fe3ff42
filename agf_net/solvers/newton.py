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

Strongly indefinite states
--------------------------
A global shift large enough for a strongly indefinite Hessian shrinks every step
to a gradient step of length ``|g| / shift``, and near a saddle the shifted
steps leave it only slowly (e.g. nearly coincident disks, whose transverse
stiffness ``V'/r`` is -100 and below, or compressed chains that must buckle).
There, when even the shift guessed from the most negative LDL^T pivot fails (a
step that needed three failed factorisations, or two in each of two consecutive
shifted steps), the step gets a part along the direction of negative curvature
of that pivot, ``P^T L^-T e_k`` (:meth:`SPDSolver.negative_curvature`, CHOLMOD's
simplicial LDL^T, or SciPy's SuperLU with diagonal pivots in a symmetric order, whose
``U = D L^T``: without CHOLMOD the same fuzz ends the same way,
``validation/fuzz_newton_scipy.md``), refined by two inverse iterations with the shifted
factorisation and pointing downhill; counted in
``stats["negative_curvature_steps"]``.  ``negative_curvature=False`` turns it
off (the packing, whose protocol was measured without it, and the one-step
linear response).

Mild indefiniteness (the first shifted factorisation succeeds), as after a
constriction in a run, is left to the shift alone: the default run and the
benchmarks' constriction sequence (factor 0.6) are bit-identical with and
without it (``validation/ab_versions.py``).  Stronger constrictions can reach
it: in a run with factor 0.3 (N = 256) a helper saw one such step, which changed
the last bits of the positions (3.6e-15) and stresses, not the events.

Measured in ``validation/fuzz_newton.md``: on 2987 networks of 3-11 disks
(collinear, nearly collinear, random and lattice-like starts) it turns 46 "no
convergence in 100 Newton iterations" into 19 and 610 saddles (exactly
collinear chains that stay on their line) into 65, with 26 % fewer
factorisations (10-20 % fewer also on the random and lattice-like starts, whose
outcomes do not change); on 40 random, heavily overlapping starts of 256 disks
it changes little (32 instead of 31 converge within 300 iterations, 3 % fewer
factorisations).  Every end point reported converged passes an independent
brute-force check, with and without.  It is a heuristic, not a guarantee: a
helper's fuzz of 6300 more small networks found about 20 where it converges and
the shift alone does not for each one where the reverse holds.

Reusing factorisations (inexact Newton)
---------------------------------------
A factorisation is the dominant cost of an iteration.  After the first
iteration (and across equilibria: after one constriction the previous
equilibrium's factorisation is an excellent preconditioner), each Newton system
``H p = -g`` is solved by conjugate gradients preconditioned with the last
Cholesky factorisation, to a relative residual ``min(krylov_eta,
max|F|^krylov_power)``; CG's first iterate is the chord step.  When CG meets
non-positive curvature or converges too slowly, ``H`` is factorised afresh.
Once the large nonlinear steps of a constriction are done (``max|F|`` below
``refresh_ratio`` of its start) and CG needed three or more iterations, a
preconditioner that predates the minimisation is refreshed by one
factorisation, so that the remaining tight solves take one or two CG
iterations each; the pinned disk is kept across pair-list rebuilds so that a
factorisation stays usable.  At N = 512 this takes 1.65 factorisations and
about 15 CG iterations per equilibrium (``validation/profile_equilibrium.py``,
100 constrictions of the default network; about 15 % of them leave an
indefinite Hessian at the second iterate, which costs a shifted
refactorisation and an end-point certificate, see below).

Certificate
-----------
Because CG (or a chord step) started from the gradient may never see a
negative-curvature direction, a converged end point is certified by one more
factorisation there (:meth:`NewtonSolver.certify`; a saddle is reported as not
converged).  That is the default (``certify_end=True``), and exact.

With ``certify_end=False`` (the run loop unless ``run.certify_every_end`` is
set, the packing and the benchmarks) the end point is certified only where the
last factorisation cannot stand for it: when it needed a shift beyond the
zero-mode floor, or when the local shift of dangling disks covered a compressed
bond of a disk that has gained a partner since
(:meth:`NewtonSolver._floppy_hid_nothing`).  The second condition was
missing until the sixteenth session: four disks in a periodic box, two
compressed bonded pairs, are all dangling at the start, where the local shift
covers their compressed bonds; Newton closes them into a compressed straight
ring, a saddle (eigenvalues -0.27 and -0.13) that CG, following an x-only
gradient, never sees, and it was reported as a converged minimum (small random
networks: about one in 250).  The cheap rule is then empirically sufficient on
the model's networks: no saddle passed it in 8500 small random networks,
the 105 end points of 120 constrictions of the default network that it did not
re-certify all had a lowest eigenvalue above -1e-14 (relative), and at N =
50,000 all of them passed an independent certificate; on the constriction
sequences it certifies the same 13 % of end points as before, while certifying
every end point costs 0.7 more factorisations per equilibrium (16 % of the time
at N = 512).  It is not a proof: bond tensions change between the last
factorisation and the end point with the contacts unchanged, and a start that
is mirror-symmetric or exactly collinear keeps every CG iterate in its symmetry
subspace.  A helper found such networks (e.g. four bonded disks mirror-symmetric
about a line, all six pairs bonded, whose tensions turn compressive: lowest
eigenvalue -0.062), which the default catches (``tests/test_newton.py``).
Other cheap rules measured: certifying whenever the non-bonded contacts changed
since the last factorisation (0.13 more factorisations per equilibrium at
N = 512, 50 % more at N = 50,000) or whenever the set of dangling disks changed
(20 % more at N = 50,000) caught no more saddles
(``validation/performance_history.md``, sixteenth session).

Line search
-----------
Backtracking on the energy (Armijo).  Near round-off the predicted decrease
is below the energy's own precision; there a step is accepted when the energy
did not rise beyond round-off and ``max_i |F_i|`` decreased.
"""
from __future__ import annotations

import math
import time

import numpy as np

from .. import kernels
from .. import mechanics as mech
from ..network import Network
from .linalg import NotPositiveDefinite, SPDSolver, lower_symmetric_matvec
from .result import MinimizeResult, check_options, step_count

EPS = np.finfo(float).eps


ZERO_MODE_SHIFT = 1e-10  # relative diagonal floor of every factorisation (with floppy_shift)
FLOPPY_SHIFT = 1e-8  # local shift of dangling disks, relative to the bond stiffness eps/d^2 ~ 1
NEGATIVE_CURVATURE_AFTER = 3  # failed factorisations in one step before it gets a negative-curvature part
INVERSE_ITERATIONS = 2  # refinement of that direction with the shifted factorisation
CURVATURE_PER_FORCE = 10.0  # certificate slack per unit residual force and inverse largest diameter
ROUNDOFF_REACH = 10.0  # a failure within this factor of the forces' round-off is said to be at it
# Hessian-pattern padding (``contact_margin=None``): near non-bonded pairs enter the pattern with
# a gap below 0.3 for networks under 1000 disks, below 0.1 from there on.  Mean equilibrium of
# one 0.6 constriction (nineteenth session, one BLAS thread, NumPy kernels): N = 512 5.41 / 5.70 ms
# (0.3 / 0.1), 1024 8.16 / 8.15, 1400 17.2 / 16.3, 2048 26.0 / 23.7, 5000 66.5 / 60.4, 50,000
# 3.35 / 2.51 s.  With the compiled kernels (twenty-seventh session), at N = 512, 0.15 instead of
# 0.3 took 0.96 of the time over 100 constrictions, 1.04 in the default run (median of 5 runs)
# and 1.2-1.3x longer over the benchmark's first 7 (more new patterns early in a sequence): kept.
CONTACT_MARGIN_SMALL = 0.3
CONTACT_MARGIN_LARGE = 0.1
CONTACT_MARGIN_FROM = 1000


def floppy_diagonal(pos, net: Network, plist) -> np.ndarray | None:
    """Local regularisation of dangling disks: ``(2N,)`` diagonal or None when there are none.

    A disk with a single interacting partner (and no tether) can turn about it:
    at equilibrium its bond is at rest length and its perpendicular stiffness
    ``V'(r)/r`` is exactly zero, a floppy mode of the network.  The force on such
    a disk is along its bond, so the perpendicular direction carries no gradient
    and a local shift there does not move the equilibrium.  Both its dofs get
    ``FLOPPY_SHIFT + 2 max(0, -V'/r)`` (positive even while the bond is
    compressed); in the radial direction this is a relative change of
    ``~1e-8`` of the stiffness, which keeps Newton's convergence (rate 1e-8 per
    iteration in the worst case) while the Hessian of the rest of the network
    stays unshifted.  Disks with no partner at all get ``FLOPPY_SHIFT``.
    """
    on = mech._geometry(pos, net, plist)[3]
    n = net.n
    cache = plist._floppy
    if cache is None:
        # only disks with at most one bond can be dangling; their pairs, once per pair list
        bdeg = np.bincount(plist.bonds.ravel(), minlength=n) if len(plist.bonds) else np.zeros(n, np.int64)
        cand = bdeg <= 1
        cache = plist._floppy = [bool(cand.any()), cand, np.flatnonzero(cand[plist.i] | cand[plist.j]), None]
    any_cand, cand, touch, last = cache
    if not any_cand:
        return None
    key = on[touch].tobytes()
    if last is None or last[0] != key or net.has_tethers:
        last = cache[3] = (key,) + _dangling(on, touch, cand, net, plist)
    _, base, owned, at = last  # the same contacts as last time: the same dangling disks
    if base is None:
        return None
    out = base.copy()  # FLOPPY_SHIFT on both dofs of every dangling disk (no partner: - 2 * 0)
    if owned.size:
        t = mech._pair_coefficient(pos, net, plist)[owned]  # V'/r of the dangling bonds
        out[at] = np.repeat(FLOPPY_SHIFT - 2.0 * np.minimum(t, 0.0), 2)
    return out


def _dangling(on, touch, cand, net: Network, plist):
    """The dangling disks of :func:`floppy_diagonal` for the interacting mask ``on``: ``(base,
    owned, at)``, ``base`` the ``(2N,)`` diagonal of ``FLOPPY_SHIFT`` on their dofs (None: none
    dangles), ``owned`` the pairs of those with a partner and ``at`` both dofs of the owning disk
    of each (``2 * len(owned)``, in the order of ``np.repeat``)."""
    n = net.n
    idx = touch[on[touch]]  # every interacting pair of a candidate disk
    ii, jj = plist.i[idx], plist.j[idx]
    deg = np.bincount(ii, minlength=n) + np.bincount(jj, minlength=n)
    weak = cand & (deg <= 1)
    if net.has_tethers:
        weak &= net.tether_k == 0
    if not weak.any():
        return None, None, None
    # a dangling disk has at most one interacting pair: its owner end(s) and that pair
    wi, wj = weak[ii], weak[jj]
    owner = np.concatenate([ii[wi], jj[wj]])
    owned = np.concatenate([idx[wi], idx[wj]])
    at = np.stack([2 * owner, 2 * owner + 1], axis=1).ravel()
    return np.repeat(np.where(weak, FLOPPY_SHIFT, 0.0), 2), owned, at


def certificate_slack(net, force: float) -> float:
    """``CURVATURE_PER_FORCE * force / d``, ``d`` the largest diameter: the curvature down to
    which a state stationary to max|F| = ``force`` is taken as next to a minimum (the residual
    tensions ``t ~ force`` give its mechanisms geometric stiffnesses ``t / r``, and ``r ~ d``;
    the division keeps the rule independent of the unit of length: a helper's ring scaled by
    1e4 was certified at eigenvalue -1.2e-12 and max|F| 9e-13 when the slack was ``10 f``).
    The largest diameter, not the median, so that constricting half the disks does not move
    it (a reviewer's find).  0 for a non-finite force."""
    if not math.isfinite(force):
        return 0.0
    return CURVATURE_PER_FORCE * float(force) / float(np.max(net.diam))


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
    shift_floor : float
        Smallest diagonal shift of every factorisation (absolute).
    contact_margin : float or None
        Non-bonded pairs with a gap below this enter the Hessian pattern before
        they touch, so that new contacts rarely force a new symbolic analysis.  The
        padding is paid in every factorisation (the pattern's explicit zeros fill L),
        a new pattern once (structure, assembly maps, analysis), and the factorisation's
        share of an equilibrium grows with N; None (the default) takes
        :data:`CONTACT_MARGIN_SMALL` (0.3) below :data:`CONTACT_MARGIN_FROM` (1000)
        disks and :data:`CONTACT_MARGIN_LARGE` (0.1) from there on (the measured
        trade: ``validation/bench_margin.py`` and its CSV; about even at 1000 disks).
    chord : bool
        Reuse factorisations (Krylov or chord steps); False gives plain Newton
        with one factorisation per iteration.
    chord_ratio : float
        Plain chord steps (``krylov=False``) only after a step that contracted
        ``max|F|`` by at least this factor.
    floppy_shift : bool
        Local shift of dangling disks (:func:`floppy_diagonal`) and the
        ``ZERO_MODE_SHIFT`` floor of every factorisation.
    krylov : bool
        Inexact Newton steps by CG preconditioned with the last factorisation.
    krylov_eta, krylov_power : float
        CG stops at ``|r| <= eta |g|`` with the forcing term
        ``eta = min(krylov_eta, max(max|F|^krylov_power, 0.1 ftol / max|F|))``
        (power 1 would keep Newton's quadratic rate, 0.5 gives order 1.5 with
        fewer CG iterations, measured faster in runs; the last term stops the
        final step from solving more accurately than ``ftol`` needs).
    krylov_maxiter : int
        CG iterations before giving up and factorising the current Hessian
        (also earlier, when the last contraction forecasts more).
    refresh_ratio, refresh_cg : float, int
        Refresh a preconditioner that predates this minimisation once ``max|F|``
        is below ``refresh_ratio`` times its initial value and the last CG solve
        took at least ``refresh_cg`` iterations (see :meth:`_stale`).
    certify_end : bool
        Certify every end point reached by steps: one more Cholesky factorisation there,
        which then serves as the next call's preconditioner (the default, exact).  False
        certifies only where the last factorisation cannot stand for the end point (see
        "Certificate" in the module docstring): cheaper, and sufficient on the random
        networks of the model, but blind to saddles that a mirror-symmetric or exactly
        collinear start reaches.  The run loop (:class:`agf_net.run.Equilibrator`, unless
        the scene sets ``run.certify_every_end``), the packing and the benchmarks use False.
    certify_start : bool
        Certify a start that is already stationary (0 iterations) as a minimum: one
        Cholesky factorisation, which then serves as the next call's preconditioner.
        The run loop turns it off: it knows that an unchanged state was certified when
        it was reached (:class:`agf_net.run.Equilibrator`); so do the benchmarks, which
        time constriction sequences as a run meets them.
    """

    method = "newton"

    def __init__(self, ftol: float = 1e-12, maxiter: int = 100, backend: str = "auto",
                 max_step: float = 0.5, skin: float = 0.6, shift_floor: float = 0.0,
                 contact_margin: float | None = None,
                 chord: bool = True, chord_ratio: float = 0.05,
                 floppy_shift: bool = True, krylov: bool = True,
                 krylov_eta: float = 0.05, krylov_maxiter: int = 8, krylov_power: float = 0.5,
                 refresh_ratio: float = 0.03, refresh_cg: int = 3, certify_start: bool = True,
                 certify_end: bool = True, negative_curvature: bool = True):
        self.ftol = float(ftol)
        self.floppy_shift = bool(floppy_shift)
        self.krylov = bool(krylov)
        self.krylov_eta = float(krylov_eta)
        self.krylov_maxiter = int(krylov_maxiter)
        self.krylov_power = float(krylov_power)
        self.refresh_ratio = float(refresh_ratio)
        self.refresh_cg = int(refresh_cg)
        self.certify_start = bool(certify_start)
        self.certify_end = bool(certify_end)
        self.negative_curvature = bool(negative_curvature)
        self.pivot_shift = bool(floppy_shift)  # size the first shift by the LDL^T pivots (not legacy)
        self._factor_fixed = None
        self._assembled_floppy = None  # floppy_diagonal of the last assembled Hessian
        self._factored_floppy = None  # ... and of the last factorised one
        self._assembled_at = None
        self.shift_floor = float(shift_floor)
        self.maxiter = step_count(maxiter, "maxiter", 100)
        self.max_step = float(max_step)
        self.skin = float(skin)
        self.linear = SPDSolver(backend)
        kernels.warn_if_missing()
        self._plist = None
        self._pattern = None
        self._assembler = None
        self._topology = None
        self._pinned = None
        self._pattern_id = 0
        self._extra_keys = np.zeros(0, np.int64)
        self.contact_margin = None if contact_margin is None else float(contact_margin)
        self.chord = bool(chord)
        check_options(positive={"ftol": self.ftol, "max_step": self.max_step},
                      nonnegative={"maxiter": self.maxiter, "skin": self.skin,
                                   "contact_margin": 0.0 if contact_margin is None else self.contact_margin,
                                   "shift_floor": self.shift_floor})
        self.warm_start = True
        self._last_shifted = False
        self._hard = False  # the last shifted step of this minimisation needed two escalations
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
            self._pinned = None  # keyed on the list's epoch, which a new list starts again at 0
            self._factor_fixed = None  # a factorisation of another network is no preconditioner
        else:
            self._plist.update(net.pos, net.diam)
        return self._plist

    def _fixed_dofs(self, net: Network, pos, plist) -> tuple:
        """Pin the disk with most interacting partners (never a rattler), unless tethered."""
        if net.has_tethers:
            return ()
        if self._pinned is not None and self._pinned[0] == plist.epoch:
            return self._pinned[1]
        degree = mech.partner_counts(pos, net, plist)
        p = int(np.argmax(degree))
        if self.krylov and self._pinned is not None:
            # keep the last pinned disk while it is well connected: a new pin changes the reduced
            # matrix, so the last factorisation would no longer serve as a preconditioner
            q = self._pinned[1][0] // 2
            if q < net.n and degree[q] >= 3:
                p = q
        self._pinned = (plist.epoch, (2 * p, 2 * p + 1))
        return self._pinned[1]

    def _hessian(self, pos, net, plist, fixed):
        """Assemble H on a pattern of bonds + non-bonded contacts seen so far.

        The pattern (and CHOLMOD's symbolic analysis) changes only when a new
        non-bonded contact appears, not when the candidate list is rebuilt.
        """
        on = mech._geometry(pos, net, plist)[3]
        pat = self._pattern
        asm = self._assembler
        if pat is None or pat.fixed != fixed:
            pat = None
        elif asm is None or asm.pattern is not pat:
            asm = self._assembler = mech.PatternAssembler(pat, self._pattern_keys(net), plist)
        elif asm.epoch != plist.epoch:
            asm.bind(plist)
        if pat is not None and on[asm.uncovered].any():
            pat = None  # a non-bonded contact outside the pattern
        if pat is None:
            keys = self._contact_keys(pos, net, plist)
            old = self._extra_keys if self._pattern is not None and self._pattern.fixed == fixed else np.zeros(0, np.int64)
            # also near contacts (gap < margin_for(N)), so that new contacts rarely change the pattern
            _, r, dij, _ = mech._geometry(pos, net, plist)
            near = np.flatnonzero(~plist.bonded & (r < dij + self.margin_for(net.n)))
            near_keys = plist.i[near] * net.n + plist.j[near]
            self._extra_keys = np.union1d(old, np.union1d(keys, near_keys)).astype(np.int64)
            ei, ej = np.divmod(self._extra_keys, net.n)
            nbond = net.n_bonds
            pat = mech.HessianPattern(np.concatenate([plist.i[:nbond], ei]),
                                      np.concatenate([plist.j[:nbond], ej]), net.n, fixed,
                                      lower=self.linear.lower_only)
            self._pattern = pat
            self._pattern_id += 1
            asm = self._assembler = mech.PatternAssembler(pat, self._pattern_keys(net), plist)
        extra = mech.tether_diagonal(net)
        fl = floppy_diagonal(pos, net, plist) if self.floppy_shift else None
        if fl is not None:
            extra = fl if extra is None else extra + fl
        H = asm.assemble_at(pos, net, plist, extra)
        self._assembled_at = pos
        self._assembled_floppy = fl
        return H, pat

    def margin_for(self, n: int) -> float:
        """The contact margin of the Hessian pattern for a network of ``n`` disks."""
        if self.contact_margin is not None:
            return self.contact_margin
        return CONTACT_MARGIN_SMALL if n < CONTACT_MARGIN_FROM else CONTACT_MARGIN_LARGE

    def _floppy_hid_nothing(self, pos, net, plist) -> bool:
        """Did the local shift of dangling disks in the last factorisation hide no negative
        curvature that the end point may still have?

        :func:`floppy_diagonal` gives a dangling disk ``2 |V'/r|`` of a compressed bond on top
        of ``FLOPPY_SHIFT``: the factorised matrix is then not the Hessian along that disk's
        turning.  That is harmless for a disk whose bond was not compressed beyond the
        zero-mode floor, and for one that still dangles at the end point (an equilibrium: its
        single bond carries no force, so its turning is a true zero mode).  A covered disk that
        has gained a partner since has a curvature no factorisation has seen: the end point
        then needs its own certificate.
        """
        fl = self._factored_floppy
        hid = None if fl is None else fl > FLOPPY_SHIFT + ZERO_MODE_SHIFT  # dofs of covered disks
        if hid is None or not hid.any():
            return True
        end = floppy_diagonal(pos, net, plist)
        still = np.zeros_like(hid) if end is None else end > 0  # dofs of disks dangling at the end
        return not np.any(hid & ~still)

    @staticmethod
    def _contact_keys(pos, net, plist) -> np.ndarray:
        """Sorted ``i * N + j`` of the interacting non-bonded pairs at ``pos``."""
        on = mech._geometry(pos, net, plist)[3]
        nb = on & ~plist.bonded
        return np.sort(plist.i[nb] * net.n + plist.j[nb])

    def _pattern_keys(self, net: Network) -> np.ndarray:
        """``i * N + j`` of the pattern's pairs: the bonds, then the non-bonded pairs seen so far."""
        b = net.bonds
        return np.concatenate([b[:, 0] * net.n + b[:, 1], self._extra_keys])

    def certify(self, res: MinimizeResult, tolerance: float = 1e-10) -> bool:
        """Is ``res`` (a result of this solver) a minimum?  One Cholesky factorisation.

        Factorises the pinned Hessian at the final positions (with the local
        shift of dangling disks, see :func:`floppy_diagonal`) plus
        ``max(tolerance * max|H_ii|, certificate_slack(net, res.max_force))`` on
        the diagonal, reusing the pattern and the symbolic analysis; records the
        answer in ``res.stats["certified"]``.  The factorisation is kept as the
        preconditioner of the next minimisation.

        The second term makes the certificate consistent with the tolerance the
        end point was reached to.  A state that is stationary only to
        ``max|F| = f`` lies near, not at, the minimum it approaches; along a
        mechanism of that minimum (a zero mode, e.g. a chain of disks whose bonds
        are at rest length) the residual bond tensions, of order ``f``, give the
        Hessian eigenvalues of order ``+-f`` (the geometric stiffness ``V'(r)/r``).
        Measured on the default network at n = 100: damped MD to ``f = 9.9e-7``
        ends with an eigenvalue of ``-8.8e-8`` on such a three-disk mechanism, and
        Newton from there reaches a certified minimum in 2 iterations, moving no
        disk by more than 1e-4; in a ring of disks at rest spacing with one disk
        moved by ``e`` along the ring, ``f = 2e`` and the lowest eigenvalue is
        ``-sqrt(3) e`` (tests).  ``CURVATURE_PER_FORCE = 10`` leaves a margin over
        both.  A genuine saddle has a negative curvature set by the prestress (a
        compressed chain: ``-f_chain / r``), far below ``-10 f``.  For Newton's own
        end points (``f <= 1e-12``) the term is below the first.

        What the slack cannot tell apart: a saddle whose prestress is itself of the order
        of the tolerance.  A helper's examples: a ring of four disks compressed by 1 %
        (eigenvalue -0.042) passes at max|F| = 9e-3, and L-BFGS, FIRE and damped MD end a
        six-disk ring compressed by 0.2 % at ftol = 2e-3 with eigenvalues of -5 to -7 f,
        also passed.  Such a certificate says "a minimum within what the tolerance
        resolves"; a tighter ftol (Newton's default 1e-12) resolves them.
        """
        net = res.network
        plist = self._pair_list(net)
        fixed = self._fixed_dofs(net, net.pos, plist)
        H, pat = self._hessian(net.pos, net, plist, fixed)
        tiny = max(tolerance * float(np.max(np.abs(H.diagonal()))), certificate_slack(net, res.max_force))
        try:
            self.linear.factorize(H, self._pattern_id, tiny)
            ok = True
            self._factor_fixed = (fixed, pat.nred)
            self._factored_floppy = self._assembled_floppy
            self._last_shifted = False
        except NotPositiveDefinite:
            ok = False
        if res.stats is not None:
            res.stats["certified"] = ok
        return ok

    def _forcing(self, fmax: float) -> float:
        """Relative CG tolerance: ``min(krylov_eta, max(fmax^power, 0.1 ftol / fmax))``.

        The second term avoids over-solving the last step: a relative residual of
        ``0.1 ftol / fmax`` already brings ``max|F|`` to about ``0.1 ftol``.
        """
        return min(self.krylov_eta, max(fmax ** self.krylov_power, 0.1 * self.ftol / fmax))

    def _stale(self, nfac0, last_cg, fmax, fmax0) -> bool:
        """Refresh the preconditioner (one factorisation) at this iteration?

        Once per minimisation, when the factorisation still predates it, the residual has
        dropped below ``refresh_ratio`` of its initial value (the large nonlinear steps of a
        constriction are done, the Hessian changes little from here on) and the last CG solve
        needed at least ``refresh_cg`` iterations (the old factorisation no longer matches):
        the remaining tight solves then take one or two CG iterations each.  At N = 512 this
        halves the CG iterations per equilibrium for about 0.05 more factorisations.
        """
        return (self.linear.n_factor == nfac0 and last_cg >= self.refresh_cg
                and fmax <= self.refresh_ratio * fmax0)

    def _prec_ok(self, fixed) -> bool:
        """Is there a factorisation usable as preconditioner (same pinned dofs and dimension)?"""
        return (self.linear.key is not None and self._factor_fixed is not None
                and self._factor_fixed[0] == fixed and self._pattern is not None
                and self._factor_fixed[1] == self._pattern.nred)

    def _pcg(self, H, g, eta):
        """Solve ``H p = -g`` by CG preconditioned with the current factorisation.

        Returns ``(p, iterations)``, or ``(None, iterations)`` when CG meets
        non-positive curvature or does not reach ``|r| <= eta |g|`` within
        ``krylov_maxiter`` iterations (the caller then factorises ``H``).
        """
        if kernels.native is not None and self.linear.lower_only and H.indptr.dtype == np.int32 \
                and H.indices.dtype == np.int32 and H.data.flags.c_contiguous:
            return self._pcg_compiled(H, g, eta)
        if self.linear.lower_only:  # CHOLMOD reads the lower triangle: H = L + L^T - diag
            mv = lower_symmetric_matvec(H)
        else:
            def mv(x):
                return H @ x
        r = -g
        rn_prev = rn = math.sqrt(float(r @ r))
        tol = eta * rn
        x = None
        z = self.linear.solve(r)
        p = z.copy()
        rz = float(r @ z)
        for k in range(1, self.krylov_maxiter + 1):
            Ap = mv(p)
            pAp = float(p @ Ap)
            if not (pAp > 0.0 and rz > 0.0 and math.isfinite(pAp)):
                return None, k
            a = rz / pAp
            if x is None:
                x = a * p  # x_0 = 0
            else:
                x += a * p
            r -= a * Ap
            rn = math.sqrt(float(r @ r))
            if rn <= tol:
                return x, k
            # give up early when the last contraction cannot reach tol within krylov_maxiter (CG
            # accelerates as it goes, so the last ratio is a pessimistic-enough forecast)
            rate = rn / rn_prev
            if k >= 3 and (rate >= 1.0 or k + math.log(tol / rn) / math.log(rate) > self.krylov_maxiter):
                break
            rn_prev = rn
            z = self.linear.solve(r)
            rz_new = float(r @ z)
            p *= rz_new / rz  # p = z + beta p, in place (p is CG's own array)
            p += z
            rz = rz_new
        return None, k  # not at tol: the caller factorises H

    def _pcg_compiled(self, H, g, eta):
        """:meth:`_pcg` by the compiled loop (``agf_net._kernels.pcg``): the same iteration, with
        the triangular solves called back, its dot products summed in a fixed order of its own
        (not BLAS's), so that its last bits may differ from the NumPy loop's."""
        n = len(g)
        x, p, Ap = np.empty(n), np.empty(n), np.empty(n)
        r = -g
        ok, k = kernels.native.pcg(H.indptr, H.indices, H.data, H.data[H.indptr[:-1]], float(eta),
                                   self.krylov_maxiter, self.linear.solve, x, r, p, Ap)
        return (x, k) if ok else (None, k)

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
                 "unshifted_last": None, "pair_list_rebuilds": 0, "chord_steps": 0,
                 "krylov_steps": 0, "krylov_iterations": 0, "krylov_failures": 0, "refreshes": 0,
                 "negative_curvature_steps": 0}
        nfac0 = self.linear.n_factor
        self._hard = False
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
        # Krylov steps need only a factorisation of the same pinned dimension (any pattern)
        reuse = reuse or (self.chord and self.krylov and self.warm_start and self._prec_ok(fixed))
        H = None
        last_cg = 0
        disp_bound = plist.max_disp  # bound on the displacement of pos from the list's reference
        while not fmax <= self.ftol:  # also entered (and stopped) for NaN
            if not math.isfinite(fmax):
                message = "non-finite forces"
                break
            if it >= self.maxiter:
                message = f"no convergence in {self.maxiter} Newton iterations (max|F| = {fmax:.3e})"
                break
            it += 1
            step = None
            if reuse and self.krylov and self._stale(nfac0, last_cg, fmax, history[0]):
                reuse = False  # refresh the preconditioner now that the large nonlinear steps are done
                stats["refreshes"] += 1
            if reuse and self.krylov:
                if not self._prec_ok(fixed):
                    reuse = False
                else:
                    H, pat = self._hessian(pos, net, plist, fixed)
                    g = -F.ravel()[pat.keep]
                    step, k = self._pcg(H, g, self._forcing(fmax))
                    last_cg = k
                    stats["krylov_iterations"] += k
                    if step is None:
                        stats["krylov_failures"] += 1
                        reuse = False
                    else:
                        stats["krylov_steps"] += 1
            elif reuse:
                if pat is not self._pattern or self.linear.key != self._pattern_id:
                    reuse = False
                else:
                    g = -F.ravel()[pat.keep]
                    step = self.linear.solve(-g)
                    stats["chord_steps"] += 1
                    if not (np.all(np.isfinite(step)) and float(g @ step) < 0):
                        step, reuse = None, False
            if step is None:
                reused = False
                if H is None or not self.krylov or self._assembled_at is not pos:
                    H, pat = self._hessian(pos, net, plist, fixed)
                g = -F.ravel()[pat.keep]
                step, shift = self._newton_step(H, g, pat, shift, stats)
                if step is None:
                    message = "could not find a descent direction (Hessian shift escalation exhausted)"
                    break
                self._factor_fixed = (fixed, pat.nred)
                self._factored_floppy = self._assembled_floppy
            else:
                reused = True
            full = np.zeros(2 * net.n)
            full[pat.keep] = step
            full = full.reshape(-1, 2)
            longest = math.sqrt(mech.max_norm2(full))
            alpha = min(1.0, self.max_step / longest) if longest > 0 else 1.0
            slope = float(g @ step)
            accepted = False
            for _ in range(40):
                trial = pos + full if alpha == 1.0 else pos + alpha * full
                # the pair list is checked only when the displacement bound could exceed its skin
                bound = None if disp_bound is None else disp_bound + alpha * longest
                if bound is None or bound > 0.5 * plist.skin:
                    if plist.update(trial):
                        stats["pair_list_rebuilds"] += 1
                        disp_bound = None  # a new reference: check exactly until a step is taken
                    bound = plist.max_disp
                Et, Ft = mech.energy_forces(trial, net, plist)
                ft = mech.max_force(Ft)
                noise = 64 * EPS * max(abs(E), abs(Et), 1e-300)
                armijo = Et <= E + 1e-4 * alpha * slope
                roundoff = abs(alpha * slope) < noise and Et - E <= noise and ft < fmax
                if math.isfinite(Et) and (armijo or roundoff):
                    accepted = True
                    break
                alpha *= 0.5
                stats["line_search_backtracks"] += 1
            if not accepted:
                if reused:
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
            disp_bound = bound
            history.append(fmax)
            # chord steps while the last step contracted the residual strongly and no shift is active
            if self.krylov:
                # factorisation-preconditioned CG (inexact Newton) on the unshifted Hessian after any
                # full step; a shifted factorisation is a fine preconditioner where H is positive
                # definite again, and CG reports non-positive curvature where it is not
                reuse = self.chord and alpha == 1.0
            else:
                reuse = self.chord and alpha == 1.0 and contraction < self.chord_ratio and shift <= floor
            self._last_shifted = shift > 0
            shift = max(floor, 0.1 * shift)  # relax the shift after success
            if shift < 1e-14:
                shift = floor
        converged = bool(fmax <= self.ftol)
        if converged:
            message = "converged" if it else "already at equilibrium"
        elif np.isfinite(fmax) and message.startswith(("no convergence", "line search failed")):
            message += self._roundoff_note(net.with_positions(pos), fmax, stats)
        result = MinimizeResult(net.with_positions(pos), float(E), float(fmax), it, converged,
                                message, history, self.method, stats)
        # the last factorisation stands for the end point only if it was one of the Hessian itself
        # (see the module docstring, "Certificate")
        covered = bool(not self.certify_end and it and stats["unshifted_last"]
                       and self._floppy_hid_nothing(pos, net, plist))
        stats["end_covered"] = covered
        if converged and ((it == 0 and self.certify_start) or (it and not covered)):
            # Krylov or chord steps may have followed a gradient that never saw a negative
            # curvature, so certify the end point; a start already stationary is certified too
            # (it may be a saddle, e.g. a compressed ring)
            if not self.certify(result):
                result.converged = False
                result.message = ("stationary point is not a minimum: the Hessian is not positive "
                                  f"definite there (a saddle; max|F| = {fmax:.3e})")
        stats["factorizations"] = self.linear.n_factor - nfac0
        stats["seconds"] = time.perf_counter() - t0
        stats["backend"] = self.linear.backend
        stats["kernels"] = kernels.backend()
        return result

    def _roundoff_note(self, net: Network, fmax: float, stats: dict) -> str:
        """Said when Newton stops within ``ROUNDOFF_REACH`` x the force that a one-ulp change of
        the coordinates makes (:func:`~agf_net.mechanics.force_roundoff`): ``ftol`` is then
        below what double precision resolves there (e.g. constriction factors of 0.01-0.03,
        whose bonds between constricted disks have stiffness up to 1e4: a helper's find)."""
        floor = mech.force_roundoff(net)
        stats["force_roundoff"] = floor
        reach = ROUNDOFF_REACH * floor
        if fmax > reach:
            return ""
        scale = 10.0 ** (math.floor(math.log10(reach)) - 1)
        reach = math.ceil(reach / scale) * scale  # two digits, rounded up: at least what was reached
        return (f"; that is at the round-off of the forces here (one ulp of the coordinates changes "
                f"max|F| by {floor:.1e}): ftol {self.ftol:g} is below what double precision resolves; "
                f"ftol >= {reach:.1e} is within reach (run and relax: --ftol)")

    @staticmethod
    def _initial_shift(H) -> float:
        return 1e-8 * float(np.max(np.abs(H.diagonal()))) + 1e-12

    def _with_negative_curvature(self, p, g, d, stats):
        """``p + d``, ``d`` a direction of negative curvature refined by inverse iteration with
        the current (shifted, positive definite) factorisation, pointing downhill, scaled so
        that its largest disk displacement is ``max(|p|, max_step / 5)``, ``|p|`` the largest
        disk displacement of ``p``."""
        with np.errstate(divide="ignore", invalid="ignore"):
            for _ in range(INVERSE_ITERATIONS):
                d = self.linear.solve(d)
                d /= np.max(np.abs(d))
        if not np.all(np.isfinite(d)):
            return p
        gd = float(g @ d)
        if gd > 0 or (gd == 0 and d[int(np.argmax(np.abs(d)))] < 0):
            d = -d
        pm = math.sqrt(mech.max_norm2(p.reshape(-1, 2)))  # pinning removes whole disks: pairs stay aligned
        dm = math.sqrt(mech.max_norm2(d.reshape(-1, 2)))
        stats["negative_curvature_steps"] += 1
        return p + d * (max(pm, 0.2 * self.max_step) / dm)

    def _newton_step(self, H, g, pat, shift, stats):
        """Solve ``(H + shift I) p = -g`` with shift escalation; return (p, shift).

        With ``floppy_shift`` the factorised matrix always carries at least
        ``ZERO_MODE_SHIFT * max|H_ii|`` on its diagonal: exact zero modes of the
        network (unstressed mechanisms, e.g. a disk with two unstressed bonds) then
        do not force an escalation, at a relative error of the step of about
        ``1e-10 / lambda_min`` in the stiff directions.  ``unshifted_last``
        means that no escalation beyond that floor was needed, i.e. the Hessian
        has no eigenvalue below ``-ZERO_MODE_SHIFT * max|H_ii|``.

        Strongly indefinite steps also get a part along a direction of negative curvature
        (:meth:`_with_negative_curvature`; module docstring, "Strongly indefinite states").
        """
        key = self._pattern_id
        base = ZERO_MODE_SHIFT * float(np.max(np.abs(H.diagonal()))) if self.floppy_shift else 0.0
        start = shift
        negdir = None
        nfail = 0
        for _ in range(30):
            try:
                used = max(shift, base)
                self.linear.factorize(H, key, used)
                p = self.linear.solve(-g)
                if np.isfinite(p).all() and float(g @ p) < 0:
                    stats["unshifted_last"] = shift == 0.0 if not self.floppy_shift else shift <= start and start <= base
                    stats["last_shift"] = used
                    hard = nfail >= 2  # even the pivot's guess of the shift failed
                    if negdir is not None and (nfail >= NEGATIVE_CURVATURE_AFTER or (hard and self._hard)):
                        p = self._with_negative_curvature(p, g, negdir, stats)
                    self._hard = hard
                    return p, shift
                why = "not a descent direction"
            except NotPositiveDefinite:
                why = "not positive definite"
                if negdir is None and self.negative_curvature:
                    negdir = self.linear.negative_curvature()
            nfail += 1
            guess = 0.0
            pivot = self.linear.last_min_pivot
            if self.pivot_shift and pivot is not None and np.isfinite(pivot):
                # the most negative LDL^T pivot sizes the indefiniteness: jump there at once instead
                # of climbing the 10x ladder one factorisation at a time (capped at 1% of max|H_ii|)
                guess = min(2.0 * abs(pivot), 1e-2 * float(np.max(np.abs(H.diagonal()))))
            shift = max(self._initial_shift(H), 10.0 * shift, guess)
            stats["shifts"].append({"shift": shift, "why": why})
        return None, shift
