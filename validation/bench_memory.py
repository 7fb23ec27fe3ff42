"""Benchmark: memory of the Newton solver per system size (resident set, Linux).

For each N, a fresh child process loads the relaxed network of ``bench_equilibrium.py`` (the
same cache), then measures with the kernel's resident-set counters (``/proc/self/status``:
``VmRSS``, and the peak ``VmHWM``, reset through ``/proc/self/clear_refs`` before each phase):

* ``rss_imports_mb``: after importing NumPy, SciPy, scikit-sparse and agf_net;
* ``network_mb``: the network itself (positions, diameters, bonds, state) above that;
* ``first_peak_mb``: the peak during the solver's first call on the relaxed network (pair list,
  Hessian pattern, CHOLMOD's symbolic analysis and the factorisation that certifies the start)
  above the loaded network;
* ``step_peak_mb``: the peak during one equilibrium after a 0.6 constriction (as in a run) above
  the state before it;
* ``kept_mb``: what stays resident after both, above the loaded network (the solver's state);
* ``factor_nnz`` and ``factor_mb``: entries of CHOLMOD's factor (of ``L()``) and their 12 bytes
  each (value and row index): a lower bound of the factor's memory (a supernodal factor also
  stores padding), to compare with ``kept_mb``.

Each size runs ``--repeats`` times (fresh processes, after one more that makes the cached network,
so that no measured process has done other work before); the table gives the medians.  Sizes above
the reach of the packing are tiled from the N = 512 packing (``--tile``), or read from a
checkpoint of ``bench_packing.py`` (``--packing FILE``, one size)::

    OMP_NUM_THREADS=1 .venv/bin/python validation/bench_memory.py [--sizes 512,5000,51200] [--tile 51200]
    OMP_NUM_THREADS=1 .venv/bin/python validation/bench_memory.py --sizes 50000 \\
        --packing validation/_work/ck50k/n50000_seed1_trial11.npz --out /tmp/m50k.csv

Prints a table and writes ``validation/bench_memory.csv``.  Resident-set counts are coarse:
memory freed to the allocator and reused does not show again, so a phase's peak is what it
added at its most, not everything it touched.
"""
from __future__ import annotations

import argparse
import csv
import json
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
MB = 2.0 ** 20


def _status_kb(field: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {field}")


def _reset_peak() -> None:
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")  # resets VmHWM to the current VmRSS (Linux >= 4.0)


def child(n: int, tile: bool, packing: str | None) -> dict:
    """One measurement in this (fresh) process."""
    import numpy as np

    sys.path.insert(0, str(HERE.parent))
    sys.path.insert(0, str(HERE))
    import sksparse.cholmod  # noqa: F401  (loaded before the baseline, as the solver needs it)
    from bench_equilibrium import relaxed_network

    from agf_net.blas import single_threaded
    from agf_net.network import ACTIVE, constrict
    from agf_net.solvers.newton import NewtonSolver

    rss0 = _status_kb("VmRSS")
    with single_threaded():
        net, _ = relaxed_network(n, tile=tile, packing=packing)
    rss_net = _status_kb("VmRSS")
    # as in a run (the cheap end-point rule), but certifying the relaxed start: one factorisation
    solver = NewtonSolver(ftol=1e-12, certify_end=False)
    _reset_peak()
    with single_threaded():
        res = solver.minimize(net)
    first_peak = _status_kb("VmHWM") - rss_net
    active = np.flatnonzero(net.state == ACTIVE)
    pick = int(np.random.default_rng(0).choice(active))
    c = constrict(res.network, [pick], 0.6)
    before = _status_kb("VmRSS")
    _reset_peak()
    with single_threaded():
        out = solver.minimize(c)
    step_peak = _status_kb("VmHWM") - before
    kept = _status_kb("VmRSS") - rss_net
    if not (res.converged and out.converged):
        raise SystemExit(f"bench_memory: N = {n}: not converged ({res.message}; {out.message})")
    factor = solver.linear._factor
    nnz = int(factor.L().nnz) if solver.linear.backend == "cholmod" else None
    return {"N": net.n, "dofs": 2 * net.n - 2, "bonds": net.n_bonds,
            "rss_imports_mb": rss0 / 1024, "network_mb": (rss_net - rss0) / 1024,
            "first_peak_mb": first_peak / 1024, "kept_mb": kept / 1024,
            "step_peak_mb": step_peak / 1024, "factor_nnz": nnz,
            "factor_mb": None if nnz is None else 12 * nnz / MB,
            "network": "tiled 512 packing" if tile else ("checkpoint" if packing else "packing")}


def _run_child(cmd) -> str:
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(p.stderr.strip().splitlines()[-1] if p.stderr.strip() else f"child failed ({p.returncode})")
    return p.stdout


def measure(n: int, tile: bool, packing: str | None, repeats: int) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(n)]
    if tile:
        cmd.append("--child-tile")
    if packing:
        cmd += ["--packing", packing]
    _run_child(cmd + ["--child-prepare"])  # make the cached network first: its work is not measured
    runs = [json.loads(_run_child(cmd).strip().splitlines()[-1]) for _ in range(repeats)]
    row = dict(runs[0])
    for k, v in runs[0].items():
        if isinstance(v, float):
            row[k] = statistics.median(r[k] for r in runs)
    row["repeats"] = repeats
    row["kb_per_disk_kept"] = 1024 * row["kept_mb"] / row["N"]
    return row


COLS = ["N", "dofs", "rss_imports_mb", "network_mb", "first_peak_mb", "step_peak_mb", "kept_mb",
        "factor_nnz", "factor_mb", "kb_per_disk_kept"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="512,5000,51200")
    ap.add_argument("--tile", default="51200", help="sizes (comma list) tiled from the N = 512 packing")
    ap.add_argument("--packing", default=None, metavar="FILE", help="network of the (single) size "
                    "from this bench_packing.py checkpoint")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(HERE / "bench_memory.csv"))
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--child-tile", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--child-prepare", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child is not None and args.child_prepare:
        sys.path.insert(0, str(HERE.parent))
        sys.path.insert(0, str(HERE))
        from bench_equilibrium import relaxed_network

        relaxed_network(args.child, tile=args.child_tile, packing=args.packing)
        return 0
    if args.child is not None:
        print(json.dumps(child(args.child, args.child_tile, args.packing)))
        return 0
    if not Path("/proc/self/clear_refs").exists():
        print("bench_memory: needs Linux's /proc/self/status and clear_refs", file=sys.stderr)
        return 2
    sizes = [int(s) for s in args.sizes.split(",")]
    if args.packing is not None and (len(sizes) != 1 or not Path(args.packing).is_file()):
        print("bench_memory: --packing needs one --sizes value and an existing file", file=sys.stderr)
        return 2
    if args.repeats < 1:
        print("bench_memory: --repeats must be >= 1", file=sys.stderr)
        return 2
    tiled = {int(s) for s in args.tile.split(",") if s}
    print(" ".join(f"{c:>15s}" for c in COLS))
    rows = []
    for n in sizes:
        row = measure(n, n in tiled and args.packing is None, args.packing, args.repeats)
        rows.append(row)
        print(" ".join(f"{row[c]:>15.4g}" if isinstance(row[c], (int, float)) else f"{str(row[c]):>15s}"
                       for c in COLS), flush=True)
    sys.path.insert(0, str(HERE.parent))
    from agf_net.io import atomic_write

    def write(tmp):
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)

    atomic_write(args.out, write, ".csv")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
