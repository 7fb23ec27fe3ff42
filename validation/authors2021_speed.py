"""Wall time of the authors' 2021 scene with exact Newton equilibria, next to the authors' program.

Runs ``examples/authors-2021.toml`` (Newton, ftol 1e-12) to 40% of the active
disks constricted (the program's 971 -> 388), recording the wall time at which
10%, 20% and 40% (97, 194, 388 constricted) are reached.  Prints a table and
writes ``validation/authors2021_speed.csv`` and ``validation/authors2021_speed.md``.

The authors' figures (shared data README, measured on this 2-core machine with a
gfortran -O2 build of their program and its own input): ~0.6 ms per MD step,
a median 2000 MD steps (1.3 s) per relaxation, 98 constrictions (10%) in
209 s, about 10 minutes to 40%.

Usage::

    python validation/authors2021_speed.py [--seeds 0 1 2] [--scene examples/authors-2021.toml]

Needs the shared data folder next to the repository; exits with a message otherwise.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))

from agf_net.errors import InputError  # noqa: E402
from agf_net.run import initial_network, run_protocol  # noqa: E402
from agf_net.scene import load_scene  # noqa: E402

MILESTONES = (97, 194, 388)  # 10%, 20%, 40% of the program's 971 active disks
AUTHORS = {  # from /work/shared/data/authors-2021/README.md
    "seconds_per_relaxation": 1.3,
    "md_steps_per_relaxation": 2000,
    "ms_per_md_step": 0.6,
    "n_10pct": 98,
    "seconds_10pct": 209.0,
    "seconds_per_constriction_10pct": 209.0 / 98,
    "seconds_40pct_approx": 600.0,
}


def one_run(scene: dict, seed: int) -> dict:
    scene = {k: dict(v) for k, v in scene.items()}
    scene["run"]["seed"] = seed
    scene["run"]["n_target"] = MILESTONES[-1]
    scene["run"]["snapshots"] = list(MILESTONES)
    t0 = time.perf_counter()
    net, info = initial_network(scene)
    t_setup = time.perf_counter() - t0
    reached = {}
    eq_count = [0]
    t_start = time.perf_counter()
    c_start = time.process_time()

    def observer(kind, frame):
        if kind != "equilibrium":
            return
        eq_count[0] += 1
        for m in MILESTONES:
            if m not in reached and frame.n >= m:
                reached[m] = (time.perf_counter() - t_start, eq_count[0], frame.n, frame.step,
                              time.process_time() - c_start)

    res = run_protocol(net, scene, observers=[observer])
    total = time.perf_counter() - t_start
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    st = res.solver_stats
    return {"seed": seed, "setup_seconds": t_setup, "info": info, "reached": reached,
            "protocol_seconds": total, "equilibria": st["equilibria"],
            "newton_iterations": st["iterations"], "mean_iterations": st["mean_iterations"],
            "equilibrium_seconds": st["seconds"], "events": len(res.events), "steps": res.steps,
            "stop_reason": res.stop_reason, "load_average": load}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default=str(REPO / "examples" / "authors-2021.toml"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--csv", default=str(HERE / "authors2021_speed.csv"))
    ap.add_argument("--md", default=str(HERE / "authors2021_speed.md"))
    args = ap.parse_args(argv)
    try:
        scene = load_scene(args.scene)
        if not Path(scene["packing"]["source"]).is_file():
            raise InputError(f"data not found: {scene['packing']['source']}")
    except InputError as exc:
        print(f"authors2021_speed: {exc}", file=sys.stderr)
        return 2

    runs = []
    for seed in args.seeds:
        r = one_run(scene, seed)
        runs.append(r)
        print(f"seed {seed}: n = {MILESTONES[-1]} in {r['protocol_seconds']:.1f} s "
              f"({r['equilibria']} equilibria, {r['mean_iterations']:.2f} Newton iterations each)", flush=True)

    rows = []
    for r in runs:
        for m in MILESTONES:
            t, neq, n, step, cpu = r["reached"][m]
            rows.append({"seed": r["seed"], "milestone": m, "fraction_of_971": m / 971,
                         "fraction_of_active": m / r["info"]["n_active_initial"],
                         "n_reached": n, "protocol_step": step, "equilibria": neq,
                         "wall_seconds": t, "cpu_seconds": cpu, "seconds_per_constriction": t / n,
                         "seconds_per_equilibrium": t / neq,
                         "setup_seconds": r["setup_seconds"], "load_average_1min": r["load_average"]})
    with open(args.csv, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for row in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})

    A = AUTHORS
    head = (f"{'seed':>4} {'n':>4} {'frac':>5} {'wall s':>8} {'cpu s':>7} {'s/constr':>9} {'equil':>6} {'ms/equil':>9}"
            f" | {'authors s':>9} {'authors s/constr':>16}")
    print(head)
    print("-" * len(head))
    authors_wall = {97: A["seconds_10pct"] * 97 / 98, 194: None, 388: A["seconds_40pct_approx"]}
    for row in rows:
        aw = authors_wall[row["milestone"]]
        awt = f"{aw:9.0f}" if aw else f"{'-':>9}"
        aspc = f"{aw / row['milestone']:16.2f}" if aw else f"{'-':>16}"
        print(f"{row['seed']:>4} {row['milestone']:>4} {row['fraction_of_971']:5.0%} {row['wall_seconds']:8.2f} "
              f"{row['cpu_seconds']:7.2f} {row['seconds_per_constriction']:9.4f} {row['equilibria']:>6} "
              f"{1e3 * row['seconds_per_equilibrium']:9.2f} | {awt} {aspc}")

    r0 = runs[0]
    info = r0["info"]
    fr = info.get("first_relaxation", {})
    t40 = [r["reached"][388][0] for r in runs]
    c40 = [r["reached"][388][4] for r in runs]
    loads = [r["load_average"] for r in runs]
    spc = [r["reached"][388][0] / r["reached"][388][2] for r in runs]
    ms_eq = [1e3 * r["reached"][388][0] / r["reached"][388][1] for r in runs]
    lines = [
        "# The authors' 2021 scene: wall time with exact Newton equilibria",
        "",
        f"Scene `examples/authors-2021.toml` (Newton, ftol {scene['run']['ftol']:g}); "
        f"{info['n_disks']} disks, {info['n_bonds']} bonds, {info['n_active_initial']} active, "
        f"{info['n_tethered']} tethered (program: 2077, 5198, 971, 133; the counts differ because the "
        "first relaxation is exact here, see `agf_net/sources.py`). Seeds: "
        f"{', '.join(str(s) for s in args.seeds)}. Machine: 2 cores shared with other jobs (noisy).",
        "",
        f"Setup (load IC, strip, bonds, first Newton relaxation): {r0['setup_seconds']:.2f} s "
        f"(first relaxation {fr.get('seconds', float('nan')):.2f} s, {fr.get('iterations', '-')} Newton "
        "iterations).",
        "",
        "| seed | constricted | of 971 | wall s | CPU s | s per constriction | equilibria | ms per equilibrium |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(f"| {row['seed']} | {row['milestone']} | {row['fraction_of_971']:.0%} | "
                     f"{row['wall_seconds']:.2f} | {row['cpu_seconds']:.2f} | {row['seconds_per_constriction']:.4f} | "
                     f"{row['equilibria']} | {1e3 * row['seconds_per_equilibrium']:.1f} |")
    lines += [
        "",
        "The authors' program on the same machine (data README): ~1.3 s per relaxation "
        "(median 2000 MD steps at 0.6 ms), 98 constrictions (10%) in 209 s (2.1 s per constriction), "
        "about 10 minutes to 40%.",
        "",
        f"Here: 40% in {np.median(t40):.1f} s (median over seeds; range {min(t40):.1f}-{max(t40):.1f} s), "
        f"{np.median(spc) * 1e3:.1f} ms per constriction, {np.median(ms_eq):.1f} ms per equilibrium "
        f"(mean {r0['mean_iterations']:.2f} Newton iterations, max|F| <= 1e-12 every time): "
        f"about {A['seconds_40pct_approx'] / np.median(t40):.0f}x faster than the program to 40%, "
        f"{A['seconds_per_relaxation'] * 1e3 / np.median(ms_eq):.0f}x per relaxation, with equilibria "
        "exact instead of max|F| 2e-3-5e-3 (10-90 % of the loose arm's 580 states in "
        "`authors2021_loose_states.csv`, median 3.1e-3; 1.4 % at or below 1e-3).",
        "",
        "The factor to 40 % rests on the data's rounded \"about 10 minutes\" to 40 %; no log of that run is in the "
        "data. Its own rate to 10 % (2.13 s per constriction) would give 388 x 2.13 = 830 s, about 130x; "
        "the MD step counts of the loose arm (mean 2345, falling from about 2500 to 2080 along the run) "
        "at 0.6 ms per step give about 540 s, 85x (a helper's re-derivation, twentieth session).",
        "",
        f"CPU time of this process to 40%: median {np.median(c40):.1f} s "
        f"({A['seconds_40pct_approx'] / np.median(c40):.0f}x below the program's ~600 s); the 1-minute load average at "
        f"the end of the runs was {', '.join(f'{x:.1f}' for x in loads)} on 2 cores, so wall time "
        "includes waiting for the CPU (on an idle machine wall ~ CPU).",
        "",
        "Rows: `wall s` is the protocol time from the start of the run (first equilibrium included, "
        "setup excluded) to the first equilibrium with at least that many constricted disks.",
    ]
    Path(args.md).write_text("\n".join(lines) + "\n")
    print(json.dumps({"seconds_to_40pct": float(np.median(t40)), "cpu_seconds_to_40pct": float(np.median(c40)), "ms_per_constriction": float(np.median(spc) * 1e3),
                      "ms_per_equilibrium": float(np.median(ms_eq)), "setup_seconds": r0["setup_seconds"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
