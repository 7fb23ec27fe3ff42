"""agf-net against LAMMPS (an external reference; skipped where LAMMPS is not installed).

Install it into the venv with ``.venv/bin/pip install lammps mpich`` (see
``validation/lammps_ref.py``).  Not a dependency of agf-net: CI skips this file.
"""
import sys
from pathlib import Path

import importlib.util

import numpy as np
import pytest

# a mark, not importorskip: the tests are collected and skipped, so that running this file alone
# without LAMMPS exits 0 (a module-level skip collects nothing: pytest's exit code 5)
pytestmark = pytest.mark.skipif(importlib.util.find_spec("lammps") is None, reason="LAMMPS is not installed")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))
import lammps_ref  # noqa: E402

from agf_net import mechanics as mech  # noqa: E402
from agf_net.network import constrict  # noqa: E402
from agf_net.packing import jammed_packing  # noqa: E402
from agf_net.solvers.newton import NewtonSolver  # noqa: E402


@pytest.fixture(scope="module")
def relaxed64():
    net = jammed_packing(64, np.random.default_rng(3)).network()
    res = NewtonSolver(ftol=1e-12).minimize(net)
    assert res.converged, res.message
    return res.network


def test_energy_forces_match_at_identical_positions(relaxed64):
    c = constrict(relaxed64, [3, 40], 0.6)
    with lammps_ref.lammps_system(c) as system:
        for pos in (c.pos, c.pos + np.random.default_rng(0).normal(0.0, 0.05, c.pos.shape)):
            chk = lammps_ref.compare_energy_forces(system, c.with_positions(pos))
            assert chk["rel_energy_diff"] < 1e-12
            assert chk["max_abs_force_diff"] < 1e-12
            assert chk["max_force_agf"] > 1e-3  # not trivially at equilibrium
        assert chk["overlaps"] > 0  # the noisy positions exercise the non-bonded repulsion


def test_fire_reaches_the_newton_equilibrium(relaxed64):
    c = constrict(relaxed64, [3, 40], 0.6)
    ref = NewtonSolver(ftol=1e-12).minimize(c)
    assert ref.converged, ref.message
    with lammps_ref.lammps_system(c) as system:
        out = lammps_ref.lammps_minimize(system, "fire", ftol=1e-12)
    assert out["converged"], out["stop"]
    assert out["max_force"] <= 1e-12
    assert lammps_ref.max_displacement(out["pos"], ref.network.pos, c.box) < 1e-8
    e_ref = mech.energy(ref.network.pos, ref.network, mech.PairList(ref.network))
    assert abs(out["energy"] - e_ref) <= 1e-12 * max(1.0, abs(e_ref))
