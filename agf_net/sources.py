"""Networks from external files: a network ``.npz`` or an initial configuration (``packing.source``).

:func:`network_from_source` turns the scene's ``packing.source`` into the bonded
network a run starts from, with its states and (optionally) tethers.  It
follows the authors' 2021 program (Holcomb et al., PLoS Comput. Biol. 17,
e1009173) step by step:

1. **Read the source.**  Either a network file (INTERFACES format: it has
   ``bonds``; its bonds, and its ``state`` and tethers when present, are used
   as they are -- scene keys they would override, ``activity.active_half_width``
   or ``active_by = "relaxed"`` with a file ``state`` and ``network.tether_width``
   with file tethers, are refused rather than silently ignored) or an *initial configuration* with only ``pos``, ``diam`` and
   ``box`` (fully periodic unless it carries ``periodic``; positions anywhere,
   e.g. in ``[-L/2, L/2)``: kept as given when all lie within one box length of the
   box, a periodic direction of the network wrapped otherwise, :func:`wrap_far`).
2. **Cut the strip** (``packing.strip_center`` y0 and ``strip_half_width`` h,
   both set): keep the disks with ``|y - y0| <= h`` (minimum image along a
   periodic y; the program keeps ``bottom - 2 R_small <= y <= top + 2 R_small``,
   both ends included, which is this rule with ``h = top + d_small``).  The
   strip is periodic in x and free in y; its ``Ly`` is the parent box's, kept
   as metadata.  Positions become ``y0 + (y - y0)`` (minimum image), x is kept.
   From a network file, the bonds between kept disks are kept.
3. **Bonds** of an initial configuration: :func:`agf_net.network.build_bonds`
   on the trimmed configuration, ``r_ij <= bond_cutoff * d_ij`` (the program
   uses ``<``; exact ties are counted in ``info["bond_ties"]``, they do not
   occur in practice).
4. **First relaxation**, only when tethers are requested or the active band is
   decided by the relaxed positions (``activity.active_by = "relaxed"``): the
   bonded network *without tethers* is brought to mechanical equilibrium, by
   default with Newton to ``run.ftol``.  Newton pins one disk to remove the
   translation modes; afterwards the positions are shifted rigidly so that the
   mass-weighted centre (masses ``(d_i/d_small)^2``) is that of the input, as
   the program's momentum-conserving damped MD keeps it.  (The program stops
   its MD loosely; ``first_relaxation="authors-md"`` reproduces that rule:
   damped MD, dt 0.01, damping 0.5, stopped when the pair energy changes by at
   most 1e-3 relative over 1000 steps.  On the shipped data, the exact and the
   loose first relaxation differ by up to ~0.17 d_small for disks with two or more bonds,
   0.27 counting the three dangling disks.)
5. **Tethers**: disks whose relaxed ``dy = y - y0`` lies in the edge layers
   ``h - w <= dy < h`` (top) or ``-h < dy <= -h + w`` (bottom), with
   ``w = network.tether_width``, as the program's rule
   ``[top, top + 2 R_small)`` / ``(bottom - 2 R_small, bottom]``: a disk that
   the relaxation pushed beyond the nominal edge is *not* tethered.  Anchors
   are the relaxed positions (of every disk; ``tether_k`` is 0 off the layers).
6. **Active disks**: ``|dy| <= activity.active_half_width`` on the initial or
   the relaxed positions (``active_by``); without ``active_half_width``, the
   ``activity.stripe`` fractions of the strip's height ``[y0 - h, y0 + h]``
   (or of the disks' y range when there is no strip), open interval.

The returned network holds the **relaxed positions** whenever step 4 ran
(``info["positions"] == "relaxed"``), the trimmed input positions otherwise.
The index of every kept disk in the source is ``net.meta["source_index"]``.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from .box import Box
from .errors import ConvergenceError, InputError
from .io import network_from_arrays, read_arrays, reject_coincident
from .network import ACTIVE, INACTIVE, Network, build_bonds, real_array

FIRST_RELAXATIONS = ("newton", "authors-md")


# ----------------------------------------------------------------------------
# reading
def _load_arrays(path: Path) -> dict:
    try:
        return read_arrays(path)
    except InputError as exc:
        raise InputError(f"packing.source {exc}") from None


def _read_configuration(arrays: dict, path: Path):
    """(pos, diam, box) of an initial configuration, validated."""
    for key in ("pos", "diam", "box"):
        if key not in arrays:
            raise InputError(f"packing.source {path}: missing key '{key}' (an initial configuration "
                             "needs pos, diam, box; a network file also needs bonds)")
    try:
        pos, diam, lengths = (np.asarray(real_array(arrays[k], k), dtype=np.float64)
                              for k in ("pos", "diam", "box"))
    except InputError as exc:
        raise InputError(f"packing.source {path}: {exc}") from None
    if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 2:
        raise InputError(f"packing.source {path}: pos must have shape (N, 2) with N >= 2, got {pos.shape}")
    if diam.shape != (pos.shape[0],):
        raise InputError(f"packing.source {path}: diam must have shape ({pos.shape[0]},), got {diam.shape}")
    if lengths.shape != (2,):
        raise InputError(f"packing.source {path}: box must have shape (2,), got {lengths.shape}")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(diam)) and np.all(np.isfinite(lengths))):
        raise InputError(f"packing.source {path}: pos, diam or box contains NaN or inf")
    if np.any(diam <= 0) or np.any(lengths <= 0):
        raise InputError(f"packing.source {path}: diameters and box lengths must be positive")
    periodic = np.asarray(arrays.get("periodic", [True, True]))
    if periodic.shape != (2,) or not (periodic.dtype == bool or np.all(np.isin(periodic, (0, 1)))):
        raise InputError(f"packing.source {path}: periodic must be two booleans")
    return pos, diam, Box(lengths, periodic.astype(bool))


# ----------------------------------------------------------------------------
# geometry helpers (public: the tests apply them to the authors' own positions)
def y_offsets(pos: np.ndarray, box: Box, y0: float) -> np.ndarray:
    """``y - y0``, minimum image along a periodic y."""
    dy = np.asarray(pos, dtype=np.float64)[:, 1] - y0
    if box.periodic[1]:
        L = box.lengths[1]
        dy = dy - L * np.rint(dy / L)
    return dy


def wrap_far(pos: np.ndarray, box: Box) -> np.ndarray:
    """``pos`` with each periodic direction of ``box`` wrapped into ``[0, L)`` -- all the
    coordinates along it -- when any of them lies outside ``[-L, 2 L)``; otherwise as given.

    An initial configuration's positions are kept as the file gives them (e.g. the authors'
    ``[-L/2, L/2)``), but coordinates far outside the box leave the minimum-image differences
    without their last digits: at ``x ~ 1e9 L`` Newton stalls at max|F| ~ 1e-5.  The wrap
    itself is exact (``x - L floor(x / L)`` up to one rounding of the result).  A free
    direction is left as given: far from the origin it has the same limit (a free y at
    ``1e9 L`` stalls at max|F| ~ 3e-6, and the solver says that this is the forces' round-off).
    """
    pos = np.asarray(pos, dtype=np.float64)
    axes = [a for a in (0, 1) if box.periodic[a]
            and np.any((pos[:, a] < -box.lengths[a]) | (pos[:, a] >= 2.0 * box.lengths[a]))]
    return box.wrap(pos, axes=tuple(axes)) if axes else pos


def strip_mask(dy: np.ndarray, half_width: float) -> np.ndarray:
    """The disks of the strip ``|dy| <= h``."""
    return np.abs(dy) <= half_width


def edge_layers(dy: np.ndarray, half_width: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    """(top, bottom) masks of the tethered layers: ``h - w <= dy < h`` and ``-h < dy <= -h + w``."""
    top = (dy >= half_width - width) & (dy < half_width)
    bottom = (dy > -half_width) & (dy <= -half_width + width)
    return top, bottom & ~top


def active_band(dy: np.ndarray, half_width: float) -> np.ndarray:
    """The active disks ``|dy| <= active_half_width``."""
    return np.abs(dy) <= half_width


def masses(diam: np.ndarray) -> np.ndarray:
    """``(d_i / d_small)^2``: the program's masses (from the diameters given)."""
    return (diam / float(diam.min())) ** 2


# ----------------------------------------------------------------------------
def _first_relaxation(net: Network, method: str, ftol: float):
    """Relax ``net`` (no tethers); return (positions, info).  Centre of mass kept."""
    t0 = time.perf_counter()
    bare = Network(net.pos, net.diam, net.bonds, net.box)
    m = masses(net.diam)
    if method == "newton":
        from .solvers import relax

        res = relax(bare, method="newton", ftol=ftol)
    elif method == "authors-md":
        from .solvers.md import DampedMDSolver

        res = DampedMDSolver(ftol=ftol, dt=0.01, damping=0.5, masses=m, stop_rule="energy_change",
                             energy_rtol=1e-3, window=1000).minimize(bare)
    else:
        raise InputError(f"first relaxation must be one of {', '.join(FIRST_RELAXATIONS)}, got {method!r}")
    if method == "newton" and not res.converged:
        raise ConvergenceError(f"newton: the first relaxation of the source network did not converge "
                               f"(max|F| = {res.max_force:.3e} after {res.iterations} iterations; "
                               f"{res.message.split(' (')[0]})", res)
    u = res.network.pos - net.pos
    u -= (m @ u) / m.sum()  # momentum conservation: the mass-weighted centre does not move
    pos = net.pos + u
    disp = np.sqrt(np.einsum("ij,ij->i", u, u))
    info = {"method": method, "converged": bool(res.converged), "max_force": float(res.max_force),
            "iterations": int(res.iterations), "energy": float(res.energy),
            "max_displacement": float(disp.max()), "message": res.message,
            "seconds": time.perf_counter() - t0}
    return pos, info


def network_from_source(scene: dict, first_relaxation: str = "newton") -> tuple[Network, dict]:
    """The network of ``scene["packing"]["source"]``, with states and tethers; and info.

    Parameters
    ----------
    scene : dict
        A validated scene (:func:`agf_net.scene.load_scene`).
    first_relaxation : {"newton", "authors-md"}
        How the first relaxation (step 4 of the module notes) is done: exact
        Newton to ``run.ftol`` (default), or the authors' loose damped MD.

    Returns
    -------
    net : Network
        Periodic in x, free in y when a strip is cut; otherwise ``network.boundary``
        for an initial configuration and the file's own ``periodic`` for a network file;
        ``state`` set; ``tether_anchor``/``tether_k`` when tethers are requested
        (or present in a network file).  Positions: relaxed when a first
        relaxation ran, otherwise the (trimmed) source positions.
    info : dict
        Counts (``n_source``, ``n_disks``, ``n_bonds``, ``n_active``, ``n_tethered``, ...),
        the first relaxation's figures and the seconds of each stage.

    Raises
    ------
    InputError
        Missing or malformed source file, empty strip, empty active band or
        tether layers, tethers without a strip, impossible geometry.
    ConvergenceError
        The first (Newton) relaxation did not converge.
    """
    t0 = time.perf_counter()
    pk, nw, ac, rn = scene["packing"], scene["network"], scene["activity"], scene["run"]
    if first_relaxation not in FIRST_RELAXATIONS:
        raise InputError(f"first relaxation must be one of {', '.join(FIRST_RELAXATIONS)}, "
                         f"got {first_relaxation!r}")
    path = Path(pk["source"])
    arrays = _load_arrays(path)
    is_network = "bonds" in arrays
    if is_network:
        try:
            src = network_from_arrays(arrays)
        except (InputError, ValueError) as exc:
            raise InputError(f"packing.source {path}: {exc}") from None
        pos, diam, box = src.pos, src.diam, src.box
        # the file's own y: a periodic y is wrapped on reading, but the strip check and the
        # stripe's centre (below) are placed in the coordinates the file gives
        y_given = np.asarray(arrays["pos"], dtype=np.float64)[:, 1]
    else:
        pos, diam, box = _read_configuration(arrays, path)
        src = None
        y_given = pos[:, 1]
    n_source = pos.shape[0]
    t_load = time.perf_counter()

    # ---- strip
    strip = math.isfinite(pk["strip_center"])
    y0 = float(pk["strip_center"]) if strip else math.nan
    h = float(pk["strip_half_width"]) if strip else math.nan
    if strip and nw["boundary"] == "periodic-xy":
        raise InputError("a strip (packing.strip_center/strip_half_width) is free in y: "
                         "'network.boundary' must be periodic-x")
    if strip:
        if not box.periodic[0]:
            raise InputError(f"packing.source {path}: a strip needs a source periodic in x")
        if box.periodic[1] and h >= 0.5 * box.lengths[1]:
            raise InputError(f"'packing.strip_half_width' = {h:g} is not below half the source box "
                             f"height {0.5 * box.lengths[1]:g}")
        y = y_given
        span = max(float(box.lengths[1]), float(y.max() - y.min()))
        if abs(y0 - float(y.mean())) > 10.0 * span:  # far beyond, y - y0 (minimum image) loses its digits
            raise InputError(f"'packing.strip_center' = {y0:g} lies far outside the source's disks "
                             f"(y from {float(y.min()):g} to {float(y.max()):g})")
        dy = y_offsets(pos, box, y0)
        keep = np.flatnonzero(strip_mask(dy, h))
        if keep.size == 0:
            raise InputError(f"the strip |y - {y0:g}| <= {h:g} of {path} contains no disk")
        if keep.size < 2:
            raise InputError(f"the strip |y - {y0:g}| <= {h:g} of {path} contains only one disk")
        pos = np.column_stack([pos[keep, 0], y0 + dy[keep]])
        diam = diam[keep]
        new_box = Box(box.lengths, (True, False))
    else:
        keep = np.arange(n_source)
        if is_network:
            new_box = box
        else:
            new_box = Box(box.lengths, (True, True) if nw["boundary"] == "periodic-xy" else (True, False))

    if not is_network:  # (a network file was wrapped on reading)
        pos = wrap_far(pos, new_box)

    # ---- bonds
    ties = 0
    if is_network:
        remap = np.full(n_source, -1, np.int64)
        remap[keep] = np.arange(keep.size)
        b = remap[src.bonds]
        bonds = b[np.all(b >= 0, axis=1)]
    else:
        try:
            bonds = build_bonds(pos, diam, new_box, nw["bond_cutoff"])
        except InputError as exc:
            raise InputError(f"packing.source {path}: {exc}") from None
        if bonds.size:
            dr = new_box.minimum_image(pos[bonds[:, 1]] - pos[bonds[:, 0]])
            r = np.hypot(dr[:, 0], dr[:, 1])
            ties = int(np.sum(r == nw["bond_cutoff"] * 0.5 * (diam[bonds[:, 0]] + diam[bonds[:, 1]])))
    try:
        net = Network(pos, diam, bonds, new_box, meta={"source": str(path), "source_index": keep})
        if not is_network:  # a network file was checked by network_from_arrays already
            reject_coincident(net)
    except InputError as exc:
        raise InputError(f"packing.source {path}: {exc}") from None
    t_bonds = time.perf_counter()

    # ---- what is still to be decided
    file_state = is_network and src.state is not None
    file_tethers = is_network and src.tether_k is not None
    state = src.state[keep] if file_state else None
    anchor = src.tether_anchor[keep] if file_tethers else None
    k = src.tether_k[keep] if file_tethers else None
    if file_state and (math.isfinite(ac["active_half_width"]) or ac["active_by"] != "initial"):
        raise InputError(f"packing.source {path} has a 'state' array, which decides the active "
                         "disks: 'activity.active_half_width' / 'active_by' would have no effect")
    if file_tethers and nw["tether_width"] > 0:
        raise InputError(f"packing.source {path} has tethers of its own: 'network.tether_width' "
                         "would have no effect")
    want_tethers = nw["tether_width"] > 0 and not file_tethers
    if want_tethers and not strip:
        raise InputError("'network.tether_width' needs a strip (packing.strip_center and strip_half_width)")
    need_relaxed = want_tethers or (not file_state and ac["active_by"] == "relaxed")

    relax_info = None
    pos_relaxed = None
    if need_relaxed:
        pos_relaxed, relax_info = _first_relaxation(net, first_relaxation, rn["ftol"])
    t_relax = time.perf_counter()

    if strip:
        yc = y0
    else:
        yc = 0.5 * (float(y_given.min()) + float(y_given.max()))

    info = {"source": str(path), "source_kind": "network" if is_network else "initial configuration",
            "n_source": int(n_source), "strip": bool(strip), "n_disks": int(net.n),
            "n_bonds": int(net.n_bonds), "bond_ties": ties}

    # ---- active disks
    if state is None:
        band_pos = pos_relaxed if ac["active_by"] == "relaxed" else pos
        dy = y_offsets(band_pos, new_box, yc)
        if math.isfinite(ac["active_half_width"]):
            act = active_band(dy, ac["active_half_width"])
            what = f"|y - {yc:g}| <= {ac['active_half_width']:g}"
        else:
            lo, hi = ac["stripe"]
            if strip:
                base, span = -h, 2.0 * h
            else:
                base, span = float(dy.min()), float(dy.max() - dy.min())
            act = (dy > base + lo * span) & (dy < base + hi * span)
            what = f"the stripe {lo:g}..{hi:g} of the {'strip' if strip else 'disks'} height"
        if not np.any(act):
            raise InputError(f"no disk of {path} is in the active band ({what}, {ac['active_by']} positions)")
        state = np.where(act, ACTIVE, INACTIVE).astype(np.int8)
        info["state_from"] = f"scene ({ac['active_by']} positions)"
    else:
        info["state_from"] = "source file"
    info["n_active"] = int(np.sum(state == ACTIVE))

    # ---- tethers
    if want_tethers:
        dyr = y_offsets(pos_relaxed, new_box, y0)
        top, bottom = edge_layers(dyr, h, nw["tether_width"])
        teth = top | bottom
        if not np.any(teth):
            raise InputError(f"no disk lies in the tether layers (width {nw['tether_width']:g}) "
                             f"of the strip |y - {y0:g}| <= {h:g}")
        anchor = pos_relaxed.copy()
        k = np.where(teth, float(nw["tether_k"]), 0.0)
        info.update({"tethers_from": "scene", "n_tethered_top": int(top.sum()),
                     "n_tethered_bottom": int(bottom.sum()),
                     "n_beyond_edges": int(np.sum(np.abs(dyr) >= h))})
    elif file_tethers:
        info["tethers_from"] = "source file"
    info["n_tethered"] = int(np.sum(k > 0)) if k is not None else 0

    out_pos = pos_relaxed if pos_relaxed is not None else pos
    net = Network(out_pos, diam, bonds, new_box, state=state, tether_anchor=anchor, tether_k=k,
                  meta=net.meta)
    info["positions"] = "relaxed" if pos_relaxed is not None else "source"
    if relax_info is not None:
        info["first_relaxation"] = relax_info
    info.update({"seconds_load": t_load - t0, "seconds_strip_bonds": t_bonds - t_load,
                 "seconds_first_relaxation": t_relax - t_bonds,
                 "seconds_source": time.perf_counter() - t0})
    return net, info
