"""Energy, forces, sparse Hessian and particle stress of a network.

Pure functions of positions and a :class:`~agf_net.network.Network`.  The pair
law (:mod:`agf_net.pair`) is mapped here over a :class:`PairList`: the bonds
(full harmonic springs) followed by non-bonded candidate pairs (repulsive only
while overlapping).  Displacements come from :meth:`Box.minimum_image` only.

Conventions: ``dr_p = x_j - x_i`` for pair ``p = (i, j)``; ``F = -dE/dx``.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from . import pair as pairlaw
from .errors import InputError
from .network import Network, checked_positions, pairs_within
from .spkernels import RawCSR, csr_matvec, csr_matvecs

EPS = np.finfo(float).eps


class PairList:
    """Bonds plus non-bonded candidate pairs within ``max(d) + skin`` (a Verlet list).

    The candidate list stays valid while no two disks have moved by more than
    ``skin`` together since it was built: a pair outside the list started more than
    ``max(d) + skin`` apart, so it can only come into contact once the sum of its two
    displacements exceeds ``skin``, and that sum is at most the sum of the two largest
    displacements.  (Diameters only shrink in this model, which keeps it valid under
    constriction.)  ``max_disp`` is half that sum at the last check (a bound that grows
    by at most the largest step of any disk).  ``epoch`` increments on every rebuild,
    so sparsity patterns keyed on it can be reused in between.

    Parameters
    ----------
    net : Network
    skin : float
        Extra range of the candidate list, in small-disk diameters.  In a periodic box too
        small for it (range ``max(d) + skin`` not below half the box) the skin is reduced
        to fit, to 0.9 of the room left (``skin_requested`` keeps the asked value): a
        smaller skin only means more frequent rebuilds.  A box with no room at all
        (``max(d)`` not below half of it) is an :class:`InputError`.
    """

    def __init__(self, net: Network, skin: float = 0.3):
        self.skin = float(skin)
        if not (math.isfinite(self.skin) and self.skin >= 0):  # a negative skin would drop contacts
            raise InputError(f"the pair list's skin must be finite and >= 0, got {skin}")
        self.box = net.box
        self.bonds = net.bonds
        self.n = net.n
        self.epoch = -1
        self.skin_requested = self.skin
        periodic = self.box.lengths[self.box.periodic]
        self._half = 0.5 * float(periodic.min()) if periodic.size else math.inf  # the box does not change
        self._max_diam = float(net.diam.max())
        self._bkey = None
        self.rebuild(net.pos)

    def rebuild(self, pos: np.ndarray) -> None:
        reach = self._max_diam + self.skin
        if reach >= self._half:
            room = self._half - self._max_diam
            if not room > 0:
                raise InputError(f"the largest disk ({self._max_diam:.3g}) is not below half the periodic "
                                 f"box ({self._half:.3g}): pairs would interact with more than one image")
            self.skin = 0.9 * room  # (see the class docstring)
            reach = self._max_diam + self.skin
        cand = pairs_within(pos, self.box, reach)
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
        self.scatter = _scatter_matrix(self.i, self.j, self.n)
        self._dij = None
        self.bonded = np.zeros(len(self.pairs), dtype=bool)
        self.bonded[: len(self.bonds)] = True
        self.ref_pos = np.array(pos, dtype=np.float64, copy=True)
        self.epoch += 1
        self.max_disp = 0.0  # half the sum of the two largest displacements from ref_pos (last check)
        self._geom = None
        self._floppy = None

    def update(self, pos: np.ndarray, diam: np.ndarray | None = None) -> bool:
        """Rebuild if needed; return True when the pair set (and so the pattern) changed."""
        grew = diam is not None and float(diam.max()) > self._max_diam
        if grew:
            self._max_diam = float(diam.max())
        disp = pos - self.ref_pos
        if len(disp) >= 2:
            sq = np.einsum("ij,ij->i", disp, disp)
            top = np.partition(sq, len(sq) - 2)[-2:]  # the two largest squared displacements
            m = 0.5 * (float(top[0]) ** 0.5 + float(top[1]) ** 0.5)
        else:
            m = float(np.sqrt(np.sum(disp * disp)))
        if grew or m > 0.5 * self.skin:
            self.rebuild(pos)
            return True
        self.max_disp = m
        return False


def _scatter_matrix(i, j, n):
    """``(N, P)`` CSR with ``S @ f = sum_p (+f_p at i_p, -f_p at j_p)``, summed in the order of
    ``np.bincount(concat([i, j]), concat([f, -f]))``: per disk first its pairs as ``i``, then
    as ``j``, each in pair order (so both give the same bits)."""
    npair = len(i)
    ends = np.concatenate([i, j])
    order = np.argsort(ends, kind="stable")  # by disk; within a disk, i-roles (t < P) first
    cols = np.concatenate([np.arange(npair), np.arange(npair)])[order]
    vals = np.concatenate([np.ones(npair), -np.ones(npair)])[order]
    indptr = np.concatenate([[0], np.cumsum(np.bincount(ends, minlength=n))])
    return RawCSR(vals, cols, indptr, (n, npair))


def _contact_distance(net: Network, plist: PairList) -> np.ndarray:
    """``d_ij = (d_i + d_j)/2`` of the pairs, cached on the list while the diameters are unchanged."""
    c = plist._dij
    if c is not None and c[0] is net.diam and c[1] == net.diam.tobytes():  # bytes: a cheap memcmp
        return c[2]
    dij = 0.5 * (np.take(net.diam, plist.i) + np.take(net.diam, plist.j))
    plist._dij = [net.diam, net.diam.tobytes(), dij, None]
    return dij


def _curvature(net: Network, plist: PairList) -> np.ndarray:
    """``V''`` of the pairs (a function of ``d_ij`` only), cached with the contact distances."""
    dij = _contact_distance(net, plist)
    c = plist._dij
    if c[3] is None:
        c[3] = pairlaw.harmonic_curvature(dij)
    return c[3]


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
    dr = net.box.minimum_image(np.take(pos, plist.j, axis=0) - np.take(pos, plist.i, axis=0), inplace=True)
    r = np.hypot(dr[:, 0], dr[:, 1])
    dij = _contact_distance(net, plist)
    on = plist.bonded | (r < dij)
    out = (dr, r, dij, on)
    plist._geom = (key, pos, net.diam, out, {})
    return out


def _pair_coefficient(pos, net: Network, plist: PairList) -> np.ndarray:
    """``V'(r)/r`` of the interacting pairs, exact zeros elsewhere: the force coefficient, which
    is also the transverse stiffness of the Hessian blocks.  Cached with the geometry, so that
    the Hessian at the positions of a force evaluation reuses it (the same bits)."""
    _, r, dij, on = _geometry(pos, net, plist)
    derived = plist._geom[4]
    coef = derived.get("coef")
    if coef is None:
        with np.errstate(divide="ignore", invalid="ignore"):
            coef = derived["coef"] = np.where(on, pairlaw.harmonic_slope(r, dij) / r, 0.0)
    return coef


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
        e, de = pairlaw.harmonic_force(r, dij)
        coef = plist._geom[4]["coef"] = np.where(on, de / r, 0.0)
    # force on i of each pair (dE/dx_i = -de * n), summed onto the disks by one sparse product
    forces = csr_matvecs(plist.scatter, coef[:, None] * dr)
    total = float(np.sum(e[on]))
    if net.has_tethers:
        u = _tether_disp(pos, net)
        total += 0.5 * float(np.sum(net.tether_k * np.einsum("ij,ij->i", u, u)))
        forces -= net.tether_k[:, None] * u
    return total, forces


def max_force(forces: np.ndarray) -> float:
    """The one convergence measure of agf-net: ``max_i |F_i|``."""
    return math.sqrt(max_norm2(forces)) if len(forces) else 0.0


def max_norm2(v: np.ndarray) -> float:
    """``max_i |v_i|^2`` of an ``(N, 2)`` array (the same bits as an einsum of the rows, at a
    third of its cost for N ~ 500)."""
    s = v * v
    return float((s[:, 0] + s[:, 1]).max())


def pair_stiffness(pos, net: Network, plist: PairList):
    """2x2 stiffness blocks ``K_p = V'' n n^T + (V'/r)(I - n n^T)`` (P, 2, 2), zero where off."""
    dr, r, dij, on = _geometry(pos, net, plist)
    t = _pair_coefficient(pos, net, plist)  # V'/r, zero where off
    K = np.empty((len(r), 2, 2))
    d2e = _curvature(net, plist)
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.where(on, (d2e - t) / (r * r), 0.0)  # (V'' - V'/r) / r^2, zero where off
    dx, dy = dr[:, 0], dr[:, 1]
    kxy = a * dx * dy
    K[:, 0, 0] = a * dx ** 2 + t
    K[:, 0, 1] = kxy
    K[:, 1, 0] = kxy
    K[:, 1, 1] = a * dy ** 2 + t
    return K


class HessianPattern:
    """Fixed CSC pattern of the Hessian for a set of pairs, with pinned dofs removed.

    The structure is built directly from the pairs (no sort of all entries): per disk
    its 2x2 diagonal block, per pair its off-diagonal block(s).  Assembly writes the
    matrix's ``data`` in place: off-diagonal entries are ``-K_p``, diagonal blocks are
    the sums of ``K_p`` over the disk's pairs (in pair order) plus the extra diagonal.
    The pattern is identical between calls, so a symbolic factorisation can be reused.
    Every diagonal entry is present (for shifts and tethers).

    Parameters
    ----------
    i, j : (P,) int
        The pairs whose 2x2 blocks enter the matrix (each unordered pair at most once).
    n : int
        Number of disks.
    fixed : (k,) int
        Degrees of freedom (``2*i + axis``) removed from the matrix (pinning).
    lower : bool
        Store only the lower triangle (what CHOLMOD reads).

    Complexity: O(N + P) memory, O((N + P) log(N + P)) to build, O(N + P) to assemble.
    """

    def __init__(self, i, j, n: int, fixed=(), lower: bool = True):
        self.fixed = tuple(int(f) for f in fixed)
        self.lower = lower
        i = np.asarray(i, dtype=np.int64)
        j = np.asarray(j, dtype=np.int64)
        self.n_pairs = npair = len(i)
        self.ndof = ndof = 2 * n
        keep = np.ones(ndof, dtype=bool)
        keep[list(self.fixed)] = False
        newidx = np.full(ndof, -1, dtype=np.int64)
        newidx[keep] = np.arange(int(keep.sum()))
        self.keep = keep
        self.nred = nred = int(keep.sum())
        disks = np.arange(n, dtype=np.int64)
        paired = np.unique(np.concatenate([i, j]))  # disks with a pair have full 2x2 blocks
        # diagonal blocks: (a, b) entries of each disk's block; the (a, a) ones for every disk
        d_ab = [(0, 0), (1, 0), (1, 1)] if lower else [(0, 0), (0, 1), (1, 0), (1, 1)]
        # off-diagonal blocks: lower: (rows of max(i, j), cols of min(i, j)); full: both blocks
        hi, lo = np.maximum(i, j), np.minimum(i, j)
        blocks = [(hi, lo)] if lower else [(i, j), (j, i)]
        rows, cols, kinds = [], [], []  # kind: ("d", a, b) or ("o", a, b, block)
        self._diag_disks = []
        for a, b in d_ab:
            q = disks if a == b else paired
            rows.append(2 * q + a)
            cols.append(2 * q + b)
            kinds.append(("d", a, b))
            self._diag_disks.append(q)
        for k, (r_d, c_d) in enumerate(blocks):
            for a in (0, 1):
                for b in (0, 1):
                    rows.append(2 * r_d + a)
                    cols.append(2 * c_d + b)
                    kinds.append(("o", a, b))
        sizes = [len(r) for r in rows]
        rr = newidx[np.concatenate(rows)]
        cc = newidx[np.concatenate(cols)]
        ok = (rr >= 0) & (cc >= 0)
        key = np.where(ok, cc * nred + rr, -1)
        order = np.argsort(key[ok], kind="stable")
        self.nnz = int(ok.sum())
        slot = np.full(len(key), -1, dtype=np.int64)  # position in data of every candidate entry
        slot[np.flatnonzero(ok)[order]] = np.arange(self.nnz)
        kept_keys = key[ok][order]
        self.indices = (kept_keys % nred).astype(np.int32)
        colcount = np.bincount(kept_keys // nred, minlength=nred)
        self.indptr = np.concatenate([[0], np.cumsum(colcount)]).astype(np.int32)
        # gather maps with the pinned entries dropped: off-diagonal entries take -K.ravel()[off_src],
        # diagonal-block entries take D.ravel()[diag_src] with D (N, 4) the per-disk sums of K
        off_dst, off_src, diag_dst, diag_src = [], [], [], []
        start = 0
        for k, (kind, size) in enumerate(zip(kinds, sizes)):
            sl = slot[start:start + size]
            good = sl >= 0
            src = np.flatnonzero(good)
            ab = 2 * kind[1] + kind[2]
            if kind[0] == "d":
                diag_dst.append(sl[good])
                diag_src.append(4 * self._diag_disks[k][src] + ab)
            else:
                off_dst.append(sl[good])
                off_src.append(4 * src + ab)
            start += size
        self._off_dst = np.concatenate(off_dst)
        self._off_src = np.concatenate(off_src)
        self._diag_dst = np.concatenate(diag_dst)
        self._diag_src = np.concatenate(diag_src)
        # disk-pair incidence (N, P); its product with K sums each disk's blocks in pair order
        self._incidence = sp.csr_matrix((np.ones(2 * npair), (np.stack([i, j], axis=1).ravel(),
                                                               np.repeat(np.arange(npair), 2))),
                                        shape=(n, npair))
        self._extra_cols = np.array([0, 3])  # the (0,0) and (1,1) components of D
        self.n = n
        self._matrix = None

    def assemble(self, K: np.ndarray, diag_extra: np.ndarray | None = None) -> sp.csc_matrix:
        """Matrix from pair blocks ``K`` (P,2,2) and an extra diagonal (2N,) (tethers)."""
        data = np.empty(self.nnz)
        data[self._off_dst] = -np.take(K.reshape(-1), self._off_src)
        D = self._incidence @ K.reshape(-1, 4)  # (N, 4) block sums per disk
        if diag_extra is not None:
            D[:, self._extra_cols] += diag_extra.reshape(-1, 2)
        data[self._diag_dst] = np.take(D.reshape(-1), self._diag_src)
        return self.store(data)

    def store(self, data: np.ndarray) -> sp.csc_matrix:
        """The pattern's matrix with ``data`` (in CSC order) written in; built once, then
        overwritten in place (same pattern: no validation, and a symbolic analysis stays valid)."""
        if self._matrix is None:
            self._matrix = sp.csc_matrix((data, self.indices, self.indptr), shape=(self.nred, self.nred))
            self._matrix.has_sorted_indices = True
        else:
            self._matrix.data[:] = data
        return self._matrix


class PatternAssembler:
    """Assembly of a :class:`HessianPattern` straight from the pair list's stiffness blocks.

    One sparse product ``data = M @ K.ravel()`` (``K``: :func:`pair_stiffness` of the
    list's pairs) replaces the gathers of :meth:`HessianPattern.assemble`, with the same
    sums in the same order (bit-identical).  ``M`` is built once per pattern in terms of
    the pattern's pairs; :meth:`bind` maps it onto a pair list (once per list epoch).
    ``covers`` marks the list's pairs that have a slot in the pattern (the bonds and the
    pattern's non-bonded pairs): an interacting pair outside it needs a new pattern.

    Parameters
    ----------
    pattern : HessianPattern
    pattern_keys : (Q,) int
        ``i * N + j`` of the pattern's pairs, in pattern order.
    plist : PairList
    """

    def __init__(self, pattern: HessianPattern, pattern_keys, plist: PairList):
        self.pattern = pattern
        self.pattern_keys = np.asarray(pattern_keys, dtype=np.int64)
        rows, cols, vals = [], [], []  # cols in pattern-pair space: 4 * pattern pair + component
        # off-diagonal entries: -K of one pair
        rows.append(pattern._off_dst)
        cols.append(pattern._off_src)
        vals.append(-np.ones(len(pattern._off_src)))
        # diagonal-block entries: sums of K over the disk's pattern pairs, in the incidence's order
        q, ab = np.divmod(pattern._diag_src, 4)
        inc = pattern._incidence
        counts = np.diff(inc.indptr)[q]
        t = np.repeat(np.arange(len(q)), counts)
        at = inc.indptr[q][t] + np.arange(len(t)) - np.repeat(np.cumsum(counts) - counts, counts)
        rows.append(pattern._diag_dst[t])
        cols.append(4 * inc.indices[at] + ab[t])
        vals.append(inc.data[at])
        rows, cols, vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        # CSR in the order built (per entry: its pairs in incidence order): csr_matvec sums each
        # row in stored order, as the incidence product did
        order = np.argsort(rows, kind="stable")
        self._indptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=pattern.nnz))])
        self._cols, self._vals = cols[order], vals[order]
        self._pp, self._comp = np.divmod(self._cols, 4)  # pattern pair and component of each entry
        aa = (ab == 0) | (ab == 3)
        self._extra_dst = pattern._diag_dst[aa]
        self._extra_src = (2 * q + (ab == 3))[aa]
        self.bind(plist)

    def bind(self, plist: PairList) -> None:
        """Map the pattern's pairs onto ``plist``'s (after the list was rebuilt)."""
        n = plist.n
        keys = plist.i * n + plist.j
        order = np.argsort(keys, kind="stable")
        at = np.minimum(np.searchsorted(keys[order], self.pattern_keys), max(len(keys) - 1, 0))
        found = (keys[order][at] == self.pattern_keys) if len(keys) else np.zeros(len(at), bool)
        # list pair of each pattern pair (none at all when the list is empty)
        src = np.where(found, order[at], 0) if len(keys) else np.zeros(len(at), np.int64)
        self.covers = np.zeros(len(keys), dtype=bool)
        self.covers[src[found]] = True
        self.uncovered = np.flatnonzero(~self.covers)  # list pairs without a slot (all non-bonded)
        pp = self._pp
        # a pattern pair absent from the list contributes an exact zero (weight 0)
        vals = np.where(found[pp], self._vals, 0.0)
        self._M = RawCSR(vals, 4 * src[pp] + self._comp, self._indptr,
                         (self.pattern.nnz, 4 * max(len(keys), 1)))
        self.epoch = plist.epoch

    def assemble(self, K: np.ndarray, diag_extra: np.ndarray | None = None) -> sp.csc_matrix:
        """The pattern's matrix (written in place) from the list's blocks ``K`` (P, 2, 2)."""
        if not len(K):  # an empty pair list (disks moved apart): the matrix's one dummy pair is 0
            K = np.zeros((1, 2, 2))
        data = csr_matvec(self._M, K.reshape(-1))
        if diag_extra is not None:
            data[self._extra_dst] += np.take(diag_extra, self._extra_src)
        return self.pattern.store(data)


def tether_diagonal(net: Network) -> np.ndarray | None:
    if not net.has_tethers:
        return None
    return np.repeat(net.tether_k, 2)


def hessian(net: Network, pos=None, plist: PairList | None = None) -> sp.csr_matrix:
    """Full sparse Hessian ``(2N, 2N)`` (dof ``2*i + axis``), symmetric, all entries."""
    pos = net.pos if pos is None else checked_positions(pos, net)
    plist = PairList(net) if plist is None else plist
    pat = HessianPattern(plist.i, plist.j, net.n, lower=False)
    return pat.assemble(pair_stiffness(pos, net, plist), tether_diagonal(net)).tocsr()


def particle_stress(net: Network, pos=None, plist: PairList | None = None) -> np.ndarray:
    """Particle stress sigma(i) of Eq. (5): ``sum_j (r_ij/d_ij - 1)`` over interacting partners.

    Partners are the bonded disks and the overlapping non-bonded ones; tethers do
    not count.  Positive = tensile.  Returns (N,) float64.

    Examples
    --------
    Two bonded disks stretched to r = 1.2 d: each carries sigma = 0.2 (tensile).

    >>> from agf_net import Box, Network
    >>> net = Network([[1.0, 1.0], [2.2, 1.0]], [1.0, 1.0], [[0, 1]], Box([10.0, 10.0]))
    >>> particle_stress(net).round(12).tolist()
    [0.2, 0.2]
    """
    pos = net.pos if pos is None else checked_positions(pos, net)
    plist = PairList(net) if plist is None else plist
    _, r, dij, on = _geometry(pos, net, plist)
    s = pairlaw.strain(r[on], dij[on])
    ii, jj = plist.i[on], plist.j[on]
    out = np.bincount(ii, s, minlength=net.n) + np.bincount(jj, s, minlength=net.n)
    return out.astype(np.float64, copy=False)  # (bincount of no pair at all is integer)



def net_energy_forces(net: Network):
    """Convenience: energy and forces of a network at its own positions."""
    return energy_forces(net.pos, net, PairList(net))


def force_roundoff(net: Network, patterns: int = 3) -> float:
    """How much ``max_i |F_i|`` changes when every coordinate moves by one ulp: the force that
    double precision resolves at these positions (the largest change over ``patterns`` fixed
    random sign patterns, ``default_rng(0)``).

    Stiff bonds far from the origin make it large: at constriction factor 0.01-0.03 (bonds
    between constricted disks of stiffness up to 1e4) at ``|x| ~ 10`` it is ``1e-12``-``1e-11``,
    and no minimiser can reach an ``ftol`` below it.  Costs ``patterns + 1`` force evaluations
    on one pair list (one-ulp moves stay far inside its skin).
    """
    rng = np.random.default_rng(0)
    plist = PairList(net)
    ulp = np.spacing(np.abs(net.pos))
    F0 = energy_forces(net.pos, net, plist)[1]
    nudged = (net.pos + rng.choice([-1.0, 1.0], net.pos.shape) * ulp for _ in range(patterns))
    return max(max_force(energy_forces(pos, net, plist)[1] - F0) for pos in nudged)


def wrapped_max_force(net: Network, max_force_now: float, ftol: float) -> float | None:
    """``max_i |F_i|`` of ``net`` with its positions wrapped into the box (as files hold them),
    or None where that cannot exceed ``ftol`` or the wrap changes nothing.

    The wrap rounds a coordinate by up to an ulp of its value, which a bond of stiffness
    ``1/d^2`` turns into a force of about ``eps |x| / d^2`` per end: at constriction factor
    0.05 (stiffness 400) a helper found a run's snapshot at max|F| = 1.02e-12 whose
    equilibrium in memory had 9.2e-13.  Only where ``max_force_now`` plus the bound
    ``4 eps max|x| / d_min^2`` exceeds ``ftol`` are the wrapped forces evaluated (at factor
    0.6: end points within ~1e-13 of ftol).
    """
    bound = 4.0 * EPS * float(np.max(np.abs(net.pos))) / float(np.min(net.diam)) ** 2
    if max_force_now + bound <= ftol:
        return None
    wrapped = net.box.wrap(net.pos)
    if np.array_equal(wrapped, net.pos):
        return None
    return max_force(net_energy_forces(net.with_positions(wrapped))[1])

