"""Figure: the chain/cluster metrics of the default packing window against another one, at
several system sizes (``validation/window_claims.png``).

Each ``--pair LABEL REFERENCE OTHER`` gives two sweep tables (``agf-net sweep`` ``table.csv``)
of the same system size, the reference made with the default window ``[1e-14, 2e-14]`` and the
other with a looser one.  For beta = +1e4 and -1e4 (the paper's extremes) every panel shows a
metric against the constricted fraction ``n / (N/2)`` of the active disks (the stripe
``0.25 < y/L < 0.75`` holds about half of them), mean over the packing seeds with its 95 %
confidence interval (none for a single packing): solid lines the default window, dashed the
other one; the x axis is logarithmic.

Usage::

    .venv/bin/python validation/window_claims_figure.py \\
        --pair "N = 512" validation/claims/table.csv /tmp/loose/table.csv \\
        --pair "N = 5000" /tmp/def5k/table.csv /tmp/loose5k/table.csv \\
        [--out validation/window_claims.png]
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from claims import METRICS, load_table, mean_ci  # noqa: E402

PANELS = [(key, label) for key, label in METRICS
          if key in ("mean_constricted_neighbors", "frac_neighbors_3plus", "largest_fraction", "bond_order_cos2")]
BETAS = (1e4, -1e4)


def curves(rows, beta, key):
    """``(x, mean, half-width)`` over the snapshot n of one beta: x = n / (N/2)."""
    out = []
    for n in sorted({r["n_requested"] for r in rows if r["activity.beta"] == beta}):
        sel = [r for r in rows if r["activity.beta"] == beta and r["n_requested"] == n]
        mu, half, _ = mean_ci([r.get(key, math.nan) for r in sel])
        out.append((n / (0.5 * sel[0]["n_disks"]), mu, half))
    return np.array(out, float).reshape(-1, 3)


def plot(pairs, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5), constrained_layout=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (label, ref, other) in enumerate(pairs):
        for beta, marker in zip(BETAS, ("o", "s")):
            for rows, style, window in ((ref, "-", "default"), (other, "--", "loose")):
                for ax, (key, title) in zip(axes.flat, PANELS):
                    c = curves(rows, beta, key)
                    if not len(c):
                        continue
                    half = np.nan_to_num(c[:, 2])
                    ax.errorbar(c[:, 0], c[:, 1], yerr=half, ls=style, marker=marker, ms=4, capsize=2,
                                color=colours[k % len(colours)], mfc="none" if style == "--" else None,
                                label=f"{label}, beta = {beta:+.0e}, {window}")
                    ax.set_title(title, fontsize=10)
    for ax in axes.flat:  # log x: N = 50,000 runs reach a few per cent, the smaller sizes half
        ax.set_xscale("log")
        ax.set_xlabel("n / (N/2): constricted fraction of the active disks")
    axes.flat[0].legend(fontsize=6.5, ncol=1)
    fig.suptitle("Default packing window [1e-14, 2e-14] (solid) against E/N in [5e-6, 1e-5] (dashed)",
                 fontsize=11)
    tmp = out.with_name(out.stem + ".part" + out.suffix)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("--pair", nargs=3, action="append", metavar=("LABEL", "REFERENCE", "OTHER"),
                    required=True, help="a system size: its label, default-window table, other table")
    ap.add_argument("--out", type=Path, default=HERE / "window_claims.png")
    args = ap.parse_args(argv)
    pairs = []
    try:
        for label, ref, other in args.pair:
            a, b = load_table(Path(ref)), load_table(Path(other))
            for rows, name in ((a, ref), (b, other)):
                if not rows or not {"activity.beta", "n_requested", "n_disks"} <= set(rows[0]):
                    raise ValueError(f"{name} is not a sweep table (no activity.beta / n_requested / n_disks rows)")
            pairs.append((label, a, b))
    except (OSError, ValueError) as exc:
        print(f"window_claims_figure: {exc}", file=sys.stderr)
        return 2
    plot(pairs, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
