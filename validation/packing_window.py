"""What does the energy window of a packing buy?  Time, certificate and bond network per window.

The AGF model takes from a packing only its bond network (pairs with ``r_ij <= 1.1 d_ij``).
This script asks how that network depends on how close to jamming the packing was taken, and
what each window costs.  For every ``bench_packing.py --checkpoint`` file it reports

* the trial's E/N, phi, max|F| against its ftol, and the seconds the run had spent up to it;
* whether the state would pass the packing's certificate: ``max|F| <= ftol`` and no Hessian
  eigenvalue below ``-1e-10`` (Sylvester inertia, :func:`packing_inertia.negative_counts`);
* its bond network against that of the reference state of the same N and seed (a state in
  the default window; the seed is read from the file name, ``n{N}_seed{S}_trial{k}.npz``):
  bonds in one network and not in the other, as a fraction of the reference's bonds.  Bonds
  are taken fully periodic, before the paper's strip geometry.

Usage::

    python validation/bench_packing.py --n 50000 --window 5e-6 1e-5 --checkpoint /tmp/ckw6 --out /tmp/w6.csv
    python validation/packing_window.py --reference validation/_work/ck50k/n50000_seed1_trial11.npz \\
        --reference /tmp/ck5k/n5000_seed1_trial11.npz  /tmp/ck5k/*.npz validation/_work/ck50k/*.npz \\
        /tmp/ckw6/*.npz [--out validation/packing_window.csv] [--figure validation/packing_window.png]
    python validation/packing_window.py --plot-only      # redraw the figure from the committed table

Each file's run is its directory; the cumulative seconds add up the ``seconds`` of the files of
that directory up to the trial.  The checkpoint of the trial a run was resumed from records only
the resumption's seconds when an older ``bench_packing.py`` overwrote it (it no longer does; newer
files say ``resumed``): such a file, or one named by ``--resumed FILE``, shows ``resumed`` and the
cumulative times from it on are left empty.  Needs scikit-sparse (CHOLMOD) for the inertia.
"""
from __future__ import annotations

import argparse
import csv
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agf_net.network import build_bonds  # noqa: E402
from packing_inertia import contact_hessian, load_state, negative_counts  # noqa: E402

FIELDS = ["run", "file", "n", "seed", "trial", "phi", "energy_per_disk", "max_force", "ftol", "seconds",
          "cumulative_seconds", "below_1e-10", "certified", "bonds", "bonds_missing", "bonds_extra",
          "bond_difference"]


def run_key(path: Path, n: int) -> tuple:
    """``(N, seed)`` of a checkpoint (the seed from its name ``n{N}_seed{S}_...``, else None)."""
    m = re.search(r"_seed(\d+)_", path.name)
    return n, int(m.group(1)) if m else None


def bond_keys(pos, diam, box) -> np.ndarray:
    """Sorted ``i * N + j`` of the bonds ``r_ij <= 1.1 d_ij`` (fully periodic)."""
    b = build_bonds(pos, diam, box)
    return np.sort(b[:, 0] * len(pos) + b[:, 1])


def compare_bonds(keys, ref_keys) -> tuple:
    """``(missing, extra)``: reference bonds absent from ``keys``, and bonds absent from the reference."""
    missing = np.setdiff1d(ref_keys, keys, assume_unique=True).size
    extra = np.setdiff1d(keys, ref_keys, assume_unique=True).size
    return int(missing), int(extra)


def analyse(path: Path, refs: dict, resumed: bool = False) -> dict:
    """The row of one checkpoint; ``refs`` maps :func:`run_key` to the reference's bond keys."""
    pos, diam, box, rec = load_state(path)
    H, _ = contact_hessian(pos, diam, box)
    below = negative_counts(H, [1e-10])[0]
    keys = bond_keys(pos, diam, box)
    key = run_key(path, len(pos))
    ref_keys = refs.get(key)
    row = {"run": path.parent.name, "file": path.name, "n": len(pos), "seed": key[1],
           "trial": int(rec.get("trial", -1)),
           "phi": f"{rec['phi']:.10f}", "energy_per_disk": f"{rec['energy_per_disk']:.4e}",
           "max_force": f"{rec['max_force']:.2e}", "ftol": f"{rec['ftol']:.1e}",
           "seconds": ("resumed" if resumed or bool(rec.get("resumed", False))
                       else round(float(rec["seconds"]), 1)),
           "below_1e-10": below,
           "certified": bool(rec["max_force"] <= rec["ftol"] and below == 0), "bonds": keys.size}
    if ref_keys is not None:
        missing, extra = compare_bonds(keys, ref_keys)
        row.update(bonds_missing=missing, bonds_extra=extra,
                   bond_difference=f"{(missing + extra) / ref_keys.size:.2e}")
    return row


def add_cumulative(rows: list[dict]) -> None:
    """``cumulative_seconds`` per run (directory, N, seed), in trial order; empty from a
    resumption record on."""
    by_run: dict = {}
    for r in rows:
        by_run.setdefault(_series(r), []).append(r)
    for run in by_run.values():
        total = 0.0
        for r in sorted(run, key=lambda r: r["trial"]):
            if r["seconds"] == "resumed":
                total = None  # the trial's own time is not recorded
            if total is not None:
                total += r["seconds"]
            r["cumulative_seconds"] = "" if total is None else round(total, 1)


def _series(r) -> tuple:
    return r["run"], r.get("n"), r.get("seed")


def read_table(path: Path) -> list[dict]:
    """The rows of a table this script wrote, with the types :func:`plot` uses."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        r["n"], r["trial"] = int(r["n"]), int(r["trial"])
        r["seed"] = None if r["seed"] in ("", "None") else int(r["seed"])
        if r["certified"] not in ("True", "False"):
            raise ValueError(f"certified must be True or False, got {r['certified']!r}")
        r["certified"] = r["certified"] == "True"
    return rows


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.2))
    runs = sorted({_series(r) for r in rows}, key=lambda s: (s[1], s[0], s[2] is None, s[2] or 0))
    for k, series in enumerate(runs):
        run, n, seed = series
        pts = sorted((r for r in rows if _series(r) == series), key=lambda r: r["trial"])
        e = np.array([float(r["energy_per_disk"]) for r in pts])
        ok = np.array([r["certified"] for r in pts])
        color = f"C{k}"
        label = f"N = {n}, seed {seed} ({run})"
        t = [(ei, float(r["cumulative_seconds"]) / 60, c) for ei, r, c in zip(e, pts, ok)
             if r["cumulative_seconds"] != ""]
        if t:
            te, tt, tc = map(np.array, zip(*t))
            tt = np.maximum(tt, 0.1 / 60)  # seconds are kept to 0.1 s: a 0.0 is drawn at 0.1 s
            ax1.plot(te, tt, "-", color=color, lw=1, label=label)
            ax1.plot(te[tc], tt[tc], "o", color=color)
            ax1.plot(te[~tc], tt[~tc], "o", mfc="none", color=color)
        d = [(ei, float(r["bond_difference"]), c) for ei, r, c in zip(e, pts, ok) if r.get("bond_difference")]
        if d:
            de, dd, dc = map(np.array, zip(*d))
            dd = np.maximum(dd, 1e-6)  # identical networks drawn at the bottom of the log axis
            ax2.plot(de, dd, "-", color=color, lw=1, label=label)
            ax2.plot(de[dc], dd[dc], "o", color=color)
            ax2.plot(de[~dc], dd[~dc], "o", mfc="none", color=color)
    for ax in (ax1, ax2):
        ax.set_xscale("log")
        ax.invert_xaxis()
        ax.set_xlabel("E/N of the trial (eps)")
        ax.axvspan(1e-14, 2e-14, color="0.85", zorder=0)
    ax1.set_yscale("log")
    ax1.axhline(10, color="k", ls=":", lw=1)
    ax1.set_ylabel("minutes since the start of the run")
    ax1.set_title("cost (filled: certified, open: not)")
    ax1.legend(fontsize=7)
    ax2.set_yscale("log")
    ax2.set_ylabel("differing bonds / reference bonds\n(0 drawn at 1e-6)")
    ax2.set_title("bond network against the default-window state")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path, help="bench_packing.py --checkpoint files")
    ap.add_argument("--plot-only", action="store_true",
                    help="redraw --figure from the table --out wrote (no checkpoints needed)")
    ap.add_argument("--reference", type=Path, action="append", default=[],
                    help="state whose bond network the files of its N and seed are compared with (repeatable)")
    here = Path(__file__).resolve().parent
    ap.add_argument("--resumed", type=Path, action="append", default=[],
                    help="a file whose seconds are those of a resumption, not of its trial (repeatable)")
    ap.add_argument("--out", type=Path, default=here / "packing_window.csv")
    ap.add_argument("--figure", type=Path, default=here / "packing_window.png")
    args = ap.parse_args(argv)
    if args.plot_only:
        try:
            rows = read_table(args.out)
        except (OSError, KeyError, ValueError) as exc:
            print(f"packing_window: cannot read {args.out}: {exc}", file=sys.stderr)
            return 2
        plot(rows, args.figure)
        print(f"wrote {args.figure} from {args.out}")
        return 0
    if not args.files:
        print("packing_window: name checkpoint files (or --plot-only)", file=sys.stderr)
        return 2
    try:
        resumed = {p.resolve() for p in args.resumed}
        refs = {}
        for path in args.reference:
            pos, diam, box, _ = load_state(path)
            refs[run_key(path, len(pos))] = bond_keys(pos, diam, box)
        rows = [analyse(path, refs, path.resolve() in resumed) for path in args.files]
    except (OSError, KeyError, ValueError) as exc:
        print(f"packing_window: cannot read a checkpoint: {exc}", file=sys.stderr)
        return 2
    add_cumulative(rows)
    print(f"{'run':>12} {'N':>6} {'seed':>4} {'trial':>5} {'E/N':>10} {'max|F|':>9} {'ftol':>8} {'cert':>5} "
          f"{'minutes':>8} {'bond diff':>9}")
    for r in rows:
        cum = r["cumulative_seconds"]
        minutes = cum / 60 if cum != "" else float("nan")
        print(f"{r['run']:>12} {r['n']:>6} {str(r['seed']):>4} {r['trial']:>5} {r['energy_per_disk']:>10} "
              f"{r['max_force']:>9} {r['ftol']:>8} {str(r['certified']):>5} {minutes:>8.1f} "
              f"{r.get('bond_difference', ''):>9}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.name + ".part")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    tmp.replace(args.out)
    plot(rows, args.figure)
    print(f"wrote {args.out} and {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
