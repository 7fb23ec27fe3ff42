"""How far from a minimum are the trials of a packing run?  Hessian inertia of checkpointed states.

For every ``bench_packing.py --checkpoint`` file given, this counts the eigenvalues of the
packing's Hessian (purely repulsive, fully periodic, one disk pinned as in
:func:`agf_net.packing.polish`) below three thresholds, by Sylvester's law of inertia: the
number of negative pivots of CHOLMOD's simplicial ``LDL^T`` of ``H + t I`` is the number of
eigenvalues of ``H`` below ``-t``.  The thresholds are

* ``t = 1e-10``, the packing's stability certificate (``shift_floor``);
* ``t = max|F|`` of the state;
* ``t = CURVATURE_PER_FORCE * max|F|``, the slack of :meth:`NewtonSolver.certify`: a state
  stationary only to ``max|F| = f`` has Hessian eigenvalues of order ``+-f`` along the
  mechanisms of the minimum it approaches, so eigenvalues above ``-10 f`` do not show that it
  is a saddle, only that it is not converged.

It also reports the contacts, the rattlers (disks left with fewer than 3 contacts by iterated
pruning) and the backbone's excess contacts ``Z_b - 2 (N_b - 1)`` (0: isostatic).

``--modes FILE`` also writes every eigenvalue below ``-1e-10`` with its mode's shape: the
participation ratio ``(sum_i w_i)^2 / sum_i w_i^2`` of the disks' weights ``w_i = |v_i|^2`` (1: one
disk moves; ``N``: all alike), the largest weight and the contacts of the disk that carries it
(shift-invert Lanczos, SciPy's ``eigsh``, on CHOLMOD's factor of ``H + beta I``, with ``beta`` raised
until that is positive definite: then every eigenvalue lies above ``-beta``).

Usage::

    python validation/bench_packing.py --n 5000 --checkpoint /tmp/ck5k --out /tmp/bp.csv
    python validation/packing_inertia.py /tmp/ck5k/*.npz validation/_work/ck50k/*.npz \\
        [--out validation/packing_inertia.csv]

The checkpoints do not store the diameters: they are those of :func:`bidisperse_diameters`
with the defaults (50:50, ratio 1.1), as in every run of ``bench_packing.py``.  Needs
scikit-sparse (CHOLMOD); at N = 50,000 one file takes about 2 s per threshold.
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agf_net import mechanics as mech  # noqa: E402
from agf_net.box import Box  # noqa: E402
from agf_net.io import atomic_write_all  # noqa: E402
from agf_net.network import Network  # noqa: E402
from agf_net.packing import bidisperse_diameters, pinned_contact_pattern, pinned_disk  # noqa: E402
from agf_net.solvers.newton import CURVATURE_PER_FORCE  # noqa: E402

FIELDS = ["file", "n", "trial", "kind", "phi", "energy_per_disk", "max_force", "ftol", "contacts",
          "rattlers", "backbone_excess", "below_1e-10", "below_max_force", "below_10_max_force"]


def load_state(path: Path):
    """``(pos, diam, box, record)`` of a checkpoint file."""
    z = np.load(path)
    pos = np.asarray(z["pos"], dtype=np.float64)
    L = float(z["L"])
    rec = {k: z[k].item() if z[k].ndim == 0 else z[k] for k in z.files if k not in ("pos", "unit")}
    return pos, bidisperse_diameters(len(pos)), Box([L, L], [True, True]), rec


def contact_hessian(pos, diam, box):
    """Lower-triangle pinned Hessian (CSC) of the overlapping pairs, and the contact pairs."""
    net = Network(pos, diam, np.zeros((0, 2), np.int64), box)
    plist = mech.PairList(net, skin=0.1)
    K = mech.pair_stiffness(pos, net, plist)
    on = np.flatnonzero(K.reshape(len(K), 4).any(axis=1))
    pat = pinned_contact_pattern(plist, on, net.n)  # the matrix of polish()'s certificate
    return pat.assemble(K[on]), plist.pairs[on]


def negative_counts(H, shifts) -> list:
    """Eigenvalues of ``H`` below ``-t`` for each ``t`` of ``shifts``: the negative pivots of the
    simplicial LDL^T of ``H + t I`` (one symbolic analysis for all of them)."""
    from sksparse import cholmod

    f = cholmod.analyze(H, mode="simplicial")
    counts = []
    for t in shifts:
        f.cholesky_inplace(H, beta=t)
        d = f.D()
        if not np.all(np.isfinite(d)):
            raise ArithmeticError("LDL^T broke down (a zero pivot): inertia unknown")
        counts.append(int(np.sum(d < 0)))
    return counts


def negative_count(H, shift: float) -> int:
    """Eigenvalues of ``H`` below ``-shift`` (:func:`negative_counts` for one shift)."""
    return negative_counts(H, [shift])[0]


MODE_FIELDS = ["file", "n", "kind", "max_force", "index", "eigenvalue", "participation", "top_weight",
               "top_contacts"]


def negative_modes(H, pairs: np.ndarray, n: int, below: float = 1e-10, count: int | None = None) -> list:
    """The eigenvalues of the pinned contact Hessian ``H`` (lower triangle, from
    :func:`contact_hessian`) below ``-below``, lowest first, as dicts with ``eigenvalue``,
    ``participation`` (in disks), ``top_weight`` and ``top_contacts`` (see the module docstring).
    ``count``: their number if already known (:func:`negative_count` of ``H`` and ``below``)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla
    from sksparse import cholmod

    k = negative_count(H, below) if count is None else int(count)
    if k == 0:
        return []
    full = (H + sp.tril(H, -1).T).tocsc()
    factor = cholmod.analyze(full, mode="simplicial")  # LDL^T: its pivots give the inertia
    beta = 1e-6
    while True:  # raise beta until H + beta I is positive definite: all eigenvalues above -beta
        factor.cholesky_inplace(full, beta=beta)
        if np.all(factor.D() > 0):
            break
        beta *= 3.0
        if beta > 10.0:
            raise ArithmeticError("H + beta I is not positive definite even at beta = 10")
    op = sla.LinearOperator(full.shape, matvec=factor, dtype=np.float64)
    try:
        v0 = np.random.default_rng(0).standard_normal(full.shape[0])  # ARPACK's own start is random
        vals, vecs = sla.eigsh(full, k=k, sigma=-beta, OPinv=op, which="LM", tol=1e-10, v0=v0)
    except sla.ArpackNoConvergence:
        raise ArithmeticError(f"Lanczos did not converge for the {k} negative modes") from None
    deg = np.bincount(pairs.ravel(), minlength=n)
    pinned = pinned_disk(pairs, n)  # the disk whose two dofs H does not have
    modes = []
    for j in np.argsort(vals):
        v = np.insert(vecs[:, j], 2 * pinned, [0.0, 0.0]).reshape(n, 2)
        w = (v ** 2).sum(axis=1)
        w /= w.sum()
        top = int(np.argmax(w))
        modes.append({"eigenvalue": float(vals[j]), "participation": float(1.0 / np.sum(w ** 2)),
                      "top_weight": float(w[top]), "top_contacts": int(deg[top])})
    return modes


def backbone(pairs: np.ndarray, n: int):
    """``(rattlers, excess)``: disks pruned for fewer than 3 contacts, and ``Z_b - 2 (N_b - 1)``."""
    alive = np.ones(n, dtype=bool)
    while True:
        keep = alive[pairs[:, 0]] & alive[pairs[:, 1]]
        deg = np.bincount(pairs[keep].ravel(), minlength=n)
        drop = alive & (deg < 3)
        if not drop.any():
            break
        alive &= ~drop
    nb = int(alive.sum())
    return n - nb, int(keep.sum()) - 2 * (nb - 1) if nb else 0


def analyse(path: Path, modes: list | None = None) -> dict:
    """The inertia row of one checkpoint; its negative modes are appended to ``modes`` if given."""
    pos, diam, box, rec = load_state(path)
    H, pairs = contact_hessian(pos, diam, box)
    f = float(rec.get("max_force", np.nan))
    rattlers, excess = backbone(pairs, len(pos))
    below = negative_counts(H, [1e-10, max(f, 1e-300), max(CURVATURE_PER_FORCE * f, 1e-300)])
    row = {"file": path.name, "n": len(pos), "trial": rec.get("trial", ""), "kind": rec.get("kind", ""),
           "phi": rec.get("phi", ""), "energy_per_disk": rec.get("energy_per_disk", ""), "max_force": f,
           "ftol": rec.get("ftol", ""), "contacts": len(pairs), "rattlers": rattlers,
           "backbone_excess": excess, "below_1e-10": below[0], "below_max_force": below[1],
           "below_10_max_force": below[2]}
    if modes is not None:
        for m in negative_modes(H, pairs, len(pos), count=below[0]):
            modes.append({"file": path.name, "n": len(pos), "kind": row["kind"], "max_force": f,
                          "index": below[0]} | m)
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("files", nargs="+", type=Path, help="bench_packing.py --checkpoint files")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "packing_inertia.csv")
    ap.add_argument("--modes", type=Path, default=None, metavar="FILE",
                    help="also write the negative modes (eigenvalue, participation, ...) to FILE")
    args = ap.parse_args(argv)
    try:
        import sksparse.cholmod  # noqa: F401
    except ImportError:
        print("packing_inertia: needs scikit-sparse (CHOLMOD) for the LDL^T inertia", file=sys.stderr)
        return 2
    rows, modes = [], [] if args.modes is not None else None
    head = f"{'file':32s} {'kind':>9s} {'E/N':>10s} {'max|F|':>9s} {'contacts':>8s} {'ratt':>5s} " \
           f"{'excess':>6s} {'<-1e-10':>7s} {'<-f':>5s} {'<-10f':>5s}"
    print(head)
    for path in args.files:
        try:
            row = analyse(path, modes)
        except (OSError, KeyError, ValueError, ArithmeticError) as exc:
            print(f"packing_inertia: {path}: {exc}", file=sys.stderr)
            return 2
        rows.append(row)
        print(f"{row['file']:32s} {row['kind']:>9s} {float(row['energy_per_disk']):10.3e} "
              f"{row['max_force']:9.2e} {row['contacts']:8d} {row['rattlers']:5d} {row['backbone_excess']:6d} "
              f"{row['below_1e-10']:7d} {row['below_max_force']:5d} {row['below_10_max_force']:5d}", flush=True)
    outputs = [(args.out, csv_writer(FIELDS, rows), ".csv")]
    if modes is not None:
        outputs.append((args.modes, csv_writer(MODE_FIELDS, modes), ".csv"))
    atomic_write_all(outputs)  # both tables or neither
    for path, _, _ in outputs:
        print(f"wrote {path}")
    return 0


def csv_writer(fields: list, rows: list):
    """A ``write_fn`` for :func:`agf_net.io.atomic_write_all`: ``rows`` as CSV with ``fields``."""
    def write(tmp):
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=fields)
            w.writeheader()
            w.writerows(rows)
    return write


if __name__ == "__main__":
    sys.exit(main())
