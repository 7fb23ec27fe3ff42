"""Hexatic order (agf_net.analysis.order): hand-solved lattices, an all-pairs loop, invariances."""
import cmath
import math

import numpy as np
import pytest

from agf_net.analysis import hexatic_order
from agf_net.box import Box
from agf_net.errors import InputError
from agf_net.network import Network, build_bonds


def _triangular(nx, ny, angle=0.0, periodic=(True, True)):
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    pos = np.stack([i.ravel() + 0.5 * (j.ravel() % 2), j.ravel() * math.sqrt(3) / 2], 1)
    c, s = math.cos(angle), math.sin(angle)
    pos = pos @ np.array([[c, s], [-s, c]])
    box = Box([nx, ny * math.sqrt(3) / 2], periodic=periodic)
    diam = np.ones(len(pos))
    return Network(pos, diam, build_bonds(pos, diam, box), box)


def test_a_periodic_triangular_crystal_is_one():
    """Every disk has six bonds at multiples of 60 degrees (those through both periodic edges
    included): psi6_i = 1 for all."""
    net = _triangular(8, 8)
    assert net.n_bonds == 3 * net.n
    h = hexatic_order(net)
    assert h["psi6_global"] == pytest.approx(1.0, abs=1e-12)
    assert h["psi6_local"] == pytest.approx(1.0, abs=1e-12) and h["psi6_disks"] == 64


def test_a_square_lattice_has_none():
    """Four bonds at 90 degrees (diagonals at sqrt 2 > 1.1 are not bonded): 1 - 1 + 1 - 1 = 0."""
    i, j = np.meshgrid(np.arange(6), np.arange(6), indexing="ij")
    pos = np.stack([i.ravel(), j.ravel()], 1).astype(float)
    box = Box([6.0, 6.0], periodic=[True, True])
    net = Network(pos, np.ones(36), build_bonds(pos, np.ones(36), box), box)
    h = hexatic_order(net)
    assert h["psi6_global"] == pytest.approx(0.0, abs=1e-12) and h["psi6_local"] == pytest.approx(0.0, abs=1e-12)


def test_two_grains_at_30_degrees_cancel_globally_not_locally():
    """Two separate free crystals rotated by 30 degrees: their psi6 are opposite (6 x 30 = 180),
    so the global order of equal grains is 0 while every disk is hexagonal."""
    a = _triangular(6, 6, periodic=(False, False))
    b = _triangular(6, 6, angle=math.pi / 6, periodic=(False, False))
    pos = np.vstack([a.pos, b.pos + [100.0, 0.0]])
    bonds = np.vstack([a.bonds, b.bonds + a.n])
    net = Network(pos, np.ones(len(pos)), bonds, Box([300.0, 300.0], periodic=[False, False]))
    h = hexatic_order(net)
    assert h["psi6_global"] == pytest.approx(0.0, abs=1e-12)
    assert h["psi6_local"] == pytest.approx(1.0, abs=1e-12)  # edge disks too: bonds at 60-degree steps


def _by_loop(net):
    """psi6 by a plain loop over the disks and their bonds (minimum image by hand, x periodic)."""
    Lx = net.box.lengths[0]
    bonds = net.bonds.tolist()
    psis = []
    for i in range(net.n):
        terms = []
        for a, b in bonds:
            if i in (a, b):
                k = b if a == i else a
                dx, dy = net.pos[k] - net.pos[i]
                if net.box.periodic[0]:
                    dx -= Lx * round(dx / Lx)
                terms.append(cmath.exp(6j * math.atan2(dy, dx)))
        if terms:
            psis.append(sum(terms) / len(terms))
    return abs(sum(psis) / len(psis)), sum(abs(p) for p in psis) / len(psis), len(psis)


def test_a_packing_against_a_plain_loop(net64):
    h = hexatic_order(net64)
    g, loc, n = _by_loop(net64)
    assert h["psi6_global"] == pytest.approx(g, abs=1e-13) and h["psi6_local"] == pytest.approx(loc, abs=1e-13)
    assert h["psi6_disks"] == n


def test_invariant_under_rotation_and_periodic_translation(net64):
    """A rotation multiplies every psi6_i by one phase (|global| and local unchanged, checked on
    the same bonds in a free box); a shift along the periodic x wraps disks across the edge."""
    free = Network(net64.pos, net64.diam, net64.bonds, Box(net64.box.lengths, periodic=[False, False]))
    ref = hexatic_order(free)
    c, s = math.cos(0.7), math.sin(0.7)
    rot = Network(net64.pos @ np.array([[c, s], [-s, c]]), net64.diam, net64.bonds, free.box)
    h = hexatic_order(rot)
    assert h["psi6_global"] == pytest.approx(ref["psi6_global"], abs=1e-12)
    assert h["psi6_local"] == pytest.approx(ref["psi6_local"], abs=1e-12)
    Lx = net64.box.lengths[0]
    moved = Network(net64.box.wrap(net64.pos + [0.37 * Lx, 0.0]), net64.diam, net64.bonds, net64.box)
    base, h = hexatic_order(net64), hexatic_order(moved)
    assert h["psi6_global"] == pytest.approx(base["psi6_global"], abs=1e-12)
    assert h["psi6_local"] == pytest.approx(base["psi6_local"], abs=1e-12)


def test_degenerate_input_is_refused():
    box = Box([5.0, 5.0])
    with pytest.raises(InputError, match="no bonds"):
        hexatic_order(Network([[1.0, 1.0], [3.0, 1.0]], [1.0, 1.0], np.zeros((0, 2), int), box))
    with pytest.raises(InputError, match="needs a Network"):
        hexatic_order(np.zeros((3, 2)))
