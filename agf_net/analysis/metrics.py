"""Per-component and per-snapshot metrics of the constricted-disk graph.

Chains vs. compact clusters (paper, Sec. IV.A) are told apart by

* the number of constricted neighbours of a constricted disk (chains: mostly
  1 and 2; clusters: 3 and more), branch points (degree >= 3) and the
  cyclomatic number ``E - V + 1`` (independent loops) of each component;
* the hop diameter against the size (a chain of ``V`` disks has diameter
  ``V - 1``, a compact cluster ~ ``sqrt(V)``);
* the gyration tensor of the unwrapped component: asphericity
  ``(l1 - l2)^2 / (l1 + l2)^2`` (0 isotropic, 1 a straight line) and the
  angle of its principal axis to x;
* the bond-orientation order ``<cos 2 theta>`` of constricted-constricted
  bonds relative to x (+1 all along x, -1 all along y, 0 isotropic).

A component that wraps around a periodic direction has no well-defined
unwrapped shape; it is flagged (``shape_defined`` False) and left out of the
shape averages.  Every returned value is a plain Python type (int, float,
bool, None, list, dict with str keys), ready for ``json.dumps``; undefined
means (no constricted disks, no component of size >= 3) are None.
"""
from __future__ import annotations

import math

import networkx as nx
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import shortest_path

from ..network import Network
from .graph import components, constricted_graph, require_state
from .percolation import _gcd_winding, _rank, component_offsets

__all__ = ["gyration_tensor", "shape_descriptors", "hop_diameters", "component_metrics",
           "snapshot_metrics", "SHAPE_MIN_SIZE"]

SHAPE_MIN_SIZE = 3          # components entering the shape averages have at least this many disks
_DIAMETER_CHUNK = 256       # BFS sources per scipy call (memory chunk x V)


def _num(x):
    """float -> float or None (NaN/inf)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _mean(values):
    return _num(np.mean(values)) if len(values) else None


def gyration_tensor(xy: np.ndarray) -> np.ndarray:
    """(2, 2) gyration tensor ``mean((r - r_c) (r - r_c)^T)`` of unwrapped positions ``xy`` (k, 2).

    Complexity O(k).
    """
    xy = np.asarray(xy, dtype=np.float64)
    d = xy - xy.mean(axis=0)
    return d.T @ d / xy.shape[0]


def shape_descriptors(gyr: np.ndarray) -> dict:
    """Asphericity and principal-axis orientation of a 2-D gyration tensor.

    Returns
    -------
    dict
        ``rg`` (radius of gyration ``sqrt(l1 + l2)``), ``l1 >= l2`` (eigenvalues),
        ``asphericity`` ``(l1 - l2)^2 / (l1 + l2)^2`` (None for a single point),
        ``axis_angle_deg`` in [0, 90]: angle between the principal axis (of l1) and x,
        ``axis_cos2`` = cos(2 angle) (+1 along x, -1 along y); both None when
        ``l1 == l2`` (no principal axis).
    """
    gxx, gyy, gxy = float(gyr[0, 0]), float(gyr[1, 1]), float(gyr[0, 1])
    tr = gxx + gyy
    half_diff = math.hypot(0.5 * (gxx - gyy), gxy)       # (l1 - l2) / 2
    l1, l2 = 0.5 * tr + half_diff, max(0.5 * tr - half_diff, 0.0)
    scale = max(tr, 1e-300)
    out = {"rg": math.sqrt(max(tr, 0.0)), "l1": l1, "l2": l2,
           "asphericity": None, "axis_angle_deg": None, "axis_cos2": None}
    if tr <= 1e-14:
        return out
    out["asphericity"] = ((l1 - l2) / scale) ** 2
    if half_diff <= 1e-12 * scale:
        return out
    cos2 = (gxx - gyy) / (2.0 * half_diff)
    sin2 = 2.0 * gxy / (2.0 * half_diff)
    phi = 0.5 * math.atan2(sin2, cos2)                    # principal axis angle in (-90, 90]
    out["axis_angle_deg"] = abs(math.degrees(phi))        # angle to x, folded into [0, 90]
    out["axis_cos2"] = max(-1.0, min(1.0, cos2))
    return out


def hop_diameters(g: nx.Graph, comps: list[list[int]]) -> list[int]:
    """Longest shortest path (in bonds) of each component.

    Complexity O(V (V + E)) per component (all-source BFS in scipy, sources in
    chunks of 256, memory O(256 V)); sizes 1 and 2 are O(1).
    """
    out = []
    for comp in comps:
        v = len(comp)
        if v <= 2:
            out.append(v - 1)
            continue
        index = {u: k for k, u in enumerate(comp)}
        rows, cols = [], []
        for u in comp:
            for w in g.adj[u]:
                rows.append(index[u])
                cols.append(index[w])
        a = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(v, v))
        diam = 0
        for start in range(0, v, _DIAMETER_CHUNK):
            d = shortest_path(a, directed=False, unweighted=True,
                              indices=np.arange(start, min(start + _DIAMETER_CHUNK, v)))
            diam = max(diam, int(d.max()))
        out.append(diam)
    return out


def component_metrics(net: Network, g: nx.Graph | None = None) -> list[dict]:
    """Metrics of every connected component of constricted disks, largest first.

    Parameters
    ----------
    net : Network
        With ``state``.
    g : networkx.Graph, optional
        ``constricted_graph(net)``, if already built.

    Returns
    -------
    list of dict, one per component
        ``nodes`` (sorted disk indices), ``size`` (V), ``edges`` (E),
        ``degree_counts`` (list: entry d = number of disks with d constricted
        neighbours), ``branch_points`` (degree >= 3), ``cyclomatic`` (E - V + 1),
        ``diameter`` (hops), ``winding_x``, ``winding_y``, ``winding_rank``,
        ``percolates_x``, ``percolates_y``, ``shape_defined`` (False when it
        winds), and from the unwrapped gyration tensor (None when not
        ``shape_defined``): ``rg``, ``asphericity``, ``axis_angle_deg``, ``axis_cos2``.

    Notes
    -----
    Complexity O(k + e) plus the hop diameters (see :func:`hop_diameters`).
    """
    require_state(net)
    if g is None:
        g = constricted_graph(net)
    # shapes unwrap the positions by the shifts: those of another snapshot (valid for winding)
    # would put a disk that crossed the boundary since then one box length away
    shape_g = g if g.graph.get("positions") is net.pos else constricted_graph(net)
    comps = components(g)
    diams = hop_diameters(g, comps)
    out = []
    for comp, diam in zip(comps, diams):
        v = len(comp)
        degs = [g.degree(u) for u in comp]
        e = sum(degs) // 2
        off, windings = component_offsets(g, comp)
        wx, wy = _gcd_winding(windings)
        rec = {"nodes": comp, "size": v, "edges": e,
               "degree_counts": np.bincount(degs).astype(int).tolist(),
               "branch_points": sum(1 for d in degs if d >= 3),
               "cyclomatic": e - v + 1, "diameter": diam,
               "winding_x": wx, "winding_y": wy, "winding_rank": _rank(windings),
               "percolates_x": wx != 0, "percolates_y": wy != 0,
               "shape_defined": wx == 0 and wy == 0,
               "rg": None, "asphericity": None, "axis_angle_deg": None, "axis_cos2": None}
        if rec["shape_defined"]:
            idx = np.asarray(comp)
            if shape_g is not g:
                off, _ = component_offsets(shape_g, comp)
            xy = net.box.unwrap(net.pos[idx], np.array([off[u] for u in comp], dtype=np.float64))
            sd = shape_descriptors(gyration_tensor(xy))
            rec.update(rg=_num(sd["rg"]), asphericity=sd["asphericity"],
                       axis_angle_deg=sd["axis_angle_deg"], axis_cos2=sd["axis_cos2"])
        out.append(rec)
    return out


def _orientation_order(net: Network, bond_rows: np.ndarray) -> tuple:
    """(<cos 2 theta>, |<exp(2 i theta)>|) of the given bonds' minimum-image vectors."""
    if bond_rows.size == 0:
        return None, None
    b = net.bonds[bond_rows]
    d = net.box.minimum_image(net.pos[b[:, 1]] - net.pos[b[:, 0]])
    r2 = np.einsum("ij,ij->i", d, d)
    c2 = (d[:, 0] ** 2 - d[:, 1] ** 2) / r2
    s2 = 2.0 * d[:, 0] * d[:, 1] / r2
    return _num(c2.mean()), _num(math.hypot(c2.mean(), s2.mean()))


def snapshot_metrics(net: Network, include_components: bool = False,
                     g: nx.Graph | None = None) -> dict:
    """Headline and distribution metrics of the constricted disks of one snapshot.

    Parameters
    ----------
    net : Network
        With ``state``.
    include_components : bool
        Also return the per-component list of :func:`component_metrics` (without
        the node lists) under ``components``.
    g : networkx.Graph, optional
        ``constricted_graph(net)``, if already built.

    Returns
    -------
    dict (JSON-serialisable)
        ``n_disks``, ``n_constricted``, ``n_cc_bonds`` (bonds joining two
        constricted disks), ``n_components``, ``largest`` (size of the largest
        component, 0 if none), ``largest_fraction`` (of the constricted disks),
        ``percolates`` (some component winds along x), ``percolates_y`` (along y,
        in a ``periodic-xy`` box), ``n_percolating`` and ``percolating_sizes`` (of the
        components that wind along x, the paper's direction),
        ``mean_constricted_neighbors`` (mean over constricted disks of the number
        of bonded partners that are constricted), ``frac_neighbors_0``,
        ``frac_neighbors_1``, ``frac_neighbors_2``, ``frac_neighbors_3plus``,
        ``branch_fraction`` (fraction of constricted disks with >= 3
        constricted neighbours), ``mean_cyclomatic`` (per component),
        ``total_cyclomatic``, ``bond_order_cos2`` (<cos 2 theta> of
        constricted-constricted bonds relative to x), ``bond_nematic``
        (|<exp 2 i theta>|), ``bond_order_cos2_all`` (same over all bonds, the
        reference), shape averages over components of size >= 3 that do not
        wind: ``n_shape_components``, ``mean_asphericity``, ``mean_axis_cos2``
        (<cos 2 phi> of the principal axes: +1 along x), ``mean_abs_axis_cos2``,
        ``mean_axis_angle_deg``, ``mean_linearity`` (<diameter / (size - 1)>
        over components of size >= 3: 1 for unbranched open chains),
        ``largest_diameter`` (the hop diameter of the largest component, not the
        largest hop diameter of any), ``mean_component_size``, ``size_distribution``
        ({str(size): count}), ``diameter_vs_size`` ([[size, diameter], ...],
        one per component, largest first).

    Raises
    ------
    InputError
        If the network has no ``state``.

    Notes
    -----
    Complexity O(N + M) numpy, O(k + e) Python/networkx, plus the hop
    diameters, O(V (V + E)) per component in scipy.  A 512-disk snapshot with
    ~100 constricted disks takes a few milliseconds.
    """
    require_state(net)
    if g is None:
        g = constricted_graph(net)
    comps = component_metrics(net, g)
    k = g.number_of_nodes()
    degs = np.array([d for _, d in g.degree()], dtype=np.int64)
    bond_rows = np.array([d["bond"] for _, _, d in g.edges(data=True)], dtype=np.int64)
    cos2, nem = _orientation_order(net, bond_rows)
    cos2_all, _ = _orientation_order(net, np.arange(net.n_bonds))

    def frac(mask):
        return _num(np.count_nonzero(mask) / k) if k else None

    shaped = [c for c in comps if c["size"] >= SHAPE_MIN_SIZE and c["shape_defined"]
              and c["asphericity"] is not None]
    axes = [c["axis_cos2"] for c in shaped if c["axis_cos2"] is not None]
    angles = [c["axis_angle_deg"] for c in shaped if c["axis_angle_deg"] is not None]
    big = [c for c in comps if c["size"] >= SHAPE_MIN_SIZE]
    perc = [c for c in comps if c["percolates_x"]]
    sizes = [c["size"] for c in comps]
    dist: dict[str, int] = {}
    for s in sorted(set(sizes)):
        dist[str(s)] = sizes.count(s)
    out = {
        "n_disks": int(net.n),
        "n_constricted": int(k),
        "n_cc_bonds": int(g.number_of_edges()),
        "n_components": len(comps),
        "largest": int(sizes[0]) if sizes else 0,
        "largest_fraction": _num(sizes[0] / k) if k else None,
        "percolates": bool(perc),
        "percolates_y": any(c["percolates_y"] for c in comps),
        "n_percolating": len(perc),
        "percolating_sizes": [c["size"] for c in perc],
        "mean_constricted_neighbors": _mean(degs),
        "frac_neighbors_0": frac(degs == 0),
        "frac_neighbors_1": frac(degs == 1),
        "frac_neighbors_2": frac(degs == 2),
        "frac_neighbors_3plus": frac(degs >= 3),
        "branch_fraction": frac(degs >= 3),
        "mean_cyclomatic": _mean([c["cyclomatic"] for c in comps]),
        "total_cyclomatic": int(sum(c["cyclomatic"] for c in comps)),
        "bond_order_cos2": cos2,
        "bond_nematic": nem,
        "bond_order_cos2_all": cos2_all,
        "n_shape_components": len(shaped),
        "mean_asphericity": _mean([c["asphericity"] for c in shaped]),
        "mean_axis_cos2": _mean(axes),
        "mean_abs_axis_cos2": _mean([abs(a) for a in axes]),
        "mean_axis_angle_deg": _mean(angles),
        "mean_linearity": _mean([c["diameter"] / (c["size"] - 1) for c in big]),
        "largest_diameter": int(comps[0]["diameter"]) if comps else 0,
        "mean_component_size": _mean(sizes),
        "size_distribution": dist,
        "diameter_vs_size": [[c["size"], c["diameter"]] for c in comps],
    }
    if include_components:
        out["components"] = [{key: val for key, val in c.items() if key != "nodes"} for c in comps]
    return out
