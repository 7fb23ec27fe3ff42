"""Robustness of the Newton solver on random networks, with and without its negative-curvature
steps in strongly indefinite states (``NewtonSolver(negative_curvature=...)``).

Each small trial draws 3-11 disks (diameters 1 or 1.1) in a periodic-x box, periodic or free in
y, in one of four geometries, bonds pairs with ``r <= c d_ij`` (``c`` uniform in [1, 1.4]) and
relaxes the network with ``NewtonSolver(ftol=1e-12)`` twice: with the defaults ("on") and
without negative-curvature steps ("off", the solver as it was before the seventeenth session;
on the model's runs the two are bit-identical, ``validation/ab_versions.py``).  The geometries:

* ``collinear``: disks on a line along x (exactly; a compressed chain that stays on its line
  ends at a saddle);
* ``near-collinear``: the same with N(0, 1e-6) noise across the line (nearly coincident disks
  and compressed chains that must buckle: where Newton used to creep);
* ``random``: uniform in a strip of height 2.5;
* ``lattice``: a 4-column square lattice of spacing 0.95 with N(0, 0.05) noise;

and, ``--large`` trials per seed, ``overlapping-256``: 256 disks (half of diameter 1.1) at
uniform random positions in a square box of packing fraction uniform in [0.7, 1], periodic in
x, in y on every other trial, bonded at ``r <= 1.1 d_ij`` (``maxiter=300``): relaxations of
random, heavily overlapping starts as a user may hand to ``agf-net relax``.

Every end point reported converged is checked independently: forces and the dense Hessian by a
brute-force loop over all pairs and their periodic images (``check``); a converged end point
with ``max|F| > 1.01e-12`` or an eigenvalue below ``-1e-8 max|lambda|`` is a wrong answer.
Starts that ``build_bonds`` or ``Network`` reject (coincident disks) are skipped.

    .venv/bin/python validation/fuzz_newton.py [--seeds 0,1] [--trials 1500] [--large 20] [--backend scipy]

``--backend scipy`` runs the solver without CHOLMOD (SciPy's SuperLU; the default is CHOLMOD
where scikit-sparse is installed): ``--seeds 0,1 --trials 1500 --large 0 --backend scipy --md
validation/fuzz_newton_scipy.md --csv validation/fuzz_newton_scipy.csv`` (committed; 3 min).
Before SuperLU's pivots gave the pivot's shift and the direction (eighteenth session), the
same command gave "on" = "off": 2330 converged, 613 saddles, 44 at the iteration cap, 107,850
factorisations; now 2903, 64, 20 and 66,357 ("off": 2328, 611, 48, 90,746), as with CHOLMOD.

Prints a table and writes ``validation/fuzz_newton.md`` and ``validation/fuzz_newton.csv``
(one row per seed, geometry and configuration).  Under a minute per 1500 small trials and
30 s per 20 large ones.
"""
from __future__ import annotations

import argparse
import csv
import itertools
import sys
import warnings
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from agf_net import Box, InputError, Network, build_bonds  # noqa: E402
from agf_net.solvers.newton import NewtonSolver  # noqa: E402

KINDS = ("collinear", "near-collinear", "random", "lattice", "overlapping-256")
CONFIGS = {"on": {}, "off": {"negative_curvature": False}}


def starts(seed: int, trials: int):
    """Yield ``(trial, kind, pos, diam, box, cutoff)``, drawn from ``default_rng(seed)``."""
    rng = np.random.default_rng(seed)
    for trial in range(trials):
        n = int(rng.integers(3, 12))
        kind = int(rng.integers(0, 4))
        L = float(rng.uniform(max(2.6, n * 0.8), n * 1.2))
        per = [True, bool(rng.integers(0, 2))]
        if kind == 0:
            x, y = np.sort(rng.uniform(0, L, n)), np.full(n, 2.0)
        elif kind == 1:
            x, y = np.sort(rng.uniform(0, L, n)), 2.0 + rng.normal(0, 1e-6, n)
        elif kind == 2:
            x, y = rng.uniform(0, L, n), rng.uniform(0, 2.5, n)
        else:
            x = (np.arange(n) % 4) * 0.95 + rng.normal(0, 0.05, n)
            y = (np.arange(n) // 4) * 0.95 + rng.normal(0, 0.05, n)
            L = 3.8
        diam = rng.choice([1.0, 1.1, 1.0], n) if rng.random() < 0.7 else np.ones(n)
        box = Box([L, 4.0 if per[1] else 10.0], per)
        yield trial, KINDS[kind], np.c_[x, y], diam, box, float(rng.uniform(1.0, 1.4))


def large_starts(seed: int, trials: int, n: int = 256):
    """Yield ``(trial, kind, pos, diam, box, cutoff)`` of random overlapping starts of ``n``
    disks, from ``default_rng([seed, n])``."""
    rng = np.random.default_rng([seed, n])
    diam = np.where(np.arange(n) % 2, 1.0, 1.1)
    for trial in range(trials):
        phi = rng.uniform(0.7, 1.0)
        L = float(np.sqrt(np.pi / 4 * (diam ** 2).sum() / phi))
        pos = rng.random((n, 2)) * L
        yield trial, KINDS[4], pos, diam, Box([L, L], [True, bool(trial % 2)]), 1.1


def check(net: Network):
    """Brute force: ``(max_i |F_i|, eigenvalues of the dense Hessian)``, every pair at its
    minimum image (the boxes are at least 2.6 long: no pair interacts through two images)."""
    pos, d, n = net.pos, net.diam, net.n
    L, per = net.box.lengths, net.box.periodic
    bonded = set(map(tuple, net.bonds.tolist()))
    F = np.zeros((n, 2))
    H = np.zeros((2 * n, 2 * n))
    for i in range(n):
        for j in range(i + 1, n):
            dr = pos[j] - pos[i]
            for k in range(2):
                if per[k]:
                    dr[k] -= L[k] * np.round(dr[k] / L[k])
            r = float(np.hypot(*dr))
            dij = 0.5 * (d[i] + d[j])
            if (i, j) not in bonded and r >= dij:
                continue
            slope = (r - dij) / dij ** 2  # V'(r) of (r - d)^2 / (2 d^2)
            u = dr / r
            F[i] += slope * u
            F[j] -= slope * u
            K = np.outer(u, u) / dij ** 2 + slope / r * (np.eye(2) - np.outer(u, u))
            for a, b, s in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
                H[2 * a:2 * a + 2, 2 * b:2 * b + 2] += s * K
    return float(np.sqrt((F ** 2).sum(1)).max()), np.linalg.eigvalsh(H)


def outcome(res) -> str:
    if res.converged:
        return "converged"
    if "not a minimum" in res.message:
        return "saddle"
    if "no convergence" in res.message:
        return "iteration cap"
    return "other failure"


def run(seeds, trials, large, backend="auto"):
    from tqdm import tqdm

    rows = defaultdict(lambda: {"trials": 0, "outcomes": Counter(), "iterations": 0,
                                "factorizations": 0, "wrong": 0})
    for seed in seeds:
        every = itertools.chain(starts(seed, trials), large_starts(seed, large))
        for trial, kind, pos, diam, box, cut in tqdm(every, total=trials + large,
                                                     desc=f"seed {seed}", disable=None):
            try:
                net = Network(pos, diam, build_bonds(pos, diam, box, cutoff=cut), box)
            except InputError:
                continue
            for name, options in CONFIGS.items():
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    maxiter = 300 if kind == KINDS[4] else 100
                    res = NewtonSolver(ftol=1e-12, maxiter=maxiter, backend=backend, **options).minimize(net)
                row = rows[(seed, kind, name)]
                row["trials"] += 1
                row["outcomes"][outcome(res)] += 1
                row["iterations"] += res.iterations
                row["factorizations"] += res.stats["factorizations"]
                if res.converged:
                    fmax, ev = check(res.network)
                    if fmax > 1.01e-12 or ev[0] < -1e-8 * max(1.0, float(np.abs(ev).max())):
                        row["wrong"] += 1
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--trials", type=int, default=1500)
    ap.add_argument("--large", type=int, default=20)
    ap.add_argument("--csv", default=str(HERE / "fuzz_newton.csv"))
    ap.add_argument("--md", default=str(HERE / "fuzz_newton.md"))
    ap.add_argument("--backend", choices=["auto", "cholmod", "scipy"], default="auto")
    args = ap.parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        print(f"error: --seeds must be comma-separated integers, got {args.seeds!r}", file=sys.stderr)
        return 2
    if args.trials < 1 or args.large < 0:
        print("error: --trials must be at least 1 and --large at least 0", file=sys.stderr)
        return 2
    rows = run(seeds, args.trials, args.large, args.backend)
    cols = ["seed", "geometry", "config", "trials", "converged", "saddle", "iteration cap",
            "other failure", "iterations", "factorizations", "wrong"]
    table = []
    for (seed, kind, name), r in sorted(rows.items(), key=lambda kv: (kv[0][0], KINDS.index(kv[0][1]), kv[0][2])):
        table.append([seed, kind, name, r["trials"]] + [r["outcomes"][k] for k in cols[4:8]]
                     + [r["iterations"], r["factorizations"], r["wrong"]])
    totals = {}
    for name in CONFIGS:
        sel = [t for t in table if t[2] == name]
        totals[name] = [sum(t[k] for t in sel) for k in range(3, len(cols))]
    tmp_csv, tmp_md = Path(args.csv + ".tmp"), Path(args.md + ".tmp")
    with open(tmp_csv, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        w.writerows(table)
    lines = [f"# Newton on random networks (`validation/fuzz_newton.py --seeds {args.seeds} "
             f"--trials {args.trials} --large {args.large}"
             + ("" if args.backend == "auto" else f" --backend {args.backend}") + "`)", "",
             "Counts of end states; `on` is the default solver, `off` the solver without "
             "negative-curvature steps (`negative_curvature=False`). `wrong`: end points reported "
             "converged that fail the brute-force check.", "",
             "| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    lines += ["| " + " | ".join(str(x) for x in t) + " |" for t in table]
    lines += ["", "| config | " + " | ".join(cols[3:]) + " |", "|" + " --- |" * (len(cols) - 2)]
    lines += [f"| {name} | " + " | ".join(str(x) for x in v) + " |" for name, v in totals.items()]
    tmp_md.write_text("\n".join(lines) + "\n")
    tmp_csv.replace(args.csv)
    tmp_md.replace(args.md)
    print("\n".join(lines[4:]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
