"""Post-checks shared by the first-order minimisers (FIRE, damped MD, L-BFGS).

``max_i |F_i| <= ftol`` says a state is stationary, not that it is a minimum
reached downhill from the input.  Two cheap checks turn the silent failures of
first-order methods into reported ones:

* :func:`ended_uphill` -- a minimiser that ends above its starting energy did not
  minimise (e.g. FIRE with a huge time step folds the network into a tangled
  stationary state).  O(1), always on.
* :func:`certify_minimum` -- one Cholesky factorisation of the pinned Hessian at
  the end point (:meth:`NewtonSolver.certify`): a stationary point with a
  negative eigenvalue below ``-max(1e-10 max|H_ii|, 10 max|F|)`` is a saddle (e.g.
  a straight compressed chain reached from a symmetric start); eigenvalues
  between that and zero are what a residual ``max|F|`` next to a mechanism of
  the minimum gives (see :meth:`NewtonSolver.certify`).  One factorisation, cheap
  next to the thousands of force evaluations of a first-order method.

Both mark the result as not converged and say why in its message.
"""
from __future__ import annotations

import numpy as np

from .result import MinimizeResult

EPS = np.finfo(float).eps


def ended_uphill(res: MinimizeResult, start_energy: float) -> bool:
    """True (and the result marked not converged) if it ended above ``start_energy``."""
    noise = 64 * EPS * max(abs(start_energy), abs(res.energy), 1e-300)
    if res.converged and res.energy > start_energy + noise:
        res.converged = False
        res.message = (f"ended above its starting energy ({start_energy:.6g} -> {res.energy:.6g}): "
                       "not a minimisation (FIRE and MD: time step too large? the network may have folded)")
        return True
    return False


def certify_minimum(res: MinimizeResult) -> bool:
    """Cholesky certificate of a converged result; a saddle is marked not converged."""
    if not res.converged:
        return False
    from .newton import NewtonSolver

    ok = NewtonSolver(ftol=np.inf).certify(res)
    if not ok:
        res.converged = False
        where = "converged to a saddle point" if res.iterations else "the start is a saddle point"
        res.message = (f"{where}: the Hessian is not positive definite there "
                       f"(max|F| = {res.max_force:.3e})")
    return ok
