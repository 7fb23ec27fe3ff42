"""Cross-check of an externally computed equilibrium (MD, LAMMPS, HOOMD, ...) against Newton.

``check_equilibrium(net)`` reports the residual forces of the given state, the
Newton equilibrium reached from it, the displacement to it (rigid translation
removed when the network has translation zero modes), the particle-stress
differences, and whether the ranking of the most tensile and most compressed
active disks (which drive the protocol) changes.

The reference equilibrium is resolved to ``min(ftol, REFINE * max|F|)`` of the given
state (not below ten times the forces' round-off there), so that a state that already
meets ``ftol`` is still compared with something closer to the exact equilibrium than
itself; where Newton fails, the fallback of ``agf-net relax`` takes over (recorded in
``fallbacks``).  Where the equilibrium is not unique -- mechanisms, zero modes of the
Hessian besides the translations, such as a disk on a single bond or an unstressed
chain -- the end point along them depends on the minimiser: ``mechanism_disks`` counts
the disks that move in those modes (:func:`mechanism_disks`) and
``max_displacement_rigid`` leaves them out.

Verdicts, in order: ``"equilibrium"`` (max|F| of the given state <= ftol),
``"close to equilibrium"`` (stresses within ``CLOSE_STRESS`` = 1e-6 of the reference and
the same ordered top-k tensile and compressive active disks), ``"not an equilibrium;
protocol ranking unchanged"`` (the same rankings) and ``"not an equilibrium; protocol
ranking changes"``.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import mechanics as mech
from .blas import single_threaded
from .errors import ConvergenceError
from .network import ACTIVE, Network
from .solvers import fallback, relax
from .solvers.linalg import SPDSolver
from .solvers.newton import ROUNDOFF_REACH, certificate_slack

REFINE = 1e-3  # the reference equilibrium is resolved to this fraction of the given state's max|F|
# (but not below ROUNDOFF_REACH = 10 times the forces' round-off)
ZERO_MODE = 1e-9  # eigenvalues below this fraction of the median |H_ii| are zero modes (mechanisms),
# or below certificate_slack(net, max|F|) (its mechanisms' curvature at the residual force)
MECHANISM_WEIGHT = 1e-3  # a disk whose share of the zero modes exceeds this moves in them
CLOSE_STRESS = 1e-6  # "close to equilibrium": stresses within this of the reference
DENSE_BELOW = 400  # unknowns: dense eigenvalues below, shift-invert Lanczos above
DENSE_UP_TO = 8000  # unknowns: where Lanczos fails, dense eigenvalues up to this size


def _top(values, idx, k, largest=True):
    order = np.argsort(values[idx], kind="stable")
    sel = order[::-1][:k] if largest else order[:k]
    return idx[sel]


def reference_equilibrium(net: Network, ftol: float = 1e-12, max_force_input: float | None = None):
    """The Newton equilibrium that ``net`` is compared with: ``(result, tolerance, fallbacks)``.

    Resolved to ``min(ftol, max(REFINE * max|F|, ROUNDOFF_REACH * force_roundoff))``; where
    that fails (round-off), to ``ftol``; where Newton fails there, by the fallback of
    ``agf-net relax`` (:func:`agf_net.solvers.fallback`), recorded.  Raises
    :class:`ConvergenceError` when none converges (also at a saddle).  ``max_force_input``: the
    state's max|F| where the caller has it.
    """
    f_in = mech.max_force(mech.net_energy_forces(net)[1]) if max_force_input is None else max_force_input
    floor = ROUNDOFF_REACH * mech.force_roundoff(net)
    target = min(ftol, max(REFINE * f_in, floor))
    if not target > 0:
        target = ftol
    res = relax(net, method="newton", ftol=target)
    if not res.converged and target < ftol and not res.at_saddle:
        # the finer tolerance is beyond what Newton resolved here: go on from where it got to
        target = ftol
        start = res.network if np.isfinite(res.max_force) and res.max_force < f_in else net
        res = relax(start, method="newton", ftol=target)
    records = []
    if not res.converged and not res.at_saddle:
        res, record = fallback(net, res, target)
        records.append(record)
    if not res.converged:
        raise ConvergenceError(f"newton did not converge from the given state: {res.message}", res)
    return res, target, records


def mechanism_disks(net: Network, zero: float = ZERO_MODE, weight: float = MECHANISM_WEIGHT,
                    force: float = 0.0, plist: mech.PairList | None = None) -> np.ndarray:
    """Disks that move in the zero modes of the Hessian at ``net`` other than translations.

    At an equilibrium these are the directions along which it is not unique (a disk on a
    single bond turning about its partner, an unstressed chain of disks): a minimiser's end
    point along them depends on its path.  The modes are the eigenvectors of the Hessian
    (one disk pinned when there are translation zero modes) with eigenvalues below
    ``max(zero * median|H_ii|, certificate_slack(net, force))`` (``force``: the state's max|F|,
    whose residual tensions give its mechanisms curvatures of that order; the median, not the
    largest, diagonal, so that stiff constricted pairs do not lift the threshold to the soft
    elastic modes: a reviewer's find): dense below ``DENSE_BELOW`` unknowns, else by shift-invert Lanczos
    (SciPy's ``eigsh``; the number of modes sought doubles until one above the threshold is
    found).  A disk is in them when its share of the modes' squared amplitudes (summed over
    the modes, each of unit norm) exceeds ``weight``.

    Returns
    -------
    (N,) bool

    Examples
    --------
    Two disks on one bond in a large box: pinned one, the other turns about it.

    >>> from agf_net import Box, Network
    >>> net = Network([[1.0, 1.0], [2.0, 1.0]], [1.0, 1.0], [[0, 1]], Box([10.0, 10.0]))
    >>> mechanism_disks(net).tolist()
    [False, True]
    """
    plist = mech.PairList(net) if plist is None else plist
    H = mech.hessian(net, plist=plist).tocsc()
    keep = np.ones(2 * net.n, dtype=bool)
    if not net.has_tethers:
        pin = int(np.argmax(mech.partner_counts(net.pos, net, plist)))  # never a mechanism disk
        keep[2 * pin:2 * pin + 2] = False
    dofs = np.flatnonzero(keep)
    A = H[dofs][:, dofs]
    if A.shape[0] == 0:
        return np.zeros(net.n, dtype=bool)
    diag = np.abs(A.diagonal())
    if not np.any(diag > 0):  # no interacting pair (and no tether): every disk is free
        return np.ones(net.n, dtype=bool)
    thresh = max(zero * float(np.median(diag[diag > 0])), certificate_slack(net, force))
    if A.shape[0] < DENSE_BELOW:
        w, V = np.linalg.eigh(A.toarray())
    else:
        w, V = _lowest_modes(A, thresh)
    Z = V[:, w < thresh]
    share = np.zeros(2 * net.n)
    share[dofs] = np.sum(Z * Z, axis=1)
    return share.reshape(-1, 2).sum(axis=1) > weight


def _lowest_modes(A: sp.csc_matrix, thresh: float):
    """Eigenpairs of ``A`` (sparse, symmetric, positive semi-definite up to ``thresh``) from the
    lowest up to the first at or above ``thresh`` (or all that shift-invert Lanczos finds)."""
    n = A.shape[0]
    spd = SPDSolver()  # CHOLMOD (or SuperLU in symmetric mode), as the solvers factorise
    spd.factorize(sp.tril(A).tocsc() if spd.lower_only else A, None, thresh)
    op = spla.LinearOperator((n, n), matvec=spd.solve, dtype=np.float64)
    k = 8
    v0 = np.ones(n) / np.sqrt(n)  # a fixed start: the same modes every time
    while True:
        k = min(k, n - 2)
        try:
            w, V = spla.eigsh(A, k=k, sigma=-thresh, OPinv=op, which="LM", v0=v0)
        except (spla.ArpackError, spla.ArpackNoConvergence):
            if n > DENSE_UP_TO:
                raise ConvergenceError(f"the Hessian's zero modes were not resolved (Lanczos, {k} "
                                       f"modes of {n} unknowns did not converge)") from None
            return np.linalg.eigh(A.toarray())  # slow but sure at this size
        order = np.argsort(w)
        w, V = w[order], V[:, order]
        if w[-1] >= thresh or k >= n - 2:
            return w, V
        k *= 2


@single_threaded()
def check_equilibrium(net: Network, ftol: float = 1e-12, top: int = 10) -> dict:
    """Compare ``net`` with the Newton equilibrium reached from it.

    Returns
    -------
    dict
        ``max_force_input``, ``max_displacement``, ``rms_displacement``,
        ``max_displacement_rigid`` (without the mechanism disks), ``max_stress_diff``,
        ``rms_stress_diff``, ``max_displacement_disk`` and ``max_stress_diff_disk`` (where
        they are), ``energy_input`` and ``energy_equilibrium``, ``top_tensile_same``, ``top_compressive_same`` (same ordered
        top-``top`` list), ``top_tensile_overlap`` (fraction of the same disks), ``verdict``,
        the reference's ``newton_iterations``, ``newton_max_force`` and
        ``reference_ftol``, ``fallbacks``, ``dangling_disks`` (fewer than two interacting
        partners) and ``mechanism_disks`` (see the module docstring).
    """
    e_in, F_in = mech.net_energy_forces(net)
    f_in = mech.max_force(F_in)
    res, target, records = reference_equilibrium(net, ftol, f_in)
    eq = res.network
    u = net.box.minimum_image(eq.pos - net.pos)
    plist = mech.PairList(eq)
    degree = mech.partner_counts(eq.pos, eq, plist)
    moving = mechanism_disks(eq, force=res.max_force, plist=plist)
    rigid = ~moving
    if not net.has_tethers:
        u = u - u.mean(axis=0)  # INTERFACES.md: the plain mean is removed
    du_all = np.sqrt(np.einsum("ij,ij->i", u, u))
    ur = u - (u[rigid].mean(axis=0) if not net.has_tethers and rigid.any() else 0.0)
    du = np.sqrt(np.einsum("ij,ij->i", ur, ur))[rigid]
    s_in = mech.particle_stress(net)
    s_eq = mech.particle_stress(eq)
    ds = s_in - s_eq
    idx = np.flatnonzero(net.state == ACTIVE) if net.state is not None else np.arange(net.n)
    if idx.size == 0:
        idx = np.arange(net.n)
    k = min(top, idx.size)
    tens_in, tens_eq = _top(s_in, idx, k), _top(s_eq, idx, k)
    comp_in, comp_eq = _top(s_in, idx, k, False), _top(s_eq, idx, k, False)
    out = {
        "n": net.n,
        "max_force_input": f_in,
        "max_displacement": float(du_all.max()),
        "rms_displacement": float(np.sqrt(np.mean(du_all**2))),
        "max_displacement_rigid": float(du.max()) if du.size else 0.0,
        "max_displacement_disk": int(np.argmax(du_all)),
        "max_stress_diff": float(np.abs(ds).max()),
        "max_stress_diff_disk": int(np.argmax(np.abs(ds))),
        "energy_input": float(e_in),
        "energy_equilibrium": float(res.energy),
        "rms_stress_diff": float(np.sqrt(np.mean(ds**2))),
        "top_k": int(k),
        "top_tensile_same": bool(np.array_equal(tens_in, tens_eq)),
        "top_compressive_same": bool(np.array_equal(comp_in, comp_eq)),
        "top_tensile_overlap": float(len(set(tens_in) & set(tens_eq)) / max(k, 1)),
        "top_compressive_overlap": float(len(set(comp_in) & set(comp_eq)) / max(k, 1)),
        "newton_iterations": res.iterations,
        "newton_max_force": res.max_force,
        "reference_ftol": target,
        "fallbacks": records,
        "tethered": net.has_tethers,
        "dangling_disks": int(np.sum((degree < 2) & ((net.tether_k == 0) if net.has_tethers else True))),
        "reference_is_input": bool(np.array_equal(eq.pos, net.pos)),
        "mechanism_disks": int(np.sum(moving)),
        "ranked": "active disks" if net.state is not None and np.any(net.state == ACTIVE) else "all disks",
    }
    out["verdict"] = verdict(out, ftol)
    return out


def verdict(r: dict, ftol: float = 1e-12) -> str:
    """The verdict of a :func:`check_equilibrium` report (module docstring)."""
    if r["max_force_input"] <= ftol:
        return "equilibrium"
    same = r["top_tensile_same"] and r["top_compressive_same"]
    if r["max_stress_diff"] <= CLOSE_STRESS and same:
        return "close to equilibrium"
    if same:
        return "not an equilibrium; protocol ranking unchanged"
    return "not an equilibrium; protocol ranking changes"
