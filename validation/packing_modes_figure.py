"""Figure: the negative Hessian modes of in-window packing states against N
(``validation/packing_modes_window.png``).

Reads the two tables of ``packing_inertia.py FILES --out INERTIA --modes MODES`` and draws three
panels:

(a) the distribution of the index of the in-window states, i.e. the number of eigenvalues below
    -1e-10, per N, as ``P(index >= k)``;
(b) the fraction of states with index 0 (a certified state has index 0) against N, with the fit
    ``exp(-N / N0)`` through the sizes where it is nonzero; a size with none is drawn at ``1 / count``
    as an upper bound;
(c) each mode's participation ratio (disks) against its eigenvalue, per N.

Usage::

    .venv/bin/python validation/packing_modes_figure.py \\
        [--inertia validation/packing_inertia_window.csv] [--modes validation/packing_modes_window.csv] \\
        [--out validation/packing_modes_window.png]
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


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


def zero_fit(indices: dict):
    """``(fractions, N0)``: ``{N: (states of index 0, states)}`` and the ``N0`` of the least-squares
    fit of ``log P0 = -N / N0`` through the sizes with ``P0 > 0`` (None if there are none)."""
    frac = {n: (int(np.sum(v == 0)), len(v)) for n, v in indices.items()}
    pts = [(n, math.log(z / t)) for n, (z, t) in frac.items() if z > 0]
    if not pts or all(y == 0 for _, y in pts):
        return frac, None
    n = np.array([p[0] for p in pts], float)
    y = np.array([p[1] for p in pts])
    slope = float(np.dot(n, y) / np.dot(n, n))  # through the origin: P0 = 1 at N = 0
    return frac, -1.0 / slope


def plot(indices: dict, modes: list, out: Path) -> float | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frac, n0 = zero_fit(indices)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.3), constrained_layout=True)
    colours = dict(zip(indices, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    ax = axes[0]
    for n, v in indices.items():
        k = np.arange(0, v.max() + 2)
        ax.step(k, [np.mean(v >= j) for j in k], where="post", color=colours[n], label=f"N = {n:,} ({len(v)} states)")
    ax.set(xlabel="index k (eigenvalues below -1e-10)", ylabel="P(index >= k)", title="(a) index of the in-window states")
    ax.legend()
    ax = axes[1]
    for n, (z, t) in frac.items():
        if z:
            ax.plot(n, z / t, "o", color=colours[n], label=f"N = {n:,}: {z} of {t}")
        else:
            ax.plot(n, 1.0 / t, "v", color=colours[n], label=f"N = {n:,}: none of {t} (upper bound 1/{t})")
    if n0 is not None:
        grid = np.linspace(0, max(indices) * 1.05, 100)
        ax.plot(grid, np.exp(-grid / n0), "k--", label=f"exp(-N / {n0:.0f})")
    ax.set(yscale="log", xlabel="N", ylabel="fraction with index 0", title="(b) landings a certificate can pass")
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
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return n0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inertia", type=Path, default=HERE / "packing_inertia_window.csv")
    ap.add_argument("--modes", type=Path, default=HERE / "packing_modes_window.csv")
    ap.add_argument("--out", type=Path, default=HERE / "packing_modes_window.png")
    args = ap.parse_args(argv)
    try:
        indices = indices_by_size(read_rows(args.inertia, ("n", "below_1e-10")))
        modes = read_rows(args.modes, ("n", "eigenvalue", "participation"))
        [(float(m["eigenvalue"]), float(m["participation"])) for m in modes]
    except (OSError, ValueError, KeyError) as exc:
        print(f"packing_modes_figure: {exc}", file=sys.stderr)
        return 2
    tmp = args.out.with_name(args.out.stem + ".part" + args.out.suffix)
    n0 = plot(indices, modes, tmp)
    tmp.replace(args.out)
    for n, (z, t) in zero_fit(indices)[0].items():
        print(f"N = {n}: {t} states, {z} of index 0, mean index {indices[n].mean():.1f}")
    print(f"N0 = {n0:.0f}" if n0 else "N0: no size with index 0", f"; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
