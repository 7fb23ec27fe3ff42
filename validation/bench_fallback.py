"""Benchmark: the two stages of ``agf_net.solvers.fallback`` on starts where Newton fails.

Two sets of starts, each relaxed first by ``NewtonSolver()`` (the default 100 iterations, as
``agf-net relax``); where that fails, both ways on from its end point are timed once each
(they are deterministic in their steps):

* ``random-256``: the large starts of ``validation/fuzz_newton.py`` (256 disks at uniform
  random positions, packing fraction uniform in [0.7, 1], ``--seed``, ``--starts`` of them);
* ``compressed``: jammed packings (``jammed_packing(n, default_rng(seed)).network()``) with all
  diameters grown by 1.3 or 1.4 (bonds kept): n = 512, seeds 0-2, and n = 2048, seed 0
  (``--no-compressed`` skips them), where Newton creeps.

The two ways:

* ``continued``: the fallback's first stage (``_continue_newton``: Newton in blocks of 100
  iterations while each lowers max|F| by 20 %, at most 1000; it may decline at once);
* ``fire_newton``: its second stage alone, FIRE to 1e-6 and Newton (500 iterations, trust
  radius 0.1), the fallback before the seventeenth session.

The fallback's cost is that of ``continued``, plus that of ``fire_newton`` where ``continued``
did not converge (column ``fallback_s``).

    OMP_NUM_THREADS=1 .venv/bin/python validation/bench_fallback.py [--seed 0] [--starts 20]

Prints a table and writes ``validation/bench_fallback.csv``.  About 3 minutes (FIRE's part).
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import fuzz_newton  # noqa: E402
from agf_net import Network, build_bonds  # noqa: E402
from agf_net.blas import single_threaded  # noqa: E402
from agf_net.solvers import FIRESolver, NewtonSolver, _continue_newton  # noqa: E402


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def starts(args):
    """Yield ``(label, network)`` of both sets of starts."""
    from agf_net.packing import jammed_packing

    for trial, _, pos, diam, box, cut in fuzz_newton.large_starts(args.seed, args.starts):
        yield f"random-256 #{trial}", Network(pos, diam, build_bonds(pos, diam, box, cutoff=cut), box)
    if args.compressed:
        for n, seed in ((512, 0), (512, 1), (512, 2), (2048, 0)):
            net = jammed_packing(n, np.random.default_rng(seed)).network()
            for grow in (1.3, 1.4):
                yield f"compressed {seed} x{grow}", replace(net, diam=net.diam * grow)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--starts", type=int, default=20)
    ap.add_argument("--no-compressed", dest="compressed", action="store_false")
    ap.add_argument("--out", default=str(HERE / "bench_fallback.csv"))
    args = ap.parse_args(argv)
    if args.starts < 1:
        print("error: --starts must be at least 1", file=sys.stderr)
        return 2
    rows = []
    with single_threaded():
        for kind, net in starts(args):
            first = NewtonSolver().minimize(net)
            if first.converged:
                continue
            (cont, done), t_cont = timed(lambda: _continue_newton(first.network, first, 1e-12))

            def fire_newton():
                fire = FIRESolver(ftol=1e-6).minimize(first.network)
                return fire, NewtonSolver(maxiter=500, max_step=0.1).minimize(fire.network)
            (fire, fn), t_fn = timed(fire_newton)
            ok = cont is not None and cont.converged
            rows.append({"start": kind, "n": net.n, "continued_converged": ok,
                         "continued_iterations": done, "continued_s": round(t_cont, 4),
                         "continued_energy": cont.energy if ok else float("nan"),
                         "fire_steps": fire.iterations, "fire_newton_iterations": fn.iterations,
                         "fire_newton_converged": fn.converged, "fire_newton_s": round(t_fn, 4),
                         "fire_newton_energy": fn.energy,
                         "fallback_s": round(t_cont + (0.0 if ok else t_fn), 4)})
    if not rows:
        print("every start converged within Newton's 100 iterations: nothing to compare")
        return 0
    tmp = Path(args.out + ".tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    tmp.replace(args.out)
    print(f"{'start':>22} {'n':>5} {'cont. it':>8} {'cont. s':>8} {'FIRE steps':>10} {'FIRE+N s':>9} "
          f"{'fallback s':>10}  same energy")
    for r in rows:
        same = r["continued_converged"] and abs(r["continued_energy"] - r["fire_newton_energy"]) <= \
            1e-9 * max(1.0, abs(r["fire_newton_energy"]))
        print(f"{r['start']:>22} {r['n']:>5} {r['continued_iterations']:>8} {r['continued_s']:>8.3f} "
              f"{r['fire_steps']:>10} {r['fire_newton_s']:>9.3f} {r['fallback_s']:>10.3f}  "
              f"{same if r['continued_converged'] else '-'}")
    for group in ("random-256", "compressed"):
        sel = [r for r in rows if r["start"].startswith(group)]
        if sel:
            tf = sum(r["fire_newton_s"] for r in sel)
            tb = sum(r["fallback_s"] for r in sel)
            print(f"{group}: {len(sel)} starts failed Newton's 100 iterations; the continued stage "
                  f"converged {sum(r['continued_converged'] for r in sel)}; fallback {tb:.2f} s in all, "
                  f"FIRE + Newton alone {tf:.2f} s (ratio {tf / tb:.1f})")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
