"""How crystalline are the paper's packings, and does it matter for the chains?

The paper (Sec. III.B) takes a 50:50 mixture of diameters 1 and 1.1 "to prevent formation of
hexagonal ordered structures".  A helper's audit found hexagonal grains in our N = 512
packings instead.  This script measures it, with :func:`agf_net.analysis.hexatic_order` over
the network's bonds (global ``|<psi6_i>|`` and local ``<|psi6_i|>``):

* our packings of the paper's scene, packing seeds 1..S (N = 512, ratio 1.1, the default
  window), each with its phi and, from one constriction run per feedback sign, the
  percolation onset n* of the constricted disks at beta = 1e4 (chains) and at beta = 10;
* the same protocol at diameter ratio 1.4 (the usual glass-former, for reference);
* the authors' own 6400-disk initial configuration (``../shared/data/authors-2021/ic6400.npz``,
  read from there, never copied; fully periodic, bonds r <= 1.1 d_ij), if present;

and the rank correlations (Spearman) of psi6 with phi and with n* over the seeds.  It writes a
CSV (one row per packing) and a Markdown report.

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python validation/packing_order.py [--seeds 20] [--ref-seeds 10] \\
        [--out validation/packing_order.csv] [--report validation/packing_order.md]

About 4 minutes at the defaults on the 2-core development machine (the packings dominate).
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr
from tqdm import tqdm

from agf_net.analysis import hexatic_order, percolation_onset
from agf_net.box import Box
from agf_net.network import Network, build_bonds
from agf_net.run import initial_network, run_protocol
from agf_net.scene import default_scene, merge, validate

HERE = Path(__file__).resolve().parent
IC = HERE.parent.parent / "shared" / "data" / "authors-2021" / "ic6400.npz"
BETAS = (1e4, 10.0)
N_TARGET = 141  # the paper's Fig. 7 range (and the claims ensemble's)


def scene_for(seed: int, ratio: float, beta: float) -> dict:
    return validate(merge(default_scene(), {"packing": {"seed": seed, "size_ratio": ratio},
                                            "activity": {"beta": beta},
                                            "run": {"n_target": N_TARGET, "figures": False,
                                                    "trajectory": False}}))


def n_star(net0: Network, scene: dict):
    result = run_protocol(net0, scene)
    ev = result.events
    return percolation_onset(net0, [e.particle for e in ev], [e.n for e in ev])["n_star"]


def packing_row(seed: int, ratio: float, with_runs: bool) -> dict:
    t0 = time.perf_counter()
    net, info = initial_network(scene_for(seed, ratio, BETAS[0]))
    h = hexatic_order(net)
    row = {"source": f"agf-net N=512 ratio {ratio:g}", "seed": seed, "n": net.n, "phi": info["phi"],
           "energy_per_disk": info["packing_energy_per_disk"], "psi6_global": h["psi6_global"],
           "psi6_local": h["psi6_local"]}
    for beta in BETAS:
        row[f"n_star_beta_{beta:g}"] = n_star(net, scene_for(seed, ratio, beta)) if with_runs else None
    row["seconds"] = time.perf_counter() - t0
    return row


def authors_row() -> dict | None:
    if not IC.is_file():
        return None
    with np.load(IC) as z:
        pos, diam, box = np.asarray(z["pos"], float), np.asarray(z["diam"], float), np.asarray(z["box"], float)
    b = Box(box, periodic=[True, True])
    net = Network(pos, diam, build_bonds(b.wrap(pos), diam, b), b)
    h = hexatic_order(net)
    phi = float(np.pi / 4 * np.sum(diam ** 2) / np.prod(box))
    return {"source": "authors' 2021 IC (ic6400.npz)", "seed": None, "n": net.n, "phi": phi,
            "energy_per_disk": None, "psi6_global": h["psi6_global"], "psi6_local": h["psi6_local"],
            **{f"n_star_beta_{beta:g}": None for beta in BETAS}, "seconds": 0.0}


def correlations(rows: list) -> list:
    """(x, y, Spearman rho, p, samples) over the paper-scene rows where both are defined."""
    out = []
    for x, y in (("psi6_global", "phi"), ("psi6_local", "phi"),
                 *[(p, f"n_star_beta_{b:g}") for b in BETAS for p in ("psi6_global", "psi6_local")]):
        pts = [(r[x], r[y]) for r in rows if r[x] is not None and r[y] is not None]
        if len(pts) >= 4:
            rho, p = spearmanr(*zip(*pts))
            out.append((x, y, float(rho), float(p), len(pts)))
    return out


def _fmt(v, spec=".4f"):
    return "-" if v is None else format(v, spec) if isinstance(v, float) else str(v)


def report(rows: list, corr: list, seconds: float) -> str:
    lines = ["# Hexatic order of the packings (`validation/packing_order.py`)", "",
             "psi6 over the bonds r <= 1.1 d_ij (`agf_net.analysis.hexatic_order`): global "
             "`|<psi6_i>|` (1: one triangular crystal; grains of other orientations lower it) and local "
             "`<|psi6_i|>` (1: every disk's bonds at 60-degree steps). n*: percolation onset of the "
             f"constricted disks in one run to n = {N_TARGET} (run.seed 0; `-`: none by then).", "",
             "| packing | seed | phi | psi6 global | psi6 local | n* (beta = 1e4) | n* (beta = 10) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['source']} | {_fmt(r['seed'])} | {_fmt(r['phi'])} | {_fmt(r['psi6_global'], '.3f')} | "
                     f"{_fmt(r['psi6_local'], '.3f')} | {_fmt(r['n_star_beta_10000'])} | {_fmt(r['n_star_beta_10'])} |")
    lines += ["", "Summary (median, range):", ""]
    for src in dict.fromkeys(r["source"] for r in rows):
        sel = [r for r in rows if r["source"] == src]
        g = np.array([r["psi6_global"] for r in sel])
        loc = np.array([r["psi6_local"] for r in sel])
        lines.append(f"- {src} ({len(sel)}): psi6 global {np.median(g):.3f} ({g.min():.3f}-{g.max():.3f}), "
                     f"local {np.median(loc):.3f} ({loc.min():.3f}-{loc.max():.3f})")
    lines += ["", "Spearman rank correlations over the paper-scene packings:", "",
              "| x | y | rho | p | samples |", "|---|---|---|---|---|"]
    lines += [f"| {x} | {y} | {rho:+.2f} | {p:.2g} | {n} |" for x, y, rho, p, n in corr]
    lines += ["", f"Made in {seconds:.0f} s."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="paper-scene packing seeds 1..S (with runs)")
    ap.add_argument("--ref-seeds", type=int, default=10, help="ratio-1.4 packing seeds 1..S (no runs)")
    ap.add_argument("--out", default=str(HERE / "packing_order.csv"))
    ap.add_argument("--report", default=str(HERE / "packing_order.md"))
    a = ap.parse_args(argv)
    if a.seeds < 1 or a.ref_seeds < 0:
        print("packing_order: --seeds must be >= 1 and --ref-seeds >= 0", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    jobs = [(s, 1.1, True) for s in range(1, a.seeds + 1)] + [(s, 1.4, False) for s in range(1, a.ref_seeds + 1)]
    rows = [packing_row(*job) for job in tqdm(jobs, desc="packings", unit="packing", disable=None)]
    paper = [r for r in rows if r["source"].endswith("ratio 1.1")]
    ic = authors_row()
    if ic is not None:
        rows.append(ic)
    corr = correlations(paper)
    cols = list(rows[0])
    text = "\n".join([",".join(cols)] + [",".join("" if r[c] is None else repr(r[c]) if isinstance(r[c], float)
                                                   else str(r[c]) for c in cols) for r in rows]) + "\n"
    Path(a.out).write_text(text)
    Path(a.report).write_text(report(rows, corr, time.perf_counter() - t0))
    print(report(rows, corr, time.perf_counter() - t0))
    return 0


if __name__ == "__main__":
    sys.exit(main())
