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
