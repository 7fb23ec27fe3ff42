"""``agf-net reproduce``: the paper's scenes (Sec. IV) and all of its figures, one command.

Five runs on one packing (N = 512, seed 1): beta = 1e4, 10, 0, -10, -1e4, each
to n = 141 (Fig. 4) or until the stop rule, with snapshots at n = 25, 50, 75,
100, 141 (141: the n of Fig. 4's file label in the paper's source, ``t2-betacomp_141``; its
caption says only "a larger value of n").  Writes one run directory per beta, the figures of Figs. 3, 4, 5, 6(c), 7,
8 and 9 and Movies 1 and 2 as GIFs, and ``report.md`` with what was run and
how long it took.  Fig. 6(c) is one straight chain of four constricted disks in the
relaxed packing, with the mean stress of the chain, of the disks alongside it and of
those beyond its ends (:func:`chain_neighbourhood`).
"""
from __future__ import annotations

import contextlib
import math
import time
from pathlib import Path

import numpy as np

from . import figures as F
from .cli import EXIT_OK, extra_command, print_json
from .errors import InputError, TargetError
from .io import write_text
from .network import CONSTRICTED

BETAS = (1e4, 10.0, 0.0, -10.0, -1e4)
SNAPS = [25, 50, 75, 100, 141]
MOVIE_FRAMES = 48  # frames per GIF (evenly subsampled; first and last kept)


def _chain_numbers(result, n: int = 100) -> dict:
    """n* of a run and the snapshot metrics at the first state with at least ``n`` constricted
    disks (``sweep.measure_run``'s row; only n* if the run ended before ``n``)."""
    from .sweep import measure_run

    rows = measure_run(result, result.frames[0].network, [n])
    if rows:
        return rows[0]
    return {"n_star": measure_run(result, result.frames[0].network, [0])[0]["n_star"]}


def _frame_at(result, n):
    """The first equilibrium with at least n constricted (None if never reached)."""
    for fr in result.frames:
        if fr.n >= n:
            return fr
    return None


def _table(result):
    import numpy as np

    n_values = np.array([row["n"] for row in result.extremes])
    table = {pop: (np.array([row[pop][0] for row in result.extremes]),
                   np.array([row[pop][1] for row in result.extremes])) for pop in F.POPULATIONS}
    return n_values, table


def _movie(path, frames, mode):
    F.animate_run(frames, path, mode=mode, max_frames=MOVIE_FRAMES, dpi=64)
    return str(path)


def _movies(jobs, results):
    """Render the GIFs in a pool of processes (one per core): they dominate the figure time."""
    import os
    from concurrent.futures import ProcessPoolExecutor

    def frames_of(beta):
        frs = results[beta].frames
        if len(frs) > MOVIE_FRAMES:  # subsample before sending to the workers
            keep = sorted(set(int(round(x)) for x in
                              [i * (len(frs) - 1) / (MOVIE_FRAMES - 1) for i in range(MOVIE_FRAMES)]))
            frs = [frs[i] for i in keep]
        # each frame says its beta (a helper could not tell the Movie 2 GIFs apart by their frames)
        return [(fr.network, fr.stress, f"{F.beta_label(beta)}, {F.n_label(fr.n)}") for fr in frs]

    workers = min(len(jobs), os.cpu_count() or 1)
    if workers <= 1:
        for path, beta, mode in jobs:
            _movie(path, frames_of(beta), mode)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(_movie, path, frames_of(beta), mode) for path, beta, mode in jobs]
        for f in futures:
            f.result()


def straight_chain(net, k: int = 4, max_angle: float = 25.0) -> list[int]:
    """``k`` bonded active disks in a nearly straight line along x, nearest the box centre.

    From each active disk, the chain is extended k - 1 times to the bonded active disk whose
    bond is closest to the +x direction (within ``max_angle`` degrees); of the chains found,
    the one whose middle is nearest the centre of the box (minimum image in x) is returned.
    ``[]`` when there is none.
    """
    from .network import ACTIVE

    active = net.state == ACTIVE
    nbrs = [[] for _ in range(net.n)]
    for i, j in net.bonds:
        nbrs[i].append(j)
        nbrs[j].append(i)
    centre = 0.5 * np.asarray(net.box.lengths)
    best, best_d = [], math.inf
    for start in np.flatnonzero(active):
        chain = [int(start)]
        while len(chain) < k:
            a = chain[-1]
            cand = []
            for b in nbrs[a]:
                if active[b] and b not in chain:
                    d = net.box.minimum_image(net.pos[b] - net.pos[a])
                    angle = abs(math.degrees(math.atan2(d[1], d[0])))
                    if angle <= max_angle:
                        cand.append((angle, int(b)))
            if not cand:
                break
            chain.append(min(cand)[1])
        if len(chain) < k:
            continue
        mid = net.pos[chain[0]] + 0.5 * net.box.minimum_image(net.pos[chain[-1]] - net.pos[chain[0]])
        dist = float(np.hypot(*net.box.minimum_image(mid - centre)))
        if dist < best_d:
            best, best_d = chain, dist
    return best


def chain_neighbourhood(net, chain: list[int], stress: np.ndarray, reach: float = 1.6) -> dict:
    """Mean stress of a constricted chain, of the disks alongside it and of those beyond its ends
    (paper, Sec. IV.B and Fig. 6(c): the chain tensile, its sides compressed, its ends tensile).

    Neighbours are the non-chain disks within ``reach`` of a chain disk; a neighbour is "beyond
    an end" when its projection on the chain's axis lies outside the chain's extent, and
    "alongside" otherwise.
    """
    p0 = net.pos[chain[0]]
    rel = net.box.minimum_image(net.pos - p0)  # every disk relative to the first chain disk
    axis = rel[chain[-1]] / np.linalg.norm(rel[chain[-1]])
    t = rel @ axis
    lo, hi = t[chain].min(), t[chain].max()
    near = np.zeros(net.n, bool)
    for c in chain:
        near |= np.hypot(*net.box.minimum_image(net.pos - net.pos[c]).T) < reach
    near[chain] = False
    ends = near & ((t < lo) | (t > hi))
    side = near & ~ends

    def mean(mask):  # nan for an empty group (e.g. a chain at the free edge), without a warning
        return float(np.mean(stress[mask])) if np.any(mask) else math.nan

    return {"chain": float(np.mean(stress[chain])), "alongside": mean(side), "beyond_ends": mean(ends),
            "n_alongside": int(side.sum()), "n_beyond_ends": int(ends.sum())}


@contextlib.contextmanager
def _target_said_as_reproduce():
    """A too-small system is said in reproduce's terms: its n_target is not a flag of it."""
    try:
        yield
    except TargetError as exc:
        raise InputError(f"reproduce runs to n = 141 constricted disks, and this scene has only "
                         f"{exc.available} {exc.what}: use more --particles") from None


def reproduce(out, overrides=None, progress=True, movies=True, overwrite=False) -> dict:
    """The five runs, figures, movies and ``report.md`` in ``out``: written in a partial
    directory and renamed into place at the end (nothing is left after a failure)."""
    from .rundir import OutDir
    from .scene import load_scene, merge

    t0 = time.perf_counter()
    target = OutDir(out, overwrite, marker="report.md")
    base = merge(load_scene(), overrides or {})
    base = merge(base, {"run": {"n_target": 141, "snapshots": SNAPS, "figures": False}})
    with _target_said_as_reproduce():
        base = load_scene(overrides=base)  # validate
    tmp = target.open()
    try:
        summary = _reproduce_into(tmp, base, progress, movies, t0)
        target.commit()
    except BaseException:
        target.discard()
        raise
    summary["out"] = str(out)
    return summary


def _reproduce_into(out: Path, base: dict, progress: bool, movies: bool, t0: float) -> dict:
    from .rundir import execute
    from .run import initial_network, packing_progress
    from .scene import load_scene, merge

    with packing_progress(base, progress) as tick, _target_said_as_reproduce():
        initial = initial_network(base, progress=tick)
    t_setup = time.perf_counter() - t0
    results, timings = {}, {}
    for beta in BETAS:
        scene = load_scene(overrides=merge(base, {"activity": {"beta": beta}}))
        t = time.perf_counter()
        res, summary = execute(scene, out / f"beta_{beta:g}", progress=progress,
                               figures=False, initial=initial, keep_frames=True)
        results[beta] = res
        timings[beta] = (time.perf_counter() - t, summary)
    t_runs = time.perf_counter() - t0 - t_setup
    figdir = out / "figures"
    figdir.mkdir(exist_ok=True)
    tf = time.perf_counter()
    rows = []
    for beta in BETAS:
        row = []
        for n in (25, 50, 100):
            fr = _frame_at(results[beta], n)
            if fr is not None:  # labelled by its own count: a step may constrict more than one disk
                row.append((F.n_label(int(np.count_nonzero(fr.network.state == CONSTRICTED))), fr.network))
        rows.append((F.beta_label(beta), row))
    F.configuration_grid(rows, out=figdir / "fig3_configurations.png")
    rows4 = []
    for beta in BETAS:
        fr = _frame_at(results[beta], 141) or results[beta].final
        rows4.append((F.beta_label(beta), [(F.n_label(fr.n), fr.network)]))
    F.configuration_grid(rows4, out=figdir / "fig4_configurations_n141.png")
    maps = []
    for beta in (1e4, -1e4):
        fr = _frame_at(results[beta], 100) or results[beta].final
        maps.append((f"{F.beta_label(beta)}, n = {fr.n}", fr.network, fr.stress))
    F.stress_map(maps, out=figdir / "fig5_stress_maps.png")
    # Fig. 6(c): the stress around one straight chain of four constricted disks in the relaxed
    # packing (constricted together, then relaxed), and its sign pattern
    from .mechanics import particle_stress
    from .network import constrict
    from .solvers import relax

    eq0 = results[BETAS[0]].frames[0].network
    chain = straight_chain(eq0, 4)
    chain_numbers = None
    if chain:
        c = relax(constrict(eq0, chain, base["activity"]["constriction_factor"]), ftol=base["run"]["ftol"],
                  raise_on_failure=True).network
        sc = particle_stress(c)
        chain_numbers = chain_neighbourhood(c, chain, sc)
        F.stress_map([(f"four constricted disks {chain}", c, sc)], out=figdir / "fig6c_chain_stress.png")
    for beta, name, pressure in ((1e4, "fig7_sorted_stress.png", False),
                                 (-1e4, "fig8_sorted_pressure.png", True)):
        series = []
        for n in (0, 25, 50, 75, 100):
            fr = _frame_at(results[beta], n)
            if fr is not None:
                series.append((n, fr.stress, fr.network.state))
        F.sorted_stress(series, pressure=pressure, out=figdir / name,
                        title=f"{F.beta_label(beta)}: particle {'pressure' if pressure else 'stress'} "
                              "sorted within each population")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4.8))
    axes = fig.subplots(1, 2)
    for ax, beta, pressure in ((axes[0], 1e4, False), (axes[1], -1e4, True)):
        n_values, table = _table(results[beta])
        F.stress_extremes(n_values, table, pressure=pressure, ax=ax)
        ax.set_title(f"({'a' if beta > 0 else 'b'}) {F.beta_label(beta)}")
    fig.tight_layout()
    fig.savefig(figdir / "fig9_stress_extremes.png", dpi=150)
    if movies:
        jobs = [(figdir / f"movie1{'abcde'[k]}_beta_{beta:g}.gif", beta, "state") for k, beta in enumerate(BETAS)]
        jobs += [(figdir / f"movie2{'ab'[k]}_beta_{beta:g}.gif", beta, "stress")
                 for k, beta in enumerate((1e4, -1e4))]
        _movies(jobs, results)
    t_fig = time.perf_counter() - tf
    total = time.perf_counter() - t0
    from .analysis_cli import _fmt as _cell  # "-" for None, as analyze's table

    lines = ["# agf-net reproduce", "",
             f"Packing: N = {initial[1]['n_disks']}, phi = {initial[1].get('phi', float('nan')):.4f}, "
             f"{initial[1]['n_bonds']} bonds, {initial[1]['n_active_initial']} active disks initially "
             f"(the paper: 258).", "",
             f"Hexatic order of the initial bonds: psi6 global {_cell(initial[1]['initial_psi6_global'], '.3f')}, "
             f"local {_cell(initial[1]['initial_psi6_local'], '.3f')} (README, The model).", "",
             "| beta | stop reason | n reached | steps (idle) | equilibria | run s | ms / equilibrium | "
             "n* | at n = 100: largest | <z_c> | f3+ |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for beta in BETAS:
        sec, s = timings[beta]
        m = _chain_numbers(results[beta])
        lines.append(f"| {beta:g} | {s['stop_reason']} | {s['n']} | {s['steps']} ({s['idle_steps']}) | "
                     f"{s['equilibria']} | {sec:.2f} | {s['ms_per_equilibrium_step']:.2f} | "
                     f"{_cell(m.get('n_star'), 'd')} | {_cell(m.get('largest'), 'd')} | "
                     f"{_cell(m.get('mean_constricted_neighbors'), '.2f')} | "
                     f"{_cell(m.get('frac_neighbors_3plus'), '.2f')} |")
    lines += ["", "n*: the percolation onset (the first n at which the constricted disks span the periodic "
              "x direction; `-`: not by the end of the run). At n = 100: the largest component, the mean "
              "number of constricted neighbours of a constricted disk and the fraction with three or more, "
              "as `agf-net analyze` gives them. Which metrics tell chains from clusters over an ensemble "
              "is measured in `validation/claims_report.md` (the neighbour counts do not: tensile chains "
              "are as branched as compressive clusters; n*, the elongation and the x alignment do)."]
    if chain_numbers is not None:
        cn = chain_numbers
        lines += ["", f"Fig. 6(c), a straight chain of four constricted disks {chain} (relaxed): mean stress "
                  f"{cn['chain']:+.3f} on the chain, {cn['alongside']:+.3f} on the {cn['n_alongside']} disks "
                  f"alongside it, {cn['beyond_ends']:+.3f} on the {cn['n_beyond_ends']} beyond its ends "
                  "(the paper: tensile, compressed, tensile)."]
    else:
        lines += ["", "Fig. 6(c): no straight chain of four bonded active disks along x was found."]
    lines += ["", f"Set-up (packing + bonds): {t_setup:.1f} s; runs: {t_runs:.1f} s; figures and movies: "
              f"{t_fig:.1f} s; total {total:.1f} s.", "",
              "Figures (`figures/`):", ""]
    captions = {
        "fig3_configurations.png": "Fig. 3: the configurations of the five betas at n = 25, 50, 100 "
                                   "(each panel the first equilibrium with at least that many "
                                   "constricted disks, labelled by its own count).",
        "fig4_configurations_n141.png": "Fig. 4: the same at n = 141.",
        "fig5_stress_maps.png": "Fig. 5: particle stress of beta = 1e4 and -1e4 at n = 100; the colour "
                                "scales are relative to the largest tensile and compressive stress of "
                                "the active band (its active and constricted disks), where the paper's "
                                "caption takes those of the whole system (at n = 100 of the default "
                                "packing they differ only in the compressive scale of beta = -1e4).",
        "fig6c_chain_stress.png": "Fig. 6(c): the stress around a straight chain of four constricted "
                                  "disks in the relaxed packing.",
        "fig7_sorted_stress.png": "Fig. 7: beta = 1e4, particle stress sorted within each population, "
                                  "n = 0-100.",
        "fig8_sorted_pressure.png": "Fig. 8: beta = -1e4, the same for the pressure p = -sigma.",
        "fig9_stress_extremes.png": "Fig. 9: the largest and smallest stress of each population against "
                                    "n; (a) beta = 1e4 in stress, (b) beta = -1e4 in pressure p = -sigma.",
    }
    for path in sorted(figdir.iterdir()):
        if path.name in captions:
            lines.append(f"- `{path.name}`: {captions[path.name]}")
        elif path.name.startswith("movie1"):
            lines.append(f"- `{path.name}`: Movie 1, the configurations of one beta ({MOVIE_FRAMES} frames "
                         "evenly spread over its equilibria to n = 141).")
        elif path.name.startswith("movie2"):
            lines.append(f"- `{path.name}`: Movie 2, the particle stress of one beta ({MOVIE_FRAMES} frames).")
        else:
            lines.append(f"- `{path.name}`")
    lines.append("")
    write_text(out / "report.md", "\n".join(lines))
    return {"seconds": total, "seconds_setup": t_setup, "seconds_runs": t_runs, "seconds_figures": t_fig,
            "runs": {f"{b:g}": {"n": timings[b][1]["n"], "stop_reason": timings[b][1]["stop_reason"]}
                     for b in BETAS}}


def cmd_reproduce(args) -> int:
    from .run_cli import overrides_from_args

    summary = reproduce(args.out, overrides_from_args(args), progress=not args.quiet,
                        movies=not args.no_movies, overwrite=args.overwrite)
    print((Path(args.out) / "report.md").read_text())
    print_json(summary)
    return EXIT_OK


@extra_command("reproduce")
def register(sub):
    from .run_cli import add_scene_flags

    p = sub.add_parser("reproduce", help="the paper's five scenes and all its figures")
    p.add_argument("--out", required=True, help="directory to write (runs, figures/, report.md)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing reproduce directory (only one with report.md)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--no-movies", dest="no_movies", action="store_true",
                   help="skip Movies 1-2 (GIF; about a third of the time)")
    add_scene_flags(p, omit=("beta", "n_target", "snapshots"))  # reproduce sets these itself
    p.set_defaults(func=cmd_reproduce)
