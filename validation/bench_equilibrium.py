"""Benchmark: one equilibrium after constricting one active disk (factor 0.6).

For each N: the median time of a Newton equilibrium (to max|F| <= 1e-12) over
a sequence of constrictions of different active disks (each from the previous
equilibrium, as in a run),
next to the cost floor measured in the same run on the same Hessian: one
CHOLMOD numeric factorisation (symbolic analysis reused), one symbolic
analysis, one Hessian assembly, and one energy+forces evaluation.

Two floors are timed after every equilibrium: the factorisation of the matrix the solver
factorises (``factor_interleaved_ms``, ``factorization_equivalents``: its pattern is padded
with explicit zeros for near non-bonded pairs and past contacts, so that CHOLMOD's analysis
survives new contacts) and that of the Hessian's nonzero entries alone
(``factor_nonzeros_ms``, ``factorization_equivalents_nonzeros``: CHOLMOD on the unpadded
Hessian, in its own AMD order; not a strict lower bound, since the two patterns are ordered
differently, e.g. at N = 5000 the 0.1-padded one factorises as fast).  The first was the only one
until the nineteenth session, and its meaning changed then from 1000 disks on: the solver's
padding went from gaps below 0.3 to below 0.1 there (``NewtonSolver.margin_for``), whose pattern
factorises about as fast as the unpadded Hessian (N = 5000: 22.1 ms interleaved against 33.8 ms
with the 0.3 padding, the committed CSV and ``validation/performance_history.md``), so earlier
sessions' ``factorization_equivalents`` at N = 5000 and 50,000 are not comparable with later
ones; the ``_nonzeros`` columns are.  Each timing follows an untimed factorisation of the same
analysis (a new nonzero pattern comes with most equilibria, and the first factorisation after an
analysis is slower).

Usage::

    .venv/bin/python validation/bench_equilibrium.py [--sizes 512,5000,50000] [--repeats 7]
    .venv/bin/python validation/bench_equilibrium.py --sizes 512,5000,51200 --tile 51200

``--tile`` builds the network of that size from a k x k tiling of the N = 512 packing
(:func:`tiled_network`), for sizes whose own packing is out of reach.  ``--packing
FILE`` builds it instead from a trial state that ``validation/bench_packing.py
--checkpoint`` wrote (:func:`checkpoint_network`), e.g. an N = 50000 trial in the
energy window that was not certified a minimum::

    .venv/bin/python validation/bench_equilibrium.py --sizes 50000 --repeats 5 \
        --packing validation/_work/ck50k/n50000_seed1_trial14.npz

Where the compiled kernels are built (``agf_net.kernels``), the same constriction sequence is
also run with the NumPy kernels, by a second solver, step by step alternately with the first:
``numpy_equilibrium_ms`` and ``compiled_speedup`` (the median of the per-step time ratios);
``--no-baseline`` skips it.  The ``kernels`` column says which kernels the main columns used.

Prints a table and writes ``validation/bench_equilibrium.csv`` (rows of sizes not run
this time are kept).  Packings and relaxed networks are cached in ``validation/_work/`` (not
committed), under names that carry a digest of the package's code (``workcache.py``).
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

from agf_net import kernels  # noqa: E402
from agf_net import mechanics as mech  # noqa: E402
from agf_net.io import load_network, save_network  # noqa: E402
from agf_net.network import ACTIVE, constrict  # noqa: E402
from agf_net.solvers.linalg import HAVE_CHOLMOD  # noqa: E402
from agf_net.solvers.newton import NewtonSolver  # noqa: E402

sys.path.insert(0, str(HERE))
from workcache import work_path  # noqa: E402


def tiled_network(k: int, seed: int = 1):
    """The paper's network on a k x k tiling of the jammed N = 512 packing (periodic x, free y).

    A tiling of a periodic jammed packing is itself a jammed packing (with periodic
    correlations); it stands in for an N = 512 k^2 packing where generating one is out of
    reach, to measure the solver's cost at that size.  Bonds and the active stripe as in
    :func:`agf_net.run.initial_network`.
    """
    from dataclasses import replace

    from agf_net.box import Box
    from agf_net.network import Network, build_bonds
    from agf_net.packing import jammed_packing

    p = jammed_packing(512, np.random.default_rng(seed))
    L = float(p.box.lengths[0])
    shifts = np.array([(a, b) for b in range(k) for a in range(k)], dtype=float) * L
    pos = (p.pos[None, :, :] + shifts[:, None, :]).reshape(-1, 2)
    diam = np.tile(p.diam, k * k)
    box = Box([k * L, k * L], (True, False))
    net = Network(pos, diam, build_bonds(pos, diam, box, 1.1), box)
    y = net.pos[:, 1]
    state = np.where((y > 0.25 * k * L) & (y < 0.75 * k * L), 1, 0).astype(np.int8)
    return replace(net, state=state)


def checkpoint_network(path) -> tuple:
    """The paper's network (bonds ``r <= 1.1 d_ij``, periodic x, free y, active stripe
    ``0.25 L < y < 0.75 L``) on a packing trial state written by ``bench_packing.py
    --checkpoint``; returns ``(network, description)``.  Diameters as the packing's:
    50:50 bidisperse, ratio 1.1 (:func:`agf_net.packing.bidisperse_diameters`)."""
    from dataclasses import replace

    from agf_net.box import Box
    from agf_net.network import Network, build_bonds
    from agf_net.packing import bidisperse_diameters

    with np.load(path) as d:
        pos, L = np.array(d["pos"], dtype=float), float(d["L"])
        what = (f"trial {int(d['trial'])} ({str(d['kind'])}) of a staged packing: phi = "
                f"{float(d['phi']):.10f}, E/N = {float(d['energy_per_disk']):.4e}, "
                f"max|F| = {float(d['max_force']):.1e}")
    diam = bidisperse_diameters(len(pos))
    box = Box([L, L], (True, False))
    net = Network(pos, diam, build_bonds(pos, diam, box, 1.1), box)
    y = net.pos[:, 1]
    return replace(net, state=np.where((y > 0.25 * L) & (y < 0.75 * L), 1, 0).astype(np.int8)), what


def relaxed_network(n: int, seed: int = 1, tile: bool = False, packing=None):
    """The benchmark's relaxed network and the seconds it took to make (None when it was read
    from the cache, which is keyed by the package's code: :func:`workcache.work_path`)."""
    k = int(round(math.sqrt(n / 512)))
    if packing is not None:
        path = work_path(f"relaxed_from_{Path(packing).stem}")
    else:
        path = work_path(f"relaxed_tiled{k}x{k}_seed{seed}" if tile else f"relaxed_n{n}_seed{seed}")
    if path.is_file():
        return load_network(path), None
    t0 = time.perf_counter()
    if packing is not None:
        net, _ = checkpoint_network(packing)
        if net.n != n:
            raise SystemExit(f"--packing {packing} has {net.n} disks, not {n}")
    elif tile:
        net = tiled_network(k, seed)
    else:
        from speed_accuracy import cached_initial

        net = cached_initial(n, seed)  # the speed-accuracy script's cached (unrelaxed) network
    res = NewtonSolver(ftol=1e-12, maxiter=200).minimize(net)
    assert res.converged, res.message
    save_network(res.network, path)
    # exactly what later runs load (the file stores wrapped positions: the in-memory network would
    # give other round-off, and the first run another constriction path than the later ones)
    return load_network(path), time.perf_counter() - t0


def timed(fn, repeats):
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def _factor_time(solver, net, nonzeros: bool = False) -> float:
    """Wall time of one CHOLMOD numeric factorisation of ``net``'s pinned Hessian (analysis reused),
    in the solver's mode and with its zero-mode floor: the cost floor of an equilibrium.

    ``nonzeros=False`` factorises the matrix the solver factorises: its pattern also holds the
    near non-bonded pairs (``contact_margin``) and the contacts seen before, as explicit zeros,
    so that its symbolic analysis survives new contacts.  ``nonzeros=True`` factorises the
    Hessian's nonzero entries alone, in CHOLMOD's order for them (at N = 512 about 0.6 ms
    against the padded pattern's 0.8 ms).  A new analysis (kept one per kind: at N = 50,000 a
    factor takes about 100 MB) is followed by one untimed factorisation, so that every timing is
    of a factorisation that follows another of the same analysis, as in the solver.
    """
    from sksparse import cholmod

    from agf_net.solvers.linalg import SIMPLICIAL_BELOW
    from agf_net.solvers.newton import ZERO_MODE_SHIFT

    plist = solver.pair_list
    fixed = solver._fixed_dofs(net, net.pos, plist)
    H, _ = solver._hessian(net.pos, net, plist, fixed)
    if nonzeros:
        H = H.copy()
        H.eliminate_zeros()
    key = (H.shape, H.nnz, H.indptr.tobytes(), H.indices.tobytes())
    cache = getattr(_factor_time, "cache", {})  # kind -> (pattern key, analysis)
    _factor_time.cache = cache
    beta = ZERO_MODE_SHIFT * float(np.max(np.abs(H.diagonal())))
    if cache.get(nonzeros, (None,))[0] != key:
        mode = "simplicial" if H.shape[0] < SIMPLICIAL_BELOW else "supernodal"
        cache[nonzeros] = (key, cholmod.analyze(H, mode=mode))
        cache[nonzeros][1].cholesky_inplace(H, beta=beta)  # untimed: the first after an analysis
    f = cache[nonzeros][1]
    t0 = time.perf_counter()
    f.cholesky_inplace(H, beta=beta)
    return time.perf_counter() - t0


def bench(n: int, repeats: int, rng: np.random.Generator, tile: bool = False, packing=None,
          baseline: bool = True):
    net, t_make = relaxed_network(n, tile=tile, packing=packing)
    active = np.flatnonzero(net.state == ACTIVE)
    picks = rng.choice(active, size=repeats, replace=False)
    solver = NewtonSolver(ftol=1e-12, certify_start=False, certify_end=False)  # as in a run (Equilibrator)
    res = solver.minimize(net)  # warm: pair list, pattern, symbolic analysis
    res0 = res
    # the same sequence with the NumPy kernels, interleaved step by step (its own solver and states)
    baseline = baseline and kernels.native is not None
    if baseline:
        nsolver = NewtonSolver(ftol=1e-12, certify_start=False, certify_end=False)
        with kernels.numpy_kernels():
            nres = nsolver.minimize(net)
    times, iters, facs, fmax, kry, floor_times, nz_times, ntimes = [], [], [], [], [], [], [], []
    for i in picks:
        if baseline:
            c = constrict(nres.network, [int(i)], 0.6)
            with kernels.numpy_kernels():
                t0 = time.perf_counter()
                nres = nsolver.minimize(c)
                ntimes.append(time.perf_counter() - t0)
            assert nres.converged, nres.message
        # as in a run: constrict one more disk of the current equilibrium, then re-equilibrate
        c = constrict(res.network, [int(i)], 0.6)
        t0 = time.perf_counter()
        res = solver.minimize(c)
        times.append(time.perf_counter() - t0)
        assert res.converged, res.message
        iters.append(res.iterations)
        facs.append(res.stats["factorizations"])
        kry.append(res.stats.get("krylov_iterations", 0))
        fmax.append(res.max_force)
        if HAVE_CHOLMOD:  # the cost floor, interleaved: one factorisation of this equilibrium's Hessian
            floor_times.append(_factor_time(solver, res.network))
            nz_times.append(_factor_time(solver, res.network, nonzeros=True))
    # the linear-elastic variant on the same constriction sequence: one solve per constricted disk
    # plus the O(N) linearised stress (LinearElasticNetwork.respond + stress), from the same start
    from agf_net.solvers.linear import LinearElasticNetwork

    elastic = LinearElasticNetwork(res0.network)
    diam = res0.network.diam.copy()
    le_times = []
    for i in picks:
        diam = diam.copy()
        diam[int(i)] *= 0.6
        t0 = time.perf_counter()
        elastic.respond(diam)
        elastic.stress(diam)
        le_times.append(time.perf_counter() - t0)
    # cost floor on the Hessian of the last equilibrium
    pos = res.network.pos
    plist = solver.pair_list
    fixed = solver._fixed_dofs(res.network, pos, plist)
    H, pat = solver._hessian(pos, res.network, plist, fixed)
    t_assembly = timed(lambda: solver._hessian(pos, res.network, plist, fixed), repeats)
    t_forces = timed(lambda: mech.energy_forces(pos, res.network, plist), repeats)
    kind = ("tiled 512 packing" if tile else
            checkpoint_network(packing)[1] if packing is not None else "packing")
    row = {"N": net.n, "network": kind, "bonds": net.n_bonds, "dofs": H.shape[0], "nnz_lower": H.nnz,
           "equilibrium_ms": 1e3 * statistics.median(times),
           "iterations": statistics.median(iters), "factorizations": statistics.median(facs),
           "factorizations_mean": statistics.mean(facs),
           "max_force": max(fmax), "assembly_ms": 1e3 * t_assembly, "forces_ms": 1e3 * t_forces,
           "linear_elastic_step_ms": 1e3 * statistics.median(le_times),
           "newton_over_linear_elastic": statistics.median(times) / statistics.median(le_times),
           "krylov_iterations": statistics.median(kry), "kernels": kernels.backend()}
    if baseline:
        row["numpy_equilibrium_ms"] = 1e3 * statistics.median(ntimes)
        row["compiled_speedup"] = statistics.median(a / b for a, b in zip(ntimes, times))
    if HAVE_CHOLMOD:
        from sksparse import cholmod

        from agf_net.solvers.linalg import SIMPLICIAL_BELOW

        mode = "simplicial" if H.shape[0] < SIMPLICIAL_BELOW else "supernodal"  # as the solver does
        f = cholmod.analyze(H, mode=mode)
        row["analyze_ms"] = 1e3 * timed(lambda: cholmod.analyze(H, mode=mode), max(3, repeats // 2))
        from agf_net.solvers.newton import ZERO_MODE_SHIFT

        beta = ZERO_MODE_SHIFT * float(np.max(np.abs(H.diagonal())))  # the solver's floor
        row["factor_ms"] = 1e3 * timed(lambda: f.cholesky_inplace(H, beta=beta), repeats)
        b = np.ones(H.shape[0])
        row["solve_ms"] = 1e3 * timed(lambda: f(b), repeats)
        # each equilibrium over the factorisation timed right after it, on its own Hessian: the
        # median of these same-moment ratios is robust to the machine's load drifting
        row["factor_interleaved_ms"] = 1e3 * statistics.median(floor_times)
        row["factorization_equivalents"] = statistics.median(t / f for t, f in zip(times, floor_times))
        # the same against the Hessian's own nonzeros (no padding of the pattern)
        row["factor_nonzeros_ms"] = 1e3 * statistics.median(nz_times)
        row["factorization_equivalents_nonzeros"] = statistics.median(t / f for t, f in zip(times, nz_times))
    row["packing_and_relax_s"] = t_make
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="512,5000,50000")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", default=str(HERE / "bench_equilibrium.csv"))
    ap.add_argument("--tile", default="", help="sizes (comma list) to build by tiling the N = 512 "
                    "packing k x k instead of generating a packing of that size (e.g. 51200)")
    ap.add_argument("--packing", default=None, metavar="FILE",
                    help="build the network of the (single) size in --sizes from this packing trial "
                    "state of bench_packing.py --checkpoint")
    ap.add_argument("--no-baseline", action="store_true",
                    help="do not time the NumPy kernels on the same sequence (they are, interleaved, "
                    "where the compiled kernels are built)")
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    if args.packing is not None and (len(sizes) != 1 or not Path(args.packing).is_file()):
        print("bench_equilibrium: --packing needs one --sizes value and an existing file", file=sys.stderr)
        return 2
    rng = np.random.default_rng(0)
    rows = []
    cols = ["N", "dofs", "equilibrium_ms", "iterations", "factorizations", "factorizations_mean",
            "max_force", "factor_ms",
            "analyze_ms", "solve_ms", "assembly_ms", "forces_ms", "factorization_equivalents",
            "factor_nonzeros_ms", "factorization_equivalents_nonzeros",
            "linear_elastic_step_ms", "newton_over_linear_elastic", "numpy_equilibrium_ms",
            "compiled_speedup"]
    print(" ".join(f"{c:>14s}" for c in cols))
    tiled = {int(s) for s in args.tile.split(",") if s}
    for n in sizes:
        row = bench(n, args.repeats, rng, tile=n in tiled, packing=args.packing, baseline=not args.no_baseline)
        rows.append(row)
        print(" ".join(f"{row.get(c, float('nan')):>14.4g}" for c in cols), flush=True)
    keys = list(rows[0])
    # rows of sizes not run this time are kept (sizes can be run separately)
    done = {str(r["N"]) for r in rows}
    old = []
    if Path(args.out).is_file():
        with open(args.out, newline="") as fh:
            old = [r for r in csv.DictReader(fh) if r.get("N") not in done]
    for r in old:
        keys += [k for k in r if k not in keys]
    merged = sorted(old + rows, key=lambda r: int(r["N"]))
    with open(args.out, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(merged)
    print(f"wrote {args.out} ({len(rows)} rows measured now, {len(old)} kept)")


if __name__ == "__main__":
    sys.exit(main())
