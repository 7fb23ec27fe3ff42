"""The one result type of every minimiser."""
from __future__ import annotations

from dataclasses import dataclass, field

import math
import numbers

import numpy as np

from ..errors import InputError


def check_options(positive: dict = None, nonnegative: dict = None) -> None:
    """InputError for a solver option that would make it wrong or meaningless: the values of
    ``positive`` must be > 0, those of ``nonnegative`` >= 0, all finite (``ftol`` may be inf,
    as for a solver used only to certify).  E.g. a negative skin would drop overlapping
    contacts from the pair list."""
    for values, bound in ((positive or {}, "> 0"), (nonnegative or {}, ">= 0")):
        for name, v in values.items():
            ok = (v > 0 if bound == "> 0" else v >= 0) and (math.isfinite(v) or (name == "ftol" and v == math.inf))
            if not ok:
                raise InputError(f"{name} must be {bound} and finite, got {v}")


def step_count(value, name: str, default: int) -> int:
    """A step cap such as ``maxiter``: a non-negative integer (``None``: ``default``); anything
    else -- 1.5, "10", nan, inf, True -- is an :class:`InputError` (it was cut, parsed or raised
    OverflowError)."""
    if value is None:
        return int(default)
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise InputError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


@dataclass
class MinimizeResult:
    """Outcome of a minimisation.

    Attributes
    ----------
    network : Network
        The input network with the final positions.
    energy : float
    max_force : float
        ``max_i |F_i|`` at the final positions (the convergence measure).
    iterations : int
    converged : bool
        ``max_force <= ftol``; for Newton also a minimum (a stationary point whose
        Hessian is not positive definite is reported as not converged).
    message : str
    history : list of float
        ``max_force`` after every iteration, starting with the initial state (damped MD:
        at every force check, i.e. every ``check_every`` steps).
    method : str
    stats : dict
        Method-specific counters (factorisations, shifts, fallbacks, seconds, ...).
    """

    network: object
    energy: float
    max_force: float
    iterations: int
    converged: bool
    message: str
    history: list = field(default_factory=list)
    method: str = ""
    stats: dict = field(default_factory=dict)

    def __repr__(self) -> str:  # one line; the history can have 10^5 entries
        return (f"MinimizeResult(method={self.method!r}, converged={self.converged}, "
                f"energy={self.energy:.12g}, max_force={self.max_force:.3e}, "
                f"iterations={self.iterations}, message={self.message!r}, "
                f"history=[{len(self.history)} values], network={self.network!r})")

    @property
    def positions(self) -> np.ndarray:
        return self.network.pos

    @property
    def at_saddle(self) -> bool:
        """Certified a saddle (by any method, also a stationary start): that is the answer, not
        a failure that another method from the same state could mend (leaving it needs a kick)."""
        return "not a minimum" in self.message or "saddle point" in self.message

    def summary(self) -> dict:
        return {
            "method": self.method,
            "converged": bool(self.converged),
            "max_force": float(self.max_force),
            "iterations": int(self.iterations),
            "energy": float(self.energy),
            "message": self.message,
        }


def not_as_written(res: MinimizeResult, wrapped_force: float, again: MinimizeResult) -> MinimizeResult:
    """The answer where an equilibrium meets ftol only with unwrapped positions: files hold
    wrapped ones (:func:`agf_net.mechanics.wrapped_max_force`), and ``again``, the method
    re-run from the wrapped positions (and, in a run, the fallback), did not converge or was not
    certified a minimum.  Not converged, with the wrapped
    state and its max|F| ``wrapped_force``, so that the caller says so (never a file quietly
    above ftol)."""
    from dataclasses import replace

    from ..mechanics import net_energy_forces

    net = res.network
    wrapped = net.with_positions(net.box.wrap(net.pos))
    return replace(res, network=wrapped, energy=float(net_energy_forces(wrapped)[0]),
                   max_force=float(wrapped_force), converged=False,
                   iterations=res.iterations + again.iterations,
                   message=f"converged unwrapped (max|F| = {res.max_force:.3e}), but wrapping the positions "
                           f"into the box, as files hold them, gives max|F| = {wrapped_force:.3e}, and "
                           f"{again.method} from there " + (f"did not converge ({again.message})" if not again.converged
                                                             else "ended where it was not certified a minimum"))
