"""L-BFGS (SciPy) on the network energy: a cheap first-order stage for far-from-equilibrium states.

Used by the packing generator to remove the large overlaps of random initial
positions before Newton takes over; also available as ``relax(method="lbfgs")``.
SciPy's own stopping tests are disabled: convergence is ``max_i |F_i| <= ftol``
as for every agf-net minimiser (in practice L-BFGS stalls near 1e-9: 3.7e-9 on the tests' 64-disk
lattice, 1.3e-9 on the default network).  The result is the evaluated point of smallest
max|F| (line-search trial points included), and ``history`` the running best of max|F| over
the evaluations, not one entry per iteration's end point.  Like FIRE and MD, a result that ends
above its starting energy is reported not converged (:func:`checks.ended_uphill`).
"""
from __future__ import annotations

import time

import numpy as np
from scipy.optimize import minimize

from .. import mechanics as mech
from ..network import Network
from . import checks
from .result import MinimizeResult, check_options, step_count


class _Converged(Exception):
    pass


class LBFGSSolver:
    method = "lbfgs"

    def __init__(self, ftol: float = 1e-12, maxiter: int = 20000, memory: int = 20, skin: float = 0.3,
                 certify: bool = True):
        self.ftol = float(ftol)
        self.certify = bool(certify)  # the packing's quenches turn it off (their states are not final)
        self.maxiter = step_count(maxiter, "maxiter", 20000)
        self.memory = step_count(memory, "memory", 20)
        self.skin = float(skin)
        check_options(positive={"ftol": self.ftol, "memory": self.memory},
                      nonnegative={"maxiter": self.maxiter, "skin": self.skin})

    def minimize(self, net: Network) -> MinimizeResult:
        t0 = time.perf_counter()
        plist = mech.PairList(net, skin=self.skin)
        n = net.n
        history = []
        best = {}

        def fun(x):
            pos = x.reshape(n, 2)
            plist.update(pos)
            E, F = mech.energy_forces(pos, net, plist)
            fm = mech.max_force(F)
            best.setdefault("E0", E)  # the starting energy
            if "fmax" not in best or fm < best["fmax"]:
                best.update(x=x.copy(), E=E, fmax=fm)
            if fm <= self.ftol:
                raise _Converged
            return E, -F.ravel()

        def callback(xk):
            history.append(best["fmax"])

        message = ""
        iters = 0
        try:
            fun(net.pos.ravel())  # the initial state: history[0], and nothing to do if it is stationary
            history.append(best["fmax"])
            if self.maxiter == 0:  # SciPy would still evaluate (and this keep) a line-search point
                message = f"no convergence in 0 L-BFGS iterations (max|F| = {best['fmax']:.3e})"
            else:
                out = minimize(fun, net.pos.ravel(), jac=True, method="L-BFGS-B", callback=callback,
                               options={"maxiter": self.maxiter, "maxcor": self.memory, "ftol": 0.0,
                                        "gtol": 0.0, "maxls": 50, "maxfun": 4 * self.maxiter})
                iters = int(out.nit)
                message = (f"not converged: L-BFGS stopped after {iters} iterations at max|F| = "
                           f"{best['fmax']:.3e} (SciPy: {out.message})")
        except _Converged:
            iters = len(history)  # the completed iterations (history[0] is the start), + the last
        if not history or history[-1] != best["fmax"]:
            history.append(best["fmax"])  # the end state (or a stationary start) closes the history
        pos = best["x"].reshape(n, 2)
        converged = best["fmax"] <= self.ftol
        if converged:
            message = "converged" if iters else "already at equilibrium"
        res = MinimizeResult(net.with_positions(pos), float(best["E"]), float(best["fmax"]), iters,
                             bool(converged), message, history, self.method,
                             {"seconds": time.perf_counter() - t0})
        if not checks.ended_uphill(res, best["E0"]) and self.certify:
            checks.certify_minimum(res)
        return res
