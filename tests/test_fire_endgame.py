"""validation/fire_endgame.py: FIRE from checkpointed packing states, and its compiled kernel."""
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

pytest.importorskip("sksparse.cholmod")
if shutil.which("gcc") is None:
    pytest.skip("no gcc for the scratch FIRE kernel", allow_module_level=True)

import fire_endgame as fe  # noqa: E402
from agf_net import packing as pk  # noqa: E402


def _checkpoint(tmp_path, p):
    from bench_packing import checkpointer

    checkpointer(tmp_path, 64, 7)(1, {"unit": p.pos / p.box.lengths[0], "pos": p.pos, "phi": p.phi,
                                      "L": p.box.lengths[0], "kind": "jammed", "energy_per_disk": p.energy_per_disk,
                                      "max_force": p.max_force, "ftol": p.ftol, "seconds": 0.0})
    return tmp_path / "n64_seed7_trial01.npz"


def test_kernel_energy_and_force_agree_with_the_packing_kernel(packing64):
    lib = fe.load_library()
    p = packing64
    L = p.box.lengths[0]
    pos = p.pos + 0.02 * np.random.default_rng(3).standard_normal(p.pos.shape)  # far from the minimum
    disks = pk._Disks(p.diam, L, skin=0.1)
    E, F, _ = disks.energy_forces(pos)
    # zero steps: the kernel only evaluates energy and max|F| at the start
    x, E0, fm, steps, _ = fe.fire(lib, disks, pos, 0.0, 0, log=lambda s: None)
    assert steps == 0 and np.array_equal(x, pos)
    assert E0 == pytest.approx(E, rel=1e-12) and E > 0
    assert fm == pytest.approx(float(np.max(np.hypot(F[:, 0], F[:, 1]))), rel=1e-12)
    # and FIRE lowers the energy from there
    _, E1, _, steps, _ = fe.fire(lib, disks, pos, 0.0, 200, log=lambda s: None)
    assert steps == 200 and E1 < 0.5 * E


def test_perturbed_certified_packing_is_found_again(tmp_path, packing64):
    f = _checkpoint(tmp_path, packing64)
    out = tmp_path / "fire.csv"
    assert fe.main([str(f), "--perturb", "1e-9", "--steps", "2e5", "--out", str(out), "--save", str(tmp_path)]) == 0
    lines = out.read_text().splitlines()
    assert len(lines) == 2
    row = dict(zip(lines[0].split(","), lines[1].split(",")))
    assert row["reached_ftol"] == "True" and row["certified"] == "True"
    assert float(row["fmax_end"]) <= packing64.ftol
    # the saved end state is a checkpoint of the same trial, at the FIRE positions
    z = np.load(tmp_path / "n64_seed7_trial01_fire.npz")
    assert z["pos"].shape == (64, 2) and float(z["max_force"]) == float(row["fmax_end"])
    assert float(z["phi"]) == packing64.phi
    d = pk._Disks(packing64.diam, float(z["L"]))
    _, F, _ = d.energy_forces(z["pos"])
    assert float(np.max(np.hypot(F[:, 0], F[:, 1]))) <= packing64.ftol


def test_bad_input_exits_2(tmp_path, capsys, packing64):
    bad = tmp_path / "bad.npz"
    bad.write_text("not a checkpoint")
    assert fe.main([str(bad), "--out", str(tmp_path / "x.csv")]) == 2
    assert "fire_endgame:" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()
    f = _checkpoint(tmp_path, packing64)
    assert fe.main([str(f), "--steps", "0"]) == 2
