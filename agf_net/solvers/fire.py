"""FIRE, the fast inertial relaxation engine, as a reference minimiser.

Two variants:

``variant="2.0"`` (default)
    FIRE 2.0 of Guénolé et al., Comput. Mater. Sci. 173, 109584 (2020),
    Algorithm 2, as implemented in LAMMPS ``min_style fire``: semi-implicit Euler
    integration with the velocity mixing ``v <- (1 - alpha) v + alpha |v| F/|F|``
    applied to the updated velocity (``|v|`` and ``F`` from the start of the step);
    an *initial delay* (no decrease of ``dt`` and no reset of ``alpha`` during the
    first ``n_delay`` steps); on an uphill step (``P = F . v <= 0``) the
    *backstep* ``x <- x - dt v / 2`` and ``v <- 0``; a floor ``dt_min`` on the
    time step; and a halt after ``max_uphill`` consecutive uphill steps.
    Defaults as in the paper and LAMMPS: ``n_delay=20``, ``f_inc=1.1``,
    ``f_dec=0.5``, ``alpha_start=0.25``, ``f_alpha=0.99``, ``dt_max=10 dt``,
    ``dt_min=0.02 dt``, ``max_uphill=2000``.

``variant="1.0"``
    The original FIRE of Bitzek et al., Phys. Rev. Lett. 97, 170201 (2006):
    the mixing is applied to the current velocity before the MD step; on
    ``P <= 0`` the time step is multiplied by ``f_dec``, ``alpha`` is reset and
    ``v <- 0`` (no backstep, no initial delay, no ``dt_min``, no halt; the
    first step, taken from rest, does not count as uphill).
    Defaults ``n_delay`` (Bitzek's ``N_min``) = 5, ``alpha_start=0.1``.
    The MD integrator is the semi-implicit Euler one too (Bitzek et al. leave it
    open; Guénolé et al. show it is the better choice).

Both limit the largest displacement of any disk in one step to ``max_step``
(small-disk diameters; LAMMPS' ``dmax``) by shortening that step.

Masses are 1 unless ``masses`` is given; they change the path, not the
minimum.  Convergence is ``max_i |F_i| <= ftol``
(:func:`agf_net.mechanics.max_force`), checked after every step.

The default ``dt = 0.1`` is a safe MD step for these networks
(``omega_max <~ 3-5`` in units of sqrt(eps/m)/d, see :mod:`agf_net.solvers.md`).
"""
from __future__ import annotations

import time

import numpy as np

from .. import mechanics as mech
from ..errors import InputError
from ..network import Network
from .md import PROGRESS_EVERY, check_masses
from . import checks
from .result import MinimizeResult, step_count

RUNAWAY = 1e12  # a step taking a disk beyond this many box lengths (or its start) ends the run

_DEFAULTS = {"2.0": {"n_delay": 20, "alpha_start": 0.25},
             "1.0": {"n_delay": 5, "alpha_start": 0.1}}


class FIRESolver:
    """FIRE / FIRE 2.0 minimiser.

    Parameters
    ----------
    ftol : float
        Convergence when ``max_i |F_i| <= ftol``.
    variant : {"2.0", "1.0"}
    dt : float
        Initial time step (``dt_MD``).
    dt_max, dt_min : float or None
        Bounds on the time step; default ``10 dt`` and ``0.02 dt`` (``dt_min`` is used by 2.0 only).
    n_delay : int or None
        Steps with ``P > 0`` before ``dt`` may grow (Bitzek's ``N_min``; ``n_min=`` is an
        alias); default 20 for 2.0, 5 for 1.0.
    f_inc, f_dec, alpha_start, f_alpha : float
        Growth / shrink factors of ``dt``, initial mixing and its decay; ``alpha_start``
        defaults to 0.25 (2.0) or 0.1 (1.0).
    maxsteps : int
    initial_delay, backstep : bool
        FIRE 2.0 options (ignored by 1.0).
    max_uphill : int
        FIRE 2.0: halt after this many consecutive steps with ``P <= 0`` (0: never).
    max_step : float
        Largest displacement of a disk in one step.
    masses : (N,) array or None
    skin : float
        Verlet skin of the candidate pair list.
    """

    method = "fire"
    reports_progress = True  # takes a progress(step, max_force) observer

    def __init__(self, ftol: float = 1e-12, variant: str = "2.0", dt: float = 0.1,
                 dt_max: float | None = None, dt_min: float | None = None,
                 n_delay: int | None = None, f_inc: float = 1.1, f_dec: float = 0.5,
                 alpha_start: float | None = None, f_alpha: float = 0.99, maxsteps: int = 100000,
                 initial_delay: bool = True, backstep: bool = True, max_uphill: int = 2000,
                 max_step: float = 0.1, masses=None, skin: float = 0.3, n_min: int | None = None,
                 certify: bool = True, progress=None, maxiter: int | None = None):
        if maxiter is not None:  # the name the other methods use for their step cap
            maxsteps = maxiter
        self.progress = progress  # observer: progress(step, max_force) every PROGRESS_EVERY steps
        variant = str(variant)
        if variant not in _DEFAULTS:
            raise InputError(f"FIRE variant must be '2.0' or '1.0', got {variant!r}")
        if n_min is not None:
            n_delay = n_min
        d = _DEFAULTS[variant]
        self.variant = variant
        self.ftol = float(ftol)
        self.dt = float(dt)
        self.dt_max = 10.0 * self.dt if dt_max is None else float(dt_max)
        self.dt_min = 0.02 * self.dt if dt_min is None else float(dt_min)
        self.n_delay = d["n_delay"] if n_delay is None else int(n_delay)
        self.f_inc = float(f_inc)
        self.f_dec = float(f_dec)
        self.alpha_start = d["alpha_start"] if alpha_start is None else float(alpha_start)
        self.f_alpha = float(f_alpha)
        self.maxsteps = step_count(maxsteps, "maxsteps" if maxiter is None else "maxiter", 100000)
        self.initial_delay = bool(initial_delay)
        self.backstep = bool(backstep)
        self.max_uphill = int(max_uphill)
        self.max_step = float(max_step)
        self.masses = None if masses is None else np.asarray(masses, dtype=np.float64)
        self.skin = float(skin)
        self.certify = bool(certify)
        if not (self.dt > 0 and self.dt_max >= self.dt and 0 <= self.dt_min <= self.dt):
            raise InputError(f"need 0 <= dt_min <= dt <= dt_max with dt > 0 "
                             f"(got {self.dt_min}, {self.dt}, {self.dt_max})")
        if not (self.f_inc >= 1.0 and 0 < self.f_dec < 1.0 and 0 < self.f_alpha <= 1.0
                and 0 <= self.alpha_start < 1.0):
            raise InputError("need f_inc >= 1, 0 < f_dec < 1, 0 < f_alpha <= 1, 0 <= alpha_start < 1")
        if not self.max_step > 0 or self.maxsteps < 0 or self.n_delay < 0:
            raise InputError("need max_step > 0, maxsteps >= 0, n_delay >= 0")

    def minimize(self, net: Network) -> MinimizeResult:
        t0 = time.perf_counter()
        n = net.n
        inv_m = np.ones((n, 1)) if self.masses is None else (1.0 / check_masses(self.masses, n))[:, None]
        v2 = self.variant == "2.0"
        plist = mech.PairList(net, skin=self.skin)
        pos = net.pos.copy()
        scale = max(float(np.max(net.box.lengths)), float(np.max(np.abs(pos))))
        v = np.zeros((n, 2))
        E, F = mech.energy_forces(pos, net, plist)
        E_start = E
        fmax = mech.max_force(F)
        history = [fmax]
        dt = self.dt
        dtv = dt  # the step of the last move (dt, or less where the displacement cap applied)
        alpha = self.alpha_start
        last_negative = 0
        uphill = 0
        stats = {"uphill_steps": 0, "capped_steps": 0, "pair_list_rebuilds": 0}
        message = ""
        step = 0
        with np.errstate(over="ignore", invalid="ignore"):
            while not fmax <= self.ftol:  # also entered (and stopped) for NaN
                if not np.isfinite(fmax) or not np.isfinite(E):
                    message = "non-finite energy or forces"
                    break
                if step >= self.maxsteps:
                    message = f"no convergence in {self.maxsteps} FIRE steps (max|F| = {fmax:.3e})"
                    break
                step += 1
                P = float(np.sum(F * v))
                mix = None
                if P > 0.0:
                    uphill = 0
                    fnorm = float(np.sqrt(np.sum(F * F)))
                    vnorm = float(np.sqrt(np.sum(v * v)))
                    mix = (1.0 - alpha, alpha * vnorm / fnorm if fnorm > 0 else 0.0)
                    if not v2:  # FIRE 1.0: mix the current velocity before the MD step
                        v = mix[0] * v + mix[1] * F
                        mix = None
                    if step - last_negative > self.n_delay:
                        dt = min(dt * self.f_inc, self.dt_max)
                        alpha *= self.f_alpha
                else:
                    last_negative = step
                    stats["uphill_steps"] += 1
                    if v2:
                        if not (self.initial_delay and step < self.n_delay):
                            alpha = self.alpha_start
                            if dt * self.f_dec >= self.dt_min:
                                dt *= self.f_dec
                        uphill += 1
                        if self.max_uphill > 0 and uphill > self.max_uphill:
                            message = (f"stopped: P = F.v <= 0 for more than {self.max_uphill} "
                                       f"consecutive steps (max|F| = {fmax:.3e})")
                            break
                        if self.backstep and np.any(v):
                            # half of the last step taken, as LAMMPS's min_fire (x -= 0.5 dtv v):
                            # its dtv may be capped below dt (with dt, shrunk or not, a capped
                            # step's backstep reached 2.6 max_step: a helper's and our find)
                            pos = pos - 0.5 * dtv * v
                            if plist.update(pos):
                                stats["pair_list_rebuilds"] += 1
                            E, F = mech.energy_forces(pos, net, plist)
                    elif np.any(v):  # FIRE 1.0; at rest (the first step) there is nothing to freeze
                        dt *= self.f_dec
                        alpha = self.alpha_start
                    v = np.zeros_like(v)
                # step length limited so that no disk moves more than max_step
                vtrial = v + dt * F * inv_m
                if mix is not None:
                    vtrial = mix[0] * vtrial + mix[1] * F
                vmax = float(np.sqrt(np.max(np.einsum("ij,ij->i", vtrial, vtrial))))
                dtv = dt
                if vmax * dt > self.max_step:
                    stats["capped_steps"] += 1
                    dtv = self.max_step / vmax
                    vtrial = v + dtv * F * inv_m
                    if mix is not None:
                        vtrial = mix[0] * vtrial + mix[1] * F
                    # the recomputed (mixed) velocity can be longer again: cap its step too
                    vmax = float(np.sqrt(np.max(np.einsum("ij,ij->i", vtrial, vtrial))))
                    if vmax * dtv > self.max_step:
                        dtv = self.max_step / vmax
                v = vtrial
                trial = pos + dtv * v
                if not (np.all(np.isfinite(trial)) and float(np.max(np.abs(trial))) < RUNAWAY * scale):
                    message = "non-finite positions" if not np.all(np.isfinite(trial)) else "runaway positions"
                    break
                pos = trial
                if plist.update(pos):
                    stats["pair_list_rebuilds"] += 1
                E, F = mech.energy_forces(pos, net, plist)
                fmax = mech.max_force(F)
                history.append(fmax)
                if self.progress is not None and step % PROGRESS_EVERY == 0:
                    self.progress(step, fmax)
        converged = bool(np.isfinite(fmax) and fmax <= self.ftol)
        if converged:
            message = "converged" if step else "already at equilibrium"
        stats.update(steps=step, seconds=time.perf_counter() - t0, final_dt=dt, variant=self.variant)
        if message in ("non-finite positions", "runaway positions"):
            # the last accepted state (finite, its E and F evaluated): never a broken network
            message += f" after {step} steps (stopped at the last finite state)"
        res = MinimizeResult(net.with_positions(pos), float(E), float(fmax), step, converged,
                             message, history, self.method, stats)
        if not checks.ended_uphill(res, E_start) and self.certify:  # also a stationary start
            checks.certify_minimum(res)
        return res
