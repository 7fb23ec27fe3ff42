"""LAMMPS as an external reference for agf-net's equilibria (validation only).

Builds a 2-D LAMMPS system from an agf-net :class:`~agf_net.network.Network`
with exactly agf-net's model, checks that LAMMPS and agf-net give the same
energy and per-atom forces at identical positions, and times LAMMPS's FIRE and
CG minimisers against agf-net's Newton solver on the constriction sequence of
``validation/bench_equilibrium.py``.

agf-net never needs LAMMPS: it is not a dependency of the package, of
``scripts/install.sh`` or of the test suite (``tests/test_lammps_ref.py`` is
skipped where LAMMPS is absent).

Installing LAMMPS for this script
---------------------------------
Into the project's venv, from PyPI (LAMMPS's own wheel plus an MPI runtime)::

    .venv/bin/pip install lammps mpich

``liblammps.so`` from that wheel links ``libmpi.so.12``, which the ``mpich``
wheel installs in ``.venv/lib``, a directory the dynamic loader does not search.
This module pre-loads ``<venv>/lib/libmpi.so.12`` itself, so nothing else is
needed; if that fails, run with::

    LD_LIBRARY_PATH=/path/to/venv/lib .venv/bin/python validation/lammps_ref.py

(the CLI re-executes itself once with that variable set when ``libmpi`` is the
problem).  Without LAMMPS the CLI prints one line saying so and exits 2.

Model mapping (exact; units: small diameter 1, eps 1)
-----------------------------------------------------
agf-net: every bonded pair is a full harmonic spring
``V = (1/2)(1 - r/d_ij)^2 = (r - d_ij)^2 / (2 d_ij^2)``, ``d_ij = (d_i + d_j)/2``;
every non-bonded pair with ``r < d_ij`` repels with the same expression.

LAMMPS: ``units lj``, ``atom_style bond``, ``dimension 2``, boundary ``p``
along periodic directions and shrink-wrapped ``s`` along free ones (``p`` in z);
one atom type per distinct diameter (mass 1), one bond type per unordered pair
of atom types; ``bond_style harmonic`` (``E = K (r - r0)^2``) with
``K = 1/(2 d_ij^2)``, ``r0 = d_ij``; ``pair_style harmonic/cut``
(``E = k (rc - r)^2`` for ``r < rc``) with ``k = 1/(2 d_ij^2)``,
``rc = d_ij``; ``special_bonds lj 0 1 1`` (bonded pairs are excluded from the
pair style, 1-3 and 1-4 pairs are not).  Minimisers stop on ``min_modify norm
max`` (LAMMPS's max over atoms of the per-atom force length, i.e. agf-net's
``max_i |F_i|``) with ``etol = 0``.

Usage::

    .venv/bin/python validation/lammps_ref.py [--repeats 21] [--tune]

Prints a table, writes ``validation/lammps_ref.csv`` (one row per constriction);
``--tune`` first times the FIRE and CG settings of :data:`FIRE_TRIALS` and
:data:`CG_TRIALS` on the first 3 picks (printed only).  Results and caveats:
``validation/lammps_ref.md``.
"""
from __future__ import annotations

import argparse
import csv
import ctypes
import os
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from agf_net import mechanics as mech  # noqa: E402
from agf_net.network import Network  # noqa: E402

INSTALL_HINT = ("install it with '.venv/bin/pip install lammps mpich' and, if libmpi.so.12 is not found, "
                f"run with LD_LIBRARY_PATH={Path(sys.prefix) / 'lib'}")

# FIRE settings kept after tuning (see validation/lammps_ref.md for what was tried).
# LAMMPS's own FIRE defaults are tmax 10, delaystep 20, alpha0 0.25 (with any timestep);
# here dtmax = timestep * tmax = 0.5 matters most (lambda_max ~ 6.7, dt_crit ~ 0.77).
FIRE_DEFAULTS = dict(timestep=0.1, dmax=0.1, integrator="eulerimplicit", tmax=5.0, tmin=0.02,
                     delaystep=5, dtgrow=1.1, dtshrink=0.5, alpha0=0.1, alphashrink=0.99,
                     halfstepback="yes")
CG_DEFAULTS = dict(dmax=0.1, line="quadratic")


def _f(x) -> str:
    """A float as LAMMPS input text, exactly (shortest round-trip repr)."""
    return repr(float(x))


class LammpsUnavailable(RuntimeError):
    """LAMMPS's Python module or its shared library cannot be loaded.

    ``missing_libmpi`` is True when the library failed only for want of ``libmpi``.
    """

    def __init__(self, msg, missing_libmpi=False):
        super().__init__(msg)
        self.missing_libmpi = missing_libmpi


# ----------------------------------------------------------------------------------------------
# loading LAMMPS
def _preload_libmpi() -> bool:
    """Load ``libmpi.so.12`` globally from the venv (or LD_LIBRARY_PATH) so liblammps.so finds it."""
    dirs = [Path(sys.prefix) / "lib"]
    dirs += [Path(d) for d in os.environ.get("LD_LIBRARY_PATH", "").split(":") if d]
    for d in dirs:
        p = d / "libmpi.so.12"
        if p.is_file():
            try:
                ctypes.CDLL(str(p), mode=ctypes.RTLD_GLOBAL)
                return True
            except OSError:
                continue
    return False


_LAMMPS = None


def load_lammps():
    """Return the ``lammps`` module with its shared library loadable; raise :class:`LammpsUnavailable`."""
    global _LAMMPS
    if _LAMMPS is not None:
        return _LAMMPS
    try:
        import lammps
    except ImportError as exc:
        raise LammpsUnavailable(f"the lammps Python module is not importable ({exc}); {INSTALL_HINT}") from None
    _preload_libmpi()
    try:
        probe = lammps.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    except OSError as exc:
        raise LammpsUnavailable(f"LAMMPS's shared library does not load ({exc}); {INSTALL_HINT}",
                                missing_libmpi="libmpi" in str(exc)) from None
    missing = [s for s in (("pair", "harmonic/cut"), ("bond", "harmonic")) if not probe.has_style(*s)]
    version = probe.version()
    probe.close()
    if missing:
        raise LammpsUnavailable(f"this LAMMPS build lacks {missing} (EXTRA-PAIR and MOLECULE packages)")
    lammps._agf_version = version
    _LAMMPS = lammps
    return lammps


def lammps_version() -> str:
    """LAMMPS's version string, e.g. ``22 Jul 2025`` (from the integer ``20250722``)."""
    v = str(load_lammps()._agf_version)
    months = "Jan Feb Mar Apr May Jun Jul Aug Sep Oct Nov Dec".split()
    return f"{int(v[6:8])} {months[int(v[4:6]) - 1]} {v[:4]}" if len(v) == 8 else v


# ----------------------------------------------------------------------------------------------
# the LAMMPS system
class LammpsSystem:
    """One LAMMPS instance holding a network; atom ids ``1..N`` are agf-net's indices ``0..N-1``.

    Parameters
    ----------
    net : Network
        Positions, diameters, bonds and box (tethers are not supported).
    extra_diameters : sequence of float
        Diameters that later networks (:meth:`update`) may use beyond ``net``'s own,
        e.g. constricted values; each distinct diameter is one atom type.
    skin : float
        Neighbor skin (``neighbor skin bin``).
    comm_cutoff : float or None
        Ghost cutoff; default ``max(3, 2.5 max(d))``, ample for stretched bonds.
    """

    def __init__(self, net: Network, extra_diameters=(), skin: float = 0.3, comm_cutoff=None):
        if net.has_tethers:
            raise ValueError("LAMMPS reference: tethered networks are not supported")
        lammps = load_lammps()
        self.version = lammps._agf_version
        self.net = net
        self.diameters = np.unique(np.concatenate([net.diam, np.asarray(extra_diameters, float).ravel()]))
        self.ntypes = len(self.diameters)
        self.skin = float(skin)
        self.comm_cutoff = float(comm_cutoff) if comm_cutoff else max(3.0, 2.5 * float(self.diameters.max()))
        self._tmp = tempfile.TemporaryDirectory(prefix="agf_lammps_")
        self.logfile = Path(self._tmp.name) / "log.lammps"
        self._logpos = 0
        self.lmp = lammps.lammps(cmdargs=["-log", str(self.logfile), "-screen", "none", "-nocite"])
        self._build(net)

    # -- types ------------------------------------------------------------------------------
    def atom_types(self, diam) -> np.ndarray:
        """1-based atom type of each diameter (exact match against the declared diameters)."""
        t = np.searchsorted(self.diameters, diam)
        t = np.minimum(t, self.ntypes - 1)
        if np.any(self.diameters[t] != diam):
            bad = np.asarray(diam)[self.diameters[t] != diam][0]
            raise ValueError(f"diameter {bad!r} has no atom type; pass it in extra_diameters")
        return t + 1

    def bond_type(self, ta, tb):
        """1-based bond type of the unordered atom-type pair (ta, tb), 1-based types."""
        a, b = np.minimum(ta, tb) - 1, np.maximum(ta, tb) - 1
        T = self.ntypes
        return a * T - a * (a - 1) // 2 + (b - a) + 1

    # -- building -----------------------------------------------------------------------------
    def _build(self, net: Network):
        box = net.box
        T = self.ntypes
        nbt = T * (T + 1) // 2
        types = self.atom_types(net.diam)
        pos = box.wrap(net.pos)
        lo, hi = np.zeros(2), np.array(box.lengths, float)
        for k in range(2):
            if not box.periodic[k]:
                margin = 2.0 * float(self.diameters.max())
                lo[k], hi[k] = pos[:, k].min() - margin, pos[:, k].max() + margin
        bt = self.bond_type(types[net.bonds[:, 0]], types[net.bonds[:, 1]]) if net.n_bonds else []
        lines = ["LAMMPS data file written by validation/lammps_ref.py", "",
                 f"{net.n} atoms", f"{net.n_bonds} bonds", f"{T} atom types", f"{nbt} bond types", "",
                 f"{_f(lo[0])} {_f(hi[0])} xlo xhi", f"{_f(lo[1])} {_f(hi[1])} ylo yhi", "-0.5 0.5 zlo zhi", "",
                 "Masses", ""]
        lines += [f"{t} 1.0" for t in range(1, T + 1)]
        lines += ["", "Atoms # bond", ""]
        lines += [f"{i + 1} 1 {types[i]} {_f(pos[i, 0])} {_f(pos[i, 1])} 0.0" for i in range(net.n)]
        if net.n_bonds:
            lines += ["", "Bonds", ""]
            lines += [f"{m + 1} {bt[m]} {i + 1} {j + 1}" for m, (i, j) in enumerate(net.bonds)]
        data = Path(self._tmp.name) / "network.data"
        data.write_text("\n".join(lines) + "\n")
        bstr = " ".join("p" if p else "s" for p in box.periodic)
        cmds = ["units lj", "dimension 2", f"boundary {bstr} p", "atom_style bond",
                "atom_modify map array", "special_bonds lj 0.0 1.0 1.0 coul 0.0 1.0 1.0",
                "bond_style harmonic", "pair_style harmonic/cut",
                f"read_data {data}",
                f"neighbor {self.skin} bin", "neigh_modify every 1 delay 0 check yes",
                f"comm_modify cutoff {self.comm_cutoff}",
                "thermo_style custom step pe fnorm fmax", "thermo_modify norm no", "thermo 0"]
        for a in range(1, T + 1):
            for b in range(a, T + 1):
                d = 0.5 * (self.diameters[a - 1] + self.diameters[b - 1])
                k = 1.0 / (2.0 * d * d)
                cmds.append(f"pair_coeff {a} {b} {_f(k)} {_f(d)}")
                cmds.append(f"bond_coeff {int(self.bond_type(a, b))} {_f(k)} {_f(d)}")
        self.lmp.commands_list(cmds)
        self.net = net
        self._ref = net.pos.copy()

    # -- per-atom access ------------------------------------------------------------------------
    def _local(self):
        nlocal = self.lmp.extract_global("nlocal")
        ids = self.lmp.numpy.extract_atom("id")[:nlocal].astype(np.int64)
        return nlocal, ids - 1

    def set_positions(self, pos) -> None:
        """Place atom ``i+1`` at ``pos[i]`` (wrapped along periodic directions), z = 0."""
        pos = np.array(pos, dtype=float)
        wrapped = self.net.box.wrap(pos)
        nlocal, idx = self._local()
        x = self.lmp.numpy.extract_atom("x")
        x[:nlocal, :2] = wrapped[idx]
        x[:nlocal, 2] = 0.0
        self.lmp.numpy.extract_atom("v")[:nlocal] = 0.0
        self._ref = pos  # positions() maps LAMMPS's wrapped coordinates back next to these

    def positions(self) -> np.ndarray:
        """Current positions (N, 2) in agf-net order, continuous with the last positions set."""
        nlocal, idx = self._local()
        x = self.lmp.numpy.extract_atom("x")
        out = np.empty((self.net.n, 2))
        out[idx] = x[:nlocal, :2]
        if np.any(np.abs(x[:nlocal, 2]) > 0):
            raise RuntimeError("LAMMPS moved atoms out of the plane")
        return self._ref + self.net.box.minimum_image(out - self._ref)

    def forces(self) -> np.ndarray:
        """LAMMPS's forces (N, 2) of the last force evaluation, agf-net order."""
        nlocal, idx = self._local()
        f = self.lmp.numpy.extract_atom("f")
        out = np.empty((self.net.n, 2))
        out[idx] = f[:nlocal, :2]
        return out

    def update(self, net: Network) -> None:
        """Take ``net``'s diameters (atom and bond types) and positions; same bonds and box."""
        if net.has_tethers:
            raise ValueError("LAMMPS reference: tethered networks are not supported")
        if net.n != self.net.n or not np.array_equal(net.bonds, self.net.bonds):
            raise ValueError("update() needs the same disks and bonds; build a new LammpsSystem")
        types = self.atom_types(net.diam)
        self.net = net
        if not np.array_equal(types, self.atom_types_now()):
            nlocal, idx = self._local()
            ta = self.lmp.numpy.extract_atom("type")
            ta[:nlocal] = types[idx]
            # bonds are stored once, on one of their atoms (newton_bond on): retype them in place;
            # the next run/minimize setup rebuilds the bond list from these arrays
            ex = self.lmp.numpy.extract_atom
            bpa = int(self.lmp.extract_setting("bond_per_atom"))
            nb = ex("num_bond", nelem=nlocal)
            if bpa > 0 and nb.max(initial=0) > 0:
                btype = ex("bond_type", nelem=nlocal, dim=bpa)
                batom = ex("bond_atom", nelem=nlocal, dim=bpa)
                for k in range(bpa):
                    rows = np.flatnonzero(nb > k)
                    if rows.size == 0:
                        break
                    partner = batom[rows, k].astype(np.int64) - 1
                    btype[rows, k] = self.bond_type(types[idx[rows]], types[partner])
        self.set_positions(net.pos)

    def atom_types_now(self) -> np.ndarray:
        nlocal, idx = self._local()
        out = np.empty(self.net.n, np.int64)
        out[idx] = self.lmp.numpy.extract_atom("type")[:nlocal]
        return out

    def energy_forces(self, pos=None):
        """LAMMPS's energy and forces (N, 2) at ``pos`` (default: current positions), via ``run 0``."""
        if pos is not None:
            self.set_positions(pos)
        self.lmp.command("run 0 post no")
        return float(self.lmp.get_thermo("pe")), self.forces()

    def read_log(self) -> str:
        """Log text written since the last call."""
        with open(self.logfile) as fh:
            fh.seek(self._logpos)
            text = fh.read()
            self._logpos = fh.tell()
        return text

    def close(self) -> None:
        if self.lmp is not None:
            self.lmp.close()
            self.lmp = None
            self._tmp.cleanup()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def lammps_system(net: Network, **kwargs) -> LammpsSystem:
    """A :class:`LammpsSystem` for ``net`` (see there for the keyword arguments)."""
    return LammpsSystem(net, **kwargs)


# ----------------------------------------------------------------------------------------------
# comparison and minimisation
def compare_energy_forces(system: LammpsSystem, net: Network | None = None):
    """LAMMPS vs agf-net at ``net``'s positions (default the system's network).

    Returns a dict: ``energy_lammps``, ``energy_agf``, ``rel_energy_diff``,
    ``max_abs_force_diff`` (over all components), ``max_force_agf``, ``overlaps``
    (non-bonded pairs with r < d_ij).
    """
    if net is not None:
        system.update(net)
    net = system.net
    e_l, f_l = system.energy_forces()
    plist = mech.PairList(net)
    e_a, f_a = mech.energy_forces(net.pos, net, plist)
    _, r, dij, on = mech._geometry(net.pos, net, plist)
    return {"energy_lammps": e_l, "energy_agf": e_a,
            "rel_energy_diff": abs(e_l - e_a) / max(abs(e_a), 1e-300),
            "max_abs_force_diff": float(np.max(np.abs(f_l - f_a))),
            "max_force_agf": mech.max_force(f_a),
            "overlaps": int(np.count_nonzero(on & ~plist.bonded))}


_STOP = re.compile(r"Stopping criterion = (.*)")
_ITER = re.compile(r"Iterations, force evaluations = (\d+) (\d+)")


def lammps_minimize(system: LammpsSystem, style: str = "fire", ftol: float = 1e-12,
                    maxiter: int = 200_000, maxeval: int | None = None, **tuning):
    """Minimise with LAMMPS from the current positions until max_i |F_i| < ftol.

    ``style`` is ``"fire"`` or ``"cg"`` (any LAMMPS min_style works); ``tuning``
    overrides :data:`FIRE_DEFAULTS` / :data:`CG_DEFAULTS` (``timestep`` is the
    ``timestep`` command, every other key a ``min_modify`` keyword).  The FIRE
    timestep is reset before every call (FIRE adapts it).

    Returns a dict: ``seconds`` (wall time of the ``minimize`` command alone),
    ``iterations``, ``force_evaluations``, ``stop`` (LAMMPS's stopping criterion),
    ``pos`` (N, 2, final positions, agf-net order), ``max_force_lammps``
    (from LAMMPS's force array) and ``max_force`` / ``energy`` (agf-net's
    mechanics at LAMMPS's final positions), ``converged`` (agf-net measure <= ftol).
    """
    settings = dict(FIRE_DEFAULTS if style.startswith("fire") else CG_DEFAULTS)
    settings.update(tuning)
    dt = settings.pop("timestep", None)
    cmds = [f"min_style {style}",
            "min_modify norm max " + " ".join(f"{k} {v}" for k, v in settings.items())]
    if dt is not None:
        cmds.append(f"timestep {_f(dt)}")
    lmp = system.lmp
    lmp.commands_list(cmds)
    system.read_log()
    step0 = lmp.extract_global("ntimestep")
    maxeval = maxeval or 10 * maxiter
    # LAMMPS stops on its own forces (< tol); agf-net's differ by ~1e-15, so aim a hair lower and,
    # should agf-net's measure still exceed ftol, continue (time and iterations are summed)
    tol = ftol * (1 - 1e-3)
    seconds, nevals, restarts = 0.0, 0, 0
    while True:
        cmd = f"minimize 0.0 {_f(tol)} {int(maxiter)} {int(maxeval)}"
        t0 = time.perf_counter()
        lmp.command(cmd)
        seconds += time.perf_counter() - t0
        log = system.read_log()
        stop = _STOP.search(log)
        it = _ITER.search(log)
        nevals += int(it.group(2)) if it else 0
        stop = stop.group(1).strip() if stop else "?"
        pos = system.positions()
        net = system.net.with_positions(pos)
        e_a, f_a = mech.energy_forces(pos, net, mech.PairList(net))
        fmax = mech.max_force(f_a)
        if fmax <= ftol or stop != "force tolerance" or restarts >= 3:
            break
        restarts += 1
        tol *= 0.5
        if dt is not None:
            lmp.command(f"timestep {_f(dt)}")
    f_l = system.forces()
    return {"seconds": seconds, "iterations": int(lmp.extract_global("ntimestep") - step0),
            "force_evaluations": nevals, "restarts": restarts,
            "stop": stop, "pos": pos, "network": net,
            "max_force_lammps": mech.max_force(f_l), "max_force": fmax, "energy": e_a,
            "converged": fmax <= ftol, "settings": dict(settings, timestep=dt, style=style)}


class LammpsSolver:
    """LAMMPS as an agf-net minimiser: ``.minimize(net) -> MinimizeResult`` (for run comparisons).

    One LAMMPS instance serves a whole run (built on the first network, then
    :meth:`LammpsSystem.update` per state); ``extra_diameters`` must hold the
    diameters constriction will create (default: 0.6 x every diameter present).
    Injected into :func:`agf_net.run.run_protocol` through an equilibrator, it
    runs the constriction protocol with LAMMPS's FIRE or CG equilibria.
    """

    def __init__(self, style: str = "fire", ftol: float = 1e-12, factor: float = 0.6,
                 extra_diameters=None, **tuning):
        self.style = style
        self.ftol = float(ftol)
        self.factor = float(factor)
        self.extra = extra_diameters
        self.tuning = tuning
        self.method = f"lammps-{style}"
        self.system = None

    def minimize(self, net: Network):
        from agf_net.solvers.result import MinimizeResult

        if self.system is None:
            extra = self.extra if self.extra is not None else self.factor * np.unique(net.diam)
            self.system = LammpsSystem(net, extra_diameters=extra)
        else:
            self.system.update(net)
        out = lammps_minimize(self.system, self.style, self.ftol, **self.tuning)
        res = MinimizeResult(net.with_positions(out["pos"]), float(out["energy"]), float(out["max_force"]),
                             int(out["iterations"]), bool(out["converged"]),
                             "converged" if out["converged"] else f"LAMMPS stopped: {out['stop']}",
                             [float(out["max_force"])], self.method,
                             {"seconds": out["seconds"], "force_evaluations": out["force_evaluations"],
                              "stop": out["stop"]})
        return res


def max_displacement(a, b, box, rigid=None) -> float:
    """max_i |a_i - b_i| after removing the mean displacement (translation zero modes).

    With ``rigid`` ((N,) bool, e.g. ``~agf_net.check.mechanism_disks(...)``) the mean and the
    maximum are taken over those disks only, as ``agf-net check``'s ``max_displacement_rigid``:
    a disk that turns freely about its one bond moves the plain mean by its displacement / N
    (0.2 / 512 = 4e-4 on every disk at one step of the benchmark).
    """
    d = box.minimum_image(np.asarray(a) - np.asarray(b))
    if rigid is not None:
        d = d[np.asarray(rigid, dtype=bool)]
    if not len(d):
        return 0.0
    d -= d.mean(axis=0)
    return float(np.sqrt(np.max(np.einsum("ij,ij->i", d, d))))


# ----------------------------------------------------------------------------------------------
# benchmark
def _relaxed_network():
    from bench_equilibrium import relaxed_network  # noqa: E402  (validation/ is on sys.path)

    return relaxed_network(512)[0]


FIRE_TRIALS = [
    # lambda_max of the Hessian is ~6.7 here (mass 1): explicit steps are stable for dt < ~0.77
    dict(timestep=0.1, tmax=10.0, delaystep=20, alpha0=0.25),  # LAMMPS's FIRE defaults, dtmax 1.0
    dict(timestep=0.05, tmax=10.0, delaystep=20, alpha0=0.25),  # same, dtmax 0.5
    dict(timestep=0.1, tmax=7.0, delaystep=20, alpha0=0.25),
    dict(timestep=0.1, tmax=5.0, delaystep=20, alpha0=0.25),
    dict(timestep=0.1, tmax=4.0, delaystep=20, alpha0=0.25),
    dict(timestep=0.1, tmax=3.0, delaystep=20, alpha0=0.25),
    dict(),  # FIRE_DEFAULTS: dtmax 0.5, delaystep 5, alpha0 0.1 (kept)
    dict(tmax=4.5),
    dict(tmax=6.0, integrator="verlet"),
    dict(tmax=7.0, integrator="verlet"),
    dict(integrator="leapfrog"),
    dict(halfstepback="no"),
    dict(initialdelay="no"),
    dict(alphashrink=0.95),
    dict(dtgrow=1.2),
    dict(dmax=0.5),
    dict(timestep=0.5, tmax=1.0, tmin=0.1),  # fixed dt 0.5
]


CG_TRIALS = [
    dict(line="quadratic", dmax=0.1),  # LAMMPS's defaults
    dict(line="quadratic", dmax=0.5),
    dict(line="forcezero", dmax=0.1),
    dict(line="backtrack", dmax=0.1),
]


def tune(net, picks, style="fire", trials=None, ftol=1e-12):
    """Time minimiser settings on the constriction sequence ``picks`` (each from the Newton equilibrium)."""
    if trials is None:
        trials = FIRE_TRIALS if style == "fire" else CG_TRIALS
    from agf_net.network import constrict
    from agf_net.solvers.newton import NewtonSolver

    extra = np.unique(net.diam) * 0.6
    seq = []
    solver = NewtonSolver(ftol=ftol, certify_start=False, certify_end=False)  # as in a run
    res = solver.minimize(net)
    for i in picks:
        c = constrict(res.network, [int(i)], 0.6)
        seq.append(c)
        res = solver.minimize(c)
    rows = []
    with LammpsSystem(net, extra_diameters=extra) as system:
        lammps_minimize(system, style, ftol)  # warm-up
        for tr in trials:
            times, iters, fm, ok = [], [], [], True
            for c in seq:
                system.update(c)
                r = lammps_minimize(system, style, ftol, **tr)
                times.append(r["seconds"])
                iters.append(r["iterations"])
                fm.append(r["max_force"])
                ok &= r["converged"]
            row = {"settings": tr, "median_ms": 1e3 * statistics.median(times),
                   "median_iterations": statistics.median(iters), "max_force": max(fm), "converged": ok}
            rows.append(row)
            print(f"  {str(tr):55s} {row['median_ms']:9.2f} ms {row['median_iterations']:8.0f} it "
                  f"max|F| {row['max_force']:.2e} {'ok' if ok else 'NOT CONVERGED'}", flush=True)
    return rows


def bench(repeats: int = 7, ftol: float = 1e-12):
    from agf_net.check import mechanism_disks
    from agf_net.network import ACTIVE, constrict
    from agf_net.solvers.newton import NewtonSolver

    net = _relaxed_network()
    active = np.flatnonzero(net.state == ACTIVE)
    rng = np.random.default_rng(0)
    picks = rng.choice(active, size=repeats, replace=False)
    extra = np.unique(net.diam) * 0.6
    solver = NewtonSolver(ftol=ftol, certify_start=False, certify_end=False)  # as in a run
    res = solver.minimize(net)  # warm: pair list, pattern, symbolic analysis
    checks = {}
    rows = []
    with LammpsSystem(net, extra_diameters=extra) as fire, LammpsSystem(net, extra_diameters=extra) as cg:
        checks["relaxed"] = compare_energy_forces(fire, net)
        noisy = net.with_positions(net.pos + np.random.default_rng(1).normal(0.0, 0.05, net.pos.shape))
        checks["relaxed + N(0, 0.05) noise"] = compare_energy_forces(fire, noisy)
        fire.update(net)
        lammps_minimize(fire, "fire", ftol)  # warm-up (already at equilibrium)
        lammps_minimize(cg, "cg", ftol)
        for step, i in enumerate(picks):
            c = constrict(res.network, [int(i)], 0.6)
            row = {"step": step, "disk": int(i)}
            t0 = time.perf_counter()
            fire.update(c)
            row["fire_update_ms"] = 1e3 * (time.perf_counter() - t0)
            chk = compare_energy_forces(fire)  # constricted, unrelaxed (not timed)
            row.update({"check_rel_energy_diff": chk["rel_energy_diff"],
                        "check_max_abs_force_diff": chk["max_abs_force_diff"],
                        "check_overlaps": chk["overlaps"]})
            rf = lammps_minimize(fire, "fire", ftol)
            t0 = time.perf_counter()
            cg.update(c)
            row["cg_update_ms"] = 1e3 * (time.perf_counter() - t0)
            rc = lammps_minimize(cg, "cg", ftol)
            t0 = time.perf_counter()
            res = solver.minimize(c)
            t_newton = time.perf_counter() - t0
            assert res.converged, res.message
            newton_pos = res.network.pos
            # disks of mechanisms (e.g. one bond, free to turn) end where each minimiser's path meets
            # their family of equilibria; the rest must agree (untimed: a dense eigendecomposition)
            rigid = ~mechanism_disks(res.network, force=res.max_force)
            row.update({
                "fire_ms": 1e3 * rf["seconds"], "fire_iterations": rf["iterations"],
                "fire_restarts": rf["restarts"], "cg_restarts": rc["restarts"],
                "fire_force_evaluations": rf["force_evaluations"], "fire_stop": rf["stop"],
                "fire_max_force": rf["max_force"], "fire_max_force_lammps": rf["max_force_lammps"],
                "fire_max_disp": max_displacement(rf["pos"], newton_pos, c.box),
                "fire_max_disp_rigid": max_displacement(rf["pos"], newton_pos, c.box, rigid),
                "cg_ms": 1e3 * rc["seconds"], "cg_iterations": rc["iterations"],
                "cg_force_evaluations": rc["force_evaluations"], "cg_stop": rc["stop"],
                "cg_max_force": rc["max_force"], "cg_max_force_lammps": rc["max_force_lammps"],
                "cg_max_disp": max_displacement(rc["pos"], newton_pos, c.box),
                "cg_max_disp_rigid": max_displacement(rc["pos"], newton_pos, c.box, rigid),
                "newton_ms": 1e3 * t_newton, "newton_iterations": res.iterations,
                "newton_max_force": res.max_force, "mechanism_disks": int(np.count_nonzero(~rigid)),
                "fire_over_newton": rf["seconds"] / t_newton,
            })
            rows.append(row)
            print(f"  step {step} disk {int(i):4d}: FIRE {row['fire_ms']:8.2f} ms ({rf['iterations']} it, "
                  f"{rf['max_force']:.1e}), CG {row['cg_ms']:8.2f} ms ({rc['iterations']} it, "
                  f"{rc['max_force']:.1e}, {rc['stop']}), Newton {row['newton_ms']:6.2f} ms "
                  f"({res.iterations} it)", flush=True)
    checks["constricted, unrelaxed (max over steps)"] = {
        "rel_energy_diff": max(r["check_rel_energy_diff"] for r in rows),
        "max_abs_force_diff": max(r["check_max_abs_force_diff"] for r in rows),
        "overlaps": max(r["check_overlaps"] for r in rows), "max_force_agf": float("nan")}
    return rows, checks, picks


def summarize(rows):
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0]
           if isinstance(rows[0][k], (int, float)) and k not in ("step", "disk")}
    mx = {k: max(r[k] for r in rows) for k in rows[0]
          if k.endswith(("max_force", "max_force_lammps", "max_disp", "max_disp_rigid", "mechanism_disks"))}
    return med, mx


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--tune", action="store_true", help="first time FIRE/CG settings on 3 picks")
    ap.add_argument("--out", default=str(HERE / "lammps_ref.csv"))
    args = ap.parse_args(argv)
    try:
        load_lammps()
    except LammpsUnavailable as exc:
        lib = str(Path(sys.prefix) / "lib")
        if exc.missing_libmpi and lib not in os.environ.get("LD_LIBRARY_PATH", "").split(":") \
                and not os.environ.get("AGF_LAMMPS_REEXEC"):
            # once: run again with the venv's lib directory on the loader's path
            env = dict(os.environ, AGF_LAMMPS_REEXEC="1",
                       LD_LIBRARY_PATH=":".join(p for p in (lib, os.environ.get("LD_LIBRARY_PATH")) if p))
            rest = sys.argv[1:] if argv is None else list(argv)
            sys.stdout.flush()
            os.execve(sys.executable, [sys.executable, str(Path(__file__).resolve()), *rest], env)
        print(f"lammps_ref: LAMMPS is not available: {exc}", file=sys.stderr)
        return 2
    print(f"LAMMPS {lammps_version()}")
    if args.tune:
        net = _relaxed_network()
        from agf_net.network import ACTIVE

        picks = np.random.default_rng(0).choice(np.flatnonzero(net.state == ACTIVE), size=3, replace=False)
        for style in ("fire", "cg"):
            print(f"{style} tuning (3 picks, medians):")
            tune(net, picks, style)
    rows, checks, picks = bench(args.repeats)
    for name, c in checks.items():
        print(f"mapping check ({name}): rel energy diff {c['rel_energy_diff']:.2e}, "
              f"max |dF| {c['max_abs_force_diff']:.2e} (max|F| {c['max_force_agf']:.2e}, "
              f"up to {c['overlaps']} overlapping non-bonded pairs)")
    med, mx = summarize(rows)
    mn = {k: min(r[k] for r in rows) for k in ("fire_ms", "cg_ms", "newton_ms")}
    print(f"\nN=512, {len(rows)} constrictions (factor 0.6), ftol 1e-12; medians (max for max|F|, disp):")
    print(f"{'method':>14s} {'median ms':>10s} {'min ms':>8s} {'iterations':>11s} {'f-evals':>8s} "
          f"{'us/f-eval':>9s} {'max|F| agf':>11s} {'max|F| lmp':>11s} {'max disp':>10s} {'rigid disp':>10s}")
    for m, label in (("fire", "LAMMPS FIRE"), ("cg", "LAMMPS CG")):
        per = 1e3 * statistics.median(r[m + "_ms"] / r[m + "_force_evaluations"] for r in rows)
        print(f"{label:>14s} {med[m + '_ms']:10.2f} {mn[m + '_ms']:8.2f} {med[m + '_iterations']:11.0f} "
              f"{med[m + '_force_evaluations']:8.0f} {per:9.1f} {mx[m + '_max_force']:11.2e} "
              f"{mx[m + '_max_force_lammps']:11.2e} {mx[m + '_max_disp']:10.2e} {mx[m + '_max_disp_rigid']:10.2e}")
    print(f"{'agf-net Newton':>14s} {med['newton_ms']:10.2f} {mn['newton_ms']:8.2f} {med['newton_iterations']:11.0f} "
          f"{'':>8s} {'':>9s} {mx['newton_max_force']:11.2e} {'':>11s} {'(ref)':>10s}")
    print(f"max disp: largest disk displacement from Newton's equilibrium (mean removed); rigid disp: the "
          f"same without the disks of mechanisms (at most {mx['mechanism_disks']} per equilibrium), "
          "as agf-net check's max_displacement_rigid")
    print(f"FIRE / Newton time ratio (median of per-step ratios): {med['fire_over_newton']:.1f}; "
          f"CG / Newton: {med['cg_ms'] / med['newton_ms']:.1f}")
    print(f"update between equilibria (excluded): FIRE system {med['fire_update_ms']:.2f} ms, "
          f"CG system {med['cg_update_ms']:.2f} ms")
    with open(args.out, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
