"""Jammed bidisperse disk packings (paper, Appendix C.1; Gao, Blawzdziewicz & O'Hern 2006).

Protocol of :func:`jammed_packing`
----------------------------------
Disks are placed uniformly at random in a periodic square box at packing
fraction ``phi_start`` (default 0.85, just above jamming) and the purely
repulsive harmonic energy ``E = sum (eps/2) (1 - r_ij/d_ij)^2`` (overlapping
pairs only) is minimised.  The box is then rescaled affinely (positions in
units of the box length are kept) and the energy re-minimised at a sequence of
trial packing fractions, each started from the last *stable jammed* trial,
until a mechanically stable minimum has its energy per disk in the window

    ``e_low <= E/N <= e_high``   (defaults ``1e-14`` and ``2e-14`` eps),

i.e. mean overlaps of about ``1.5e-7`` diameters and a pressure of about
``1e-7``: a packing just above jamming.

Choosing the trials.  Instead of bisecting ``phi`` (about 20 minimisations),
each trial uses the jamming scaling of harmonic packings,
``E/N ~ (phi - phi_J)^2``.  One stable minimum at ``phi`` is enough to
estimate the distance to jamming: under affine compression
``dE/dphi = W / (2 phi)`` with the contact virial ``W = sum_ij r_ij f_ij``
(:func:`contact_virial`), hence ``phi - phi_J = 2E / (dE/dphi) = 4 phi E / W``
(:func:`distance_to_jamming`).  The next trial is
``phi_J + (phi - phi_J) sqrt(e_aim / (E/N))`` with ``e_aim = sqrt(e_low e_high)``
(the reduction of ``phi - phi_J`` limited to ``max_ratio``, compression to 4x).
Far above jamming the estimate is off by a few per cent of ``phi - phi_J``
(usually on the jammed side); near the window it is within ~1 %, so a run
typically needs 3-5 minimisations.  A trial that unjams (``E/N < e_zero =
1e-4 e_low``) is followed by one half way between it and the last jammed
trial (from that trial's positions); if the first state is not jammed, ``phi``
is raised by ``dphi`` until it is.  A trial whose end state is not certified
stable is minimised again from where it stopped.  That ``phi`` is known to
unjam holds for that trial's positions only: a jammed state reached from others
can stay jammed down to just above it, with ``E/N`` far above the window, and
then unjam abruptly (at N = 512, seed 40: jammed at ``E/N = 6.3e-7`` at
``phi = 0.84801``, unjammed at 0.84800), so that the midpoint rule approached
that ``phi`` for ever (a helper found 2 of 59 seeds at N = 512, and 1-3 % at
N = 16-256, using all 40 trials).  When a trial chosen by the midpoint rule
lowers ``E/N`` by less than half, the run starts again from the positions of
the last trial that unjammed, compressed by ``dphi``, as from the first state:
another basin.  Runs that never meet this are unchanged bit for bit.

Each minimisation.  (1) L-BFGS (:class:`~agf_net.solvers.lbfgs.LBFGSSolver`)
to ``max|F| <= lbfgs_rel * sqrt(2 e)``, ``e`` the energy per disk expected at
the trial (``1e-5`` absolute for the first one); below ``1e-2 e_low`` it
continues to ``max|F| <= 3e-3 sqrt(2 e_low)`` to tell an unjammed state
(no Newton is then run) from a barely jammed one.  Compressions of a stable
state skip L-BFGS.  (2) :class:`~agf_net.solvers.newton.NewtonSolver`
(CHOLMOD; ``shift_floor`` for rattlers) to
``max|F| <= newton_rel * sqrt(2 E/N)``, a tolerance kept above the round-off of
its energy line search.  (3) :func:`polish`: Newton steps on the same Hessian
(one disk pinned, CHOLMOD), accepted on the decrease of ``sum |F_i|^2`` --
forces are accurate to round-off, whereas at ``E/N ~ 1e-14`` the energy's
round-off (``~ eps sum |1 - r/d|``) exceeds the last Newton decreases -- to
``max|F| <= ftol``.  Up to three rounds of (2)+(3), each with a 100x tighter
Newton tolerance.  The polish also certifies the minimum: the Cholesky
factorisation of the pinned Hessian plus ``shift_floor * I`` must succeed at
the final positions, i.e. no eigenvalue is below ``-shift_floor`` (rattlers
give exact zeros).

Convergence.  ``Packing.converged`` is true when ``E/N`` is in the window,
``max|F| <= ftol`` at the returned (wrapped) positions, and the stability
certificate holds.  ``ftol`` defaults to ``max(1e-13, 4e-15 L)``
(:func:`default_ftol`): forces are computed from absolute positions, so their
round-off grows with the box length ``L`` (about ``1e-14`` at ``L ~ 23``,
``N = 512``).

Cost.  Dominated by the minimisations next to jamming, where L-BFGS needs
thousands of iterations and Newton, whose Hessian is indefinite wherever a
disk has only one or two contacts, needs tens to hundreds of shifted steps.
Measured on a shared 2-core machine (``validation/bench_packing.py``):
N = 512 in 4-9 s (3-6 minimisations; the former bisection: 5-32 s, 20-43
minimisations, not converged for some seeds).  N = 5000 takes more than 10
minutes: near the window many end states are saddles (the certificate fails)
and have to be re-minimised.  N = 50000 is out of reach of these minimisers in
minutes: its first L-BFGS quench alone is still relaxing after 4500 iterations
(550 s).  Hence the staged path for large systems (below).

Reproducibility.  The only randomness is ``rng.random((n, 2))``; the
minimisers are deterministic and run with single-threaded BLAS
(:func:`agf_net.blas.single_threaded`), so the same seed gives the same packing bit
for bit on a given machine and library build.

Long runs.  ``observer(count, trial)`` sees every trial's state as it ends
(``validation/bench_packing.py --checkpoint DIR`` writes them to files), and
``resume=`` continues a staged run from such a state: bit for bit as the run
would have gone on (checked from every trial of an N = 128 run, and at
N = 50000 for the inputs of trials 3-5).

Large systems (``method="staged"``)
-----------------------------------
``method="auto"`` (the default) runs the protocol above (``method="legacy"``)
for ``n < STAGED_FROM = 5000`` -- unchanged, bit for bit -- and the staged path
below from 5000 disks on; either can be forced with ``method=``.  The staged
path keeps the trial logic (jamming scaling, window, certificate) but changes
the quench and the minimisers:

* Quench at ``phi_quench`` (default 0.87) instead of 0.85.  From random
  positions just above jamming the energy relaxes by slow coarsening (N = 5000:
  L-BFGS needs > 5000 iterations at 0.86, 3220 at 0.87); further above jamming
  it converges quickly.  Note the consequence: these states jam at a somewhat
  higher ``phi`` (N = 5000, seed 1: 0.8494) than the legacy quench at 0.85
  (N = 512: 0.844-0.845) -- a protocol dependence of ``phi_J``.
* Lean kernels (:class:`_Disks`: separate x/y gathers, no masking copies) and
  an own L-BFGS (two-loop, m = 10): about 15 ms per iteration at N = 50000
  against 60-120 ms for SciPy's L-BFGS-B on the mechanics kernels (whose
  Fortran ``setulb`` alone costs 21 ms per iteration there).
* Geometric decompression from above: each trial after the quench lowers
  ``phi - phi_J`` by at most ``STAGED_STEP_RATIO = sqrt(10)`` (``E/N`` by 10x;
  ``max_ratio`` can only make the steps smaller), about ten trials from the
  quench (``E/N ~ 1e-4``) to the window.  Reason (measured, N = 5000): for a 10x
  step in ``E/N`` the bilateral predictor below lands within a few per cent of
  the aimed energy (seed 1: 9.8e-6, 9.1e-7, 9.2e-8, ..., 9.16e-14, then 1.415e-14
  in the window), whereas for one step from a certified state at ``E/N = 3e-8``
  aimed at ``1.4e-13`` the relaxed bilateral network has more than half of its
  contacts tensile (4154 of 9801 left) and ``E/N = 4e-10``: a mass
  rearrangement for L-BFGS to undo (the former protocol made such steps; one
  of them cost 60000 L-BFGS iterations and 150 Newton steps, unconverged).
* Each trial after the quench: (1) *bilateral predictor*: the contacts of the
  last state are made two-sided springs and the affinely rescaled state is
  relaxed by Newton (at most 20 factorisations); near jamming the packing is
  almost isostatic and, for small steps, its forces simply scale;
  (2) L-BFGS on the true energy to ``1e-3 sqrt(2 e)``;
  (3) :class:`_RegNewton` (regularised Newton ``H + mu I``, ``mu = max(1e-10,
  max|F|, mu_tr)`` with a Levenberg-Marquardt trust term; Gauss-Newton Hessian
  when ``H + mu I`` is indefinite, unless max|F| has not halved for ``REG_STALL = 10``
  steps: then ``mu`` is raised 10x at a time, up to ``REG_ESCALATIONS = 6`` times,
  first; in the end game, ``max|F| <= REG_NEAR_FROM ftol``, pairs within
  ``REG_NEAR_GAP max|F|`` of contact are springs of the step's Hessian; secant line search on
  ``dE/dalpha`` with force-based acceptance inside the energy's round-off) to ``1e-6 sqrt(2 e)``
  (to ``ftol`` near the window), at most 150 steps; (4) near the window (``E/N <= 10 e_high``) :func:`polish`,
  which certifies as in the legacy path.  A trial that does not reach its
  tolerance still serves as the start of the next one.  Every trial is relaxed
  as far as these caps allow: a relaxation left unfinished is released later
  (tried at N = 5000: intermediate trials with L-BFGS to only
  ``1e-2 sqrt(2 e)``, or capped at 1000 iterations, and no Newton reached
  ``E/N ~ 1e-12`` in 11-20 s, but the trials at the window then kept relaxing,
  to ``E/N ~ 1e-15``-``1e-17`` in 60000 L-BFGS iterations each, and finally
  unjammed; capping the intermediate Newton at 20 steps left those trials
  uncertified and the end game then took 6-10 trials at the window, 112-117 s
  in all).
* Costs (2-core machine, ``validation/bench_packing.py``): N = 5000, seed 1: 69-84 s,
  11 trials, about 820 factorisations, certified (the legacy path: > 25 min).  N = 50000,
  seed 1: the quench and ten decompressions reach the energy window at trial 11
  (E/N = 1.393e-14, phi = 0.8517450846) after 78-82 min, and no trial at the window has
  been certified: max|F| stays at 5e-11-1e-7 (``ftol`` = 9e-13) after 150-600 Newton steps,
  while the state keeps creeping.  By the Hessian's inertia these states are unconverged,
  not saddles: no eigenvalue lies below ``-CURVATURE_PER_FORCE * max|F|``
  (``validation/packing_inertia.py``).  But the certificate needs none below ``-shift_floor``,
  and the number of those grows with N (mean 3.7, 5.0, 8.0 and 26 over the in-window states
  of N = 5000, 10,000, 20,000 and 50,000), as does the end game: a median of 2, 4.5 and 13
  in-window trials to a certificate from N = 5000 to 20,000.  The attempts to converge
  N = 50000, and to do it in 10 minutes, with their measurements are in
  ``validation/packing_large_n.md``.
* A trial that unjams at a packing fraction above the last state's (a compression of it) shows
  that the last state's basin unjams; repeating the same deterministic trial could not change
  that (it used to end the run).  The run starts again, as the legacy path does, from the
  unjammed positions compressed by ``STAGED_RESTART_DPHI = 0.005`` and minimised as the quench
  is, then decompresses geometrically from there.  (N = 10,000, seed 3: after the continuations
  below, trial 11 had crept to E/N = 7.5e-15, unfinished, and its compression unjammed.)  A
  restart that does not jam ends the run with the state before it.
* A trial that ends in the window but unfinished (not a certified minimum at ``ftol``) is
  continued at the same ``phi``: up to ``STAGED_CONTINUATIONS = 2`` more rounds of Newton
  (and the polish) from its positions, with no predictor and no L-BFGS, before the run
  re-aims.  Re-aiming from such a state started over with a decompression and L-BFGS: at
  N = 50,000 with the window ``[5e-7, 1e-6]`` the in-window trial 3 (max|F| = 7.6e-6 after 150
  Newton steps) was followed by a re-aimed trial 4 that ended as unfinished (2.6e-5, 280 s),
  whereas 10 more Newton steps from trial 3 reach 1e-11 (``validation/packing_window.md``).
  Runs whose in-window trial is certified (N = 5000 at the default window) are unchanged.
  An experiment, off by default: ``STAGED_REAIM_INDEFINITE = True`` re-aims, instead of
  continuing, a trial in the end game (``max|F| <= REG_NEAR_FROM ftol``) whose polish found the
  pinned contact Hessian not positive definite (``positive_definite`` in the trial record);
  trials farther from their minimum, such as the one above, are continued as without it
  (``validation/packing_large_n.md``, thirtieth and thirty-first sessions).
* A decompression that unjams below an unfinished trial (kind "unstable") is followed by a
  continuation of that trial at its own ``phi`` (counted with the continuations above, so at
  most ``STAGED_CONTINUATIONS`` rounds), not by a midpoint towards it: such a state is no
  bracket yet.  At N = 10,000, seed 3, trial 8 ended at E/N = 2.2e-14 with max|F| = 9.5e-7
  (Newton at its cap); its decompression unjammed, and the 16 midpoints after it, converging on
  its ``phi``, all unjammed too (1090 s), while a continuation at its ``phi`` goes to E/N =
  1.12e-14 in 16 s (``validation/packing_large_n.md``).  The rule is reached only after such
  an unjamming, so runs that never meet one are unchanged.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import mechanics as mech
from .blas import single_threaded
from .box import Box
from .errors import InputError
from .network import Network
from .solvers.lbfgs import LBFGSSolver
from .solvers.linalg import NotPositiveDefinite, SPDSolver
from .solvers.newton import NewtonSolver


@dataclass
class Packing:
    """A jammed packing (fully periodic square box).

    Attributes
    ----------
    pos : (N, 2) positions in ``[0, L)``;  diam : (N,);  box : :class:`Box` (periodic x and y)
    phi : float
        Packing fraction.
    energy_per_disk : float
        ``E/N`` at ``pos`` (units of eps).
    minimizations : int
        Trial packing fractions minimised.
    seconds : float
    converged : bool
        In the energy window, ``max_force <= ftol`` and ``stable``.
    max_force : float
        ``max_i |F_i|`` at ``pos``.
    stable : bool
        The pinned Hessian plus ``shift_floor * I`` is positive definite at ``pos``.
    ftol : float
        Force tolerance used.
    trials : list of dict
        One entry per minimisation: ``phi``, ``energy_per_disk``, ``max_force``,
        ``kind`` ("jammed": certified minimum; "unjammed"; "unstable": not certified),
        ``seconds`` and iteration counts.
    """

    pos: np.ndarray
    diam: np.ndarray
    box: Box
    phi: float
    energy_per_disk: float
    minimizations: int
    seconds: float
    converged: bool
    max_force: float = math.nan
    stable: bool = False
    ftol: float = math.nan
    trials: list = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.diam)

    def network(self, cutoff: float = 1.1, periodic=(True, False)) -> Network:
        """The bonded network of this packing: bonds for ``r_ij <= cutoff * d_ij``.

        ``periodic`` sets the network's boundary: ``(True, False)`` (the paper's:
        periodic x, free y; pairs that are neighbours only through the y edge get
        no bond) or ``(True, True)``.  The network has no ``state``:
        :func:`agf_net.run.network_from_packing` gives it the scene's active stripe.
        """
        from .network import build_bonds

        box = Box(self.box.lengths, periodic)
        return Network(self.pos, self.diam, build_bonds(self.pos, self.diam, box, cutoff), box)

    def repulsive_network(self) -> Network:
        """The packing itself as a network without bonds in its fully periodic box."""
        return Network(self.pos, self.diam, np.zeros((0, 2), np.int64), self.box)


def bidisperse_diameters(n: int, ratio: float = 1.1, fraction_small: float = 0.5) -> np.ndarray:
    """First ``round(n * fraction_small)`` disks of diameter 1, the rest ``ratio``."""
    ns = int(round(n * fraction_small))
    return np.concatenate([np.ones(ns), np.full(n - ns, ratio)])


def box_length(diam: np.ndarray, phi: float) -> float:
    return math.sqrt(float(np.sum(np.pi * diam**2 / 4.0)) / phi)


def default_ftol(L: float) -> float:
    """Force tolerance for a box of length ``L``: ``max(1e-13, 4e-15 L)`` (round-off grows with L)."""
    return max(1e-13, 4e-15 * float(L))


# ----------------------------------------------------------------------------
def contact_virial(net: Network, plist: mech.PairList | None = None) -> float:
    """``W = sum over overlapping pairs of r_ij f_ij`` with ``f_ij = -V'(r_ij) = (1 - r/d)/d``."""
    plist = mech.PairList(net, skin=0.1) if plist is None else plist
    _, r, dij, on = mech._geometry(net.pos, net, plist)
    r, dij = r[on], dij[on]
    return float(np.sum(r * (1.0 - r / dij) / dij))


def _next_trial(phi, e, n, virial, e_aim, max_ratio, lo):
    """Next trial packing fraction from the jamming scaling, and the E/N expected there.

    ``phi - phi_J`` is scaled by ``sqrt(e_aim / e)`` (limited to ``1/max_ratio`` .. 4); a
    value at or below ``lo`` (known to unjam) is replaced by the midpoint of ``lo`` and ``phi``.
    """
    delta = distance_to_jamming(phi, e * n, virial)
    factor = min(max(math.sqrt(e_aim / e), 1.0 / max_ratio), 4.0)
    new = phi - delta + delta * factor
    if new <= lo:
        new = lo + 0.5 * (phi - lo)
    return new, (e * ((new - (phi - delta)) / delta) ** 2 if delta > 0 else e_aim)


def distance_to_jamming(phi: float, energy: float, virial: float) -> float:
    """``phi - phi_J`` from the harmonic scaling ``E ~ (phi - phi_J)^2``: ``4 phi E / W``."""
    return 4.0 * phi * energy / virial if virial > 0 else 0.0


def pinned_contact_pattern(plist: mech.PairList, on: np.ndarray, n: int, lower: bool = True):
    """Hessian pattern of the contact pairs ``on`` (indices into ``plist``), one disk pinned.

    The pinned disk is the one with most contacts (never a rattler); pinning removes the two
    translations of the fully periodic packing.  This is the matrix the stability
    certificate of :func:`polish` factorises.
    """
    p = pinned_disk(plist.pairs[on], n)
    return mech.HessianPattern(plist.i[on], plist.j[on], n, (2 * p, 2 * p + 1), lower=lower)


def pinned_disk(pairs: np.ndarray, n: int) -> int:
    """The disk :func:`pinned_contact_pattern` pins for the contact pairs ``pairs`` ((M, 2)):
    the one with most contacts (the first of them)."""
    return int(np.argmax(np.bincount(pairs.ravel(), minlength=n)))


def polish(net: Network, ftol: float, shift_floor: float = 1e-10, maxiter: int = 30):
    """Newton steps accepted on the decrease of ``|F|``; returns ``(net, E, max|F|, stable, iterations)``.

    Same Hessian as :class:`NewtonSolver` (one disk pinned, ``+ shift_floor * I``
    for rattlers), factorised with CHOLMOD.  Meant for the last digits from a
    state that is already near a minimum: it stops when a step does not lower
    ``sum |F_i|^2`` (round-off) or the Hessian is not positive definite.
    ``stable`` reports whether the factorisation of ``H + shift_floor * I``
    succeeded at the returned positions (no eigenvalue below ``-shift_floor``).
    """
    n = net.n
    plist = mech.PairList(net, skin=0.1)
    pos = net.pos.copy()
    E, F = mech.energy_forces(pos, net, plist)
    fmax = mech.max_force(F)
    lin = SPDSolver("auto")
    pat, on_prev, key = None, None, 0
    stable, it = False, 0
    while True:
        K = mech.pair_stiffness(pos, net, plist)
        on = np.flatnonzero(K.reshape(len(K), 4).any(axis=1))
        if pat is None or not np.array_equal(on, on_prev):
            if len(on) == 0:  # no contact at all: nothing to factorise
                stable = True
                break
            pat = pinned_contact_pattern(plist, on, n, lower=lin.lower_only)
            on_prev, key = on, key + 1
        H = pat.assemble(K[on])
        try:
            lin.factorize(H, key, shift_floor)
            stable = True
        except NotPositiveDefinite:
            stable = False
            break
        if fmax <= ftol or it >= maxiter:
            break
        step = np.zeros(2 * n)
        step[pat.keep] = lin.solve(F.ravel()[pat.keep])
        step = step.reshape(n, 2)
        f2 = float(np.sum(F * F))
        alpha, accepted = 1.0, False
        for _ in range(12):
            trial = pos + alpha * step
            plist.update(trial)
            Et, Ft = mech.energy_forces(trial, net, plist)
            if float(np.sum(Ft * Ft)) < f2:
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            break
        pos, E, F = trial, Et, Ft
        fmax = mech.max_force(F)
        it += 1
    return net.with_positions(pos), float(E), float(fmax), bool(stable), it


# ----------------------------------------------------------------------------
# The packing protocol was tuned and measured with the Newton solver as it was before the
# floppy-disk regularisation and the Krylov (factorisation-preconditioned) steps; it keeps
# that behaviour so that a seed still gives the same packing, bit for bit.
_NEWTON_LEGACY = {"floppy_shift": False, "krylov": False, "contact_margin": 0.15,
                  "certify_end": False,  # the packing certifies its own end state
                  "negative_curvature": False}

STAGED_FROM = 5000  # method="auto" uses the large-N path (method="staged") from this many disks on
LEGACY_MAX_MINIMIZATIONS = 40  # default max_minimizations of the legacy path ...
STAGED_MAX_MINIMIZATIONS = 60  # ... and of the staged path (its end game at the window takes more trials)


def _minimise(unit, phi, diam, ftol, e_hint, opts, compress=False):
    """One trial: L-BFGS, then Newton + polish if jammed.  Returns a dict."""
    t0 = time.perf_counter()
    n = len(diam)
    L = box_length(diam, phi)
    box = Box([L, L], [True, True])
    net = Network(unit * L, diam, np.zeros((0, 2), np.int64), box)
    f_lbfgs = opts["lbfgs_quench"] if e_hint is None else max(opts["lbfgs_rel"] * math.sqrt(2.0 * e_hint), 1e-10)
    out = {"phi": phi, "L": L, "box": box, "lbfgs_iterations": 0, "newton_iterations": 0,
           "polish_iterations": 0, "stable": False}
    if compress:
        # compressing a stable jammed state cannot unjam it: Newton directly
        r1 = NewtonSolver(ftol=f_lbfgs, maxiter=opts["newton_maxiter"], max_step=0.25,
                          shift_floor=opts["shift_floor"], **_NEWTON_LEGACY).minimize(net)
        out["newton_iterations"] += r1.iterations
    else:
        r1 = LBFGSSolver(ftol=f_lbfgs, maxiter=opts["lbfgs_maxiter"], certify=False).minimize(net)
        out["lbfgs_iterations"] += r1.iterations
    e = r1.energy / n
    if opts["e_zero"] <= e < opts["e_check"] and not compress:
        # too little energy to tell a barely jammed state from an unjammed one: relax further
        r1 = LBFGSSolver(ftol=opts["lbfgs_check"], maxiter=opts["lbfgs_maxiter"], certify=False).minimize(r1.network)
        out["lbfgs_iterations"] += r1.iterations
        e = r1.energy / n
    cur = r1.network
    fmax = r1.max_force
    stable = False
    if e >= opts["e_zero"]:
        for k in range(opts["newton_rounds"]):
            f_newton = max(ftol, opts["newton_rel"] * 1e-2**k * math.sqrt(2.0 * max(e, opts["e_zero"])))
            r2 = NewtonSolver(ftol=f_newton, maxiter=opts["newton_maxiter"], max_step=0.25,
                              shift_floor=opts["shift_floor"], **_NEWTON_LEGACY).minimize(cur)
            out["newton_iterations"] += r2.iterations
            cur = r2.network
            if not r2.converged and r2.max_force > 1e3 * f_newton:
                # Newton is stuck in a rearrangement (shifted, damped steps): let L-BFGS move on
                r3 = LBFGSSolver(ftol=max(1e-10, 1e-2 * r2.max_force),
                                 maxiter=opts["lbfgs_maxiter"], certify=False).minimize(cur)
                out["lbfgs_iterations"] += r3.iterations
                cur = r3.network
                e = r3.energy / n
                if e < opts["e_zero"]:
                    break
            cur = cur.with_positions(box.wrap(cur.pos))
            cur, E, fmax, stable, its = polish(cur, ftol, opts["shift_floor"])
            out["polish_iterations"] += its
            e = E / n
            if (stable and fmax <= ftol) or e < opts["e_zero"]:
                break
        out["stable"] = stable
    _finish_trial(out, box.wrap(cur.pos), diam, box, L, opts, ftol, t0)
    if out["kind"] == "converged":
        out["kind"] = "unstable"  # the legacy path knows no certified-but-loose trials
    return out


_TRIAL_KEYS = ("phi", "energy_per_disk", "max_force", "kind", "seconds", "lbfgs_iterations",
               "newton_iterations", "polish_iterations")


def _make_packing(result, diam, summary, e_low, e_high, t0, start_key: str) -> Packing:
    """The :class:`Packing` of the chosen trial (the window's, else the last jammed one)."""
    if result is None:
        raise InputError(f"packing did not jam: raise {start_key} or max_minimizations")
    e = result["energy_per_disk"]
    ok = bool(e_low <= e <= e_high and result["max_force"] <= result["ftol"] and result["stable"])
    return Packing(result["pos"], diam, result["box"], result["phi"], e, len(summary),
                   time.perf_counter() - t0, ok, result["max_force"], bool(result["stable"]),
                   result["ftol"], summary)


def _finish_trial(out, pos, diam, box, L, opts, ftol, t0) -> None:
    """Final energy, force, virial and kind of a trial, from reference kernels at ``pos``.

    kind: "unjammed" (E/N below e_zero), "jammed" (certified minimum with max|F| <= ftol),
    "converged" (certified, above ftol), else "unstable" (not a certified minimum).
    """
    n = len(diam)
    final = Network(pos, diam, np.zeros((0, 2), np.int64), box)
    plist = mech.PairList(final, skin=0.1)
    E, F = mech.energy_forces(pos, final, plist)
    out.update(unit=pos / L, pos=pos, energy_per_disk=E / n, max_force=mech.max_force(F),
               virial=contact_virial(final, plist), seconds=time.perf_counter() - t0)
    if out["energy_per_disk"] < opts["e_zero"]:
        out["kind"] = "unjammed"
    elif out["stable"] and out["max_force"] <= ftol:
        out["kind"] = "jammed"
    elif out["stable"]:
        out["kind"] = "converged"  # a certified minimum, above the final force tolerance
    else:
        out["kind"] = "unstable"  # not a certified minimum (indefinite or not converged)


def _observers(progress, observer):
    """One callback ``(count, trial)`` for the ``progress`` and ``observer`` arguments (or None)."""
    if progress is None and observer is None:
        return None

    def notify(count, trial):
        if progress is not None:
            progress(count, trial["phi"], trial["energy_per_disk"])
        if observer is not None:
            observer(count, trial)
    return notify


def jammed_packing(n: int = 512, rng: np.random.Generator | None = None, ratio: float = 1.1,
                   fraction_small: float = 0.5, phi_start: float = 0.85, dphi: float = 0.005,
                   e_low: float = 1e-14, e_high: float = 2e-14, max_minimizations: int | None = None,
                   ftol: float | None = None, progress=None, shift_floor: float = 1e-10,
                   lbfgs_rel: float = 1.0, newton_rel: float = 1e-4, max_ratio: float = 1e4,
                   method: str = "auto", phi_quench: float = 0.87, observer=None,
                   resume=None) -> Packing:
    """A just-jammed, mechanically stable packing of ``n`` disks in a fully periodic square box.

    See the module docstring for the protocol.

    Parameters
    ----------
    n : int
        Number of disks (>= 16).
    rng : numpy.random.Generator
        Source of the random initial positions (same seed, same packing, bit for bit).
    ratio, fraction_small : float
        Diameter ratio and fraction of small disks.
    phi_start : float
        Packing fraction of the first minimisation (random positions); it should be
        above jamming (``phi_J ~ 0.84-0.85`` here), else ``phi`` is raised by ``dphi``.
    dphi : float
        Compression step while the first state is not jammed.
    e_low, e_high : float
        Window of the residual energy per disk (units of eps) of the returned packing.
    max_minimizations : int or None
        Largest number of trial packing fractions; default ``LEGACY_MAX_MINIMIZATIONS = 40`` on
        the legacy path and ``STAGED_MAX_MINIMIZATIONS = 60`` on the staged one (at the default
        window, N = 10,000 and 20,000 runs on record needed up to 47 trials, N = 5000 up to 36).
    ftol : float or None
        Tolerance on ``max_i |F_i|`` of the returned packing; default :func:`default_ftol`.
    progress : callable or None
        Called after every minimisation as ``progress(count, phi, energy_per_disk)``.
    observer : callable or None
        Called after every minimisation as ``observer(count, trial)`` with that trial's
        record, a dict (read only) with at least ``phi``, ``L``, ``unit`` ((N, 2) positions
        in units of the box length), ``pos``, ``kind``, ``energy_per_disk``, ``max_force``,
        ``ftol``, ``seconds`` and, on the staged path, ``continued``: e.g. to checkpoint the
        states of a long run (``validation/bench_packing.py --checkpoint DIR``).
    resume : mapping or None
        Continue a staged run from a checkpointed trial instead of starting from
        random positions: a mapping with ``unit``, ``phi``, ``kind`` and optionally
        ``pos`` and ``continued`` (e.g. the ``np.load`` of a ``--checkpoint`` file).
        That trial is taken as the first one (its record is rebuilt from its state;
        ``stable`` from its ``kind``); with ``pos`` and ``continued`` (the continuation
        rounds at its phi that led to it, see "Large systems") the run goes on bit for
        bit as it would have after it, unless a packing fraction known to unjam before
        it mattered (it is forgotten).
        ``rng`` is then not used.  Staged path only; an ``"unjammed"`` trial cannot be
        resumed from.
    shift_floor : float
        Diagonal shift of the Newton Hessians (rattlers); also the stability margin.
    lbfgs_rel : float
        L-BFGS stops at ``max|F| <= lbfgs_rel * sqrt(2 e)`` (``e``: expected ``E/N``).
    newton_rel : float
        NewtonSolver stops at ``max|F| <= newton_rel * sqrt(2 E/N)`` before the polish.
    max_ratio : float
        Largest reduction of ``phi - phi_J`` in one trial (the staged path caps it at
        ``STAGED_STEP_RATIO = sqrt(10)``, i.e. 10x in ``E/N``).
    method : {"auto", "legacy", "staged"}
        ``"auto"``: ``"legacy"`` below ``STAGED_FROM = 5000`` disks, ``"staged"`` from
        there on (see the module docstring, "Large systems").  ``phi_start``, ``dphi``,
        ``lbfgs_rel`` and ``newton_rel`` apply to the legacy path only.
    phi_quench : float
        Packing fraction of the random-position quench of the staged path.

    Returns
    -------
    Packing
        ``converged`` is True when the energy window, ``max|F| <= ftol`` and the
        stability certificate all hold.

    Raises
    ------
    InputError
        For ``n < 16``, a missing ``rng``, an empty window, or when no jammed state is found.

    Examples
    --------
    >>> p = jammed_packing(512, np.random.default_rng(1))            # doctest: +SKIP
    >>> p.converged, round(p.phi, 3), p.energy_per_disk < 2e-14      # doctest: +SKIP
    (True, 0.844, True)

    With a progress bar (one tick per minimisation)::

        from tqdm import tqdm
        with tqdm(desc="packing", unit="trial") as bar:
            p = jammed_packing(5000, rng, progress=lambda k, phi, e: (
                bar.update(1), bar.set_postfix(phi=f"{phi:.6f}", E_per_N=f"{e:.1e}")))
    """
    if int(n) != n or n < 16:
        raise InputError(f"a packing needs at least 16 disks, got {n}")
    n = int(n)
    if not isinstance(rng, np.random.Generator):
        raise InputError("jammed_packing needs an explicit numpy.random.Generator (rng=np.random.default_rng(seed))")
    if not (0 < e_low < e_high < math.inf):
        raise InputError(f"need 0 < e_low < e_high < inf, got [{e_low}, {e_high}]")
    if not (0 < phi_start < 0.9069 and dphi > 0 and 1 <= ratio < math.inf and 0 <= fraction_small <= 1):
        raise InputError("need 0 < phi_start < 0.907, dphi > 0, 1 <= ratio < inf (large over small "
                         "diameter), 0 <= fraction_small <= 1")
    if not (1 <= max_ratio < math.inf) or not (ftol is None or 0 < ftol < math.inf):
        raise InputError(f"need 1 <= max_ratio < inf and ftol None or positive, got {max_ratio}, {ftol}")
    if method == "auto":
        method = "staged" if n >= STAGED_FROM else "legacy"
    if method not in ("legacy", "staged"):
        raise InputError(f"method must be 'auto', 'legacy' or 'staged', got {method!r}")
    if max_minimizations is None:
        max_minimizations = STAGED_MAX_MINIMIZATIONS if method == "staged" else LEGACY_MAX_MINIMIZATIONS
    if isinstance(max_minimizations, bool) or int(max_minimizations) != max_minimizations or max_minimizations < 1:
        raise InputError(f"max_minimizations must be a positive integer, got {max_minimizations!r}")
    t0 = time.perf_counter()
    diam = bidisperse_diameters(n, ratio, fraction_small)
    if method == "staged":
        if not 0 < phi_quench < 0.9069:
            raise InputError("need 0 < phi_quench < 0.907")
        start = None if resume is None else _resumed_trial(resume, diam, ftol)
        return _jammed_packing_staged(n, rng, diam, phi_quench, e_low, e_high, max_minimizations, ftol,
                                      _observers(progress, observer), shift_floor, max_ratio, t0, start)
    if resume is not None:
        raise InputError("resume= continues a staged run (method='staged', or n >= STAGED_FROM)")
    progress = _observers(progress, observer)
    unit = rng.random((n, 2))  # positions in units of the box length
    opts = {"lbfgs_quench": 1e-5, "e_zero": 1e-4 * e_low, "e_check": 1e-2 * e_low,
            "lbfgs_check": 3e-3 * math.sqrt(2.0 * e_low), "lbfgs_rel": float(lbfgs_rel), "lbfgs_maxiter": 200000,
            "newton_rounds": 4, "newton_maxiter": 150, "newton_rel": float(newton_rel), "shift_floor": float(shift_floor)}
    e_aim = math.sqrt(e_low * e_high)
    phi, e_hint, compress = float(phi_start), None, False
    base = None  # last stable jammed trial
    lo = 0.0  # largest phi known to unjam (from the positions of that trial)
    mid_from = None  # E/N of the jammed trial whose successor the midpoint rule chose
    trials = []
    result = None
    with single_threaded():
        while len(trials) < max_minimizations:
            tol = default_ftol(box_length(diam, phi)) if ftol is None else float(ftol)
            res = _minimise(unit, phi, diam, tol, e_hint, opts, compress)
            res["ftol"] = tol
            trials.append(res)
            if progress is not None:
                progress(len(trials), res)
            compress = False
            if res["kind"] in ("unjammed", "unstable"):
                mid_from = None  # the stall rule looks at consecutive stable trials only
            if res["kind"] == "unjammed":
                lo = max(lo, phi)
                if base is None:
                    phi, unit, e_hint = phi + dphi, res["unit"], None
                else:
                    phi, unit = lo + 0.5 * (base["phi"] - lo), base["unit"]
                    e_hint = e_aim
                continue
            if res["kind"] == "unstable":
                # not a certified minimum: minimise again from where it stopped, with a
                # tighter L-BFGS, after a small random kick off the saddle; a second failure
                # at the same phi sends the next trial half way back to the last jammed one
                e = res["energy_per_disk"]
                prev = trials[-2] if len(trials) > 1 else None
                if prev is not None and prev["kind"] == "unstable" and prev["phi"] == phi and base is not None:
                    phi, unit, e_hint = 0.5 * (phi + base["phi"]), base["unit"], e_aim
                else:
                    kick = 10.0 * math.sqrt(2.0 * e) / res["L"]
                    unit = res["unit"] + kick * rng.standard_normal(res["unit"].shape)
                    e_hint = 1e-4 * e
                continue
            base = res
            e = res["energy_per_disk"]
            if e_low <= e <= e_high and res["max_force"] <= tol:
                result = res
                break
            if mid_from is not None and e > 0.5 * mid_from:
                # a basin that unjams abruptly above the window: start again from the positions of
                # the last trial that unjammed, compressed by dphi, as from the first state (docstring)
                last = next(t for t in reversed(trials) if t["kind"] == "unjammed")
                base, lo, mid_from = None, 0.0, None
                phi, unit, e_hint = last["phi"] + dphi, last["unit"], None
                continue
            new, e_next = _next_trial(phi, e, n, res["virial"], e_aim, max_ratio, lo)
            midpoint = new != _next_trial(phi, e, n, res["virial"], e_aim, max_ratio, 0.0)[0]  # lo moved it
            mid_from = e if midpoint else None
            compress = new > phi and res["kind"] == "jammed"
            phi, unit, e_hint = new, res["unit"], e_next
    summary = [{k: t[k] for k in _TRIAL_KEYS} for t in trials]
    return _make_packing(result or base, diam, summary, e_low, e_high, t0, "phi_start")


# ----------------------------------------------------------------------------
# Large-N path (method="staged"): lean kernels, own L-BFGS, regularised Newton with a
# bilateral-contact predictor.  See the module docstring ("Large systems").
_EPS = float(np.finfo(float).eps)


class _Disks:
    """Lean periodic harmonic-disk kernel (square box): Verlet candidates, energy, forces.

    Same physics as :mod:`agf_net.mechanics` (results agree to round-off) with less
    overhead per call: separate x/y gathers, no masking copies, candidate rebuilds only
    when a disk moved more than ``skin / 2``.  ``bilateral`` (sorted pair keys
    ``i * n + j``) turns those pairs into two-sided springs (the predictor).

    Candidates come from a two-level list: a cKDTree query at ``rc + outer`` (the
    *outer* list, lexicographic order) and, at each rebuild, its pairs with distance
    ``<= rc`` -- the pairs the tree would return at ``rc``, in the same order, so the
    kernels' sums are unchanged -- as long as no disk moved more than ``outer / 2`` since
    the outer query (a pair outside it was farther than ``rc + outer`` apart then).  At
    N = 50000 (phi = 0.87) a filter takes 10 ms, a tree query at ``rc`` 79 ms and one at
    ``rc + outer`` 141 ms; the first 800 quench iterations there take 11.7 s instead of 15.8 s
    (28 queries for 121 rebuilds), with the same bits.
    """

    def __init__(self, diam, L, skin=0.3, outer=1.0):
        self.diam = np.asarray(diam, dtype=np.float64)
        self.n = len(self.diam)
        self.L = float(L)
        self.skin = float(skin)
        self.rc = float(self.diam.max()) + self.skin
        self.outer = max(0.0, min(float(outer), 0.45 * self.L - self.rc))  # tree range below L / 2
        self.ref = None
        self.rebuilds = 0
        self.queries = 0
        self.bilateral = None
        self._bil = None
        self._outer = None  # (positions at the query, i, j)

    def _query(self, pos, rc):
        """All pairs ``i < j`` within ``rc`` (minimum image), in lexicographic order."""
        from scipy.spatial import cKDTree

        L = self.L
        w = np.mod(pos, L)
        w[w >= L] = 0.0
        pr = cKDTree(w, boxsize=[L, L]).query_pairs(rc, output_type="ndarray").astype(np.int64)
        pr.sort(axis=1)
        pr = pr[np.lexsort((pr[:, 1], pr[:, 0]))]
        self.queries += 1
        return pr[:, 0].copy(), pr[:, 1].copy()

    def rebuild(self, pos):
        o = self._outer
        if o is None or _moved_beyond(pos, o[0], 0.5 * self.outer):
            o = self._outer = (np.array(pos, dtype=np.float64, copy=True),) + self._query(pos, self.rc + self.outer)
        _, oi, oj = o
        dx, dy = self._separations(pos, oi, oj)
        keep = dx * dx + dy * dy <= self.rc * self.rc
        self.i = oi[keep]
        self.j = oj[keep]
        self.dij = 0.5 * (self.diam[self.i] + self.diam[self.j])
        self.ref = np.array(pos, dtype=np.float64, copy=True)
        self.rebuilds += 1
        self._bil = None

    def ensure(self, pos):
        if self.ref is None:
            self.rebuild(pos)
            return
        if _moved_beyond(pos, self.ref, 0.5 * self.skin):
            self.rebuild(pos)

    def _separations(self, pos, i, j):
        """Minimum-image ``x_j - x_i`` and ``y_j - y_i`` of the pairs ``(i, j)``."""
        L = self.L
        # contiguous coordinate copies: gathers from them cost ~35 % less than from the columns
        x, y = np.ascontiguousarray(pos[:, 0]), np.ascontiguousarray(pos[:, 1])
        dx = np.take(x, j) - np.take(x, i)
        dx -= L * np.rint(dx * (1.0 / L))
        dy = np.take(y, j) - np.take(y, i)
        dy -= L * np.rint(dy * (1.0 / L))
        return dx, dy

    def geometry(self, pos):
        self.ensure(pos)
        dx, dy = self._separations(pos, self.i, self.j)
        return dx, dy, np.sqrt(dx * dx + dy * dy)

    def contact_keys(self, pos):
        _, _, r = self.geometry(pos)
        on = r < self.dij
        return (self.i[on] * self.n + self.j[on]).astype(np.int64)

    def energy_forces(self, pos):
        """``(E, F, (dx, dy, r, on))``."""
        dx, dy, r = self.geometry(pos)
        xi = 1.0 - r / self.dij
        on = xi > 0.0
        if self.bilateral is not None:
            if self._bil is None:
                k = self.i * self.n + self.j
                b = self.bilateral
                sl = np.minimum(np.searchsorted(b, k), max(len(b) - 1, 0))
                self._bil = (b[sl] == k) if len(b) else np.zeros(len(k), bool)
            on = on | self._bil
        xo = np.where(on, xi, 0.0)
        E = 0.5 * float(np.dot(xo, xo))
        c = xo / (self.dij * r)
        fx, fy = c * dx, c * dy
        n = self.n
        F = np.empty((n, 2))
        F[:, 0] = np.bincount(self.j, fx, minlength=n) - np.bincount(self.i, fx, minlength=n)
        F[:, 1] = np.bincount(self.j, fy, minlength=n) - np.bincount(self.i, fy, minlength=n)
        return E, F, (dx, dy, r, on)

    def virial(self, pos):
        _, _, r = self.geometry(pos)
        xi = 1.0 - r / self.dij
        on = xi > 0
        return float(np.sum(r[on] * xi[on] / self.dij[on]))


def _moved_beyond(pos, ref, limit: float) -> bool:
    """Has any disk moved more than ``limit`` from ``ref``?"""
    d = pos - ref
    return float(np.max(d[:, 0] ** 2 + d[:, 1] ** 2)) > limit ** 2


def _fmax(F):
    return float(np.sqrt(np.max(F[:, 0] ** 2 + F[:, 1] ** 2))) if len(F) else 0.0


def _lbfgs(disks, pos, ftol, maxiter, m=10, max_step=0.1):
    """Plain L-BFGS (two-loop recursion, Armijo backtracking, largest displacement ``max_step``).

    Stops at ``max|F| <= ftol``, ``maxiter`` or when the energy line search fails twice
    in a row (round-off).  Returns ``(pos, E, max|F|, iterations)``.
    """
    pos = pos.copy()
    E, F, _ = disks.energy_forces(pos)
    g = -F.ravel()
    fm = _fmax(F)
    S, Y, R = [], [], []
    it = fails = 0
    while fm > ftol and it < maxiter:
        it += 1
        q = g.copy()
        al = []
        for s, y, rho in zip(reversed(S), reversed(Y), reversed(R)):
            a = rho * float(s @ q)
            q -= a * y
            al.append(a)
        if S:
            q *= float(S[-1] @ Y[-1]) / float(Y[-1] @ Y[-1])
        for (s, y, rho), a in zip(zip(S, Y, R), reversed(al)):
            q += (a - rho * float(y @ q)) * s
        d = -q
        slope = float(g @ d)
        if not slope < 0:
            S, Y, R = [], [], []
            d = -g
            slope = float(g @ d)
        dd = d.reshape(-1, 2)
        dmax = math.sqrt(float(np.max(dd[:, 0] ** 2 + dd[:, 1] ** 2)))
        alpha = min(1.0, max_step / dmax) if dmax > 0 else 1.0
        ok = False
        for _ in range(30):
            trial = pos + alpha * dd
            Et, Ft, _ = disks.energy_forces(trial)
            if Et <= E + 1e-4 * alpha * slope:
                ok = True
                break
            alpha *= 0.5
        if not ok:
            fails += 1
            S, Y, R = [], [], []
            if fails >= 2:
                break
            continue
        fails = 0
        gt = -Ft.ravel()
        s = alpha * d
        y = gt - g
        sy = float(s @ y)
        if sy > 0:
            S.append(s)
            Y.append(y)
            R.append(1.0 / sy)
            if len(S) > m:
                del S[0], Y[0], R[0]
        pos, E, F, g = trial, Et, Ft, gt
        fm = _fmax(F)
    return pos, E, fm, it


REG_ESCALATIONS = 6  # _RegNewton: 10x raises of the shift tried before a Gauss-Newton step ...
REG_STALL = 10  # ... once max|F| has not halved for this many steps
REG_NEAR_FROM = 1e4  # _RegNewton's end game: from max|F| <= REG_NEAR_FROM * ftol (0: never) ...
REG_NEAR_GAP = 100.0  # ... pairs within REG_NEAR_GAP * max|F| of contact are springs of its Hessian


class _RegNewton:
    """Regularised Newton: ``(H + mu I) p = F`` factorised with CHOLMOD.

    ``mu = max(shift_floor, max|F|, mu_tr)``: the first term keeps rattlers (zero rows)
    regular, the second is the regularisation of Li, Fukushima, Qi & Yamashita for
    singular minima, the third a Levenberg-Marquardt trust parameter raised 10x when the
    line search had to cut the step below a tenth and lowered 10x after a (nearly) full
    step.  No disk is pinned (``mu > 0`` removes the translations).  If ``H + mu I`` is
    not positive definite the Gauss-Newton Hessian (no prestress terms, PSD) is used for
    that step -- unless the run has stalled (max|F| not halved in the last ``REG_STALL``
    steps): then ``mu`` is first raised 10x at a time, at most ``escalations`` times
    (``stats["shift_escalations"]``), and the step is taken on the true Hessian where one
    of them factorises.  Far from a minimum the Gauss-Newton step is the better one (the
    escalated shifts need more steps from random starts); where the prestress terms it
    drops matter, its steps can wander without converging: at N = 50,000, E/N ~ 7e-6, 150
    of them left max|F| between 1e-6 and 3e-5 (``validation/packing_large_n.md``, twenty-
    second session).  The line search brackets the root of ``dE/dalpha = -F(x + alpha p).p``
    (secant steps, forces are accurate to round-off) and accepts the best trial on the
    energy (Armijo) or, within the energy's round-off, on the decrease of ``sum |F|^2``.
    The Hessian pattern (contacts plus pairs within ``margin`` of contact) and so
    CHOLMOD's symbolic analysis are kept while no new contact appears outside it.

    End game (``near_below``, from ``max|F| <= REG_NEAR_FROM * ftol`` in the staged trials).
    Near a minimum, rattlers rest against their neighbours at gaps of round-off size
    (1e-15-1e-12), outside the contact Hessian.  A Newton step moves backbone disks by up to
    ``~50 max|F|`` (its soft modes), into those rattlers: at N = 50,000, E/N = 7e-6 and
    max|F| = 4.5e-12 one full step changed 324 contacts and raised max|F| to 1e-10.  The line
    search then keeps a short step, ``mu_tr`` goes up, and max|F| crawls (45 steps from 8.6e-10
    to 4.5e-12, twenty-third session).  There the Hessian also gets the pairs within
    ``REG_NEAR_GAP * max|F|`` of contact as springs along their normal (``V''``, no transverse
    term: no force), so the step carries a touching rattler along: from the same 8.6e-10, a
    fresh solver took 25 steps to ``ftol`` without them and one with them.  The forces, and so
    the fixed point, are the true ones; only the steps change (``stats["end_game_steps"]``
    counts them).  Not from the start: at ``max|F| ~ 1e-2`` that range is a diameter, and the
    model stalls (tests).
    """

    def __init__(self, disks, shift_floor=1e-10, margin=0.05, max_step=0.1, escalations=None):
        self.disks = disks
        self.escalations = REG_ESCALATIONS if escalations is None else int(escalations)
        self.floor = float(shift_floor)
        self.margin = float(margin)
        self.max_step = float(max_step)
        self.lin = SPDSolver("auto")
        self.pkeys = None
        self.pat = None
        self.key = 0
        self.mu_tr = 0.0
        self.stats = {"factorizations": 0, "failed_factorizations": 0, "shift_escalations": 0, "gauss_newton_steps": 0,
                      "end_game_steps": 0, "patterns": 0, "iterations": 0, "force_evaluations": 0}

    def _slots(self, keys, r):
        s = self.disks
        need = self.pat is None
        if not need and len(keys):
            slot = np.minimum(np.searchsorted(self.pkeys, keys), len(self.pkeys) - 1)
            need = bool(np.any(self.pkeys[slot] != keys))
        if need:
            near = r < s.dij + self.margin
            nk = s.i[near] * s.n + s.j[near]
            base = nk if self.pkeys is None else np.union1d(self.pkeys, nk)
            self.pkeys = np.union1d(base, keys).astype(np.int64)
            pi, pj = np.divmod(self.pkeys, s.n)
            self.pat = mech.HessianPattern(pi, pj, s.n, (), lower=self.lin.lower_only)
            self.key += 1
            self.stats["patterns"] += 1
            slot = np.searchsorted(self.pkeys, keys)
        return slot

    def hessian(self, geo, gauss_newton=False, near=0.0):
        """The Hessian of the contacts; with ``near > 0`` also of the pairs within ``near`` of
        contact, as springs along their normal (``V''``, no transverse term): the end game's model."""
        dx, dy, r, on = geo
        s = self.disks
        c = np.flatnonzero(on if near <= 0 else on | (r < s.dij + near))
        slot = self._slots(s.i[c] * s.n + s.j[c], r)
        d, rc, cx, cy = s.dij[c], r[c], dx[c], dy[c]
        t = np.zeros_like(rc) if gauss_newton else -(1.0 - rc / d) / (d * rc)
        if near > 0 and not gauss_newton:
            t = np.where(on[c], t, 0.0)  # a pair not yet in contact carries no force
        a = (1.0 / (d * d) - t) / (rc * rc)
        K = np.zeros((self.pat.n_pairs, 2, 2))
        kxy = a * cx * cy
        K[slot, 0, 0] = a * cx * cx + t
        K[slot, 0, 1] = kxy
        K[slot, 1, 0] = kxy
        K[slot, 1, 1] = a * cy * cy + t
        return self.pat.assemble(K)

    def _factor(self, H, mu):
        try:
            self.lin.factorize(H, self.key, mu)
            self.stats["factorizations"] += 1
            return True
        except NotPositiveDefinite:
            self.stats["failed_factorizations"] += 1
            return False

    def minimize(self, pos, ftol, maxiter=100, near_below=0.0):
        """Returns ``(pos, E, max|F|, iterations, converged)``.

        Steps taken at ``max|F| <= near_below`` (the end game) use the Hessian with the pairs
        within ``REG_NEAR_GAP * max|F|`` of contact (:meth:`hessian`, ``near``).
        """
        s = self.disks
        n = s.n
        pos = pos.copy()
        E, F, geo = s.energy_forces(pos)
        fm = _fmax(F)
        it = 0
        fbest, since = fm, 0  # the smallest max|F| so far, and the steps since it last halved
        while fm > ftol and it < maxiter:
            it += 1
            mu = mu0 = max(self.floor, fm, self.mu_tr)
            near = REG_NEAR_GAP * fm if fm <= near_below else 0.0
            self.stats["end_game_steps"] += near > 0
            H = self.hessian(geo, near=near)
            factored = self._factor(H, mu)
            stalled = since >= REG_STALL
            for _ in range(self.escalations if not factored and stalled else 0):
                mu *= 10.0  # Levenberg-Marquardt: a larger shift of the true Hessian
                self.stats["shift_escalations"] += 1
                if self._factor(H, mu):
                    factored = True
                    break
            if not factored:
                mu = mu0
                self.stats["gauss_newton_steps"] += 1
                if not self._factor(self.hessian(geo, gauss_newton=True, near=near), mu):
                    break
            p = self.lin.solve(F.ravel()).reshape(n, 2)
            slope = -float(np.sum(F * p))
            longest = math.sqrt(float(np.max(p[:, 0] ** 2 + p[:, 1] ** 2)))
            amax = min(1.0, self.max_step / longest) if longest > 0 else 1.0
            xi = np.where(geo[3], 1.0 - geo[2] / s.dij, 0.0)
            noise = 8 * _EPS * float(np.sum(np.abs(xi))) + 64 * _EPS * abs(E)
            f2 = float(np.sum(F * F))
            trials = []

            def evaluate(alpha):
                tp = pos + alpha * p
                Et, Ft, gt = s.energy_forces(tp)
                self.stats["force_evaluations"] += 1
                trials.append((alpha, Et, Ft, gt, tp, float(np.sum(Ft * Ft))))
                return -float(np.sum(Ft * p))

            a_lo, d_lo, a_hi = 0.0, slope, amax
            d_hi = evaluate(a_hi)
            d_cur = d_hi
            for _ in range(6):
                if abs(d_cur) <= 0.2 * abs(slope) or d_hi <= 0:
                    break
                a_new = a_lo - d_lo * (a_hi - a_lo) / (d_hi - d_lo)
                a_new = min(max(a_new, a_lo + 0.02 * (a_hi - a_lo)), a_hi - 0.02 * (a_hi - a_lo))
                d_cur = evaluate(a_new)
                if d_cur > 0:
                    a_hi, d_hi = a_new, d_cur
                else:
                    a_lo, d_lo = a_new, d_cur
            best = None
            for tr in trials:
                if tr[1] <= E + 1e-4 * tr[0] * slope and E - tr[1] > noise and (best is None or tr[1] < best[1]):
                    best = tr
            if best is None:
                for tr in trials:
                    if tr[1] - E <= noise and tr[5] < f2 and (best is None or tr[5] < best[5]):
                        best = tr
            alpha = min(tr[0] for tr in trials)
            for _ in range(20 if best is None else 0):
                alpha *= 0.5
                evaluate(alpha)
                tr = trials[-1]
                if tr[1] <= E + 1e-4 * alpha * slope or (tr[1] - E <= noise and tr[5] < f2):
                    best = tr
                    break
            if best is None:
                break
            alpha, E, F, geo, pos = best[0], best[1], best[2], best[3], best[4]
            fm = _fmax(F)
            if fm <= 0.5 * fbest:
                fbest, since = fm, 0
            else:
                since += 1
            if alpha < 0.1 * amax:
                self.mu_tr = max(10.0 * mu, 1e-12)
            elif alpha >= 0.5 * amax:
                self.mu_tr *= 0.1
        self.stats["iterations"] += it
        return pos, E, fm, it, bool(fm <= ftol)


def _staged_trial(unit, phi, diam, ftol, e_exp, opts, bilateral=None, quench=False, resume_pos=None):
    """One trial of the large-N path; same result dict as :func:`_minimise`.

    ``resume_pos``: continue the Newton minimisation of an unfinished trial at the same ``phi``
    from these positions (no predictor, no L-BFGS).
    """
    t0 = time.perf_counter()
    n = len(diam)
    L = box_length(diam, phi)
    box = Box([L, L], [True, True])
    disks = _Disks(diam, L)
    rn = _RegNewton(disks, opts["shift_floor"])
    pos = unit * L if resume_pos is None else np.array(resume_pos, dtype=np.float64)
    out = {"phi": phi, "L": L, "box": box, "lbfgs_iterations": 0, "newton_iterations": 0,
           "polish_iterations": 0, "predictor_iterations": 0, "stable": False}
    if resume_pos is not None:
        return _staged_newton(out, rn, disks, pos, ftol, ftol, opts, t0, final=True)
    if bilateral is not None and len(bilateral):
        # predictor: the contacts of the last jammed state as two-sided springs
        disks.bilateral = bilateral
        pos, _, _, its, _ = rn.minimize(pos, 1e-6 * math.sqrt(2.0 * e_exp), opts["predictor_maxiter"])
        out["predictor_iterations"] = its
        disks.bilateral, disks._bil = None, None
    f_l = opts["lbfgs_quench"] if quench else max(1e-3 * math.sqrt(2.0 * e_exp), 1e-12)
    pos, E, fm, its = _lbfgs(disks, pos, f_l, opts["lbfgs_maxiter"])
    out["lbfgs_iterations"] = its
    e = E / n
    if e < opts["e_zero"]:  # unjammed: no Newton
        out["stats"] = dict(rn.stats)
        _finish_trial(out, box.wrap(pos), diam, box, L, opts, ftol, t0)
        return out
    final = e <= opts["e_final"]
    tol = ftol if final else max(ftol, 1e-6 * math.sqrt(2.0 * e))
    return _staged_newton(out, rn, disks, pos, tol, ftol, opts, t0, final)


def _staged_newton(out, rn, disks, pos, tol, ftol, opts, t0, final):
    """Steps (3)-(4) of a staged trial: regularised Newton to ``tol``, then the polish to ``ftol``
    (near the window, ``final``, or when Newton converged)."""
    box, L, diam = out["box"], out["L"], disks.diam
    stable = False
    pos, E, fm, its, conv = rn.minimize(pos, tol, opts["newton_maxiter"], near_below=REG_NEAR_FROM * ftol)
    out["newton_iterations"] = its
    if final or conv:
        net = Network(box.wrap(pos), diam, np.zeros((0, 2), np.int64), box)
        net, E, fm, stable, its = polish(net, ftol, opts["shift_floor"])
        out["polish_iterations"] = its
        out["positive_definite"] = stable  # the pinned contact Hessian: index 0
        pos = net.pos
        stable = stable and (fm <= tol)
    out["stable"] = stable
    out["stats"] = dict(rn.stats)
    _finish_trial(out, box.wrap(pos), diam, box, L, opts, ftol, t0)
    return out


STAGED_STEP_RATIO = math.sqrt(10.0)  # staged path: largest reduction of phi - phi_J per trial (E/N: 10x)
STAGED_CONTINUATIONS = 2  # staged path: Newton rounds added at one phi to an unfinished trial in the window
STAGED_RESTART_DPHI = 0.005  # staged path: compression of an unjammed state to start again from (legacy: dphi)
STAGED_REAIM_INDEFINITE = False  # experiment: re-aim, not continue, an indefinite in-window trial in the end game


def _continue_in_window(res, continued) -> bool:
    """Whether an unfinished in-window trial is continued at its phi (else the run re-aims).

    Up to ``STAGED_CONTINUATIONS`` rounds.  With ``STAGED_REAIM_INDEFINITE``, a trial in the end
    game (``max|F| <= REG_NEAR_FROM ftol``) whose polish found the pinned contact Hessian not
    positive definite is re-aimed instead: such states (index >= 1) were followed by a certified
    trial more often after a re-aim than after a continuation (``validation/packing_large_n.md``,
    thirtieth session).
    A trial farther from its minimum is continued whatever its Hessian, as without the flag."""
    if continued >= STAGED_CONTINUATIONS:
        return False
    if not STAGED_REAIM_INDEFINITE or res["max_force"] > REG_NEAR_FROM * res["ftol"]:
        return True
    return res.get("positive_definite", True)


def _continued(record) -> int:
    """How many continuation rounds led to a checkpointed trial (0 for a record without the entry,
    as written before it was recorded: such a resume may add up to ``STAGED_CONTINUATIONS`` rounds)."""
    v = np.asarray(record.get("continued", 0))
    if v.shape != () or v.dtype.kind not in "iu":  # not a bool, a float or a string
        raise InputError(f"resume: 'continued' must be an integer, got {v.tolist()!r}")
    k = int(v)
    if not 0 <= k <= STAGED_CONTINUATIONS:
        raise InputError(f"resume: 'continued' must be in [0, {STAGED_CONTINUATIONS}], got {k}")
    return k


def _resumed_trial(record, diam, ftol) -> dict:
    """The trial record of a checkpointed state (``unit``, ``phi``, ``kind``), for ``resume=``."""
    n = len(diam)
    try:
        unit = np.array(record["unit"], dtype=np.float64)
        phi = float(record["phi"])
        kind = str(record["kind"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"resume needs a trial with 'unit', 'phi' and 'kind' ({exc})") from None
    if unit.shape != (n, 2) or not np.all(np.isfinite(unit)):
        raise InputError(f"resume: 'unit' must be finite with shape ({n}, 2), got {unit.shape}")
    if not 0 < phi < 0.9069:
        raise InputError(f"resume: need 0 < phi < 0.907, got {phi}")
    if kind not in ("jammed", "converged", "unstable"):
        raise InputError(f"resume: cannot continue from a trial of kind {kind!r}")
    L = box_length(diam, phi)
    box = Box([L, L], [True, True])
    pos = unit * L
    if "pos" in record:  # the trial's own positions: the run then continues bit for bit
        pos = np.array(record["pos"], dtype=np.float64)
        if pos.shape != (n, 2) or not np.all(np.abs(box.minimum_image(pos - unit * L)) <= 1e-9 * L):
            raise InputError("resume: 'pos' and 'unit' * L disagree (a record of another box?)")
    tol = default_ftol(L) if ftol is None else float(ftol)
    out = {"phi": phi, "L": L, "box": box, "lbfgs_iterations": 0, "newton_iterations": 0,
           "polish_iterations": 0, "predictor_iterations": 0, "stable": kind != "unstable",
           "stats": {"factorizations": 0}, "ftol": tol, "resumed": True,
           "continued": _continued(record)}
    _finish_trial(out, box.wrap(pos), diam, box, L, {"e_zero": 0.0}, tol, time.perf_counter())
    out["kind"] = kind if not (kind == "jammed" and out["max_force"] > tol) else "converged"
    return out


def _jammed_packing_staged(n, rng, diam, phi_quench, e_low, e_high, max_minimizations, ftol,
                           progress, shift_floor, max_ratio, t0, start=None):
    unit = rng.random((n, 2)) if start is None else start["unit"]
    # geometric decompression: at most STAGED_STEP_RATIO in phi - phi_J (10x in E/N) per trial
    max_ratio = min(float(max_ratio), STAGED_STEP_RATIO)
    opts = {"lbfgs_quench": 1e-8, "lbfgs_maxiter": 60000, "e_zero": 1e-4 * e_low,
            "e_final": 10.0 * e_high, "newton_maxiter": 150, "predictor_maxiter": 20,
            "shift_floor": float(shift_floor)}
    e_aim = math.sqrt(e_low * e_high)
    trials, base, lo, result = [], None, 0.0, None
    phi, e_exp, bil, quench = float(phi_quench if start is None else start["phi"]), None, None, start is None
    # positions of an in-window trial to go on minimising, and how often that was done at this phi
    # (a resumed trial brings its own count: the run then goes on as it would have)
    cont, continued = None, 0 if start is None else start["continued"]
    held = None  # the last jammed reference before a restart
    with single_threaded():
        while len(trials) < max_minimizations:
            if start is not None:
                res, start = start, None  # the resumed trial stands for the first one
            else:
                tol = default_ftol(box_length(diam, phi)) if ftol is None else float(ftol)
                res = _staged_trial(unit, phi, diam, tol, e_aim if e_exp is None else e_exp, opts, bil, quench,
                                    resume_pos=cont)
                res["ftol"] = tol
                res["continued"] = continued
            trials.append(res)
            if progress is not None:
                progress(len(trials), res)
            e = res["energy_per_disk"]
            if res["kind"] == "unjammed":
                if quench and held is None:
                    raise InputError("the quench did not jam: raise phi_quench")
                if quench:
                    break  # a restart (below) did not jam: the run ends with the state it left
                cont = None
                lo = max(lo, phi)
                if lo >= base["phi"]:
                    # a *compression* of the last state unjammed: that state is no jammed reference
                    # (the midpoint rule would repeat the same deterministic trial until
                    # max_minimizations, seen: 29 times); its basin unjams: start again from the
                    # unjammed positions, compressed by STAGED_RESTART_DPHI, as from the quench
                    phi, unit, e_exp, bil, quench = phi + STAGED_RESTART_DPHI, res["unit"], None, None, True
                    held, base, lo, continued = base, None, 0.0, 0
                    continue
                if base["kind"] == "unstable" and base["continued"] < STAGED_CONTINUATIONS:
                    # the decompression of an unfinished state unjammed: that state is no bracket
                    # yet (midpoints towards it kept unjamming); go on with Newton at its phi
                    cont, continued, phi = base["pos"], base["continued"] + 1, base["phi"]
                    continue
                phi, unit, e_exp = lo + 0.5 * (base["phi"] - lo), base["unit"], e_aim
                bil = base["contacts"]
                continue
            quench = False
            res["contacts"] = _Disks(diam, res["L"]).contact_keys(res["pos"])
            base = res
            if e_low <= e <= e_high and res["kind"] == "jammed":
                result = res
                break
            cont = None
            if e_low <= e <= e_high and _continue_in_window(res, continued):
                # in the window but not a certified minimum at ftol: go on with Newton at this phi
                # (a new trial from this unfinished state would start over with L-BFGS)
                cont, continued = res["pos"], continued + 1
                continue
            continued = 0
            new, e_exp = _next_trial(phi, e, n, res["virial"], e_aim, max_ratio, lo)
            phi, unit, bil = new, res["unit"], res["contacts"]
    summary = [{k: t[k] for k in _TRIAL_KEYS + ("predictor_iterations", "continued")}
               | {"factorizations": t["stats"]["factorizations"]} for t in trials]
    return _make_packing(result or base or held, diam, summary, e_low, e_high, t0, "phi_quench")
