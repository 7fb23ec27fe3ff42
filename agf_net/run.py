"""The AGF constriction run (paper, Sec. III.F): equilibrate, stress, probability, constrict.

:func:`prepare` turns a scene into the initial equilibrated network;
:func:`run_protocol` performs the constriction loop and reports to observers
(snapshot writer, trajectory writer, progress bar); :func:`run_scene` does both
and writes a run directory.
"""
from __future__ import annotations

import contextlib
import math
import time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from . import mechanics as mech
from .blas import single_threaded
from .errors import ConvergenceError, InputError, TargetError
from .figures import population_extremes
from .network import ACTIVE, CONSTRICTED, INACTIVE, Network, constrict
from .protocol import constriction_probability, next_event
from .solvers import make_solver


@dataclass
class Event:
    step: int
    n: int
    particle: int
    stress: float
    stress_max: float


@dataclass
class Frame:
    """One equilibrium of the run, as observers see it."""

    n: int
    step: int
    network: Network
    stress: np.ndarray


@dataclass
class RunResult:
    scene: dict
    events: list
    snapshots: dict  # name (int) -> Frame
    final: Frame
    stop_reason: str
    steps: int
    idle_steps: int
    seconds: dict
    solver_stats: dict
    extremes: list = field(default_factory=list)  # per equilibrium: n, then min/max per population
    info: dict = field(default_factory=dict)
    frames: list = field(default_factory=list)  # every equilibrium, if kept

    def summary(self) -> dict:
        return {
            "stop_reason": self.stop_reason,
            "n": int(self.final.n),
            "n_target": int(self.scene["run"]["n_target"]),
            "steps": int(self.steps),
            "idle_steps": int(self.idle_steps),
            "events": len(self.events),
            "equilibria": int(self.solver_stats.get("equilibria", 0)),
            "seconds": float(self.seconds.get("total", math.nan)),
            "timing": {k: float(v) for k, v in self.seconds.items()},
            "approximate": bool(self.solver_stats.get("approximate", False)),  # states not exact
            "solver": self.solver_stats,
            "snapshots": sorted(int(k) for k in self.snapshots),
            **self.info,
        }


# ----------------------------------------------------------------------------
def _boundary(scene) -> tuple:
    return (True, True) if scene["network"]["boundary"] == "periodic-xy" else (True, False)


@contextlib.contextmanager
def packing_progress(scene: dict, show: bool = True):
    """A ``progress`` callback for :func:`initial_network`: a tqdm bar, one tick per packing trial.

    Yields None (no bar) when ``show`` is false or the scene reads its network from a file.
    """
    if not show or scene["packing"]["source"]:
        yield None
        return
    from tqdm import tqdm

    with tqdm(desc=f"packing N={scene['packing']['n']}", unit="trial", leave=False, disable=None) as bar:
        def tick(count, phi, e):
            bar.update(1)
            bar.set_postfix(phi=f"{phi:.6f}", E_per_N=f"{e:.1e}")
        yield tick


def _initial_order(net: Network) -> dict:
    """The hexatic order of the initial network's bonds, as ``initial_psi6_global`` /
    ``initial_psi6_local`` (:func:`agf_net.analysis.order.hexatic_order`): how crystalline the
    packing is, which the paper's 1:1.1 mixture does not rule out (README, The model)."""
    from .analysis.order import hexatic_order

    if net.n_bonds == 0:
        return {"initial_psi6_global": None, "initial_psi6_local": None}
    h = hexatic_order(net)
    return {"initial_psi6_global": h["psi6_global"], "initial_psi6_local": h["psi6_local"]}


def initial_network(scene: dict, progress=None) -> tuple[Network, dict]:
    """The bonded network before any relaxation, with states, and info about its making."""
    from .packing import jammed_packing

    pk = scene["packing"]
    t0 = time.perf_counter()
    if pk["source"]:
        from .sources import network_from_source

        net, info = network_from_source(scene, first_relaxation=pk["first_relaxation"])
    else:
        advise_large_packing(pk)
        packing = jammed_packing(pk["n"], np.random.default_rng(pk["seed"]), ratio=pk["size_ratio"],
                                 fraction_small=pk["fraction_small"], e_low=pk["energy_window"][0],
                                 e_high=pk["energy_window"][1], progress=progress)
        if not packing.converged:
            warn_unconverged_packing(packing)
        net = network_from_packing(packing, scene)
        info = {"phi": packing.phi, "packing_energy_per_disk": packing.energy_per_disk,
                "packing_minimizations": packing.minimizations, "packing_converged": packing.converged}
    info.update({"n_disks": net.n, "n_bonds": net.n_bonds,
                 "n_active_initial": int(np.sum(net.state == ACTIVE)),
                 **_initial_order(net), "seconds_packing": time.perf_counter() - t0})
    if info["n_active_initial"] == 0:
        raise InputError("the source network's 'state' has no active disk"
                         if info.get("state_from") == "source file" else "'activity.stripe' contains no disk")
    check_target(scene, net)
    return net, info


def check_target(scene: dict, net: Network) -> None:
    """:class:`~agf_net.errors.TargetError` unless ``run.n_target`` can be reached.

    The target counts constricted disks, so at most the active plus the already
    constricted ones.  :func:`initial_network` checks it once per network; runs that
    share a network with other scenes (``agf-net sweep``) check it for each scene.
    :func:`run_protocol` itself does not: from Python, a run may simply go until the
    protocol stops.
    """
    active = int(np.sum(net.state == ACTIVE))
    done = int(np.sum(net.state == CONSTRICTED))
    nt = scene["run"]["n_target"]
    if nt > active + done:
        also = f" (+{done} already constricted)" if done else ""
        raise TargetError(f"'run.n_target' = {nt} exceeds the {active} active disks{also}", active,
                          "active disks" + also)


CERTIFIED_DEFAULT_WINDOW_UP_TO = 20000  # the largest N certified (validation runs) at E/N ~ 1e-14
LARGE_N_WINDOW = (5e-6, 1e-5)  # certified at N = 50,000 in 4-6 min (validation/packing_window.md)


def advise_large_packing(pk: dict) -> None:
    """Say (``UserWarning``), before it starts, that a packing is beyond what was certified.

    At the default window (``E/N ~ 1e-14``) the staged path was certified in validation runs
    up to N = 20,000 (all eight seeds at N = 10,000 in 6-26 min, all seven at 20,000 in
    23-78 min, within 47 trials); at N = 50,000 it reached the window after about 80 minutes
    and was never certified there (``validation/packing_large_n.md``), and the run then goes
    on with the uncertified packing.  Windows from ``5e-7`` up were certified at N = 50,000
    in 4-12 minutes, so nothing is said for them.  For scale, the authors' own initial packing
    (6400 disks, ``../shared/data/authors-2021``) sits at ``E/N = 1.9e-6``
    (``validation/authors2021_jamming.md``).
    """
    n, (low, high) = pk["n"], pk["energy_window"]
    if n > CERTIFIED_DEFAULT_WINDOW_UP_TO and low < 5e-7:
        warnings.warn(f"a packing of {n} disks in the energy window [{low:g}, {high:g}]: certified in validation "
                      f"runs up to {CERTIFIED_DEFAULT_WINDOW_UP_TO} disks (23-78 min there); at 50,000 the window "
                      f"was reached after 80 min and never certified (validation/packing_large_n.md). A higher "
                      f"window, e.g. "
                      f"--packing-window {LARGE_N_WINDOW[0]:g},{LARGE_N_WINDOW[1]:g}, is certified at 50,000 "
                      f"disks in 4-6 min (the authors' own 6400-disk packing has E/N = 1.9e-6, 2.5 % of its bonds "
                      f"off its just-jammed state: validation/authors2021_jamming.md)", UserWarning, stacklevel=3)


def warn_unconverged_packing(packing) -> None:
    """Say (``RuntimeWarning``) that a packing is not a certified jammed state in its window.

    Its network is still usable (every state of a run is relaxed exactly), but the packing
    is not what the protocol promises; ``summary.json`` records ``packing_converged``.
    """
    warnings.warn(f"the packing of {packing.n} disks is not a certified jammed state (E/N = "
                  f"{packing.energy_per_disk:.3e}, max|F| = {packing.max_force:.1e} against ftol "
                  f"{packing.ftol:.1e}, stability certificate {'passed' if packing.stable else 'failed'}, "
                  f"after {packing.minimizations} trials); its network is used anyway",
                  RuntimeWarning, stacklevel=3)


def network_from_packing(packing, scene: dict) -> Network:
    """The scene's bonded network (bond cutoff, boundary) on a jammed packing, with the active
    stripe ``lo L < y < hi L`` by initial position and every other disk inactive."""
    net = packing.network(scene["network"]["bond_cutoff"], _boundary(scene))
    L = net.box.lengths[1]
    y = net.pos[:, 1]
    lo, hi = scene["activity"]["stripe"]
    state = np.where((y > lo * L) & (y < hi * L), ACTIVE, INACTIVE).astype(np.int8)
    return replace(net, state=state)


class Equilibrator:
    """Relaxes every state of a run with one reusable solver.

    Exact methods (newton, fire, md, lbfgs) must reach ``max_i |F_i| <= ftol``:
    otherwise :class:`ConvergenceError` (a run never proceeds from a state that
    is not an equilibrium).  The approximate linear-response variants
    (``"linear"``: one Newton step per state; ``"linear-elastic"``: superposed
    loads on the reference network) are not checked against ``ftol``; their
    residual ``max_i |F_i|`` in the full model is recorded instead ("linear":
    every state; "linear-elastic": every ``residual_every``-th state, since a
    full force evaluation costs more than the variant's own step).

    ``exact_end`` (scene key ``run.certify_every_end``): Newton certifies every end point by a
    factorisation there; False only where its last factorisation cannot stand for it
    (:class:`~agf_net.solvers.newton.NewtonSolver`, ``certify_end``), enough on the networks of
    random packings.
    """

    def __init__(self, method: str, ftol: float, options: dict | None = None, exact_end: bool = False):
        self.method = method
        self.ftol = ftol
        self.elastic = None
        self._plist = None
        options = options or {}
        if method == "linear-elastic":
            self.solver = make_solver("newton", ftol=ftol, **options)
        else:
            self.solver = make_solver(method, ftol=ftol, **options)
        if hasattr(self.solver, "certify_start"):
            self.solver.certify_start = False  # an unchanged state is certified here (_certified)
        if hasattr(self.solver, "certify_end"):
            # the cheap end-point rule unless asked (NewtonSolver, "Certificate"; _certified
            # certifies what it does not cover): a symmetric lattice needs every end point certified
            self.solver.certify_end = bool(exact_end)
        self.approximate = method == "linear-elastic" or getattr(self.solver, "approximate", False)
        self.count = 0
        self.iterations = 0
        self.seconds = 0.0
        self.fallbacks = []
        self.residuals = []
        self.residual_every = 10  # linear-elastic: full-model residual of every 10th state (0: never)
        self.call_seconds = []  # wall time of every call (the relaxation of each state)

    def __call__(self, net: Network) -> tuple[Network, np.ndarray]:
        t0 = time.perf_counter()
        self.count += 1
        if self.elastic is not None:
            from .solvers.linear import LinearElasticNetwork  # noqa: F401

            pos = self.elastic.respond(net.diam)
            out = net.with_positions(pos)
            stress = self.elastic.stress(net.diam)
            dt = time.perf_counter() - t0
            self.seconds += dt
            self.call_seconds.append(dt)
            # diagnostic: residual of the full nonlinear model at the linear-elastic state, every
            # residual_every-th state (a full force evaluation costs more than the variant's step)
            if self.residual_every and (self.count - 2) % self.residual_every == 0:
                if self._plist is None:
                    self._plist = mech.PairList(out)
                self._plist.update(out.pos)
                self.residuals.append(mech.max_force(mech.energy_forces(out.pos, out, self._plist)[1]))
            return out, stress
        exact_needed = not self.approximate or self.count == 1  # the reference state is always exact
        solver = self.solver if not (self.approximate and self.count == 1) else self._exact()
        res = solver.minimize(net)
        self.iterations += res.iterations
        plist = getattr(solver, "pair_list", None)
        if not res.converged and exact_needed:
            if "not a minimum" in res.message:  # Newton stopped at a saddle: leave it downhill
                res = self._escape_saddle(res)
            else:
                res = self._fallback(net, res)
            plist = None  # the solver's pair list belongs to the failed attempt
        if res.converged and exact_needed and not self._certified(solver, res):
            res = self._escape_saddle(res)
            plist = None
        if not res.converged and exact_needed:
            raise ConvergenceError(f"{res.method}: {res.message} (equilibrium {self.count}, "
                                   f"max|F| = {res.max_force:.3e} after {res.iterations} iterations)", res)
        if exact_needed:
            wrapped = self._as_written(solver, res)
            if wrapped is not res:
                res, plist = wrapped, None
            if not res.converged:
                raise ConvergenceError(f"{res.method}: {res.message} (equilibrium {self.count})", res)
        stress = mech.particle_stress(res.network, plist=plist)
        if self.method == "linear-elastic":
            from .solvers.linear import LinearElasticNetwork

            self.elastic = LinearElasticNetwork(res.network)
        dt = time.perf_counter() - t0
        self.seconds += dt
        self.call_seconds.append(dt)
        if self.approximate and self.count > 1:
            self.residuals.append(res.max_force)
        return res.network, stress

    def _as_written(self, solver, res):
        """``res``, or the equilibrium re-reached from its wrapped positions where the files,
        which hold wrapped positions, would not meet ftol (:func:`mechanics.wrapped_max_force`):
        the state passed on is then the one written."""
        from .solvers import not_as_written

        fw = mech.wrapped_max_force(res.network, res.max_force, self.ftol)
        if fw is None or fw <= self.ftol:
            return res
        wrapped = res.network.with_positions(res.network.box.wrap(res.network.pos))
        again = solver.minimize(wrapped)
        self.iterations += again.iterations
        if again.converged and self._certified(solver, again):
            return again
        if not again.converged and not again.at_saddle:  # the robust path before a run ends
            again = self._fallback(wrapped, again)
            if again.converged and self._certified(solver, again):
                fw_again = mech.wrapped_max_force(again.network, again.max_force, self.ftol)
                if fw_again is None or fw_again <= self.ftol:  # (its disks may have left the box again)
                    return again
        return not_as_written(res, fw, again)

    def _fallback(self, net: Network, failed):
        """A robust alternative when the primary method fails (:func:`agf_net.solvers.fallback`:
        Newton continued while it progresses, else FIRE to 1e-6 and a fresh Newton).

        Recorded in ``fallbacks`` (and so in the run's summary).  The caller still
        refuses the state unless it converged to ``ftol``.
        """
        from .solvers import fallback

        res, record = fallback(net, failed, self.ftol)
        self.fallbacks.append({"equilibrium": self.count, **record})
        self.iterations += record["continued_iterations"] + record["fire_steps"] + record["newton_iterations"]
        return res

    def _certified(self, solver, res) -> bool:
        """Is the equilibrium a minimum?  Newton's end point is covered by its last Cholesky
        factorisation (``stats["end_covered"]``: see NewtonSolver, "Certificate") or has a
        certificate of its own; other results (FIRE, MD, fallbacks) get one Cholesky of the
        pinned Hessian."""
        stats = res.stats or {}
        if res.method == "newton" and stats.get("end_covered") and "fallback" not in res.message:
            return True  # the last factorisation stands for the end point (NewtonSolver, "Certificate")
        if res.method == "newton" and res.iterations == 0 and self.count > 1:
            return True  # unchanged state, certified when it was reached
        if "certified" in stats and "fallback" not in res.message:
            return bool(stats["certified"])  # the minimiser certified its own end point
        from .solvers.newton import NewtonSolver

        if isinstance(solver, NewtonSolver):
            return solver.certify(res)  # its own pattern, analysis and pair list
        if not hasattr(self, "_probe"):
            self._probe = NewtonSolver(ftol=self.ftol)
        return self._probe.certify(res)

    def _escape_saddle(self, res):
        """A saddle was reached: perturb (seeded) and re-minimise with Newton; refuse if that fails."""
        from .solvers.newton import NewtonSolver

        rng = np.random.default_rng(12345 + self.count)
        kick = res.network.with_positions(res.network.pos + rng.normal(0.0, 1e-3, res.network.pos.shape))
        out = NewtonSolver(ftol=self.ftol, maxiter=500, max_step=0.1).minimize(kick)
        ok = out.converged and self._certified(None, out) and out.energy < res.energy
        self.fallbacks.append({"equilibrium": self.count, "method": res.method,
                               "failure": "converged to a saddle (Hessian not positive definite)",
                               "fallback": "seeded perturbation + newton", "converged": bool(ok),
                               "energy_saddle": float(res.energy), "energy_after": float(out.energy)})
        if not ok:
            raise ConvergenceError(f"{res.method} converged to a saddle (equilibrium {self.count}) and no "
                                   f"minimum was found from it", res)
        out.message += " (after escaping a saddle)"
        return out

    def _exact(self):
        if self.method == "linear-elastic":
            return self.solver
        if not hasattr(self, "_exact_solver"):
            self._exact_solver = make_solver("newton", ftol=self.ftol, certify_start=False, certify_end=False)
        return self._exact_solver

    def stats(self) -> dict:
        out = {"method": self.method, "approximate": bool(self.approximate), "ftol": self.ftol,
               "equilibria": self.count, "iterations": self.iterations, "seconds": self.seconds,
               "mean_iterations": self.iterations / max(self.count, 1), "fallbacks": self.fallbacks}
        if self.call_seconds:
            out["seconds_first"] = self.call_seconds[0]
            if len(self.call_seconds) > 1:
                out["seconds_per_state_median"] = float(np.median(self.call_seconds[1:]))
                out["seconds_per_state_mean"] = float(np.mean(self.call_seconds[1:]))
        if self.approximate and self.residuals:
            # max|F| of the full model at the approximate states: every state after the first (the
            # exact reference) for "linear", every residual_every-th for "linear-elastic"
            out["residual_max_force_max"] = float(np.max(self.residuals))
            out["residual_max_force_median"] = float(np.median(self.residuals))
            out["residual_states"] = len(self.residuals)
            out["residual_every"] = self.residual_every if self.elastic is not None else 1
        lin = getattr(self.solver, "linear", None)
        if lin is not None:
            out.update(lin.stats())
        if self.elastic is not None:
            out["elastic_solves"] = self.elastic.solves
        return out


class StopRun(Exception):
    """Raised by an observer to end a run early; the message becomes the stop reason."""


@single_threaded()
def run_protocol(net: Network, scene: dict, observers=(), progress: bool = False,
                 keep_frames: bool = False, equilibrate=None) -> RunResult:
    """Run the constriction protocol from the (unrelaxed) network ``net`` with states.

    Observers are callables ``obs(kind, frame)`` with kind ``"equilibrium"``
    (every equilibrium, n = 0 included), ``"snapshot"`` (with ``frame.n`` set to
    the snapshot's name), ``"constriction"`` (the constricted state before it is
    relaxed; ``frame.stress`` is None) and ``"final"``.  An observer may raise
    :class:`StopRun` to end the run (its message is the stop reason; the final
    frame is then the last equilibrium).  ``keep_frames`` keeps every
    equilibrium in ``result.frames`` (for figures and movies).

    ``equilibrate`` replaces the scene's solver: any callable ``net -> (network,
    stress)`` (e.g. a solver with other settings, for method comparisons); by
    default an :class:`Equilibrator` for ``scene["run"]["solver"]``.
    """
    ac, rn = scene["activity"], scene["run"]
    if net.state is None:
        raise InputError("run_protocol needs a network with a 'state' (0 inactive, 1 active, 2 constricted): "
                         "initial_network(scene) or network_from_packing(packing, scene) give one")
    rng = np.random.default_rng(rn["seed"])
    options = {}
    if rn["solver"] == "md":  # the paper's masses: from the initial diameters, unchanged by constriction
        from .solvers.md import default_masses

        initial_diam = np.where(net.state == CONSTRICTED, net.diam / ac["constriction_factor"], net.diam)
        options["masses"] = default_masses(initial_diam)
    exact_end = bool(rn.get("certify_every_end", False))  # see the scene key
    eq = Equilibrator(rn["solver"], rn["ftol"], options, exact_end) if equilibrate is None else equilibrate
    t0 = time.perf_counter()
    pending = [s for s in rn["snapshots"] if s <= rn["n_target"]]
    events, snapshots, extremes, frames = [], {}, [], []
    steps = idle_total = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=rn["n_target"], desc=f"beta={ac['beta']:g}", unit="constr", leave=False, disable=None)
    stop_reason = ""
    last = None
    n = int(np.sum(net.state == CONSTRICTED))
    try:
        while True:
            net, stress = eq(net)
            frame = last = Frame(n, steps, net, stress)
            if keep_frames:
                frames.append(frame)
            extremes.append({"n": n, "step": steps, **population_extremes(stress, net.state)})
            for obs in observers:
                obs("equilibrium", frame)
            if steps == 0 and n not in snapshots:
                snapshots[n] = frame  # the initial state: n = 0, or a source's constricted count
            while pending and n >= pending[0]:
                name = pending.pop(0)
                snapshots[name] = Frame(name, steps, net, stress)
                for obs in observers:
                    obs("snapshot", snapshots[name])
            if n >= rn["n_target"]:
                stop_reason = "n_target reached"
                break
            active = np.flatnonzero(net.state == ACTIVE)
            if active.size == 0:
                stop_reason = "no active disks left"
                break
            P, snorm = constriction_probability(stress[active], ac["beta"], ac["alpha"], ac["p"],
                                                ac["probability"], ac["stress_scale"], ac["floor"])
            if P is None:
                stop_reason = "sigma_max^A <= 0"
                break
            idle, chosen = next_event(P, rng)
            if idle < 0:
                stop_reason = "all constriction probabilities are zero"
                break
            if steps + idle + 1 > rn["max_steps"]:  # every remaining step is idle
                idle_total += rn["max_steps"] - steps
                steps = rn["max_steps"]
                stop_reason = "max_steps reached"
                break
            steps += idle + 1
            idle_total += idle
            who = active[chosen]
            n += who.size
            for i in who:
                events.append(Event(steps, n, int(i), float(stress[i]), float(snorm)))
            net = constrict(net, who, ac["constriction_factor"])
            if bar is not None:
                bar.update(min(who.size, rn["n_target"] - bar.n))
            for obs in observers:
                obs("constriction", Frame(n, steps, net, None))
    except StopRun as stop:
        stop_reason = str(stop) or "stopped by an observer"
    finally:
        if bar is not None:
            bar.close()
    final = last
    snapshots.setdefault(final.n, final)
    for obs in observers:
        obs("final", final)
    seconds = {"protocol": time.perf_counter() - t0, "equilibria": getattr(eq, "seconds", math.nan)}
    stats = eq.stats() if hasattr(eq, "stats") else {}
    return RunResult(scene, events, snapshots, final, stop_reason, steps, idle_total, seconds,
                     stats, extremes, frames=frames)
