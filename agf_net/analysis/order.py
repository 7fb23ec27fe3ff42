"""Hexatic (six-fold bond-orientational) order of a network: how crystalline a packing is.

The paper (Sec. III.B) takes a 50:50 mixture of diameter ratio 1.1 "to prevent formation of
hexagonal ordered structures", but at that ratio a jammed packing of disks still forms
hexagonal grains, more or fewer from seed to seed (``validation/packing_order.md``).  This
module measures it, over the network's bonds (pairs with r <= 1.1 d_ij, the model's
neighbours), so that a run can say how ordered its initial packing was.

For disk ``i`` with bonds to ``j`` at angles ``theta_ij`` (minimum image)::

    psi6_i = (1 / z_i) sum_j exp(6 i theta_ij)

``global`` is ``|mean_i psi6_i|`` (1 for one perfect triangular crystal, ~ N^-1/2 for
orientational disorder; grains of different orientation lower it) and ``local`` is
``mean_i |psi6_i|`` (1 for a triangular neighbourhood everywhere, whatever the grains'
orientations).  Both average over the disks with at least one bond.
"""
from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..network import Network

__all__ = ["hexatic_order"]


def hexatic_order(net: Network) -> dict:
    """Global and local hexatic order of ``net``'s bond network.

    Parameters
    ----------
    net : Network
        Positions ``(N, 2)`` and bonds ``(M, 2)``; the box gives the minimum image.

    Returns
    -------
    dict
        ``{"psi6_global": float, "psi6_local": float, "psi6_disks": int}``, the last the
        number of disks with at least one bond (averaged over).  O(N + M).

    Raises
    ------
    InputError
        If no disk has a bond (the order is undefined).

    Examples
    --------
    An 8 x 8 triangular lattice, periodic both ways, is one perfect crystal:

    >>> import numpy as np
    >>> from agf_net.box import Box
    >>> from agf_net.network import Network, build_bonds
    >>> i, j = np.meshgrid(np.arange(8), np.arange(8), indexing="ij")
    >>> pos = np.stack([i.ravel() + 0.5 * (j.ravel() % 2), j.ravel() * np.sqrt(3) / 2], 1)
    >>> box = Box([8.0, 8 * np.sqrt(3) / 2], periodic=[True, True])
    >>> net = Network(pos, np.ones(64), build_bonds(pos, np.ones(64), box), box)
    >>> round(hexatic_order(net)["psi6_global"], 12)
    1.0
    """
    if not isinstance(net, Network):
        raise InputError(f"hexatic_order needs a Network, got {type(net).__name__}")
    b = net.bonds
    if b.shape[0] == 0:
        raise InputError("hexatic_order: the network has no bonds")
    d = net.box.minimum_image(net.pos[b[:, 1]] - net.pos[b[:, 0]])
    e6 = np.exp(6j * np.arctan2(d[:, 1], d[:, 0]))  # the same for j -> i (theta + pi)
    z = np.bincount(b.ravel(), minlength=net.n)
    s = np.zeros(net.n, complex)
    np.add.at(s, b[:, 0], e6)
    np.add.at(s, b[:, 1], e6)
    has = z > 0
    psi = s[has] / z[has]
    return {"psi6_global": float(abs(psi.mean())), "psi6_local": float(np.abs(psi).mean()),
            "psi6_disks": int(has.sum())}
