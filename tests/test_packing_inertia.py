"""validation/packing_inertia.py: Hessian inertia and backbone of checkpointed packing states."""
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

pytest.importorskip("sksparse.cholmod")

import packing_inertia as pi  # noqa: E402


def test_negative_count_is_the_inertia_of_a_dense_eigensolve():
    rng = np.random.default_rng(4)
    n = 40
    A = sp.random(n, n, density=0.15, random_state=5).toarray()
    A = A + A.T + np.diag(rng.normal(0.0, 1.0, n))  # indefinite, no zero eigenvalue nearby
    lam = np.linalg.eigvalsh(A)
    H = sp.csc_matrix(np.tril(A))
    for t in (1e-10, 0.3, 1.0):
        assert pi.negative_count(H, t) == int(np.sum(lam < -t))
    assert 0 < int(np.sum(lam < -0.3)) < n  # the check is not vacuous


def test_backbone_prunes_to_a_rigid_core():
    # K4 (every disk 3 contacts: isostatic, 6 = 2 * (4 - 1)) plus a disk on one contact and a
    # disk on two: both pruned, and pruning them leaves K4 intact
    k4 = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    pairs = np.array(k4 + [(3, 4), (2, 5), (4, 5)])
    rattlers, excess = pi.backbone(pairs, 6)
    assert (rattlers, excess) == (2, 0)
    # a fifth disk touching three of the core's: it stays; 9 contacts on 5 disks, one in excess
    pairs = np.array(k4 + [(0, 4), (1, 4), (2, 4)])
    assert pi.backbone(pairs, 5) == (0, 1)
    # a chain: everything goes
    assert pi.backbone(np.array([(0, 1), (1, 2)]), 3) == (3, 0)


def test_certified_packing_has_no_negative_direction(tmp_path, packing64):
    from bench_packing import checkpointer

    obs = checkpointer(tmp_path, 64, 7)
    p = packing64
    assert p.converged
    obs(1, {"unit": p.pos / p.box.lengths[0], "pos": p.pos, "phi": p.phi, "L": p.box.lengths[0],
            "kind": "jammed", "energy_per_disk": p.energy_per_disk, "max_force": p.max_force,
            "ftol": p.ftol, "seconds": 0.0})
    out = tmp_path / "inertia.csv"
    assert pi.main([str(tmp_path / "n64_seed7_trial01.npz"), "--out", str(out)]) == 0
    row = pi.analyse(tmp_path / "n64_seed7_trial01.npz")
    assert row["below_1e-10"] == 0 and row["below_10_max_force"] == 0
    assert row["contacts"] > 64 and row["backbone_excess"] >= 1  # jammed: at least one excess contact
    assert out.read_text().count("\n") == 2
    # a disk pushed deep into its neighbour: the strongly compressed pair's negative transverse
    # stiffness V'/r makes the Hessian indefinite, and the count sees it
    pos = p.pos.copy()
    pos[0] = pos[1] + np.array([0.3, 0.0])
    L = p.box.lengths[0]
    H, _ = pi.contact_hessian(pos % L, pi.bidisperse_diameters(64), p.box)
    assert pi.negative_count(H, 1e-10) >= 1


def test_bad_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_text("not a checkpoint")
    assert pi.main([str(bad), "--out", str(tmp_path / "x.csv")]) == 2
    assert "packing_inertia:" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()
