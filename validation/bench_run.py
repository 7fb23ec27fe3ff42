"""Benchmark of the default run per constriction step, against LAMMPS FIRE on the same states.

The target of issue 3: one constriction step of the default run (N = 512, beta = 1e4, to
n = 100, Newton at 1e-12), everything included -- equilibrium, stresses, sampling -- should
cost at most half of one LAMMPS FIRE minimisation of the same network.

Protocol (one process, interleaved so that both sides see the same machine load):

* the default scene's network is built once (cached in ``validation/_work/``);
* ``--repeats`` times: the whole protocol (:func:`agf_net.run.run_protocol`, with the
  snapshot and GSD writers of ``agf-net run``, frames kept for figures) is timed, giving
  ms per equilibrium step = protocol wall time / equilibria;
  then LAMMPS FIRE (the tuned settings of ``validation/lammps_ref.py``) minimises
  ``--states`` of that run's constricted states (every k-th constriction, each from the
  previous equilibrium with the new diameters, exactly what the run's Newton solves);
  FIRE on the run's first 10 constricted states is timed right before and right after
  each run (from the second repeat on; the mean of the two brackets the run in time);
* the ratio reported is median(LAMMPS FIRE per minimisation) / median(run per step);
  the per-repeat ratios show the spread.  FIRE's cost grows along the run (its soft modes
  soften as constricted chains form: about 10 ms per minimisation for the first states,
  70-80 ms near n = 100), Newton's does not; so the ratio is also given against FIRE on the
  run's first 10 constricted states alone, the conservative comparison.

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python validation/bench_run.py [--repeats 5] [--states 20]

Prints a table and writes ``validation/bench_run.csv`` (one row per repeat).  Without
LAMMPS (``pip install lammps mpich`` into the venv) only the run side is measured, and only
into an explicit ``--out FILE`` (the committed CSV keeps its LAMMPS columns).
"""
from __future__ import annotations

import argparse
import csv
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from agf_net.io import load_network, save_network  # noqa: E402
from agf_net.run import initial_network, run_protocol  # noqa: E402
from agf_net.scene import default_scene  # noqa: E402


def default_network():
    from workcache import work_path

    path = work_path("default_initial_network")
    if path.is_file():
        return load_network(path)
    net, _ = initial_network(default_scene())
    save_network(net, path)
    return net


def timed_run(net, scene):
    """The protocol as ``agf-net run`` runs it: snapshots and the GSD trajectory written (to a
    temporary directory), every equilibrium kept for the figures (not drawn)."""
    import tempfile

    from agf_net.rundir import SnapshotWriter, TrajectoryWriter

    states = []

    def keep(kind, frame):
        if kind == "constriction":
            states.append(frame.network)

    with tempfile.TemporaryDirectory() as tmp:
        writers = [SnapshotWriter(Path(tmp)), TrajectoryWriter(Path(tmp) / "trajectory.gsd", net.box)]
        t0 = time.perf_counter()
        res = run_protocol(net, scene, observers=[keep] + writers, keep_frames=True)
        seconds = time.perf_counter() - t0
    equilibria = len(res.extremes)
    return res, seconds, equilibria, states


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--states", type=int, default=20, help="LAMMPS FIRE minimisations per repeat")
    ap.add_argument("--out", default=None, help="CSV to write (default validation/bench_run.csv, which "
                    "holds the LAMMPS columns: without LAMMPS an explicit --out is needed)")
    args = ap.parse_args(argv)
    if args.repeats < 1 or args.states < 1:
        print("error: --repeats and --states must be >= 1", file=sys.stderr)
        return 2
    try:
        from lammps_ref import LammpsSystem, LammpsUnavailable, lammps_minimize, load_lammps

        load_lammps()
        have_lammps = True
    except Exception as exc:  # LammpsUnavailable or an import problem
        if args.out is None:  # the committed CSV has the LAMMPS columns: do not replace it by fewer
            print(f"error: LAMMPS is not available ({str(exc).splitlines()[0]}); the committed "
                  "validation/bench_run.csv holds its columns: pass --out FILE to measure the run only",
                  file=sys.stderr)
            return 2
        print(f"LAMMPS not available ({exc}); measuring the run only", file=sys.stderr)
        have_lammps = False
    if args.out is None:
        args.out = str(HERE / "bench_run.csv")
    scene = default_scene()
    net = default_network()
    rows = []
    system = None
    first_events = None

    def fire_times(states, ks):
        times, fm = [], []
        for k in ks:
            system.update(states[k])
            out = lammps_minimize(system, "fire", scene["run"]["ftol"])
            times.append(out["seconds"])
            fm.append(out["max_force"])
        return times, fm

    early_states = None
    for rep in range(args.repeats):
        pre = None
        if have_lammps and early_states is not None:
            # FIRE on the first 10 states right before and right after the run: the pair brackets
            # the run in time, so a drift of the machine's load biases neither side
            pre, fm_pre = fire_times(early_states, range(len(early_states)))
        res, seconds, equilibria, states = timed_run(net, scene)
        events = [(e.step, e.particle) for e in res.events]
        if first_events is None:
            first_events = events
        elif events != first_events:
            print("error: the run is not reproducible between repeats", file=sys.stderr)
            return 1
        row = {"repeat": rep, "equilibria": equilibria, "n": res.final.n, "stop": res.stop_reason,
               "protocol_s": seconds, "ms_per_step": 1e3 * seconds / equilibria,
               "equilibrium_ms_median": 1e3 * res.solver_stats["seconds_per_state_median"]
               if "seconds_per_state_median" in res.solver_stats else float("nan")}
        if have_lammps:
            pick = np.linspace(0, len(states) - 1, min(args.states, len(states))).round().astype(int)
            if system is None:
                system = LammpsSystem(states[0], extra_diameters=0.6 * np.unique(net.diam))
                system.update(states[0])
                lammps_minimize(system, "fire", scene["run"]["ftol"])  # warm-up
            if early_states is None:
                early_states = states[:10]  # the first constrictions: networks close to the initial one
            post, fm_post = fire_times(early_states, range(len(early_states)))
            early = post if pre is None else [0.5 * (a + b) for a, b in zip(pre, post)]
            times, fmax = fire_times(states, pick)
            fmax += fm_post + ([] if pre is None else fm_pre)
            row.update({"lammps_fire_ms_median": 1e3 * statistics.median(times),
                        "lammps_fire_states": len(pick), "lammps_fire_max_force": max(fmax),
                        "fire_over_step": statistics.median(times) / (seconds / equilibria),
                        "lammps_fire_first10_ms_median": 1e3 * statistics.median(early),
                        "fire_first10_over_step": statistics.median(early) / (seconds / equilibria)})
        rows.append(row)
        msg = f"repeat {rep}: {equilibria} equilibria, {1e3 * seconds / equilibria:.2f} ms per step"
        if have_lammps:
            msg += (f"; LAMMPS FIRE {row['lammps_fire_ms_median']:.2f} ms per minimisation "
                    f"(median of {len(pick)} states across the run, max|F| <= "
                    f"{row['lammps_fire_max_force']:.1e}): ratio {row['fire_over_step']:.2f}; "
                    f"first 10 constrictions {row['lammps_fire_first10_ms_median']:.2f} ms: ratio "
                    f"{row['fire_first10_over_step']:.2f}")
        print(msg, flush=True)
    if system is not None:
        system.close()
    step = statistics.median(r["ms_per_step"] for r in rows)
    print(f"\ndefault run (N = {net.n}, {rows[0]['equilibria']} equilibria, stop: {rows[0]['stop']}): "
          f"{step:.2f} ms per step (median of {len(rows)} runs; runs: "
          + ", ".join(f"{r['ms_per_step']:.2f}" for r in rows) + ")")
    if have_lammps:
        fire = statistics.median(r["lammps_fire_ms_median"] for r in rows)
        print(f"LAMMPS FIRE on the same states: {fire:.2f} ms per minimisation -> ratio {fire / step:.2f} "
              f"(per-repeat ratios " + ", ".join(f"{r['fire_over_step']:.2f}" for r in rows)
              + "; target >= 2)")
        fire10 = statistics.median(r["lammps_fire_first10_ms_median"] for r in rows)
        print(f"LAMMPS FIRE on the run's first 10 constricted states (networks close to the initial one; "
              f"FIRE slows down as constricted chains soften the network): {fire10:.2f} ms -> ratio "
              f"{fire10 / step:.2f} (per-repeat " + ", ".join(f"{r['fire_first10_over_step']:.2f}" for r in rows)
              + f"; median of the per-repeat ratios "
              f"{statistics.median(r['fire_first10_over_step'] for r in rows):.2f})")
    stamp = {"date": time.strftime("%Y-%m-%d %H:%M"), "host": f"{platform.node()} ({os.cpu_count()} cpu)"}
    fields = list(rows[0]) + list(stamp)
    with open(args.out, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in (r | stamp).items()})
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
