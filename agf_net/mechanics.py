"""Energy, forces, sparse Hessian and particle stress of a network.

Pure functions of positions and a :class:`~agf_net.network.Network`.  The pair
law (:mod:`agf_net.pair`) is mapped here over a :class:`PairList`: the bonds
(full harmonic springs) followed by non-bonded candidate pairs (repulsive only
while overlapping).  Displacements come from :meth:`Box.minimum_image` only.

Conventions: ``dr_p = x_j - x_i`` for pair ``p = (i, j)``; ``F = -dE/dx``.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from . import pair as pairlaw
from .network import Network, pairs_within


class PairList:
    """Bonds plus non-bonded candidate pairs within ``max(d) + skin`` (a Verlet list).

    The candidate list stays valid while no disk has moved more than
    ``skin / 2`` since it was built (diameters only shrink in this model, which
    keeps it valid under constriction).  ``epoch`` increments on every rebuild,
    so sparsity patterns keyed on it can be reused in between.

    Parameters
    ----------
    net : Network
    skin : float
        Extra range of the candidate list, in small-disk diameters.
    """

    def __init__(self, net: Network, skin: float = 0.3):
        self.skin = float(skin)
        self.box = net.box
        self.bonds = net.bonds
        self.n = net.n
        self.epoch = -1
        self._max_diam = float(net.diam.max())
        self._bkey = None
        self.rebuild(net.pos)

    def rebuild(self, pos: np.ndarray) -> None:
        cand = pairs_within(pos, self.box, self._max_diam + self.skin)
        if self.bonds.size and cand.size:
            if self._bkey is None:
                self._bkey = np.sort(self.bonds[:, 0] * self.n + self.bonds[:, 1])
            ckey = cand[:, 0] * self.n + cand[:, 1]
            slot = np.minimum(np.searchsorted(self._bkey, ckey), len(self._bkey) - 1)
            cand = cand[self._bkey[slot] != ckey]  # drop the bonded pairs (order kept)
        self.pairs = np.concatenate([self.bonds, cand]).astype(np.int64)
        self.i = self.pairs[:, 0].copy()
        self.j = self.pairs[:, 1].copy()
        self.ends = np.concatenate([self.i, self.j])  # bincount index of pair sums onto disks
        self.bonded = np.zeros(len(self.pairs), dtype=bool)
        self.bonded[: len(self.bonds)] = True
        self.ref_pos = np.array(pos, dtype=np.float64, copy=True)
        self.epoch += 1
        self._geom = None

    def update(self, pos: np.ndarray, diam: np.ndarray | None = None) -> bool:
        """Rebuild if needed; return True when the pair set (and so the pattern) changed."""
        grew = diam is not None and float(diam.max()) > self._max_diam
        if grew:
            self._max_diam = float(diam.max())
        disp = pos - self.ref_pos
        if grew or float(np.max(np.einsum("ij,ij->i", disp, disp))) > (0.5 * self.skin) ** 2:
            self.rebuild(pos)
            return True
        return False


def _geometry(pos, net: Network, plist: PairList):
    """Pair vectors, distances, contact distances and the interacting mask.

    The last result is cached on the pair list, keyed on the identity of the
    position and diameter arrays and the list's epoch (a solver evaluates forces
    and then the Hessian at the same positions).  Callers must not modify
    ``pos`` in place between calls.
    """
    key = (id(pos), id(net.diam), plist.epoch)
    cache = plist._geom
    if cache is not None and cache[0] == key and cache[1] is pos and cache[2] is net.diam:
        return cache[3]
    # np.take: row gathers of an (N, 2) array cost several times less than fancy indexing
    dr = net.box.minimum_image(np.take(pos, plist.j, axis=0) - np.take(pos, plist.i, axis=0))
    r = np.hypot(dr[:, 0], dr[:, 1])
    dij = 0.5 * (np.take(net.diam, plist.i) + np.take(net.diam, plist.j))
    on = plist.bonded | (r < dij)
    out = (dr, r, dij, on)
    plist._geom = (key, pos, net.diam, out)
    return out


def _tether_disp(pos, net: Network):
    return net.box.minimum_image(pos - net.tether_anchor)


def energy(pos, net: Network, plist: PairList) -> float:
    """Total energy (pairs + tethers)."""
    _, r, dij, on = _geometry(pos, net, plist)
    e, _, _ = pairlaw.harmonic(r[on], dij[on])
    total = float(np.sum(e))
    if net.has_tethers:
        u = _tether_disp(pos, net)
        total += 0.5 * float(np.sum(net.tether_k * np.einsum("ij,ij->i", u, u)))
    return total


def energy_forces(pos, net: Network, plist: PairList):
    """Energy and forces ``(N, 2)``; forces obey Newton's third law pair by pair."""
    dr, r, dij, on = _geometry(pos, net, plist)
    # evaluated on every candidate pair and masked (no compaction of the pair arrays); pairs
    # that do not interact contribute exact zeros, so the sums are those over interacting pairs
    with np.errstate(divide="ignore", invalid="ignore"):
        e, de, _ = pairlaw.harmonic(r, dij)
        coef = np.where(on, de / r, 0.0)
    fx = coef * dr[:, 0]  # force on i (dE/dx_i = -de * n)
    fy = coef * dr[:, 1]
    n = net.n
    idx = plist.ends
    forces = np.empty((n, 2))
    forces[:, 0] = np.bincount(idx, np.concatenate([fx, -fx]), minlength=n)
    forces[:, 1] = np.bincount(idx, np.concatenate([fy, -fy]), minlength=n)
    total = float(np.sum(e[on]))
    if net.has_tethers:
        u = _tether_disp(pos, net)
        total += 0.5 * float(np.sum(net.tether_k * np.einsum("ij,ij->i", u, u)))
        forces -= net.tether_k[:, None] * u
    return total, forces


def max_force(forces: np.ndarray) -> float:
    """The one convergence measure of agf-net: ``max_i |F_i|``."""
    return float(np.sqrt(np.max(np.einsum("ij,ij->i", forces, forces)))) if len(forces) else 0.0


def pair_stiffness(pos, net: Network, plist: PairList):
    """2x2 stiffness blocks ``K_p = V'' n n^T + (V'/r)(I - n n^T)`` (P, 2, 2), zero where off."""
    dr, r, dij, on = _geometry(pos, net, plist)
    K = np.empty((len(r), 2, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        _, de, d2e = pairlaw.harmonic(r, dij)
        t = de / r
        a = (d2e - t) / (r * r)
    dx, dy = dr[:, 0], dr[:, 1]
    kxy = np.where(on, a * dx * dy, 0.0)
    K[:, 0, 0] = np.where(on, a * dx ** 2 + t, 0.0)
    K[:, 0, 1] = kxy
    K[:, 1, 0] = kxy
    K[:, 1, 1] = np.where(on, a * dy ** 2 + t, 0.0)
    return K


class HessianPattern:
    """Fixed CSC pattern of the Hessian for a set of pairs, with pinned dofs removed.

    Assembly is one ``bincount`` into the stored ``data`` layout, so the matrix's
    pattern is identical between calls and a symbolic factorisation can be reused.
    Every diagonal entry is present (for shifts and tethers).

    Parameters
    ----------
    i, j : (P,) int
        The pairs whose 2x2 blocks enter the matrix.
    n : int
        Number of disks.
    fixed : (k,) int
        Degrees of freedom (``2*i + axis``) removed from the matrix (pinning).
    lower : bool
        Store only the lower triangle (what CHOLMOD reads).
    """

    def __init__(self, i, j, n: int, fixed=(), lower: bool = True):
        self.fixed = tuple(int(f) for f in fixed)
        self.lower = lower
        self.n_pairs = len(i)
        ndof = 2 * n
        keep = np.ones(ndof, dtype=bool)
        keep[list(self.fixed)] = False
        newidx = np.full(ndof, -1, dtype=np.int64)
        newidx[keep] = np.arange(int(keep.sum()))
        self.keep = keep
        self.nred = int(keep.sum())
        i = np.asarray(i, dtype=np.int64)
        j = np.asarray(j, dtype=np.int64)
        a = np.array([0, 0, 1, 1])
        b = np.array([0, 1, 0, 1])
        # entry order per pair: block (i,i), (j,j), (i,j), (j,i); each block 4 entries (a,b)
        ri = 2 * i[:, None] + a[None]
        rj = 2 * j[:, None] + a[None]
        ci = 2 * i[:, None] + b[None]
        cj = 2 * j[:, None] + b[None]
        rows = np.concatenate([ri, rj, ri, rj], axis=1).ravel()
        cols = np.concatenate([ci, cj, cj, ci], axis=1).ravel()
        diag = np.arange(ndof)
        rows = np.concatenate([rows, diag])
        cols = np.concatenate([cols, diag])
        rr, cc = newidx[rows], newidx[cols]
        ok = (rr >= 0) & (cc >= 0)
        if lower:
            ok &= rr >= cc
        key = cc[ok] * self.nred + rr[ok]
        uniq, inv = np.unique(key, return_inverse=True)
        inv = inv.ravel()
        self.nnz = len(uniq)
        self.indices = (uniq % self.nred).astype(np.int32)
        colcount = np.bincount(uniq // self.nred, minlength=self.nred)
        self.indptr = np.concatenate([[0], np.cumsum(colcount)]).astype(np.int32)
        self.ndof = ndof
        self._matrix = None
        # scatter operator: data = S @ [K.ravel(), diag_extra]; each kept entry of the 16 per pair
        # is +-K[p, a, b], so S has one +-1 per kept entry
        npair = len(i)
        src_pair = np.repeat(np.arange(npair), 16)
        src_ab = np.tile(np.arange(4), 4 * npair)  # (a, b) index within the 2x2 block
        sign = np.tile(np.repeat([1.0, 1.0, -1.0, -1.0], 4), npair)
        src = np.concatenate([4 * src_pair + src_ab, 4 * npair + diag])
        sign = np.concatenate([sign, np.ones(ndof)])
        self._scatter = sp.csr_matrix((sign[ok], (inv, src[ok])), shape=(self.nnz, 4 * npair + ndof))
        self._zero_diag = np.zeros(ndof)

    def assemble(self, K: np.ndarray, diag_extra: np.ndarray | None = None) -> sp.csc_matrix:
        """Matrix from pair blocks ``K`` (P,2,2) and an extra diagonal (2N,) (tethers)."""
        d = self._zero_diag if diag_extra is None else diag_extra
        data = self._scatter @ np.concatenate([K.ravel(), d])
        if self._matrix is None:
            self._matrix = sp.csc_matrix((data, self.indices, self.indptr), shape=(self.nred, self.nred))
            self._matrix.has_sorted_indices = True
        else:
            self._matrix.data[:] = data  # same pattern: overwrite in place, no validation
        return self._matrix


def tether_diagonal(net: Network) -> np.ndarray | None:
    if not net.has_tethers:
        return None
    return np.repeat(net.tether_k, 2)


def hessian(net: Network, pos=None, plist: PairList | None = None) -> sp.csr_matrix:
    """Full sparse Hessian ``(2N, 2N)`` (dof ``2*i + axis``), symmetric, all entries."""
    pos = net.pos if pos is None else pos
    plist = PairList(net) if plist is None else plist
    pat = HessianPattern(plist.i, plist.j, net.n, lower=False)
    return pat.assemble(pair_stiffness(pos, net, plist), tether_diagonal(net)).tocsr()


def particle_stress(net: Network, pos=None, plist: PairList | None = None) -> np.ndarray:
    """Particle stress sigma(i) of Eq. (5): ``sum_j (r_ij/d_ij - 1)`` over interacting partners.

    Partners are the bonded disks and the overlapping non-bonded ones; tethers do
    not count.  Positive = tensile.  Returns (N,) float64.

    Examples
    --------
    Two bonded disks stretched to r = 1.2 d: each carries sigma = 0.2.
    """
    pos = net.pos if pos is None else pos
    plist = PairList(net) if plist is None else plist
    _, r, dij, on = _geometry(pos, net, plist)
    s = pairlaw.strain(r[on], dij[on])
    ii, jj = plist.i[on], plist.j[on]
    return np.bincount(ii, s, minlength=net.n) + np.bincount(jj, s, minlength=net.n)


def net_energy_forces(net: Network):
    """Convenience: energy and forces of a network at its own positions."""
    return energy_forces(net.pos, net, PairList(net))
