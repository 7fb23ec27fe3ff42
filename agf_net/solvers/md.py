"""Damped molecular dynamics: the paper's equilibration (Appendix C.2), as a reference minimiser.

Equations of motion
-------------------
``m_i a_i = F_i + sum_j F^R_ij`` with ``F_i = -dE/dx_i`` from
:func:`agf_net.mechanics.energy_forces` (pairs and tethers) and the pairwise
dissipative (resistance) force of Eq. (C.5)

    F^R_ij = -b (v_ij . n_ij) n_ij,      v_ij = v_i - v_j,

acting on every bonded pair and on every overlapping non-bonded pair
(``r_ij < d_ij``), i.e. exactly the pairs that carry a conservative force.  It
obeys Newton's third law, so the total momentum ``sum_i m_i v_i`` stays zero
(runs start from rest) when there are no tethers.

Tethers are conservative only (as in the authors' 2021 program).  Pair damping
cannot damp a rigid translation, so the collective oscillation of a tethered
network against its tethers (frequency ``~ sqrt(sum k_tether / sum m)``) is
damped only through the network's deformation, and MD then converges to a
tight ``ftol`` very slowly (10^5-10^6 steps for a 64-disk network).  The
optional ``tether_damping`` adds a drag ``-c v_i`` on tethered disks, which
damps that mode without changing the equilibrium.

Units and masses
----------------
Small-disk diameter, small-disk mass and eps are the units; ``b = 0.5`` is the
paper's damping.  Masses are ``m_i = (d_i0 / d_small)^2``, from the *initial*
diameters (1 and 1.1^2 = 1.21 for the paper's species) and are **not** changed
by constriction.  With ``masses=None`` they are computed from the diameters of
the network passed to :meth:`DampedMDSolver.minimize`, which is right only
before any disk is constricted: a constriction run must pass the initial
masses explicitly (the protocol does).  Masses and damping change only the
path and the speed, not the equilibrium reached.

Integrator
----------
Velocity Verlet.  The dissipative force depends on the velocity, which makes
the exact scheme implicit; the standard explicit variant is used, in which each
half-kick evaluates the dissipative force at the velocities current at its
start::

    v(t+h/2) = v(t)     + h/(2m) [F(x(t))   + F^R(x(t),   v(t))]
    x(t+h)   = x(t)     + h v(t+h/2)
    v(t+h)   = v(t+h/2) + h/(2m) [F(x(t+h)) + F^R(x(t+h), v(t+h/2))]

(one conservative force evaluation and two cheap dissipative ones per step;
the pair geometry of the second is reused by the next step's first half-kick).
The authors' 2021 Fortran program uses another explicit variant (both
accelerations with the dissipative force at ``v(t)``); the variant here has the
larger stability region when damping is strong.  The fixed point, where
``v = 0`` and ``F = 0``, is the same.

Stability limit
---------------
For a normal mode of angular frequency ``omega`` and damping rate ``gamma``
(``x'' = -omega^2 x - gamma x'``) the scheme's amplification matrix is stable
for ``h omega < 2`` without damping, ``h omega < 1.82`` for any damping up to
``gamma ~ 2 omega``, and ``h gamma < 4`` for stronger damping.  Here
``omega_max^2 = lambda_max(M^-1 H)`` (``H`` the Hessian), which is below
``~9 k_max / m_min`` with ``k_ij = eps / d_ij^2``: ``omega_max`` is about 2.5-3
for the paper's networks and grows when constricted disks touch (``k = 2.8``
for two disks at 0.6 d); ``gamma_max ~ b lambda_max(M^-1 L)`` with ``L`` the
contact Laplacian of the ``n n^T`` blocks (``<~ 9 b / m_min``).  So
``h <~ 0.5`` is stable for ``b = 0.5``; the default ``h = 0.01`` is the value of the
authors' 2021 program (the paper gives none) and far inside the limit.
A step beyond the limit is detected and reported as ``converged=False`` with an
"unstable integration" message, the last checked (finite) state being returned:
the potential energy after every step and the total energy ``E + K`` at every
check must stay below twice the lowest total energy seen at a check (plus
1e-12 of the initial energy).  A dissipative system never gains energy, and for
harmonic modes velocity Verlet's on-step energy stays within a factor
``1 / (1 - (h omega / 2)^2)`` of its non-increasing shadow energy, so the guard
cannot fire for ``h omega_max <= sqrt(2)`` in the harmonic regime; beyond the limit the energy grows
(or saturates in a noisy state several times above its low point) and the
guard fires within a few hundred steps.  Just beyond the limit the unstable
mode can saturate with the energy below the guard; such a run ends at
``maxsteps``, and is then labelled ``"unstable"`` when ``dt * omega_max``
(:func:`omega_max`, Lanczos on the mass-weighted Hessian, the larger of the
first and the last state's) exceeds :func:`stability_limit`.  A step below the limit that never converges
is reported by ``maxsteps``.

Stopping rules
--------------
``stop_rule="force"`` (default): stop when ``max_i |F_i| <= ftol`` (conservative
forces, :func:`agf_net.mechanics.max_force`, evaluated every ``check_every``
steps), the one convergence measure of agf-net.

``stop_rule="energy_change"``: the rule of the authors' 2021 Fortran program,
stop when the pair energy (tethers excluded) changed by at most
``energy_rtol`` relative to its current value over the last ``window`` steps
(compared at multiples of ``window``; as in that program, whose reference
energy starts at 0, the first comparison is at ``2 window``).  The force test is still applied and
stops the run too if it is met first.  ``converged`` is always
``max_i |F_i| <= ftol`` at the final state, and ``message`` says which rule
stopped the run: an energy-change stop generally leaves ``converged=False``
(the 2021 program's states have ``max|F|`` of 1e-3 to 6e-3).
"""
from __future__ import annotations

import time

import numpy as np

from .. import mechanics as mech
from ..errors import InputError
from ..network import Network
from . import checks
from .result import MinimizeResult, step_count

STOP_RULES = ("force", "energy_change")
_AXES = np.array([0, 1])
ENERGY_GUARD = 2.0  # instability: total energy above this multiple of the lowest one seen


def default_masses(diam: np.ndarray) -> np.ndarray:
    """``(d_i / d_min)^2`` rounded to 10 decimals (so the paper's species get exactly 1 and 1.21).

    Only correct for *initial* (unconstricted) diameters; see the module notes.

    Examples
    --------
    >>> default_masses(np.array([1.0, 1.1, 1.0])).tolist()
    [1.0, 1.21, 1.0]
    """
    diam = np.asarray(diam, dtype=np.float64)
    return np.round((diam / diam.min()) ** 2, 10)


def check_masses(masses, n: int) -> np.ndarray:
    m = np.asarray(masses, dtype=np.float64)
    if m.shape != (n,):
        raise InputError(f"masses must have shape ({n},), got {m.shape}")
    if not np.all(np.isfinite(m)) or np.any(m <= 0):
        raise InputError("masses must be finite and positive")
    return m


class PairDamping:
    """Dissipative pair forces ``F^R_ij = -b (v_ij . n_ij) n_ij`` on the interacting pairs.

    :meth:`set_geometry` stores the unit vectors of the pairs that carry a force
    (bonded, or non-bonded with ``r < d_ij``) at one configuration; :meth:`forces`
    then maps any velocity field to the dissipative forces (N, 2).  ``drag`` (N,)
    adds an optional absolute drag ``-drag_i v_i`` (used for tethered disks).
    """

    def __init__(self, b: float, drag: np.ndarray | None = None):
        self.b = float(b)
        self.drag = None if drag is None or not np.any(drag) else np.asarray(drag, dtype=np.float64)[:, None]
        self.ii = self.jj = self.nvec = self._dof = None
        self.n = 0

    def set_geometry(self, pos, net: Network, plist: mech.PairList) -> None:
        dr, r, _, on = mech._geometry(pos, net, plist)
        r = r[on]
        self.nvec = dr[on] / np.where(r > 0, r, 1.0)[:, None]
        self.ii = plist.i[on]
        self.jj = plist.j[on]
        self.n = net.n
        # flat dof indices (2*i + axis) of the force on i, then on j: one bincount per evaluation
        self._dof = np.concatenate([(2 * self.ii[:, None] + _AXES).ravel(),
                                    (2 * self.jj[:, None] + _AXES).ravel()])

    def forces(self, v: np.ndarray) -> np.ndarray:
        if self.b == 0.0 or self.ii.size == 0:
            out = np.zeros((self.n, 2))
        else:
            vij = v[self.ii] - v[self.jj]
            s = -self.b * np.einsum("ij,ij->i", vij, self.nvec)
            f = (s[:, None] * self.nvec).ravel()  # force on i; j gets -f
            out = np.bincount(self._dof, np.concatenate([f, -f]), minlength=2 * self.n).reshape(self.n, 2)
        if self.drag is not None:
            out -= self.drag * v
        return out


def dissipative_forces(pos, v, net: Network, plist: mech.PairList | None = None, b: float = 0.5):
    """Convenience: the dissipative forces (N, 2) at positions ``pos`` and velocities ``v``."""
    plist = mech.PairList(net) if plist is None else plist
    damp = PairDamping(b)
    damp.set_geometry(pos, net, plist)
    return damp.forces(np.asarray(v, dtype=np.float64))


def omega_max(net: Network, masses) -> float:
    """Largest normal-mode angular frequency ``sqrt(lambda_max(M^-1 H))`` at ``net``'s positions.

    Lanczos (``scipy.sparse.linalg.eigsh``) on the mass-weighted sparse Hessian; a few
    dozen sparse products.  The start vector is seeded random: a uniform one is a rigid
    translation at equal masses, which the Hessian maps to zero (ARPACK then stops with
    "starting vector is zero").  Where Lanczos still fails, a dense solve up to 4000
    unknowns, else Gershgorin's upper bound.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    H = mech.hessian(net)
    w = sp.diags(np.repeat(1.0 / np.sqrt(np.asarray(masses, dtype=np.float64)), 2))
    A = (w @ H @ w).tocsr()
    n = A.shape[0]
    lam = None
    if n > 2:
        v0 = np.random.default_rng(0).uniform(0.5, 1.5, n)  # deterministic, not a zero mode
        try:
            lam = float(spla.eigsh(A, k=1, which="LA", tol=1e-8, v0=v0, return_eigenvectors=False)[0])
        except (spla.ArpackError, spla.ArpackNoConvergence):
            lam = None
    if lam is None and n <= 4000:
        lam = float(np.linalg.eigvalsh(A.toarray()).max())
    elif lam is None:
        lam = float(np.max(np.asarray(abs(A).sum(axis=1)).ravel()))  # Gershgorin: an upper bound
    return float(np.sqrt(max(lam, 0.0)))


def stability_limit(damping: float) -> float:
    """Largest ``dt * omega_max`` of the damped velocity Verlet scheme (module notes): 2 without
    damping, 1.82 with it -- the smallest limit over the damping ratios ``gamma / omega`` of a
    mode (1.82 near 0.62; 2 at 0 and at 1, about 2.67 at 1.5: a helper's computation of the
    scheme's amplification matrix), so a run beyond it may still be stable."""
    return 2.0 if damping == 0 else 1.82


def _tether_energy(pos, net: Network) -> float:
    if not net.has_tethers:
        return 0.0
    u = mech._tether_disp(pos, net)
    return 0.5 * float(np.sum(net.tether_k * np.einsum("ij,ij->i", u, u)))


PROGRESS_EVERY = 1000  # steps between calls of a solver's progress observer


class DampedMDSolver:
    """Damped MD (velocity Verlet with pairwise normal damping) run until mechanical equilibrium.

    Parameters
    ----------
    ftol : float
        Convergence when ``max_i |F_i| <= ftol``.
    dt : float
        Time step (0.01, the authors' 2021 program's; see the module notes for the stability limit).
    damping : float
        Resistance constant ``b`` of Eq. (C.5) (paper: 0.5).  ``b=`` is accepted as an alias.
    maxsteps : int
        Largest number of MD steps.
    check_every : int
        Steps between evaluations of the stopping test (and of the energy check).
    masses : (N,) array or None
        Disk masses; ``None`` derives them from the current diameters
        (:func:`default_masses`), correct only for unconstricted networks.
    tether_damping : float
        Drag ``-c v_i`` on every tethered disk (default 0: the paper's and the 2021
        program's dynamics, where tethers are undamped; see the module notes).
    skin : float
        Verlet skin of the candidate pair list.
    stop_rule : {"force", "energy_change"}
    energy_rtol, window : float, int
        Parameters of ``stop_rule="energy_change"``.

    The result's ``iterations`` is the number of MD steps, its ``history`` holds
    ``max_i |F_i|`` at the start and at every check, and ``stats`` has ``steps``,
    ``seconds``, ``kinetic_energy`` (final; NaN after an instability),
    ``stopped_by`` (``"force"``, ``"energy_change"``, ``"maxsteps"`` or
    ``"unstable"``), ``pair_list_rebuilds`` and the parameters used.
    """

    method = "md"
    reports_progress = True  # takes a progress(step, max_force) observer

    def __init__(self, ftol: float = 1e-12, dt: float = 0.01, damping: float = 0.5,
                 maxsteps: int = 10**6, check_every: int = 10, masses=None, skin: float = 0.3,
                 stop_rule: str = "force", energy_rtol: float = 1e-3, window: int = 1000,
                 tether_damping: float = 0.0, b: float | None = None, certify: bool = True,
                 progress=None, maxiter: int | None = None):
        if b is not None:
            damping = b
        if maxiter is not None:  # the name the other methods use for their step cap
            maxsteps = maxiter
        self.progress = progress  # observer: progress(step, max_force) at the first force check past
        # every multiple of PROGRESS_EVERY steps
        self.ftol = float(ftol)
        self.certify = bool(certify)
        self.dt = float(dt)
        self.damping = float(damping)
        self.tether_damping = float(tether_damping)
        self.maxsteps = step_count(maxsteps, "maxsteps" if maxiter is None else "maxiter", 10**6)
        self.check_every = step_count(check_every, "check_every", 10)
        self.masses = None if masses is None else np.asarray(masses, dtype=np.float64)
        self.skin = float(skin)
        self.stop_rule = str(stop_rule)
        self.energy_rtol = float(energy_rtol)
        self.window = int(window)
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise InputError(f"dt must be positive, got {dt}")
        if not (np.isfinite(self.damping) and self.damping >= 0):
            raise InputError(f"damping must be >= 0, got {damping}")
        if not (np.isfinite(self.tether_damping) and self.tether_damping >= 0):
            raise InputError(f"tether_damping must be >= 0, got {tether_damping}")
        if self.maxsteps < 0 or self.check_every < 1 or self.window < 1:
            raise InputError("maxsteps must be >= 0, check_every and window >= 1")
        if self.stop_rule not in STOP_RULES:
            raise InputError(f"stop_rule must be one of {STOP_RULES}, got {stop_rule!r}")
        if not self.energy_rtol > 0:
            raise InputError(f"energy_rtol must be positive, got {energy_rtol}")

    def minimize(self, net: Network) -> MinimizeResult:
        t0 = time.perf_counter()
        n = net.n
        if self.masses is None:
            m, mass_source = default_masses(net.diam), "current diameters"
        else:
            m, mass_source = check_masses(self.masses, n), "given"
        inv_m = (1.0 / m)[:, None]
        h = self.dt
        hh = 0.5 * h
        plist = mech.PairList(net, skin=self.skin)
        drag = self.tether_damping * (net.tether_k > 0) if net.has_tethers else None
        damp = PairDamping(self.damping, drag)
        energy_rule = self.stop_rule == "energy_change"

        pos = net.pos.copy()
        v = np.zeros((n, 2))
        E, F = mech.energy_forces(pos, net, plist)
        E_start = E
        damp.set_geometry(pos, net, plist)
        fmax = mech.max_force(F)
        history = [fmax]
        E0 = E
        # energy guard: a dissipative system never gains energy; see "Stability limit" above
        e_floor = 1e-12 * abs(E0) + 1e-300
        e_low = E0  # lowest total energy seen at a check
        e_limit = ENERGY_GUARD * e_low + e_floor
        e_pair_ref = None  # as in the 2021 program, the first comparison is at 2 * window
        good = (pos.copy(), E, F.copy())  # last state that passed the energy check
        rebuilds = 0
        step = 0
        stopped_by = None
        message = ""
        kinetic = 0.0
        reported = 0  # multiples of PROGRESS_EVERY reported to the progress observer
        with np.errstate(over="ignore", invalid="ignore"):
            while fmax > self.ftol or not np.isfinite(fmax):
                if not np.isfinite(fmax):
                    stopped_by, message = "unstable", "non-finite forces"
                    break
                if step >= self.maxsteps:
                    stopped_by = "maxsteps"
                    fmax = mech.max_force(F)  # this state's, not the last check's (maxsteps % check_every)
                    message = f"no convergence in {self.maxsteps} MD steps (max|F| = {fmax:.3e})"
                    break
                step += 1
                v += hh * (F + damp.forces(v)) * inv_m
                pos = pos + h * v  # new array: mechanics caches geometry by array identity
                if not np.all(np.isfinite(pos)):
                    stopped_by, message = "unstable", self._unstable_msg("positions became non-finite")
                    break
                if plist.update(pos):
                    rebuilds += 1
                E, F = mech.energy_forces(pos, net, plist)
                damp.set_geometry(pos, net, plist)
                v += hh * (F + damp.forces(v)) * inv_m
                if not E <= e_limit:  # also catches NaN
                    stopped_by = "unstable"
                    message = self._unstable_msg(f"energy grew from {e_low:.6g} to {E:.6g}")
                    break
                if step % self.check_every == 0:
                    fmax = mech.max_force(F)
                    history.append(fmax)
                    if self.progress is not None and step // PROGRESS_EVERY > reported:
                        reported = step // PROGRESS_EVERY  # the first check past each multiple
                        self.progress(step, fmax)
                    kinetic = 0.5 * float(np.sum(m[:, None] * v * v))
                    if not E + kinetic <= e_limit:
                        stopped_by = "unstable"
                        message = self._unstable_msg(f"total energy grew from {e_low:.6g} to {E + kinetic:.6g}")
                        break
                    if E + kinetic < e_low:
                        e_low = E + kinetic
                        e_limit = ENERGY_GUARD * e_low + e_floor
                    good = (pos.copy(), E, F.copy())
                    if fmax <= self.ftol:
                        break
                if energy_rule and step % self.window == 0:
                    e_pair = E - _tether_energy(pos, net)
                    change = abs(e_pair - e_pair_ref) if e_pair_ref is not None else np.inf
                    if change <= self.energy_rtol * abs(e_pair):
                        fmax = mech.max_force(F)
                        stopped_by = "energy_change"
                        rel = change / abs(e_pair) if e_pair != 0 else 0.0
                        message = (f"stopped by the energy-change rule: pair energy changed by "
                                   f"{rel:.3e} (relative) <= {self.energy_rtol:g} over {self.window} steps; "
                                   f"max|F| = {fmax:.3e} "
                                   + ("<= ftol (force rule also met)" if fmax <= self.ftol
                                      else f"> ftol = {self.ftol:.1e} (force rule not met)"))
                        break
                    e_pair_ref = e_pair
        if stopped_by == "unstable":
            # report the last checked state (finite, energy not above the start), never the blown-up one
            pos, E, F = good
            kinetic = float("nan")
        else:
            kinetic = 0.5 * float(np.sum(m[:, None] * v * v))
        fmax = mech.max_force(F)
        omega = None
        if stopped_by == "maxsteps":
            # out of steps: was the step beyond the linear stability limit?  (an unstable mode that
            # saturates keeps the energy below the guard, so it would otherwise pass as a slow run)
            omega = max(omega_max(net, m), omega_max(net.with_positions(pos), m))  # start and end
            limit = stability_limit(self.damping)
            if h * omega > limit:
                stopped_by = "unstable"
                message = self._unstable_msg(
                    f"no convergence in {step} MD steps (max|F| = {fmax:.3e}) with dt * omega_max = "
                    f"{h * omega:.3f} above {limit:g}, the linear stability limit of the least stable "
                    f"damping ratio" + ("" if self.damping == 0 else
                                        " (a mode's own limit is 2 undamped and up to ~2.7 heavily damped: "
                                        "possibly only slow)"))
        converged = bool(np.isfinite(fmax) and fmax <= self.ftol and stopped_by != "unstable")
        if converged and stopped_by in (None, "maxsteps"):
            message = "converged" if step else "already at equilibrium"
            stopped_by = "force"
        if history[-1] != fmax:
            history.append(fmax)
        stats = {"steps": step, "seconds": time.perf_counter() - t0, "kinetic_energy": kinetic,
                 "stopped_by": stopped_by, "stop_rule": self.stop_rule, "dt": h,
                 "damping": self.damping, "mass_source": mass_source,
                 "pair_list_rebuilds": rebuilds}
        if omega is not None:
            stats["omega_max"] = omega
        res = MinimizeResult(net.with_positions(pos), float(E), float(fmax), step, converged,
                             message, history, self.method, stats)
        if not checks.ended_uphill(res, E_start) and self.certify:  # also a stationary start
            checks.certify_minimum(res)
        return res

    def _unstable_msg(self, what: str) -> str:
        return (f"unstable integration: {what} (dt = {self.dt:g} is probably beyond the "
                f"stability limit; see agf_net.solvers.md)")
