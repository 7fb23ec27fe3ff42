"""Minimisers of a network's energy; all return :class:`MinimizeResult`.

``relax(net, method=...)`` is the one entry point; every method uses the same
convergence measure, ``max_i |F_i| <= ftol``.
"""
from __future__ import annotations

import numbers

from ..blas import single_threaded
from ..errors import ConvergenceError, InputError
from .fire import FIRESolver
from .lbfgs import LBFGSSolver
from .linear import OneStepSolver
from .md import DampedMDSolver
from .newton import NewtonSolver
from .result import MinimizeResult

METHODS = {"newton": NewtonSolver, "lbfgs": LBFGSSolver, "linear": OneStepSolver, "fire": FIRESolver, "md": DampedMDSolver}


def register(name, cls):
    METHODS[name] = cls


def make_solver(method: str = "newton", **options):
    """A reusable solver object for ``method`` (keeps factorisations between calls)."""
    try:
        cls = METHODS[method]
    except KeyError:
        raise InputError(f"unknown method {method!r}; choose from {', '.join(sorted(METHODS))}") from None
    return cls(**options)


@single_threaded()
def relax(net, method: str = "newton", ftol: float = 1e-12, raise_on_failure: bool = False,
          **options) -> MinimizeResult:
    """Mechanical equilibrium of ``net``.

    Parameters
    ----------
    net : Network
    method : str
        ``"newton"`` (default) or any registered method (``"fire"``, ``"md"``, ...).
    ftol : float
        Tolerance on ``max_i |F_i|``.
    raise_on_failure : bool
        Raise :class:`ConvergenceError` instead of returning ``converged=False``.

    Raises
    ------
    InputError
        ``net`` is not a :class:`~agf_net.network.Network`, two disks coincide, ``ftol`` is
        not a positive number, or an option is unknown or out of range.

    Notes
    -----
    A disk with a single bond and an unstressed mechanism are zero modes: the end point
    along them depends on where the minimiser starts (and, for a reused solver object,
    on its earlier calls, which also set the rigid translation through the pinned disk);
    energies and stresses agree to within the tolerance (not bit for bit).  Runs with
    one BLAS thread (:func:`agf_net.blas.single_threaded`), so the result does not
    depend on the thread count.

    Examples
    --------
    Three disks in a periodic chain, bonded, one pulled out of line:

    >>> import numpy as np
    >>> from agf_net import Box, Network, build_bonds
    >>> pos = np.array([[0.5, 2.0], [1.5, 2.1], [2.5, 2.0]])
    >>> box = Box([3.0, 6.0])
    >>> net = Network(pos, np.ones(3), build_bonds(pos, np.ones(3), box), box)
    >>> res = relax(net)
    >>> res.converged, res.max_force <= 1e-12, res.iterations > 0
    (True, True, True)
    """
    from ..io import reject_coincident
    from ..network import Network

    if not isinstance(net, Network):
        raise InputError(f"relax expects an agf_net.Network, got {type(net).__name__}")
    if isinstance(ftol, bool) or not isinstance(ftol, numbers.Real) or not ftol > 0:
        raise InputError(f"ftol must be a positive number, got {ftol!r}")
    reject_coincident(net)  # (Network() accepts them: the check is O(N log N), not on the hot path)
    res = make_solver(method, ftol=ftol, **options).minimize(net)
    if raise_on_failure and not res.converged:
        where = "" if "max|F|" in res.message else (f" after {res.iterations} iterations "
                                                     f"(max|F| = {res.max_force:.3e})")
        raise ConvergenceError(f"{method}: {res.message}{where}", res)
    return res


CONTINUE_ITERATIONS = 1000  # Newton iterations of the fallback's first stage


def fallback(net, failed: MinimizeResult, ftol: float, progress=None) -> tuple[MinimizeResult, dict]:
    """The robust alternative where a method failed, the cheaper stage first.

    1. Newton from the failed end point (if it is finite, else from ``net``) for up to
       ``CONTINUE_ITERATIONS`` iterations: enough where Newton only ran out of iterations or
       another method stopped short.  Random, heavily overlapping starts of 256 disks
       (``validation/bench_fallback.py``): 16 of 20 need more than Newton's default 100
       iterations; all 16 converge within 600 more, in 2.4 s altogether, where FIRE + Newton
       took 79 s (FIRE's 400 to 100,000 steps), to the same energies in 14 of the 16.
    2. Only if that fails: FIRE to ``max(ftol, 1e-6)``, then a fresh Newton (500 iterations,
       trust radius 0.1) to ``ftol``, from the failed end point (as in step 1).

    Costlier than the method alone, so used only after a failure, and said: the returned
    record (method, failure, residual, the stages tried, their steps, converged, seconds) is
    what callers report.  The result may still be unconverged.  ``progress``: FIRE's
    observer (see :class:`FIRESolver`).
    """
    import time

    import numpy as np

    t0 = time.perf_counter()
    start = failed.network if np.isfinite(failed.max_force) else net
    res = NewtonSolver(ftol=ftol, maxiter=CONTINUE_ITERATIONS).minimize(start)
    record = {"method": failed.method, "failure": failed.message, "residual": float(failed.max_force),
              "fallback": f"newton({CONTINUE_ITERATIONS})", "continued_iterations": res.iterations,
              "fire_steps": 0, "newton_iterations": 0}
    if not res.converged:
        fire = FIRESolver(ftol=max(ftol, 1e-6), progress=progress).minimize(start)
        base = fire.network if np.isfinite(fire.max_force) else net
        res = NewtonSolver(ftol=ftol, maxiter=500, max_step=0.1).minimize(base)
        record.update({"fallback": record["fallback"] + ", then fire(1e-6) + newton",
                       "fire_steps": fire.iterations, "newton_iterations": res.iterations})
    record.update({"converged": bool(res.converged), "seconds": time.perf_counter() - t0})
    if res.converged:
        res.message += " (after fallback)"
    return res, record


__all__ = ["relax", "make_solver", "register", "fallback", "MinimizeResult", "NewtonSolver", "METHODS"]
