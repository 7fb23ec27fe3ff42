"""Do the paper's observables depend on the packing's energy window?  Paired comparison of two
claims ensembles that differ only in ``packing.energy_window``.

The committed ensemble of ``validation/claims.py`` (20 packings x 5 beta, to n = 141) uses the
default window ``[1e-14, 2e-14]``.  The same sweep with another window (same packing seeds, same
constriction seeds) gives a second table; this script pairs the runs by (packing seed, beta, n)
and reports, for every chain/cluster metric of ``claims.py`` and the percolation onset n*, the
two means and the mean paired difference with its 95 % confidence interval.

Usage::

    # validation/window_claims.toml: the sweep of claims.py plus
    #   packing = { energy_window = [5e-6, 1e-5] }   in [base]
    .venv/bin/agf-net sweep validation/window_claims.toml --out /tmp/loose --workers 2
    .venv/bin/python validation/window_claims.py /tmp/loose/table.csv \\
        [--reference validation/claims/table.csv] [--out validation/window_claims.md]

Other sizes: ``validation/window_claims_n5000.toml`` and ``..._loose.toml`` (both windows swept),
then ``--reference DEF5K/table.csv --n 250,500,750,1000,1250,1375 --title "N = 5000"``; the
commands of every committed table are in ``validation/packing_window.md``.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from claims import BETAS, METRICS, load_table, mean_ci  # noqa: E402

N_SHOWN = (50, 100, 141)


def paired(ref_rows, rows, beta, n, key):
    """``(reference values, other values)`` of the runs present in both, paired by packing seed."""
    def by_seed(table):
        return {r["packing.seed"]: r.get(key, math.nan) for r in table
                if r["activity.beta"] == beta and (n is None or r["n_requested"] == n)}
    a, b = by_seed(ref_rows), by_seed(rows)
    seeds = sorted(set(a) & set(b))
    return np.array([a[s] for s in seeds], float), np.array([b[s] for s in seeds], float)


def fmt(mu, half) -> str:
    if not math.isfinite(mu):
        return "—"
    return f"{mu:.3f}" if not math.isfinite(half) else f"{mu:.3f} ± {half:.3f}"


def compare(ref_rows, rows, ns=N_SHOWN) -> tuple[list[str], int, int, int]:
    """Markdown table lines, the number of comparisons, of those with a confidence interval (two
    or more pairs) and of those whose paired CI excludes 0.

    ``ns``: the snapshot n shown; every beta of ``claims.BETAS`` present in both tables.  A
    comparison of a single pair is listed without an interval."""
    lines = ["| beta | n | metric | default window | other window | paired difference (95 % CI) |",
             "|---|---|---|---|---|---|"]
    total = with_ci = excluded = 0
    cases = [(key, label, n) for key, label in METRICS for n in ns] + [("n_star", "percolation onset n*", None)]
    for beta in BETAS:
        for key, label, n in cases:
            a, b = paired(ref_rows, rows, beta, n, key)
            ok = np.isfinite(a) & np.isfinite(b)
            if not ok.any():
                continue
            d_mu, d_half, _ = mean_ci(list((b - a)[ok]))
            total += 1
            with_ci += math.isfinite(d_half)
            flag = " (one pair)" if ok.sum() == 1 else ""
            if math.isfinite(d_half) and abs(d_mu) > d_half:
                excluded += 1
                flag = " **(CI excludes 0)**"
            ma, ha, _ = mean_ci(list(a[ok]))
            mb, hb, _ = mean_ci(list(b[ok]))
            lines.append(f"| {beta:g} | {n if n is not None else '—'} | {label} | {fmt(ma, ha)} | {fmt(mb, hb)} | "
                         f"{fmt(d_mu, d_half)}{flag} |")
    return lines, total, with_ci, excluded


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    ap.add_argument("table", type=Path, help="table.csv of the other-window sweep")
    ap.add_argument("--reference", type=Path, default=HERE / "claims" / "table.csv")
    ap.add_argument("--out", type=Path, default=HERE / "window_claims.md")
    ap.add_argument("--label", default="E/N in [5e-6, 1e-5]", help="name of the other window in the output")
    ap.add_argument("--n", default=",".join(map(str, N_SHOWN)),
                    help="comma-separated snapshot n to compare (default %(default)s)")
    ap.add_argument("--title", default="", help="added to the heading, e.g. the system size")
    args = ap.parse_args(argv)
    try:
        ns = tuple(int(v) for v in args.n.split(","))
        if not ns or min(ns) < 0:
            raise ValueError
    except ValueError:
        print(f"window_claims: --n must be comma-separated non-negative integers, got {args.n!r}", file=sys.stderr)
        return 2
    try:
        ref_rows, rows = load_table(args.reference), load_table(args.table)
        lines, total, with_ci, excluded = compare(ref_rows, rows, ns)
    except (OSError, KeyError, ValueError) as exc:
        print(f"window_claims: cannot compare the tables: {exc}", file=sys.stderr)
        return 2
    if total == 0:
        print("window_claims: the tables share no (packing seed, beta, n) runs", file=sys.stderr)
        return 2
    seeds = len({r["packing.seed"] for r in rows})
    title = f" ({args.title})" if args.title else ""
    head = [f"# Claims metrics{title}: default packing window against {args.label}", "",
            f"Paired by packing seed ({seeds} seed{'s' if seeds != 1 else ''}), beta and n; "
            "generated by `validation/window_claims.py` "
            f"from `{args.reference.name}` and the other window's sweep table.", "",
            (f"{excluded} of {with_ci} paired differences have a 95 % confidence interval that excludes 0 "
             f"(about {0.05 * with_ci:.0f} would by chance if the window changed nothing and the comparisons were "
             f"independent; they are not: the same runs appear at {len(ns)} n)." if with_ci else
             f"Single pairs only: {total} differences without confidence intervals; one run per window "
             "says nothing about the spread between packings."), ""]
    text = "\n".join(head + lines) + "\n"
    tmp = args.out.with_name(args.out.name + ".part")
    tmp.write_text(text)
    tmp.replace(args.out)
    print("\n".join(head))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
