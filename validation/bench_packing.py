"""Benchmark of :func:`agf_net.packing.jammed_packing` (wall time, minimisations, result quality).

Usage::

    python validation/bench_packing.py                 # N = 512 and 5000
    python validation/bench_packing.py --n 50000       # one size (may take long: run with nohup)
    python validation/bench_packing.py --n 512 5000 50000 --seed 1 2
    python validation/bench_packing.py --n 5000 --method legacy   # force one path
    python validation/bench_packing.py --n 50000 --max-minimizations 3   # stop after 3 trials
    python validation/bench_packing.py --n 50000 --save-network   # keep it for bench_equilibrium.py
    python validation/bench_packing.py --n 50000 --checkpoint /tmp/ck   # every trial's state to /tmp/ck
    python validation/bench_packing.py --n 50000 --resume /tmp/ck/n50000_seed1_trial07.npz
    python validation/bench_packing.py --n 50000 --window 5e-6 1e-5 --out /tmp/w.csv   # another window

Prints one row per packing (N, seed, method, seconds, minimisations, phi, E/N,
max|F|, ftol, stable, converged, factorisations, L-BFGS and Newton iterations)
and writes them to ``validation/bench_packing.csv``;
rows already in the file for other (N, seed) pairs are kept, so sizes can be
run separately.  ``--max-minimizations`` stops a long run after that many trials;
its row then shows ``converged = False`` and the state reached (the last trial's
costs are in the totals).  Each trial minimisation is reported on stderr as it ends.
Timings are wall-clock on whatever else the machine is running.
``--save-network`` writes each packing's network of the default scene (bonds, active stripe)
to ``validation/_work/sa_init_n{N}_p{seed}_px.<code digest>.npz``, the cache that
``bench_equilibrium.py --sizes N`` and ``speed_accuracy.py`` start from (not committed; the
digest of the package's code in the name, ``workcache.py``, retires it when the code changes).
``--checkpoint DIR`` writes each trial's end state (unit positions, positions, phi, L, kind, E/N,
max|F|) to ``DIR/n{N}_seed{S}_trial{k:02d}.npz`` as it ends; ``--resume FILE`` continues a staged
run from such a file (bit for bit as the run would have gone on; its seconds and totals then count
from the resumed trial).  ``--window LOW HIGH`` asks for another energy window ``LOW <= E/N <= HIGH``
(``jammed_packing(e_low=, e_high=)``; default ``1e-14 2e-14``); the CSV records the window of each row.
"""
from __future__ import annotations

import argparse
import csv
import os
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agf_net import mechanics as mech  # noqa: E402
from agf_net.errors import InputError  # noqa: E402
from agf_net.packing import jammed_packing  # noqa: E402

FIELDS = ["n", "seed", "method", "e_low", "e_high", "seconds", "minimizations", "phi", "energy_per_disk",
          "max_force", "ftol", "stable", "converged", "factorizations", "lbfgs_iterations", "newton_iterations",
          "date", "host"]


def save_network_of(p, n: int, seed: int) -> Path:
    """The default scene's network on packing ``p``, where the benchmarks look for it."""
    from agf_net.io import save_network
    from agf_net.run import network_from_packing

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from speed_accuracy import initial_path, scene_for

    path = initial_path(n, seed)
    path.parent.mkdir(exist_ok=True)
    save_network(network_from_packing(p, scene_for(n=n, seed=seed)), path)
    return path


def checkpointer(directory: Path, n: int, seed: int, first: int = 1):
    """An ``observer`` for :func:`jammed_packing` that writes every trial's state to
    ``directory/n{N}_seed{S}_trial{k:02d}.npz`` (unit positions, positions, phi, L, kind, E/N,
    max|F|, ftol, seconds, the trial number k, whether it is a resumed trial's record, and the
    continuation rounds that led to it), each file
    complete or absent (written aside, then renamed); the checkpoint a run is resumed from is not
    overwritten.  ``first`` is the number of the run's first trial (of a resumed run: the
    resumed trial's), so that a resumed run continues the numbering instead of overwriting."""
    directory.mkdir(parents=True, exist_ok=True)

    def observe(count, trial):
        k = first + count - 1
        path = directory / f"n{n}_seed{seed}_trial{k:02d}.npz"
        resumed = bool(trial.get("resumed", False))
        if resumed and path.exists():
            return  # the file the run was resumed from: keep it, with its trial's own seconds
        tmp = path.with_name(path.stem + ".part.npz")
        np.savez(tmp, unit=trial["unit"], pos=trial["pos"], phi=trial["phi"], L=trial["L"],
                 kind=trial["kind"], energy_per_disk=trial["energy_per_disk"],
                 max_force=trial["max_force"], ftol=trial["ftol"], seconds=trial["seconds"], trial=k,
                 resumed=resumed, continued=int(trial.get("continued", 0)))
        os.replace(tmp, path)
    return observe


def trial_number(record, path: Path) -> int | None:
    """The trial number of a checkpoint: its ``trial`` entry, else the ``_trial{k}`` of its name."""
    if "trial" in record:
        return int(record["trial"])
    m = re.search(r"_trial(\d+)", path.name)
    return int(m.group(1)) if m else None


def run_one(n: int, seed: int, quiet: bool = False, method: str = "auto", max_minimizations: int | None = None,
            save: bool = False, checkpoint: Path | None = None, resume=None, first: int = 1,
            window: tuple = (1e-14, 2e-14)) -> dict:
    t0 = time.perf_counter()

    def progress(count, phi, e):
        if not quiet:
            print(f"  [N={n} seed={seed}] trial {first + count - 1}: phi = {phi:.10f}  E/N = {e:.3e}  "
                  f"({time.perf_counter() - t0:.1f} s)", file=sys.stderr, flush=True)

    observer = None if checkpoint is None else checkpointer(checkpoint, n, seed, first)
    p = jammed_packing(n, np.random.default_rng(seed), progress=progress, method=method,
                       max_minimizations=max_minimizations, observer=observer, resume=resume,
                       e_low=window[0], e_high=window[1])
    if save:
        print(f"  [N={n} seed={seed}] network saved to {save_network_of(p, n, seed)}"
              + ("" if p.converged else " (the packing is NOT converged)"), file=sys.stderr, flush=True)
    used = "staged" if "factorizations" in (p.trials[0] if p.trials else {}) else "legacy"
    if not quiet:
        for k, t in enumerate(p.trials, first):
            print(f"  [N={n} seed={seed}] trial {k}: {t['kind']:8s} phi = {t['phi']:.10f}  E/N = "
                  f"{t['energy_per_disk']:.3e}  max|F| = {t['max_force']:.1e}  L-BFGS {t['lbfgs_iterations']}, "
                  f"predictor {t.get('predictor_iterations', 0)}, Newton {t['newton_iterations']}, "
                  f"polish {t['polish_iterations']} iterations, factorisations {t.get('factorizations', '-')}, "
                  f"{t['seconds']:.1f} s", file=sys.stderr, flush=True)
    # independent check of the returned state
    net = p.repulsive_network()
    E, F = mech.energy_forces(net.pos, net, mech.PairList(net))
    return {"n": n, "seed": seed, "method": used, "e_low": f"{window[0]:.1e}", "e_high": f"{window[1]:.1e}",
            "seconds": round(p.seconds, 2), "minimizations": p.minimizations,
            "phi": f"{p.phi:.8f}", "energy_per_disk": f"{E / n:.4e}", "max_force": f"{mech.max_force(F):.2e}",
            "ftol": f"{p.ftol:.1e}", "stable": p.stable, "converged": p.converged,
            "factorizations": sum(t.get("factorizations", 0) for t in p.trials) if used == "staged" else "",
            "lbfgs_iterations": sum(t["lbfgs_iterations"] for t in p.trials),
            "newton_iterations": sum(t["newton_iterations"] + t["polish_iterations"] + t.get("predictor_iterations", 0)
                                     for t in p.trials),
            "date": time.strftime("%Y-%m-%d %H:%M"), "host": f"{platform.node()} ({os.cpu_count()} cpu)"}


def write_csv(path: Path, rows: list[dict]) -> None:
    old = []
    if path.exists():
        with open(path, newline="") as fh:
            old = list(csv.DictReader(fh))
    def key(r):  # rows of the default window written before the window had columns have none
        return (str(r["n"]), str(r["seed"]), str(r.get("method") or "legacy"),
                r.get("e_low") or "1.0e-14", r.get("e_high") or "2.0e-14")
    done = {key(r) for r in rows}
    keep = [r for r in old if key(r) not in done]
    allrows = sorted(keep + rows, key=lambda r: (int(r["n"]), int(r["seed"])))
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(allrows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[512, 5000], help="system sizes (default 512 5000)")
    ap.add_argument("--seed", type=int, nargs="+", default=[1], help="seeds (default 1)")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "bench_packing.csv")
    ap.add_argument("--quiet", action="store_true", help="no per-trial lines on stderr")
    ap.add_argument("--method", default="auto", choices=["auto", "legacy", "staged"],
                    help="jammed_packing(method=...); auto: staged from N = 5000 on")
    ap.add_argument("--max-minimizations", type=int, default=None,
                    help="jammed_packing(max_minimizations=...) (default: the package's, 40 on the legacy "
                         "path, 60 on the staged one); fewer stops a long run early")
    ap.add_argument("--save-network", action="store_true",
                    help="write each packing's default-scene network to validation/_work/ (for bench_equilibrium.py)")
    ap.add_argument("--checkpoint", type=Path, default=None, metavar="DIR",
                    help="write every trial's state to DIR (n{N}_seed{S}_trial{k}.npz), e.g. for long runs")
    ap.add_argument("--resume", type=Path, default=None, metavar="FILE",
                    help="continue a staged run from a --checkpoint file (one --n and --seed)")
    ap.add_argument("--window", type=float, nargs=2, default=[1e-14, 2e-14], metavar=("LOW", "HIGH"),
                    help="energy window LOW <= E/N <= HIGH of the packing (default 1e-14 2e-14)")
    args = ap.parse_args(argv)
    resume = None
    if args.resume is not None:
        if len(args.n) != 1 or len(args.seed) != 1:
            print("bench_packing: --resume needs exactly one --n and one --seed", file=sys.stderr)
            return 2
        try:
            resume = dict(np.load(args.resume))
        except (OSError, ValueError) as exc:
            print(f"bench_packing: cannot read checkpoint {args.resume}: {exc}", file=sys.stderr)
            return 2
        first = trial_number(resume, args.resume)
        if first is None and args.checkpoint is not None:
            print(f"bench_packing: {args.resume} has no trial number: cannot continue its checkpoints",
                  file=sys.stderr)
            return 2
    first = 1 if resume is None else (first or 1)
    rows = []
    header = f"{'N':>7} {'seed':>4} {'seconds':>9} {'minim.':>6} {'phi':>10} {'E/N':>10} {'max|F|':>9} {'ftol':>8} {'stable':>6} {'conv':>5}"
    print(header, flush=True)
    for n in args.n:
        for seed in args.seed:
            try:
                r = run_one(n, seed, args.quiet, args.method, args.max_minimizations, args.save_network,
                            args.checkpoint, resume, first, tuple(args.window))
            except InputError as exc:
                print(f"bench_packing: {exc}", file=sys.stderr)
                return 2
            rows.append(r)
            print(f"{r['n']:>7} {r['seed']:>4} {r['seconds']:>9.2f} {r['minimizations']:>6} {r['phi']:>10.10} "
                  f"{r['energy_per_disk']:>10} {r['max_force']:>9} {r['ftol']:>8} {str(r['stable']):>6} "
                  f"{str(r['converged']):>5}", flush=True)
            write_csv(args.out, rows)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
