"""agf-net: the active granular fluid model as a sparse linear-elastic network solver.

Stable entry points::

    net = agf_net.load_network("in.npz")
    res = agf_net.relax(net, method="newton", ftol=1e-12)
    sigma = agf_net.particle_stress(res.network)
    agf_net.save_network(res.network, "out.npz")

The names below are imported on first use (PEP 562), so that ``import agf_net.cli``
does not load NumPy and SciPy before the command line has set up its handling of
Ctrl-C and errors.
"""
import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "Box": "box", "InputError": "errors", "ConvergenceError": "errors",
    "load_network": "io", "save_network": "io", "hessian": "mechanics", "particle_stress": "mechanics",
    "ACTIVE": "network", "CONSTRICTED": "network", "INACTIVE": "network", "Network": "network",
    "build_bonds": "network", "constrict": "network",
    "MinimizeResult": "solvers", "make_solver": "solvers", "relax": "solvers",
}

__all__ = ["Box", "Network", "build_bonds", "constrict", "load_network", "save_network",
           "relax", "make_solver", "particle_stress", "hessian", "MinimizeResult",
           "InputError", "ConvergenceError", "INACTIVE", "ACTIVE", "CONSTRICTED"]


_SUBMODULES = {"analysis", "analysis_cli", "blas", "box", "check", "check_cli", "cli", "errors", "figures", "io",
               "mechanics", "network", "packing", "pair", "protocol", "reproduce", "run", "run_cli",
               "run_figures", "rundir", "scene", "solvers", "sources", "spkernels", "sweep"}


def __getattr__(name):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    elif name in _SUBMODULES:  # ``agf_net.mechanics`` after a bare ``import agf_net``
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
