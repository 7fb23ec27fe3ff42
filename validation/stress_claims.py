"""The paper's Sec. IV.C statements on the stress distributions, measured over an ensemble.

``agf-net reproduce`` draws Figs. 7-9 for one packing and one seed per beta; on that packing two
of the section's statements are not borne out as written (README).  This script asks the same
questions of ``--packings`` packings (seeds 1..K, the packings of ``claims.py``) x beta in
{1e4, 0, -1e4}, each run to the end of the protocol, and records at n = 0, 25, 50, 75,
100, 125, 141 the extremes, the spread and the slope of the sorted stresses of each population
(active, constricted, inactive), and at every equilibrium the active disks' largest stress.

Every run goes on to the end of the protocol (the stop rule, or no active disk left); a row's
``n`` is the snapshot's name, taken at the first equilibrium with at least ``n`` constricted
disks (one step can constrict several: ``constricted_count`` is the actual number, a few more).

The slope is the least-squares slope, against the particle index, of the middle 60 % of a
population's sorted stresses (the "middle, nearly linear, part of the curve" of Sec. IV.C); the
sorted pressures ``p = -sigma`` of Fig. 8 have the same middle slope.  beta = 0 (no feedback) is
the reference for what a slope does without stress coordination.

Writes

* ``validation/stress_claims.csv``  one row per run and n (``.seconds``: the run's wall time)
* ``validation/stress_claims.png``  ensemble means with 95 % intervals vs n
* ``validation/stress_claims.md``   each statement, its measurable form and the verdict

Usage::

    OMP_NUM_THREADS=1 .venv/bin/python validation/stress_claims.py [--packings 20] [--workers 2]
    .venv/bin/python validation/stress_claims.py --report-only      # figure + report from the CSV

Nothing is tuned to agree with the paper.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import ensemble  # noqa: E402
from agf_net.network import ACTIVE, CONSTRICTED, INACTIVE  # noqa: E402
from claims import mean_ci  # noqa: E402

BETAS = [1e4, 0.0, -1e4]
NS = [0, 25, 50, 75, 100, 125, 141]
POPS = ("active", "constricted", "inactive")
STATE = {"inactive": INACTIVE, "active": ACTIVE, "constricted": CONSTRICTED}  # agf_net.network's codes
MIDDLE = 0.6  # fraction of a sorted population whose slope is taken
MIN_SLOPE_POINTS = 10  # fewer disks in the middle part: no slope (nan)
AFFECTED = 0.05  # an inactive disk is "affected" when its stress moved by more than this since n = 0
BORDER = 2.0  # ... and "on the border" within this distance (small-disk diameters) of an active one
CSV_OUT = HERE / "stress_claims.csv"
FIELDS = (["packing_seed", "beta", "n", "n_final", "stop_reason", "n_active_initial",
           "all_std", "active_max_peak", "n_active_max_peak", "active_max_last",
           "active_pmax_peak", "n_active_pmax_peak", "active_pmax_last",
           "inactive_affected", "inactive_affected_border"]
          + [f"{p}_{q}" for p in POPS for q in ("count", "min", "max", "slope")])


def middle_slope(values, middle: float = MIDDLE) -> float:
    """Least-squares slope of ``sort(values)`` against the index over its middle ``middle`` part.

    Parameters
    ----------
    values : (m,) float
    middle : float in (0, 1]
        The part kept: indices ``k`` (0-based) with ``(1 - middle)/2 <= k/(m - 1) <= (1 + middle)/2``.

    Returns
    -------
    float
        nan when fewer than ``MIN_SLOPE_POINTS`` values fall in the middle part.

    Examples
    --------
    >>> middle_slope(np.arange(100.0)[::-1] * 0.5)
    0.5
    """
    v = np.sort(np.asarray(values, dtype=np.float64))
    m = v.size
    if m < 2:
        return math.nan
    k = np.arange(m)
    lo, hi = 0.5 * (1.0 - middle) * (m - 1), 0.5 * (1.0 + middle) * (m - 1)
    keep = (k >= lo - 1e-9) & (k <= hi + 1e-9)
    if keep.sum() < MIN_SLOPE_POINTS:
        return math.nan
    x, y = k[keep].astype(np.float64), v[keep]
    x = x - x.mean()
    return float(np.dot(x, y - y.mean()) / np.dot(x, x))


def frame_row(stress, state) -> dict:
    """Per population: count, min, max and middle slope of the stresses; and the spread of all."""
    stress = np.asarray(stress, dtype=np.float64)
    state = np.asarray(state)
    row = {"all_std": float(np.std(stress))}
    for pop in POPS:
        v = stress[state == STATE[pop]]
        row[f"{pop}_count"] = int(v.size)
        row[f"{pop}_min"] = float(v.min()) if v.size else math.nan
        row[f"{pop}_max"] = float(v.max()) if v.size else math.nan
        row[f"{pop}_slope"] = middle_slope(v)
    return row


def inactive_response(net, stress, stress0) -> dict:
    """Inactive disks whose stress moved by more than ``AFFECTED`` since n = 0, and how many of
    them lie within ``BORDER`` of a non-inactive disk (minimum image, current positions)."""
    from scipy.spatial import cKDTree

    state = np.asarray(net.state)
    moved = (state == STATE["inactive"]) & (np.abs(np.asarray(stress) - np.asarray(stress0)) > AFFECTED)
    others = state != STATE["inactive"]
    if not moved.any() or not others.any():
        return {"inactive_affected": int(moved.sum()), "inactive_affected_border": 0}
    pos, box = net.box.kdtree_boxsize(net.pos)  # wrapped along periodic axes; 0 = free axis
    tree = cKDTree(pos[others], boxsize=box)
    dist, _ = tree.query(pos[moved])
    return {"inactive_affected": int(moved.sum()), "inactive_affected_border": int(np.sum(dist <= BORDER))}


def run_rows(seed: int, beta: float, result, n_active_initial: int, ns=NS) -> list[dict]:
    """Rows of one run (a :class:`agf_net.run.RunResult` with snapshots at ``ns``), one per n."""
    tracks = {}
    for name, sign, k in (("max", 1.0, 1), ("pmax", -1.0, 0)):  # sigma_max^A and p_max^A = -sigma_min^A
        ext = [(e["n"], sign * e["active"][k]) for e in result.extremes if math.isfinite(e["active"][k])]
        peak_n, peak = max(ext, key=lambda t: t[1]) if ext else (math.nan, math.nan)
        tracks.update({f"active_{name}_peak": peak, f"n_active_{name}_peak": peak_n,
                       f"active_{name}_last": ext[-1][1] if ext else math.nan})
    rows = []
    for n in ns:
        fr = result.snapshots.get(n)
        base = {"packing_seed": seed, "beta": beta, "n": n, "n_final": int(result.final.n),
                "stop_reason": result.stop_reason, "n_active_initial": n_active_initial, **tracks}
        if fr is None:  # the run stopped before n
            base.update({k: math.nan for k in FIELDS if k not in base})
        else:
            base.update(frame_row(fr.stress, fr.network.state))
            base.update(inactive_response(fr.network, fr.stress, result.snapshots[0].stress))
        rows.append(base)
    return rows


def packing_runs(seed: int, n_disks: int = 512, ns=NS) -> list[dict]:
    """Every beta of ``BETAS`` on the packing of ``seed`` (made once), with snapshots at ``ns``.

    Each run goes on to the end of the protocol (the stop rule, or no active disk left), so that
    the run-level columns cover "long times"; its constriction seed is the packing seed (with
    one seed for all, beta = 0 runs on packings with equally many active disks would draw the
    same sequence of counts).
    """
    from agf_net.run import initial_network, run_protocol
    from agf_net.scene import load_scene

    scene = load_scene(overrides={"packing": {"seed": seed, "n": n_disks},
                                  "run": {"n_target": ns[-1], "snapshots": [n for n in ns if n > 0],
                                          "figures": False, "trajectory": False, "seed": seed}})
    net, info = initial_network(scene)
    rows = []
    for beta in BETAS:
        sc = load_scene(overrides={**scene, "activity": {**scene["activity"], "beta": beta},
                                   "run": {**scene["run"], "n_target": info["n_active_initial"]}})
        res = run_protocol(net, sc)
        rows += run_rows(seed, beta, res, info["n_active_initial"], ns)
    return rows


# ----------------------------------------------------------------------------------------------
def values(rows, beta, n, key):
    return [r[key] for r in rows if r["beta"] == beta and r["n"] == n]


def by_seed(rows, beta, n, key) -> dict:
    return {r["packing_seed"]: r[key] for r in rows if r["beta"] == beta and r["n"] == n}


def ratios(rows, beta, key, n1, n0) -> list[float]:
    """Per packing ``key(n1) / key(n0)``."""
    a, b = by_seed(rows, beta, n1, key), by_seed(rows, beta, n0, key)
    return [a[s] / b[s] for s in sorted(a) if s in b and b[s] != 0 and math.isfinite(a[s] / b[s])]


def paired(rows, key_a, beta_a, key_b, beta_b, n) -> list[float]:
    """Per packing ``key_a(beta_a, n) - key_b(beta_b, n)``."""
    a, b = by_seed(rows, beta_a, n, key_a), by_seed(rows, beta_b, n, key_b)
    return [a[s] - b[s] for s in sorted(a) if s in b and math.isfinite(a[s] - b[s])]


def fmt(mu, half, digits=3) -> str:
    if not math.isfinite(mu):
        return "n/a"
    return f"{mu:.{digits}f}" if not math.isfinite(half) else f"{mu:.{digits}f} ± {half:.{digits}f}"


def run_level(rows, beta, key) -> list[float]:
    seen = {}
    for r in rows:
        if r["beta"] == beta:
            seen[r["packing_seed"]] = r[key]
    return [seen[s] for s in sorted(seen)]


def claims(rows) -> list[dict]:
    """Each statement of Sec. IV.C: its measurable form, the numbers and a verdict."""
    out = []

    def add(statement, measure, numbers, verdict):
        out.append({"statement": statement, "measure": measure, "numbers": numbers, "verdict": verdict})

    def ci(vals):
        return mean_ci([float(v) for v in vals])

    # 1. slope of the constricted population's sorted stresses
    r_pos = ratios(rows, 1e4, "constricted_slope", 100, 25)
    r_neg = ratios(rows, -1e4, "constricted_slope", 100, 25)
    r_0 = ratios(rows, 0.0, "constricted_slope", 100, 25)
    mp, hp, kp = ci(r_pos)
    mn, hn, kn = ci(r_neg)
    m0, h0, k0 = ci(r_0)
    const = math.isfinite(hp) and 0.8 <= mp - hp and mp + hp <= 1.25
    add("beta = 1e4: the slope of the constricted disks' sorted stresses 'remains constant' as n grows (Fig. 7(b))",
        "per packing slope(n = 100) / slope(n = 25); constant: the 95 % interval of the mean ratio inside [0.8, 1.25]",
        f"{fmt(mp, hp)} ({kp} packings); beta = 0: {fmt(m0, h0)}",
        "agrees" if const else ("does not agree: the slope falls" if mp + hp < 1 else "does not agree"))
    falls = math.isfinite(hn) and mn + hn < 1.0
    add("beta = -1e4: the slope of the constricted disks' sorted pressures 'decreases with increasing n' (Fig. 8(b))",
        "per packing slope(100) / slope(25); decreases: the interval's upper end below 1",
        f"{fmt(mn, hn)} ({kn} packings)", "agrees" if falls else "does not agree")
    def log_gap(beta_a, beta_b):
        pairs = zip(ratios_aligned(rows, beta_a), ratios_aligned(rows, beta_b))
        return ci([math.log(a) - math.log(b) for a, b in pairs if a > 0 and b > 0])

    md, hd, kd = log_gap(1e4, -1e4)
    mz, hz, _ = log_gap(1e4, 0.0)
    diff = math.isfinite(hd) and md - hd > 0
    add("the two behaviours are 'qualitatively different' (constant at 1e4, decreasing at -1e4)",
        "per packing ln ratio(1e4) - ln ratio(-1e4), and against no feedback ln ratio(1e4) - ln ratio(0); "
        "different: constant at one beta and falling at the other (the two rows above)",
        (f"{fmt(md, hd)} ({kd} packings): the 1e4 slope keeps {math.exp(md):.2f}x more of its n = 25 value "
         f"than the -1e4 one; against beta = 0: {fmt(mz, hz)}") if math.isfinite(md) else "n/a",
        "agrees" if (const and falls) else
        (f"does not agree: both fall; the 1e4 slope falls less ({math.exp(md):.1f}x), "
         + ("and less than without feedback" if math.isfinite(hz) and mz - hz > 0
            else "but not significantly less than without feedback")
         if (diff and falls and mp + hp < 1) else "does not agree"))
    # 2. beta = -1e4: the constricted disks' largest pressure
    nums, late_vals, per_run = [], [], {}
    for n in (25, 50, 75, 100, 125, 141):
        pc = by_seed(rows, -1e4, n, "constricted_min")
        mu, h, _ = ci([-v for v in pc.values()])
        nums.append(f"n = {n}: {fmt(mu, h)}")
        if n >= 75:
            late_vals += [-v for v in pc.values()]
            pa, pi = by_seed(rows, -1e4, n, "active_min"), by_seed(rows, -1e4, n, "inactive_min")
            for sd, v in pc.items():
                if not math.isfinite(v):  # the run stopped before n
                    continue
                top = np.nanmax([-v, -pa.get(sd, math.nan), -pi.get(sd, math.nan)])
                if top > 0:
                    per_run.setdefault(sd, []).append(-v / top)
    scale_vals = [float(np.mean(v)) for v in per_run.values()]  # one value per run: runs are the samples
    ms, hs, _ = ci(scale_vals)
    late = np.asarray([v for v in late_vals if math.isfinite(v)])
    close = math.isfinite(ms) and ms + hs < 0.2
    add("beta = -1e4: the constricted disks' largest pressure is 'negative or close to zero during the "
        "entire evolution' (Fig. 9(b))",
        "p_max^C = -min sigma over the constricted disks; close to zero: below a fifth of the largest "
        "pressure of all disks at the same n (n = 75-141, averaged per run; interval over runs)",
        "; ".join(nums) + f". Ratio to the largest pressure of all disks (n = 75-141, {len(scale_vals)} runs): {fmt(ms, hs, 2)}; "
        f"p_max^C > 0.1 in {int(np.sum(late > 0.1))} of {late.size} (run, n)",
        "agrees" if close else "does not agree")
    # 3. beta = -1e4: the active disks' largest pressure falls to zero
    ppeak = run_level(rows, -1e4, "active_pmax_peak")
    plast = run_level(rows, -1e4, "active_pmax_last")
    stopped = sum(1 for r in rows if r["beta"] == -1e4 and r["n"] == 0 and r["stop_reason"].startswith("sigma"))
    m1, h1, _ = ci(ppeak)
    m2, h2, k2 = ci(plast)
    mr, hr, _ = ci([max(b, 0.0) / a for a, b in zip(ppeak, plast) if a > 0])
    add("beta = -1e4: the active disks' largest pressure is 'relatively small and decreases to zero at long "
        "times' (Fig. 9(b))", "p_max^A = -min sigma^A at its largest over a run and at the run's last "
        "equilibrium (runs go on to the stop rule or the last active disk); to zero: the per-run ratio last / largest "
        "(0 where negative) below 0.1 (interval's upper end)",
        f"largest {fmt(m1, h1)}, last {fmt(m2, h2)}, ratio {fmt(mr, hr, 2)} ({k2} runs; {stopped} ended by "
        "the stop rule, p_max^A <= 0)",
        ("agrees (reaching 0 is the protocol's stop rule; what is measured is that runs reach it)"
         if (math.isfinite(hr) and mr + hr < 0.1) else
         (f"partly: it falls, to {mr:.2f} of its largest by the end, but not to zero" if mr + hr < 1
          else "does not agree")))
    # 4. beta = 1e4: the active disks' largest stress rises, then falls, and vanishes (the stop rule)
    peak_n = run_level(rows, 1e4, "n_active_max_peak")
    n_end = run_level(rows, 1e4, "n_final")
    peak = run_level(rows, 1e4, "active_max_peak")
    lastp = run_level(rows, 1e4, "active_max_last")
    s0 = values(rows, 1e4, 0, "active_max")
    interior = sum(1 for n, e in zip(peak_n, n_end) if 0 < n < e)
    fall = [max(a, 0.0) / b for a, b in zip(lastp, peak) if b > 0]
    mf, hf, _ = ci(fall)
    at141 = by_seed(rows, 1e4, NS[-1], "active_max")
    pk = by_seed(rows, 1e4, 0, "active_max_peak")  # run-level: the same in every row of a run
    m141, h141, _ = ci([at141[s] / pk[s] for s in at141 if pk.get(s, 0) > 0 and math.isfinite(at141[s])])
    mpk, hpk, _ = ci(peak_n)
    stops = [r["stop_reason"] for r in rows if r["beta"] == 1e4 and r["n"] == 0]
    by_rule = sum(1 for r in stops if r.startswith("sigma"))
    add("beta = 1e4: the active disks' largest stress 'initially increases, but subsequently gradually "
        "decreases, and eventually vanishes' (Fig. 9(a))",
        "over every equilibrium of a run (runs go on to the stop rule or the last active disk): n at the "
        "largest sigma_max^A, and the last sigma_max^A (0 where negative) over that peak; rises and falls: "
        "peak inside the run in most runs, ratio below 1; vanishes: ratio below 0.1 (interval ends)",
        f"peak at n = {fmt(mpk, hpk, 0)} (inside the run in {interior} of {len(peak_n)}); sigma_max^A at n = 0: "
        f"{fmt(*ci(s0)[:2])}, at the peak {fmt(*ci(peak)[:2])}; at n = {NS[-1]} / peak {fmt(m141, h141, 2)}; "
        f"last / peak {fmt(mf, hf, 2)}; runs ended at "
        f"n = {fmt(*ci(n_end)[:2], digits=0)}, {by_rule} of {len(stops)} by the stop rule sigma_max^A <= 0",
        f"agrees: it falls to {m141:.2f} of its peak by n = {NS[-1]}, and reaches 0 (the protocol's stop rule) "
        f"in {by_rule} of {len(stops)} runs" if interior >= 0.8 * len(peak_n) and mf + hf < 0.1 else
        ("partly: rises and falls, does not vanish" if interior >= 0.8 * len(peak_n) and mf + hf < 1
         else "does not agree"))
    # 5. beta = 1e4: the constricted disks' stress steadily increases
    grow = []
    for s in sorted({r["packing_seed"] for r in rows}):
        seq = [by_seed(rows, 1e4, n, "constricted_max").get(s, math.nan) for n in NS[1:]]
        seq = [v for v in seq if math.isfinite(v)]
        if len(seq) >= 2:
            grow.append(float(np.mean(np.diff(seq) > 0)))
    c25 = values(rows, 1e4, 25, "constricted_max")
    c141 = values(rows, 1e4, 141, "constricted_max")
    mg, hg, _ = ci(grow)
    add("beta = 1e4: 'a steadily increasing stress in the particle population C' (Figs. 7(b), 9(a))",
        "sigma_max^C at n = 25, 50, ..., 141: the share of its steps that rise, and n = 141 against n = 25",
        f"sigma_max^C n = 25: {fmt(*ci(c25)[:2])}, n = 141: {fmt(*ci(c141)[:2])}; rising steps {fmt(mg, hg, 2)}",
        "agrees" if (mg > 0.7 and ci(c141)[0] - ci(c141)[1] > ci(c25)[0] + ci(c25)[1]) else "does not agree")
    # 6. beta = -1e4: the tensile end is a little larger for C than for A, far less than at beta = 1e4
    cells, larger, smaller = [], 0, 0
    checked = [n for n in NS[1:]]
    for n in checked:
        mdn, hdn, _ = ci(paired(rows, "constricted_max", -1e4, "active_max", -1e4, n))
        mdp, hdp, _ = ci(paired(rows, "constricted_max", 1e4, "active_max", 1e4, n))
        cells.append(f"n = {n}: {fmt(mdn, hdn, 2)} against {fmt(mdp, hdp, 2)}")
        larger += bool(mdn - hdn > 0)
        smaller += bool(mdn + hdn < mdp - hdp)
    add("beta = -1e4: the tensile stress is 'somewhat larger for constricted particles than for active "
        "particles, but the difference is much smaller' than at beta = 1e4 (Fig. 9)",
        "sigma_max^C - sigma_max^A per packing at each n, beta = -1e4 against beta = 1e4; larger: interval "
        "above 0; smaller: interval below the 1e4 one",
        "; ".join(cells) + f". Larger at {larger} of {len(checked)} n, smaller than at 1e4 at {smaller}",
        "agrees" if larger == smaller == len(checked) else
        (f"partly: much smaller than at 1e4 throughout, larger than zero only at {larger} of {len(checked)} n"
         if smaller == len(checked) else "does not agree"))
    # 7. the distribution is narrow at first and widens
    w0 = {b: values(rows, b, 0, "all_std") for b in (1e4, -1e4)}
    w100 = {b: values(rows, b, 100, "all_std") for b in (1e4, -1e4)}
    widen = {b: ratios(rows, b, "all_std", 100, 0) for b in (1e4, -1e4)}
    least = min((min(v) for v in widen.values() if v), default=math.nan)
    add("'the stress distribution is initially narrow, and becomes significantly wider' as disks constrict",
        "standard deviation of sigma over all disks at n = 0 and n = 100, per packing; significantly wider: "
        "at least 3x in every run",
        f"n = 0: {fmt(*ci(w0[1e4])[:2], digits=4)}; n = 100: beta = 1e4 {fmt(*ci(w100[1e4])[:2])}, "
        f"beta = -1e4 {fmt(*ci(w100[-1e4])[:2])}; the smallest ratio of a run {least:.1f}",
        "agrees" if least >= 3 else "does not agree")
    # 8. the inactive region: few disks affected, on the border
    cells, ok, most = [], True, True
    for beta in (1e4, -1e4):
        frac = [a / c for a, c in zip(values(rows, beta, 100, "inactive_affected"),
                                      values(rows, beta, 100, "inactive_count")) if c > 0]
        border = [b / a for a, b in zip(values(rows, beta, 100, "inactive_affected"),
                                        values(rows, beta, 100, "inactive_affected_border")) if a > 0]
        mf, hf, _ = ci(frac)
        mb, hb, _ = ci(border)
        cells.append(f"beta = {beta:g}: {fmt(mf, hf, 2)} of the inactive disks affected, {fmt(mb, hb, 2)} of "
                     "those on the border")
        ok &= bool(mf + hf < 0.2 and mb - hb > 0.8)
        most &= bool(mf + hf < 0.5)
    add("inactive region: 'most of the particles experience small positive or negative stresses', 'only a "
        "small number of particles on the border between the active and inactive regions are affected'",
        f"at n = 100, inactive disks whose stress moved by more than {AFFECTED} since n = 0, and the share of "
        f"them within {BORDER:g} diameters of an active or constricted disk; small number: below 0.2 of the "
        "inactive disks, on the border: above 0.8 of the affected (interval ends)",
        "; ".join(cells), "agrees" if ok else
        ("partly: most inactive disks are unaffected, but not only those on the border" if most
         else "does not agree"))
    # 9. the inactive region: the tensile end grows, the compressive end saturates
    cells, grows, sat = [], True, []
    for beta in (1e4, -1e4):
        t = {n: ci(values(rows, beta, n, "inactive_max")) for n in (25, 141)}
        p = {n: [-v for v in values(rows, beta, n, "inactive_min")] for n in (0, 75, 141)}
        late = [b - a for a, b in zip(p[75], p[141])]
        early = [b - a for a, b in zip(p[0], p[75])]
        ml, hl, _ = ci(late)
        me, he, _ = ci(early)
        cells.append(f"beta = {beta:g}: sigma_max^I {fmt(*t[25][:2], 2)} at n = 25, {fmt(*t[141][:2], 2)} at 141; "
                     f"p_max^I rises by {fmt(me, he, 2)} from n = 0 to 75 and by {fmt(ml, hl, 2)} from 75 to 141")
        grows &= bool(t[141][0] - t[141][1] > t[25][0] + t[25][1])
        if math.isfinite(hl) and ml - hl <= 0.0 < me - he:  # grew early, no significant rise after n = 75
            sat.append(beta)
    if grows and len(sat) == 2:
        verdict = "agrees"
    elif grows:
        where = f"at beta = {sat[0]:g} only" if sat else "at neither beta"
        verdict = f"partly: the tensile end grows; the compressive end saturates {where}"
    else:
        verdict = "does not agree"
    add("inactive region: 'the maximal tensile stress grows with n, and the compressive stress saturates' "
        "(Fig. 9)", "sigma_max^I at n = 25 and 141 (grows: intervals apart); p_max^I = -min sigma^I: its rise "
        "from 0 to 75 and from 75 to 141, per packing (saturates: a rise first, then an interval that includes 0)",
        "; ".join(cells), verdict)
    return out


def ratios_aligned(rows, beta) -> list[float]:
    """slope(100) / slope(25) of the constricted disks per packing, nan where missing, in seed order
    over every packing of the table (so two betas pair up by packing; :func:`ratios` drops them)."""
    a, b = by_seed(rows, beta, 100, "constricted_slope"), by_seed(rows, beta, 25, "constricted_slope")
    return [a.get(s, math.nan) / b[s] if b.get(s) else math.nan
            for s in sorted({r["packing_seed"] for r in rows})]


def report(rows, path: Path, seconds: float | None) -> str:
    packings = len({r["packing_seed"] for r in rows})
    lines = ["# Sec. IV.C over an ensemble: the stress distributions", "",
             f"{packings} packings (N = 512, seeds 1-{packings}, the packings of `claims.py`) x beta = 1e4, 0, "
             "-1e4, one run each (constriction seed = packing seed) to the end of the protocol, snapshots to n = 141 "
             "(a row's n: the first equilibrium with at least n constricted disks); generated by "
             "`validation/stress_claims.py`"
             + (f" in {seconds:.0f} s" if seconds else "") + ". Intervals are 95 % (t) intervals of the "
             "mean over packings. Slope: least-squares slope against the particle index of the middle 60 % "
             "of a population's sorted stresses (sorted pressures have the same slope).", "",
             "| statement (paper) | measured as | numbers | verdict |", "|---|---|---|---|"]
    for c in claims(rows):
        lines.append(f"| {c['statement']} | {c['measure']} | {c['numbers']} | {c['verdict']} |")
    lines += ["", "Middle slope of the sorted stresses (mean ± 95 % interval):", "",
              "| beta | population | " + " | ".join(f"n = {n}" for n in NS[1:]) + " |",
              "|---|---|" + "---|" * len(NS[1:])]
    for beta in BETAS:
        for pop in ("constricted", "active"):
            cells = [fmt(*mean_ci(values(rows, beta, n, f"{pop}_slope"))[:2], digits=4) for n in NS[1:]]
            lines.append(f"| {beta:g} | {pop} | " + " | ".join(cells) + " |")
    lines += ["", "Largest pressure of the constricted disks, p_max^C = -min sigma^C, beta = -1e4, per packing "
              "(n = 25 / 75 / 141):", ""]
    cells = []
    for s in sorted({r["packing_seed"] for r in rows}):
        v = [-by_seed(rows, -1e4, n, "constricted_min").get(s, math.nan) for n in (25, 75, 141)]
        cells.append(f"{int(s)}: " + " / ".join(f"{x:.2f}" for x in v))
    lines += ["; ".join(cells), ""]
    text = "\n".join(lines)
    path.write_text(text)
    return text


def figure(rows, path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 7.6))
    axes = fig.subplots(2, 2)
    colours = {1e4: "tab:red", 0.0: "tab:grey", -1e4: "tab:blue"}

    def band(ax, beta, key, sign=1.0, label=None, ls="-", ns=NS):
        mu, lo, hi, xs = [], [], [], []
        for n in ns:
            m, h, k = mean_ci([sign * v for v in values(rows, beta, n, key)])
            if math.isfinite(m):
                xs.append(n)
                mu.append(m)
                h = h if math.isfinite(h) else 0.0
                lo.append(m - h)
                hi.append(m + h)
        ax.plot(xs, mu, ls, color=colours[beta], label=label, lw=1.6, marker="o", ms=3)
        ax.fill_between(xs, lo, hi, color=colours[beta], alpha=0.18, lw=0)

    for ax, pop, letter in ((axes[0, 0], "constricted", "a"), (axes[0, 1], "active", "b")):
        for beta in BETAS:
            band(ax, beta, f"{pop}_slope", label=f"beta = {beta:g}", ns=NS[1:])
        ax.set_title(f"({letter}) {pop} disks: middle slope of sorted stress")
        ax.set_xlabel("n (constricted disks)")
        ax.set_ylabel("slope per particle index")
        ax.legend(fontsize=8)
    ax = axes[1, 0]
    band(ax, 1e4, "active_max", label="beta = 1e4: sigma_max, active")
    band(ax, 1e4, "constricted_max", label="beta = 1e4: sigma_max, constricted", ls="--", ns=NS[1:])
    band(ax, -1e4, "active_max", label="beta = -1e4: sigma_max, active")
    band(ax, -1e4, "constricted_max", label="beta = -1e4: sigma_max, constricted", ls="--", ns=NS[1:])
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_title("(c) tensile end (cf. Fig. 9, red lines)")
    ax.set_xlabel("n (constricted disks)")
    ax.set_ylabel("largest stress")
    ax.legend(fontsize=7, loc="upper left", handlelength=3)
    ax = axes[1, 1]
    band(ax, -1e4, "active_min", sign=-1.0, label="p_max, active")
    band(ax, -1e4, "constricted_min", sign=-1.0, label="p_max, constricted", ls="--", ns=NS[1:])
    band(ax, -1e4, "inactive_min", sign=-1.0, label="p_max, inactive", ls=":")
    for s in sorted({r["packing_seed"] for r in rows}):
        d = by_seed
        xs = [n for n in NS[1:] if math.isfinite(d(rows, -1e4, n, "constricted_min").get(s, math.nan))]
        ax.plot(xs, [-d(rows, -1e4, n, "constricted_min")[s] for n in xs], color="tab:blue", lw=0.4, alpha=0.35)
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_title("(d) beta = -1e4: compressive end (cf. Fig. 9(b), blue lines);\n"
                 "thin lines: p_max of the constricted disks per packing", fontsize=10)
    ax.set_xlabel("n (constricted disks)")
    ax.set_ylabel("largest pressure p = -sigma")
    ax.legend(fontsize=8, handlelength=3)
    packings = len({r["packing_seed"] for r in rows})
    fig.suptitle(f"Sec. IV.C over {packings} packings (N = 512): means and 95 % intervals", fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Sec. IV.C stress statements over an ensemble")
    ensemble.add_arguments(ap, CSV_OUT)
    ap.add_argument("--out-md", type=Path, default=HERE / "stress_claims.md")
    ap.add_argument("--out-png", type=Path, default=HERE / "stress_claims.png")
    args = ap.parse_args(argv)
    got = ensemble.rows_and_seconds(args, packing_runs, FIELDS, ("stop_reason",), "stress_claims")
    if got is None:
        return 2
    rows, seconds = got
    figure(rows, args.out_png)
    print(report(rows, args.out_md, seconds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
