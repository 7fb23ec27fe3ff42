"""The authors' 2021 scene (examples/authors-2021.toml) and agf_net.sources.

Data-dependent tests use the shared data folder next to the repository
(``<repo>/../shared/data/authors-2021``) and skip cleanly without it; the
error-path tests build their own small files.
"""
import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from agf_net import mechanics as mech
from agf_net.box import Box
from agf_net.cli import main
from agf_net.errors import InputError
from agf_net.network import ACTIVE, Network, constrict
from agf_net.scene import load_scene
from agf_net.solvers import relax
from agf_net.sources import active_band, edge_layers, masses, network_from_source, y_offsets

REPO = Path(__file__).resolve().parents[1]
SCENE = REPO / "examples" / "authors-2021.toml"
DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "authors-2021"

needs_data = pytest.mark.skipif(not (DATA / "ic6400.npz").is_file() or not (DATA / "strip.npz").is_file(),
                                reason=f"authors' 2021 data not found at {DATA}")


@pytest.fixture(scope="module")
def strip_data():
    with np.load(DATA / "strip.npz") as d:
        return {k: d[k] for k in d.files}


@pytest.fixture(scope="module")
def scene():
    return load_scene(SCENE)


@pytest.fixture(scope="module")
def built(scene):
    """The scene's network (Newton first relaxation, tethers, states) and its info."""
    return network_from_source(scene)


def _pairs(bonds):
    return set(map(tuple, np.sort(bonds, axis=1).tolist()))


# ----------------------------------------------------------------------------
# data-dependent
@needs_data
def test_scene_source_resolves_next_to_repo(scene):
    assert Path(scene["packing"]["source"]) == (DATA / "ic6400.npz").resolve()


@needs_data
def test_strip_and_bonds_match_program(scene, strip_data):
    """2077 disks, the same disks and positions, 5198 bonds: the same pairs as the program's."""
    sc = load_scene(SCENE, {"network": {"tether_width": 0.0, "tether_k": 0.0},
                            "activity": {"active_by": "initial"}})
    net, info = network_from_source(sc)
    assert info["positions"] == "source" and "first_relaxation" not in info
    assert net.n == 2077 == strip_data["pos"].shape[0]
    np.testing.assert_array_equal(net.meta["source_index"], strip_data["ic_index"])
    np.testing.assert_array_equal(net.pos, strip_data["pos"])
    np.testing.assert_array_equal(net.diam, strip_data["diam"])
    assert net.n_bonds == 5198 and info["bond_ties"] == 0
    ic = strip_data["ic_index"]
    assert _pairs(ic[net.bonds]) == _pairs(ic[strip_data["bonds"]])
    assert list(net.box.periodic) == [True, False]
    np.testing.assert_allclose(net.box.lengths, strip_data["box"])
    # loading the IC, cutting the strip and building the bonds: well under a second
    assert info["seconds_load"] + info["seconds_strip_bonds"] < 1.0


@needs_data
def test_selection_rules_reproduce_program_on_its_relaxed_positions(scene, strip_data):
    """Our tether and active rules, applied to the program's own relaxed positions: 133 and 971."""
    box = Box(strip_data["box"], (True, False))
    dy = y_offsets(strip_data["pos_relaxed"], box, scene["packing"]["strip_center"])
    top, bottom = edge_layers(dy, scene["packing"]["strip_half_width"], scene["network"]["tether_width"])
    np.testing.assert_array_equal(top | bottom, strip_data["tethered"])
    assert (top | bottom).sum() == 133
    np.testing.assert_array_equal(top, strip_data["tether_side"] == 1)
    np.testing.assert_array_equal(bottom, strip_data["tether_side"] == 2)
    act = active_band(dy, scene["activity"]["active_half_width"])
    np.testing.assert_array_equal(act, strip_data["active"])
    assert act.sum() == 971
    assert math.isclose(scene["network"]["tether_k"], float(strip_data["k_tether"]), rel_tol=1e-15)
    names = list(strip_data["param_names"])
    params = dict(zip(names, strip_data["params"]))
    assert math.isclose(scene["activity"]["stress_scale"], params["ave_single_deform"], rel_tol=1e-15)
    assert math.isclose(scene["activity"]["active_half_width"], params["active_half_width"], rel_tol=1e-8)
    assert scene["activity"]["beta"] == params["beta"] and scene["activity"]["floor"] == params["cut"]
    assert scene["activity"]["constriction_factor"] == params["constriction_rate"]


@needs_data
def test_first_relaxation_newton_vs_program(built, strip_data, scene):
    """Exact first relaxation: same minimum as the program's loose one, counts differ at band edges."""
    net, info = built
    fr = info["first_relaxation"]
    assert info["positions"] == "relaxed" and fr["converged"] and fr["max_force"] <= 1e-12
    # momentum conservation of the program's MD: the mass-weighted centre is that of the trimmed IC
    m = masses(net.diam)
    np.testing.assert_allclose(m @ net.pos / m.sum(), m @ strip_data["pos"] / m.sum(), atol=1e-9)
    np.testing.assert_allclose(m @ strip_data["pos_relaxed"] / m.sum(), m @ strip_data["pos"] / m.sum(),
                               atol=1e-9)
    deg = np.bincount(net.bonds.ravel(), minlength=net.n)
    diff = np.hypot(*(net.pos - strip_data["pos_relaxed"]).T)
    assert diff[deg >= 2].max() < 0.25  # loose vs exact: ~0.05 typical, 0.17 at most here
    # Newton from the program's relaxed state reaches our equilibrium (up to the three dangling
    # disks' free rotations and a rigid shift)
    back = relax(Network(strip_data["pos_relaxed"], net.diam, net.bonds, net.box))
    u = back.network.pos - strip_data["pos_relaxed"]
    u -= m @ u / m.sum()
    d = np.hypot(*(strip_data["pos_relaxed"] + u - net.pos).T)
    assert d[deg >= 2].max() < 1e-3
    # counts: same rules, exact positions
    assert info["n_disks"] == 2077 and info["n_bonds"] == 5198
    assert info["n_active"] == 965 and info["n_tethered"] == 140
    assert info["n_tethered_top"] == 68 and info["n_tethered_bottom"] == 72
    # every disk classified differently from the program lies within its displacement
    # difference of a band edge
    h, a, w = (scene["packing"]["strip_half_width"], scene["activity"]["active_half_width"],
               scene["network"]["tether_width"])
    ya = np.abs(strip_data["pos_relaxed"][:, 1])
    bad_a = (net.state == ACTIVE) != strip_data["active"]
    assert np.all(np.abs(ya[bad_a] - a) <= diff[bad_a])
    bad_t = (net.tether_k > 0) != strip_data["tethered"]
    edge = np.minimum(np.abs(ya[bad_t] - (h - w)), np.abs(ya[bad_t] - h))
    assert np.all(edge <= diff[bad_t])
    # anchors are the returned (relaxed) positions, stiffness only on the layers
    np.testing.assert_array_equal(net.tether_anchor, net.pos)
    assert set(np.unique(net.tether_k)) == {0.0, scene["network"]["tether_k"]}


@needs_data
def test_tethered_network_newton_without_pinning_and_positive_definite(built):
    net, _ = built
    assert net.has_tethers
    res = relax(net, ftol=1e-12)
    assert res.converged and res.stats["pinned_dofs"] == []
    act = np.flatnonzero(net.state == ACTIVE)
    c = constrict(res.network, act[::97], 0.6)
    res2 = relax(c, ftol=1e-12)
    assert res2.converged and res2.max_force <= 1e-12
    assert res2.stats["pinned_dofs"] == [] and res2.stats["shifts"] == []
    v0 = np.random.default_rng(0).random(2 * net.n)  # ARPACK's own start depends on earlier calls
    for state in (res.network, res2.network):
        H = mech.hessian(state).tocsc()
        low = spla.eigsh(H, k=2, sigma=-1e-2, which="LM", return_eigenvectors=False, v0=v0)
        assert low.min() > 1e-4  # ~1.3e-3 here; without tethers: 5 zero modes
    bare = Network(res.network.pos, res.network.diam, res.network.bonds, res.network.box)
    low = spla.eigsh(mech.hessian(bare).tocsc(), k=6, sigma=-1e-2, which="LM", return_eigenvectors=False, v0=v0)
    assert np.sum(np.abs(low) < 1e-10) == 5  # 2 translations + 3 dangling disks


@needs_data
def test_short_run_of_scene(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["run", str(SCENE), "--n-target", "5", "--no-figures", "--out", str(out)])
    stdout, stderr = capsys.readouterr()
    assert code == 0, stderr
    last = json.loads(stdout.strip().splitlines()[-1])
    assert last["n"] == 5 and last["stop_reason"] == "n_target reached"
    snaps = sorted(p.name for p in (out / "snapshots").glob("n*.npz"))
    assert snaps == ["n000.npz", "n005.npz"]
    anchors = []
    for name in snaps:
        with np.load(out / "snapshots" / name) as d:
            assert "tether_anchor" in d.files and "tether_k" in d.files
            assert int(np.sum(d["tether_k"] > 0)) == 140
            anchors.append(d["tether_anchor"])
            assert d["pos"].shape == (2077, 2) and d["bonds"].shape == (5198, 2)
    np.testing.assert_array_equal(anchors[0], anchors[1])
    with np.load(out / "snapshots" / "n005.npz") as d:
        assert int(np.sum(d["state"] == 2)) == 5
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_active_initial"] == 965 and summary["n_disks"] == 2077


# ----------------------------------------------------------------------------
# sources without the data
def _ic(tmp_path, name="ic.npz", nx=20, ny=24, seed=3, **extra):
    """A fully periodic, slightly disordered triangular configuration, positions in [-L/2, L/2)."""
    rng = np.random.default_rng(seed)
    a = 1.06
    Lx, Ly = nx * a, ny * a * math.sqrt(3) / 2
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny))
    pos = np.column_stack([(ix + 0.5 * (iy % 2)).ravel() * a, iy.ravel() * a * math.sqrt(3) / 2])
    pos += 0.03 * rng.standard_normal(pos.shape)
    pos -= np.array([Lx, Ly]) * np.rint(pos / np.array([Lx, Ly]))
    diam = np.where(rng.random(len(pos)) < 0.5, 1.0, 1.1)
    path = tmp_path / name
    np.savez(path, pos=pos, diam=diam, box=np.array([Lx, Ly]), **extra)
    return path


def _scene(source, **sections):
    over = {"packing": {"source": str(source)}}
    for sec, vals in sections.items():
        over.setdefault(sec, {}).update(vals)
    return load_scene(None, over)


def _raises_one_line(scene, match):
    with pytest.raises(InputError, match=match) as exc:
        network_from_source(scene)
    assert "\n" not in str(exc.value)


def test_missing_source(tmp_path):
    _raises_one_line(_scene(tmp_path / "nope.npz"), "no such file")


def test_missing_source_cli_exit_2(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text('[packing]\nsource = "nope.npz"\n')
    code = main(["run", str(scene), "--out", str(tmp_path / "out"), "--no-figures"])
    _, err = capsys.readouterr()
    assert code == 2 and "no such file" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_malformed_sources(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    _raises_one_line(_scene(bad), "not a readable")
    arr = tmp_path / "arr.npy"
    np.save(arr, np.zeros(3))
    _raises_one_line(_scene(arr), "single array")
    nodiam = tmp_path / "nodiam.npz"
    np.savez(nodiam, pos=np.zeros((4, 2)), box=np.array([5.0, 5.0]))
    _raises_one_line(_scene(nodiam), "missing key 'diam'")
    nan = tmp_path / "nan.npz"
    np.savez(nan, pos=np.full((4, 2), np.nan), diam=np.ones(4), box=np.array([5.0, 5.0]))
    _raises_one_line(_scene(nan), "NaN")
    shape = tmp_path / "shape.npz"
    np.savez(shape, pos=np.zeros((4, 3)), diam=np.ones(4), box=np.array([5.0, 5.0]))
    _raises_one_line(_scene(shape), "shape")
    badnet = tmp_path / "badnet.npz"
    np.savez(badnet, pos=np.zeros((4, 2)) + np.arange(4)[:, None], diam=np.ones(4),
             box=np.array([9.0, 9.0]), bonds=np.array([[0, 7]]))
    _raises_one_line(_scene(badnet), "out of range")
    grid = np.stack(np.meshgrid(np.arange(3.0), np.arange(3.0)), -1).reshape(-1, 2) * 1.5
    for name, arrays, match in (
            ("strpos", {"pos": grid.astype(str)}, "pos must be real numbers"),
            ("cdiam", {"diam": np.ones(9) + 0j}, "diam must be real numbers"),
            ("same", {"pos": np.concatenate([grid[:8], grid[:1]])}, "same position")):
        path = tmp_path / f"{name}.npz"
        np.savez(path, **{"pos": grid, "diam": np.ones(9), "box": np.array([4.5, 4.5]), **arrays})
        _raises_one_line(_scene(path), match)


def test_empty_strip(tmp_path):
    src = _ic(tmp_path)
    # a strip between two disks' y: pick a gap in the sorted y values
    with np.load(src) as d:
        y = np.sort(d["pos"][:, 1])
    k = int(np.argmax(np.diff(y)))
    y0, h = 0.5 * (y[k] + y[k + 1]), 0.4 * (y[k + 1] - y[k])
    _raises_one_line(_scene(src, packing={"strip_center": y0, "strip_half_width": h}), "contains no disk")
    # a centre far outside the disks (where y - y0 keeps no digit of y) is refused as such
    _raises_one_line(_scene(src, packing={"strip_center": 1e300, "strip_half_width": h}),
                     r"strip_center' = 1e\+300 lies far outside the source's disks")


def test_strip_wider_than_box_and_tethers_without_strip(tmp_path):
    src = _ic(tmp_path)
    _raises_one_line(_scene(src, packing={"strip_center": 0.0, "strip_half_width": 12.0}), "half the source box")
    _raises_one_line(_scene(src, network={"tether_width": 1.0, "tether_k": 0.1}), "needs a strip")
    with pytest.raises(InputError, match="tether_k' must be at most"):  # refused with the scene
        _scene(src, packing={"strip_center": 0.0, "strip_half_width": 3.0},
               network={"tether_width": 1.0, "tether_k": 1e300})
    _raises_one_line(_scene(src, packing={"strip_center": 0.0, "strip_half_width": 3.0},
                            network={"boundary": "periodic-xy"}), "periodic-x")
    _raises_one_line(_scene(src, packing={"strip_center": 0.0, "strip_half_width": 3.0},
                            activity={"active_half_width": 1e-9}), "active band")


def test_strip_across_periodic_y_edge_and_relaxed_selection(tmp_path):
    """A strip centred on the y edge of a periodic IC is contiguous; tethers and states by relaxed y."""
    src = _ic(tmp_path)
    L = 24 * 1.06 * math.sqrt(3) / 2
    sc = _scene(src, packing={"strip_center": L / 2, "strip_half_width": 3.0},
                network={"tether_width": 1.0, "tether_k": 0.05},
                activity={"active_half_width": 1.0, "active_by": "relaxed"}, run={"n_target": 1})
    net, info = network_from_source(sc)
    assert np.all(np.abs(net.pos[:, 1] - L / 2) <= 3.0 + 1.0)  # contiguous around y0 (relaxed)
    with np.load(src) as d:
        y = d["pos"][:, 1]
    dy = y - L / 2 - L * np.rint((y - L / 2) / L)
    assert net.n == int(np.sum(np.abs(dy) <= 3.0))
    assert np.any(y > 0) and np.any(y < 0)
    assert info["positions"] == "relaxed" and info["first_relaxation"]["converged"]
    assert 0 < info["n_tethered"] < net.n and 0 < info["n_active"] < net.n
    dyr = net.pos[:, 1] - L / 2
    top, bottom = edge_layers(dyr, 3.0, 1.0)
    np.testing.assert_array_equal(net.tether_k > 0, top | bottom)
    np.testing.assert_array_equal(net.state == ACTIVE, np.abs(dyr) <= 1.0)
    np.testing.assert_array_equal(net.tether_anchor, net.pos)


def test_network_source_keeps_bonds_states_tethers(tmp_path):
    """A network file: its bonds, state and tethers are used; a strip keeps the bonds inside it."""
    src = _ic(tmp_path)
    net0, _ = network_from_source(_scene(src, network={"boundary": "periodic-xy"}))
    rng = np.random.default_rng(0)
    state = rng.integers(0, 3, net0.n).astype(np.int8)
    k = np.where(rng.random(net0.n) < 0.2, 0.1, 0.0)
    path = tmp_path / "net.npz"
    np.savez(path, pos=net0.pos, diam=net0.diam, bonds=net0.bonds, box=net0.box.lengths,
             periodic=np.array([True, True]), state=state, tether_anchor=net0.pos + 0.01, tether_k=k)
    net, info = network_from_source(_scene(path))
    assert info["state_from"] == "source file" and info["tethers_from"] == "source file"
    # scene keys that the file's own tethers / state would override are refused, not ignored
    with pytest.raises(InputError, match="tethers of its own"):
        network_from_source(_scene(path, network={"tether_width": 1.0, "tether_k": 0.5}))
    with pytest.raises(InputError, match="decides the active"):
        network_from_source(_scene(path, activity={"active_half_width": 2.0}))
    np.testing.assert_array_equal(net.bonds, net0.bonds)
    np.testing.assert_array_equal(net.state, state)
    np.testing.assert_array_equal(net.tether_k, k)
    assert info["positions"] == "source"
    net2, info2 = network_from_source(_scene(path, packing={"strip_center": 0.0, "strip_half_width": 4.0}))
    idx = net2.meta["source_index"]
    inside = set(map(tuple, idx[net2.bonds].tolist()))
    expected = {tuple(b) for b in net0.bonds.tolist() if b[0] in set(idx.tolist()) and b[1] in set(idx.tolist())}
    assert inside == expected
    np.testing.assert_array_equal(net2.state, state[idx])
    assert list(net2.box.periodic) == [True, False]
