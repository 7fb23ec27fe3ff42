"""Helpers of ``validation/lammps_ref.py`` that need no LAMMPS (its other tests are skipped without it)."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))
import lammps_ref  # noqa: E402

from agf_net import Box, Network  # noqa: E402
from agf_net.network import build_bonds  # noqa: E402
from agf_net.check import mechanism_disks  # noqa: E402


def test_rigid_displacement_leaves_out_a_disk_turning_on_its_bond():
    """A rigid triangulated strip around the periodic x of the box (two rows of four disks) and
    disk 8 on one bond below disk 0: disk 8 turned about disk 0 by 0.2 rad, everything translated
    by (0.3, -0.1).  The plain mean carries 1/9 of disk 8's move onto every disk; without the
    mechanism disk the displacement is 0 to round-off."""
    rows = [[x, 5.0] for x in range(4)] + [[x + 0.5, 5.0 + 0.75 ** 0.5] for x in range(4)]
    pos = np.array(rows + [[0.0, 4.0]])
    box = Box([4.0, 12.0], [True, False])
    net = Network(pos, np.ones(9), build_bonds(pos, np.ones(9), box), box)
    moving = mechanism_disks(net)
    assert np.flatnonzero(moving).tolist() == [8]
    a = pos.copy()
    c, s = np.cos(0.2), np.sin(0.2)
    a[8] = pos[0] + np.array([[c, -s], [s, c]]) @ (pos[8] - pos[0])
    a += [0.3, -0.1]
    turn = 2.0 * np.sin(0.1)
    plain = lammps_ref.max_displacement(a, pos, box)
    assert abs(plain - 8 / 9 * turn) < 1e-12  # disk 8 less the mean; the strip gets turn / 9
    assert lammps_ref.max_displacement(a, pos, box, ~moving) < 1e-14
    assert lammps_ref.max_displacement(a, pos, box, np.zeros(9, bool)) == 0.0
