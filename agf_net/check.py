"""Cross-check of an externally computed equilibrium (MD, LAMMPS, HOOMD, ...) against Newton.

``check_equilibrium(net)`` reports the residual forces of the given state, the
Newton equilibrium reached from it, the displacement to it (rigid translation
removed when the network has translation zero modes), the particle-stress
differences, and whether the ranking of the most tensile and most compressed
active disks (which drive the protocol) changes.
"""
from __future__ import annotations

import numpy as np

from . import mechanics as mech
from .blas import single_threaded
from .errors import ConvergenceError
from .network import ACTIVE, Network
from .solvers import relax


def _top(values, idx, k, largest=True):
    order = np.argsort(values[idx], kind="stable")
    sel = order[::-1][:k] if largest else order[:k]
    return idx[sel]


@single_threaded()
def check_equilibrium(net: Network, ftol: float = 1e-12, top: int = 10) -> dict:
    """Compare ``net`` with the Newton equilibrium reached from it.

    Returns
    -------
    dict
        ``max_force_input``, ``max_displacement``, ``rms_displacement``,
        ``max_stress_diff``, ``rms_stress_diff``, ``top_tensile_same``,
        ``top_compressive_same`` (same ordered top-``top`` list),
        ``top_tensile_overlap`` (fraction of the same disks), ``verdict``, and the
        Newton result's ``iterations``, ``max_force``.
    """
    _, F = mech.net_energy_forces(net)
    f_in = mech.max_force(F)
    res = relax(net, method="newton", ftol=ftol)
    if not res.converged:
        raise ConvergenceError(f"newton did not converge from the given state: {res.message}", res)
    eq = res.network
    u = net.box.minimum_image(eq.pos - net.pos)
    # dangling disks (fewer than two interacting partners) have floppy zero modes: their position at
    # the minimum is not unique, so they are left out of the displacement (their stress is unique)
    plist = mech.PairList(eq)
    _, _, _, on = mech._geometry(eq.pos, eq, plist)
    degree = np.bincount(plist.pairs[on].ravel(), minlength=net.n)
    rigid = degree >= 2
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
        "max_stress_diff": float(np.abs(ds).max()),
        "rms_stress_diff": float(np.sqrt(np.mean(ds**2))),
        "top_k": int(k),
        "top_tensile_same": bool(np.array_equal(tens_in, tens_eq)),
        "top_compressive_same": bool(np.array_equal(comp_in, comp_eq)),
        "top_tensile_overlap": float(len(set(tens_in) & set(tens_eq)) / max(k, 1)),
        "top_compressive_overlap": float(len(set(comp_in) & set(comp_eq)) / max(k, 1)),
        "newton_iterations": res.iterations,
        "newton_max_force": res.max_force,
        "tethered": net.has_tethers,
        "dangling_disks": int(np.sum(~rigid)),
    }
    out["verdict"] = verdict(out)
    return out


def verdict(r: dict) -> str:
    if r["max_force_input"] <= 1e-10 and r["max_stress_diff"] <= 1e-9:
        return "equilibrium"
    if r["max_stress_diff"] <= 1e-6 and r["top_tensile_same"] and r["top_compressive_same"]:
        return "close to equilibrium"
    if r["top_tensile_same"] and r["top_compressive_same"]:
        return "not an equilibrium; protocol ranking unchanged"
    return "not an equilibrium; protocol ranking changes"
