"""validation/authors2021_jamming.py: an IC taken through the packing protocol to jamming."""
import csv
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

pytest.importorskip("sksparse.cholmod")

import authors2021_jamming as aj  # noqa: E402
from conftest import brute_force_bonds  # noqa: E402


@pytest.fixture(scope="module")
def loose_ic(tmp_path_factory):
    """A certified packing of 64 disks far above jamming (E/N ~ 1e-6), in the IC file format."""
    from agf_net.packing import jammed_packing

    p = jammed_packing(64, np.random.default_rng(3), e_low=1e-6, e_high=2e-6)
    assert p.converged
    path = tmp_path_factory.mktemp("ic") / "ic64.npz"
    L = p.box.lengths[0]
    np.savez(path, pos=p.pos - L / 2, diam=p.diam, box=[L, L])  # like ic6400.npz: in [-L/2, L/2)
    return path, p


@pytest.mark.parametrize("window", [(1e-14, 2e-14), (1e-10, 2e-10)])
def test_taken_to_the_window_with_the_bonds_compared(loose_ic, tmp_path, window):
    path, p = loose_ic
    out, rep = tmp_path / "a.csv", tmp_path / "a.md"
    assert aj.main(["--ic", str(path), "--out", str(out), "--report", str(rep), "--window", *map(str, window),
                    "--checkpoint", str(tmp_path / "ck")]) == 0
    rows = list(csv.DictReader(out.open()))
    ic, first, last = rows[0], rows[1], rows[-1]
    assert len(rows) >= 3 and rep.read_text().startswith("# The authors' N = 64 packing")
    # the IC as read: its own energy (an independent all-pairs sum), no bond differing from itself
    d = p.pos[:, None, :] - p.pos[None, :, :]
    L = p.box.lengths[0]
    d -= L * np.round(d / L)
    r = np.sqrt((d ** 2).sum(-1))
    dij = 0.5 * (p.diam[:, None] + p.diam[None, :])
    x = np.where((r < dij) & ~np.eye(64, dtype=bool), 1 - r / dij, 0.0)
    assert float(ic["energy_per_disk"]) == pytest.approx(0.25 * np.sum(x ** 2) / 64, rel=1e-4)
    assert ic["bond_difference"] == "0.00000" and ic["below_1e-10"] == "0"
    assert first["energy_per_disk"] == ic["energy_per_disk"]  # the run's first trial is the IC
    # decompressed to a certified state in the window, at a lower phi
    assert last["kind"] == "jammed (certified)" and window[0] <= float(last["energy_per_disk"]) <= window[1]
    assert float(last["phi"]) < float(ic["phi"]) and float(last["max_force"]) <= float(last["ftol"])
    # bond counts of every trial against an independent all-pairs computation
    ref = brute_force_bonds(p.pos, p.diam, p.box.lengths)
    files = sorted((tmp_path / "ck").glob("*.npz"))
    assert len(files) == len(rows) - 1
    for f, row in zip(files, rows[1:]):
        z = np.load(f)
        mine = brute_force_bonds(z["pos"], p.diam, [float(z["L"])] * 2)
        assert int(row["bonds"]) == len(mine)
        assert (int(row["bonds_missing"]), int(row["bonds_extra"])) == (len(ref - mine), len(mine - ref))


@pytest.mark.parametrize("bad", ["missing", "diam", "box"])
def test_bad_ic_is_exit_2_without_output(loose_ic, tmp_path, bad, capsys):
    path, p = loose_ic
    ic = tmp_path / "bad.npz"
    L = p.box.lengths[0]
    if bad == "diam":
        np.savez(ic, pos=p.pos, diam=p.diam[::-1], box=[L, L])
    elif bad == "box":
        np.savez(ic, pos=p.pos, diam=p.diam, box=[L, L + 1])
    out, rep = tmp_path / "a.csv", tmp_path / "a.md"
    assert aj.main(["--ic", str(ic), "--out", str(out), "--report", str(rep)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: cannot read the IC") and "\n" not in err
    assert not out.exists() and not rep.exists()
