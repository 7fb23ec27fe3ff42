"""Graph analytics of constricted disks: percolation by winding, metrics, onset replay, CLI."""
import json
import math
from dataclasses import replace


import numpy as np
import pytest

from agf_net.analysis import (component_metrics, component_winding, constricted_graph,
                              edge_shift, percolates, percolating_components, percolation_onset,
                              snapshot_metrics, unwrap_component)
from agf_net.box import Box
from agf_net.errors import InputError
from agf_net.network import CONSTRICTED, Network, build_bonds


L = 10.0


def make_net(pos, bonds, state=None, box=(L, L), periodic=(True, False)):
    pos = np.asarray(pos, dtype=float)
    bonds = np.sort(np.asarray(bonds, dtype=np.int64).reshape(-1, 2), axis=1)
    bonds = bonds[np.lexsort((bonds[:, 1], bonds[:, 0]))]
    if state is None:
        state = np.full(len(pos), 2, dtype=np.int8)
    return Network(pos, np.ones(len(pos)), bonds, Box(box, periodic), state=np.asarray(state))


def chain_bonds(k, start=0):
    return [(start + i, start + i + 1) for i in range(k - 1)]


def x_ring(k=10, y=5.0):
    """k disks around the periodic x direction at spacing L/k, closed through the boundary."""
    pos = [((i + 0.5) * L / k, y) for i in range(k)]
    return make_net(pos, chain_bonds(k) + [(0, k - 1)])


def hexagon(center=(5.0, 5.0), a=1.0):
    """Centre disk plus its 6 neighbours on a triangular lattice, all nearest-neighbour bonds."""
    cx, cy = center
    pos = [(cx, cy)] + [(cx + a * math.cos(t), cy + a * math.sin(t))
                        for t in np.arange(6) * np.pi / 3]
    bonds = [(0, i) for i in range(1, 7)] + [(i, i % 6 + 1) for i in range(1, 7)]
    return pos, bonds


# ---------------------------------------------------------------- percolation
def test_ring_around_x_percolates_with_winding_one():
    net = x_ring()
    assert percolates(net)
    (comp,) = percolating_components(net)
    assert comp["size"] == 10 and comp["winding_x"] == 1 and comp["winding_y"] == 0
    assert not comp["percolates_y"]
    m = snapshot_metrics(net)
    assert m["percolates"] and m["n_percolating"] == 1 and m["percolating_sizes"] == [10]
    # a percolating component has no unwrapped shape: flagged, excluded from shape averages
    (c,) = component_metrics(net)
    assert not c["shape_defined"] and c["asphericity"] is None
    assert m["n_shape_components"] == 0 and m["mean_asphericity"] is None


def test_edge_shift_is_orientation_aware():
    net = x_ring()
    g = constricted_graph(net)
    assert g.edges[0, 9]["shift"] == (-1, 0)          # stored lo -> hi
    assert edge_shift(g, 0, 9) == (-1, 0) and edge_shift(g, 9, 0) == (1, 0)
    # x_9 - x_0 + shift * L is the (short) bond vector
    assert net.pos[9, 0] - net.pos[0, 0] + edge_shift(g, 0, 9)[0] * L == pytest.approx(-1.0)
    assert edge_shift(g, 3, 4) == (0, 0)


def test_ring_opened_by_one_active_disk_does_not_percolate():
    net = x_ring()
    st = net.state.copy()
    st[3] = 1
    opened = make_net(net.pos, net.bonds, st)
    assert not percolates(opened)
    m = snapshot_metrics(opened)
    assert m["n_constricted"] == 9 and m["n_components"] == 1 and m["largest"] == 9
    assert not m["percolates"]
    # the opened ring still crosses the boundary (bond 0-9); unwrapped it is a straight chain
    (c,) = component_metrics(opened)
    assert c["shape_defined"] and c["asphericity"] == pytest.approx(1.0)
    assert c["diameter"] == 8 and c["cyclomatic"] == 0


def test_cluster_straddling_boundary_does_not_percolate():
    pos, bonds = hexagon(center=(0.2, 5.0))          # centre next to x = 0, neighbours on both sides
    pos = np.array(pos)
    pos[:, 0] = np.mod(pos[:, 0], L)                   # stored wrapped, as in files
    net = make_net(pos, bonds)
    g = constricted_graph(net)
    assert any(d["shift"] != (0, 0) for _, _, d in g.edges(data=True))   # really crosses
    assert not percolates(net)
    w = component_winding(g, range(7))
    assert w["winding_x"] == 0 and w["winding_rank"] == 0
    xy = unwrap_component(net, list(range(7)))
    assert np.ptp(xy[:, 0]) == pytest.approx(2.0)      # contiguous, not spread over the box
    (c,) = component_metrics(net)
    assert c["shape_defined"] and c["cyclomatic"] == 6
    assert c["asphericity"] == pytest.approx(0.0, abs=1e-12)


def test_path_crossing_boundary_and_back_does_not_percolate():
    # U-shaped path: right across the boundary at y = 3, up, and back across at y = 4
    xs = [8.5, 9.5, 0.5, 1.5]
    pos = [(x, 3.0) for x in xs] + [(x, 4.0) for x in reversed(xs)]
    path = make_net(pos, chain_bonds(8))
    assert not percolates(path)
    # closing the U into a loop gives a cycle that crosses the boundary twice: winding 0
    loop = make_net(pos, chain_bonds(8) + [(0, 7)])
    assert not percolates(loop)
    (c,) = component_metrics(loop)
    assert c["cyclomatic"] == 1 and c["winding_x"] == 0 and c["shape_defined"]


def test_long_spiral_wider_than_box_does_not_percolate():
    # a path whose unwrapped x extent is 1.5 L without any wrapping cycle:
    # an extent-based criterion would call this percolating
    row1 = [(i + 0.5, 2.0) for i in range(10)]                 # x 0.5 .. 9.5
    up = [(9.5, 3.0)]
    row2 = [((9.5 + i) % L, 4.0) for i in range(1, 7)]         # continues across x = L to 5.5
    pos = row1 + up + row2
    net = make_net(pos, chain_bonds(len(pos)))
    xy = unwrap_component(net, list(range(len(pos))))
    assert np.ptp(xy[:, 0]) > 1.4 * L
    assert not percolates(net)
    # bonding the row-2 disk at x = 0.5 (index 11) back down to disk 0 through a disk at
    # (0.5, 3) closes a cycle that goes once around x
    assert pos[11] == (0.5, 4.0)
    pos3 = pos + [(0.5, 3.0)]
    k = len(pos3) - 1
    wrapped = make_net(pos3, chain_bonds(len(pos)) + [(0, k), (11, k)])
    assert percolates(wrapped)
    assert percolating_components(wrapped)[0]["winding_x"] == 1


def test_winding_in_periodic_y_and_diagonal():
    box = (L, L)
    ring_y = [(5.0, (i + 0.5) * L / 10) for i in range(10)]
    net = make_net(ring_y, chain_bonds(10) + [(0, 9)], box=box, periodic=(True, True))
    assert not percolates(net)                               # x: no
    assert percolates(net, "y") and percolates(net, "any")
    (c,) = percolating_components(net, "y")
    assert c["winding_y"] == 1 and c["winding_x"] == 0
    m = snapshot_metrics(net)
    assert m["percolates"] is False and m["percolates_y"] is True
    assert m["mean_asphericity"] is None                     # winds in y: shape excluded
    # a diagonal ring winds once in x and once in y: it percolates along x
    diag = [((i + 0.5), (i + 0.5)) for i in range(10)]
    net = make_net(diag, chain_bonds(10) + [(0, 9)], box=box, periodic=(True, True))
    (c,) = percolating_components(net, "x")
    assert (c["winding_x"], c["winding_y"], c["winding_rank"]) == (1, 1, 1)
    # the same ring in a box free along y would be cut by the boundary: no bond 0-9 possible;
    # with y free, y shifts are 0 by construction
    assert not percolates(make_net(diag, chain_bonds(10), box=box))


def test_double_winding_gcd():
    # 20 disks going twice around x (a helix, topologically), closed: winding 2
    pos = [((0.5 * i + 0.25) % L, 3.0 + 0.1 * i) for i in range(20)]
    net = make_net(pos, chain_bonds(20) + [(0, 19)])
    (c,) = percolating_components(net)
    # spacing 0.5, 20 disks: total x advance 10 = one turn
    assert c["winding_x"] == 1
    pos = [((1.0 * i + 0.25) % L, 3.0 + 0.1 * i) for i in range(20)]
    net = make_net(pos, chain_bonds(20) + [(0, 19)])
    (c,) = percolating_components(net)
    assert c["winding_x"] == 2


def test_unwrap_component_errors():
    net = x_ring()
    with pytest.raises(InputError):
        unwrap_component(net, [])
    with pytest.raises(InputError):
        unwrap_component(net, [0, 5])            # not bonded to each other
    with pytest.raises(InputError):
        unwrap_component(net, [0, 0, 1])
    with pytest.raises(InputError):
        unwrap_component(net, [0, 99])


# ---------------------------------------------------------------- metrics
def test_chain_metrics():
    pos = [(2.0 + i, 5.0) for i in range(5)]
    m = snapshot_metrics(make_net(pos, chain_bonds(5)), include_components=True)
    assert m["n_constricted"] == 5 and m["n_components"] == 1 and m["largest"] == 5
    assert m["mean_constricted_neighbors"] == pytest.approx(1.6)
    assert (m["frac_neighbors_0"], m["frac_neighbors_1"], m["frac_neighbors_2"],
            m["frac_neighbors_3plus"]) == pytest.approx((0.0, 0.4, 0.6, 0.0))
    assert m["branch_fraction"] == 0.0 and m["mean_cyclomatic"] == 0.0
    assert m["bond_order_cos2"] == pytest.approx(1.0) and m["bond_nematic"] == pytest.approx(1.0)
    assert m["mean_asphericity"] == pytest.approx(1.0)
    assert m["mean_axis_cos2"] == pytest.approx(1.0)
    assert m["mean_axis_angle_deg"] == pytest.approx(0.0, abs=1e-9)
    assert m["mean_linearity"] == pytest.approx(1.0)
    (c,) = m["components"]
    assert c["diameter"] == 4 and c["degree_counts"] == [0, 2, 3] and c["branch_points"] == 0
    # the same chain along y
    pos = [(5.0, 2.0 + i) for i in range(5)]
    m = snapshot_metrics(make_net(pos, chain_bonds(5)))
    assert m["bond_order_cos2"] == pytest.approx(-1.0)
    assert m["mean_axis_angle_deg"] == pytest.approx(90.0)
    assert m["mean_axis_cos2"] == pytest.approx(-1.0)


def test_compact_cluster_metrics():
    pos, bonds = hexagon()
    m = snapshot_metrics(make_net(pos, bonds), include_components=True)
    assert m["n_constricted"] == 7 and m["n_cc_bonds"] == 12
    assert m["mean_constricted_neighbors"] == pytest.approx(24 / 7)
    assert m["frac_neighbors_3plus"] == 1.0 and m["branch_fraction"] == 1.0
    assert m["frac_neighbors_1"] == 0.0 and m["frac_neighbors_2"] == 0.0
    assert m["mean_cyclomatic"] == 6.0
    assert m["bond_order_cos2"] == pytest.approx(0.0, abs=1e-12)
    assert m["bond_nematic"] == pytest.approx(0.0, abs=1e-12)
    assert m["mean_asphericity"] == pytest.approx(0.0, abs=1e-12)
    assert m["mean_axis_cos2"] is None            # isotropic: no principal axis
    (c,) = m["components"]
    assert c["diameter"] == 2 and c["branch_points"] == 7
    assert m["mean_linearity"] == pytest.approx(2 / 6)


def test_mixed_snapshot_distribution_and_inactive_disks():
    chain = [(1.0 + i, 1.0) for i in range(5)]
    hexa, hb = hexagon(center=(5.0, 6.0))
    pos = chain + hexa + [(8.0, 9.0), (9.0, 9.0)]
    bonds = chain_bonds(5) + [(a + 5, b + 5) for a, b in hb] + [(12, 13), (4, 5)]
    st = np.full(len(pos), 2, np.int8)
    st[13] = 1                     # disk 12 constricted but its only partner is active
    st[5] = 0                      # hexagon centre inactive: ring of 6 remains, bond 4-5 cut
    m = snapshot_metrics(make_net(pos, bonds, st))
    assert m["n_constricted"] == 12 and m["n_components"] == 3 and m["largest"] == 6
    assert m["size_distribution"] == {"1": 1, "5": 1, "6": 1}
    assert m["diameter_vs_size"] == [[6, 3], [5, 4], [1, 0]]
    assert m["mean_cyclomatic"] == pytest.approx(1 / 3)        # ring 1, chain 0, single 0
    assert m["frac_neighbors_0"] == pytest.approx(1 / 12)
    assert m["frac_neighbors_2"] == pytest.approx(9 / 12)     # 3 chain interior + 6 ring
    assert m["frac_neighbors_1"] == pytest.approx(2 / 12)
    assert m["n_shape_components"] == 2
    # largest component over the constricted count (not N); <cos 2 theta> over the 10 c-c bonds
    # only (4 along x, 6 of the hexagon's ring summing to 0), not the bonds to the inactive centre
    # or the active disk 13 (which would give 4 / 18)
    assert m["largest_fraction"] == pytest.approx(6 / 12)
    assert m["n_cc_bonds"] == 10 and m["bond_order_cos2"] == pytest.approx(0.4)
    json.dumps(m, allow_nan=False)


@pytest.mark.parametrize("angle", [30.0, 150.0])
def test_tilted_chain_across_the_boundary(angle):
    """A straight chain at 30 or 150 degrees to x that crosses x = 0: bond vectors by minimum image
    (<cos 2 theta> = cos 60 = 0.5), principal axis folded into [0, 90] (30 degrees for both)."""
    t = math.radians(angle)
    pos = [((L - 1.5 + i * math.cos(t)) % L, 4.0 + i * math.sin(t)) for i in range(5)]
    m = snapshot_metrics(make_net(pos, chain_bonds(5)))
    assert m["bond_order_cos2"] == pytest.approx(0.5)
    assert m["mean_axis_angle_deg"] == pytest.approx(30.0) and m["mean_axis_cos2"] == pytest.approx(0.5)
    assert m["mean_asphericity"] == pytest.approx(1.0)


def test_asphericity_of_a_rectangle_by_hand():
    """Four disks at the corners of a 2 x 1 rectangle: gyration eigenvalues 1 and 1/4, asphericity
    ((1 - 1/4) / (1 + 1/4))^2 = 0.36, axis along x."""
    pos = [(4.0, 4.0), (6.0, 4.0), (6.0, 5.0), (4.0, 5.0)]
    m = snapshot_metrics(make_net(pos, [(0, 1), (1, 2), (2, 3), (0, 3)]), include_components=True)
    (c,) = m["components"]
    assert c["asphericity"] == pytest.approx(0.36) and c["rg"] == pytest.approx(math.sqrt(1.25))
    assert c["axis_angle_deg"] == pytest.approx(0.0, abs=1e-9)


def test_shapes_use_the_snapshot_own_shifts():
    """A graph built with another snapshot's shifts (valid for winding) gives the same shapes: a
    hexagon across x = 0 whose disk 1 crossed the boundary between the two snapshots."""
    pos, bonds = hexagon(center=(0.3, 5.0))
    a = make_net([(x % L, y) for x, y in pos], bonds)
    moved = a.pos.copy()
    moved[0, 0] = (moved[0, 0] - 0.4) % L  # the centre crosses x = 0 (0.3 -> 9.9)
    b = a.with_positions(moved)
    own = snapshot_metrics(b, include_components=True)
    foreign = snapshot_metrics(b, g=constricted_graph(b, images=a.bond_images()), include_components=True)
    assert not np.array_equal(a.bond_images(), b.bond_images())
    assert own["mean_asphericity"] < 1e-3 and own["components"][0]["rg"] < 1.0  # the compact hexagon
    for key in ("mean_asphericity", "mean_axis_cos2", "bond_order_cos2", "percolates"):
        assert foreign[key] == own[key], key
    assert foreign["components"][0]["rg"] == own["components"][0]["rg"]


def test_no_constricted_disks_and_json_types():
    net = make_net([(1.0, 1.0), (2.0, 1.0)], [(0, 1)], state=[1, 1])
    m = snapshot_metrics(net, include_components=True)
    assert m["n_constricted"] == 0 and m["n_components"] == 0 and m["largest"] == 0
    assert m["percolates"] is False and m["mean_constricted_neighbors"] is None
    text = json.dumps(m, allow_nan=False)
    assert json.loads(text) == m

    def plain(v):
        if isinstance(v, dict):
            return all(isinstance(k, str) and plain(x) for k, x in v.items())
        if isinstance(v, list):
            return all(plain(x) for x in v)
        return v is None or type(v) in (int, float, bool, str)

    assert plain(snapshot_metrics(x_ring(), include_components=True))


def test_input_error_without_state():
    net = x_ring()
    bare = Network(net.pos, net.diam, net.bonds, net.box)
    for fn in (constricted_graph, snapshot_metrics, percolates, percolating_components,
               component_metrics):
        with pytest.raises(InputError, match="state"):
            fn(bare)
    with pytest.raises(InputError):
        snapshot_metrics("not a network")


# ---------------------------------------------------------------- onset replay
def lattice_net(nx_=8, ny=6, periodic=(True, False)):
    """Triangular lattice filling a periodic-x box, bonds to nearest neighbours."""
    pos = np.array([((i + 0.5 * (j % 2)) * 1.0, (j + 0.5) * math.sqrt(3) / 2)
                    for j in range(ny) for i in range(nx_)])
    box = Box([nx_ * 1.0, ny * math.sqrt(3) / 2], periodic)
    bonds = build_bonds(pos, np.ones(len(pos)), box, cutoff=1.05)
    return Network(pos, np.ones(len(pos)), bonds, box, state=np.ones(len(pos), np.int8))


@pytest.mark.parametrize("seed", range(6))
def test_onset_replay_matches_snapshot_percolation(seed):
    base = lattice_net()
    rng = np.random.default_rng(seed)
    order = rng.permutation(base.n)
    res = percolation_onset(base, order)
    assert res["n_star"] is not None             # all constricted: the lattice wraps x
    # snapshots with some disks moved by a period (a boundary crossing): other image shifts
    pos = base.pos.copy()
    moved = rng.random(base.n) < 0.3
    pos[moved, 0] += base.box.lengths[0]
    for k in range(1, base.n + 1):
        st = np.ones(base.n, np.int8)
        st[order[:k]] = 2
        snap = Network(pos, base.diam, base.bonds, base.box, state=st)
        m = snapshot_metrics(snap)
        assert m["percolates"] == (k >= res["n_star"]), k
        assert m["largest"] == res["largest"][k - 1]
        assert m["n_components"] == res["n_components"][k - 1]


def test_onset_ring_closes_on_last_event_and_errors():
    base = x_ring()
    base = make_net(base.pos, base.bonds, state=np.ones(10, np.int8))
    res = percolation_onset(base, [4, 5, 6, 7, 8, 9, 0, 1, 2, 3], n_after=range(11, 21))
    assert res["n_star"] == 20 and res["event_index"] == 9
    assert res["largest"] == list(range(1, 11))
    assert res["percolates"] == [False] * 9 + [True]
    assert percolation_onset(base, [0, 1, 2])["n_star"] is None
    with pytest.raises(InputError):
        percolation_onset(base, [0, 1, 0])
    with pytest.raises(InputError):
        percolation_onset(base, [0, 10])


# ---------------------------------------------------------------- CLI
def save_npz(path, net, with_state=True):
    arrays = dict(pos=net.pos, diam=net.diam, bonds=net.bonds, box=net.box.lengths,
                  periodic=net.box.periodic)
    if with_state:
        arrays["state"] = net.state
    np.savez(path, **arrays)


def run_cli(argv, capsys):
    from agf_net.cli import main

    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_analyze_network_file(tmp_path, capsys):
    f = tmp_path / "ring.npz"
    save_npz(f, x_ring())
    code, out, err = run_cli(["analyze", str(f)], capsys)
    assert code == 0, err
    last = json.loads(out.strip().splitlines()[-1])
    assert last["n_constricted"] == 10 and last["n_components"] == 1 and last["largest"] == 10
    assert last["percolates"] is True
    assert last["mean_constricted_neighbors"] == pytest.approx(2.0)
    assert list(tmp_path.iterdir()) == [f]        # nothing written


def test_cli_analyze_bad_input_exit_2(tmp_path, capsys):
    f = tmp_path / "nostate.npz"
    save_npz(f, x_ring(), with_state=False)
    code, out, err = run_cli(["analyze", str(f)], capsys)
    assert code == 2 and "state" in err and len(err.strip().splitlines()) == 1
    assert out == ""
    code, out, err = run_cli(["analyze", str(tmp_path / "missing.npz")], capsys)
    assert code == 2
    junk = tmp_path / "junk.npz"
    junk.write_text("not a zip")
    code, out, err = run_cli(["analyze", str(junk)], capsys)
    assert code == 2
    odd = tmp_path / "oddbonds.npz"                   # bonds of shape (1, 3): malformed
    ring = x_ring()
    np.savez(odd, pos=ring.pos, diam=ring.diam, bonds=np.array([[0, 1, 2]]), box=ring.box.lengths,
             state=ring.state)
    code, out, err = run_cli(["analyze", str(odd)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    code, out, err = run_cli(["analyze", str(tmp_path)], capsys)   # dir without snapshots
    assert code == 2 and "run directory" in err


def make_run(tmp_path, events_text=None):
    """Ring of 10 around x plus 2 pendant disks; constriction order ring first, then pendants.

    Snapshots at n = 0, 5 and 12; the ring closes at event n = 10 (between snapshots).
    """
    ring = x_ring()
    pos = np.vstack([ring.pos, [[2.5, 6.0], [6.5, 6.0]]])
    bonds = np.vstack([ring.bonds, [[2, 10], [6, 11]]])
    order = [3, 4, 5, 6, 7, 8, 9, 0, 1, 2, 10, 11]
    run = tmp_path / "run"
    (run / "snapshots").mkdir(parents=True)
    for n_snap in (0, 5, 12):
        st = np.ones(12, np.int8)
        st[order[:n_snap]] = 2
        p = pos.copy()
        if n_snap == 12:
            p[0, 0] += L          # disk 0 stored one period away: other image shifts, same windings
        save_npz(run / "snapshots" / f"n{n_snap:03d}.npz", make_net(p, bonds, st))
    if events_text is None:
        rows = ["step,n,particle,stress,stress_max"]
        rows += [f"{k + 1},{k + 1},{p},0.5,1.0" for k, p in enumerate(order)]
        events_text = "\n".join(rows) + "\n"
    (run / "events.csv").write_text(events_text)
    return run


def test_cli_analyze_run_directory(tmp_path, capsys):
    run = make_run(tmp_path)
    code, out, err = run_cli(["analyze", str(run)], capsys)
    assert code == 0, err
    lines = out.strip().splitlines()
    last = json.loads(lines[-1])
    assert last["n_star"] == 10                    # event resolution, not the snapshot n = 12
    assert last["snapshots"] == 3
    assert last["n_constricted"] == 12 and last["percolates"] is True
    assert last["largest"] == 12 and last["n_components"] == 1
    assert last["mean_constricted_neighbors"] == pytest.approx(24 / 12)
    assert sum(1 for line in lines if line.startswith("n0")) == 3       # table rows
    res = json.loads((run / "analysis.json").read_text())
    assert res["n_star"] == 10 and res["warnings"] == []
    assert [s["n_constricted"] for s in res["snapshots"]] == [0, 5, 12]
    assert res["events"]["largest"][-1] == 12
    png = (run / "figures" / "analysis.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in run.rglob("*.part")]


@pytest.mark.parametrize("keep", [["n012.npz"], ["n005.npz", "n012.npz"]])
def test_cli_analyze_run_without_n000_still_finds_the_onset(tmp_path, capsys, keep):
    """Without the n = 0 snapshot the events are replayed from no constricted disk on the bonds of
    the earliest snapshot there is: n* is still the event-resolution onset (10), not that
    snapshot's count."""
    run = make_run(tmp_path)
    for f in (run / "snapshots").glob("n*.npz"):
        if f.name not in keep:
            f.unlink()
    code, out, err = run_cli(["analyze", str(run)], capsys)
    assert code == 0, err
    res = json.loads((run / "analysis.json").read_text())
    assert res["n_star"] == 10 and res["warnings"] == [] and res["base_snapshot"] == keep[0]
    assert res["events"]["n"][0] == 1


def test_cli_analyze_run_bad_events_exit_2(tmp_path, capsys):
    run = make_run(tmp_path, "step,n,particle,stress,stress_max\n1,1,99,0.1,1.0\n")
    code, out, err = run_cli(["analyze", str(run)], capsys)
    assert code == 2 and "99" in err
    assert not (run / "analysis.json").exists() and not (run / "figures").exists()
    run2 = make_run(tmp_path / "b", "step,particle\n1,3\n")
    code, out, err = run_cli(["analyze", str(run2)], capsys)
    assert code == 2 and "n" in err
    (run2 / "events.csv").unlink()
    code, out, err = run_cli(["analyze", str(run2)], capsys)
    assert code == 2 and "events.csv" in err


def test_cli_analyze_negative_n_and_unwritable_targets_exit_2(tmp_path, capsys):
    run = make_run(tmp_path, "step,n,particle,stress,stress_max\n1,-5,3,0.1,1.0\n")
    code, out, err = run_cli(["analyze", str(run)], capsys)
    assert code == 2 and "negative" in err and not (run / "analysis.json").exists()
    run2 = make_run(tmp_path / "b", "step,n,particle,stress,stress_max\n1,1,3,0.1,1.0\n")
    (run2 / "figures").write_text("not a directory")
    code, out, err = run_cli(["analyze", str(run2)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "figures" in err
    assert not (run2 / "analysis.json").exists()


def test_cli_analyze_writes_both_outputs_or_neither(tmp_path, capsys):
    """A figure that cannot be written (its path is a directory) leaves analysis.json as it was."""
    run = make_run(tmp_path)
    (run / "figures" / "analysis.png").mkdir(parents=True)
    code, out, err = run_cli(["analyze", str(run)], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert not (run / "analysis.json").exists() and not list(run.rglob("*.part"))
    (run / "analysis.json").write_text("old")
    code, out, err = run_cli(["analyze", str(run)], capsys)
    assert code == 2 and (run / "analysis.json").read_text() == "old"
    (run / "figures" / "analysis.png").rmdir()
    code, out, err = run_cli(["analyze", str(run)], capsys)
    assert code == 0 and json.loads((run / "analysis.json").read_text())["n_star"] == 10


def test_cli_analyze_run_from_a_source_with_constricted_disks(tmp_path, capsys):
    """A run whose source already has constricted disks (here {0, 1} of a ring around x) and no
    snapshot of its initial state: the events with n <= n0 of the base snapshot are some of its
    constricted disks, not all.  Replaying from the base minus those disks gives the onset at
    the event that closes the ring (n = 4); before the twentieth session the base's own n (5) was
    reported, with a warning that the events do not match (a helper's find)."""
    pos = [(0.5, 2.0), (1.5, 2.0), (2.5, 2.0), (3.5, 2.0), (1.0, 5.0), (2.0, 5.0), (3.0, 5.0)]
    bonds = [(0, 1), (0, 3), (1, 2), (2, 3), (4, 5), (5, 6)]
    state = np.array([2, 2, 2, 2, 1, 1, 2], np.int8)   # after the events 2 (n = 3), 3 (n = 4), 6 (n = 5)
    run = tmp_path / "rd"
    (run / "snapshots").mkdir(parents=True)
    save_npz(run / "snapshots" / "n005.npz", make_net(pos, bonds, state, box=(4.0, 8.0)))
    (run / "events.csv").write_text("step,n,particle,stress,stress_max\n"
                                    "1,3,2,0.1,0.1\n2,4,3,0.1,0.1\n3,5,6,0.1,0.1\n")
    code, out, err = run_cli(["analyze", str(run), "--no-figure"], capsys)
    assert code == 0, err
    res = json.loads((run / "analysis.json").read_text())
    assert res["n_star"] == 4 and res["warnings"] == [] and err == ""
    assert res["events"]["n"] == [3, 4, 5] and res["events"]["percolates"] == [False, True, True]


def test_cli_analyze_warns_about_missing_events_of_a_source_run(tmp_path, capsys):
    """Events missing from events.csv are not taken for a source's constricted disks: the base's
    disks that no event accounts for must be as many as the first event's step starts from (a
    reviewer's find: with the n = 4 row removed, n* = 3 and no warning)."""
    pos = [(0.5, 2.0), (1.5, 2.0), (2.5, 2.0), (3.5, 2.0), (1.0, 5.0), (2.0, 5.0), (3.0, 5.0)]
    bonds = [(0, 1), (0, 3), (1, 2), (2, 3), (4, 5), (5, 6)]
    run = tmp_path / "rd"
    (run / "snapshots").mkdir(parents=True)
    save_npz(run / "snapshots" / "n005.npz",
             make_net(pos, bonds, np.array([2, 2, 2, 2, 1, 1, 2], np.int8), box=(4.0, 8.0)))
    (run / "events.csv").write_text("step,n,particle,stress,stress_max\n1,3,2,0.1,0.1\n3,5,6,0.1,0.1\n")
    code, out, err = run_cli(["analyze", str(run), "--no-figure"], capsys)
    assert code == 0, err
    res = json.loads((run / "analysis.json").read_text())
    assert any("do not match" in w for w in res["warnings"]), res["warnings"]


# From a mutation audit (twenty-first session): each test kills a mutant that survived the suite.
def test_three_disk_ring_around_x_percolates():
    """The smallest winding cycle: three constricted disks bonded in a ring through the x edge of
    a box of length 3.3 (the suite's rings have more disks)."""
    from agf_net.analysis import percolates, percolating_components, snapshot_metrics
    L = 3.3
    box = Box([L, 10.0], [True, False])
    pos = np.array([[0.2, 5.0], [1.3, 5.0], [L - 0.9, 5.0]])
    net = Network(pos, np.ones(3), [[0, 1], [1, 2], [0, 2]], box,
                  state=np.full(3, CONSTRICTED, np.int8))
    comps = percolating_components(net)
    assert percolates(net) and len(comps) == 1 and comps[0]["winding_x"] == 1
    assert snapshot_metrics(net)["percolates"]
    # the same three disks as a triangle that does not wrap do not percolate
    tri = Network([[1.0, 5.0], [2.1, 5.0], [1.55, 5.0 + 1.1 * np.sqrt(3) / 2]], np.ones(3),
                  [[0, 1], [0, 2], [1, 2]], box, state=np.full(3, CONSTRICTED, np.int8))
    assert not percolates(tri)



def test_union_find_winding_is_the_gcd_of_every_cycle_and_onset_matches_bfs():
    """A 3 x 3 square lattice in a periodic-xy box: constricting row 0 and column 0 with the
    corner (0, 0) last closes an x ring and a y ring in the same event, so n* and n*_y are both 5,
    as the BFS winding test of the final snapshot says.  Directly: windings 2 and 3 around x give
    gcd 1, and a later y winding keeps the x one."""
    from agf_net.analysis import OffsetUnionFind, percolates, percolation_onset
    uf = OffsetUnionFind(2)
    uf.union(0, 1, (0, 0))
    uf.union(0, 1, (2, 0))
    uf.union(0, 1, (3, 0))
    uf.union(0, 1, (0, 1))
    assert uf.wind[uf.find(0)[0]] == (1, 1)
    a = 1.05
    box = Box([3 * a, 3 * a], [True, True])
    ij = np.array([(i, j) for j in range(3) for i in range(3)])  # disk k = i + 3 j
    pos = (ij + 0.5) * a
    net = Network(pos, np.ones(9), build_bonds(pos, np.ones(9), box), box, state=np.zeros(9, np.int8))
    order = [1, 2, 3, 6, 0]  # (1,0), (2,0), (0,1), (0,2), then the corner (0,0)
    out = percolation_onset(net, order)
    final = replace(net, state=np.where(np.isin(np.arange(9), order), CONSTRICTED, 0).astype(np.int8))
    assert percolates(final, "x") and percolates(final, "y")
    assert out["n_star"] == 5 and out["n_star_y"] == 5 and out["event_index"] == 4
