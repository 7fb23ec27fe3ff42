"""What loose equilibria change: the authors' 2021 scene with their relaxation rule vs exact Newton.

Sampling: by default both arms draw constrictions with the program's literal
sweeps (every active disk one uniform per sweep, sweeps repeated until one
constricts; ``--sampler sweep``), which has the same distribution as agf-net's
exact idle-skipping sampler (``--sampler exact``, :func:`agf_net.protocol.next_event`)
but couples two runs far more tightly under common random numbers: with the
inverse-CDF draw of ``next_event`` any change of the probabilities of order one
bin moves the chosen index, so loose and exact runs part at the first event.

Both arms start from the same initial network: the scene's strip, bonds and
tethers with the *program's* first relaxation (``first_relaxation="authors-md"``
of :func:`agf_net.sources.network_from_source`: damped MD stopped by the energy
rule; it reproduces the program's relaxed positions and its 971 active / 133
tethered disks).  Then, with common random numbers (the same run seed, hence
the same uniforms while the runs agree), every state is relaxed by

(a) ``loose``: the program's rule -- damped MD (velocity Verlet, dt 0.01,
    pairwise damping 0.5, masses (d_i0/d_small)^2 from the initial diameters),
    stopped when the pair energy changed by <= 1e-3 (relative) over 1000 steps
    (:class:`agf_net.solvers.md.DampedMDSolver`, ``stop_rule="energy_change"``);
    the protocol accepts the loose state as the program does;
(b) ``exact``: Newton to max|F| <= 1e-12.

Reported per seed: the first event at which the constricted particle differs
(and the first at which the protocol step differs), the overlap of the
constricted sets at the end, the residual max|F| of the loose states, their MD
steps and seconds, and, for each loose state, how far it is from the exact
equilibrium reached from it (max displacement, max |delta sigma|, whether the
ten most tensile active disks are the same, in the same order).

Writes ``validation/authors2021_loose_states.csv`` (one row per loose state),
``validation/authors2021_loose.csv`` (one row per seed) and
``validation/authors2021_loose.md``; rows are appended as the seeds finish, so a
stopped run keeps what it measured.  Slow: ~2000+ MD steps per relaxation.

Usage::

    nohup python validation/authors2021_loose.py --seeds 0 1 2 --n-target 194 > loose.log 2>&1 &
"""
from __future__ import annotations

import argparse
import math
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))

from agf_net import mechanics as mech  # noqa: E402
import agf_net.run as runmod  # noqa: E402
from agf_net.network import ACTIVE, CONSTRICTED  # noqa: E402
from agf_net.protocol import literal_step  # noqa: E402
from agf_net.run import run_protocol  # noqa: E402
from agf_net.scene import load_scene  # noqa: E402
from agf_net.solvers import METHODS, register  # noqa: E402
from agf_net.solvers.md import DampedMDSolver  # noqa: E402
from agf_net.solvers.newton import NewtonSolver  # noqa: E402
from agf_net.sources import masses, network_from_source  # noqa: E402

LOG: list = []  # per loose state, filled by LooseMD
MASSES = None  # initial-diameter masses, set once the network is known
DEADLINE = math.inf  # perf_counter() after which the loose arm stops (partial results kept)


class TimeLimit(Exception):
    pass


def sweep_event(P, rng):
    """The program's sampling: literal sweeps until at least one disk constricts (same law as next_event)."""
    P = np.asarray(P, dtype=np.float64)
    if P.size == 0 or not np.any(P > 0):
        return -1, np.zeros(0, dtype=np.int64)
    idle = 0
    while True:
        chosen = literal_step(P, rng)
        if chosen.size:
            return idle, chosen
        idle += 1


class LooseMD:
    """The program's relaxation; every state it stops at is accepted (``converged`` = stopped by a rule)."""

    method = "md-energy"

    def __init__(self, ftol: float = 1e-12, **_):
        self.inner = DampedMDSolver(ftol=ftol, dt=0.01, damping=0.5, masses=MASSES, stop_rule="energy_change",
                                    energy_rtol=1e-3, window=1000, maxsteps=500_000)
        self.exact = NewtonSolver(ftol=1e-12, certify_end=False)  # as in a run

    def minimize(self, net):
        if time.perf_counter() > DEADLINE:
            raise TimeLimit()
        res = self.inner.minimize(net)
        stopped = res.stats.get("stopped_by")
        row = {"steps": res.iterations, "md_seconds": res.stats["seconds"], "max_force": res.max_force,
               "stopped_by": stopped}
        # distance of the loose state to the exact equilibrium reached from it (does not affect the run)
        ex = self.exact.minimize(res.network)
        if ex.converged:
            u = ex.network.pos - res.network.pos
            s_loose = mech.particle_stress(res.network)
            s_exact = mech.particle_stress(ex.network)
            act = np.flatnonzero(net.state == ACTIVE) if net.state is not None else np.arange(net.n)
            top_l = act[np.argsort(-s_loose[act], kind="stable")[:10]]
            top_e = act[np.argsort(-s_exact[act], kind="stable")[:10]]
            row.update({"max_displacement": float(np.sqrt(np.max(np.einsum("ij,ij->i", u, u)))),
                        "max_stress_diff": float(np.max(np.abs(s_loose - s_exact))),
                        "active_max_stress_diff": float(np.max(np.abs(s_loose[act] - s_exact[act]))) if act.size else 0.0,
                        "top10_same_order": bool(np.array_equal(top_l, top_e)),
                        "top10_same_set": bool(set(top_l.tolist()) == set(top_e.tolist()))})
        LOG.append(row)
        res.converged = stopped in ("energy_change", "force")
        return res


def run_arm(net, scene, solver: str, seed: int, n_target: int):
    """Events [(step, particle), ...] in order, seconds, and whether the run was cut by the time limit."""
    sc = {k: dict(v) for k, v in scene.items()}
    sc["run"].update({"solver": solver, "seed": seed, "n_target": n_target, "snapshots": []})
    events = []
    prev = [None]
    last = [None]

    def observer(kind, frame):  # events from the states, so that a cut run keeps them
        if kind != "equilibrium":
            return
        last[0] = frame.network
        con = frame.network.state == CONSTRICTED
        if prev[0] is not None:
            events.extend((frame.step, int(i)) for i in np.flatnonzero(con & ~prev[0]))
        prev[0] = con

    t0 = time.perf_counter()
    cut = False
    try:
        run_protocol(net, sc, observers=[observer])
    except TimeLimit:
        cut = True
    return events, time.perf_counter() - t0, cut, last[0]


CHAIN_KEYS = ("mean_constricted_neighbors", "frac_neighbors_3plus", "largest_fraction", "n_components",
              "mean_asphericity", "bond_order_cos2")


def chain_stats(net) -> dict:
    from agf_net.analysis import snapshot_metrics

    m = snapshot_metrics(net)
    return {k: m.get(k) for k in CHAIN_KEYS}


def compare(ev_a, ev_b):
    """First event index whose particle differs, and first whose step differs (None if none)."""
    k_part = k_step = None
    for k, (a, b) in enumerate(zip(ev_a, ev_b)):
        if k_part is None and a[1] != b[1]:
            k_part = k
        if k_step is None and a != b:
            k_step = k
        if k_part is not None and k_step is not None:
            break
    return k_part, k_step


def append_csv(path: Path, rows: list, fresh: bool):
    if not rows:
        return
    mode = "w" if fresh or not path.exists() else "a"
    with open(path, mode, newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        if mode == "w":
            w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(REPO / "examples" / "authors-2021.toml"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--n-target", type=int, default=194, help="constricted count to reach (194 = 20%% of 971)")
    ap.add_argument("--prefix", default=str(HERE / "authors2021_loose"))
    ap.add_argument("--sampler", choices=("sweep", "exact"), default="sweep")
    ap.add_argument("--max-hours", type=float, default=3.0, help="wall-time limit of the whole script")
    args = ap.parse_args(argv)
    global MASSES, DEADLINE
    DEADLINE = time.perf_counter() + 3600.0 * args.max_hours
    if args.sampler == "sweep":
        runmod.next_event = sweep_event
    scene = load_scene(args.scene)
    if not Path(scene["packing"]["source"]).is_file():
        print(f"authors2021_loose: data not found: {scene['packing']['source']}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    net, info = network_from_source(scene, first_relaxation="authors-md")
    fr = info["first_relaxation"]
    print(f"initial network (program's first relaxation, {fr['iterations']} MD steps, max|F| = "
          f"{fr['max_force']:.3e}, {time.perf_counter() - t0:.1f} s): {info['n_disks']} disks, "
          f"{info['n_bonds']} bonds, {info['n_active']} active, {info['n_tethered']} tethered", flush=True)
    strip_ref = Path(scene["packing"]["source"]).with_name("strip.npz")
    ref_diff = None
    if strip_ref.is_file():
        with np.load(strip_ref) as d:
            ref_diff = float(np.max(np.hypot(*(net.pos - d["pos_relaxed"]).T)))
        print(f"  max |r - r_program| after the first relaxation: {ref_diff:.2e}", flush=True)
    MASSES = masses(net.diam)
    if "md-energy" not in METHODS:
        register("md-energy", LooseMD)
    # keep the first relaxation's bookkeeping out of the per-state log
    states_csv = Path(args.prefix + "_states.csv")
    seeds_csv = Path(args.prefix + ".csv")
    fresh = True
    summaries = []
    exact_sets = {}
    for seed in args.seeds:
        LOG.clear()
        if time.perf_counter() > DEADLINE:
            print(f"time limit reached before seed {seed}", flush=True)
            break
        ev_e, sec_e, _, last_e = run_arm(net, scene, "newton", seed, args.n_target)
        print(f"seed {seed}: exact arm n = {len(ev_e)} in {sec_e:.1f} s", flush=True)
        exact_sets[seed] = {p for _, p in ev_e}
        ev_l, sec_l, cut, last_l = run_arm(net, scene, "md-energy", seed, args.n_target)
        print(f"seed {seed}: loose arm n = {len(ev_l)} in {sec_l:.1f} s ({len(LOG)} MD relaxations)"
              + (" -- cut by the time limit" if cut else ""), flush=True)
        if not LOG:
            break
        k_part, k_step = compare(ev_l, ev_e)
        set_l = {p for _, p in ev_l}
        set_e = {p for _, p in ev_e[:len(ev_l)]}
        mf = np.array([r["max_force"] for r in LOG])
        steps = np.array([r["steps"] for r in LOG])
        secs = np.array([r["md_seconds"] for r in LOG])
        disp = np.array([r.get("max_displacement", np.nan) for r in LOG])
        dsig = np.array([r.get("max_stress_diff", np.nan) for r in LOG])
        same_order = np.array([r.get("top10_same_order", False) for r in LOG])
        same_set = np.array([r.get("top10_same_set", False) for r in LOG])
        s = {"seed": seed, "sampler": args.sampler, "n_target": args.n_target, "cut_by_time_limit": cut,
             "events_loose": len(ev_l), "events_exact": len(ev_e),
             "first_particle_diff_event": -1 if k_part is None else k_part + 1,
             "first_step_diff_event": -1 if k_step is None else k_step + 1,
             "common_constricted": len(set_l & set_e),
             "jaccard": len(set_l & set_e) / max(len(set_l | set_e), 1),
             "loose_states": len(LOG), "loose_maxF_median": float(np.median(mf)), "loose_maxF_min": float(mf.min()),
             "loose_maxF_max": float(mf.max()), "md_steps_median": float(np.median(steps)),
             "md_steps_max": int(steps.max()), "md_seconds_median": float(np.median(secs)),
             "loose_arm_seconds": sec_l, "exact_arm_seconds": sec_e,
             "max_disp_to_exact_median": float(np.nanmedian(disp)), "max_disp_to_exact_max": float(np.nanmax(disp)),
             "max_dsigma_median": float(np.nanmedian(dsig)), "max_dsigma_max": float(np.nanmax(dsig)),
             "top10_same_order_fraction": float(same_order.mean()), "top10_same_set_fraction": float(same_set.mean())}
        for k, v in chain_stats(last_e).items():
            s[f"exact_{k}"] = v
        for k, v in chain_stats(last_l).items():
            s[f"loose_{k}"] = v
        summaries.append(s)
        print(json.dumps(s), flush=True)
        append_csv(states_csv, [{"seed": seed, "state": k, **r} for k, r in enumerate(LOG)], fresh)
        append_csv(seeds_csv, [s], fresh)
        fresh = False
        write_md(Path(args.prefix + ".md"), summaries, info, ref_diff, args, baseline(exact_sets))
    return 0


def baseline(sets: dict) -> list:
    """Overlap of the constricted sets of exact runs with different seeds: what 'unrelated' looks like."""
    keys = sorted(sets)
    out = []
    for i, a in enumerate(keys):
        for b in keys[i + 1:]:
            A, B = sets[a], sets[b]
            out.append((a, b, len(A & B), len(A & B) / max(len(A | B), 1)))
    return out


def write_md(path: Path, summaries, info, ref_diff, args, base=()):
    fr = info["first_relaxation"]
    L = ["# What loose equilibria change (authors' 2021 scene)", "",
         f"`validation/authors2021_loose.py --seeds {' '.join(map(str, args.seeds))} --n-target {args.n_target} "
         f"--sampler {args.sampler}`; "
         f"{info['n_disks']} disks, {info['n_bonds']} bonds, {info['n_active']} active, {info['n_tethered']} tethered.", "",
         f"Common start: the program's first relaxation (damped MD, energy rule: {fr['iterations']} steps, "
         f"max|F| = {fr['max_force']:.2e})"
         + (f", which reproduces the program's relaxed positions to {ref_diff:.1e} d_small" if ref_diff is not None else "")
         + ". Then per state: loose = the program's damped MD with its energy-change stop; exact = Newton to 1e-12. "
           "Two details differ from the program (a helper's reading of its `main.f`, twentieth session): "
           "the loose arm relaxes state 0 once more (8000 MD steps; the program takes its stresses right "
           "after its first relaxation: active-disk stresses then differ by up to 0.041, disks by up to "
           "0.11 d_small, and the top-5 tensile order changes), and every MD relaxation starts from zero "
           "velocities (the program keeps them between relaxations). "
           "Same run seed in both arms (common random numbers).", "",
         "| seed | first event with another particle | first event with another step | common constricted at end | "
         "loose max\\|F\\| median (range) | MD steps median | s per MD relaxation | loose->exact max disp median (max) | "
         "max \\|d sigma\\| median (max) | top-10 same order |",
         "|---:|---:|---:|---:|---|---:|---:|---|---|---:|"]
    for s in summaries:
        L.append(f"| {s['seed']} | {s['first_particle_diff_event']} | {s['first_step_diff_event']} | "
                 f"{s['common_constricted']}/{s['events_loose']}{' (cut)' if s['cut_by_time_limit'] else ''} "
                 f"(Jaccard {s['jaccard']:.2f}) | "
                 f"{s['loose_maxF_median']:.1e} ({s['loose_maxF_min']:.1e}-{s['loose_maxF_max']:.1e}) | "
                 f"{s['md_steps_median']:.0f} | {s['md_seconds_median']:.2f} | "
                 f"{s['max_disp_to_exact_median']:.3f} ({s['max_disp_to_exact_max']:.3f}) | "
                 f"{s['max_dsigma_median']:.3f} ({s['max_dsigma_max']:.3f}) | {s['top10_same_order_fraction']:.0%} |")
    L += ["", "`first event ...`: 1-based index in the event list (-1: never, within the run). "
          "`common constricted`: disks constricted in both arms among the first as many events as the loose "
          "arm reached. "
          "Loose max|F| is in eps/d_small; displacements in d_small.", ""]
    if base:
        L += ["Baseline, exact runs with different seeds (unrelated sequences): "
              + "; ".join(f"seeds {a}/{b}: {c} common (Jaccard {j:.2f})" for a, b, c, j in base) + ".", ""]
    if summaries and "exact_mean_constricted_neighbors" in summaries[0]:
        L += ["## Chain statistics at the end of each arm", "",
              "| statistic | exact: mean ± sd over seeds | loose: mean ± sd | mean of (loose - exact) |",
              "|---|---|---|---|"]
        verdicts = []
        for k in CHAIN_KEYS:
            e = np.array([s[f"exact_{k}"] for s in summaries if s.get(f"exact_{k}") is not None], float)
            lo = np.array([s[f"loose_{k}"] for s in summaries if s.get(f"loose_{k}") is not None], float)
            if e.size == 0 or lo.size != e.size:
                continue
            sd_e = e.std(ddof=1) if e.size > 1 else float("nan")
            sd_l = lo.std(ddof=1) if lo.size > 1 else float("nan")
            d = float(np.mean(lo - e))
            L.append(f"| `{k}` | {e.mean():.3f} ± {sd_e:.3f} | {lo.mean():.3f} ± {sd_l:.3f} | {d:+.3f} |")
            if np.isfinite(sd_e):
                verdicts.append((k, abs(d) > 2 * max(sd_e, sd_l)))
        beyond = [k for k, b in verdicts if b]
        L += ["", "Verdict: " + ("the loose and exact arms differ beyond twice the seed-to-seed spread in "
                                + ", ".join(f"`{k}`" for k in beyond) if beyond else
                                "no chain statistic differs between the loose and exact arms by more than twice "
                                "its seed-to-seed spread")
              + f" ({len(summaries)} seeds). The constriction *sequences* part within the first events, so the "
              "loose program does not reproduce the exact model's individual realisations; whether its "
              "ensemble statistics (the published conclusions rest on such patterns) agree is what this table "
              "tests.", ""]
    path.write_text("\n".join(L) + "\n")


if __name__ == "__main__":
    sys.exit(main())
