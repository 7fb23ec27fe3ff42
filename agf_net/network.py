"""The bonded disk network: positions, diameters, bonds, box, states, tethers.

A :class:`Network` is a small immutable dataclass: its arrays are its own
copies, made read-only, so that networks derived from one another
(:func:`constrict`, :meth:`Network.with_positions`) can share the arrays they
do not change, and neither the caller's arrays nor another network can change
it afterwards.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from . import kernels
from .box import Box
from .errors import InputError

INACTIVE, ACTIVE, CONSTRICTED = 0, 1, 2
STATE_NAMES = ("inactive", "active", "constricted")


@dataclass(frozen=True, eq=False)
class Network:
    """A bonded disk network.

    Attributes
    ----------
    pos : (N, 2) float64
        Disk centres (any finite x; the box maps them).
    diam : (N,) float64
        Current diameters.
    bonds : (M, 2) int64
        Bonded pairs ``i < j``, each once.
    box : Box
    state : (N,) int8 or None
        0 inactive, 1 active, 2 constricted.
    tether_anchor : (N, 2) float64 or None
    tether_k : (N,) float64 or None
        Tether stiffness, 0 for untethered disks.
    meta : dict
        Free-form information about the network's origin (e.g. ``source_index``);
        not written by :func:`agf_net.io.save_network`.

    The arrays are copied on construction and read-only.

    Examples
    --------
    Two bonded disks of diameter 1 at distance 1.2, in a 10 x 10 box periodic in x:

    >>> net = Network([[1.0, 1.0], [2.2, 1.0]], [1.0, 1.0], [[0, 1]], Box([10.0, 10.0]))
    >>> net
    Network(2 disks, 1 bond, box 10 x 10, periodic x)
    >>> net.pos.flags.writeable
    False
    """

    pos: np.ndarray
    diam: np.ndarray
    bonds: np.ndarray
    box: Box
    state: np.ndarray | None = None
    tether_anchor: np.ndarray | None = None
    tether_k: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        validate(self)

    def __setstate__(self, state):  # pickle and deepcopy: NumPy does not keep the read-only flag
        self.__dict__.update(state)
        for name in ("pos", "diam", "bonds", "state", "tether_anchor", "tether_k"):
            if isinstance(state.get(name), np.ndarray):
                state[name].setflags(write=False)

    def __repr__(self) -> str:
        counts = ""
        if self.state is not None:
            c = np.bincount(np.asarray(self.state, dtype=np.int64), minlength=3)
            counts = f", states {c[0]}/{c[1]}/{c[2]} inactive/active/constricted"
        per = "".join(a for a, p in zip("xy", self.box.periodic) if p)
        tethers = f", {int(np.sum(self.tether_k > 0))} tethered" if self.has_tethers else ""
        return (f"Network({self.n} disks, {self.n_bonds} bond{'s' if self.n_bonds != 1 else ''}, box "
                f"{self.box.lengths[0]:.6g} x {self.box.lengths[1]:.6g}, "
                f"{'periodic ' + per if per else 'free'}{counts}{tethers})")

    @property
    def n(self) -> int:
        return self.pos.shape[0]

    @property
    def n_bonds(self) -> int:
        return self.bonds.shape[0]

    @property
    def has_tethers(self) -> bool:
        return self.tether_k is not None and bool(np.any(self.tether_k > 0))

    def with_positions(self, pos: np.ndarray) -> "Network":
        """The same network at positions ``pos`` (N, 2), copied; every other array is shared."""
        return _derived(self, pos=np.array(checked_positions(pos, self), order="C", copy=True))

    def bond_images(self) -> np.ndarray:
        """(M, 2) integer image shift of each bond: ``x_j - x_i + shift*L`` is the bond vector.

        Derived by minimum image from the current positions (bond lengths are far
        below half the box; :func:`validate` checks that at load time).
        """
        i, j = self.bonds.T
        raw = self.pos[j] - self.pos[i]
        return (-self.box.image_shift(raw)).astype(np.int64)


def _derived(net: Network, **changes) -> Network:
    """A copy of a validated network with fields replaced by values of known-good shape.

    Skips :func:`validate` (O(M log M) bond checks) on the hot path of a run:
    positions from a solver, diameters scaled by a factor in (0, 1).
    """
    new = object.__new__(Network)
    for f in ("pos", "diam", "bonds", "box", "state", "tether_anchor", "tether_k"):
        value = changes.get(f, getattr(net, f))
        if f in changes and isinstance(value, np.ndarray):
            value.setflags(write=False)  # a new array owned by the new network
        object.__setattr__(new, f, value)
    object.__setattr__(new, "meta", dict(changes.get("meta", net.meta)))
    return new


def checked_positions(pos, net: Network) -> np.ndarray:
    """``pos`` for ``net`` given by a caller: (N, 2) finite real numbers, as float64 (not copied
    when it already is), or :class:`InputError`."""
    a = np.asarray(real_array(pos, "pos"), dtype=np.float64)
    if a.shape != net.pos.shape:
        raise InputError(f"positions must have shape {net.pos.shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError("positions contain NaN or inf")
    return a


def _fail(msg: str):
    raise InputError(msg)


MAX_FREE_COORDINATE = 1e150  # |pos| along a free (non-periodic) direction: squares stay finite
REAL_KINDS = "iuf"  # the dtype kinds of real numbers: signed and unsigned integers, floats


def real_array(value, name: str) -> np.ndarray:
    """``value`` as an array of real numbers, or :class:`InputError` naming ``name``.

    Complex values (their imaginary part would be dropped), strings (NumPy would parse
    ``"0.1"``), booleans, dates, structured and object arrays are refused, before any cast.
    """
    a = np.asarray(value)
    if a.dtype.kind not in REAL_KINDS:
        _fail(f"{name} must be real numbers, got dtype {a.dtype}")
    return a


def _check_finite_positive(pos: np.ndarray, diam: np.ndarray) -> None:
    if not np.all(np.isfinite(pos)):
        _fail("pos contains NaN or inf (must be finite)")
    if not np.all(np.isfinite(diam)):
        _fail("diam contains NaN or inf (must be finite)")
    if np.any(diam <= 0):
        _fail(f"diam must be positive (disk {int(np.argmin(diam))} has {float(diam.min())})")


def validate(net: Network) -> None:
    """Check dtypes, shapes, finiteness, indices and diameters; raise :class:`InputError`."""
    for name in ("pos", "diam", "bonds", "state", "tether_anchor", "tether_k"):
        if getattr(net, name) is not None:
            real_array(getattr(net, name), name)
    if not isinstance(net.box, Box):
        _fail(f"box must be an agf_net.Box, got {type(net.box).__name__}")
    object.__setattr__(net, "pos", np.array(net.pos, dtype=np.float64, order="C", copy=True))
    object.__setattr__(net, "diam", np.array(net.diam, dtype=np.float64, order="C", copy=True))
    bonds = np.asarray(net.bonds)
    if bonds.size and not np.issubdtype(bonds.dtype, np.integer):
        if not np.all(np.isfinite(bonds)) or np.any(bonds != np.round(bonds)):
            _fail("bonds must be integer indices")
    if bonds.size and (bonds.ndim != 2 or bonds.shape[1] != 2):
        _fail(f"bonds must have shape (M, 2), got {bonds.shape}")
    object.__setattr__(net, "bonds", np.array(bonds, dtype=np.int64, order="C", copy=True).reshape(-1, 2))
    object.__setattr__(net, "meta", dict(net.meta or {}))
    pos, diam, bonds = net.pos, net.diam, net.bonds
    if pos.ndim != 2 or pos.shape[1] != 2:
        _fail(f"pos must have shape (N, 2), got {pos.shape}")
    n = pos.shape[0]
    if n < 2:
        _fail(f"a network needs at least 2 disks, got {n}")
    if diam.shape != (n,):
        _fail(f"diam must have shape ({n},), got {diam.shape}")
    _check_finite_positive(pos, diam)
    free = np.abs(pos[:, ~net.box.periodic])
    if free.size and float(free.max()) > MAX_FREE_COORDINATE:
        axis = "xy"[int(np.flatnonzero(~net.box.periodic)[np.argmax(free.max(axis=0))])]
        _fail(f"pos: the free coordinate {axis} reaches {float(free.max()):.3g}; beyond "
              f"{MAX_FREE_COORDINATE:.0e} its squared distances overflow")
    half_box = 0.5 * net.box.lengths[net.box.periodic]
    if half_box.size and float(diam.max()) >= float(half_box.min()):
        _fail(f"the largest disk ({float(diam.max()):.3g}) is not below half the periodic box "
              f"({float(half_box.min()):.3g}): pairs would interact with more than one image")
    if bonds.size:
        if bonds.min() < 0 or bonds.max() >= n:
            _fail(f"bond index out of range [0, {n})")
        if np.any(bonds[:, 0] == bonds[:, 1]):
            _fail(f"self-bond on disk {int(bonds[bonds[:, 0] == bonds[:, 1]][0, 0])}")
        if np.any(bonds[:, 0] > bonds[:, 1]):
            _fail("bonds must be stored with i < j")
        key = bonds[:, 0] * n + bonds[:, 1]
        if np.unique(key).size != key.size:
            _fail("duplicate bond")
        dr = net.box.minimum_image(pos[bonds[:, 1]] - pos[bonds[:, 0]])
        half = 0.5 * net.box.lengths[net.box.periodic]
        if half.size and np.any(np.abs(dr[:, net.box.periodic]) >= half - 1e-12):
            _fail("a bond is longer than half the periodic box: its image is ambiguous")
    if net.state is not None:
        st = np.asarray(net.state)
        if st.shape != (n,):
            _fail(f"state must have shape ({n},), got {st.shape}")
        if not np.all(np.isin(st, (INACTIVE, ACTIVE, CONSTRICTED))):
            _fail("state values must be 0 (inactive), 1 (active) or 2 (constricted)")
        object.__setattr__(net, "state", st.astype(np.int8))
    if (net.tether_anchor is None) != (net.tether_k is None):
        _fail("tether_anchor and tether_k go together")
    if net.tether_k is not None:
        anc = np.asarray(net.tether_anchor, dtype=np.float64)
        k = np.asarray(net.tether_k, dtype=np.float64)
        if anc.shape != (n, 2) or k.shape != (n,):
            _fail(f"tether_anchor must be ({n}, 2) and tether_k ({n},)")
        if not (np.all(np.isfinite(anc)) and np.all(np.isfinite(k))):
            _fail("tether_anchor or tether_k contains NaN or inf")
        if np.any(k < 0):
            _fail("tether_k must be >= 0")
        object.__setattr__(net, "tether_anchor", anc.copy())
        object.__setattr__(net, "tether_k", k.copy())
    for name in ("pos", "diam", "bonds", "state", "tether_anchor", "tether_k"):
        if getattr(net, name) is not None:
            getattr(net, name).setflags(write=False)


def pairs_within(pos: np.ndarray, box: Box, rmax: float) -> np.ndarray:
    """All pairs ``i < j`` with minimum-image distance below ``rmax``: (P, 2) int64.

    Complexity O(N) with the compiled cell list (:func:`agf_net.kernels.pairs_within`), else
    O(N log N) with SciPy's k-d tree; periodic directions handled by the box.
    """
    if np.any(rmax >= 0.5 * box.lengths[box.periodic]):
        raise InputError(f"interaction range {rmax:.3g} exceeds half the periodic box")
    if kernels.native is not None and len(pos):
        pairs = kernels.pairs_within(pos, box, rmax)  # a cell list, compiled
        if pairs is not None:
            return pairs
    wrapped, boxsize = box.kdtree_boxsize(pos)
    tree = cKDTree(wrapped, boxsize=boxsize)
    pairs = tree.query_pairs(rmax, output_type="ndarray").astype(np.int64)
    if pairs.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    lo = np.minimum(pairs[:, 0], pairs[:, 1])
    hi = np.maximum(pairs[:, 0], pairs[:, 1])
    n = len(pos)
    key = np.sort(lo * n + hi)  # lexicographic (i, j) order
    return np.stack([key // n, key % n], axis=1)


def build_bonds(pos: np.ndarray, diam: np.ndarray, box: Box, cutoff: float = 1.1) -> np.ndarray:
    """Bonds between pairs with ``r_ij <= cutoff * d_ij`` (paper, Eq. 1).

    Returns (M, 2) int64 sorted pairs ``i < j``.  Only minimum images are
    considered, so along a free direction no pair is bonded "through" the edge.
    """
    pos = np.asarray(real_array(pos, "pos"), dtype=np.float64)
    diam = np.asarray(real_array(diam, "diam"), dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 2 or diam.shape != (pos.shape[0],):
        raise InputError(f"need pos (N, 2) and diam (N,), got {pos.shape} and {diam.shape}")
    if not (isinstance(cutoff, (int, float, np.floating, np.integer)) and 0 < cutoff < math.inf):
        raise InputError(f"the bond cutoff must be a positive finite number, got {cutoff!r}")
    _check_finite_positive(pos, diam)
    if len(pos) == 0:
        return np.zeros((0, 2), np.int64)
    cand = pairs_within(pos, box, cutoff * float(diam.max()) * (1 + 1e-12))
    if cand.size == 0:
        return cand
    dr = box.minimum_image(pos[cand[:, 1]] - pos[cand[:, 0]])
    r = np.hypot(dr[:, 0], dr[:, 1])
    dij = 0.5 * (diam[cand[:, 0]] + diam[cand[:, 1]])
    return cand[r <= cutoff * dij]


def integer_list(values, what: str) -> np.ndarray:
    """``values`` as a 1-D int64 array; :class:`InputError` for non-integers or a nested list."""
    a = np.asarray(values)
    if a.size and (a.dtype.kind not in "iu" or a.ndim > 1):
        raise InputError(f"{what} must be integers (a 1-D list), got {a.dtype} {a.shape}")
    return a.astype(np.int64).ravel()


def disk_indices(idx, n: int, what: str = "disk indices", distinct: bool = True) -> np.ndarray:
    """``idx`` as a 1-D int64 array of indices into ``n`` disks.

    :class:`InputError` for non-integers (0.5 is not silently disk 0), a nested list, an index
    out of ``[0, n)`` and, with ``distinct``, a repeated index.
    """
    a = integer_list(idx, what)
    if a.size and (a.min() < 0 or a.max() >= n):
        bad = int(a[(a < 0) | (a >= n)][0])
        raise InputError(f"{what}: index {bad} out of range [0, {n})")
    if distinct and np.unique(a).size != a.size:
        raise InputError(f"{what} must be distinct")
    return a


def constrict(net: Network, idx, factor: float) -> Network:
    """A new network where disks ``idx`` have diameter ``factor * d`` and state constricted.

    ``idx``: distinct disk indices; ``factor`` in (0, 1].  A disk already constricted is
    constricted again (its diameter scales once more); the protocol never does that.  The
    positions, bonds and box are shared with ``net`` (they are read-only).
    """
    if not 0.0 < factor <= 1.0:
        raise InputError(f"constriction factor must be in (0, 1], got {factor}")
    idx = disk_indices(idx, net.n)
    diam = net.diam.copy()
    diam[idx] *= factor
    state = None
    if net.state is not None:
        state = net.state.copy()
        state[idx] = CONSTRICTED
    return _derived(net, diam=diam, state=state)
