"""A/B timing of this checkout against an older revision of agf_net, alternated in one process.

The older package is extracted with ``git archive REV agf_net`` into a temporary directory and
imported under another name, so both versions see the same machine load:

* equilibria: the constriction sequence of ``bench_equilibrium.py`` (N = 512, factor 0.6, each
  from the previous equilibrium), each disk relaxed by the old and then the new NewtonSolver;
  reported: medians, the median of the paired ratios and whether the last equilibrium is
  identical byte for byte;
* runs: the default protocol (N = 512, beta = 1e4, to n = 100, no file output), alternately;
  reported: ms per equilibrium step of each, whether the event sequences and the final
  states (positions and stresses, byte for byte) are identical, and the CHOLMOD
  factorisations per equilibrium.

Usage::

    .venv/bin/python validation/ab_versions.py REV [--constrictions 80] [--runs 4]
"""
from __future__ import annotations

import argparse
import importlib
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(HERE))


def load_old(rev: str, tmp: Path):
    """Import ``agf_net`` of ``rev`` as the package ``agf_old`` (it uses relative imports)."""
    tar = subprocess.run(["git", "-C", str(REPO), "archive", rev, "agf_net"], check=True,
                         capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tmp)], input=tar, check=True)
    (tmp / "agf_net").rename(tmp / "agf_old")
    sys.path.insert(0, str(tmp))
    return {m: importlib.import_module(f"agf_old.{m}") for m in ("network", "box", "run", "scene", "solvers.newton")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev")
    ap.add_argument("--constrictions", type=int, default=80)
    ap.add_argument("--runs", type=int, default=4)
    args = ap.parse_args(argv)
    from agf_net.network import ACTIVE, constrict
    from agf_net.run import run_protocol
    from agf_net.scene import default_scene
    from agf_net.solvers.newton import NewtonSolver
    from bench_equilibrium import relaxed_network
    from bench_run import default_network

    with tempfile.TemporaryDirectory() as tmp:
        try:
            old = load_old(args.rev, Path(tmp))
        except subprocess.CalledProcessError as exc:
            print(f"error: cannot extract agf_net at {args.rev}: {exc.stderr.decode().strip()}", file=sys.stderr)
            return 2

        def to_old(net):
            box = old["box"].Box(net.box.lengths, net.box.periodic)
            return old["network"].Network(net.pos, net.diam, net.bonds, box, state=net.state)

        net0, _ = relaxed_network(512)
        active = np.flatnonzero(net0.state == ACTIVE)
        picks = np.random.default_rng(0).choice(active, size=min(args.constrictions, len(active)), replace=False)
        so = old["solvers.newton"].NewtonSolver(ftol=1e-12)
        sn = NewtonSolver(ftol=1e-12)
        if hasattr(sn, "certify_start") and not hasattr(so, "certify_start"):
            sn.certify_start = False  # the older revision did not certify a stationary start
        if hasattr(sn, "certify_end") and not hasattr(so, "certify_end"):
            sn.certify_end = False  # nor every end point: as in a run
        ro, rn = so.minimize(to_old(net0)), sn.minimize(net0)
        t_old, t_new = [], []
        for i in picks:
            c = old["network"].constrict(ro.network, [int(i)], 0.6)
            t0 = time.perf_counter()
            ro = so.minimize(c)
            t_old.append(time.perf_counter() - t0)
            c = constrict(rn.network, [int(i)], 0.6)
            t0 = time.perf_counter()
            rn = sn.minimize(c)
            t_new.append(time.perf_counter() - t0)
            if not (ro.converged and rn.converged):
                print("error: an equilibrium did not converge", file=sys.stderr)
                return 1
        ratio = statistics.median(a / b for a, b in zip(t_old, t_new))
        same_eq = ro.network.pos.tobytes() == rn.network.pos.tobytes()
        print(f"equilibria (N = 512, {len(picks)} constrictions): {args.rev} {1e3 * statistics.median(t_old):.2f} ms, "
              f"this checkout {1e3 * statistics.median(t_new):.2f} ms; median paired ratio {ratio:.2f}; "
              f"last equilibrium bit-identical: {same_eq}")
        net = default_network()
        onet = to_old(net)
        runs = {"old": [], "new": []}
        events, facs, final = {}, {}, {}
        for _ in range(args.runs):
            for name in ("old", "new"):
                t0 = time.perf_counter()
                if name == "old":
                    res = old["run"].run_protocol(onet, old["scene"].default_scene())
                else:
                    res = run_protocol(net, default_scene())
                runs[name].append(1e3 * (time.perf_counter() - t0) / len(res.extremes))
                events[name] = [(e.step, e.particle) for e in res.events]
                final[name] = res.final.network.pos.tobytes() + res.final.stress.tobytes()
                st = res.solver_stats
                facs[name] = st.get("factorizations", float("nan")) / max(st.get("equilibria", 1), 1)
        mo, mn = statistics.median(runs["old"]), statistics.median(runs["new"])
        print(f"default run, ms per equilibrium step (median of {args.runs}): {args.rev} {mo:.2f} "
              f"({', '.join(f'{x:.2f}' for x in runs['old'])}), this checkout {mn:.2f} "
              f"({', '.join(f'{x:.2f}' for x in runs['new'])}); ratio {mo / mn:.2f}; "
              f"event sequences identical: {events['old'] == events['new']}; final state (positions, "
              f"stress) bit-identical: {final['old'] == final['new']}; factorisations per "
              f"equilibrium {facs['old']:.2f} vs {facs['new']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
