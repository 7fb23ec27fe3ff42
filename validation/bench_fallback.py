"""Benchmark: the two stages of ``agf_net.solvers.fallback`` on random overlapping starts.

The large starts of ``validation/fuzz_newton.py`` (256 disks at uniform random positions,
packing fraction uniform in [0.7, 1], ``--seed``): each is relaxed by ``NewtonSolver()`` (the
default 100 iterations, as ``agf-net relax``); where that fails, both ways on from its end
point are timed once each (they are deterministic in their steps):

* ``continued``: the fallback's first stage, Newton for up to ``CONTINUE_ITERATIONS`` (1000);
* ``fire_newton``: its second stage alone, FIRE to 1e-6 and Newton (500 iterations, trust
  radius 0.1), the fallback before the seventeenth session.

    OMP_NUM_THREADS=1 .venv/bin/python validation/bench_fallback.py [--seed 0] [--starts 20]

Prints a table and writes ``validation/bench_fallback.csv``.  About 2 minutes (FIRE's part).
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import fuzz_newton  # noqa: E402
from agf_net import Network, build_bonds  # noqa: E402
from agf_net.blas import single_threaded  # noqa: E402
from agf_net.solvers import CONTINUE_ITERATIONS, FIRESolver, NewtonSolver  # noqa: E402


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--starts", type=int, default=20)
    ap.add_argument("--out", default=str(HERE / "bench_fallback.csv"))
    args = ap.parse_args(argv)
    if args.starts < 1:
        print("error: --starts must be at least 1", file=sys.stderr)
        return 2
    rows = []
    with single_threaded():
        for trial, _, pos, diam, box, cut in fuzz_newton.large_starts(args.seed, args.starts):
            net = Network(pos, diam, build_bonds(pos, diam, box, cutoff=cut), box)
            first = NewtonSolver().minimize(net)
            if first.converged:
                continue
            cont, t_cont = timed(lambda: NewtonSolver(maxiter=CONTINUE_ITERATIONS).minimize(first.network))

            def fire_newton():
                fire = FIRESolver(ftol=1e-6).minimize(first.network)
                return fire, NewtonSolver(maxiter=500, max_step=0.1).minimize(fire.network)
            (fire, fn), t_fn = timed(fire_newton)
            rows.append({"trial": trial, "continued_converged": cont.converged,
                         "continued_iterations": cont.iterations, "continued_s": round(t_cont, 4),
                         "continued_energy": cont.energy, "fire_steps": fire.iterations,
                         "fire_newton_iterations": fn.iterations, "fire_newton_converged": fn.converged,
                         "fire_newton_s": round(t_fn, 4), "fire_newton_energy": fn.energy})
    if not rows:
        print("every start converged within Newton's 100 iterations: nothing to compare")
        return 0
    tmp = Path(args.out + ".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    tmp.replace(args.out)
    print(f"{'trial':>5} {'cont. it':>8} {'cont. s':>8} {'FIRE steps':>10} {'FIRE+N s':>9}  same energy")
    for r in rows:
        same = abs(r["continued_energy"] - r["fire_newton_energy"]) <= 1e-9 * max(1.0, abs(r["fire_newton_energy"]))
        print(f"{r['trial']:>5} {r['continued_iterations']:>8} {r['continued_s']:>8.3f} {r['fire_steps']:>10} "
              f"{r['fire_newton_s']:>9.3f}  {same}")
    tc = sum(r["continued_s"] for r in rows)
    tf = sum(r["fire_newton_s"] for r in rows)
    nc = sum(r["continued_converged"] for r in rows)
    nf = sum(r["fire_newton_converged"] for r in rows)
    print(f"{len(rows)} of {args.starts} starts needed more than 100 Newton iterations; continued Newton: "
          f"{nc} converged, {tc:.2f} s in all; FIRE + Newton: {nf} converged, {tf:.2f} s "
          f"(ratio {tf / tc:.1f}); wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
