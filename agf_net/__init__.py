"""agf-net: the active granular fluid model as a sparse linear-elastic network solver.

Stable entry points::

    net = agf_net.load_network("in.npz")
    res = agf_net.relax(net, method="newton", ftol=1e-12)
    sigma = agf_net.particle_stress(res.network)
    agf_net.save_network(res.network, "out.npz")
"""
from .box import Box
from .errors import ConvergenceError, InputError
from .io import load_network, save_network
from .mechanics import hessian, particle_stress
from .network import ACTIVE, CONSTRICTED, INACTIVE, Network, build_bonds, constrict
from .solvers import MinimizeResult, make_solver, relax

__version__ = "0.1.0"

__all__ = ["Box", "Network", "build_bonds", "constrict", "load_network", "save_network",
           "relax", "make_solver", "particle_stress", "hessian", "MinimizeResult",
           "InputError", "ConvergenceError", "INACTIVE", "ACTIVE", "CONSTRICTED"]
