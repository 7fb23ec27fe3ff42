"""Benchmark: the Newton solver's Hessian-pattern padding (``contact_margin``) against network size.

The solver factorises its Hessian on a pattern that also holds the non-bonded pairs with a gap
below the contact margin, as explicit zeros, so that CHOLMOD's symbolic analysis survives new
contacts. The padding is paid in every factorisation (the zeros fill L), a new pattern once
(structure, assembly maps, analysis). This script measures the trade that sets the default of
``NewtonSolver(contact_margin=None)`` (:meth:`agf_net.solvers.newton.NewtonSolver.margin_for`):
for each size, the mean time of one equilibrium over a sequence of 0.6 constrictions (each
from the previous equilibrium, as in a run), for each margin, the margins interleaved within
each repeat; and the new patterns (symbolic analyses) and factorisations per equilibrium.

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python validation/bench_margin.py [--sizes 512,1024,1400,2048,5000]
        [--margins 0.3,0.1,0.05] [--repeats 3] [--constrictions 60] [--out validation/bench_margin.csv]
    OMP_NUM_THREADS=1 .venv/bin/python validation/bench_margin.py --sizes 50000 --repeats 1 \
        --constrictions 5 --packing validation/_work/ck50k/n50000_seed1_trial11.npz

Sizes ``512 k^2`` (other than 512) are tilings of the N = 512 packing, other sizes their own
packing (:func:`bench_equilibrium.relaxed_network`, cached in ``validation/_work/``). Prints a
table and writes CSV: one row per (N, margin), the median over the repeats of the mean
equilibrium and its ratio to the same repeat's mean at the first margin. Rows of sizes not run
this time are kept.
"""
from __future__ import annotations

import argparse
import csv
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from agf_net.network import ACTIVE, constrict  # noqa: E402
from agf_net.solvers.newton import NewtonSolver  # noqa: E402
from bench_equilibrium import relaxed_network  # noqa: E402


def sequence(net, picks, margin):
    """Mean seconds per equilibrium, factorisations and new patterns per equilibrium."""
    s = NewtonSolver(ftol=1e-12, certify_start=False, certify_end=False, contact_margin=margin)
    res = s.minimize(net)
    first_pattern, times, facs = s._pattern_id, [], 0
    for i in picks:
        c = constrict(res.network, [int(i)], 0.6)
        t0 = time.perf_counter()
        res = s.minimize(c)
        times.append(time.perf_counter() - t0)
        if not res.converged:
            raise SystemExit(f"bench_margin: N = {net.n}, margin {margin}: {res.message}")
        facs += res.stats["factorizations"]
    m = len(picks)
    return statistics.mean(times), facs / m, (s._pattern_id - first_pattern) / m


def bench(n, margins, repeats, constrictions, packing=None):
    k = int(round(math.sqrt(n / 512)))
    net, _ = relaxed_network(n, tile=(n != 512 and 512 * k * k == n), packing=packing)
    active = np.flatnonzero(net.state == ACTIVE)
    picks = np.random.default_rng(0).choice(active, size=min(constrictions, len(active)), replace=False)
    runs = {m: [] for m in margins}
    for _ in range(repeats):
        for m in margins:
            runs[m].append(sequence(net, picks, m))
    rows = []
    for m in margins:
        ratio = statistics.median(a[0] / b[0] for a, b in zip(runs[m], runs[margins[0]]))
        rows.append({"N": net.n, "margin": m, "constrictions": len(picks), "repeats": repeats,
                     "equilibrium_ms": 1e3 * statistics.median(r[0] for r in runs[m]),
                     f"ratio_to_{margins[0]:g}": ratio,
                     "factorizations_per_equilibrium": runs[m][0][1],
                     "patterns_per_equilibrium": runs[m][0][2]})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="512,1024,1400,2048,5000")
    ap.add_argument("--margins", default="0.3,0.1,0.05")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--constrictions", type=int, default=60)
    ap.add_argument("--packing", default=None, metavar="FILE",
                    help="build the network of the (single) size from this bench_packing.py checkpoint")
    ap.add_argument("--out", default=str(HERE / "bench_margin.csv"))
    args = ap.parse_args(argv)
    sizes = [int(x) for x in args.sizes.split(",")]
    margins = [float(x) for x in args.margins.split(",")]
    if args.packing is not None and (len(sizes) != 1 or not Path(args.packing).is_file()):
        print("bench_margin: --packing needs one --sizes value and an existing file", file=sys.stderr)
        return 2
    rows = []
    print(f"{'N':>7s} {'margin':>7s} {'ms/eq':>10s} {'ratio':>7s} {'fac/eq':>7s} {'patterns/eq':>12s}")
    for n in sizes:
        for r in bench(n, margins, args.repeats, args.constrictions, args.packing):
            rows.append(r)
            print(f"{r['N']:>7d} {r['margin']:>7g} {r['equilibrium_ms']:>10.3f} "
                  f"{r[f'ratio_to_{margins[0]:g}']:>7.3f} {r['factorizations_per_equilibrium']:>7.2f} "
                  f"{r['patterns_per_equilibrium']:>12.2f}", flush=True)
    done = {str(r["N"]) for r in rows}
    old = []
    if Path(args.out).is_file():
        with open(args.out, newline="") as fh:
            old = [r for r in csv.DictReader(fh) if r.get("N") not in done]
    keys = []
    for r in old + rows:
        keys += [k for k in r if k not in keys]
    with open(args.out, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(sorted(old + rows, key=lambda r: (int(r["N"]), -float(r["margin"]))))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
