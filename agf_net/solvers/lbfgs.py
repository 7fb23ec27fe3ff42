"""L-BFGS (SciPy) on the network energy: a cheap first-order stage for far-from-equilibrium states.

Used by the packing generator to remove the large overlaps of random initial
positions before Newton takes over; also available as ``relax(method="lbfgs")``.
SciPy's own stopping tests are disabled: convergence is ``max_i |F_i| <= ftol``
as for every agf-net minimiser (in practice L-BFGS stalls near 1e-10).
"""
from __future__ import annotations

import time

import numpy as np
from scipy.optimize import minimize

from .. import mechanics as mech
from ..network import Network
from . import checks
from .result import MinimizeResult


class _Converged(Exception):
    pass


class LBFGSSolver:
    method = "lbfgs"

    def __init__(self, ftol: float = 1e-12, maxiter: int = 20000, memory: int = 20, skin: float = 0.3,
                 certify: bool = False):
        self.ftol = float(ftol)
        self.certify = bool(certify)  # off for the packing's quenches; relax() turns it on
        self.maxiter = int(maxiter)
        self.memory = int(memory)
        self.skin = float(skin)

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
            if not best or fm < best["fmax"]:
                best.update(x=x.copy(), E=E, fmax=fm)
            if fm <= self.ftol:
                raise _Converged
            return E, -F.ravel()

        def callback(xk):
            history.append(best["fmax"])

        message = ""
        try:
            out = minimize(fun, net.pos.ravel(), jac=True, method="L-BFGS-B", callback=callback,
                           options={"maxiter": self.maxiter, "maxcor": self.memory, "ftol": 0.0,
                                    "gtol": 0.0, "maxls": 50, "maxfun": 4 * self.maxiter})
            message = f"stopped: {out.message}"
            iters = int(out.nit)
        except _Converged:
            message = "converged"
            iters = len(history) + 1
        pos = best["x"].reshape(n, 2)
        converged = best["fmax"] <= self.ftol
        res = MinimizeResult(net.with_positions(pos), float(best["E"]), float(best["fmax"]), iters,
                             bool(converged), message if not converged else "converged", history,
                             self.method, {"seconds": time.perf_counter() - t0})
        if self.certify and iters:
            checks.certify_minimum(res)
        return res
