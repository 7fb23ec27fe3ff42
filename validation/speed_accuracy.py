"""Speed vs accuracy of the equilibrium methods in the AGF constriction protocol.

One fixed scene (N = 512, packing seed 1, run seed 0; the paper's defaults otherwise),
beta = 1e4, 10, -1e4, to n = 100, common random numbers (every run draws from a numpy
Generator seeded by the run seed, so runs use the same uniforms until their event
sequences part).  Methods (the reference is Newton at 1e-12):

* ``newton`` at 1e-8, 1e-10, 1e-12;
* ``fire`` (FIRE 2.0, the solver's defaults dt = 0.1, dt_max = 1) at 1e-6, 1e-8, 1e-10 (1e-12 if it fits);
* ``md``: damped MD, the paper's pair damping b = 0.5, masses (d_i0/d_small)^2 from the *initial*
  diameters, dt = ``--md-dt`` (default 0.3; ``validation/stability_map.py`` finds 0.5 the largest
  converging dt on a constricted state (h omega_max = 1.82) and 0.6 failing, so 0.3 keeps a margin
  for stiffer states), at 1e-6, 1e-8.  The 2021 program's dt = 0.01 (the paper gives none) is not run: MD steps scale as 1/dt
  (stability_map section A), i.e. ~30x the dt = 0.3 cost;
* ``md-2021``: the 2021 program's loose rule (dt 0.01, stop when the pair energy changed by
  <= 1e-3 relative over 1000 steps), accepted whatever its residual, on a short prefix;
* ``linear`` (one Newton step per state) and ``linear-elastic`` (superposed loads on the
  reference network), exactly as the run's ``Equilibrator`` does them.

Measured for each method / tolerance / beta:

(i) the particle-stress error at the snapshots n = 25, 50, 100 against Newton 1e-12, on the SAME
    configuration: the reference's state at the snapshot (its constricted diameters) relaxed by
    the method from the reference's previous equilibrium (for linear-elastic: the superposed
    response of the reference's n = 0 network), so that a different event sequence cannot
    masquerade as a stress error; max and rms over disks.  Where the method's own run reached
    the snapshot with the same constricted set, its own snapshot error is reported too.
(ii) the fraction of the reference's constriction sequence (particle order) reproduced before
    the first difference.
(iii) the differences of mean_constricted_neighbors, frac_neighbors_3plus and largest_fraction
    at n = 100 (over an ensemble of run seeds for the cheap methods).

Every run goes through :func:`agf_net.run.run_protocol` itself, with the method's solver
injected as its ``equilibrate`` callable (:func:`protocol_loop`).  FIRE / MD runs are expensive (seconds per
equilibrium): they are stopped at the first event that differs from the reference, or when
their time cap is used up (``n_reached`` < 100); their per-run time is then estimated as
seconds per equilibrium x the reference's number of equilibria (``seconds_estimated`` = True).

Timings: wall seconds (``time.perf_counter``) and CPU seconds of this process
(``time.process_time``; less sensitive to other jobs on a shared machine), all measured in this
one run.  The whole script is budgeted (``--budget`` seconds, default 1140): stages run in order
of priority and the expensive ones are capped by what is left; what was skipped is printed and
noted in the CSV.

Usage::

    nohup .venv/bin/python validation/speed_accuracy.py > validation/_work/speed_accuracy.log 2>&1 &

Writes ``validation/speed_accuracy.csv`` and ``validation/speed_accuracy.png``; caches the initial
networks in ``validation/_work/`` (git-ignored).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))

from agf_net.blas import kernels as blas_kernels  # noqa: E402
from agf_net import mechanics as mech  # noqa: E402
from agf_net.analysis.metrics import snapshot_metrics  # noqa: E402
from agf_net.io import load_network, save_network  # noqa: E402
from agf_net.network import CONSTRICTED  # noqa: E402
from agf_net.run import Equilibrator, StopRun, initial_network, run_protocol  # noqa: E402
from agf_net.scene import load_scene  # noqa: E402
from agf_net.solvers.fire import FIRESolver  # noqa: E402
from agf_net.solvers.linear import LinearElasticNetwork, OneStepSolver  # noqa: E402
from agf_net.solvers.md import DampedMDSolver, default_masses  # noqa: E402
from agf_net.solvers.newton import NewtonSolver  # noqa: E402

sys.path.insert(0, str(HERE))
from workcache import work_path  # noqa: E402

BETAS = (1e4, 10.0, -1e4)
SNAPS = (25, 50, 100)
METRICS = ("mean_constricted_neighbors", "frac_neighbors_3plus", "largest_fraction")
REF = ("newton", "1e-12")


def log(*a):
    print(*a, flush=True)


def brief(message: str, width: int) -> str:
    """``message`` cut to at most ``width`` characters at a word boundary, with " ..." where cut."""
    if len(message) <= width:
        return message
    cut = textwrap.shorten(message, width, placeholder=" ...")
    return cut if cut != "..." else message[:max(width - 4, 0)] + " ..."  # a first word beyond width


def code_version() -> str:
    """git HEAD of the repository and whether agf_net/ has uncommitted changes (read-only git calls)."""
    import subprocess

    try:
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--", "agf_net"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
        kernels = ", ".join(sorted(set(blas_kernels().values()))) or "unknown"
        return (f"agf_net at git {head}" + (" with uncommitted changes in agf_net/" if dirty else "")
                + f" (OpenBLAS kernels {kernels})")
    except Exception:  # noqa: BLE001
        return "agf_net version unknown"


# ----------------------------------------------------------------------------------------------
# initial networks (cached)
def initial_path(n: int = 512, seed: int = 1, boundary: str = "periodic-x") -> Path:
    """Where the unrelaxed network of a scene's packing is cached (also used by
    ``bench_equilibrium.py`` and ``bench_packing.py --save-network``), keyed by the package's
    code (:func:`workcache.work_path`)."""
    tag = "px" if boundary == "periodic-x" else "pxy"
    return work_path(f"sa_init_n{n}_p{seed}_{tag}")


def cached_initial(n: int = 512, seed: int = 1, boundary: str = "periodic-x", make: bool = True):
    """The unrelaxed bonded network with states of the scene's packing, cached in _work/."""
    path = initial_path(n, seed, boundary)
    if path.is_file():
        return load_network(path)
    if not make:
        return None
    net, _ = initial_network(scene_for(n=n, seed=seed, boundary=boundary))
    save_network(net, path)
    return load_network(path)  # exactly what later runs load


def scene_for(beta=1e4, run_seed=0, n=512, seed=1, boundary="periodic-x", n_target=100,
              factor=0.6, solver="newton", ftol=1e-12):
    return load_scene(overrides={
        "packing": {"n": n, "seed": seed}, "network": {"boundary": boundary},
        "activity": {"beta": beta, "constriction_factor": factor},
        "run": {"seed": run_seed, "n_target": n_target, "snapshots": list(SNAPS),
                "solver": solver, "ftol": ftol, "trajectory": False, "figures": False}})


# ----------------------------------------------------------------------------------------------
# equilibrators
class SolverEq:
    """Any solver with ``.minimize(net) -> MinimizeResult`` as a run's equilibrator.

    Stresses as the run's Equilibrator computes them (with the solver's pair list when it has
    one).  An unconverged result is counted; with ``accept_unconverged`` (the 2021 loose rule)
    it is used as the program would; otherwise it is used too but flagged (the run's
    Equilibrator would fall back to FIRE + Newton instead).
    """

    def __init__(self, solver, accept_unconverged=False):
        self.solver = solver
        self.accept = accept_unconverged
        self.count = 0
        self.unconverged = 0
        self.iterations = 0
        self.residuals = []
        self.messages = []

    def __call__(self, net):
        self.count += 1
        res = self.solver.minimize(net)
        self.iterations += res.iterations
        self.residuals.append(float(res.max_force))
        if not res.converged:
            self.unconverged += 1
            if len(self.messages) < 3:
                self.messages.append(brief(res.message, 160))
        plist = getattr(self.solver, "pair_list", None)
        return res.network, mech.particle_stress(res.network, plist=plist)

    def info(self):
        return {"unconverged": self.unconverged, "iterations": self.iterations,
                "residual_max": max(self.residuals) if self.residuals else math.nan,
                "residual_median": float(np.median(self.residuals)) if self.residuals else math.nan,
                "messages": self.messages}


class RunEq:
    """The run's own Equilibrator (used for the linear-response variants)."""

    def __init__(self, method, ftol=1e-12):
        self.eq = Equilibrator(method, ftol)

    def __call__(self, net):
        return self.eq(net)

    def info(self):
        st = self.eq.stats()
        return {"unconverged": 0, "iterations": st.get("iterations", 0),
                "residual_max": st.get("residual_max_force_max", math.nan),
                "residual_median": st.get("residual_max_force_median", math.nan),
                "fallbacks": len(st.get("fallbacks", []))}


# ----------------------------------------------------------------------------------------------
@dataclass
class Trace:
    events: list                 # (step, n, particle)
    frames: list                 # (n, step, net, stress) of every equilibrium if kept
    snapshots: dict              # name -> (frame index, net, stress)
    n_reached: int
    stop_reason: str
    seconds: float
    cpu: float
    eq_seconds: float
    eq_cpu: float
    equilibria: int
    info: dict = field(default_factory=dict)
    eq_times: list = field(default_factory=list)   # wall seconds of every equilibrium

    @property
    def particles(self):
        return [e[2] for e in self.events]


def protocol_loop(net, scene, equilibrate, keep_frames=False, time_cap=math.inf, ref_particles=None):
    """:func:`agf_net.run.run_protocol` with any equilibrator, as a :class:`Trace`.

    Extra stops, by an observer raising :class:`~agf_net.run.StopRun`: ``time_cap``
    (wall seconds, checked after each equilibrium) and ``ref_particles`` (stop at the
    first event whose particle differs from the reference's, before relaxing that state).
    """
    t0, c0 = time.perf_counter(), time.process_time()
    eq_times, eq_cpu = [], []

    def timed(state):
        a, b = time.perf_counter(), time.process_time()
        out = equilibrate(state)
        eq_times.append(time.perf_counter() - a)
        eq_cpu.append(time.process_time() - b)
        return out

    frames, snapshots = [], {}

    def observe(kind, frame):
        count = len(eq_times)
        if kind == "equilibrium":
            if keep_frames:
                frames.append((frame.n, frame.step, frame.network, frame.stress))
            if time.perf_counter() - t0 > time_cap and frame.n < scene["run"]["n_target"]:
                raise StopRun("time cap")
        elif kind == "snapshot":
            snapshots[frame.n] = (count - 1, frame.network, frame.stress)
        elif kind == "constriction" and ref_particles is not None:
            now = np.flatnonzero(frame.network.state == CONSTRICTED)
            mine = set(now.tolist()) - initial
            if mine != set(ref_particles[:len(mine)]):
                raise StopRun("diverged from reference")  # (the diverged state is not equilibrated)

    initial = set(np.flatnonzero(net.state == CONSTRICTED).tolist())
    res = run_protocol(net, scene, observers=[observe], equilibrate=timed)
    if 0 not in snapshots and res.snapshots.get(0) is not None:
        snapshots[0] = (0, res.snapshots[0].network, res.snapshots[0].stress)
    info = equilibrate.info() if hasattr(equilibrate, "info") else {}
    events = [(e.step, e.n, e.particle) for e in res.events]
    return Trace(events, frames if keep_frames else [], snapshots, int(res.final.n), res.stop_reason,
                 time.perf_counter() - t0, time.process_time() - c0, float(sum(eq_times)), float(sum(eq_cpu)),
                 len(eq_times), info, eq_times)


# ----------------------------------------------------------------------------------------------
# methods
class Methods:
    def __init__(self, masses, md_dt):
        self.m0 = masses
        self.md_dt = md_dt

    def solver(self, method, tol):
        """A fresh solver object (one per run / per same-configuration relaxation)."""
        t = float(tol) if tol not in ("one step", "-", "energy_change") else 1e-12
        if method == "newton":
            return NewtonSolver(ftol=t, certify_end=False)  # as in a run (Equilibrator)
        if method == "fire":
            return FIRESolver(ftol=t, maxsteps=200000)
        if method == "md":
            return DampedMDSolver(ftol=t, dt=self.md_dt, damping=0.5, masses=self.m0, maxsteps=150000)
        if method == "md-2021":
            return DampedMDSolver(ftol=1e-12, dt=0.01, damping=0.5, masses=self.m0,
                                  stop_rule="energy_change", energy_rtol=1e-3, window=1000)
        if method == "linear":
            return OneStepSolver(ftol=1e-12)
        if method.startswith("lammps-"):  # external reference (validation/lammps_ref.py)
            from lammps_ref import LammpsSolver

            return LammpsSolver(method.split("-", 1)[1], ftol=t)
        raise ValueError(method)

    def equilibrator(self, method, tol):
        if method in ("linear", "linear-elastic"):
            return RunEq(method, 1e-12)
        return SolverEq(self.solver(method, tol), accept_unconverged=method == "md-2021")


def stress_diff(a, b):
    d = np.abs(a - b)
    return float(d.max()), float(np.sqrt(np.mean(d ** 2)))


class SameConfig:
    """The method's equilibrium of the reference's own states at the snapshots."""

    def __init__(self, methods: Methods):
        self.methods = methods

    def __call__(self, method, tol, ref: Trace, name: int, beta):
        if name not in ref.snapshots:
            return None
        k = ref.snapshots[name][0]
        n_k, _, cur, s_ref = ref.frames[k]
        prev = ref.frames[k - 1][2]
        t0, c0 = time.perf_counter(), time.process_time()
        if method == "linear-elastic":
            le = LinearElasticNetwork(ref.frames[0][2])  # fresh: one factorisation of the n = 0 network
            le.respond(cur.diam)
            s = le.stress(cur.diam)
            resid = math.nan
            iters = 1
            converged = False
        else:
            solver = self.methods.solver(method, tol)
            res = solver.minimize(cur.with_positions(prev.pos))
            s = mech.particle_stress(res.network, plist=getattr(solver, "pair_list", None))
            resid, iters, converged = res.max_force, res.iterations, res.converged
        dmax, drms = stress_diff(s, s_ref)
        return {"max": dmax, "rms": drms, "seconds": time.perf_counter() - t0,
                "cpu": time.process_time() - c0, "residual": resid, "iterations": iters,
                "converged": converged, "n": n_k}


def first_difference(a, b):
    k = 0
    for x, y in zip(a, b):
        if x != y:
            break
        k += 1
    return k


def metrics_at(trace: Trace, name=100):
    if name not in trace.snapshots:
        return None
    m = snapshot_metrics(trace.snapshots[name][1])
    return {k: (m[k] if m[k] is not None else math.nan) for k in METRICS}


# ----------------------------------------------------------------------------------------------
class Budget:
    def __init__(self, seconds):
        self.t0 = time.perf_counter()
        self.total = seconds
        self.skipped = []

    def left(self):
        return self.total - (time.perf_counter() - self.t0)

    def elapsed(self):
        return time.perf_counter() - self.t0

    def allow(self, estimate, what):
        if self.left() > estimate:
            return True
        self.skipped.append(what)
        log(f"  [budget] skipped: {what} (needs ~{estimate:.0f} s, {self.left():.0f} s left)")
        return False


def fmt(x, spec=".3g"):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return ""
    return format(x, spec)


# ----------------------------------------------------------------------------------------------
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=float, default=1140.0, help="wall seconds for the whole script")
    ap.add_argument("--md-dt", type=float, default=0.3)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3],
                    help="run seeds of the ensemble (first = the fixed scene's)")
    ap.add_argument("--n-target", type=int, default=100)
    ap.add_argument("--no-5000", action="store_true")
    ap.add_argument("--out", default=str(HERE / "speed_accuracy"))
    ap.add_argument("--plot-only", action="store_true",
                    help="redraw OUT.png from the aggregate rows of OUT.csv (nothing is run)")
    args = ap.parse_args(argv)
    if args.plot_only:
        try:
            agg = read_aggregates(Path(args.out + ".csv"))
        except (OSError, KeyError, ValueError) as exc:
            print(f"speed_accuracy: cannot read {args.out}.csv: {exc}", file=sys.stderr)
            return 2
        plot(Path(args.out + ".png"), agg, None)
        return 0
    budget = Budget(args.budget)
    try:
        import lammps  # noqa: F401
        have_lammps = True
    except ImportError:
        have_lammps = False
    log(f"LAMMPS python module importable in this venv: {have_lammps}"
        + ("" if have_lammps else " -> LAMMPS not included"))

    net0 = cached_initial(512)
    m0 = default_masses(net0.diam)  # initial diameters (paper's species: 1 and 1.21)
    methods = Methods(m0, args.md_dt)
    same = SameConfig(methods)
    seed0 = args.seeds[0]
    NT = args.n_target

    rows = {}      # (method, tol, beta) -> dict
    refs = {}      # (seed, beta) -> Trace (reference)
    runs = {}      # (method, tol, seed, beta) -> Trace
    notes_global = [f"LAMMPS importable: {have_lammps}", code_version()]
    log(notes_global[-1])

    def row(method, tol, beta, N=512):
        key = (method, tol, beta, N)
        if key not in rows:
            rows[key] = {"method": method, "tolerance": tol, "beta": beta, "N": N, "notes": []}
        return rows[key]

    # ---- 1. references (seed 0, every frame kept) and the check against run_protocol
    log(f"\n== 1. reference runs: newton 1e-12, seed {seed0}, n_target {NT}")
    for beta in BETAS:
        sc = scene_for(beta, seed0, n_target=NT)
        tr = protocol_loop(net0, sc, methods.equilibrator("newton", "1e-12"), keep_frames=True)
        refs[(seed0, beta)] = tr
        runs[REF + (seed0, beta)] = tr
        log(f"  beta={beta:g}: n={tr.n_reached} ({tr.stop_reason}), {tr.equilibria} equilibria, "
            f"{tr.seconds:.2f} s wall, {tr.cpu:.2f} s cpu")
    sc = scene_for(BETAS[0], seed0, n_target=NT)
    t0 = time.perf_counter()
    rp = run_protocol(net0, sc)
    t_rp = time.perf_counter() - t0
    mine = refs[(seed0, BETAS[0])]
    same_events = [(e.step, e.n, e.particle) for e in rp.events] == mine.events
    same_stress = np.array_equal(rp.final.stress, mine.snapshots[max(mine.snapshots)][2]) \
        if rp.final.n == mine.n_reached else False
    msg = (f"loop check: run_protocol(newton 1e-12, beta={BETAS[0]:g}, seed {seed0}) events identical to "
           f"this script's loop: {same_events} ({len(rp.events)} events; final stresses bit-identical: "
           f"{same_stress}); run_protocol {t_rp:.2f} s vs loop {mine.seconds:.2f} s")
    log("  " + msg)
    notes_global.append(msg)

    # ---- 2. cheap methods, seed 0, full runs
    cheap = [("newton", "1e-8"), ("newton", "1e-10"), ("linear", "one step"), ("linear-elastic", "-")]
    if have_lammps:  # LAMMPS's own minimisers as the external reference (about 10 ms per equilibrium)
        cheap += [("lammps-fire", "1e-12"), ("lammps-cg", "1e-12")]
    log("\n== 2. cheap methods, full runs, seed 0")
    for m, tol in cheap:
        for beta in BETAS:
            sc = scene_for(beta, seed0, n_target=NT)
            tr = protocol_loop(net0, sc, methods.equilibrator(m, tol))
            runs[(m, tol, seed0, beta)] = tr
            log(f"  {m} {tol} beta={beta:g}: n={tr.n_reached}, {tr.seconds:.2f} s, agreement "
                f"{first_difference(tr.particles, refs[(seed0, beta)].particles)}/{len(refs[(seed0, beta)].events)}")

    # ---- 3. same-configuration stress errors (cheap first, then FIRE, MD, 2021 rule)
    log("\n== 3. same-configuration stress errors at the reference's snapshots")
    sc_results = {}  # (method, tol, beta, name) -> dict

    def do_same(m, tol, betas, names, est_each, reserve=0.0):
        for beta in betas:
            for name in names:
                if not budget.allow(est_each + reserve, f"same-config {m} {tol} beta={beta:g} n={name}"):
                    return
                r = same(m, tol, refs[(seed0, beta)], name, beta)
                if r is None:
                    continue
                sc_results[(m, tol, beta, name)] = r
                log(f"  {m} {tol} beta={beta:g} n={name}: max|ds| {r['max']:.2e} rms {r['rms']:.2e} "
                    f"({r['iterations']} it, resid {r['residual']:.1e}, {r['seconds']:.2f} s)")

    for m, tol in cheap:
        do_same(m, tol, BETAS, SNAPS, 1)
    reserve = 0.62 * args.budget  # for the ensemble, N = 5000 and the FIRE / MD runs
    for tol in ("1e-6", "1e-8", "1e-10"):
        do_same("fire", tol, BETAS, SNAPS, 6, reserve)
    do_same("md", "1e-6", BETAS, (100,), 30, reserve)
    do_same("md-2021", "energy_change", BETAS, (100,), 12, reserve)
    do_same("md", "1e-8", BETAS, (100,), 45, reserve)

    # ---- 4. ensemble of run seeds for the cheap methods (chain / cluster metrics at n = 100)
    log(f"\n== 4. ensemble seeds {args.seeds[1:]} (reference + cheap methods)")
    for seed in args.seeds[1:]:
        for beta in BETAS:
            if not budget.allow(30 + 0.5 * args.budget, f"ensemble seed {seed} beta={beta:g}"):
                break
            sc = scene_for(beta, seed, n_target=NT)
            tr = protocol_loop(net0, sc, methods.equilibrator(*REF))
            refs[(seed, beta)] = tr
            runs[REF + (seed, beta)] = tr
            for m, tol in cheap:
                runs[(m, tol, seed, beta)] = protocol_loop(net0, sc, methods.equilibrator(m, tol))
            log(f"  seed {seed} beta={beta:g} done ({budget.elapsed():.0f} s elapsed)")

    # ---- 5. N = 5000, fast methods
    big = None
    if not args.no_5000:
        big = cached_initial(5000, make=False)
        if big is None:
            msg = (f"N=5000: no cached packing ({initial_path(5000).relative_to(REPO)}); a 5000-disk "
                   "jammed packing takes many minutes on this machine -> skipped")
            log("\n== 5. " + msg)
            notes_global.append(msg)
    if big is not None:
        log("\n== 5. N = 5000, fast methods")
        for beta in BETAS:
            if not budget.allow(150 + 0.42 * args.budget, f"N=5000 beta={beta:g}"):
                break
            sc = scene_for(beta, seed0, n=5000, n_target=NT)
            ref5 = protocol_loop(big, sc, methods.equilibrator(*REF), keep_frames=True)
            runs[REF + (seed0, beta, 5000)] = ref5
            log(f"  ref beta={beta:g}: n={ref5.n_reached}, {ref5.seconds:.1f} s")
            for m, tol in [("newton", "1e-8"), ("linear", "one step"), ("linear-elastic", "-")]:
                tr = protocol_loop(big, sc, methods.equilibrator(m, tol))
                runs[(m, tol, seed0, beta, 5000)] = tr
                errs = []
                for name in SNAPS:
                    r = same(m, tol, ref5, name, ("big", beta))
                    if r is not None:
                        errs.append(r)
                sc_results[(m, tol, beta, "N5000")] = errs
                log(f"  {m} {tol}: {tr.seconds:.1f} s, agreement "
                    f"{first_difference(tr.particles, ref5.particles)}/{len(ref5.events)}, "
                    f"max|ds| {max((e['max'] for e in errs), default=math.nan):.2e}")
            ref5.frames = []  # free memory

    # ---- 6. FIRE / MD / 2021 runs: to the first difference from the reference, time-capped
    log("\n== 6. FIRE / MD / 2021-rule runs (stopped at the first difference or at their time cap)")
    # loosest tolerance first: if it reproduces the reference's whole sequence, tighter ones will too
    b0, b1, b2 = BETAS
    order = [("fire", "1e-6", 100, b0), ("md-2021", "energy_change", 60, b0), ("md", "1e-6", 80, b0),
             ("fire", "1e-6", 100, b1), ("fire", "1e-6", 100, b2),
             ("fire", "1e-8", 70, b0), ("fire", "1e-10", 70, b0), ("md", "1e-8", 70, b0),
             ("md-2021", "energy_change", 40, b1), ("md-2021", "energy_change", 40, b2),
             ("md", "1e-6", 60, b1), ("md", "1e-6", 60, b2),
             ("fire", "1e-8", 60, b1), ("fire", "1e-8", 60, b2), ("fire", "1e-10", 60, b1),
             ("fire", "1e-10", 60, b2), ("md", "1e-8", 60, b1), ("md", "1e-8", 60, b2)]
    for m, tol, cap, beta in order:
        left = budget.left() - 120  # keep time for fire 1e-12 and the outputs
        if left < 20:
            budget.skipped.append(f"run {m} {tol} beta={beta:g}")
            log(f"  [budget] skipped run {m} {tol} beta={beta:g}")
            continue
        cap_eff = min(cap, left)
        sc = scene_for(beta, seed0, n_target=NT)
        tr = protocol_loop(net0, sc, methods.equilibrator(m, tol), time_cap=cap_eff,
                           ref_particles=refs[(seed0, beta)].particles)
        runs[(m, tol, seed0, beta)] = tr
        log(f"  {m} {tol} beta={beta:g}: n={tr.n_reached} ({tr.stop_reason}), {tr.equilibria} eq in "
            f"{tr.seconds:.1f} s ({tr.eq_seconds / max(tr.equilibria, 1):.2f} s/eq), agreement "
            f"{first_difference(tr.particles, refs[(seed0, beta)].particles)}/{len(refs[(seed0, beta)].events)}, "
            f"unconverged {tr.info.get('unconverged')}")

    # ---- 7. what is left: more same-configuration relaxations (MD at n = 25, 50; FIRE 1e-12)
    log("\n== 7. further same-configuration relaxations if they fit")
    do_same("fire", "1e-12", (BETAS[0],), SNAPS, 8, 60)
    do_same("md", "1e-6", (BETAS[0],), (25, 50), 30, 60)
    do_same("md-2021", "energy_change", (BETAS[0],), (25, 50), 12, 60)
    do_same("md", "1e-8", (BETAS[0],), (25, 50), 45, 60)

    # ------------------------------------------------------------------------------------------
    # rows
    out_rows = []
    keys = sorted({(k[0], k[1]) for k in runs} | {(k[0], k[1]) for k in sc_results},
                  key=lambda mt: (["newton", "fire", "md", "md-2021", "linear", "linear-elastic", "lammps-fire", "lammps-cg"].index(mt[0]),
                                  -float(mt[1]) if mt[1][0].isdigit() else 0))
    for N in (512, 5000):
        for m, tol in keys:
            for beta in BETAS:
                rkey = (m, tol, seed0, beta) if N == 512 else (m, tol, seed0, beta, 5000)
                refkey = REF + ((seed0, beta) if N == 512 else (seed0, beta, 5000))
                tr = runs.get(rkey)
                ref = runs.get(refkey)
                if N == 5000:
                    errs = sc_results.get((m, tol, beta, "N5000"), []) if (m, tol) != REF else []
                    errs_by = dict(zip(SNAPS, errs))
                else:
                    errs_by = {nm: sc_results.get((m, tol, beta, nm)) for nm in SNAPS}
                if tr is None and not any(errs_by.values()) and (m, tol) != REF:
                    continue
                if ref is None:
                    continue
                r = {"method": m, "tolerance": tol, "beta": beta, "N": N}
                notes = []
                if tr is not None:
                    complete = tr.stop_reason == "n_target reached" or (
                        tr.stop_reason == ref.stop_reason and tr.n_reached == ref.n_reached)
                    spe = tr.eq_seconds / max(tr.equilibria, 1)
                    cpe = tr.eq_cpu / max(tr.equilibria, 1)
                    if complete:
                        secs, cpu, est = tr.seconds, tr.cpu, False
                    else:
                        # the first equilibrium (from the unrelaxed packing) is much costlier than the
                        # one-constriction ones: first + median(later) x (reference equilibria - 1)
                        later = tr.eq_times[1:]
                        same_cfg = [x["seconds"] for x in errs_by.values() if x]
                        if later:
                            per = float(np.median(later))
                        elif same_cfg:
                            per = float(np.median(same_cfg))
                        else:
                            per = tr.eq_times[0]
                        cpu_scale = tr.eq_cpu / max(tr.eq_seconds, 1e-12)
                        over = ref.seconds - ref.eq_seconds
                        secs = tr.eq_times[0] + per * (ref.equilibria - 1) + over
                        cpu = cpu_scale * (tr.eq_times[0] + per * (ref.equilibria - 1)) + (ref.cpu - ref.eq_cpu)
                        spe = per
                        cpe = cpu_scale * per
                        est = True
                        notes.append(f"run stopped at n={tr.n_reached} ({tr.stop_reason}); seconds estimated as "
                                     f"first equilibrium {tr.eq_times[0]:.1f} s + median later one "
                                     f"{per:.2f} s x {ref.equilibria - 1}"
                                     + ("" if later else " (later one: median same-configuration relaxation)"))
                    k = first_difference(tr.particles, ref.particles)
                    agree = k / max(len(ref.events), 1)
                    r["agreement_lower_bound"] = bool(not complete and k == len(tr.events))
                    if r["agreement_lower_bound"]:
                        notes.append(f"sequence identical over the {k} events run: agreement is a lower bound")
                    steps_k = first_difference([e[0] for e in tr.events], [e[0] for e in ref.events])
                    r.update(seconds=secs, cpu_seconds=cpu, seconds_estimated=est,
                             seconds_measured=tr.seconds, n_reached=tr.n_reached,
                             equilibria=tr.equilibria, seconds_per_equilibrium=spe,
                             cpu_per_equilibrium=cpe, sequence_agreement=agree, first_difference=k,
                             first_step_difference=steps_k, stop_reason=tr.stop_reason,
                             unconverged=tr.info.get("unconverged", 0),
                             residual_median=tr.info.get("residual_median", math.nan),
                             residual_max=tr.info.get("residual_max", math.nan))
                    if tr.info.get("unconverged"):
                        notes.append(f"{tr.info['unconverged']} equilibria not converged: "
                                     + "; ".join(tr.info.get("messages", [])[:1]))
                else:
                    # no run: per-equilibrium time from the same-configuration relaxations
                    e = [x for x in errs_by.values() if x]
                    spe = float(np.median([x["seconds"] for x in e]))
                    cpe = float(np.median([x["cpu"] for x in e]))
                    r.update(seconds=spe * ref.equilibria + (ref.seconds - ref.eq_seconds),
                             cpu_seconds=cpe * ref.equilibria + (ref.cpu - ref.eq_cpu), seconds_estimated=True,
                             seconds_per_equilibrium=spe, cpu_per_equilibrium=cpe, n_reached=0)
                    notes.append("no run (budget): seconds estimated as median same-configuration relaxation "
                                 f"x {ref.equilibria} (the costlier first equilibrium not included)")
                # (i) same-configuration errors
                if (m, tol) == REF:
                    for nm in SNAPS:
                        r[f"stress_error_n{nm}"] = 0.0
                        r[f"stress_error_rms_n{nm}"] = 0.0
                    r["stress_error"] = 0.0
                    r["stress_error_rms"] = 0.0
                    notes.append("reference")
                else:
                    mx, rm = [], []
                    for nm in SNAPS:
                        x = errs_by.get(nm)
                        if x:
                            r[f"stress_error_n{nm}"] = x["max"]
                            r[f"stress_error_rms_n{nm}"] = x["rms"]
                            r[f"same_config_residual_n{nm}"] = x["residual"]
                            mx.append(x["max"])
                            rm.append(x["rms"])
                    if mx:
                        r["stress_error"] = max(mx)
                        r["stress_error_rms"] = max(rm)
                        r["stress_error_snapshots"] = "/".join(str(nm) for nm in SNAPS if errs_by.get(nm))
                # own-run snapshot errors where the configuration is the same
                if tr is not None and (m, tol) != REF:
                    for nm in SNAPS:
                        if nm in tr.snapshots and nm in ref.snapshots:
                            a, b = tr.snapshots[nm][1], ref.snapshots[nm][1]
                            if np.array_equal(a.state, b.state):
                                r[f"own_run_stress_error_n{nm}"] = stress_diff(tr.snapshots[nm][2],
                                                                              ref.snapshots[nm][2])[0]
                # (iii) metrics at n = 100
                if N == 512:
                    diffs = {k: [] for k in METRICS}
                    refvals = {k: [] for k in METRICS}
                    for seed in args.seeds:
                        t_m = runs.get((m, tol, seed, beta))
                        t_r = runs.get(REF + (seed, beta))
                        if t_m is None or t_r is None:
                            continue
                        a, b = metrics_at(t_m), metrics_at(t_r)
                        if a is None or b is None:
                            continue
                        for k in METRICS:
                            diffs[k].append(a[k] - b[k])
                            refvals[k].append(b[k])
                    ns = len(diffs[METRICS[0]])
                    r["metric_seeds"] = ns
                    for k in METRICS:
                        if ns:
                            r[f"d_{k}"] = float(np.mean(diffs[k]))
                            r[f"d_{k}_sem"] = float(np.std(diffs[k], ddof=1) / math.sqrt(ns)) if ns > 1 else math.nan
                            r[f"ref_{k}_sd"] = float(np.std(refvals[k], ddof=1)) if ns > 1 else math.nan
                    if ns == 0:
                        notes.append("metrics at n=100: not reached")
                    elif ns == 1:
                        notes.append("metrics: single run (seed 0)")
                    # also the ensemble median of the run time for the cheap methods
                    secs = [runs[(m, tol, s, beta)].seconds for s in args.seeds if (m, tol, s, beta) in runs
                            and runs[(m, tol, s, beta)].stop_reason == runs[REF + (s, beta)].stop_reason
                            and (REF + (s, beta)) in runs]
                    if len(secs) > 1:
                        r["seconds_median_seeds"] = float(np.median(secs))
                        r["seconds"] = r["seconds_median_seeds"]
                        notes.append(f"seconds: median over {len(secs)} run seeds")
                r["notes"] = "; ".join(notes)
                out_rows.append(r)

    # ratios to the reference (same beta, same N, same run of this script)
    for r in out_rows:
        ref = next((x for x in out_rows if (x["method"], x["tolerance"]) == REF and x["beta"] == r["beta"]
                    and x["N"] == r["N"]), None)
        if ref is not None and ref.get("seconds"):
            r["seconds_ratio_to_ref"] = r["seconds"] / ref["seconds"]
            r["cpu_ratio_to_ref"] = r["cpu_seconds"] / ref["cpu_seconds"]
    # aggregate rows (beta = "all"): mean seconds, worst stress error, mean agreement
    agg = []
    for N in (512, 5000):
        for m, tol in keys:
            sel = [r for r in out_rows if r["method"] == m and r["tolerance"] == tol and r["N"] == N]
            if not sel:
                continue
            a = {"method": m, "tolerance": tol, "beta": "all", "N": N,
                 "seconds": float(np.mean([r["seconds"] for r in sel])),
                 "cpu_seconds": float(np.mean([r["cpu_seconds"] for r in sel])),
                 "seconds_per_equilibrium": float(np.median([r["seconds_per_equilibrium"] for r in sel])),
                 "seconds_estimated": any(r.get("seconds_estimated") for r in sel)}
            errs = [r["stress_error"] for r in sel if "stress_error" in r]
            if errs:
                a["stress_error"] = max(errs)
                a["stress_error_rms"] = max(r["stress_error_rms"] for r in sel if "stress_error_rms" in r)
            ag = [r["sequence_agreement"] for r in sel if "sequence_agreement" in r]
            if ag:
                a["sequence_agreement"] = float(np.mean(ag))
                a["agreement_lower_bound"] = any(r.get("agreement_lower_bound") for r in sel)
            a["notes"] = (f"seconds, errors over betas {', '.join(format(r['beta'], 'g') for r in sel)}; "
                          f"agreement over betas "
                          f"{', '.join(format(r['beta'], 'g') for r in sel if 'sequence_agreement' in r) or 'none'}"
                          + ("; agreement is a lower bound (runs capped)" if a.get("agreement_lower_bound") else ""))
            agg.append(a)
    all_rows = out_rows + agg
    write_csv(Path(args.out + ".csv"), all_rows, notes_global + [f"skipped: {s}" for s in budget.skipped],
              args)
    plot(Path(args.out + ".png"), agg, out_rows)
    print_table(all_rows)
    log(f"\nskipped for the budget: {budget.skipped if budget.skipped else 'nothing'}")
    log(f"total wall time {budget.elapsed():.0f} s (budget {args.budget:.0f} s)")
    log(json.dumps({"rows": len(all_rows), "seconds": round(budget.elapsed(), 1),
                    "loop_check_identical": bool(same_events), "skipped": len(budget.skipped)}))


COLUMNS = ["method", "tolerance", "seconds", "stress_error", "sequence_agreement", "beta", "N",
           "n_reached", "seconds_per_equilibrium", "stress_error_rms", "d_mean_constricted_neighbors",
           "d_frac_neighbors_3plus", "d_largest_fraction", "notes",
           "cpu_seconds", "seconds_estimated", "seconds_measured", "seconds_median_seeds", "seconds_ratio_to_ref",
           "cpu_ratio_to_ref", "cpu_per_equilibrium", "equilibria", "first_difference", "first_step_difference",
           "stop_reason", "agreement_lower_bound", "unconverged", "residual_median", "residual_max",
           "stress_error_n25", "stress_error_n50", "stress_error_n100",
           "stress_error_rms_n25", "stress_error_rms_n50", "stress_error_rms_n100",
           "same_config_residual_n25", "same_config_residual_n50", "same_config_residual_n100",
           "stress_error_snapshots",
           "own_run_stress_error_n25", "own_run_stress_error_n50", "own_run_stress_error_n100",
           "metric_seeds", "d_mean_constricted_neighbors_sem", "d_frac_neighbors_3plus_sem",
           "d_largest_fraction_sem", "ref_mean_constricted_neighbors_sd", "ref_frac_neighbors_3plus_sd",
           "ref_largest_fraction_sd"]


def write_csv(path, rows, notes, args):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None or (isinstance(v, float) and not math.isfinite(v)) else
                            (f"{v:.6g}" if isinstance(v, float) else v)) for k, v in r.items()})
    meta = path.with_suffix(".notes.txt")
    meta.write_text("\n".join([f"speed_accuracy.py {' '.join(sys.argv[1:])}",
                               f"md dt = {args.md_dt}, b = 0.5; FIRE 2.0 defaults (dt 0.1, dt_max 1.0)"] + notes) + "\n")
    log(f"wrote {path} and {meta}")


def read_aggregates(path: Path) -> list[dict]:
    """The ``beta = all`` rows of a table this script wrote, with the types :func:`plot` uses."""
    with open(path, newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["beta"] == "all"]
    if not rows:
        raise ValueError("no aggregate (beta = all) rows")
    out = []
    for r in rows:
        a = {"method": r["method"], "tolerance": r["tolerance"], "N": int(r["N"]),
             "seconds": float(r["seconds"]), "seconds_estimated": r["seconds_estimated"] == "True"}
        if r["stress_error"] != "":
            a["stress_error"] = float(r["stress_error"])
        if r["sequence_agreement"] != "":
            a["sequence_agreement"] = float(r["sequence_agreement"])
            a["agreement_lower_bound"] = r["agreement_lower_bound"] == "True"
        out.append(a)
    return out


def _stagger(placed: list, x: float, y: float, log_y: bool) -> int:
    """Vertical label offset (points) that keeps a label off the labels already placed near
    ``(x, y)`` (within 0.3 decades in x, a label's length, and 0.15 decades, or 0.04, in y)."""
    near = sum(1 for px, py in placed if abs(math.log10(px / x)) < 0.3
               and (abs(math.log10(py / y)) < 0.15 if log_y else abs(py - y) < 0.04))
    placed.append((x, y))
    return 3 - 9 * near


def plot(path, agg, rows):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    style = {"newton": ("o", "C0"), "fire": ("s", "C1"), "md": ("^", "C2"), "md-2021": ("v", "C3"),
             "linear": ("D", "C4"), "linear-elastic": ("P", "C5"), "lammps-fire": ("*", "C6"),
             "lammps-cg": ("X", "C7")}
    fig, axes = plt.subplots(1, 2, figsize=(14, 6))
    floor = 1e-16
    placed = ([], [])  # labels already drawn per panel, for _stagger
    for a in agg:
        mk, col = style.get(a["method"], ("x", "k"))
        face = col if a["N"] == 512 else "none"
        tol = {"one step": "", "-": "", "energy_change": "2021 rule"}.get(a["tolerance"], a["tolerance"])
        label = tol + (" N=5000" if a["N"] == 5000 else "") + (" *" if a.get("seconds_estimated") else "")
        x = a["seconds"]
        err = a.get("stress_error")
        if err is not None:
            axes[0].scatter([x], [max(err, floor)], marker=mk, facecolors=face, edgecolors=col, s=70)
            dy = _stagger(placed[0], x, max(err, floor), True)
            axes[0].annotate(label, (x, max(err, floor)), fontsize=7, xytext=(5, dy), textcoords="offset points")
        if "sequence_agreement" in a:
            y = a["sequence_agreement"]
            axes[1].scatter([x], [y], marker=mk, facecolors=face, edgecolors=col, s=70)
            if a.get("agreement_lower_bound"):
                axes[1].annotate("", xy=(x, min(y + 0.12, 1.0)), xytext=(x, y),
                                 arrowprops=dict(arrowstyle="->", color=col))
            axes[1].annotate(label + (" (>=)" if a.get("agreement_lower_bound") else ""), (x, y), fontsize=7,
                             xytext=(5, _stagger(placed[1], x, y, False)), textcoords="offset points")
    handles = [Line2D([], [], marker=mk, color=col, ls="", label=m) for m, (mk, col) in style.items()]
    handles.append(Line2D([], [], marker="o", color="k", mfc="none", ls="", label="open: N = 5000"))
    axes[0].legend(handles=handles, fontsize=8, loc="center left")
    axes[0].set_xscale("log")
    axes[0].set_yscale("log")
    axes[0].set_xlabel("wall s per run to n = 100 (mean over beta; * = estimated)")
    axes[0].set_ylabel("max_i |sigma_i - sigma_ref,i|, same configuration")
    axes[0].set_title("stress error (worst of beta, n = 25/50/100);\nreference newton 1e-12 drawn at 1e-16",
                      fontsize=10)
    axes[1].set_xscale("log")
    axes[1].set_ylim(-0.05, 1.08)
    axes[1].set_xlabel("wall s per run to n = 100 (mean over beta)")
    axes[1].set_ylabel("sequence agreement (fraction before first difference)")
    axes[1].set_title("sequence agreement with the reference (mean over beta);\n"
                      "arrow: lower bound, the run was capped before any difference", fontsize=10)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    log(f"wrote {path}")


def print_table(rows):
    log("\nmethod          tol            beta    N     n   sec/run  s/eq     max|ds|   rms|ds|  agree  "
        "d<nbr>   d3plus  dlargest notes")
    for r in rows:
        log(f"{r['method']:<15} {str(r['tolerance']):<13} {str(r['beta'] if r['beta'] == 'all' else format(r['beta'], 'g')):>6} "
            f"{r['N']:>5} {str(r.get('n_reached', '')):>4} {fmt(r.get('seconds'), '8.2f'):>8} "
            f"{fmt(r.get('seconds_per_equilibrium'), '.3g'):>7} {fmt(r.get('stress_error'), '.2e'):>9} "
            f"{fmt(r.get('stress_error_rms'), '.2e'):>9} {fmt(r.get('sequence_agreement'), '.2f'):>5} "
            f"{fmt(r.get('d_mean_constricted_neighbors'), '+.3f'):>7} {fmt(r.get('d_frac_neighbors_3plus'), '+.3f'):>7} "
            f"{fmt(r.get('d_largest_fraction'), '+.3f'):>7} {r.get('notes', '')[:80]}")


if __name__ == "__main__":
    main()
