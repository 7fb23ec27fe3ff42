"""Minimisers of a network's energy; all return :class:`MinimizeResult`.

``relax(net, method=...)`` is the one entry point; every method uses the same
convergence measure, ``max_i |F_i| <= ftol``.
"""
from __future__ import annotations

import functools
import inspect
import numbers

import numpy as np

from ..blas import single_threaded
from ..errors import ConvergenceError, InputError
from .fire import FIRESolver
from .lbfgs import LBFGSSolver
from .linear import OneStepSolver
from .md import DampedMDSolver
from .newton import NewtonSolver
from .result import MinimizeResult, not_as_written

METHODS = {"newton": NewtonSolver, "lbfgs": LBFGSSolver, "linear": OneStepSolver, "fire": FIRESolver, "md": DampedMDSolver}


def register(name, cls):
    METHODS[name] = cls


def make_solver(method: str = "newton", **options):
    """A reusable solver object for ``method`` (keeps factorisations between calls)."""
    try:
        cls = METHODS[method]
    except KeyError:
        raise InputError(f"unknown method {method!r}; choose from {', '.join(sorted(METHODS))}") from None
    known = _option_names(cls)
    for name in options:
        if known is not None and name not in known:
            raise InputError(f"unknown option {name!r} for method {method!r}; known: {', '.join(sorted(known))}")
    return cls(**options)


@functools.lru_cache(maxsize=None)
def _option_names(cls) -> frozenset | None:
    """The keyword options of ``cls(...)``, following ``**kw`` passed on to a base class; None
    where that cannot be told (a registered factory, or ``**kw`` that reaches ``object``)."""
    if not isinstance(cls, type):
        return None
    names = set()
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if klass is object:
            return None  # every class so far took **kw: they may take anything
        if init is None:
            continue
        params = list(inspect.signature(init).parameters.values())
        names |= {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)} - {"self"}
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            return frozenset(names)
    return None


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


CONTINUE_ITERATIONS = 1000  # Newton iterations of the fallback's first stage, at most
CONTINUE_BLOCK = 100  # ... in blocks, each of which must lower max|F| by CONTINUE_GAIN
CONTINUE_GAIN = 0.8


def _progressing(history, block: int = CONTINUE_BLOCK) -> bool:
    """Did the last ``block`` steps of a residual history lower it to ``CONTINUE_GAIN`` or less?"""
    return len(history) <= block or history[-1] <= CONTINUE_GAIN * history[-1 - block]


def _continue_newton(start, failed: MinimizeResult, ftol: float):
    """The fallback's first stage: Newton from ``start`` in blocks of ``CONTINUE_BLOCK``
    iterations while each block lowers max|F| by 20 % or more (the failed Newton's own last
    block too), at most ``CONTINUE_ITERATIONS`` in all.  Returns ``(result or None, iterations)``."""
    if failed.method == "newton" and not _progressing(failed.history):
        return None, 0
    solver = NewtonSolver(ftol=ftol, maxiter=CONTINUE_BLOCK)
    res, done = None, 0
    cur = start
    while done < CONTINUE_ITERATIONS:
        res = solver.minimize(cur)
        done += res.iterations
        # go on only from a block that ran out of iterations while progressing (not from a
        # saddle, a failed line search or a stationary start, which end a block early)
        if res.converged or res.iterations < CONTINUE_BLOCK or not _progressing(res.history):
            break
        cur = res.network
    return res, done


def _fallback_start(net, failed: MinimizeResult):
    """Where the fallback starts: the failed end point, or ``net`` where that is not finite or
    went uphill (a helper's find: FIRE diverged at disks of diameter 1e-3 to E = 203 from 4.3,
    and the fallback from there failed after 116 s where Newton from the input takes 2 s)."""
    if not (np.isfinite(failed.max_force) and np.isfinite(failed.energy)):
        return net
    from ..mechanics import net_energy_forces

    return net if failed.energy > net_energy_forces(net)[0] else failed.network


def fallback(net, failed: MinimizeResult, ftol: float, progress=None) -> tuple[MinimizeResult, dict]:
    """The robust alternative where a method failed, the cheaper stage first.

    1. Newton from the failed end point (unless it is not finite or lies above the input's
       energy, as a diverged FIRE or MD leaves it: then from ``net``), continued while
       it makes progress: in blocks of ``CONTINUE_BLOCK`` (100) iterations, each of which must
       lower max|F| by 20 % or more (and so must the failed Newton's last 100), at most
       ``CONTINUE_ITERATIONS`` (1000).  Measured (``validation/bench_fallback.py``): of 20
       random, heavily overlapping starts of 256 disks, 16 need more than Newton's default
       100 iterations, and continuing Newton converges all 16, 35x quicker than FIRE + Newton
       (2.3 s against 81 s); in jammed packings of 2048 disks with diameters grown 1.3-1.4x
       Newton creeps (max|F| flat for 300 iterations) and FIRE is quicker: the rule hands over
       to stage 2 at once where the failed run made no progress, and after one block where it
       was slow (2.9x FIRE's time there).  Blocks of 50 that must halve max|F| never cost more
       than FIRE but gave up on 5 of the 16 random starts (1.4x quicker than FIRE, not 35x).
    2. Unless stage 1 converged: FIRE to ``max(ftol, 1e-6)``, then a fresh Newton (500
       iterations, trust radius 0.1) to ``ftol``, from the failed end point (as in step 1).

    Costlier than the method alone, so used only after a failure, and said: the returned
    record (method, failure, residual, the stages, their iterations and steps, converged,
    seconds) is what callers report.  The result may still be unconverged.  ``progress``:
    FIRE's observer (see :class:`FIRESolver`).
    """
    import time

    t0 = time.perf_counter()
    start = _fallback_start(net, failed)
    res, continued = _continue_newton(start, failed, ftol)
    record = {"method": failed.method, "failure": failed.message, "residual": float(failed.max_force),
              "start": "input" if start is net else "failed end point",
              "fallback": "newton continued", "continued_iterations": continued,
              "fire_steps": 0, "newton_iterations": 0}
    if res is None or not res.converged:
        fire = FIRESolver(ftol=max(ftol, 1e-6), progress=progress).minimize(start)
        base = fire.network if np.isfinite(fire.max_force) else net
        res = NewtonSolver(ftol=ftol, maxiter=500, max_step=0.1).minimize(base)
        stages = "fire(1e-6) + newton"
        record.update({"fallback": f"newton continued, then {stages}" if continued else stages,
                       "fire_steps": fire.iterations, "newton_iterations": res.iterations})
    record.update({"converged": bool(res.converged), "seconds": time.perf_counter() - t0})
    if res.converged:
        res.message += " (after fallback)"
    return res, record


__all__ = ["relax", "make_solver", "register", "fallback", "MinimizeResult", "not_as_written", "NewtonSolver", "METHODS"]
