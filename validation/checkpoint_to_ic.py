"""Turn a ``bench_packing.py --checkpoint`` state into an initial configuration for ``packing.source``.

A checkpoint holds a trial's end positions ``pos`` (N, 2) and box length ``L`` of the fully
periodic packing, but not the diameters: those are the protocol's, ``bidisperse_diameters(N)``
(the first half 1, the rest 1.1 by default).  The output ``.npz`` has ``pos``, ``diam`` and
``box`` ``[L, L]``, the initial-configuration format of ``agf_net.sources``; a scene with
``packing.source = OUT.npz`` then builds the paper's network on it (bonds ``r <= 1.1 d_ij``,
periodic in x, free in y; the active stripe by the disks' y range).  This lets a run use a
packing that took an hour to make, e.g. the N = 50,000 default-window state of
``validation/_work/ck50k/``::

    .venv/bin/python validation/checkpoint_to_ic.py validation/_work/ck50k/n50000_seed1_trial11.npz /tmp/ic.npz
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from agf_net.packing import bidisperse_diameters  # noqa: E402


def convert(src: Path, out: Path, ratio: float = 1.1, fraction_small: float = 0.5) -> dict:
    """Write the initial configuration of checkpoint ``src`` to ``out``; returns what it holds.

    Raises ValueError (with the reason) for a file that is not a packing checkpoint."""
    try:
        with np.load(src) as d:
            pos, L = np.asarray(d["pos"], float), float(d["L"])
            e = float(d["energy_per_disk"]) if "energy_per_disk" in d.files else float("nan")
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise ValueError(f"{src}: not a bench_packing checkpoint ({exc})") from None
    if pos.ndim != 2 or pos.shape[1] != 2 or len(pos) < 2 or not np.all(np.isfinite(pos)):
        raise ValueError(f"{src}: pos must be a finite (N, 2) array with N >= 2, got shape {pos.shape}")
    if not (np.isfinite(L) and L > 0):
        raise ValueError(f"{src}: L must be a positive length, got {L}")
    diam = bidisperse_diameters(len(pos), ratio, fraction_small)
    tmp = out.with_name(out.name + ".part.npz")
    np.savez(tmp, pos=pos, diam=diam, box=np.array([L, L]))
    tmp.replace(out)
    return {"n": len(pos), "L": L, "energy_per_disk": e}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--ratio", type=float, default=1.1, help="diameter ratio of the packing")
    ap.add_argument("--fraction-small", type=float, default=0.5)
    args = ap.parse_args(argv)
    try:
        info = convert(args.checkpoint, args.out, args.ratio, args.fraction_small)
    except ValueError as exc:
        print(f"checkpoint_to_ic: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: N = {info['n']}, L = {info['L']:.6f}, E/N = {info['energy_per_disk']:.3e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
