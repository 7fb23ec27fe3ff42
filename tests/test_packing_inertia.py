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


def test_negative_modes_match_a_dense_eigensolve(packing64):
    """The modes of the pushed-in disk's packing: the same eigenvalues below -1e-10 as a dense
    eigensolve of the same pinned Hessian, lowest first, each with a participation in [1, N]."""
    p = packing64
    pos = p.pos.copy()
    pos[0] = pos[1] + np.array([0.3, 0.0])
    H, pairs = pi.contact_hessian(pos % p.box.lengths[0], pi.bidisperse_diameters(64), p.box)
    dense = np.linalg.eigvalsh((H + sp.tril(H, -1).T).toarray())
    modes = pi.negative_modes(H, pairs, 64)
    expected = dense[dense < -1e-10]
    assert len(expected) >= 1 and len(modes) == len(expected)
    np.testing.assert_allclose([m["eigenvalue"] for m in modes], expected, rtol=1e-8)
    assert all(1.0 <= m["participation"] <= 64.0 and 0 < m["top_weight"] <= 1.0 for m in modes)
    assert pi.negative_modes(H, pairs, 64) == modes  # a fixed Lanczos start: the same bits every time


def test_a_one_disk_mode_has_participation_one():
    """Four disks, disk 0 pinned (most contacts); a negative diagonal entry on the reduced dof 2,
    i.e. disk 2's x: one mode, eigenvalue -2, on disk 2 alone (its 2 contacts)."""
    pairs = np.array([(0, 1), (0, 2), (0, 3), (1, 2)])
    H = sp.csc_matrix(np.diag([1.0, 1.0, -2.0, 1.0, 1.0, 1.5]))
    (mode,) = pi.negative_modes(H, pairs, 4)
    assert mode["eigenvalue"] == pytest.approx(-2.0, rel=1e-10)
    assert mode["participation"] == pytest.approx(1.0) and mode["top_weight"] == pytest.approx(1.0)
    assert mode["top_contacts"] == 2


def test_modes_file_lists_the_negative_modes(tmp_path, packing64):
    from bench_packing import checkpointer

    p = packing64
    pos = p.pos.copy()
    pos[0] = pos[1] + np.array([0.3, 0.0])
    checkpointer(tmp_path, 64, 7)(1, {"unit": (pos % p.box.lengths[0]) / p.box.lengths[0],
                                      "pos": pos % p.box.lengths[0], "phi": p.phi, "L": p.box.lengths[0],
                                      "kind": "unstable", "energy_per_disk": 1.0, "max_force": 1.0,
                                      "ftol": p.ftol, "seconds": 0.0})
    out, modes = tmp_path / "inertia.csv", tmp_path / "modes.csv"
    assert pi.main([str(tmp_path / "n64_seed7_trial01.npz"), "--out", str(out), "--modes", str(modes)]) == 0
    lines = modes.read_text().splitlines()
    assert lines[0].split(",") == pi.MODE_FIELDS
    index = int(lines[1].split(",")[4])
    assert index >= 1 and len(lines) == 1 + index
