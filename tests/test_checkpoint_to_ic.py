"""validation/checkpoint_to_ic.py: a packing checkpoint as a packing.source gives the packing's network."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))

import checkpoint_to_ic as c2i  # noqa: E402
from agf_net.scene import load_scene  # noqa: E402
from agf_net.sources import network_from_source  # noqa: E402


def test_the_source_network_is_the_packings(packing64, tmp_path):
    ck = tmp_path / "n64_seed7_trial01.npz"
    np.savez(ck, unit=packing64.pos / packing64.box.lengths[0], pos=packing64.pos,
             phi=packing64.phi, L=packing64.box.lengths[0], energy_per_disk=packing64.energy_per_disk)
    ic = tmp_path / "ic.npz"
    assert c2i.main([str(ck), str(ic)]) == 0
    with np.load(ic) as d:
        np.testing.assert_array_equal(d["diam"], packing64.diam)
        np.testing.assert_array_equal(d["pos"], packing64.pos)
    net, info = network_from_source(load_scene(overrides={"packing": {"source": str(ic)}}))
    native = packing64.network(1.1, (True, False))
    assert info["n_bonds"] == native.n_bonds > 0
    key = lambda b: sorted(map(tuple, np.sort(b, axis=1)))
    assert key(net.bonds) == key(native.bonds)
    assert tuple(net.box.periodic) == (True, False)


def test_bad_checkpoints_exit_2_without_output(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    np.savez(bad, pos=np.zeros((5, 3)), L=3.0)
    nol = tmp_path / "nol.npz"
    np.savez(nol, pos=np.zeros((5, 2)))
    (tmp_path / "junk.npz").write_text("not a zip")
    for f in (bad, nol, tmp_path / "junk.npz", tmp_path / "missing.npz"):
        out = tmp_path / "out.npz"
        assert c2i.main([str(f), str(out)]) == 2 and not out.exists()
    assert capsys.readouterr().err.count("checkpoint_to_ic:") == 4
