"""The figures of one run (what ``agf-net run`` writes into ``DIR/figures``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import figures as F


def figure_ns(n_target: int) -> list:
    """n values of the sorted-stress figure: 0, 25, 50, 75, 100 % of the target (paper, Figs. 7/8)."""
    return sorted({int(round(f * n_target)) for f in (0.0, 0.25, 0.5, 0.75, 1.0)})


def run_figures(result, folder: Path, movie: bool = True) -> list:
    """Write the run's figures; return their file names.

    ``result.frames`` (every equilibrium, kept by the run) gives the movie and
    the sorted-stress curves; ``result.extremes`` gives Fig. 9.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    beta = result.scene["activity"]["beta"]
    written = []
    snaps = [result.snapshots[k] for k in sorted(result.snapshots)]
    row = [(F.n_label(f.n if k == f.n else k), f.network) for k, f in sorted(result.snapshots.items())]
    F.configuration_grid([(F.beta_label(beta), row)], out=folder / "configurations.png")
    written.append("configurations.png")
    final = result.final
    F.stress_map([(f"{F.beta_label(beta)}, n = {final.n}", final.network, final.stress)],
                 out=folder / "stress_map.png")
    written.append("stress_map.png")
    frames = getattr(result, "frames", None) or snaps
    by_n = {}
    for fr in frames:
        by_n.setdefault(fr.n, fr)  # first equilibrium with that n
    want = figure_ns(result.scene["run"]["n_target"])
    series = []
    for n in want:
        cand = [k for k in by_n if k >= n]
        if cand:
            fr = by_n[min(cand)]
            series.append((n, fr.stress, fr.network.state))
    pressure = beta < 0
    F.sorted_stress(series, pressure=pressure, out=folder / "sorted_stress.png")
    written.append("sorted_stress.png")
    n_values = np.array([row["n"] for row in result.extremes])
    table = {pop: (np.array([row[pop][0] for row in result.extremes]),
                   np.array([row[pop][1] for row in result.extremes])) for pop in F.POPULATIONS}
    F.stress_extremes(n_values, table, pressure=pressure, out=folder / "stress_extremes.png")
    written.append("stress_extremes.png")
    if movie and frames:
        F.animate_run([(fr.network, fr.stress) for fr in frames], folder / "movie.gif", mode="state")
        written.append("movie.gif")
    return written
