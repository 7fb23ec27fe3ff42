"""Where the time of one Newton equilibrium goes (N = 512, one 0.6 constriction at a time).

Runs the constriction sequence of ``bench_equilibrium.py`` (``default_rng(0)`` picks of active
disks, each from the previous equilibrium) and charges the wall time of every call of the
solver's parts to that part, exclusive of the timed parts it calls: CHOLMOD factorisations,
triangular solves, Hessian assembly (with pattern changes), energy and forces, pair-list
updates, the preconditioned-CG loop around its solves, and the rest of the Newton loop.

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python validation/profile_equilibrium.py [--steps 100] [--repeats 5]

Each repeat runs the whole sequence with a fresh solver; the table gives per part the median
over the repeats of its ms per equilibrium and of its share of the total, and the calls per
equilibrium (the same in every repeat).  Writes ``validation/profile_equilibrium.csv``.  The
timers add about 1 µs per call (a few per cent of the total).

A second table (``validation/profile_equilibrium_steps.csv``) sorts the equilibria of untimed
passes by what happened in them -- a new Hessian pattern (a non-bonded contact outside it:
new structure, assembly maps and symbolic analysis), a pair-list rebuild, a second
factorisation, or none of these ("clean") -- with the median wall time of each kind.
"""
from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from agf_net import mechanics as mech  # noqa: E402
from agf_net.network import ACTIVE, constrict  # noqa: E402
from agf_net.solvers import newton  # noqa: E402
from agf_net.solvers.linalg import SPDSolver  # noqa: E402

PARTS = [  # (label, owner, attribute)
    ("factorisation (CHOLMOD numeric, + symbolic on pattern changes)", SPDSolver, "factorize"),
    ("triangular solves (CHOLMOD)", SPDSolver, "solve"),
    ("Hessian assembly (+ pattern changes)", newton.NewtonSolver, "_hessian"),
    ("energy and forces", newton.mech, "energy_forces"),
    ("pair-list updates and rebuilds", mech.PairList, "update"),
    ("CG loop without its solves (matvecs, vector updates)", newton.NewtonSolver, "_pcg"),
]


class Timers:
    """Exclusive wall time per part: a part's time excludes the timed parts it calls."""

    def __init__(self):
        self.total = {}
        self.calls = {}
        self.stack = []

    def wrap(self, label, fn):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            self.stack.append(0.0)
            try:
                return fn(*args, **kwargs)
            finally:
                inner = self.stack.pop()
                dt = time.perf_counter() - t0
                self.total[label] = self.total.get(label, 0.0) + dt - inner
                self.calls[label] = self.calls.get(label, 0) + 1
                if self.stack:
                    self.stack[-1] += dt
        return timed


def profile_once(net, picks):
    """One pass over the constriction sequence with a fresh solver; (timers, iterations, factorisations)."""
    solver = newton.NewtonSolver(ftol=1e-12, certify_start=False, certify_end=False)
    res = solver.minimize(net)  # warm: pair list, pattern, analysis
    timers = Timers()
    saved = [(owner, name, getattr(owner, name)) for _, owner, name in PARTS]
    for (label, owner, name), (_, _, fn) in zip(PARTS, saved):
        setattr(owner, name, timers.wrap(label, fn))
    minimize = newton.NewtonSolver.minimize
    newton.NewtonSolver.minimize = timers.wrap("Newton loop (the rest)", minimize)
    iters = facs = 0
    try:
        for i in picks:
            res = solver.minimize(constrict(res.network, [int(i)], 0.6))
            if not res.converged:
                print(f"not converged: {res.message}", file=sys.stderr)
                return None, 0, 0
            iters += res.iterations
            facs += res.stats["factorizations"]
    finally:
        newton.NewtonSolver.minimize = minimize
        for owner, name, fn in saved:
            setattr(owner, name, fn)
    return timers, iters, facs


def step_kinds(net, picks, repeats):
    """Untimed passes (fresh solver each): per equilibrium its wall time and kind."""
    out = []
    for _ in range(repeats):
        solver = newton.NewtonSolver(ftol=1e-12, certify_start=False, certify_end=False)
        res = solver.minimize(net)
        for i in picks:
            c = constrict(res.network, [int(i)], 0.6)
            pattern = solver._pattern_id
            t0 = time.perf_counter()
            res = solver.minimize(c)
            dt = time.perf_counter() - t0
            st = res.stats
            kind = ("new Hessian pattern" if solver._pattern_id != pattern else
                    "pair-list rebuild" if st["pair_list_rebuilds"] else
                    "two or more factorisations" if st["factorizations"] >= 2 else "clean")
            out.append((kind, 1e3 * dt))
    return out


def kinds_table(steps):
    kinds = ["clean", "two or more factorisations", "pair-list rebuild", "new Hessian pattern"]
    return [{"kind": k, "share": sum(1 for s in steps if s[0] == k) / len(steps),
             "median_ms": statistics.median([t for s, t in steps if s == k]) if any(s == k for s, _ in steps)
             else float("nan")} for k in kinds] + [
        {"kind": "all", "share": 1.0, "median_ms": statistics.median(t for _, t in steps)}]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100, help="constrictions (default 100)")
    ap.add_argument("--repeats", type=int, default=5, help="passes over the sequence (default 5)")
    ap.add_argument("--out", type=Path, default=HERE / "profile_equilibrium.csv")
    args = ap.parse_args(argv)
    from bench_equilibrium import relaxed_network

    net, _ = relaxed_network(512)
    active = np.flatnonzero(net.state == ACTIVE)
    picks = np.random.default_rng(0).choice(active, size=min(args.steps, len(active)), replace=False)
    labels = [p[0] for p in PARTS] + ["Newton loop (the rest)"]
    m = len(picks)
    runs, totals = [], []  # per repeat: its Timers; its ms per equilibrium
    for _ in range(args.repeats):
        timers, iters, facs = profile_once(net, picks)
        if timers is None:
            return 3
        runs.append(timers)
        totals.append(1e3 * sum(timers.total.values()) / m)
    rows = [{"part": lab,
             "ms_per_equilibrium": statistics.median(1e3 * t.total.get(lab, 0.0) / m for t in runs),
             "share": statistics.median(t.total.get(lab, 0.0) / sum(t.total.values()) for t in runs),
             "calls_per_equilibrium": runs[0].calls.get(lab, 0) / m}
            for lab in labels]
    print(f"N = 512, {len(picks)} constrictions, {args.repeats} repeats: {statistics.median(totals):.2f} ms per "
          f"equilibrium (median of the repeats' means, with timers; range {min(totals):.2f}-{max(totals):.2f}), "
          f"{iters / len(picks):.2f} Newton iterations, {facs / len(picks):.2f} factorisations")
    print(f"{'part':<66} {'ms/eq':>7} {'share':>6} {'calls/eq':>8}")
    for r in rows:
        print(f"{r['part']:<66} {r['ms_per_equilibrium']:>7.3f} {100 * r['share']:>5.1f}% "
              f"{r['calls_per_equilibrium']:>8.2f}")
    kinds = kinds_table(step_kinds(net, picks, args.repeats))
    print(f"\nequilibria by kind (untimed passes, {args.repeats} x {m}; a kind is the first that applies)")
    print(f"{'kind':<30} {'share':>6} {'median ms':>10}")
    for r in kinds:
        print(f"{r['kind']:<30} {100 * r['share']:>5.1f}% {r['median_ms']:>10.2f}")
    steps_out = args.out.with_name(args.out.stem + "_steps.csv")
    for path, table in ((args.out, rows), (steps_out, kinds)):
        with open(path, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(table[0]))
            w.writeheader()
            w.writerows(table)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
