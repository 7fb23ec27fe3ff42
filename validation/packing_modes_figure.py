"""Figure: the negative Hessian modes of in-window packing states against N
(``validation/packing_modes_window.png``).

Reads the two tables of ``packing_inertia.py FILES --out INERTIA --modes MODES`` and draws three
panels:

(a) the distribution of the index of the in-window states, i.e. the number of eigenvalues below
    -1e-10, per N, as ``P(index >= k)``;
(b) per run (N, seed, from the files' names ``n{N}_seed{S}_trial{k}.npz``), its in-window states
    up to and with the certified one: filled if the run was certified, an open triangle (a lower
    bound) if it was not; the line joins the medians of the certified runs;
(c) each mode's participation ratio (disks) against its eigenvalue, per N.

Usage::

    .venv/bin/python validation/packing_modes_figure.py \\
        [--inertia validation/packing_inertia_window.csv] [--modes validation/packing_modes_window.csv] \\
        [--out validation/packing_modes_window.png]
"""
from __future__ import annotations

import argparse
import csv
import re
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from agf_net.io import atomic_write  # noqa: E402


def read_rows(path: Path, needed: tuple) -> list:
    """The rows of a CSV table that has the columns ``needed`` (``ValueError`` otherwise)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise ValueError(f"{path}: no rows")
    missing = [k for k in needed if k not in rows[0]]
    if missing:
        raise ValueError(f"{path}: missing columns {missing}")
    return rows


def indices_by_size(rows) -> dict:
    """``{N: sorted array of the states' index}`` of an inertia table."""
    out = {}
    for r in rows:
        out.setdefault(int(r["n"]), []).append(int(r["below_1e-10"]))
    return {n: np.sort(np.array(v)) for n, v in sorted(out.items())}


def in_window_trials(rows) -> dict:
    """``{N: [(seed, in-window states, certified), ...]}`` of an inertia table whose files are named
    ``n{N}_seed{S}_trial{k}.npz``; a certified run's count includes its certified state."""
    runs = {}
    for r in rows:
        m = re.match(r"n(\d+)_seed(\d+)_trial\d+", Path(r["file"]).name)
        if m is None:
            raise ValueError(f"{r['file']}: not a checkpoint name n{{N}}_seed{{S}}_trial{{k}}.npz")
        key = (int(m.group(1)), int(m.group(2)))
        count, certified = runs.get(key, (0, False))
        runs[key] = (count + 1, certified or r["kind"] == "jammed")
    out = {}
    for (n, seed), (count, certified) in sorted(runs.items()):
        out.setdefault(n, []).append((seed, count, certified))
    return out


def plot(indices: dict, runs: dict, modes: list, out: Path, fmt: str = "png") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4.3), constrained_layout=True)
    colours = dict(zip(indices, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    ax = axes[0]
    for n, v in indices.items():
        k = np.arange(0, v.max() + 2)
        ax.step(k, [np.mean(v >= j) for j in k], where="post", color=colours[n], label=f"N = {n:,} ({len(v)} states)")
    ax.set(xlabel="index k (eigenvalues below -1e-10)", ylabel="P(index >= k)", title="(a) index of the in-window states")
    ax.legend()
    ax = axes[1]
    medians = []
    for n, rs in runs.items():
        done = [c for _, c, ok in rs if ok]
        ax.plot([n] * len(done), done, "o", color=colours.get(n, "k"), alpha=0.7,
                label=f"N = {n:,}: {len(done)} of {len(rs)} runs certified")
        left = [c for _, c, ok in rs if not ok]
        if left:
            ax.plot([n] * len(left), left, "^", mfc="none", color=colours.get(n, "k"), ms=9)
        if done:
            medians.append((n, float(np.median(done))))
    if medians:
        ax.plot(*zip(*medians), "k--", lw=1, label="median of the certified runs")
    ax.set(yscale="log", xlabel="N", ylabel="in-window states until certified",
           title="(b) end game per run (open: not certified yet)")
    ax.legend(fontsize=8)
    ax = axes[2]
    for n in indices:
        sel = [m for m in modes if int(m["n"]) == n]
        if sel:
            ax.scatter([-float(m["eigenvalue"]) for m in sel], [float(m["participation"]) for m in sel], s=6,
                       color=colours[n], alpha=0.5, label=f"N = {n:,} ({len(sel)} modes)")
    ax.set(xscale="log", yscale="log", xlabel="-eigenvalue", ylabel="participation ratio (disks)",
           title="(c) shape of the negative modes")
    ax.legend(fontsize=8)
    fig.savefig(out, dpi=110, format=fmt)  # out may be a temporary name
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inertia", type=Path, default=HERE / "packing_inertia_window.csv")
    ap.add_argument("--modes", type=Path, default=HERE / "packing_modes_window.csv")
    ap.add_argument("--out", type=Path, default=HERE / "packing_modes_window.png")
    args = ap.parse_args(argv)
    try:
        rows = read_rows(args.inertia, ("file", "n", "kind", "below_1e-10"))
        indices, runs = indices_by_size(rows), in_window_trials(rows)
        modes = read_rows(args.modes, ("n", "eigenvalue", "participation"))
        for m in modes:  # numbers, or a clear error before anything is drawn
            float(m["eigenvalue"]), float(m["participation"])
    except (OSError, ValueError, KeyError) as exc:
        print(f"packing_modes_figure: {exc}", file=sys.stderr)
        return 2
    fmt = args.out.suffix.lstrip(".") or "png"
    atomic_write(args.out, lambda tmp: plot(indices, runs, modes, Path(tmp), fmt), args.out.suffix)
    for n, v in indices.items():
        done = sorted(c for _, c, ok in runs[n] if ok)
        print(f"N = {n}: {len(v)} in-window states, {int(np.sum(v == 0))} of index 0, mean index {v.mean():.1f}; "
              f"{len(done)} of {len(runs[n])} runs certified after {done} in-window states")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
