"""Where each equilibrium method fails, and how the failure is reported.

Sections (all on the paper's 512-disk scene, packing seed 1, run seed 0, cached in _work/):

A. ``md``   damped MD: scan of the time step dt on one constricted network (the reference run's
            n = 100 state at beta = 1e4, started from its n = 99 equilibrium, i.e. exactly one
            protocol step), with the paper's damping b = 0.5 and without damping (b = 0); masses
            from the initial diameters (and, for comparison, from the constricted ones -- what
            ``DampedMDSolver(masses=None)`` uses).  Largest stable dt, failure signature (the
            solver's ``stats["stopped_by"]`` and message), next to the predicted limits
            2/omega_max (b = 0) and ~1.82/omega_max (b = 0.5), omega_max^2 = lambda_max(M^-1 H).
B. ``fire`` FIRE 2.0 / 1.0 settings on the same state: default, large dt / dt_max, no displacement
            cap, aggressive growth; converged (then re-checked: max|F| <= ftol at a fresh
            evaluation, stresses vs Newton) or the failure message.
C. ``newton`` Newton on indefinite / singular Hessians: protocol runs with constriction factor
            0.3 and 0.2, periodic-xy boundary (compression can buckle), long beta < 0 runs to
            n = 200 (or the stop rule), and a start with all disks grown by 30%: per run whether
            every equilibrium converged, iterations, Hessian shifts (``stats["shifts"]``),
            line-search backtracks, and the lowest Hessian eigenvalues at the final equilibrium
            (a saddle would show a negative one).
D. ``linear`` the linear-response variants on the reference's own states (no sequence divergence):
            residual max|F| of the full model and max|delta sigma| vs exact Newton, as n grows
            (10, 25, 50, 100) and for constriction factors 0.95, 0.8, 0.6, 0.4, 0.3.

Writes ``validation/stability_map.csv`` (one row per case), ``validation/stability_map.png`` and
``validation/stability_map.md``.  About 5-10 minutes on the shared 2-core machine.

Usage::

    nohup .venv/bin/python validation/stability_map.py > validation/_work/stability_map.log 2>&1 &
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import textwrap
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from agf_net import mechanics as mech  # noqa: E402
from agf_net.network import ACTIVE  # noqa: E402
from agf_net.run import Equilibrator  # noqa: E402
from agf_net.solvers.fire import FIRESolver  # noqa: E402
from agf_net.solvers.linalg import NotPositiveDefinite, SPDSolver  # noqa: E402
from agf_net.solvers.linear import LinearElasticNetwork, OneStepSolver  # noqa: E402
from agf_net.solvers.md import DampedMDSolver, default_masses  # noqa: E402
from agf_net.solvers.newton import NewtonSolver  # noqa: E402
from speed_accuracy import brief, cached_initial, code_version, protocol_loop, scene_for, SolverEq  # noqa: E402

ROWS = []
FIELDS = ["section", "case", "parameter", "value", "outcome", "converged", "steps", "seconds",
          "max_force", "true_max_force", "stress_error", "shifts", "shifted_equilibria", "saddles",
          "backtracks", "max_iterations", "equilibria", "n_reached", "lambda_min", "message", "notes"]


def log(*a):
    print(*a, flush=True)


def add(**kw):
    ROWS.append(kw)
    return kw


def true_max_force(net):
    _, F = mech.energy_forces(net.pos, net, mech.PairList(net))
    return mech.max_force(F)


def stress(net, plist=None):
    return mech.particle_stress(net, plist=plist)


def lowest_eigs(net, k=5):
    """Lowest eigenvalues of the full Hessian (dense; 2N = 1024)."""
    H = mech.hessian(net).toarray()
    return np.linalg.eigvalsh(H)[:k]


def is_minimum(net, shift=1e-9):
    """True when the Hessian, with one disk pinned (the translations), is positive definite up to ``shift``.

    A supernodal CHOLMOD Cholesky (LL^T: it fails on an indefinite matrix) of ``H + shift I``, or,
    without scikit-sparse, a dense eigenvalue check.  Deliberately not agf_net's SPDSolver, whose
    simplicial mode (LDL^T) does not detect indefiniteness.  False means a stationary point with a
    direction of negative curvature (a saddle), not a minimum.
    """
    H = mech.hessian(net).tocsc()
    pl = mech.PairList(net)
    _, _, _, on = mech._geometry(net.pos, net, pl)
    pin = int(np.argmax(np.bincount(pl.pairs[on].ravel(), minlength=net.n)))
    keep = np.setdiff1d(np.arange(2 * net.n), [2 * pin, 2 * pin + 1])
    Hp = H[keep][:, keep]
    try:
        from sksparse import cholmod
    except Exception:  # noqa: BLE001
        return bool(np.linalg.eigvalsh(Hp.toarray())[0] > -shift)
    try:
        cholmod.cholesky(sp.tril(Hp).tocsc(), beta=shift, mode="supernodal")
        return True
    except cholmod.CholmodNotPositiveDefiniteError:
        return False


def spd_solver_detects_indefinite():
    """Does agf_net's SPDSolver raise on an indefinite matrix (Newton's only indefiniteness test)?"""
    A = sp.csc_matrix(np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, -1.0]]))
    solver = SPDSolver()
    try:
        solver.factorize(sp.tril(A).tocsc() if solver.lower_only else A, None, 0.0)
        return False
    except NotPositiveDefinite:
        return True


def omega_max(net, masses):
    H = mech.hessian(net)
    minv = np.repeat(1.0 / np.sqrt(masses), 2)
    A = H.multiply(minv[:, None]).multiply(minv[None, :]).tocsr()
    lam = spla.eigsh(A, k=1, which="LA", return_eigenvectors=False, tol=1e-8)[0]
    return float(np.sqrt(lam))


class Recorder(SolverEq):
    """SolverEq that keeps every result's convergence, iterations, shifts and backtracks."""

    def __init__(self, solver):
        super().__init__(solver)
        self.records = []

    def __call__(self, net):
        res = self.solver.minimize(net)
        self.count += 1
        self.iterations += res.iterations
        self.residuals.append(float(res.max_force))
        rec = {"n": int(np.sum(net.state == 2)), "converged": bool(res.converged),
               "iterations": res.iterations, "shifts": len(res.stats.get("shifts", [])),
               "backtracks": res.stats.get("line_search_backtracks", 0), "message": res.message,
               "max_force": res.max_force, "input": net,
               "unshifted_last": res.stats.get("unshifted_last"), "chord_steps": res.stats.get("chord_steps", 0)}
        self.records.append(rec)
        if not res.converged:
            self.unconverged += 1
            self.messages.append(brief(res.message, 160))
        plist = getattr(self.solver, "pair_list", None)
        return res.network, stress(res.network, plist)


# ----------------------------------------------------------------------------------------------
def section_md(state, eq_ref, m0, s_ref, quick):
    log("\n== A. damped MD: time-step scan")
    m_now = default_masses(state.diam)  # what masses=None gives for a constricted network
    w0 = omega_max(eq_ref, m0)
    w1 = omega_max(eq_ref, m_now)
    log(f"  omega_max = {w0:.3f} (initial masses), {w1:.3f} (masses from constricted diameters, "
        f"normalised by the smallest one)")
    add(section="md", case="omega_max", parameter="masses", value="initial", outcome=f"{w0:.4f}",
        notes=f"predicted dt limits: 2/omega = {2 / w0:.3f} (b=0), 1.82/omega = {1.82 / w0:.3f} (b=0.5, "
              f"harmonic, lightly damped)")
    add(section="md", case="omega_max", parameter="masses", value="from current diameters (masses=None)",
        outcome=f"{w1:.4f}", notes=f"2/omega = {2 / w1:.3f}; masses=None uses (d_i/d_min)^2 of the "
                                   f"constricted network: {m_now.min():.3g}..{m_now.max():.3g}")
    dts = [0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.2, 1.5, 2.0, 3.0]
    if quick:
        dts = [0.2, 0.6, 1.0, 2.0]
    out = {}
    for b in (0.5, 0.0):
        for dt in dts:
            maxsteps = int(min(90000, 4000 / dt)) if b > 0 else 5000
            t0 = time.perf_counter()
            res = DampedMDSolver(ftol=1e-6, dt=dt, damping=b, masses=m0, maxsteps=maxsteps).minimize(state)
            sec = time.perf_counter() - t0
            st = res.stats["stopped_by"]
            err = float(np.abs(stress(res.network) - s_ref).max()) if res.converged else math.nan
            outcome = "converged" if res.converged else st
            f_in, f_low = res.history[0], min(res.history)
            if st == "maxsteps" and res.max_force > 10 * f_low and res.max_force > 0.5 * f_in:
                # relaxed once, then a mode blew up and saturated below the energy guard
                outcome = "maxsteps, residual regrew (unflagged instability)"
            out[(b, dt)] = (outcome, res.iterations)
            add(section="md", case=f"b={b:g}", parameter="dt", value=dt, outcome=outcome,
                converged=res.converged, steps=res.iterations, seconds=sec, max_force=res.max_force,
                true_max_force=true_max_force(res.network), stress_error=err, message=brief(res.message, 160),
                notes=f"maxsteps {maxsteps}; lowest max|F| on the way {f_low:.2e}, final kinetic energy "
                      f"{res.stats['kinetic_energy']:.3g}, final energy {res.energy:.6g}; h*omega_max = {dt * w0:.2f}")
            log(f"  b={b:g} dt={dt:<5g} h*w={dt * w0:5.2f}: {outcome:<10} steps {res.iterations:>6} "
                f"max|F| {res.max_force:.2e} ({sec:.1f} s) {brief(res.message, 90)}")
            if b == 0.0 and dt >= 1.5 and outcome == "unstable" and out.get((b, dts[max(dts.index(dt) - 1, 0)]),
                                                                            ("",))[0] == "unstable":
                break  # well past the limit
    # with masses from the constricted diameters (masses=None): is the limit lower?
    for dt in ([0.6, 0.7, 0.8, 0.9] if not quick else [0.8]):
        res = DampedMDSolver(ftol=1e-6, dt=dt, damping=0.5, masses=None,
                             maxsteps=int(4000 / dt)).minimize(state)
        outcome = "converged" if res.converged else res.stats["stopped_by"]
        add(section="md", case="b=0.5 masses=None", parameter="dt", value=dt, outcome=outcome,
            converged=res.converged, steps=res.iterations, max_force=res.max_force,
            message=brief(res.message, 160), notes=f"h*omega_max(constricted masses) = {dt * w1:.2f}")
        log(f"  masses=None b=0.5 dt={dt}: {outcome} steps {res.iterations} {brief(res.message, 80)}")
    return out, w0


def largest_stable(out, b):
    ok = [dt for (bb, dt), (o, _) in out.items() if bb == b and o in ("converged", "maxsteps")]
    bad = [dt for (bb, dt), (o, _) in out.items() if bb == b and o not in ("converged", "maxsteps")]
    if b > 0:  # with damping, stable means it converged
        ok = [dt for (bb, dt), (o, _) in out.items() if bb == b and o == "converged"]
        bad = [dt for (bb, dt), (o, _) in out.items() if bb == b and o != "converged"]
    first_bad = min(bad) if bad else math.inf
    stable = [dt for dt in ok if dt < first_bad]
    return (max(stable) if stable else math.nan), first_bad


# ----------------------------------------------------------------------------------------------
def section_fire(state, s_ref, e_ref, eq_ref, quick):
    log("\n== B. FIRE settings")
    cases = [
        ("FIRE 2.0 defaults (dt 0.1, dt_max 1, max_step 0.1)", {}),
        ("dt_max 5", {"dt_max": 5.0}),
        ("dt_max 20", {"dt_max": 20.0}),
        ("dt 1, dt_max 10", {"dt": 1.0, "dt_max": 10.0}),
        ("dt 1, dt_max 10, max_step 10 (no cap)", {"dt": 1.0, "dt_max": 10.0, "max_step": 10.0}),
        ("dt 3, dt_max 30, max_step 30", {"dt": 3.0, "dt_max": 30.0, "max_step": 30.0}),
        ("dt 0.1, dt_max 1e3, max_step 1e3, f_inc 1.5", {"dt_max": 1e3, "max_step": 1e3, "f_inc": 1.5}),
        ("dt 50 fixed (dt_min = dt_max = 50), max_step 50", {"dt": 50.0, "dt_max": 50.0, "dt_min": 50.0,
                                                            "max_step": 50.0}),
        ("n_delay 0, alpha_start 0.9, f_alpha 1", {"n_delay": 0, "alpha_start": 0.9, "f_alpha": 1.0}),
        ("no backstep, no initial delay", {"backstep": False, "initial_delay": False}),
        ("FIRE 1.0 defaults", {"variant": "1.0"}),
        ("FIRE 1.0 dt 1, dt_max 10, max_step 10", {"variant": "1.0", "dt": 1.0, "dt_max": 10.0, "max_step": 10.0}),
    ]
    if quick:
        cases = cases[:2] + cases[5:8]
    for name, kw in cases:
        t0 = time.perf_counter()
        with np.errstate(all="ignore"):
            res = FIRESolver(ftol=1e-10, maxsteps=30000, **kw).minimize(state)
        sec = time.perf_counter() - t0
        fresh = true_max_force(res.network)
        err = float(np.abs(stress(res.network) - s_ref).max())
        u = state.box.minimum_image(res.network.pos - eq_ref.pos)
        u = u - u.mean(axis=0)
        umax = float(np.sqrt(np.max(np.einsum("ij,ij->i", u, u))))
        extra = f"; energy {res.energy:.10g} (Newton {e_ref:.10g}), max displacement from Newton's minimum {umax:.2e}"
        if res.converged:
            outcome = "converged" if fresh <= 1e-10 else "SILENT WRONG (converged but max|F| > ftol)"
            if fresh <= 1e-10 and err > 1e-6:
                lam = lowest_eigs(res.network)
                outcome = "converged to ANOTHER minimum"
                extra += f"; lowest Hessian eigenvalues there {', '.join(f'{e:.2e}' for e in lam)}"
        else:
            outcome = "not converged"
        add(section="fire", case=name, parameter=json.dumps(kw), value="", outcome=outcome,
            converged=res.converged, steps=res.iterations, seconds=sec, max_force=res.max_force,
            true_max_force=fresh, stress_error=err, message=brief(res.message, 160),
            notes=f"uphill {res.stats.get('uphill_steps')}, capped {res.stats.get('capped_steps')}, "
                  f"final dt {res.stats.get('final_dt'):.3g}" + extra)
        log(f"  {name:<52} {outcome:<14} {extra[2:]}")
        log(f"  {'':<52} {'':<14} steps {res.iterations:>6} max|F| {res.max_force:.2e} "
            f"|ds| {err:.1e} ({sec:.1f} s) {brief(res.message, 70)}")


# ----------------------------------------------------------------------------------------------
def section_newton(net0, netxy, quick):
    log("\n== C. Newton on indefinite / singular Hessians")
    det = spd_solver_detects_indefinite()
    add(section="newton", case="SPDSolver on an indefinite 3x3 matrix", parameter="detects indefiniteness",
        value=det, outcome="raises NotPositiveDefinite" if det else "ACCEPTS it (no error)",
        notes="Newton's shifts rely on this; CHOLMOD simplicial mode is LDL^T and succeeds on indefinite matrices")
    log(f"  SPDSolver raises on an indefinite matrix: {det}")
    cases = [
        ("factor 0.6, beta 1e4 (reference)", net0, dict(beta=1e4, factor=0.6, n_target=100)),
        ("factor 0.3, beta 1e4", net0, dict(beta=1e4, factor=0.3, n_target=100)),
        ("factor 0.2, beta 1e4", net0, dict(beta=1e4, factor=0.2, n_target=100)),
        ("factor 0.2, beta -1e4", net0, dict(beta=-1e4, factor=0.2, n_target=100)),
        ("periodic-xy, beta 1e4", netxy, dict(beta=1e4, factor=0.6, n_target=100, boundary="periodic-xy")),
        ("periodic-xy, beta -1e4, n=200", netxy, dict(beta=-1e4, factor=0.6, n_target=200,
                                                      boundary="periodic-xy")),
        ("periodic-xy, factor 0.3, beta -1e4", netxy, dict(beta=-1e4, factor=0.3, n_target=100,
                                                           boundary="periodic-xy")),
        ("beta -1e4, n=200 (periodic-x)", net0, dict(beta=-1e4, factor=0.6, n_target=200)),
        ("beta -10, n=200 (periodic-x)", net0, dict(beta=-10.0, factor=0.6, n_target=200)),
    ]
    if quick:
        cases = [cases[2], cases[4]]
    results = {}
    saddle_info = []
    for name, start, kw in cases:
        sc = scene_for(kw["beta"], 0, n_target=kw["n_target"], factor=kw["factor"],
                       boundary=kw.get("boundary", "periodic-x"))
        rec = Recorder(NewtonSolver(ftol=1e-12, certify_end=False))  # as in a run
        tr = protocol_loop(start, sc, rec, keep_frames=True)
        r = rec.records
        final = tr.snapshots[max(tr.snapshots)][1]
        # is every equilibrium a minimum? (one Cholesky each; the lowest eigenvalue where it is not)
        saddles = [k for k, fr in enumerate(tr.frames) if not is_minimum(fr[2])]
        for k in saddles:
            r[k]["saddle"] = True
        eigs = lowest_eigs(final)
        lam = float(eigs[0])
        shifts = sum(x["shifts"] for x in r)
        shifted = sum(1 for x in r if x["shifts"])
        fails = [x for x in r if not x["converged"]]
        note = (f"final state lowest eigenvalues {', '.join(f'{e:.2e}' for e in eigs)}; stop: {tr.stop_reason}; "
                f"equilibria that are NOT minima (saddles): {len(saddles)}")
        if saddles:
            k = saddles[0]
            w = lowest_eigs(tr.frames[k][2], 3)
            note += (f", first at n = {tr.frames[k][0]} (lowest eigenvalue {w[0]:.3g}; Newton's last step "
                     f"{'unshifted' if r[k]['unshifted_last'] else 'shifted or chord'}, "
                     f"{r[k]['shifts']} shifts)")
            # the same input relaxed by FIRE (inertial: rolls off a saddle) -- a lower-energy minimum?
            inp = r[k]["input"]
            fres = FIRESolver(ftol=1e-10, maxsteps=100000).minimize(inp)
            e_newton = mech.energy(tr.frames[k][2].pos, tr.frames[k][2], mech.PairList(tr.frames[k][2]))
            ds = float(np.abs(stress(fres.network) - tr.frames[k][3]).max())
            note += (f"; FIRE from the same input: converged {fres.converged}, energy {fres.energy:.8g} vs "
                     f"Newton's {e_newton:.8g}, max|dsigma| {ds:.3g}, a minimum: {is_minimum(fres.network)}")
            saddle_info.append((name, tr.frames[k][0], float(w[0]), fres.energy - e_newton, ds))
        for rr in r:
            rr["input"] = None
        if fails:
            note += f"; {len(fails)} equilibria not converged: {brief(fails[0]['message'], 100)}"
        add(section="newton", case=name, parameter="equilibria", value=len(r),
            outcome="all converged" if not fails else f"{len(fails)} not converged",
            converged=not fails, steps=sum(x["iterations"] for x in r), seconds=tr.seconds,
            max_force=max(x["max_force"] for x in r), shifts=shifts, shifted_equilibria=shifted,
            backtracks=sum(x["backtracks"] for x in r), max_iterations=max(x["iterations"] for x in r),
            equilibria=len(r), n_reached=tr.n_reached, lambda_min=lam, saddles=len(saddles),
            message=(brief(fails[0]["message"], 160) if fails else ""), notes=note)
        results[name] = (r, tr)
        log(f"  {name:<38} n={tr.n_reached:>3} ({tr.stop_reason}) eq {len(r)} fails {len(fails)} "
            f"max it {max(x['iterations'] for x in r)} shifts {shifts} in {shifted} eq, backtracks "
            f"{sum(x['backtracks'] for x in r)}, saddles {len(saddles)}, final lowest eigenvalue {lam:.2e} "
            f"({tr.seconds:.1f} s)")
        if saddles:
            log("     " + note.split("; equilibria that are NOT")[1][:400])
    # all disks grown 30% (strongly compressed, indefinite start) and a big single constriction
    eq0 = NewtonSolver(ftol=1e-12).minimize(net0).network
    starts = [("all disks grown 30%", replace(eq0, diam=eq0.diam * 1.3)),
              ("all active disks at factor 0.2 at once", replace(eq0, diam=np.where(eq0.state == ACTIVE,
                                                                                  0.2 * eq0.diam, eq0.diam)))]
    for name, st in starts:
        l0 = lowest_eigs(st)
        for maxiter in (100, 1000):
            solver = NewtonSolver(ftol=1e-12, maxiter=maxiter)
            t0 = time.perf_counter()
            res = solver.minimize(st)
            sec = time.perf_counter() - t0
            l1 = lowest_eigs(res.network) if res.converged else [math.nan] * 5
            mini = is_minimum(res.network) if res.converged else None
            add(section="newton", case=name, parameter="maxiter", value=maxiter,
                outcome="converged" if res.converged else "not converged", converged=res.converged,
                steps=res.iterations, seconds=sec, max_force=res.max_force,
                true_max_force=true_max_force(res.network), shifts=len(res.stats["shifts"]),
                backtracks=res.stats["line_search_backtracks"], lambda_min=float(l1[0]),
                saddles=(None if mini is None else int(not mini)),
                message=brief(res.message, 160),
                notes=f"lowest eigenvalue at the start {l0[0]:.3e}; at the end {', '.join(f'{e:.2e}' for e in l1)}"
                      + ("" if mini is None else f"; a minimum: {mini}"))
            log(f"  {name:<38} maxiter {maxiter}: converged {res.converged} it {res.iterations} shifts "
                f"{len(res.stats['shifts'])} backtracks {res.stats['line_search_backtracks']} "
                f"({sec:.1f} s) {brief(res.message, 60)}; start lambda_min {l0[0]:.2e}")
            if res.converged:
                break
    return results


# ----------------------------------------------------------------------------------------------
def section_linear(net0, quick):
    log("\n== D. linear variants on the reference's own states")
    factors = [0.95, 0.8, 0.6, 0.4, 0.3] if not quick else [0.8, 0.3]
    names = [10, 25, 50, 100]
    curves = {}
    for f in factors:
        sc = scene_for(1e4, 0, n_target=100, factor=f)
        sc["run"]["snapshots"] = names
        tr = protocol_loop(net0, sc, SolverEq(NewtonSolver(ftol=1e-12, certify_end=False)), keep_frames=True)
        le = LinearElasticNetwork(tr.frames[0][2])
        for nm in names:
            if nm not in tr.snapshots:
                continue
            k = tr.snapshots[nm][0]
            _, _, cur, s_ref = tr.frames[k]
            prev = tr.frames[k - 1][2]
            # one Newton step from the previous (exact) equilibrium
            one = OneStepSolver(ftol=1e-12)
            res = one.minimize(cur.with_positions(prev.pos))
            e1 = float(np.abs(stress(res.network, one.pair_list) - s_ref).max())
            r1 = true_max_force(res.network)
            # superposed loads on the n = 0 network
            pos = le.respond(cur.diam)
            s_le = le.stress(cur.diam)
            e2 = float(np.abs(s_le - s_ref).max())
            r2 = true_max_force(cur.with_positions(pos))
            # and the error of using the previous equilibrium's stresses unchanged (no relaxation)
            e0 = float(np.abs(stress(cur.with_positions(prev.pos)) - s_ref).max())
            for method, err, resid in (("linear (one step)", e1, r1), ("linear-elastic", e2, r2),
                                       ("no relaxation", e0, true_max_force(cur.with_positions(prev.pos)))):
                add(section="linear", case=method, parameter=f"factor {f:g}", value=nm, outcome="",
                    max_force=resid, stress_error=err, n_reached=tr.snapshots[nm][0],
                    notes=f"n = {tr.frames[k][0]} constricted")
                curves.setdefault((method, f), []).append((tr.frames[k][0], err, resid))
            log(f"  factor {f:<4g} n={nm:>3}: one-step |ds| {e1:.2e} resid {r1:.2e}; linear-elastic |ds| "
                f"{e2:.2e} resid {r2:.2e}; no relaxation |ds| {e0:.2e}")
    return curves


# ----------------------------------------------------------------------------------------------
def write_outputs(args, md_out, w0, newton_res, curves, elapsed):
    csv_path = Path(args.out + ".csv")
    with open(csv_path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS, extrasaction="ignore")
        w.writeheader()
        for r in ROWS:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) and math.isfinite(v) else
                            "" if isinstance(v, float) else v) for k, v in r.items()})
    log(f"wrote {csv_path}")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(13, 10))
    a = ax[0, 0]
    for b, col in ((0.5, "C0"), (0.0, "C3")):
        pts = sorted((dt, o, s) for (bb, dt), (o, s) in md_out.items() if bb == b)
        for dt, o, s in pts:
            mk = {"converged": "o", "maxsteps": "s", "unstable": "x"}.get(o, "^")
            a.scatter([dt], [max(s, 1)], marker=mk, color=col)
        a.plot([p[0] for p in pts], [max(p[2], 1) for p in pts], color=col, alpha=0.4, label=f"b = {b:g}")
    a.axvline(2 / w0, color="k", ls="--", lw=1, label=f"2/omega_max = {2 / w0:.2f}")
    a.axvline(1.82 / w0, color="k", ls=":", lw=1, label=f"1.82/omega_max = {1.82 / w0:.2f}")
    a.set_xscale("log")
    a.set_yscale("log")
    a.set_xlabel("MD time step dt")
    a.set_ylabel("MD steps (to max|F| <= 1e-6, or to the stop)")
    a.set_title("A. damped MD: o converged, s maxsteps, x unstable (reported)")
    a.legend(fontsize=8)

    a = ax[0, 1]
    fire = [r for r in ROWS if r["section"] == "fire"]
    y = np.arange(len(fire))
    cols = ["C2" if r["outcome"] == "converged" else "C3" for r in fire]
    a.barh(y, [max(r["steps"], 1) for r in fire], color=cols)
    a.set_yticks(y)
    a.set_yticklabels([textwrap.fill(r["case"], 40) for r in fire], fontsize=6.5)  # wrapped, not cut
    a.set_xscale("log")
    a.set_xlabel("FIRE steps (ftol 1e-10)\ngreen: converged to Newton's minimum; red: not converged, or "
                 "converged to another minimum", fontsize=8)
    a.set_title("B. FIRE settings")
    a.invert_yaxis()

    a = ax[1, 0]
    for k, (name, (recs, _)) in enumerate(newton_res.items()):
        ns = [x["n"] for x in recs]
        a.plot(ns, [x["iterations"] for x in recs], lw=1, color=f"C{k}", label=name)
        sh = [(x["n"], x["iterations"]) for x in recs if x["shifts"]]
        if sh:
            a.scatter(*zip(*sh), marker="*", s=40, color=f"C{k}")
        sad = [(x["n"], x["iterations"]) for x in recs if x.get("saddle")]
        if sad:
            a.scatter(*zip(*sad), marker="o", s=70, facecolors="none", edgecolors="r")
        bad = [(x["n"], x["iterations"]) for x in recs if not x["converged"]]
        if bad:
            a.scatter(*zip(*bad), marker="X", s=80, color="k")
    a.set_xlabel("constricted disks n")
    a.set_ylabel("Newton iterations per equilibrium")
    a.set_title("C. Newton runs (* Hessian shifted, red ring = converged to a saddle, X not converged)",
                fontsize=9)
    a.legend(fontsize=7)

    a = ax[1, 1]
    for (method, f), pts in sorted(curves.items(), key=lambda kv: (kv[0][0], -kv[0][1])):
        if method == "no relaxation":
            continue
        ls = "-" if method.startswith("linear (") else "--"
        fi = [0.95, 0.8, 0.6, 0.4, 0.3].index(f) if f in (0.95, 0.8, 0.6, 0.4, 0.3) else 0
        a.plot([p[0] for p in pts], [p[1] for p in pts], ls, marker="o", color=f"C{fi}",
               label=f"{method}, factor {f:g}")
    a.set_yscale("log")
    a.set_xlabel("constricted disks n")
    a.set_ylabel("max |sigma - sigma_newton| (same configuration)")
    a.set_title("D. linear variants: solid one Newton step, dashed linear-elastic")
    a.legend(fontsize=6, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.12))  # off the curves
    for x in ax.ravel():
        x.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    png = Path(args.out + ".png")
    fig.savefig(png, dpi=120)
    log(f"wrote {png}")

    # markdown
    b5, bad5 = largest_stable(md_out, 0.5)
    b0, bad0 = largest_stable(md_out, 0.0)
    L = ["# Stability map: where each equilibrium method fails, and how it says so", "",
         f"`validation/stability_map.py` ({elapsed:.0f} s on the shared 2-core machine). Scene: 512 disks, "
         f"packing seed 1, run seed 0; {code_version()}; see the script's docstring for the states used. "
         "Full data: `stability_map.csv`; figure: `stability_map.png`.", "",
         "## Summary", ""] + findings(md_out, w0) + ["",
         "## A. Damped MD time step", "",
         f"State: the reference run's n = 100 state (beta = 1e4) from its n = 99 equilibrium; "
         f"omega_max = {w0:.3f} (initial masses).", "",
         f"* b = 0.5: largest stable dt scanned **{b5:g}**, first unstable {bad5:g} "
         f"(predicted 1.82/omega_max = {1.82 / w0:.2f}, 2/omega_max = {2 / w0:.2f}).",
         f"* b = 0 (no damping): never converges (no dissipation: `maxsteps`), largest dt that stays "
         f"bounded {b0:g}, first unstable {bad0:g}.", "",
         "| b | dt | h omega_max | outcome | steps | max\\|F\\| | message |", "|---|---|---|---|---|---|---|"]
    for r in ROWS:
        if r["section"] == "md" and r["parameter"] == "dt":
            L.append(f"| {r['case']} | {r['value']:g} | {r['notes'].split('= ')[-1]} | {r['outcome']} | "
                     f"{r['steps']} | {r['max_force']:.2e} | {brief(r['message'], 110)} |")
    L += ["", "With masses from the constricted diameters (what `DampedMDSolver(masses=None)`, and so the run's "
          "`md` equilibrator, uses):", ""]
    for r in ROWS:
        if r["section"] == "md" and r["case"] == "omega_max":
            L.append(f"* omega_max with masses {r['value']}: {r['outcome']} ({r['notes']})")
    for r in ROWS:
        if r["section"] == "md" and r["case"] == "b=0.5 masses=None":
            L.append(f"* masses=None, b = 0.5, dt = {r['value']:g}: {r['outcome']}, {r['steps']} steps")
    slow = [r for r in ROWS if r["section"] == "md" and r["case"] == "b=0.5" and r["outcome"] == "converged"]
    if len(slow) >= 2:
        a, z = slow[0], slow[-1]
        L.append("")
        L.append(f"Cost: MD steps to 1e-6 scale as 1/dt ({a['steps']} at dt = {a['value']:g}, {z['steps']} at "
                 f"dt = {z['value']:g}: steps x dt = {a['steps'] * a['value']:.0f} vs {z['steps'] * z['value']:.0f}); "
                 f"the 2021 program's dt = 0.01 (the paper gives none) would need ~{a['steps'] * a['value'] / 0.01:.0f} steps for this one state.")
    L += ["", "## B. FIRE settings (ftol 1e-10, maxsteps 30000)", "",
          "| setting | outcome | steps | max\\|F\\| (fresh) | max\\|dsigma\\| vs Newton | message / counters |",
          "|---|---|---|---|---|---|"]
    for r in ROWS:
        if r["section"] == "fire":
            L.append(f"| {r['case']} | {r['outcome']} | {r['steps']} | {r['true_max_force']:.2e} | "
                     f"{r['stress_error']:.1e} | {brief(r['message'], 90)}; {r['notes']} |")
    det = [r for r in ROWS if r["section"] == "newton" and r["case"].startswith("SPDSolver")]
    L += ["", "## C. Newton (ftol 1e-12)", ""]
    if det:
        L += [f"agf_net's SPDSolver (Newton's only indefiniteness detector) on an indefinite 3x3 matrix: "
              f"**{det[0]['outcome']}**.", ""]
    L += [
          "| case | equilibria | n reached | outcome | max it | shifts (equilibria shifted) | backtracks | "
          "saddle equilibria | lowest eigenvalue at end | notes |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in ROWS:
        if r["section"] == "newton" and r["parameter"] == "equilibria":
            L.append(f"| {r['case']} | {r['equilibria']} | {r['n_reached']} | {r['outcome']} | "
                     f"{r['max_iterations']} | {r['shifts']} ({r['shifted_equilibria']}) | {r['backtracks']} | "
                     f"{r['saddles']} | {r['lambda_min']:.2e} | {r['notes'][r['notes'].find('; stop'):][2:600]} |")
    L += ["", "Lowest eigenvalues: of the full Hessian (two translation zero modes, ~1e-15, included); "
          "'saddle' = the Hessian with one disk pinned is not positive definite (Cholesky of H + 1e-9 I fails).",
          "", "| start | maxiter | outcome | iterations | shifts | backtracks | max\\|F\\| | notes |",
          "|---|---|---|---|---|---|---|---|"]
    for r in ROWS:
        if r["section"] == "newton" and r["parameter"] == "maxiter":
            L.append(f"| {r['case']} | {r['value']} | {r['outcome']} | {r['steps']} | {r['shifts']} | "
                     f"{r['backtracks']} | {r['max_force']:.1e} | {brief(r['notes'], 140)} |")
    L += ["", "## D. Linear-response variants on the reference's own states (beta = 1e4)", "",
          "max|dsigma| vs exact Newton / residual max|F| of the full model:", "",
          "| factor | n | one Newton step | linear-elastic | no relaxation (previous positions) |",
          "|---|---|---|---|---|"]
    lin = {}
    for r in ROWS:
        if r["section"] == "linear":
            lin[(r["parameter"], r["value"], r["case"])] = r
    for f in sorted({k[0] for k in lin}, key=lambda s: -float(s.split()[1])):
        for nm in sorted({k[1] for k in lin if k[0] == f}):
            cells = []
            for m in ("linear (one step)", "linear-elastic", "no relaxation"):
                r = lin.get((f, nm, m))
                cells.append(f"{r['stress_error']:.2e} / {r['max_force']:.1e}" if r else "")
            L.append(f"| {f.split()[1]} | {nm} | " + " | ".join(cells) + " |")
    Path(args.out + ".md").write_text("\n".join(L) + "\n")
    log(f"wrote {args.out}.md")


def findings(md_out, w0):
    out = []
    b5, bad5 = largest_stable(md_out, 0.5)
    sig = [r for r in ROWS if r["section"] == "md" and r["case"] == "b=0.5" and r["value"] == bad5]
    upto = (f"stable and converging up to dt = {b5:g} (h omega_max = {b5 * w0:.2f})" if math.isfinite(b5)
            else "not converged at the smallest time step scanned")
    out.append(f"* **Damped MD (b = 0.5)**: {upto}; "
               f"at dt = {bad5:g}: {sig[0]['outcome'] if sig else '?'} ({brief(sig[0]['message'], 200) if sig else ''}). "
               "Far beyond the limit the energy guard fires within a few steps (`stopped_by = unstable`, "
               "the last finite checked state returned).")
    lim = [r for r in ROWS if r["section"] == "md" and "linear stability limit" in str(r.get("message", ""))]
    if lim:
        out.append("* **Just beyond the limit** (" + ", ".join(f"{r['case']}, dt = {r['value']:g}" for r in lim)
                   + ") the unstable mode saturates below the energy guard; the run ends at `maxsteps` and "
                   "is labelled `unstable` because dt * omega_max (Lanczos on the mass-weighted "
                   "Hessian of the first and last states) exceeds the scheme's linear stability limit.")
    nobad = [r for r in ROWS if r["section"] == "md" and r["outcome"].startswith("maxsteps, residual regrew")]
    if nobad:
        out.append("* **Gap in the MD guard**: " + "; ".join(
            f"{r['case']}, dt = {r['value']:g}: relaxed to max|F| ~ {r['notes'].split('on the way ')[1].split(',')[0]}"
            f" then a mode blew up and saturated (final max|F| {r['max_force']:.2g}), reported only as "
            "'no convergence in N MD steps'" for r in nobad)
                   + ". The guard (total energy > 2 x its lowest value) cannot fire in a prestressed "
                     "network, whose energy is mostly frozen prestress.")
    out.append("* **Undamped MD (b = 0)** never converges (reported by `maxsteps`); beyond "
               f"dt ~ {largest_stable(md_out, 0.0)[1]:g} the guard reports `unstable`.")
    fire_bad = [r for r in ROWS if r["section"] == "fire" and "ANOTHER" in r["outcome"]]
    fire_fail = [r for r in ROWS if r["section"] == "fire" and r["outcome"] == "not converged"]
    if fire_bad:
        out.append("* **FIRE, silent wrong answers**: " + "; ".join(
            f"'{r['case']}' converged (max|F| <= 1e-10, a true minimum) but with max|dsigma| = "
            f"{r['stress_error']:.2g} vs Newton" for r in fire_bad)
            + ". With no displacement cap, disks jump through each other and the network folds into a "
              "tangled state with many times the start energy; `converged` is True. The default max_step = 0.1 "
              "prevents it; FIRE has no energy check.")
    if fire_fail:
        out.append("* **FIRE, reported failures**: " + "; ".join(f"'{r['case']}': {brief(r['message'], 80)}"
                                                                for r in fire_fail))
    nw = [r for r in ROWS if r["section"] == "newton" and r["parameter"] == "equilibria"]
    if nw:
        fails = sum(0 if r["converged"] else 1 for r in nw)
        worst = max(nw, key=lambda r: r["shifts"])
        out.append(f"* **Newton**: {len(nw) - fails}/{len(nw)} protocol runs converged (max|F| <= 1e-12) at every "
                   f"equilibrium; shifted steps occur at every factor, 0.6 included, most for strong constrictions "
                   f"(most: '{worst['case']}', "
                   f"{worst['shifts']} shifts in {worst['shifted_equilibria']} equilibria, max "
                   f"{worst['max_iterations']} iterations of the 100 allowed).")
        det = [r for r in ROWS if r["section"] == "newton" and r["case"].startswith("SPDSolver")]
        if det and not det[0]["value"]:
            out.append("* **agf_net's SPDSolver accepts indefinite matrices**: with CHOLMOD in simplicial mode "
                       "(used below 5e4 unknowns) the factorisation is LDL^T and does not fail on a negative "
                       "pivot, so NotPositiveDefinite is never raised and Newton's Hessian shifts are triggered "
                       "only by failed line searches / non-descent directions.")
        sad = [r for r in nw if r["saddles"]]
        if sad:
            out.append("* **Newton converges to SADDLES (silent)**: " + "; ".join(
                f"'{r['case']}': {r['saddles']} of {r['equilibria']} equilibria are not minima"
                for r in sad)
                + ". `converged` is True (max|F| <= 1e-12) but the Hessian has a negative eigenvalue: a "
                  "compressed bond (two constricted disks pushed together) or a buckling mode; FIRE from the same "
                  "input rolls off to a lower-energy minimum with different stresses (table C). Newton has no "
                  "curvature check at the end.")
        ok = [r for r in nw if not r["saddles"]]
        if ok:
            out.append("* Every equilibrium was a true minimum in: " + ", ".join(f"'{r['case']}'" for r in ok) + ".")
    lin = [r for r in ROWS if r["section"] == "linear"]
    if lin:
        one = [r for r in lin if r["case"].startswith("linear (")]
        le = [r for r in lin if r["case"] == "linear-elastic"]
        fac = min({r["parameter"] for r in one}, key=lambda t: abs(float(t.split()[1]) - 0.6))
        f06 = [r["stress_error"] for r in one if r["parameter"] == fac]
        f06e = [r["stress_error"] for r in le if r["parameter"] == fac]
        out.append(f"* **Linear variants** (never 'converged', their residual is recorded): at {fac} one "
                   f"Newton step errs by max|dsigma| {min(f06):.2g}-{max(f06):.2g}, the linear-elastic network "
                   f"by {min(f06e):.2g}-{max(f06e):.2g} (growing with n); the linear-elastic error grows steeply "
                   f"with the constriction strength, the one-step error less so (see D).")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a few cases of each section (smoke test)")
    ap.add_argument("--out", default=str(HERE / "stability_map"))
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    net0 = cached_initial(512)
    netxy = cached_initial(512, boundary="periodic-xy")
    m0 = default_masses(net0.diam)
    # the MD / FIRE state: one protocol step of the reference run (n = 99 -> 100, beta = 1e4)
    sc = scene_for(1e4, 0, n_target=100)
    ref = protocol_loop(net0, sc, SolverEq(NewtonSolver(ftol=1e-12, certify_end=False)), keep_frames=True)
    k = ref.snapshots[100][0]
    state = ref.frames[k][2].with_positions(ref.frames[k - 1][2].pos)
    eq_ref, s_ref = ref.frames[k][2], ref.frames[k][3]
    log(f"state: n = {ref.frames[k][0]} constricted, input max|F| = {true_max_force(state):.3e}")
    md_out, w0 = section_md(state, eq_ref, m0, s_ref, args.quick)
    e_ref = mech.energy(eq_ref.pos, eq_ref, mech.PairList(eq_ref))
    section_fire(state, s_ref, e_ref, eq_ref, args.quick)
    newton_res = section_newton(net0, netxy, args.quick)
    curves = section_linear(net0, args.quick)
    elapsed = time.perf_counter() - t0
    write_outputs(args, md_out, w0, newton_res, curves, elapsed)
    log(json.dumps({"rows": len(ROWS), "seconds": round(elapsed, 1)}))


if __name__ == "__main__":
    main()
