"""Does a loose relaxation move the percolation onset n*?

At beta = 1e4 the claims ensemble (``claims.py``, exact equilibria) has a median percolation
onset n* = 58. The paper shows one run (Fig. 3) whose chains are disconnected at n = 50 and
percolate by n = 100, i.e. 50 < n* <= 100, which 14 of the ensemble's 20 runs match (until the
twentieth session this was read as an onset of "about 100", and the script asked whether the
loose relaxation explains a gap that the paper does not show; a helper's reading). The paper relaxes every state by damped MD
"until the system reaches the energy minimum" (Appendix C.2) without saying when it stops; the
authors' 2021 program stops when the pair energy changed by less than a relative 1e-3 over
1000 steps, which leaves max|F| ~ 1e-3 and stresses off by ~0.02 (``authors2021_loose.md``).
With beta = 1e4 and p = 3 the constriction probability follows the largest stresses closely,
so such errors could reorder the candidates and delay the percolating chain.

This script runs, for packings 1..K at beta = 1e4 (run seed 0, as in ``claims.py``), the same
protocol with two equilibrators: exact (Newton to max|F| <= 1e-12, the default) and the 2021
rule (damped MD, dt 0.01, b = 0.5, masses of the initial diameters, energy-change stop, its
unconverged end states used as the program uses them). It records n* at event resolution,
the stop reason, and the residual forces, and writes

* ``validation/nstar_relaxation.csv``  one row per packing and arm
* ``validation/nstar_relaxation.md``   the comparison (medians, means with 95 % intervals,
  the paired differences and a sign test)

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python validation/nstar_relaxation.py [--packings 20] [--workers 2]
    .venv/bin/python validation/nstar_relaxation.py --report-only

Nothing is tuned to agree with the paper.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import ensemble  # noqa: E402
from claims import mean_ci  # noqa: E402

BETA = 1e4
N_TARGET = 141
ARMS = ("exact", "md-2021")
CSV_OUT = HERE / "nstar_relaxation.csv"
FIELDS = ["packing_seed", "arm", "n_star", "stop_reason", "n_final", "equilibria", "residual_median",
          "residual_max", "md_steps_median", "seconds"]


class LooseMD:
    """The 2021 program's relaxation as a run's equilibrator: damped MD stopped by the energy
    rule, its (unconverged) end state used as it is."""

    def __init__(self, masses):
        from agf_net.solvers.md import DampedMDSolver

        self.solver = DampedMDSolver(ftol=1e-12, dt=0.01, damping=0.5, masses=masses,
                                     stop_rule="energy_change", energy_rtol=1e-3, window=1000)
        self.steps = []

    def __call__(self, net):
        from agf_net.mechanics import particle_stress

        res = self.solver.minimize(net)
        self.steps.append(int(res.iterations))
        return res.network, particle_stress(res.network)


def packing_rows(seed: int, n_disks: int = 512, n_target: int = N_TARGET, arms=ARMS) -> list[dict]:
    """Both arms on the packing of ``seed`` (made once)."""
    from agf_net.analysis import percolation_onset
    from agf_net.mechanics import max_force, net_energy_forces
    from agf_net.network import CONSTRICTED
    from agf_net.run import initial_network, run_protocol
    from agf_net.scene import load_scene
    from agf_net.solvers.md import default_masses

    scene = load_scene(overrides={"packing": {"seed": seed, "n": n_disks}, "activity": {"beta": BETA},
                                  "run": {"n_target": n_target, "snapshots": [], "figures": False,
                                          "trajectory": False}})
    net, _ = initial_network(scene)
    factor = scene["activity"]["constriction_factor"]
    rows = []
    for arm in arms:
        t0 = time.perf_counter()
        eq = None
        if arm == "md-2021":
            initial_diam = np.where(net.state == CONSTRICTED, net.diam / factor, net.diam)
            eq = LooseMD(default_masses(initial_diam))
        resid = []

        def residual(kind, frame):  # max|F| of every equilibrium the run proceeds from, recomputed
            if kind == "equilibrium":
                resid.append(max_force(net_energy_forces(frame.network)[1]))

        res = run_protocol(net, scene, observers=(residual,), equilibrate=eq)
        net0 = res.snapshots[0].network
        onset = percolation_onset(net0, [e.particle for e in res.events], [e.n for e in res.events])
        steps = [math.nan] if eq is None else eq.steps
        rows.append({"packing_seed": seed, "arm": arm,
                     "n_star": math.nan if onset["n_star"] is None else int(onset["n_star"]),
                     "stop_reason": res.stop_reason, "n_final": int(res.final.n),
                     "equilibria": len(res.extremes), "residual_median": float(np.median(resid)),
                     "residual_max": float(np.max(resid)), "md_steps_median": float(np.median(steps)),
                     "seconds": time.perf_counter() - t0})
    return rows


def sign_test(diffs) -> float:
    """Two-sided exact sign test of paired differences (zeros dropped); nan without any."""
    from scipy import stats

    d = [x for x in diffs if math.isfinite(x) and x != 0]
    if not d:
        return math.nan
    return float(stats.binomtest(sum(1 for x in d if x > 0), len(d), 0.5).pvalue)


def summary(rows, n_target: int = N_TARGET) -> dict:
    """Per arm: n* values (runs that did not percolate by n_target count as n_target + 1 in the
    median, and are counted), and the paired differences md-2021 - exact."""
    out = {}
    for arm in ARMS:
        sel = sorted((r for r in rows if r["arm"] == arm), key=lambda r: r["packing_seed"])
        ns = [r["n_star"] for r in sel]
        censored = [v if math.isfinite(v) else n_target + 1 for v in ns]
        out[arm] = {"n": len(sel), "percolated": sum(1 for v in ns if math.isfinite(v)),
                    "median": float(np.median(censored)) if censored else math.nan,
                    "mean_ci": mean_ci([float(v) for v in ns]),
                    "residual_median": float(np.median([r["residual_median"] for r in sel])) if sel else math.nan,
                    "md_steps": float(np.median([r["md_steps_median"] for r in sel])) if sel else math.nan,
                    "seconds": float(np.sum([r["seconds"] for r in sel]))}
    by = {arm: {r["packing_seed"]: r["n_star"] for r in rows if r["arm"] == arm} for arm in ARMS}
    both = [s for s in sorted(by["exact"]) if s in by["md-2021"]]
    paired = [by["md-2021"][s] - by["exact"][s] for s in both
              if math.isfinite(by["md-2021"][s]) and math.isfinite(by["exact"][s])]
    # the sign of a difference is known where one arm did not percolate (n* > n_target): censored
    censored = [(v if math.isfinite(v) else n_target + 1) for v in (by["md-2021"][s] for s in both)]
    signs = [a - (b if math.isfinite(b) else n_target + 1) for a, b in zip(censored, (by["exact"][s] for s in both))]
    out["paired"] = {"values": paired, "mean_ci": mean_ci([float(v) for v in paired]),
                     "sign_test_p": sign_test(signs), "sign_pairs": sum(1 for d in signs if d != 0),
                     "later": sum(1 for d in signs if d > 0)}
    return out


def report(rows, path: Path, seconds: float | None) -> str:
    s = summary(rows)
    packings = len({r["packing_seed"] for r in rows})

    def ci(t):
        mu, h, k = t
        return "n/a" if not math.isfinite(mu) else (f"{mu:.1f}" if not math.isfinite(h) else f"{mu:.1f} ± {h:.1f}")

    lines = ["# Percolation onset n* at beta = 1e4: exact against loose (2021-rule) relaxation", "",
             f"{packings} packings (N = 512, seeds 1-{packings}), beta = 1e4, run seed 0, to n = {N_TARGET}; "
             "generated by `validation/nstar_relaxation.py`" + (f" in {seconds:.0f} s" if seconds else "")
             + ". n* is the constricted count at which a connected set of constricted disks first wraps "
             "the periodic x direction (event resolution). The paper (one run, Fig. 3): disconnected at n = 50, "
             "percolating by n = 100, i.e. 50 < n* <= 100.", "",
             "| arm | runs percolated by n = 141 | n* median (not percolated = 142) | n* mean ± 95 % (percolated runs) | "
             "median residual max\\|F\\| | median MD steps per state | seconds (sum) |",
             "|---|---|---|---|---|---|---|"]
    for arm in ARMS:
        a = s[arm]
        steps = "-" if not math.isfinite(a["md_steps"]) else f"{a['md_steps']:.0f}"
        lines.append(f"| {arm} | {a['percolated']} of {a['n']} | {a['median']:.0f} | {ci(a['mean_ci'])} | "
                     f"{a['residual_median']:.2e} | {steps} | {a['seconds']:.0f} |")
    p = s["paired"]
    lines += ["", f"Paired difference n*(md-2021) - n*(exact), over the {len(p['values'])} packings where both "
              f"percolated: mean {ci(p['mean_ci'])}. Later with the loose relaxation in {p['later']} of the "
              f"{p['sign_pairs']} packings with a difference (a run that did not percolate counts as later than "
              f"one that did): sign test p = {p['sign_test_p']:.3g}.", "",
              "Per packing (exact / md-2021): " + "; ".join(
                  f"{int(seed)}: " + " / ".join(
                      ("-" if not math.isfinite(r["n_star"]) else f"{int(r['n_star'])}")
                      for arm in ARMS for r in rows if r["packing_seed"] == seed and r["arm"] == arm)
                  for seed in sorted({r["packing_seed"] for r in rows})), ""]
    text = "\n".join(lines)
    path.write_text(text)
    return text


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="n* at beta = 1e4 with exact and loose relaxation")
    ensemble.add_arguments(ap, CSV_OUT)
    ap.add_argument("--out-md", type=Path, default=HERE / "nstar_relaxation.md")
    args = ap.parse_args(argv)
    got = ensemble.rows_and_seconds(args, packing_rows, FIELDS, ("arm", "stop_reason"), "nstar_relaxation",
                                    digits=6)
    if got is None:
        return 2
    rows, seconds = got
    print(report(rows, args.out_md, seconds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
