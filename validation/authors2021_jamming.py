"""How close to jamming is the authors' own packing?  Their N = 6400 IC against our protocol.

The authors' public 2021 program ships its initial configuration (``ic6400.npz`` of
``../shared/data/authors-2021/``: 6400 disks, diameters 1 and 1.1, fully periodic, phi =
0.8528).  This script measures, with the same harmonic repulsion ``(eps/2)(1 - r/d)^2`` as
:mod:`agf_net.packing`,

* the IC itself: E/N, max|F|, contacts, the distance to jamming of the harmonic scaling
  (:func:`agf_net.packing.distance_to_jamming`) and the Hessian's inertia (the packing
  certificate's matrix: negative eigenvalues below ``-1e-10``);
* our staged protocol resumed from it (``jammed_packing(resume=...)``: the IC taken as the
  first trial) down to the energy window (default ``[1e-14, 2e-14]``), i.e. the just-jammed
  packing of the authors' own configuration, and after every trial the fraction of the IC's
  bonds (``r_ij <= 1.1 d_ij``, fully periodic) that differ.

It writes a CSV (one row per state: the IC, then every trial) and a short Markdown report.

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python validation/authors2021_jamming.py \\
        [--ic ../shared/data/authors-2021/ic6400.npz] [--window 1e-14 2e-14] [--checkpoint DIR] \\
        [--out validation/authors2021_jamming.csv] [--report validation/authors2021_jamming.md]

Needs scikit-sparse (CHOLMOD) for the inertia.  The data are read from the shared folder,
never copied into the repository.
"""
from __future__ import annotations

import argparse
import csv
import io
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agf_net import mechanics as mech  # noqa: E402
from agf_net.box import Box  # noqa: E402
from agf_net.io import atomic_write_all  # noqa: E402
from agf_net.network import Network  # noqa: E402
from agf_net.packing import (bidisperse_diameters, contact_virial, default_ftol,  # noqa: E402
                             distance_to_jamming, jammed_packing)
from bench_packing import checkpointer  # noqa: E402
from packing_inertia import contact_hessian, negative_counts  # noqa: E402
from packing_window import bond_keys, compare_bonds  # noqa: E402

IC = Path(__file__).resolve().parents[2] / "shared" / "data" / "authors-2021" / "ic6400.npz"
FIELDS = ["state", "kind", "phi", "energy_per_disk", "max_force", "ftol", "contacts", "z",
          "phi_minus_phi_J", "below_1e-10", "bonds", "bonds_missing", "bonds_extra", "bond_difference",
          "seconds"]


def load_ic(path: Path):
    """``(pos, diam, box)`` of an IC file like ``ic6400.npz`` (``pos``, ``diam``, ``box``: fully
    periodic, square), with the protocol's bidisperse diameters (the file's agree with them to the
    round-off of its unit conversion, checked)."""
    z = np.load(path)
    pos, diam, box = (np.asarray(z[k], float) for k in ("pos", "diam", "box"))
    if pos.shape != (len(diam), 2) or not np.all(np.isfinite(pos)):
        raise ValueError(f"'pos' must be finite with shape ({len(diam)}, 2), got {pos.shape}")
    if box.shape != (2,) or box[0] != box[1] or not box[0] > 0:
        raise ValueError(f"'box' must be a square [L, L], got {box.tolist()}")
    L = float(box[0])
    ours = bidisperse_diameters(len(diam))
    if not np.allclose(diam, ours, rtol=0, atol=1e-12):
        raise ValueError("diameters are not 50:50 bidisperse 1 / 1.1 in the protocol's order")
    box = Box([L, L], [True, True])
    return box.wrap(pos), ours, box


def packing_fraction(diam, box) -> float:
    return float(np.sum(np.pi * diam**2 / 4)) / float(box.lengths[0] * box.lengths[1])


def describe(pos, diam, box, ref_keys) -> dict:
    """E/N, max|F|, contacts, phi - phi_J, inertia and bond difference of one state."""
    net = Network(pos, diam, np.zeros((0, 2), np.int64), box)
    plist = mech.PairList(net, skin=0.1)
    E, F = mech.energy_forces(pos, net, plist)
    H, contacts = contact_hessian(pos, diam, box)
    n = len(pos)
    phi = packing_fraction(diam, box)
    keys = bond_keys(pos, diam, box)
    missing, extra = compare_bonds(keys, ref_keys)
    return {"phi": f"{phi:.8f}", "energy_per_disk": f"{E / n:.4e}", "max_force": f"{mech.max_force(F):.2e}",
            "contacts": len(contacts), "z": f"{2 * len(contacts) / n:.4f}",
            "phi_minus_phi_J": f"{distance_to_jamming(phi, E, contact_virial(net, plist)):.3e}",
            "below_1e-10": negative_counts(H, [1e-10])[0], "bonds": keys.size, "bonds_missing": missing,
            "bonds_extra": extra, "bond_difference": f"{(missing + extra) / ref_keys.size:.5f}"}


def report(rows: list[dict], window, total: float, n: int, source: Path) -> str:
    ic, last = rows[0], rows[-1]
    out = io.StringIO()
    out.write(f"# The authors' N = {n} packing against our just-jammed protocol\n\n")
    out.write(f"`validation/authors2021_jamming.py` (IC: `{source.name}`, read, not copied). Energies in eps, "
              "harmonic repulsion `(eps/2)(1 - r/d)^2`; bonds `r_ij <= 1.1 d_ij`, fully periodic; bond difference = bonds in one network and not the other / the IC's bonds.\n\n")
    out.write(f"Our staged protocol resumed from the IC to the window [{window[0]:.0e}, {window[1]:.0e}]: "
              f"{len(rows) - 1} trials, {total:.0f} s, last state {last['kind']}.\n\n")
    out.write("| state | kind | phi | E/N | max\\|F\\| | contacts | phi - phi_J | eigenvalues < -1e-10 "
              "| bonds differing from the IC's |\n|---|---|---|---|---|---|---|---|---|\n")
    for r in rows:
        out.write(f"| {r['state']} | {r['kind']} | {r['phi']} | {r['energy_per_disk']} | {r['max_force']} | "
                  f"{r['contacts']} | {r['phi_minus_phi_J']} | {r['below_1e-10']} | "
                  f"{100 * float(r['bond_difference']):.2f} % |\n")
    out.write(f"\nThe IC sits at phi = {ic['phi']}, E/N = {ic['energy_per_disk']}; the just-jammed state of "
              f"the same configuration at phi = {last['phi']} (phi difference "
              f"{float(ic['phi']) - float(last['phi']):.2e}).\n")
    return out.getvalue()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ic", type=Path, default=IC, help="the IC file (default: the authors' ic6400.npz)")
    ap.add_argument("--window", type=float, nargs=2, default=(1e-14, 2e-14), metavar=("LOW", "HIGH"))
    ap.add_argument("--checkpoint", type=Path, default=None, help="write every trial's state here")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("authors2021_jamming.csv"))
    ap.add_argument("--report", type=Path, default=Path(__file__).with_name("authors2021_jamming.md"))
    a = ap.parse_args(argv)
    if not (0 < a.window[0] < a.window[1]):
        print(f"error: need 0 < LOW < HIGH, got {a.window}", file=sys.stderr)
        return 2
    try:
        pos, diam, box = load_ic(a.ic)
    except (OSError, KeyError, IndexError, ValueError) as exc:
        print(f"error: cannot read the IC {a.ic}: {exc}", file=sys.stderr)
        return 2
    L, n = box.lengths[0], len(pos)
    ref = bond_keys(pos, diam, box)
    rows = [{"state": "IC", "kind": "as read", **describe(pos, diam, box, ref),
             "ftol": f"{default_ftol(L):.1e}", "seconds": ""}]
    resume = {"unit": pos / L, "phi": packing_fraction(diam, box), "kind": "jammed"}
    t0 = time.perf_counter()

    def progress(count, phi, e):
        print(f"  trial {count}: phi = {phi:.10f}  E/N = {e:.3e}  ({time.perf_counter() - t0:.0f} s)",
              file=sys.stderr, flush=True)

    save = None if a.checkpoint is None else checkpointer(a.checkpoint, n, 0)

    def observer(count, t):
        if save is not None:
            save(count, t)
        tbox = Box([t["L"], t["L"]], [True, True])
        rows.append({"state": f"trial {count}" + (" (the IC)" if count == 1 else ""), "kind": t["kind"], **describe(t["pos"], diam, tbox, ref),
                     "ftol": f"{t['ftol']:.1e}", "seconds": f"{t['seconds']:.1f}"})

    # the IC is the run's first trial (resume=); the rng is then not used
    p = jammed_packing(n, np.random.default_rng(0), method="staged", resume=resume, e_low=a.window[0],
                       e_high=a.window[1], progress=progress, observer=observer)
    rows[-1]["kind"] += " (certified)" if p.converged else " (NOT certified)"
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FIELDS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    text = report(rows, a.window, p.seconds, n, a.ic)
    atomic_write_all([(a.out, lambda f: Path(f).write_text(buf.getvalue()), ""),
                      (a.report, lambda f: Path(f).write_text(text), "")])
    print(text)
    return 0 if p.converged else 1


if __name__ == "__main__":
    sys.exit(main())
