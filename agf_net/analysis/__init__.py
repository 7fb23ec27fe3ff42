"""Graph analytics of the constricted disks: chains, clusters, percolation.

Modules
-------
graph
    :func:`constricted_graph` (networkx graph of constricted disks, edges carry
    periodic image shifts) and its components.
percolation
    Winding-number percolation (:func:`percolating_components`,
    :func:`percolates`), :func:`unwrap_component`, and the incremental
    :class:`OffsetUnionFind` / :func:`percolation_onset` for the onset n*.
metrics
    :func:`component_metrics` and :func:`snapshot_metrics` (JSON-ready dicts).
order
    :func:`hexatic_order`: six-fold bond-orientational order (how crystalline a packing is).
"""
from .graph import components, constricted_graph, constricted_mask, edge_shift
from .metrics import (component_metrics, gyration_tensor, hop_diameters, shape_descriptors,
                      snapshot_metrics)
from .order import hexatic_order
from .percolation import (OffsetUnionFind, component_offsets, component_winding,
                          percolating_components, percolates, percolation_onset, unwrap_component)

__all__ = ["constricted_graph", "constricted_mask", "edge_shift", "components",
           "component_offsets", "component_winding", "percolating_components", "percolates",
           "unwrap_component", "OffsetUnionFind", "percolation_onset",
           "gyration_tensor", "shape_descriptors", "hop_diameters", "component_metrics",
           "snapshot_metrics", "hexatic_order"]
