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

from . import kernels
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
        self._box_args = None  # the box as the compiled kernels take it (agf_net.kernels.box_args)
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
        if kernels.native is not None:  # the compiled kernels follow these indices unchecked
            kernels.check_index(self.pairs, self.n, "pair")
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
        if kernels.native is not None and self.n >= 2 and kernels.contiguous_f8(pos) \
                and pos.shape == self.ref_pos.shape:
            m = kernels.native.half_top_two(pos, self.ref_pos)  # the same bits in one pass
        elif len(disp := pos - self.ref_pos) >= 2:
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


def partner_counts(pos, net: Network, plist: PairList) -> np.ndarray:
    """``(N,)`` int: the number of interacting partners of each disk at ``pos`` (bonded pairs,
    and non-bonded ones while they overlap)."""
    on = _geometry(pos, net, plist)[3]
    return np.bincount(plist.pairs[on].ravel(), minlength=net.n)


def _tether_disp(pos, net: Network):
    return net.box.minimum_image(pos - net.tether_anchor)


def _tethers(pos, net: Network):
    """Energy and forces ``(N, 2)`` of the tethers."""
    u = _tether_disp(pos, net)
    return 0.5 * float(np.sum(net.tether_k * np.einsum("ij,ij->i", u, u))), net.tether_k[:, None] * u


def energy(pos, net: Network, plist: PairList) -> float:
    """Total energy (pairs + tethers)."""
    _, r, dij, on = _geometry(pos, net, plist)
    e, _, _ = pairlaw.harmonic(r[on], dij[on])
    total = float(np.sum(e))
    if net.has_tethers:
        total += _tethers(pos, net)[0]
    return total


def energy_forces(pos, net: Network, plist: PairList):
    """Energy and forces ``(N, 2)``; forces obey Newton's third law pair by pair.

    Runs the compiled kernel (:mod:`agf_net.kernels`, the same bits) where it is built."""
    if kernels.native is not None and len(plist.i) and len(pos) == plist.n \
            and plist.scatter.indices.dtype == np.int32:
        return _energy_forces_compiled(pos, net, plist)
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
        et, ft = _tethers(pos, net)
        total += et
        forces -= ft
    return total, forces


def _energy_forces_compiled(pos, net: Network, plist: PairList):
    """:func:`energy_forces` by :func:`agf_net.kernels.pair_forces`, which also fills the
    geometry cache of :func:`_geometry` (and the coefficients of :func:`_pair_coefficient`)."""
    arr = pos if kernels.contiguous_f8(pos) else np.ascontiguousarray(pos, dtype=np.float64)
    dij = _contact_distance(net, plist)
    if plist._box_args is None:
        plist._box_args = kernels.box_args(net.box)
    dr, r, on, coef, e, forces = kernels.pair_forces(arr, plist.i, plist.j, plist.bonded, dij,
                                                     plist._box_args, plist.scatter)
    plist._geom = ((id(pos), id(net.diam), plist.epoch), pos, net.diam, (dr, r, dij, on), {"coef": coef})
    total = float(np.sum(e))
    if net.has_tethers:
        et, ft = _tethers(pos, net)
        total += et
        forces -= ft
    return total, forces


def max_force(forces: np.ndarray) -> float:
    """The one convergence measure of agf-net: ``max_i |F_i|``."""
    return math.sqrt(max_norm2(forces)) if len(forces) else 0.0


def max_norm2(v: np.ndarray) -> float:
    """``max_i |v_i|^2`` of an ``(N, 2)`` array (the same bits as an einsum of the rows, at a
    third of its cost for N ~ 500)."""
    if kernels.native is not None and kernels.contiguous_f8(v) and v.ndim == 2 and v.shape[1] == 2 and len(v):
        return kernels.native.max_norm2(v)  # the same bits, one pass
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


def _incidence(i: np.ndarray, j: np.ndarray, n: int, degree: np.ndarray) -> sp.csr_matrix:
    """Disk-pair incidence ``(N, P)`` CSR: row ``q`` holds a 1 in the column of each pair of
    disk ``q``, in pair order.

    The arrays of ``sp.csr_matrix((ones, (ends, pairs)))`` with ``ends = [i0, j0, i1, j1, ...]``,
    built without its conversion from COO: a stable sort of the ends by disk gives the same
    rows, sorted and without duplicates (distinct pairs, ``i != j``).  Up to 2**16 disks the
    ends are sorted as 16-bit keys, which NumPy sorts by radix (several times faster than its
    merge sort of int64 keys, same result).

    Parameters
    ----------
    i, j : (P,) int64
    n : int
        Number of disks.
    degree : (N,) int
        Number of pairs of each disk.
    """
    npair = len(i)
    ends = np.empty(2 * npair, dtype=np.uint16 if n <= 2 ** 16 else np.int64)
    ends[0::2], ends[1::2] = i, j
    order = np.argsort(ends, kind="stable")
    idx = np.int32 if max(n, 2 * npair) < 2 ** 31 else np.int64  # SciPy's (int32 while it fits)
    indptr = np.zeros(n + 1, dtype=idx)
    np.cumsum(degree, out=indptr[1:])
    return sp.csr_matrix((np.ones(2 * npair), (order >> 1).astype(idx), indptr), shape=(n, npair))


def _block_positions(R: np.ndarray, C: np.ndarray, n: int):
    """Where the entries of 2x2 blocks go in a CSC layout of the ``(2N, 2N)`` matrix.

    Block ``k`` couples the dofs of disk ``R[k]`` (rows) with those of disk ``C[k]`` (columns).
    In CSC order (columns, then rows, ascending) the entries of the blocks of column disk ``C``
    come as: column ``2C``: per block in ascending ``R`` its rows ``2R, 2R + 1``; then column
    ``2C + 1`` likewise.  With the blocks sorted by ``(C, R)`` (one sort of the blocks instead
    of one of all entries), entry ``(a, b)`` of block ``k`` sits at ``base[k] + b * width[k] + a``
    of a layout with four places per block.

    Returns
    -------
    base, width : (K,) int64
    start : (2N,) int64
        Layout position where the column of each dof begins.

    Raises
    ------
    ValueError
        If two blocks coincide (a pair given twice, or a pair of a disk with itself).
    """
    key = C * n + R
    order = np.argsort(key, kind="stable")  # nearly sorted input (bonds, contacts): a few runs
    sorted_key = key[order]
    if np.any(sorted_key[1:] == sorted_key[:-1]):
        raise ValueError("the pairs of a Hessian pattern must be distinct, with i != j")
    rank = np.empty(len(key), dtype=np.int64)
    rank[order] = np.arange(len(key))
    count = np.bincount(C, minlength=n)  # blocks per column disk
    first = np.cumsum(count) - count  # rank of the first block of each column disk
    base = 2 * (rank + first[C])
    width = 2 * count[C]
    start = np.repeat(4 * first, 2)
    start[1::2] += 2 * count
    return base, width, start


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
        The pairs whose 2x2 blocks enter the matrix (each unordered pair at most once,
        ``i != j``; ``ValueError`` otherwise: an internal invariant, not bad input).
    n : int
        Number of disks.
    fixed : (k,) int
        Degrees of freedom (``2*i + axis``) removed from the matrix (pinning).
    lower : bool
        Store only the lower triangle (what CHOLMOD reads).

    Complexity: O(N + P) memory, O((N + P) log(N + P)) to build (one sort of the N + P
    blocks, a few merges for pairs in key order), O(N + P) to assemble.
    """

    def __init__(self, i, j, n: int, fixed=(), lower: bool = True):
        self.fixed = tuple(int(f) for f in fixed)
        self.lower = lower
        i = np.asarray(i, dtype=np.int64)
        j = np.asarray(j, dtype=np.int64)
        self.n_pairs = len(i)
        self.ndof = 2 * n
        self.n = n
        keep = np.ones(2 * n, dtype=bool)
        keep[list(self.fixed)] = False
        self.keep = keep
        self.nred = int(np.count_nonzero(keep))
        degree = np.bincount(np.concatenate([i, j]), minlength=n)
        disks = np.arange(n, dtype=np.int64)
        paired = np.flatnonzero(degree)  # disks with a pair have full 2x2 blocks
        # diagonal blocks: (a, b) entries of each disk's block; the (a, a) ones for every disk
        d_ab = [(0, 0), (1, 0), (1, 1)] if lower else [(0, 0), (0, 1), (1, 0), (1, 1)]
        self._diag_disks = [disks if a == b else paired for a, b in d_ab]
        # 2x2 blocks (row disk, column disk): block q is disk q's diagonal one, then the pairs':
        # lower: (max(i, j), min(i, j)); full: (i, j), then (j, i)
        if lower:
            R, C = np.maximum(i, j), np.minimum(i, j)
        else:
            R, C = np.concatenate([i, j]), np.concatenate([j, i])
        base, width, start = _block_positions(np.concatenate([disks, R]), np.concatenate([disks, C]), n)
        # the kept entries (both dofs free) in the order of the gather maps: per (a, b) of d_ab the
        # diagonal blocks' over their disks, then per (block, a, b) the pairs' over the pairs
        diag_pos, diag_row, self._diag_src = self._diagonal_entries(d_ab, degree, base[:n], width[:n])
        off_pos, off_row, self._off_src = self._offdiagonal_entries(R, C, base[n:], width[n:])
        # data slot of each entry: the number of kept entries before it in the CSC layout
        before = np.zeros(len(base) * 4 + 1, dtype=np.int64)
        before[diag_pos + 1] = 1
        before[off_pos + 1] = 1
        np.cumsum(before, out=before)
        self.nnz = int(before[-1])
        self._diag_dst = before[diag_pos]
        self._off_dst = before[off_pos]
        if self.nnz >= 2 ** 31:  # CHOLMOD's int (SciPy's int32) indices
            raise ValueError(f"a Hessian pattern of {self.nnz} entries does not fit 32-bit indices")
        self.indptr = np.append(before[start[keep]], self.nnz).astype(np.int32)
        reduced = np.full(2 * n, -1, dtype=np.int64)  # row / column of each dof in the reduced matrix
        reduced[keep] = np.arange(self.nred)
        self.indices = np.empty(self.nnz, dtype=np.int32)
        self.indices[self._diag_dst] = reduced[diag_row]
        self.indices[self._off_dst] = reduced[off_row]
        if kernels.native is not None:  # the compiled CG loop follows these indices unchecked
            kernels.check_index(self.indices, self.nred, "Hessian row")
        # disk-pair incidence (N, P); its product with K sums each disk's blocks in pair order
        self._incidence = _incidence(i, j, n, degree)
        self._extra_cols = np.array([0, 3])  # the (0,0) and (1,1) components of D
        self._matrix = None

    def _diagonal_entries(self, d_ab, degree, base, width):
        """The kept entries of the disks' diagonal blocks, per ``(a, b)`` of ``d_ab`` over the
        disks of ``self._diag_disks`` (all of them, or those with a pair): layout positions,
        rows (dofs) and gather sources ``4 * disk + 2 * a + b``."""
        a = np.array([ab[0] for ab in d_ab])[:, None]  # (kinds, 1)
        b = np.array([ab[1] for ab in d_ab])[:, None]
        dof = 2 * np.arange(self.n)
        kept = self.keep[dof + a] & self.keep[dof + b] & ((a == b) | (degree > 0))  # (kinds, disks)
        return (base + b * width + a)[kept], (dof + a)[kept], (2 * dof + (2 * a + b))[kept]

    def _offdiagonal_entries(self, R, C, base, width):
        """The kept entries of the pairs' blocks ``(R, C)`` (one block per pair, or two), in the
        order (block, a, b, pair): layout positions, rows (dofs) and gather sources
        ``4 * pair + 2 * a + b``."""
        shape = (1 if self.lower else 2, 1, 1, self.n_pairs)
        a = np.array([0, 1]).reshape(1, 2, 1, 1)
        b = np.array([0, 1]).reshape(1, 1, 2, 1)
        row = 2 * R.reshape(shape) + a
        good = self.keep[row] & self.keep[2 * C.reshape(shape) + b]  # (block, a, b, pair)
        pos = base.reshape(shape) + b * width.reshape(shape) + a
        src = 4 * np.arange(self.n_pairs) + (2 * a + b)
        return pos[good], np.broadcast_to(row, good.shape)[good], np.broadcast_to(src, good.shape)[good]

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
        # row s of M (slot s of the pattern's data): an off-diagonal slot takes -K of its pair
        # (one entry, weight -1), a diagonal-block slot the sum of K over its disk's pairs (one
        # entry per pair, the incidence's weight, in the incidence's order: csr_matvec sums each
        # row in stored order, as the incidence product does); cols in pattern-pair space:
        # 4 * pattern pair + component
        inc = pattern._incidence
        q, ab = pattern._diag_src >> 2, pattern._diag_src & 3
        off_dst, off_src = pattern._off_dst, pattern._off_src
        count = np.zeros(pattern.nnz, dtype=np.int64)
        count[off_dst] = 1
        count[pattern._diag_dst] = np.diff(inc.indptr)[q]
        self._indptr = np.zeros(pattern.nnz + 1, dtype=np.int64)
        np.cumsum(count, out=self._indptr[1:])
        # each row's entries are consecutive ones of a source: the incidence's (diagonal
        # slots: from the disk's row start), then one per off-diagonal entry
        first = np.empty(pattern.nnz, dtype=np.int64)
        first[pattern._diag_dst] = inc.indptr[q]
        first[off_dst] = len(inc.indices) + np.arange(len(off_dst))
        at = np.repeat(first - self._indptr[:-1], count) + np.arange(self._indptr[-1])
        self._pp = np.concatenate([inc.indices, off_src >> 2])[at]  # pattern pair of each entry
        self._vals = np.concatenate([inc.data, -np.ones(len(off_src))])[at]
        comp = np.empty(pattern.nnz, dtype=np.int64)  # component (2 * a + b) of each slot
        comp[pattern._diag_dst] = ab
        comp[off_dst] = off_src & 3
        self._cols = 4 * self._pp + np.repeat(comp, count)
        aa = (ab == 0) | (ab == 3)
        self._extra_dst = np.ascontiguousarray(pattern._diag_dst[aa], dtype=np.int64)
        self._extra_src = np.ascontiguousarray((2 * q + (ab == 3))[aa], dtype=np.int64)
        if kernels.native is not None:  # the compiled kernels follow these indices unchecked
            kernels.check_index(self._extra_dst, pattern.nnz, "diagonal slot")
            kernels.check_index(self._extra_src, pattern.ndof, "diagonal source")
        self.bind(plist)

    def bind(self, plist: PairList) -> None:
        """Map the pattern's pairs onto ``plist``'s (after the list was rebuilt)."""
        n = plist.n
        keys = plist.i * n + plist.j
        order = np.argsort(keys, kind="stable")
        sorted_keys = keys[order]
        at = np.minimum(np.searchsorted(sorted_keys, self.pattern_keys), max(len(keys) - 1, 0))
        found = (sorted_keys[at] == self.pattern_keys) if len(keys) else np.zeros(len(at), bool)
        # list pair of each pattern pair (none at all when the list is empty)
        src = np.where(found, order[at], 0) if len(keys) else np.zeros(len(at), np.int64)
        self.covers = np.zeros(len(keys), dtype=bool)
        self.covers[src[found]] = True
        self.uncovered = np.flatnonzero(~self.covers)  # list pairs without a slot (all non-bonded)
        # a pattern pair absent from the list contributes an exact zero (weight 0); all present
        # is the usual case with the smaller contact margin (from 1000 disks on)
        vals = self._vals if found.all() else np.where(found[self._pp], self._vals, 0.0)  # M is read-only
        # the column (4 * list pair + c) of each column 4 * pattern pair + c; int32 as RawCSR's
        # indices (while they fit): the gather below then makes them without a conversion
        cols = np.empty(4 * len(src), dtype=np.int32 if 4 * len(keys) < 2 ** 31 else np.int64)
        src4 = 4 * src
        for c in range(4):
            cols[c::4] = src4 + c
        self._M = RawCSR(vals, cols[self._cols], self._indptr, (self.pattern.nnz, 4 * max(len(keys), 1)))
        if kernels.native is not None:  # the compiled kernels follow these indices unchecked
            kernels.check_index(self._M.indices, self._M.shape[1], "Hessian map column")
        self.epoch = plist.epoch

    def assemble_at(self, pos, net: Network, plist: PairList,
                    diag_extra: np.ndarray | None = None) -> sp.csc_matrix:
        """The pattern's matrix (written in place) at ``pos``: :meth:`assemble` of
        :func:`pair_stiffness`, or the same bits by the compiled kernel
        (:func:`agf_net.kernels.hessian_data`) where it is built."""
        if kernels.native is None or not len(plist.i) or plist.epoch != self.epoch:
            return self.assemble(pair_stiffness(pos, net, plist), diag_extra)
        dr, r, dij, on = _geometry(pos, net, plist)
        coef = _pair_coefficient(pos, net, plist)
        mat = self.pattern._matrix
        out = np.empty(self.pattern.nnz) if mat is None else mat.data
        kernels.hessian_data(dr, r, on, coef, _curvature(net, plist), self._M, out,
                             None if diag_extra is None else np.ascontiguousarray(diag_extra, dtype=np.float64),
                             self._extra_dst, self._extra_src)
        return self.pattern.store(out) if mat is None else mat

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


def _require_network(net, what: str) -> None:
    if not isinstance(net, Network):
        raise InputError(f"{what} expects an agf_net.Network, got {type(net).__name__}")


def hessian(net: Network, pos=None, plist: PairList | None = None) -> sp.csr_matrix:
    """Full sparse Hessian ``(2N, 2N)`` (dof ``2*i + axis``), symmetric, all entries.

    :class:`InputError` where two interacting disks coincide (no pair direction).
    """
    _require_network(net, "hessian")
    pos = net.pos if pos is None else checked_positions(pos, net)
    plist = PairList(net) if plist is None else plist
    r = _geometry(pos, net, plist)[1]
    if np.any(r == 0):
        k = int(np.flatnonzero(r == 0)[0])
        raise InputError(f"hessian: disks {int(plist.i[k])} and {int(plist.j[k])} are at the same position: "
                         "their pair direction is undefined")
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
    _require_network(net, "particle_stress")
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
    0.6: end points within ~1e-13 of ftol).  ``max|x|`` is that of the unwrapped positions or
    the largest periodic length (a wrapped coordinate's bound), whichever is larger.
    """
    # the ulps of the unwrapped and of the wrapped coordinates (below a periodic length): a disk
    # at x = -1e-4 wraps to about Lx, whose ulp is what the force sees (a helper's find: a bound
    # from the unwrapped |x| alone passed a written file at 10 ftol)
    reach = max(float(np.max(np.abs(net.pos))), float(np.max(net.box.lengths[net.box.periodic], initial=0.0)))
    with np.errstate(divide="ignore", over="ignore"):  # a tiny disk: an infinite bound, forces evaluated
        bound = 4.0 * EPS * reach / np.min(net.diam) ** 2
    if max_force_now + bound <= ftol:
        return None
    wrapped = net.box.wrap(net.pos)
    if np.array_equal(wrapped, net.pos):
        return None
    return max_force(net_energy_forces(net.with_positions(wrapped))[1])

