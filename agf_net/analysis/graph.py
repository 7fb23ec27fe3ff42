"""The graph of constricted disks and its connected components.

Nodes are the constricted disks (``state == 2``), edges the bonds whose two
ends are both constricted.  Every edge carries the integer periodic image
shift of its bond, taken from :meth:`agf_net.network.Network.bond_images`
(the minimum image of the current positions): for the edge stored with
``lo = min(i, j)``, ``hi = max(i, j)``,

    bond vector (lo -> hi) = x_hi - x_lo + shift * L

with ``L`` the periodic box lengths (the shift is 0 along free directions).
Walking the edge the other way (hi -> lo) the shift changes sign; use
:func:`edge_shift`, never read the attribute directly when the direction
matters.
"""
from __future__ import annotations

import networkx as nx
import numpy as np

from ..errors import InputError
from ..network import CONSTRICTED, Network

__all__ = ["constricted_graph", "constricted_mask", "edge_shift", "components",
           "require_state"]


def require_state(net) -> np.ndarray:
    """The ``state`` array of ``net``; raise :class:`InputError` when there is none.

    Parameters
    ----------
    net : Network

    Returns
    -------
    state : (N,) int8
    """
    if not isinstance(net, Network):
        raise InputError(f"expected a Network, got {type(net).__name__}")
    if net.state is None:
        raise InputError("the network has no 'state': constricted disks are unknown")
    return net.state


def constricted_mask(net: Network) -> np.ndarray:
    """(N,) bool, True for constricted disks.  Raises :class:`InputError` without ``state``."""
    return require_state(net) == CONSTRICTED


def constricted_graph(net: Network, images: np.ndarray | None = None) -> nx.Graph:
    """Graph of the constricted disks joined by bonds.

    Parameters
    ----------
    net : Network
        Must carry ``state``.
    images : (M, 2) int, optional
        Image shifts of ``net.bonds`` (same convention as
        :meth:`Network.bond_images`); default: computed from ``net.pos``.
        Passing the shifts of another snapshot of the same network is valid for
        connectivity and winding: shifts differ only by disks that crossed a
        periodic boundary, a gauge change that leaves the winding of every cycle
        unchanged.  (Shapes need shifts consistent with the positions:
        :func:`component_metrics` uses the network's own for them.)

    Returns
    -------
    networkx.Graph
        Nodes: indices (int) of the constricted disks, all of them, isolated
        ones included.  Edge ``(i, j)`` attributes: ``shift`` (tuple of two
        ints, oriented ``min(i, j) -> max(i, j)``) and ``bond`` (row index in
        ``net.bonds``).  Graph attributes: ``box`` (the :class:`Box`),
        ``n_disks`` (N), ``positions`` (``net.pos`` when the shifts are its own,
        else None).

    Raises
    ------
    InputError
        If ``net`` has no ``state`` or ``images`` has the wrong shape.

    Notes
    -----
    Complexity O(N + M) numpy work plus O(k + e) networkx insertions for
    ``k`` constricted disks and ``e`` constricted-constricted bonds.
    """
    mask = constricted_mask(net)
    own = images is None
    if own:
        images = net.bond_images()
    images = np.asarray(images)
    if images.shape != (net.n_bonds, 2):
        raise InputError(f"bond images must have shape ({net.n_bonds}, 2), got {images.shape}")
    g = nx.Graph(box=net.box, n_disks=net.n, positions=net.pos if own else None)
    g.add_nodes_from(np.flatnonzero(mask).tolist())
    if net.n_bonds:
        i, j = net.bonds[:, 0], net.bonds[:, 1]
        sel = np.flatnonzero(mask[i] & mask[j])
        # bonds are stored i < j, so the stored shift is already lo -> hi
        lo, hi = i[sel].tolist(), j[sel].tolist()
        sh = images[sel].astype(np.int64).tolist()
        g.add_edges_from((a, b, {"shift": (s[0], s[1]), "bond": k})
                         for a, b, s, k in zip(lo, hi, sh, sel.tolist()))
    return g


def edge_shift(g: nx.Graph, u: int, v: int) -> tuple[int, int]:
    """Image shift of edge ``u -> v`` (sign flipped when ``u > v``).

    ``x_v - x_u + edge_shift(g, u, v) * L`` is the bond vector from ``u`` to ``v``.
    """
    s = g.edges[u, v]["shift"]
    return s if u < v else (-s[0], -s[1])


def components(g: nx.Graph) -> list[list[int]]:
    """Connected components, each a sorted node list; largest first, ties by smallest node.

    Complexity O(k + e).
    """
    comps = [sorted(c) for c in nx.connected_components(g)]
    comps.sort(key=lambda c: (-len(c), c[0]))
    return comps
