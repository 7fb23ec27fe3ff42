"""Publication figures of the active granular fluid model (paper, Figs. 3-5, 7-9, Movies 1-2).

Figures never compute physics: every function takes arrays or
:class:`~agf_net.network.Network` objects and, where relevant, particle stresses
computed elsewhere (e.g. by :func:`agf_net.mechanics.particle_stress`).

Only the object-oriented matplotlib API is used (``matplotlib.figure.Figure``
with an Agg canvas), so no pyplot state is created or leaks between calls and
no backend has to be selected globally.

Colour key (paper, Fig. 3 caption): active blue, inactive gray, constricted
brown.  Stress maps (Fig. 5) use a diverging map, blue compressive and red
tensile, with compressive values scaled by the maximal compressive stress and
tensile values by the maximal tensile stress.

Examples
--------
>>> from agf_net.figures import configuration_grid, beta_label, n_label
>>> fig = configuration_grid([(beta_label(1e4), [(n_label(25), net25), (n_label(50), net50)])],
...                          out="fig3.png")                                  # doctest: +SKIP
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import matplotlib
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.collections import EllipseCollection
from matplotlib.colors import Normalize, to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from .errors import InputError
from .network import ACTIVE, CONSTRICTED, INACTIVE, STATE_NAMES, Network

__all__ = [
    "STATE_COLORS", "STRESS_CMAP", "N_LINESTYLES",
    "beta_label", "n_label", "configuration_images", "stress_color_values",
    "draw_configuration", "configuration_grid", "stress_map", "sorted_stress",
    "population_extremes", "extremes_table", "stress_extremes", "animate_run",
]

#: Paper colour key (Fig. 3): active blue, inactive gray, constricted brown.
STATE_COLORS = {
    INACTIVE: "#b4b4b4",
    ACTIVE: "#3a6fc4",
    CONSTRICTED: "#8b4f1d",
}
#: Diverging colour map of the stress maps: blue compressive (< 0), red tensile (> 0).
STRESS_CMAP = "RdBu_r"
#: Colour of disks outside the stress-coloured band in a stress map.
OUTSIDE_BAND_COLOR = "#e6e6e6"
#: Line styles of Figs. 7/8 keyed by the number n of constricted disks.
N_LINESTYLES = {
    0: dict(color="tab:blue", linestyle=":"),
    25: dict(color="tab:green", linestyle="--"),
    50: dict(color="tab:purple", linestyle="-."),
    75: dict(color="tab:orange", linestyle=(0, (5, 1.5, 1.2, 1.5, 1.2, 1.5))),
    100: dict(color="tab:red", linestyle="-"),
}
_OTHER_STYLES = [dict(color=c, linestyle=ls)
                 for ls in ("-", "--") for c in ("black", "tab:brown", "tab:pink",
                                                 "tab:olive", "tab:cyan", "tab:gray")]
POPULATIONS = ("active", "constricted", "inactive")
_POP_STATE = {"active": ACTIVE, "constricted": CONSTRICTED, "inactive": INACTIVE}
_POP_LINESTYLE = {"active": "-", "constricted": "--", "inactive": ":"}
_TENSILE_COLOR, _COMPRESSIVE_COLOR = "tab:red", "tab:blue"
_MINUS = "\u2212"
_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


# ----------------------------------------------------------------------------
# small helpers
# ----------------------------------------------------------------------------
def _new_figure(figsize, **kw) -> Figure:
    fig = Figure(figsize=figsize, **kw)
    FigureCanvasAgg(fig)
    return fig


def _finish(fig: Figure, out, dpi=200) -> Figure:
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=dpi)
    return fig


def beta_label(beta: float) -> str:
    """Label of a stress-sensitivity row, e.g. ``"β = 10⁴"``, ``"β = −10"``, ``"β = 0"``.

    Parameters
    ----------
    beta : float

    Returns
    -------
    str
    """
    b = float(beta)
    if b == 0:
        return "β = 0"
    sign = _MINUS if b < 0 else ""
    a = abs(b)
    e = np.log10(a)
    if abs(e - round(e)) < 1e-9 and round(e) >= 2:
        body = "10" + str(int(round(e))).translate(_SUPERSCRIPT)
    else:
        body = f"{a:g}"
    return f"β = {sign}{body}"


def n_label(n: int) -> str:
    """Label of a column: ``"n = 25"`` (number of constricted disks)."""
    return f"n = {int(n)}"


def _as_state(net: Network, state) -> np.ndarray | None:
    st = net.state if state is None else state
    if st is None:
        return None
    st = np.asarray(st)
    if st.shape != (net.n,):
        raise InputError(f"state must have shape ({net.n},), got {st.shape}")
    if not np.all(np.isin(st, (INACTIVE, ACTIVE, CONSTRICTED))):
        raise InputError("state values must be 0 (inactive), 1 (active) or 2 (constricted)")
    return st.astype(np.int8)


def _as_stress(net: Network, stress) -> np.ndarray:
    s = np.asarray(stress, dtype=np.float64)
    if s.shape != (net.n,):
        raise InputError(f"stress must have shape ({net.n},), got {s.shape}")
    if not np.all(np.isfinite(s)):
        raise InputError("stress contains NaN or inf")
    return s


def configuration_images(net: Network):
    """Disk centres to draw, including periodic images at the box edges.

    Positions are wrapped into ``[0, L)`` along periodic directions; a disk whose
    circle crosses an edge of a periodic direction is repeated shifted by
    ``±L`` (and at a corner of a doubly periodic box, diagonally as well).

    Parameters
    ----------
    net : Network

    Returns
    -------
    centres : (K, 2) float64
        Centres of the drawn circles; the first ``N`` rows are the disks
        themselves in index order, the images follow.
    index : (K,) int64
        Disk index of each drawn circle.
    """
    pos = net.box.wrap(net.pos)
    r = 0.5 * net.diam
    L = net.box.lengths
    shifts = [(0,) if not p else (-1, 0, 1) for p in net.box.periodic]
    centres = [pos]
    index = [np.arange(net.n)]
    for sx in shifts[0]:
        for sy in shifts[1]:
            if sx == 0 and sy == 0:
                continue
            c = pos + np.array([sx, sy]) * L
            keep = np.ones(net.n, dtype=bool)
            for k, s in ((0, sx), (1, sy)):
                if s != 0:  # the image must reach into [0, L_k]
                    keep &= (c[:, k] + r > 0.0) & (c[:, k] - r < L[k])
            centres.append(c[keep])
            index.append(np.flatnonzero(keep))
    return np.concatenate(centres), np.concatenate(index).astype(np.int64)


def stress_color_values(stress, mask=None):
    """Scale stresses to ``[-1, 1]`` for the two-sided colour scale of Fig. 5.

    Compressive values (``sigma < 0``) are divided by the maximal compressive
    stress magnitude ``sigma_c^max = max(-sigma)`` and tensile values by the
    maximal tensile stress ``sigma_t^max = max(sigma)``, both taken over
    ``mask`` (all disks by default).

    Parameters
    ----------
    stress : (N,) float
    mask : (N,) bool, optional
        Disks defining the scales; values outside it are clipped to ``[-1, 1]``.

    Returns
    -------
    v : (N,) float64
        Scaled stress in ``[-1, 1]``.
    sigma_c_max, sigma_t_max : float
        The two scales (``>= 0``; 0 when that sign does not occur).
    """
    s = np.asarray(stress, dtype=np.float64)
    sel = s if mask is None else s[np.asarray(mask, dtype=bool)]
    smax_t = float(max(sel.max(initial=0.0), 0.0)) if sel.size else 0.0
    smax_c = float(max((-sel).max(initial=0.0), 0.0)) if sel.size else 0.0
    v = np.zeros_like(s)
    pos, neg = s > 0, s < 0
    if smax_t > 0:
        v[pos] = s[pos] / smax_t
    if smax_c > 0:
        v[neg] = s[neg] / smax_c
    return np.clip(v, -1.0, 1.0), smax_c, smax_t


def _band_mask(band, state, n):
    if band is None or band is False:
        return None
    if band is True or (isinstance(band, str) and band == "active"):
        if state is None:
            raise InputError("band=True needs disk states (the band is the active + constricted disks)")
        return state != INACTIVE
    m = np.asarray(band, dtype=bool)
    if m.shape != (n,):
        raise InputError(f"band mask must have shape ({n},), got {m.shape}")
    return m


def _extent(net: Network):
    """Axis limits: the box along periodic directions, the disks' extent along free ones."""
    L = net.box.lengths
    pos = net.box.wrap(net.pos)
    r = 0.5 * net.diam
    lim = []
    for k in range(2):
        if net.box.periodic[k]:
            lim.append((0.0, float(L[k])))
        else:
            pad = 0.02 * float(net.diam.max())
            lim.append((float((pos[:, k] - r).min()) - pad, float((pos[:, k] + r).max()) + pad))
    return lim


# ----------------------------------------------------------------------------
# 1. one configuration
# ----------------------------------------------------------------------------
def draw_configuration(ax, net: Network, state=None, stress=None, mode: str = "state",
                       band=False, edgecolor="0.2", linewidth: float = 0.25,
                       ticks: bool = False, out=None) -> Figure:
    """Draw the disks of a network to scale, with their periodic images.

    Parameters
    ----------
    ax : matplotlib.axes.Axes or None
        Axes to draw into; ``None`` creates a new figure with one axes.
    net : Network
    state : (N,) int, optional
        Disk states (0 inactive, 1 active, 2 constricted); default ``net.state``.
        Without states every disk is drawn in the inactive colour.
    stress : (N,) float, optional
        Particle stress (positive tensile); required for ``mode="stress"``.
    mode : {"state", "stress"}
        ``"state"``: paper colour key (active blue, inactive gray, constricted
        brown).  ``"stress"``: diverging map, blue compressive, red tensile,
        compressive values scaled by the maximal compressive stress and tensile
        ones by the maximal tensile stress (Fig. 5).
    band : bool or (N,) bool
        Stress mode only: colour by stress only the active band (``True``:
        disks with state 1 or 2, or a given mask) and draw the other disks in
        light gray; the two scales are then taken over the band.
    edgecolor, linewidth
        Disk outline.
    ticks : bool
        Keep axis ticks (default: a bare frame, as in the paper).
    out : path, optional
        Save the figure there.

    Returns
    -------
    matplotlib.figure.Figure
        The figure of ``ax``.  The disks are ``ax.collections[-1]`` (an
        :class:`~matplotlib.collections.EllipseCollection` in data units, one
        circle per disk followed by the periodic images; attribute
        ``disk_index`` gives the disk of each circle, and in stress mode
        ``stress_scales = (sigma_c_max, sigma_t_max)``).

    Raises
    ------
    ValueError
        Mismatched shapes, an unknown mode, or ``mode="stress"`` without stress.
    """
    if not isinstance(net, Network):
        raise InputError(f"net must be a Network, got {type(net).__name__}")
    if mode not in ("state", "stress"):
        raise InputError(f"mode must be 'state' or 'stress', got {mode!r}")
    st = _as_state(net, state)
    if ax is None:
        fig = _new_figure((5.0, 5.0 * _aspect(net)))
        ax = fig.add_axes([0.02, 0.02, 0.96, 0.96])
    centres, idx = configuration_images(net)

    scales = None
    if mode == "state":
        if st is None:
            st = np.full(net.n, INACTIVE, dtype=np.int8)
        palette = np.array([to_rgba(STATE_COLORS[k]) for k in (INACTIVE, ACTIVE, CONSTRICTED)])
        face = palette[st]
    else:
        if stress is None:
            raise InputError("mode='stress' needs the particle stress")
        s = _as_stress(net, stress)
        mask = _band_mask(band, st, net.n)
        v, smax_c, smax_t = stress_color_values(s, mask)
        face = matplotlib.colormaps[STRESS_CMAP](0.5 * (v + 1.0))
        if mask is not None:
            face[~mask] = to_rgba(OUTSIDE_BAND_COLOR)
        scales = (smax_c, smax_t)

    d = net.diam[idx]
    coll = EllipseCollection(d, d, np.zeros_like(d), units="xy", offsets=centres,
                             offset_transform=ax.transData, facecolors=face[idx],
                             edgecolors=edgecolor, linewidths=linewidth)
    coll.disk_index = idx
    coll.stress_scales = scales
    ax.add_collection(coll)
    (x0, x1), (y0, y1) = _extent(net)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    if not ticks:
        ax.set_xticks([])
        ax.set_yticks([])
    for sp in ax.spines.values():
        sp.set_linewidth(0.6)
    return _finish(ax.figure, out)


def _aspect(net: Network) -> float:
    (x0, x1), (y0, y1) = _extent(net)
    return (y1 - y0) / (x1 - x0)


def _set_common_view(ax, span):
    """Centre the current view in a window of size ``span = (wx, wy)``."""
    for k, (get, set_) in enumerate(((ax.get_xlim, ax.set_xlim), (ax.get_ylim, ax.set_ylim))):
        a, b = get()
        mid = 0.5 * (a + b)
        set_(mid - 0.5 * span[k], mid + 0.5 * span[k])


def _state_legend(fig, loc="lower center", ncol=3, **kw):
    handles = [Patch(facecolor=STATE_COLORS[k], edgecolor="0.2", linewidth=0.4, label=STATE_NAMES[k])
               for k in (ACTIVE, INACTIVE, CONSTRICTED)]
    fig.legend(handles=handles, loc=loc, ncol=ncol, frameon=False, **kw)


# ----------------------------------------------------------------------------
# 2. Figs. 3 / 4: grid of configurations
# ----------------------------------------------------------------------------
def _parse_rows(rows):
    items = list(rows.items()) if isinstance(rows, Mapping) else list(rows)
    parsed = []
    for item in items:
        try:
            row_label, cols = item
        except (TypeError, ValueError):
            raise InputError("rows must be a dict or a list of (row_label, [(col_label, net), ...])")
        cells = []
        for cell in cols:
            if not (isinstance(cell, (tuple, list)) and len(cell) == 2 and isinstance(cell[1], Network)):
                raise InputError(f"row {row_label!r}: each cell must be (col_label, Network)")
            cells.append((str(cell[0]), cell[1]))
        parsed.append((str(row_label), cells))
    if not parsed or not any(cells for _, cells in parsed):
        raise InputError("configuration_grid needs at least one network")
    return parsed


def configuration_grid(rows, out=None, panel_width: float = 2.2, legend: bool = True,
                       dpi: int = 200) -> Figure:
    """Grid of configurations in the state colour key (paper, Figs. 3 and 4).

    Parameters
    ----------
    rows : dict or list
        ``{row_label: [(col_label, net), ...]}`` or a list of
        ``(row_label, [(col_label, net), ...])``, e.g. rows ``beta_label(b)`` for
        b = 1e4, 10, 0, -10, -1e4 and columns ``n_label(n)`` for n = 25, 50, 100.
        Disk states are taken from each ``net.state``.  Column labels are shown
        above the first row, and inside a later panel whose label differs; rows may be ragged.
    out : path, optional
        Save the figure there.
    panel_width : float
        Width of one panel in inches.
    legend : bool
        Add the colour key below the grid.
    dpi : int
        Resolution of the saved file.

    Returns
    -------
    matplotlib.figure.Figure
    """
    parsed = _parse_rows(rows)
    nrow = len(parsed)
    ncol = max(len(c) for _, c in parsed)
    # one common view size, so that all panels have the same shape and scale
    ext = [_extent(net) for _, cells in parsed for _, net in cells]
    span = np.array([[x1 - x0, y1 - y0] for (x0, x1), (y0, y1) in ext]).max(axis=0)
    aspect = span[1] / span[0]
    ph = panel_width * aspect
    gap = 0.08
    legend_cols = 3 if ncol >= 2 else 1  # one panel is narrower than the three-entry legend
    left, top = 0.45, 0.3
    bottom = (0.35 if legend_cols == 3 else 0.75) if legend else 0.1
    W = left + ncol * panel_width + (ncol - 1) * gap + 0.08
    H = top + nrow * ph + (nrow - 1) * gap + bottom
    fig = _new_figure((W, H))
    axes = fig.subplots(nrow, ncol, squeeze=False,
                        gridspec_kw=dict(left=left / W, right=1 - 0.08 / W, top=1 - top / H,
                                         bottom=bottom / H, wspace=gap / panel_width,
                                         hspace=gap / ph))
    for r, (row_label, cells) in enumerate(parsed):
        for c in range(ncol):
            ax = axes[r, c]
            if c >= len(cells):
                ax.set_axis_off()
                continue
            col_label, net = cells[c]
            draw_configuration(ax, net, mode="state")
            _set_common_view(ax, span)
            above = parsed[0][1][c][0] if c < len(parsed[0][1]) else None
            if r == 0:
                ax.set_title(col_label, fontsize=11, pad=4)
            elif col_label != above:  # e.g. a panel's own count where a step constricted two disks
                ax.text(0.02, 0.98, col_label, transform=ax.transAxes, ha="left", va="top", fontsize=9,
                        bbox=dict(facecolor="white", alpha=0.85, edgecolor="none", pad=1.5))
            if c == 0:
                ax.set_ylabel(row_label, fontsize=11, labelpad=4)
    if legend:
        _state_legend(fig, ncol=legend_cols, fontsize=9, bbox_to_anchor=(0.5, 0.0))
    return _finish(fig, out, dpi)


# ----------------------------------------------------------------------------
# 3. Fig. 5: stress maps
# ----------------------------------------------------------------------------
def stress_map(nets_with_labels, out=None, band=True, crop: bool = True,
               panel_width: float = 6.0, dpi: int = 200) -> Figure:
    """Stress maps of networks (paper, Fig. 5), one panel per network, stacked.

    Parameters
    ----------
    nets_with_labels : list of (label, net, stress)
        E.g. ``[(beta_label(1e4), net_a, sigma_a), (beta_label(-1e4), net_b, sigma_b)]``
        at n = 100; ``stress`` is the (N,) particle stress (positive tensile).
    out : path, optional
        Save the figure there.
    band : bool
        Colour only the active band (disks with state 1 or 2) and take the two
        colour scales over it (the paper's caption takes them over the whole system; they
        differ where the largest stress of either sign lies outside the band); other disks
        are light gray.
        Needs ``net.state``; with ``band=False`` all disks are coloured.
    crop : bool
        With ``band``, restrict the view to the band's vertical extent.
    panel_width : float
        Panel width in inches.
    dpi : int

    Returns
    -------
    matplotlib.figure.Figure
        One colour bar explains the scales: the colour of a disk is
        ``sigma / sigma_t^max`` for tensile and ``sigma / sigma_c^max`` for
        compressive stress; each panel prints its own two scales.
    """
    items = list(nets_with_labels)
    if not items:
        raise InputError("stress_map needs at least one (label, net, stress)")
    for it in items:
        if not (isinstance(it, (tuple, list)) and len(it) == 3 and isinstance(it[1], Network)):
            raise InputError("each item must be (label, Network, stress)")
    ylims = []
    for _, net, _s in items:
        (y0, y1) = _extent(net)[1]
        if band and crop and net.state is not None:
            m = net.state != INACTIVE
            if m.any():
                y = net.box.wrap(net.pos)[:, 1]
                r = 0.5 * net.diam
                y0, y1 = float((y[m] - r[m]).min()), float((y[m] + r[m]).max())
        ylims.append((y0, y1))
    Lx = items[0][1].box.lengths[0]
    heights = [(b - a) / Lx * panel_width for a, b in ylims]
    top, bottom, gap, label_h, cbar = 0.1, 0.75, 0.1, 0.28, 0.14
    H = top + sum(heights) + len(items) * label_h + (len(items) - 1) * gap + bottom
    W = panel_width + 0.3
    fig = _new_figure((W, H))
    y = H - top
    axes = []
    for (label, net, s), h, (y0, y1) in zip(items, heights, ylims):
        y -= label_h + h
        ax = fig.add_axes([0.15 / W, y / H, panel_width / W, h / H])
        draw_configuration(ax, net, stress=s, mode="stress", band=band)
        ax.set_ylim(y0, y1)
        smax_c, smax_t = ax.collections[-1].stress_scales
        ax.set_title(label, loc="left", fontsize=11, pad=3)
        ax.set_title(f"σ$_c^{{max}}$ = {smax_c:.3g},  σ$_t^{{max}}$ = {smax_t:.3g}",
                     loc="right", fontsize=8.5, pad=3)
        axes.append(ax)
        y -= gap
    cax = fig.add_axes([0.15 / W + 0.15 * panel_width / W, 0.42 / H, 0.7 * panel_width / W, cbar / H])
    sm = ScalarMappable(norm=Normalize(-1.0, 1.0), cmap=STRESS_CMAP)
    cb = fig.colorbar(sm, cax=cax, orientation="horizontal")
    cb.set_ticks([-1, -0.5, 0, 0.5, 1])
    cb.set_ticklabels([f"{_MINUS}σ$_c^{{max}}$", f"{_MINUS}σ$_c^{{max}}$/2", "0",
                       "σ$_t^{max}$/2", "σ$_t^{max}$"])
    cb.ax.tick_params(labelsize=8.5)
    cb.set_label("particle stress: σ/σ$_c^{max}$ where σ < 0 (compressive),  "
                 "σ/σ$_t^{max}$ where σ > 0 (tensile)", fontsize=8.5)
    return _finish(fig, out, dpi)


# ----------------------------------------------------------------------------
# 4. Figs. 7 / 8: sorted stress per population
# ----------------------------------------------------------------------------
def _parse_series(series):
    parsed = []
    for item in series:
        if not (isinstance(item, (tuple, list)) and len(item) == 3):
            raise InputError("series items must be (n, stress (N,), state (N,))")
        n, s, st = item
        s = np.asarray(s, dtype=np.float64)
        st = np.asarray(st)
        if s.ndim != 1 or st.shape != s.shape:
            raise InputError(f"n={n}: stress {s.shape} and state {st.shape} must be equal 1-D shapes")
        if not np.all(np.isin(st, (INACTIVE, ACTIVE, CONSTRICTED))):
            raise InputError(f"n={n}: state values must be 0, 1 or 2")
        parsed.append((int(n), s, st.astype(np.int8)))
    if not parsed:
        raise InputError("series is empty")
    return parsed


def _n_style(n, k_other):
    if n in N_LINESTYLES:
        return dict(N_LINESTYLES[n]), k_other
    return dict(_OTHER_STYLES[k_other % len(_OTHER_STYLES)]), k_other + 1


def sorted_stress(series, pressure: bool = False, out=None, dpi: int = 200, title: str | None = None) -> Figure:
    """Sorted particle stress of each population vs rank (paper, Figs. 7 and 8).

    Parameters
    ----------
    series : list of (n, stress, state)
        For each number ``n`` of constricted disks (e.g. 0, 25, 50, 75, 100) the
        (N,) particle stress and the (N,) states.
    pressure : bool
        Plot the particle pressure ``p = -sigma`` instead (Fig. 8).
    out : path, optional
    dpi : int

    Returns
    -------
    matplotlib.figure.Figure
        Three panels, (a) active, (b) constricted, (c) inactive; in each the
        population's values sorted ascending vs particle index.  Line styles
        follow the captions: n=0 blue dotted, 25 green dashed, 50 purple
        dash-dot, 75 orange dash-dot-dot, 100 red solid; other n get a default
        cycle.  Empty populations are skipped.
    """
    parsed = _parse_series(series)
    fig = _new_figure((10.5, 3.9))
    axes = fig.subplots(1, 3, gridspec_kw=dict(left=0.07, right=0.985, bottom=0.27,
                                                top=0.83 if title else 0.9, wspace=0.3))
    if title:
        fig.suptitle(title, fontsize=12)
    k_other = 0
    styles = []
    for n, _, _ in parsed:
        st, k_other = _n_style(n, k_other)
        styles.append(st)
    for ax, pop, letter in zip(axes, POPULATIONS, "abc"):
        code = _POP_STATE[pop]
        for (n, s, st), style in zip(parsed, styles):
            vals = s[st == code]
            if vals.size == 0:
                continue
            vals = np.sort(-vals if pressure else vals)
            ax.plot(np.arange(1, vals.size + 1), vals, lw=1.4, label=n_label(n), **style)
        ax.axhline(0.0, color="0.6", lw=0.5, zorder=0)
        ax.set_title(f"({letter}) {pop}", fontsize=11)
        ax.set_xlabel("particle index (sorted)")
        ax.set_xlim(left=0)
        ax.tick_params(labelsize=9)
    for ax in axes:  # each panel has its own range, so each gets its label
        ax.set_ylabel(f"particle pressure p = {_MINUS}σ" if pressure else "particle stress σ", fontsize=9)
    handles = [Line2D([], [], lw=1.4, label=n_label(n), **st) for (n, _, _), st in zip(parsed, styles)]
    fig.legend(handles=handles, fontsize=9, frameon=False, loc="lower center", ncol=len(handles),
               handlelength=3.2, bbox_to_anchor=(0.5, 0.0))  # below the panels, off the curves
    return _finish(fig, out, dpi)


# ----------------------------------------------------------------------------
# 5. Fig. 9: extremes vs n
# ----------------------------------------------------------------------------
def population_extremes(stress, state) -> dict:
    """Minimal and maximal stress of each population for one configuration.

    Parameters
    ----------
    stress : (N,) float
    state : (N,) int

    Returns
    -------
    dict
        ``{"active": (min, max), "constricted": (min, max), "inactive": (min, max)}``;
        NaN for an empty population.
    """
    s = np.asarray(stress, dtype=np.float64)
    st = np.asarray(state)
    if s.ndim != 1 or st.shape != s.shape:
        raise InputError(f"stress {s.shape} and state {st.shape} must be equal 1-D shapes")
    out = {}
    for pop in POPULATIONS:
        v = s[st == _POP_STATE[pop]]
        out[pop] = (float(v.min()), float(v.max())) if v.size else (np.nan, np.nan)
    return out


def extremes_table(series):
    """Stack :func:`population_extremes` over a run.

    Parameters
    ----------
    series : list of (n, stress, state)

    Returns
    -------
    n_values : (K,) int64
    table : dict
        ``population -> (min (K,), max (K,))``, the input of :func:`stress_extremes`.
    """
    parsed = _parse_series(series)
    n_values = np.array([n for n, _, _ in parsed], dtype=np.int64)
    rows = [population_extremes(s, st) for _, s, st in parsed]
    table = {pop: (np.array([r[pop][0] for r in rows]), np.array([r[pop][1] for r in rows]))
             for pop in POPULATIONS}
    return n_values, table


def _pop_name(key):
    if isinstance(key, str) and key in _POP_STATE:
        return key
    if isinstance(key, (int, np.integer)) and int(key) in (INACTIVE, ACTIVE, CONSTRICTED):
        return STATE_NAMES[int(key)]
    raise InputError(f"unknown population {key!r}; use 'active', 'constricted', 'inactive' (or 1, 2, 0)")


def stress_extremes(n_values, table, pressure: bool = False, out=None, ax=None,
                    dpi: int = 200) -> Figure:
    """Minimal and maximal stress of each population vs n (paper, Fig. 9).

    Parameters
    ----------
    n_values : (K,) array
        Numbers of constricted disks.
    table : dict
        ``population -> (min (K,), max (K,))`` of the *stress* sigma, populations
        ``"active"``, ``"constricted"``, ``"inactive"`` (or states 1, 2, 0); see
        :func:`population_extremes` / :func:`extremes_table`.  NaN entries
        (empty population) leave gaps.
    pressure : bool
        Plot ``p_max = -sigma_min`` and ``p_min = -sigma_max`` (Fig. 9b).
    out : path, optional
    ax : Axes, optional
        Draw into this axes (e.g. to compose panels a and b); default a new figure.
    dpi : int

    Returns
    -------
    matplotlib.figure.Figure
        Thick lines the maximum, thin lines the minimum; solid active, dashed
        constricted, dotted inactive; red the tensile end (sigma_max, p_min),
        blue the compressive end (sigma_min, p_max).
    """
    n = np.asarray(n_values, dtype=np.float64)
    if n.ndim != 1 or n.size == 0:
        raise InputError(f"n_values must be a non-empty 1-D array, got shape {n.shape}")
    if not isinstance(table, Mapping) or not table:
        raise InputError("table must be a non-empty dict population -> (min, max)")
    data = {}
    for key, mm in table.items():
        pop = _pop_name(key)
        try:
            lo, hi = mm
        except (TypeError, ValueError):
            raise InputError(f"table[{key!r}] must be (min array, max array)")
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        if lo.shape != n.shape or hi.shape != n.shape:
            raise InputError(f"table[{key!r}]: min {lo.shape} and max {hi.shape} must match n_values {n.shape}")
        data[pop] = (lo, hi)
    if ax is None:
        fig = _new_figure((5.0, 4.6))
        ax = fig.add_axes([0.15, 0.3, 0.82, 0.66])
    fig = ax.figure
    thick, thin = 2.4, 1.0
    for pop in POPULATIONS:
        if pop not in data:
            continue
        lo, hi = data[pop]
        ls = _POP_LINESTYLE[pop]
        if pressure:  # p_max = -sigma_min (compressive end), p_min = -sigma_max (tensile end)
            ax.plot(n, -lo, color=_COMPRESSIVE_COLOR, lw=thick, ls=ls)
            ax.plot(n, -hi, color=_TENSILE_COLOR, lw=thin, ls=ls)
        else:
            ax.plot(n, hi, color=_TENSILE_COLOR, lw=thick, ls=ls)
            ax.plot(n, lo, color=_COMPRESSIVE_COLOR, lw=thin, ls=ls)
    ax.axhline(0.0, color="0.6", lw=0.5, zorder=0)
    ax.set_xlabel("number of constricted particles n")
    if pressure:
        ax.set_ylabel(f"p$_{{max}}$ (thick), p$_{{min}}$ (thin),  p = {_MINUS}σ")
    else:
        ax.set_ylabel("σ$_{max}$ (thick), σ$_{min}$ (thin)")
    handles = [Line2D([], [], color="0.2", ls=_POP_LINESTYLE[p], lw=1.4, label=p)
               for p in POPULATIONS if p in data]
    handles += [Line2D([], [], color="0.2", lw=thick, label="max"),
                Line2D([], [], color="0.2", lw=thin, label="min"),
                Line2D([], [], color=_TENSILE_COLOR, lw=1.6, label="tensile end"),
                Line2D([], [], color=_COMPRESSIVE_COLOR, lw=1.6, label="compressive end")]
    # below the axes (under the x label), where it cannot cover a curve
    wide = ax.get_position().width * fig.get_size_inches()[0] >= 4.5  # inches: 4 columns fit
    ax.legend(handles=handles, fontsize=7.5, frameon=False, ncol=4 if wide else 2, loc="upper center",
              bbox_to_anchor=(0.5, -0.16), handlelength=2.6)
    ax.tick_params(labelsize=9)
    return _finish(fig, out, dpi)


# ----------------------------------------------------------------------------
# 6. Movies 1 / 2
# ----------------------------------------------------------------------------
def animate_run(frames: Sequence, out, fps: int = 10, mode: str = "state", band=True,
                dpi: int = 80, max_frames: int = 200, width: float = 5.0) -> Figure:
    """Animated GIF of a constriction run (paper, Movies 1 and 2).

    Parameters
    ----------
    frames : sequence of (net, stress) or (net, stress, title)
        One entry per saved configuration; ``stress`` may be None in state mode.
        The default title is ``"n = <number of constricted disks>"`` when the
        network has states.
    out : path
        Output ``.gif``.
    fps : int
        Frames per second.
    mode : {"state", "stress"}
        Colouring, as in :func:`draw_configuration` (stress mode: per-frame
        scales, band only if ``band``).
    band : bool
        Stress mode: colour only the active band.
    dpi : int
        Resolution (default 80 keeps the file modest).
    max_frames : int
        Longer runs are subsampled evenly (first and last frames kept).
    width : float
        Figure width in inches.

    Returns
    -------
    matplotlib.figure.Figure
        The figure showing the last frame.
    """
    frames = list(frames)
    if not frames:
        raise InputError("animate_run needs at least one frame")
    if mode not in ("state", "stress"):
        raise InputError(f"mode must be 'state' or 'stress', got {mode!r}")
    parsed = []
    for f in frames:
        if not (isinstance(f, (tuple, list)) and len(f) in (2, 3) and isinstance(f[0], Network)):
            raise InputError("each frame must be (net, stress) or (net, stress, title)")
        net, s = f[0], f[1]
        if mode == "stress" and s is None:
            raise InputError("mode='stress' needs a stress in every frame")
        if s is not None:
            _as_stress(net, s)
        title = f[2] if len(f) == 3 else (
            n_label(int(np.sum(net.state == CONSTRICTED))) if net.state is not None else "")
        parsed.append((net, s, title))
    if len(parsed) > max_frames:
        keep = np.unique(np.linspace(0, len(parsed) - 1, max_frames).round().astype(int))
        parsed = [parsed[i] for i in keep]
    # fixed limits over the run, so the picture does not jump
    lims = np.array([_extent(net) for net, _, _ in parsed])  # (F, 2, 2)
    xlim = (lims[:, 0, 0].min(), lims[:, 0, 1].max())
    ylim = (lims[:, 1, 0].min(), lims[:, 1, 1].max())
    aspect = (ylim[1] - ylim[0]) / (xlim[1] - xlim[0])
    title_h, cbar_h = 0.3, (0.45 if mode == "stress" else 0.0)
    H = width * aspect + title_h + cbar_h + 0.05
    fig = _new_figure((width, H))
    ax = fig.add_axes([0.01, (cbar_h + 0.02) / H, 0.98, width * aspect / H])
    if mode == "stress":
        cax = fig.add_axes([0.2, 0.22 / H, 0.6, 0.1 / H])
        sm = ScalarMappable(norm=Normalize(-1.0, 1.0), cmap=STRESS_CMAP)
        cb = fig.colorbar(sm, cax=cax, orientation="horizontal")
        cb.set_ticks([-1, 0, 1])
        cb.set_ticklabels([f"{_MINUS}σ$_c^{{max}}$", "0", "σ$_t^{max}$"])
        cb.ax.tick_params(labelsize=7)
    # each frame rendered once on the Agg canvas and quantised (fast octree, no dither) to its
    # own palette; matplotlib's PillowWriter re-saves every frame and quantises them all at the end
    from PIL import Image

    fig.set_dpi(dpi)
    images = []
    for net, s, title in parsed:
        ax.clear()
        use_band = bool(band) and mode == "stress" and net.state is not None
        draw_configuration(ax, net, stress=s, mode=mode, band=use_band)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_title(title, fontsize=10, pad=3)
        fig.canvas.draw()
        rgba = Image.frombuffer("RGBA", fig.canvas.get_width_height(), fig.canvas.buffer_rgba(),
                                "raw", "RGBA", 0, 1)
        images.append(rgba.convert("RGB").quantize(colors=128, method=Image.Quantize.FASTOCTREE,
                                                   dither=Image.Dither.NONE))
    images[0].save(str(out), save_all=True, append_images=images[1:], duration=int(round(1000 / fps)),
                   loop=0)
    return fig
