"""``agf-net analyze PATH``: graph analytics of a run directory or of one network file.

PATH is either

* a network file (``.npz``) with ``state``: prints a short summary and, as the
  last stdout line, one JSON object with ``n_constricted``, ``n_components``,
  ``largest``, ``percolates``, ``mean_constricted_neighbors`` (and more keys);
  nothing is written;
* a run directory (``snapshots/nNNN.npz`` and ``events.csv``): prints one
  table row per snapshot, writes ``analysis.json`` (atomically) and
  ``figures/analysis.png`` into the run directory, and ends stdout with the
  headline keys of the final snapshot plus ``n_star`` (percolation onset, None
  if never reached) and ``snapshots`` (number of snapshots analysed).

The onset ``n*`` is found at event resolution: the constriction sequence of
``events.csv`` is replayed with an incremental union-find with image offsets
(:func:`agf_net.analysis.percolation_onset`) on the bonds and bond image shifts
of the base snapshot (``n000.npz``, else the snapshot with the fewest
constricted disks), from the base's state with the disks of the events up to
its n made active again (a source's own constricted disks stay constricted).
Bonds never change during a run; the image shifts of
later equilibria differ from the base ones only by disks that crossed the
periodic boundary, which does not change the winding of any cycle, so the
replay is exact although positions move between events.

Bad input (missing path, file without ``state``, malformed file or events
table, snapshots with different bonds) raises :class:`InputError` before
anything is written; the CLI maps it to exit code 2.
"""
from __future__ import annotations

import csv
import json
import os
import re
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from .cli import EXIT_OK, extra_command, print_json
from .errors import InputError
from .io import atomic_write_all, load_network, read_events
from .network import ACTIVE, CONSTRICTED

HEADLINE = ("n_constricted", "n_components", "largest", "percolates", "mean_constricted_neighbors")
SNAPSHOT_RE = re.compile(r"^n(\d{3,})\.npz$")


# ----------------------------------------------------------------------------
def add_analyze_parser(subparsers):
    """Add the ``analyze PATH`` sub-command to an argparse ``subparsers`` object."""
    a = subparsers.add_parser(
        "analyze", help="graph analytics (chains, clusters, percolation) of a run directory "
                        "or of one network file with state")
    a.add_argument("path", metavar="PATH", help="run directory (writes analysis.json and "
                   "figures/analysis.png into it) or network file (.npz) with state (writes nothing)")
    a.add_argument("--no-figure", action="store_true",
                   help="run directory: do not draw figures/analysis.png")
    a.set_defaults(func=cmd_analyze)
    return a


@extra_command("analyze")
def register(sub):
    return add_analyze_parser(sub)


# ----------------------------------------------------------------------------
def _fmt(v, spec):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return format(v, spec)


TABLE = (("file", "file", "<9", "s"), ("n", "n_constricted", ">4", "d"),
         ("comps", "n_components", ">5", "d"), ("largest", "largest", ">7", "d"),
         ("perc", "percolates", ">4", ""), ("<z_c>", "mean_constricted_neighbors", ">6", ".3f"),
         ("f0", "frac_neighbors_0", ">5", ".2f"), ("f1", "frac_neighbors_1", ">5", ".2f"),
         ("f2", "frac_neighbors_2", ">5", ".2f"), ("f3+", "frac_neighbors_3plus", ">5", ".2f"),
         ("cyc", "mean_cyclomatic", ">6", ".2f"), ("cos2th", "bond_order_cos2", ">7", ".3f"),
         ("asph", "mean_asphericity", ">6", ".3f"), ("axcos2", "mean_axis_cos2", ">7", ".3f"),
         ("lin", "mean_linearity", ">5", ".2f"))


TABLE_KEY = ("columns: n constricted disks; comps components; largest the largest one's size; perc percolates along x; "
             "<z_c> mean constricted neighbours; f0..f3+ fractions with 0, 1, 2, >= 3 of them; cyc mean "
             "cyclomatic number; cos2th <cos 2 theta> of constricted bonds to x; asph, axcos2, lin mean "
             "asphericity, cos 2 (principal axis to x) and hop diameter / (size - 1) of the components of "
             ">= 3 disks that do not wrap the box (-: none); analysis.json has every value")


def _table_line(row: dict) -> str:
    cells = []
    for _, key, align, spec in TABLE:
        cells.append(format(_fmt(row.get(key), spec), align))
    return " ".join(cells)


def _table_header() -> str:
    return " ".join(format(title, align) for title, _, align, _ in TABLE)


# ----------------------------------------------------------------------------
def _load(path):
    """:func:`load_network`, with any stray ValueError/TypeError of a malformed file as InputError."""
    try:
        return load_network(path)
    except InputError:
        raise
    except (ValueError, TypeError, KeyError) as exc:
        raise InputError(f"{path}: malformed network file ({exc})") from None


def analyze_network_file(path) -> dict:
    """Metrics of one network file with ``state`` (see :func:`snapshot_metrics`)."""
    from .analysis import snapshot_metrics

    net = _load(path)
    if net.state is None:
        raise InputError(f"{path}: no 'state' array: the constricted disks are unknown")
    return snapshot_metrics(net, include_components=True)


def _snapshot_files(run: Path) -> list[Path]:
    sdir = run / "snapshots"
    files = sorted(p for p in sdir.iterdir() if SNAPSHOT_RE.match(p.name)) if sdir.is_dir() else []
    if not files:
        runs = sorted(p.name for p in run.glob("beta_*") if (p / "snapshots").is_dir()) if run.is_dir() else []
        hint = f": analyze its run directories ({', '.join(runs)}) one by one" if runs else ""
        raise InputError(f"{run}: not a run directory (no snapshots/nNNN.npz){hint}")
    return files


def analyze_run(run) -> dict:
    """Analyse a run directory; returns the ``analysis.json`` content (nothing is written).

    Raises
    ------
    InputError
        Not a run directory, a snapshot that is malformed, lacks ``state`` or
        has other bonds than the base snapshot, or a malformed ``events.csv``.
    """
    from .analysis import constricted_graph, percolation_onset, snapshot_metrics

    run = Path(run)
    files = _snapshot_files(run)
    nets = []
    for f in files:
        net = _load(f)
        if net.state is None:
            raise InputError(f"{f}: no 'state' array: the constricted disks are unknown")
        nets.append(net)
    counts = [int(np.count_nonzero(net.state == CONSTRICTED)) for net in nets]
    order = sorted(range(len(files)), key=lambda k: (counts[k], files[k].name))
    files = [files[k] for k in order]
    nets = [nets[k] for k in order]
    counts = [counts[k] for k in order]

    names = [f.name for f in files]
    b = names.index("n000.npz") if "n000.npz" in names else 0
    base = nets[b]
    for f, net in zip(files, nets):
        if net.n != base.n or not np.array_equal(net.bonds, base.bonds):
            raise InputError(f"{f}: its bonds differ from those of {files[b].name} "
                             f"(snapshots of one run share their bonds)")
    events = read_events(run / "events.csv")

    warnings = []
    base_set = set(np.flatnonzero(base.state == CONSTRICTED).tolist())
    n0 = len(base_set)
    pre = [p for p, na in zip(events["particle"], events["n"]) if na <= n0]
    pre_set = set(pre)
    # the events with n <= n0 are the base's constricted disks, or some of them (a run from a
    # source with constricted disks writes no snapshot of its initial state)
    # ... and the rest of the base's are the source's: as many as the events' first step starts from
    first_n = events["n"][0] if len(events["n"]) else n0
    n_start = first_n - sum(1 for na in events["n"] if na == first_n) if len(events["n"]) else n0
    events_reach_back = (pre_set <= base_set and len(pre) == len(pre_set)
                         and len(base_set) - len(pre_set) == n_start)
    if not events_reach_back:
        warnings.append(f"events with n <= {n0} do not match the constricted disks of "
                        f"{files[b].name}")
    later = [k for k, na in enumerate(events["n"]) if na > n0]
    start = base
    if pre and events_reach_back:
        # replay from the state before the first event (the base minus the disks of the events
        # up to its n), so that n* is exact, not the base's n
        undo = np.zeros(base.n, dtype=bool)
        undo[list(pre_set)] = True
        start = replace(base, state=np.where(undo, ACTIVE, base.state).astype(np.int8))
        later = list(range(len(events["n"])))
    try:
        onset = percolation_onset(start, [events["particle"][k] for k in later],
                                  [events["n"][k] for k in later], images=base.bond_images())
    except InputError as exc:
        raise InputError(f"{run / 'events.csv'}: {exc}") from None
    n_star = onset["n_star"]
    n_star_step = None
    if onset["event_index"] is not None:
        n_star_step = events["step"][later[onset["event_index"]]]

    ev_particles, ev_n = events["particle"], events["n"]
    snaps = []
    for f, net, c in zip(files, nets, counts):
        g = constricted_graph(net)
        m = snapshot_metrics(net, include_components=True, g=g)
        snaps.append({"file": f.name, **m})
        cset = set(np.flatnonzero(net.state == CONSTRICTED).tolist())
        expect = base_set | {p for p, na in zip(ev_particles, ev_n) if na <= c}
        if cset != expect:
            warnings.append(f"{f.name}: its constricted disks differ from the events up to n = {c}")
        elif m["percolates"] != (n_star is not None and c >= n_star):
            warnings.append(f"{f.name}: percolates = {m['percolates']} disagrees with the "
                            f"event onset n* = {n_star}")
    final = snaps[-1]
    return {
        "run_dir": str(run),
        "n_star": n_star,
        "n_star_step": n_star_step,
        "n_star_y": onset["n_star_y"],
        "onset_method": (f"replay of events.csv by union-find with image offsets on the bonds and "
                         f"bond image shifts of snapshots/{files[b].name}"),
        "base_snapshot": files[b].name,
        "n_events": len(events["n"]),
        "events": {"n": onset["n"], "largest": onset["largest"],
                   "n_components": onset["n_components"], "percolates": onset["percolates"]},
        "snapshots": snaps,
        "final": {k: final[k] for k in HEADLINE} | {"file": final["file"]},
        "warnings": warnings,
    }


def analysis_figure(result: dict):
    """Metrics of ``analyze_run`` against n: a matplotlib Figure (Agg, no pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    snaps = result["snapshots"]
    n = [s["n_constricted"] for s in snaps]

    def col(key):
        return [np.nan if s[key] is None else s[key] for s in snaps]

    fig = Figure(figsize=(10, 7.5))     # fixed margins: constrained layout doubles the cost
    FigureCanvasAgg(fig)
    ax = fig.subplots(2, 2)
    fig.subplots_adjust(left=0.07, right=0.985, bottom=0.07, top=0.91, wspace=0.3, hspace=0.28)
    ev = result["events"]
    a = ax[0, 0]
    if ev["n"]:
        a.step(ev["n"], ev["largest"], where="post", color="0.6", label="largest (events)")
    a.plot(n, col("largest"), "o-", label="largest")
    a.plot(n, col("n_components"), "s-", label="components")
    if result["n_star"] is not None:
        a.axvline(result["n_star"], color="k", ls="--", lw=1, label=f"n* = {result['n_star']}")
    a.set_ylabel("disks / count")
    a.set_xlabel("n (constricted)")
    a.legend(fontsize=8)
    a.set_title("components and percolation")
    a = ax[0, 1]
    for key, lab in (("frac_neighbors_0", "0"), ("frac_neighbors_1", "1"),
                     ("frac_neighbors_2", "2"), ("frac_neighbors_3plus", "3+")):
        a.plot(n, col(key), "o-", label=f"{lab} constricted nbrs")
    a.set_ylabel("fraction of constricted disks")
    a.set_xlabel("n (constricted)")
    a.set_ylim(0, 1)
    a.legend(fontsize=8)
    a.set_title("constricted neighbours")
    a = ax[1, 0]
    a.plot(n, col("mean_constricted_neighbors"), "o-", label="<z_c> constricted nbrs")
    a.plot(n, col("mean_linearity"), "^-", color="C2", label="<diam / (V - 1)> (V >= 3)")
    a.set_xlabel("n (constricted)")
    a.set_ylabel("neighbours per disk; linearity per component")
    b = a.twinx()
    b.plot(n, col("mean_cyclomatic"), "s--", color="C1", label="<E - V + 1> (right)")
    b.set_ylabel("cyclomatic number per component")
    h1, l1 = a.get_legend_handles_labels()
    h2, l2 = b.get_legend_handles_labels()
    a.legend(h1 + h2, l1 + l2, fontsize=8, loc="upper left")
    a.set_title("connectivity")
    a = ax[1, 1]
    a.plot(n, col("bond_order_cos2"), "o-", label="<cos 2 theta> cc bonds")
    a.plot(n, col("mean_asphericity"), "s-", label="<asphericity> (V >= 3)")
    a.plot(n, col("mean_axis_cos2"), "^-", label="<cos 2 phi> axes (V >= 3)")
    a.axhline(0, color="0.7", lw=0.8)
    a.set_ylim(-1, 1)
    a.set_xlabel("n (constricted)")
    a.legend(fontsize=8)
    a.set_title("orientation (all c-c bonds); shapes (non-wrapping components)", fontsize=9)
    fig.suptitle(Path(result["run_dir"]).name)
    return fig


def _json_writer(obj):
    text = json.dumps(obj, indent=1, allow_nan=False)

    def write(tmp):
        with open(tmp, "w") as fh:
            fh.write(text + "\n")

    return write


def cmd_analyze(args) -> int:
    path = Path(args.path)
    if not path.exists():
        raise InputError(f"{path}: no such file or directory")
    if path.is_dir():
        for target, what in ((path / "analysis.json", "a file"), (path / "figures", "a directory")):
            if target.exists() and (target.is_dir() if what == "a file" else not target.is_dir()):
                raise InputError(f"{target} exists and is not {what}: cannot write the analysis")
        if not os.access(path, os.W_OK | os.X_OK):
            raise InputError(f"{path}: the run directory is not writable (analysis.json goes there)")
        res = analyze_run(path)
        print(_table_header())
        for s in res["snapshots"]:
            print(_table_line(s))
        n_star = res["n_star"]
        print(f"percolation onset n* = {n_star if n_star is not None else 'not reached'} "
              f"({res['n_events']} events, replayed on {res['base_snapshot']})")
        print(TABLE_KEY)
        for w in res["warnings"]:
            print(f"agf-net: warning: {w}", file=sys.stderr)
        outputs = [(path / "analysis.json", _json_writer(res), ".json")]
        if not args.no_figure:
            fig = analysis_figure(res)
            outputs.append((path / "figures" / "analysis.png",
                            lambda tmp: fig.savefig(tmp, format="png", dpi=110), ".png"))
        atomic_write_all(outputs)  # both or neither
        final = res["snapshots"][-1]
        out = {k: final[k] for k in HEADLINE}
        out.update(n_star=n_star, snapshots=len(res["snapshots"]), n_star_y=res["n_star_y"],
                   final_snapshot=final["file"], branch_fraction=final["branch_fraction"],
                   bond_order_cos2=final["bond_order_cos2"], warnings=len(res["warnings"]))
        print_json(out)
        return EXIT_OK
    m = analyze_network_file(path)
    print(f"{path.name}: {m['n_constricted']} constricted of {m['n_disks']} disks, "
          f"{m['n_cc_bonds']} constricted-constricted bonds, {m['n_components']} components "
          f"(largest {m['largest']}), percolates along x: {'yes' if m['percolates'] else 'no'}")
    out = {k: m[k] for k in HEADLINE}
    for k in ("percolates_y", "branch_fraction", "frac_neighbors_0", "frac_neighbors_1",
              "frac_neighbors_2", "frac_neighbors_3plus", "mean_cyclomatic", "bond_order_cos2",
              "mean_asphericity", "mean_axis_cos2", "mean_linearity", "largest_diameter"):
        out[k] = m[k]
    print_json(out)
    return EXIT_OK
