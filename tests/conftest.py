import numpy as np
import pytest

from agf_net.box import Box
from agf_net.network import Network
from agf_net.packing import jammed_packing


@pytest.fixture(scope="session")
def packing64():
    return jammed_packing(64, np.random.default_rng(7))


@pytest.fixture(scope="session")
def net64(packing64):
    """A 64-disk bonded network, periodic x / free y, not yet relaxed."""
    return packing64.network()


def random_network(n=12, seed=0, periodic=(True, False), L=(6.0, 6.0), overlap_frac=0.5):
    """A small random network with bonds and some overlapping non-bonded pairs."""
    rng = np.random.default_rng(seed)
    pos = rng.random((n, 2)) * np.array(L)
    diam = rng.choice([1.0, 1.1], size=n)
    box = Box(L, periodic)
    from agf_net.network import pairs_within

    pairs = pairs_within(pos, box, 1.6)
    keep = rng.random(len(pairs)) < overlap_frac
    return Network(pos, diam, pairs[keep], box)


def brute_force_mechanics(net):
    """Energy, forces ``(N, 2)`` and particle stress ``(N,)`` by a plain loop over all pairs, for
    periodic-x / free-y networks (x images -1, 0, 1): bonded pairs are springs
    ``(1 - r/d_ij)^2 / 2`` at any r, other pairs only while ``r < d_ij``; the stress of Eq. (5)
    sums ``r/d_ij - 1`` over the interacting partners.  O(N^2): for small networks only."""
    assert tuple(net.box.periodic) == (True, False)
    bonded = set(map(tuple, net.bonds.tolist()))
    Lx = net.box.lengths[0]
    E, F, sigma = 0.0, np.zeros((net.n, 2)), np.zeros(net.n)
    for i in range(net.n):
        for j in range(i + 1, net.n):
            dij = 0.5 * (net.diam[i] + net.diam[j])
            d = min((net.pos[j] + (a * Lx, 0.0) - net.pos[i] for a in (-1, 0, 1)), key=np.linalg.norm)
            r = np.linalg.norm(d)
            if (i, j) in bonded or r < dij:
                E += 0.5 * (1.0 - r / dij) ** 2
                f = (r / dij - 1.0) / dij * d / r  # -dE/dx_i: a stretched pair pulls i towards j
                F[i] += f
                F[j] -= f
                sigma[i] += r / dij - 1.0
                sigma[j] += r / dij - 1.0
    return E, F, sigma


def brute_force_bonds(pos, diam, lengths, periodic=(True, True), cutoff=1.1):
    """Every pair with ``r <= cutoff * d_ij`` over the images -1, 0, 1 of the periodic directions."""
    shifts = [(a * lengths[0], b * lengths[1]) for a in ((-1, 0, 1) if periodic[0] else (0,))
              for b in ((-1, 0, 1) if periodic[1] else (0,))]
    bonds = set()
    for i in range(len(pos)):
        for j in range(i + 1, len(pos)):
            dij = 0.5 * (diam[i] + diam[j])
            if any(np.hypot(*(pos[j] + sh - pos[i])) <= cutoff * dij for sh in shifts):
                bonds.add((i, j))
    return bonds
