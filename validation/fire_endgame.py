"""Can a long first-order minimisation finish the packing's end game?  FIRE from checkpoints.

The staged packing path (``agf_net.packing``) reaches the default energy window at N = 20,000
and 50,000 but often leaves its in-window trials unfinished: max|F| 1e-12 ... 1e-7 after 150
regularised Newton steps, against ``ftol`` ~ 6e-13 / 9e-13 (``validation/packing_large_n.md``).
This script continues such checkpointed states with FIRE 2.0 (Guenole et al., Comput. Mater.
Sci. 175, 109584 (2020); semi-implicit Euler, unit masses), compiled from
``validation/fire_endgame.c`` with the system's ``gcc`` at the first call (cached next to the
user's temporary files), and then runs :func:`agf_net.packing.polish`, whose factorisation is
the packing's stability certificate.  It prints the force trace and writes one CSV row per file.

Usage::

    python validation/bench_packing.py --n 20000 --seed 2 --max-minimizations 15 --checkpoint CK
    python validation/fire_endgame.py CK/n20000_seed2_trial15.npz --steps 300000 [--out F.csv]

``--perturb S`` adds Gaussian noise of size ``S`` to the positions first (a control: from a
certified minimum FIRE must find its way back).  The disks are renumbered along a
serpentine of 4 x 4 cells for memory locality (results are mapped back).  Checkpoints carry no
diameters: they are those of :func:`bidisperse_diameters` (50:50, ratio 1.1), as in every run
of ``bench_packing.py``.  One BLAS thread; about 0.6 ms per step at N = 20,000 and 1.6 ms at
N = 50,000 on the 2-core machine.
"""
from __future__ import annotations

import argparse
import csv
import ctypes
import hashlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agf_net import packing as pk  # noqa: E402
from agf_net.blas import single_threaded  # noqa: E402
from agf_net.box import Box  # noqa: E402
from agf_net.network import Network  # noqa: E402

SOURCE = Path(__file__).with_name("fire_endgame.c")
FIELDS = ["file", "n", "e_start", "fmax_start", "ftol", "steps", "fmax_min", "fmax_end", "e_end",
          "reached_ftol", "certified", "polish_iterations", "fmax_polished", "seconds"]


def load_library():
    src = SOURCE.read_bytes()
    lib = Path(tempfile.gettempdir()) / f"agf_fire_{hashlib.sha256(src).hexdigest()[:12]}.so"
    if not lib.exists():
        tmp = lib.with_suffix(".tmp.so")
        subprocess.run(["gcc", "-O3", "-ffp-contract=off", "-shared", "-fPIC", "-o", str(tmp), str(SOURCE), "-lm"],
                       check=True)
        tmp.replace(lib)
    c = ctypes.CDLL(str(lib))
    vp, i64, f8 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double
    c.fire_run.restype = i64
    c.fire_run.argtypes = [i64, vp, vp, vp, vp, vp, vp, i64, vp, vp, f8, vp, vp, f8, i64, vp]
    return c


def _ptr(a):
    return a.ctypes.data_as(ctypes.c_void_p)


def serpentine_order(pos, L, cell=4.0):
    """Disk order along rows of ``cell``-sized cells, alternating direction (memory locality)."""
    c = np.floor(np.mod(pos, L) / cell).astype(np.int64)
    nc = int(np.ceil(L / cell))
    key = c[:, 1] * nc + np.where(c[:, 1] % 2 == 0, c[:, 0], nc - 1 - c[:, 0])
    return np.argsort(key, kind="stable")


def fire(lib, disks, pos, ftol, maxsteps, dt0=0.1, dtmax=1.0, log_every=20000, log=print):
    """FIRE from ``pos``; returns ``(pos, E, max|F|, steps, the least max|F| at the ends of the kernel's calls)``."""
    n = disks.n
    box = Box([disks.L, disks.L], [True, True])
    x = np.ascontiguousarray(pos, dtype=np.float64).copy()
    v, F = np.zeros_like(x), np.zeros_like(x)
    state = np.array([dt0, 0.25, 0, 0, 0], float)
    par = np.array([dtmax, 0.02 * dt0, 1.1, 0.5, 0.25, 0.99, 5], float)
    out = np.zeros(4)
    t0, total, nextlog, rebuilds, fmin = time.perf_counter(), 0, log_every, 0, np.inf
    while True:
        disks.rebuild(x)
        rebuilds += 1
        I = np.ascontiguousarray(disks.i, dtype=np.int64)
        J = np.ascontiguousarray(disks.j, dtype=np.int64)
        dij = np.ascontiguousarray(disks.dij)
        ref = x.copy()
        sep = x[J] - x[I]
        S = np.ascontiguousarray(box.minimum_image(sep) - sep)  # each pair's image shift, fixed until the next build
        while True:
            chunk = min(maxsteps - total, max(1, nextlog - total))
            st = lib.fire_run(n, _ptr(x), _ptr(v), _ptr(F), _ptr(I), _ptr(J), _ptr(dij), len(I), _ptr(S), _ptr(ref),
                              (0.5 * disks.skin) ** 2, _ptr(state), _ptr(par), ftol, chunk, _ptr(out))
            total += int(out[2])
            fmin = min(fmin, out[1])
            if total >= nextlog or st == 0:
                log(f"{total:8d} {time.perf_counter() - t0:7.1f} s  E/N {out[0] / n:.7e}  max|F| {out[1]:.3e}  "
                    f"contacts {int(out[3])}  dt {state[0]:.3g}  list builds {rebuilds}")
                nextlog += log_every
            if st == 0 or total >= maxsteps:
                return x, float(out[0]), float(out[1]), total, float(fmin)
            if st == 2:
                break


def run_file(lib, path, z, steps, dtmax, skin, perturb, save=None):
    """FIRE and the certificate for the checkpoint ``z`` (its arrays, as read from ``path``)."""
    pos, L, ftol = np.array(z["pos"], dtype=np.float64), float(z["L"]), float(z["ftol"])
    n = len(pos)
    diam = pk.bidisperse_diameters(n)
    if perturb > 0:
        pos = pos + perturb * np.random.default_rng(0).standard_normal(pos.shape)
    order = serpentine_order(pos, L)
    disks = pk._Disks(diam[order], L, skin=skin)
    e0, f0 = float(z["energy_per_disk"]), float(z["max_force"])
    print(f"{path}: N = {n}, E/N {e0:.7e}, max|F| {f0:.2e}, ftol {ftol:.2e}", flush=True)
    t = time.perf_counter()
    x, E, fm, total, fmin = fire(lib, disks, pos[order], ftol, steps, dtmax=dtmax,
                                 log=lambda s: print(s, flush=True))
    back = np.empty_like(x)
    back[order] = x
    box = Box([L, L], [True, True])
    net = Network(box.wrap(back), diam, np.zeros((0, 2), np.int64), box)
    with single_threaded():
        _, _, fp, stable, its = pk.polish(net, ftol)
    row = {"file": str(path), "n": n, "e_start": e0, "fmax_start": f0, "ftol": ftol, "steps": total,
           "fmax_min": fmin, "fmax_end": fm, "e_end": E / n, "reached_ftol": fm <= ftol,
           "certified": bool(stable and fp <= ftol), "polish_iterations": its, "fmax_polished": fp,
           "seconds": round(time.perf_counter() - t, 1)}
    if save is not None:  # a checkpoint of the end state, for bench_packing.py --resume and this script
        z.update(pos=net.pos, unit=net.pos / L, energy_per_disk=E / n, max_force=fm, kind="unstable",
                 seconds=row["seconds"])
        np.savez(Path(save) / (Path(path).stem + "_fire.npz"), **z)
    print(f"  -> max|F| {fm:.3e} after {total} steps (lowest logged {fmin:.3e}); polish: {its} steps, "
          f"max|F| {fp:.3e}, stable {stable}: certified {row['certified']}", flush=True)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", type=Path)
    ap.add_argument("--steps", type=float, default=3e5)
    ap.add_argument("--dtmax", type=float, default=1.0)
    ap.add_argument("--skin", type=float, default=0.1)
    ap.add_argument("--perturb", type=float, default=0.0)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--save", type=Path, help="directory for the end states (FILE_fire.npz, checkpoint format)")
    a = ap.parse_args(argv)
    if a.steps < 1 or not (a.dtmax > 0 and a.skin > 0 and a.perturb >= 0):
        print("fire_endgame: need --steps >= 1, --dtmax > 0, --skin > 0 and --perturb >= 0", file=sys.stderr)
        return 2
    records = {}
    for f in a.files:
        try:
            with np.load(f) as z:
                records[f] = z = dict(z)
            pos, L, ftol = np.asarray(z["pos"], dtype=np.float64), float(z["L"]), float(z["ftol"])
            float(z["energy_per_disk"]), float(z["max_force"])
        except (OSError, KeyError, ValueError, TypeError) as exc:
            print(f"fire_endgame: {f}: not a bench_packing.py checkpoint ({exc})", file=sys.stderr)
            return 2
        if pos.ndim != 2 or pos.shape[1] != 2 or not np.all(np.isfinite(pos)) or not (L > 0 and ftol > 0):
            print(f"fire_endgame: {f}: positions must be finite (N, 2), L and ftol positive", file=sys.stderr)
            return 2
    try:
        lib = load_library()
    except (OSError, subprocess.CalledProcessError) as exc:
        print(f"fire_endgame: cannot build {SOURCE.name} with gcc ({exc})", file=sys.stderr)
        return 2
    if a.save is not None and not a.save.is_dir():
        print(f"fire_endgame: --save {a.save}: not a directory", file=sys.stderr)
        return 2
    rows = [run_file(lib, f, records[f], int(a.steps), a.dtmax, a.skin, a.perturb, a.save) for f in a.files]
    if a.out:
        with open(a.out, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=FIELDS)
            w.writeheader()
            w.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
