"""Percolation of constricted components through periodic boundaries, by winding numbers.

A connected component *percolates along x* when it contains a cycle whose net
winding around the periodic x direction is non-zero.  The test is topological
and never looks at coordinate extents (a spiral-shaped or boundary-straddling
component can span more than ``Lx`` in unwrapped x and still not wrap):

1. breadth-first search from one node assigns every node an integer image
   offset ``o`` (its unwrapped position is ``x + o * L``), walking each tree
   edge ``u -> v`` with ``o_v = o_u + s_uv`` where ``s_uv`` is the bond's
   image shift (see :mod:`agf_net.analysis.graph`);
2. every non-tree edge closes a fundamental cycle whose winding vector is
   ``w = o_u + s_uv - o_v``; any cycle's winding is an integer combination of
   these, so the component wraps along x iff some ``w_x != 0``, and
   ``gcd(|w_x|)`` is the smallest non-zero x winding of any of its cycles.

The same holds along y when y is periodic (along a free direction every shift
is 0, so the winding is 0).

:class:`OffsetUnionFind` does the same incrementally (union-find whose nodes
store their offset relative to their parent); :func:`percolation_onset` uses it
to replay a constriction sequence and find the onset ``n*`` at event
resolution.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Iterable, Sequence

import networkx as nx
import numpy as np

from ..errors import InputError
from ..network import CONSTRICTED, Network, disk_indices, integer_list
from .graph import components, constricted_graph, edge_shift, require_state

__all__ = ["component_offsets", "component_winding", "percolating_components", "percolates",
           "unwrap_component", "OffsetUnionFind", "percolation_onset"]


def _as_graph(net_or_graph) -> nx.Graph:
    if isinstance(net_or_graph, nx.Graph):
        return net_or_graph
    return constricted_graph(net_or_graph)


def _bfs_offsets(start: int, adjacency) -> tuple[dict, list]:
    """Image offsets from BFS and the winding vectors of the non-tree edges.

    ``adjacency(u)`` yields ``(v, shift_uv)`` pairs.  Each undirected non-tree
    edge is reported once (from the endpoint dequeued first).
    """
    off = {start: (0, 0)}
    done = set()
    windings = []
    queue = deque([start])
    while queue:
        u = queue.popleft()
        ou = off[u]
        for v, s in adjacency(u):
            ov_new = (ou[0] + s[0], ou[1] + s[1])
            ov = off.get(v)
            if ov is None:
                off[v] = ov_new
                queue.append(v)
            elif v not in done:
                # v already reached: either the tree edge back to u's parent (w = 0)
                # or a non-tree edge; v dequeued later reports nothing (u is done)
                w = (ov_new[0] - ov[0], ov_new[1] - ov[1])
                if w != (0, 0):
                    windings.append(w)
        done.add(u)
    return off, windings


def component_offsets(g: nx.Graph, nodes: Iterable[int]) -> tuple[dict, list]:
    """Image offsets of one connected component and its cycle windings.

    Parameters
    ----------
    g : networkx.Graph
        From :func:`constricted_graph`.
    nodes : iterable of int
        The nodes of one connected component of ``g``; BFS starts at the smallest.

    Returns
    -------
    offsets : dict int -> (int, int)
        Offset ``o`` of every node: unwrapped position ``x + o * L``; the start node has (0, 0).
    windings : list of (int, int)
        Non-zero winding vector of each non-tree edge (fundamental cycle).

    Raises
    ------
    InputError
        If ``nodes`` is empty or not one connected component of ``g``.

    Notes
    -----
    Complexity O(V + E) of the component.
    """
    nodes = set(nodes)
    if not nodes:
        raise InputError("empty component")
    start = min(nodes)

    def adjacency(u):
        for v in g.adj[u]:
            yield v, edge_shift(g, u, v)

    off, windings = _bfs_offsets(start, adjacency)
    if set(off) != nodes:
        raise InputError("the nodes given are not exactly one connected component of the graph")
    return off, windings


def _gcd_winding(windings: Sequence[tuple[int, int]]) -> tuple[int, int]:
    gx = gy = 0
    for wx, wy in windings:
        gx = math.gcd(gx, wx)
        gy = math.gcd(gy, wy)
    return gx, gy


def _rank(windings) -> int:
    if not windings:
        return 0
    return int(np.linalg.matrix_rank(np.asarray(windings, dtype=float)))


def component_winding(g: nx.Graph, nodes: Iterable[int]) -> dict:
    """Winding summary of one component.

    Returns
    -------
    dict
        ``winding_x``, ``winding_y`` (int >= 0): gcd of the x (y) windings of the
        component's cycles, i.e. the smallest non-zero number of turns a cycle
        makes around that direction (0: none); ``winding_rank`` (0, 1 or 2):
        rank of the winding lattice; ``percolates_x``, ``percolates_y`` (bool).

    Notes
    -----
    Complexity O(V + E) of the component.
    """
    _, windings = component_offsets(g, nodes)
    gx, gy = _gcd_winding(windings)
    return {"winding_x": gx, "winding_y": gy, "winding_rank": _rank(windings),
            "percolates_x": gx != 0, "percolates_y": gy != 0}


def percolating_components(net_or_graph, direction: str = "x") -> list[dict]:
    """Components that wrap around a periodic direction.

    Parameters
    ----------
    net_or_graph : Network (with ``state``) or networkx.Graph from :func:`constricted_graph`
    direction : {"x", "y", "any"}
        Which winding to require (default x, the paper's periodic direction).

    Returns
    -------
    list of dict
        One per percolating component, largest first: ``nodes`` (sorted list of
        disk indices), ``size`` and the keys of :func:`component_winding`.

    Raises
    ------
    InputError
        For a network without ``state`` or an unknown ``direction``.

    Notes
    -----
    Complexity O(k + e) (k constricted disks, e constricted-constricted bonds).
    """
    if direction not in ("x", "y", "any"):
        raise InputError(f"direction must be 'x', 'y' or 'any', got {direction!r}")
    g = _as_graph(net_or_graph)
    out = []
    for comp in components(g):
        if len(comp) < 2:
            continue  # a single disk has no cycle (no self-bonds)
        w = component_winding(g, comp)
        hit = {"x": w["percolates_x"], "y": w["percolates_y"],
               "any": w["percolates_x"] or w["percolates_y"]}[direction]
        if hit:
            out.append({"nodes": comp, "size": len(comp), **w})
    return out


def percolates(net_or_graph, direction: str = "x") -> bool:
    """True when some connected set of constricted disks wraps around ``direction``.

    See :func:`percolating_components`.  Complexity O(k + e).
    """
    return bool(percolating_components(net_or_graph, direction))


def unwrap_component(net: Network, nodes, images: np.ndarray | None = None) -> np.ndarray:
    """Unwrapped positions of a connected set of disks.

    Parameters
    ----------
    net : Network
    nodes : sequence of int, length k
        Disk indices connected through the bonds among them (e.g. one component
        of :func:`constricted_graph`; any state is accepted here).
    images : (M, 2) int, optional
        Bond image shifts, default ``net.bond_images()``.

    Returns
    -------
    (k, 2) float64
        Positions in the order of ``nodes``: ``nodes[0]`` stays at ``net.pos``,
        every other disk is placed at the image reached from it along a BFS
        spanning tree of the bonds (``Box.unwrap`` with the BFS offsets).  For a
        component that percolates, this unwrapping depends on the tree (its
        winding cycles are cut open somewhere) and shapes derived from it are
        not meaningful.

    Raises
    ------
    InputError
        Empty, out-of-range or repeated indices, or nodes not connected by bonds.

    Notes
    -----
    Complexity O(M) numpy plus O(k + e) Python.
    """
    idx = disk_indices(nodes, net.n, "unwrap_component: node indices")
    if idx.size == 0:
        raise InputError("unwrap_component: no nodes given")
    if images is None:
        images = net.bond_images()
    inside = np.zeros(net.n, dtype=bool)
    inside[idx] = True
    sel = np.flatnonzero(inside[net.bonds[:, 0]] & inside[net.bonds[:, 1]])
    adj: dict[int, list] = {int(u): [] for u in idx}
    for (a, b), (sx, sy) in zip(net.bonds[sel].tolist(), np.asarray(images)[sel].tolist()):
        adj[a].append((b, (sx, sy)))
        adj[b].append((a, (-sx, -sy)))
    off, _ = _bfs_offsets(int(idx[0]), adj.__getitem__)
    if len(off) != idx.size:
        raise InputError("unwrap_component: the nodes are not connected by bonds among them")
    offsets = np.array([off[int(u)] for u in idx], dtype=np.float64)
    return net.box.unwrap(net.pos[idx], offsets)


# ----------------------------------------------------------------------------
class OffsetUnionFind:
    """Union-find whose nodes carry integer image offsets; detects winding cycles.

    Each node ``x`` stores ``parent[x]`` and ``off[x] = o_x - o_parent`` (2 ints).
    :meth:`union` of an edge ``u -> v`` with shift ``s`` (``o_v = o_u + s`` in
    a consistent unwrapping) either merges two trees or, inside one tree,
    measures the winding ``o_u + s - o_v`` of the cycle it closes.  A root
    keeps the gcd of all x and y windings of its set.

    Complexity: near-constant amortised per operation (path compression and
    union by size).
    """

    def __init__(self, n: int):
        self.parent = list(range(n))
        self.off = [(0, 0)] * n
        self.size = [1] * n
        self.wind = [(0, 0)] * n      # per root: (gcd x windings, gcd y windings)

    def find(self, x: int) -> tuple[int, tuple[int, int]]:
        """Root of ``x`` and the offset of ``x`` relative to its root."""
        path = []
        while self.parent[x] != x:
            path.append(x)
            x = self.parent[x]
        root = x
        # compress: walk back from the node nearest the root
        acc = (0, 0)
        for y in reversed(path):
            o = self.off[y]
            acc = (acc[0] + o[0], acc[1] + o[1])
            self.off[y] = acc
            self.parent[y] = root
        return root, (self.off[path[0]] if path else (0, 0))

    def union(self, u: int, v: int, s: tuple[int, int]) -> tuple[int, int]:
        """Join ``u -> v`` with image shift ``s``; return the winding it closes ((0, 0) if none)."""
        ru, ou = self.find(u)
        rv, ov = self.find(v)
        if ru == rv:
            w = (ou[0] + s[0] - ov[0], ou[1] + s[1] - ov[1])
            if w != (0, 0):
                g = self.wind[ru]
                self.wind[ru] = (math.gcd(g[0], w[0]), math.gcd(g[1], w[1]))
            return w
        d = (ou[0] + s[0] - ov[0], ou[1] + s[1] - ov[1])   # o_rv - o_ru
        if self.size[ru] < self.size[rv]:
            ru, rv, d = rv, ru, (-d[0], -d[1])
        self.parent[rv] = ru
        self.off[rv] = d
        self.size[ru] += self.size[rv]
        gu, gv = self.wind[ru], self.wind[rv]
        self.wind[ru] = (math.gcd(gu[0], gv[0]), math.gcd(gu[1], gv[1]))
        return (0, 0)


def percolation_onset(net0: Network, particles: Sequence[int], n_after: Sequence[int] | None = None,
                      images: np.ndarray | None = None) -> dict:
    """Replay a constriction sequence and find the percolation onset at event resolution.

    Parameters
    ----------
    net0 : Network
        The snapshot to replay from (normally n = 0).  Its bonds and its bond
        image shifts (``images``, default ``net0.bond_images()``) are used for
        every event: bonds never change during a run, and the shifts of a later
        equilibrium differ from these only for disks that crossed a periodic
        boundary, a gauge change that does not alter any cycle's winding
        (bond vectors stay far below half the box).  Disks constricted in
        ``net0.state`` (if any) start constricted.
    particles : sequence of int, length K
        Disk indices in the order they constricted.
    n_after : sequence of int, length K, optional
        Constricted count after each event (the ``n`` column of events.csv);
        default ``n0 + 1, n0 + 2, ...``.

    Returns
    -------
    dict
        ``n_star``: first ``n_after`` value at which a component wraps along x
        (None if never; the constricted count of ``net0`` with ``event_index``
        None if ``net0`` already percolates), ``event_index`` (its row, or None), ``n_star_y``
        (same along y), and per event the lists ``n``, ``largest``,
        ``n_components``, ``percolates``.

    Raises
    ------
    InputError
        Index out of range, a disk constricted twice (or already constricted
        in ``net0``), or length mismatch.

    Notes
    -----
    Complexity O(N + M + K * deg) with near-constant union-find operations.
    """
    n = net0.n
    particles = disk_indices(particles, n, "percolation_onset: particles", distinct=False).tolist()
    if n_after is None:
        base = int(np.count_nonzero(net0.state == CONSTRICTED)) if net0.state is not None else 0
        n_after = [base + k + 1 for k in range(len(particles))]
    n_after = integer_list(n_after, "percolation_onset: n_after").tolist()
    if len(n_after) != len(particles):
        raise InputError("percolation_onset: particles and n_after differ in length")
    if images is None:
        images = net0.bond_images()
    images = np.asarray(images)
    if images.shape != (net0.n_bonds, 2):
        raise InputError(f"bond images must have shape ({net0.n_bonds}, 2), got {images.shape}")
    adj: list[list] = [[] for _ in range(n)]
    for (a, b), (sx, sy) in zip(net0.bonds.tolist(), images.astype(np.int64).tolist()):
        adj[a].append((b, (sx, sy)))
        adj[b].append((a, (-sx, -sy)))

    uf = OffsetUnionFind(n)
    on = [False] * n
    count = 0
    largest = 0
    perc_x = perc_y = False

    def add(p):
        nonlocal count, largest, perc_x, perc_y
        on[p] = True
        count += 1
        for q, s in adj[p]:
            if on[q]:
                r, _ = uf.find(p)
                rq, _ = uf.find(q)
                if r != rq:
                    count -= 1
                uf.union(p, q, s)
        r, _ = uf.find(p)
        largest = max(largest, uf.size[r])
        wx, wy = uf.wind[r]
        perc_x = perc_x or wx != 0
        perc_y = perc_y or wy != 0

    if net0.state is not None:
        for p in np.flatnonzero(net0.state == CONSTRICTED).tolist():
            add(p)
    out = {"n_star": None, "event_index": None, "n_star_y": None,
           "n": [], "largest": [], "n_components": [], "percolates": []}
    if perc_x:
        out["n_star"] = int(np.count_nonzero(on))
    if perc_y:
        out["n_star_y"] = int(np.count_nonzero(on))
    for k, (p, na) in enumerate(zip(particles, n_after)):
        if not 0 <= p < n:
            raise InputError(f"event {k}: particle {p} out of range [0, {n})")
        if on[p]:
            raise InputError(f"event {k}: particle {p} is already constricted")
        add(p)
        if perc_x and out["n_star"] is None:
            out["n_star"], out["event_index"] = na, k
        if perc_y and out["n_star_y"] is None:
            out["n_star_y"] = na
        out["n"].append(na)
        out["largest"].append(largest)
        out["n_components"].append(count)
        out["percolates"].append(perc_x)
    return out
