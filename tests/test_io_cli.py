"""Network files, validation, and the relax command's contract (exit codes, JSON, no partial output)."""
import json

import numpy as np
import pytest

from agf_net.box import Box
from agf_net.cli import main
from agf_net.io import load_network, save_network
from agf_net.errors import InputError
from agf_net import mechanics as mech
from agf_net.mechanics import particle_stress
from agf_net.scene import load_scene


def write(tmp_path, name="in.npz", **arrays):
    path = tmp_path / name
    np.savez(path, **arrays)
    return path


def good_arrays(net):
    return dict(pos=net.pos, diam=net.diam, bonds=net.bonds, box=net.box.lengths,
                periodic=net.box.periodic)


def run_cli(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_round_trip(tmp_path, net64):
    path = tmp_path / "net.npz"
    save_network(net64, path)
    back = load_network(path)
    np.testing.assert_array_equal(back.bonds, net64.bonds)
    np.testing.assert_array_equal(back.diam, net64.diam)
    np.testing.assert_allclose(net64.box.wrap(net64.pos), back.pos)
    with np.load(path) as d:
        assert d["bonds"].dtype == np.int64 and d["pos"].dtype == np.float64
        assert np.all(d["pos"][:, 0] >= 0) and np.all(d["pos"][:, 0] < net64.box.lengths[0])
        np.testing.assert_allclose(d["stress"], particle_stress(net64))


def test_relax_command(tmp_path, capsys, net64):
    src = write(tmp_path, **good_arrays(net64))
    out = tmp_path / "out.npz"
    code, stdout, err = run_cli(["relax", src, "--out", out], capsys)
    assert code == 0, err
    last = json.loads(stdout.strip().splitlines()[-1])
    assert last["converged"] is True and last["max_force"] <= 1e-12
    for key in ("iterations", "energy", "seconds"):
        assert key in last
    relaxed = load_network(out)
    with np.load(out) as d:
        np.testing.assert_allclose(d["stress"], particle_stress(relaxed), atol=1e-12)


def _bad_cases(net):
    g = good_arrays(net)
    n = net.n
    cases = {}
    for key in ("pos", "diam", "bonds", "box"):
        d = dict(g); d.pop(key); cases[f"missing {key}"] = (d, key)
    d = dict(g); d["diam"] = net.diam[:-1]; cases["diam shape"] = (d, "diam")
    d = dict(g); p = net.pos.copy(); p[3, 1] = np.nan; d["pos"] = p; cases["nan pos"] = (d, "NaN")
    d = dict(g); p = net.pos.copy(); p[3, 0] = np.inf; d["pos"] = p; cases["inf pos"] = (d, "inf")
    d = dict(g); b = net.bonds.copy(); b[0, 1] = n + 5; d["bonds"] = b; cases["bond range"] = (d, "range")
    d = dict(g); b = net.bonds.copy(); b[0, 1] = b[0, 0]; d["bonds"] = b; cases["self bond"] = (d, "self")
    d = dict(g); dd = net.diam.copy(); dd[2] = 0.0; d["diam"] = dd; cases["zero diam"] = (d, "diam")
    d = dict(g); dd = net.diam.copy(); dd[2] = -1.0; d["diam"] = dd; cases["neg diam"] = (d, "diam")
    # a disk as wide as half the periodic box: refused on reading, naming the file (it was refused
    # later, without the file's name, when the pair list was built: a helper's find)
    d = dict(g); dd = net.diam.copy(); dd[2] = 0.5 * net.box.lengths[0]; d["diam"] = dd
    cases["disk of half the box"] = (d, "half_the_box.npz: the largest disk")
    d = dict(g); d["box"] = np.array([0.0, 5.0]); cases["zero box"] = (d, "box")
    d = dict(g); d["box"] = np.array([-3.0, 5.0]); cases["neg box"] = (d, "box")
    d = dict(g); d["box"] = np.array([3.0]); cases["box shape"] = (d, "box")
    d = dict(g); d["pos"] = net.pos[:, :1]; cases["pos shape"] = (d, "pos")
    d = dict(g); d["state"] = np.full(n, 7, np.int8); cases["bad state"] = (d, "state")
    d = dict(g); d["bonds"] = np.array([[0, 1, 2], [3, 4, 5]]); cases["bonds shape"] = (d, "bonds")
    d = dict(g); d["bonds"] = np.array([[0, 1, 2]]); cases["bonds shape 1x3"] = (d, "bonds")
    d = dict(g); d["periodic"] = np.array(["a", "b"]); cases["periodic type"] = (d, "periodic")
    # the shape of diam is named even when a (then also mismatched) stress is present
    d = dict(g); d["diam"] = net.diam[:-1]; d["stress"] = np.zeros(n); cases["diam shape with stress"] = (d, "diam")
    d = dict(g); d["stress"] = np.zeros(n) + 1j; cases["complex stress"] = (d, "stress")
    d = dict(g); d["pos"] = net.pos + 0j; cases["complex pos"] = (d, "real")
    # every key holds real numbers only: no complex (imaginary part dropped), no strings (parsed
    # by NumPy), no void or datetime values
    tk = np.zeros(n)
    extra = {"state": np.ones(n, np.int8), "stress": np.zeros(n), "tether_anchor": net.pos.copy(),
             "tether_k": tk}
    for key in ("pos", "diam", "bonds", "box", "state", "stress", "tether_anchor", "tether_k"):
        base = g[key] if key in g else extra[key]
        others = {k: v for k, v in extra.items() if k != key and (key.startswith("tether") == k.startswith("tether"))}
        for kind, bad in (("complex", np.asarray(base) + 1j), ("string", np.asarray(base).astype(str)),
                          ("void", np.zeros(np.shape(base), "V8")),
                          ("datetime", np.zeros(np.shape(base), "datetime64[s]"))):
            d = {**g, **others, key: bad}
            cases[f"{kind} {key}"] = (d, key)
    i, j = net.bonds[0]
    d = dict(g); p = net.pos.copy(); p[j] = p[i]; d["pos"] = p; cases["coincident bonded"] = (d, "same position")
    keys = set((net.bonds[:, 0] * n + net.bonds[:, 1]).tolist())
    a, b = next((a, b) for a in range(n) for b in range(a + 1, n) if a * n + b not in keys)
    d = dict(g); p = net.pos.copy(); p[b] = p[a] + [net.box.lengths[0], 0.0]; d["pos"] = p
    cases["coincident through the periodic x boundary"] = (d, "same position")
    return cases


def test_every_malformed_input_exit_2(tmp_path, capsys, net64):
    for name, (arrays, word) in _bad_cases(net64).items():
        src = write(tmp_path, name.replace(" ", "_") + ".npz", **arrays)
        out = tmp_path / ("out_" + name.replace(" ", "_") + ".npz")
        code, stdout, err = run_cli(["relax", src, "--out", out], capsys)
        assert code == 2, name
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err, (name, err)
        assert word.lower() in lines[0].lower(), (name, lines[0])
        assert not out.exists(), name
        with pytest.raises(InputError):
            load_network(src)


def test_object_array_named_and_unknown_keys_ignored(tmp_path, capsys, net64):
    """An object array (it would need pickle) is refused naming its key; a key that INTERFACES.md
    does not define is not read at all, even when it could not be."""
    g = good_arrays(net64)
    path = tmp_path / "obj.npz"
    np.savez(path, **{**g, "state": np.array([1] * net64.n, dtype=object)}, allow_pickle=True)
    code, _, err = run_cli(["relax", path, "--out", tmp_path / "o.npz"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "'state' is an object array" in err, err
    extra = tmp_path / "extra.npz"
    np.savez(extra, **g, notes=np.array([{"a": 1}], dtype=object), allow_pickle=True)
    assert np.array_equal(load_network(extra).bonds, net64.bonds)
    assert not (tmp_path / "o.npz").exists()


@pytest.mark.parametrize("rows, word", [(10**12, "too large"), (10**8, "unreadable")])
def test_a_header_claiming_a_huge_array_is_exit_2(tmp_path, capsys, net64, rows, word):
    """An array header that declares far more data than the file holds: one line, exit 2, no output
    (a helper's corrupted file made NumPy raise MemoryError and the CLI print a traceback)."""
    import io as _io
    import zipfile

    path, n = tmp_path / "huge.npz", net64.n
    with zipfile.ZipFile(path, "w") as z:
        for key, value in good_arrays(net64).items():
            b = _io.BytesIO()
            np.lib.format.write_array(b, np.asarray(value))
            raw = b.getvalue()
            if key == "pos":
                assert f"({n}, 2)".encode() in raw
                raw = raw.replace(f"({n}, 2)".encode(), f"({rows}, 2)".encode())
            z.writestr(key + ".npy", raw)
    for cmd in (["relax", path, "--out", tmp_path / "o.npz"], ["check", path]):
        code, _, err = run_cli(cmd, capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1 and word in err and "'pos'" in err, err
    assert not (tmp_path / "o.npz").exists()


def test_a_free_coordinate_beyond_1e150_is_exit_2_a_tiny_disk_is_no_warning(tmp_path, capsys, net64):
    """Along the free y, |y| > 1e150 would overflow squared distances (a helper's y = 1e300 gave
    NumPy overflow warnings and null metrics from ``analyze``): refused in one line. A disk of
    diameter 1e-300 is valid and relaxes without a warning (the round-off bound of the wrapped
    forces overflowed)."""
    g = good_arrays(net64)
    far, near = tmp_path / "far.npz", tmp_path / "near.npz"
    pos = np.array(g["pos"], dtype=float)
    pos[3, 1] = 1e151
    np.savez(far, **{**g, "pos": pos})
    pos[3, 1] = 1e149
    np.savez(near, **{**g, "pos": pos})
    for cmd in (["relax", far, "--out", tmp_path / "o.npz"], ["check", far], ["analyze", far]):
        code, _, err = run_cli(cmd, capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1 and "free coordinate y" in err, (cmd, err)
    assert not (tmp_path / "o.npz").exists()
    assert load_network(near).pos[3, 1] == 1e149
    tiny = tmp_path / "tiny.npz"
    diam = np.array(g["diam"], dtype=float)
    diam[5] = 1e-300
    np.savez(tiny, **{**g, "diam": diam})
    code, _, err = run_cli(["relax", tiny, "--out", tmp_path / "t.npz"], capsys)
    assert code == 0 and "warning" not in err, err


def test_positions_far_outside_the_box_are_wrapped(tmp_path, capsys, net64):
    """Any finite x is accepted: an equilibrium shifted by 100 Lx in x is one (relax: at most one
    iteration, max|F| <= 1e-12 as for the wrapped file), not a 'non-convergence' from the ~1e-13
    resolution of doubles at x ~ 1e3."""
    from agf_net.solvers import relax

    eq = relax(net64, ftol=1e-12).network
    far = tmp_path / "far.npz"
    np.savez(far, **{**good_arrays(eq), "pos": eq.pos + [100 * eq.box.lengths[0], 0.0]})
    loaded = load_network(far)
    assert np.all((loaded.pos[:, 0] >= 0) & (loaded.pos[:, 0] < eq.box.lengths[0]))
    np.testing.assert_allclose(loaded.pos, eq.box.wrap(eq.pos), atol=1e-10)
    code, stdout, err = run_cli(["relax", far, "--out", tmp_path / "o.npz"], capsys)
    last = json.loads(stdout.strip().splitlines()[-1])
    assert code == 0 and last["converged"] and last["max_force"] <= 1e-12 and last["iterations"] <= 1, err


def test_periodic_directions_are_wrapped_on_load_a_free_y_is_not(tmp_path, net64):
    """x, and y where it is periodic, are wrapped on reading (as on writing); a free y is read
    as given."""
    box = net64.box.lengths
    pos = net64.pos + [0.0, -0.5 * box[1]]
    for periodic in ([True, True], [True, False]):
        path = write(tmp_path, **{**good_arrays(net64), "pos": pos, "periodic": np.array(periodic)})
        back = load_network(path)
        if periodic[1]:
            assert np.all((back.pos[:, 1] >= 0) & (back.pos[:, 1] < box[1]))
            np.testing.assert_allclose(back.pos, Box(box, (True, True)).wrap(pos), atol=1e-12)
        else:
            assert np.array_equal(back.pos[:, 1], pos[:, 1]) and back.pos[:, 1].min() < 0


def test_a_periodic_y_far_outside_the_box_relaxes_as_the_wrapped_network(tmp_path, capsys):
    """A periodic-xy triangle given at y + 1e10: before, y was read as given, a double there
    resolves only ~2e-6, and relax stopped with 'line search failed' (exit 3; a helper's find)."""
    arrays = dict(diam=np.ones(3), bonds=np.array([[0, 1], [1, 2], [0, 2]]), box=np.array([10.0, 10.0]),
                  periodic=np.array([True, True]))
    p = np.array([[1.0, 1.0], [2.3, 1.7], [1.5, 2.5]])
    energies = []
    for name, shift in (("near", 0.0), ("far", 1e10)):
        src = write(tmp_path, f"{name}.npz", pos=p + [0.0, shift], **arrays)
        code, stdout, err = run_cli(["relax", src, "--out", tmp_path / f"{name}.out.npz"], capsys)
        last = json.loads(stdout.strip().splitlines()[-1])
        assert code == 0 and last["converged"] and last["max_force"] <= 1e-12, err
        energies.append(last["energy"])
    assert max(energies) < 1e-26  # both reach the unstrained triangle


def test_a_periodic_y_sources_stripe_is_placed_in_the_files_coordinates(tmp_path, net64):
    """The stripe of a source network without ``state`` is centred on the y range the file gives,
    also where a periodic y is wrapped on reading: the same active disks as the file shifted
    into the box."""
    from agf_net.network import ACTIVE
    from agf_net.sources import network_from_source

    box = net64.box.lengths
    states = []
    for name, shift in (("inbox", 0.0), ("shifted", -0.37 * box[1])):
        path = write(tmp_path, f"{name}.npz", **{**good_arrays(net64), "pos": net64.pos + [0.0, shift],
                                                "periodic": np.array([True, True])})
        scene = load_scene(None, {"packing": {"source": str(path)}, "network": {"boundary": "periodic-xy"}})
        net, _ = network_from_source(scene)
        assert np.all((net.pos[:, 1] >= 0) & (net.pos[:, 1] < box[1]))
        states.append(np.flatnonzero(net.state == ACTIVE))
    # the stripe follows the disks: shifted by -0.37 L, the disks in the middle of the file's range
    # are those of the middle of the unshifted file's range
    np.testing.assert_array_equal(states[0], states[1])


def test_an_initial_configuration_far_outside_the_box_is_wrapped_one_near_it_is_not(tmp_path, net64):
    """An initial configuration (no bonds) read as ``packing.source``: coordinates within one box
    length of the box are kept as given (the authors' ``[-L/2, L/2)``); at x + 1e9 L the run's
    first equilibrium stalled at max|F| = 7.5e-6 (exit 3) before they were wrapped."""
    from agf_net.solvers import relax
    from agf_net.sources import network_from_source

    L = net64.box.lengths
    arrays = dict(diam=net64.diam, box=L, periodic=np.array([True, True]))
    got = {}
    for name, shift in (("centred", -0.5 * L), ("far", [1e9 * L[0], 0.0])):
        path = tmp_path / f"{name}.npz"
        np.savez(path, pos=net64.pos + shift, **arrays)
        scene = load_scene(None, {"packing": {"source": str(path)}, "network": {"boundary": "periodic-xy"}})
        got[name], _ = network_from_source(scene)
    assert np.array_equal(got["centred"].pos, net64.pos - 0.5 * L)  # as given
    far = got["far"].pos
    assert np.all((far >= 0) & (far < L))  # wrapped along both periodic directions
    np.testing.assert_array_equal(far[:, 1], net64.pos[:, 1])  # y was inside: unchanged
    res = relax(got["far"], ftol=1e-12)
    assert res.converged and res.max_force <= 1e-12, res.message


def test_save_network_refuses_a_stress_it_could_not_read_back(tmp_path, net64):
    for bad in (np.zeros(5), np.full(net64.n, np.nan), np.zeros(net64.n) + 1j):
        with pytest.raises(InputError, match="stress"):
            save_network(net64, tmp_path / "s.npz", stress=bad)
    assert not list(tmp_path.iterdir())


def test_not_a_file_and_not_npz(tmp_path, capsys):
    code, _, err = run_cli(["relax", tmp_path / "nope.npz", "--out", tmp_path / "o.npz"], capsys)
    assert code == 2 and "no such file" in err
    (tmp_path / "adir.npz").mkdir()
    code, _, err = run_cli(["check", tmp_path / "adir.npz"], capsys)
    assert code == 2 and "a directory, not a network file" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "adir.npz").rmdir()
    junk = tmp_path / "junk.npz"
    junk.write_text("not a zip")
    code, _, err = run_cli(["relax", junk, "--out", tmp_path / "o.npz"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    code, _, err = run_cli(["relax", junk, "--out", tmp_path / "o.npz", "--ftol", "-1"], capsys)
    assert code == 2
    bare = tmp_path / "bare.npy"  # np.load gives an array, not an archive
    np.save(bare, np.zeros((4, 2)))
    for cmd in (["relax", bare, "--out", tmp_path / "o.npz"], ["check", bare], ["analyze", bare]):
        code, _, err = run_cli(cmd, capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1 and "npz archive" in err, (cmd, err)
    assert not (tmp_path / "o.npz").exists()


def test_relax_out_paths(tmp_path, capsys, net64):
    src = write(tmp_path, **good_arrays(net64))
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    for out in (tmp_path / "adir", tmp_path / "afile" / "o.npz", ""):
        code, _, err = run_cli(["relax", src, "--out", out], capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, (out, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir", "afile", "in.npz"]
    assert not any((tmp_path / "adir").iterdir())


def test_relax_does_not_replace_a_fifo_named_as_out(tmp_path, capsys, net64):
    """An existing --out that is not a regular file (a FIFO here; a device such as /dev/null as
    root) was replaced by the rename of the result (a helper's find): now exit 2, left alone."""
    import os
    import stat

    src = write(tmp_path, **good_arrays(net64))
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    code, _, err = run_cli(["relax", src, "--out", fifo], capsys)
    assert code == 2 and "not a regular file" in err and len(err.strip().splitlines()) == 1
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    from agf_net.io import atomic_write

    with pytest.raises(OSError, match="not a regular file"):  # every writer, not only relax's check
        atomic_write(fifo, lambda tmp: open(tmp, "w").close())
    assert stat.S_ISFIFO(os.stat(fifo).st_mode) and sorted(p.name for p in tmp_path.iterdir()) == ["fifo", "in.npz"]


@pytest.mark.parametrize("top", ["0", "-5"])
def test_check_top_must_be_positive(tmp_path, capsys, net64, top):
    src = write(tmp_path, **good_arrays(net64))
    code, _, err = run_cli(["check", src, "--top", top], capsys)
    assert code == 2 and "--top" in err


def test_non_convergence_exit_3(tmp_path, capsys, net64):
    src = write(tmp_path, **good_arrays(net64))
    out = tmp_path / "out.npz"
    code, _, err = run_cli(["relax", src, "--out", out, "--method", "lbfgs", "--ftol", "1e-300",
                            "--no-fallback"], capsys)
    assert code == 3
    assert "lbfgs" in err and "max|F|" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
    # with the fallback (the default) the failure is said, the fallback tried, and it fails too
    code, _, err = run_cli(["relax", src, "--out", out, "--method", "lbfgs", "--ftol", "1e-300"], capsys)
    warning, error = err.strip().splitlines()
    assert code == 3 and "lbfgs did not converge" in warning and "fire(1e-6) + newton" in warning
    assert error.startswith("agf-net: not converged: newton") and not out.exists()


def test_relax_falls_back_where_newton_fails_and_says_so(tmp_path, capsys, net64):
    """A network stretched to fifteen times its length in a free box: its end disks must move
    by more than 14 L / 2 > 50 to collapse, more than Newton's 100 steps of at most ``max_step``
    = 0.5 can take on any machine (at 3x, as before, whether 100 steps sufficed depended on the
    packing, i.e. on the BLAS kernels); the fallback does, and the command says so (one warning
    line, ``fallbacks`` in the JSON) instead of exiting 3."""
    from agf_net.box import Box
    from agf_net.network import Network

    stretch = np.array([15.0, 1.0])
    assert (stretch[0] - 1) * net64.box.lengths[0] / 2 > 100 * 0.5
    L = net64.box.lengths * stretch
    stretched = Network(net64.pos * stretch, net64.diam, net64.bonds, Box(L, [False, False]))
    src = tmp_path / "stretched.npz"
    save_network(stretched, src)
    out = tmp_path / "out.npz"
    code, _, err = run_cli(["relax", src, "--out", out, "--no-fallback"], capsys)
    assert code == 3 and "no convergence in 100 Newton iterations" in err and not out.exists()
    code, stdout, err = run_cli(["relax", src, "--out", out], capsys)
    assert code == 0, err
    assert err.strip().splitlines() == [err.strip()] and "newton did not converge" in err
    last = json.loads(stdout.strip().splitlines()[-1])
    assert last["converged"] and last["max_force"] <= 1e-12 and "after fallback" in last["message"]
    assert len(last["fallbacks"]) == 1 and last["fallbacks"][0]["converged"]
    assert load_network(out).n == net64.n


@pytest.mark.parametrize("method", ["newton", "fire", "lbfgs", "linear"])
def test_relax_of_a_saddle_is_exit_3_for_every_method(tmp_path, capsys, method):
    """A compressed periodic ring is stationary but a saddle. Before, relax wrote it as 'already
    at equilibrium' (exit 0); now every method certifies it as a saddle, exit 3, nothing written,
    and no fallback is tried (it would start from the same saddle)."""
    from agf_net.box import Box
    from agf_net.network import Network, build_bonds

    box = Box([3.6, 10.0])
    pos = np.c_[np.arange(4) * 0.9 + 0.45, np.full(4, 5.0)]
    src = tmp_path / "ring.npz"
    save_network(Network(pos, np.ones(4), build_bonds(pos, np.ones(4), box), box), src)
    out = tmp_path / "out.npz"
    code, _, err = run_cli(["relax", src, "--out", out, "--method", method], capsys)
    assert code == 3 and "saddle" in err and "fallback" not in err and not out.exists()
    assert len(err.strip().splitlines()) == 1
    assert "> ftol" not in err  # the reason is the saddle (linear said 'max|F| = 9e-16 > ftol 1e-12')


def test_relax_linear_is_exit_3_unless_its_approximation_is_accepted(tmp_path, capsys, net64):
    """``--method linear`` is one linear-response step. Not an equilibrium: exit 3 and nothing
    written (INTERFACES.md), no fallback; with ``--accept-approximate`` its result is written
    (exit 0) with one warning line, ``converged = false`` and ``approximate = true``."""
    from agf_net.network import constrict
    from agf_net.solvers import relax

    eq = relax(net64).network
    src = tmp_path / "c.npz"
    save_network(constrict(eq, [int(np.argmax(eq.pos[:, 1] > 0.4 * eq.box.lengths[1]))], 0.6), src)
    out = tmp_path / "lin.npz"
    code, stdout, err = run_cli(["relax", src, "--out", out, "--method", "linear"], capsys)
    assert code == 3 and not out.exists() and stdout == ""
    assert err.count("\n") == 1 and "linear is approximate" in err and "--accept-approximate" in err
    code, stdout, err = run_cli(["relax", src, "--out", out, "--method", "linear", "--accept-approximate"], capsys)
    assert code == 0, err
    assert err.strip().splitlines() == [err.strip()] and "approximate" in err and "not an equilibrium" in err
    last = json.loads(stdout.strip().splitlines()[-1])
    assert last["approximate"] is True and last["converged"] is False and last["iterations"] == 1
    assert last["requested_method"] == "linear" and last["fallbacks"] == []
    # the file holds exactly the one-step state (its residual is what the JSON says)
    from agf_net.mechanics import net_energy_forces, max_force

    assert max_force(net_energy_forces(load_network(out))[1]) == pytest.approx(last["max_force"], rel=1e-9)
    # an exact method reports converged and no approximation
    code, stdout, _ = run_cli(["relax", src, "--out", tmp_path / "n.npz"], capsys)
    last = json.loads(stdout.strip().splitlines()[-1])
    assert code == 0 and last["converged"] and last["approximate"] is False


def test_negative_numbers_after_a_space_and_one_line_messages(tmp_path, capsys, net64):
    from agf_net.cli import _load_extra_commands, build_parser

    _load_extra_commands()
    args = build_parser().parse_args(["run", "--beta", "-1e4", "--ftol", "-1E-3", "--out", "x"])
    assert args.beta == -1e4 and args.ftol == -1e-3  # the scene then refuses the ftol
    src = write(tmp_path, **good_arrays(net64))
    code, _, err = run_cli(["relax", src, "--out", tmp_path / "o.npz", "--ftol", "-1e-12"], capsys)
    assert code == 2 and err.strip() == "agf-net: error: argument --ftol: must be a positive finite number, got '-1e-12'"
    code, _, err = run_cli(["run", "--beta", "-1e4", "--ftol", "-1e-12", "--out", tmp_path / "r"], capsys)
    assert code == 2 and "'run.ftol' must be > 0" in err and not (tmp_path / "r").exists()


def test_version_and_short_network_repr(capsys, net64):
    import agf_net

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"agf-net {agf_net.__version__}"
    text = repr(net64)
    assert text.startswith(f"Network({net64.n} disks, {net64.n_bonds} bonds") and "\n" not in text and len(text) < 200


def test_relax_fire_progress_bar_on_a_terminal_only(tmp_path, capsys, monkeypatch, net64):
    """The step methods report progress through tqdm on a terminal; elsewhere nothing is drawn,
    and the result is the same either way."""
    import io
    import sys

    src = write(tmp_path, **good_arrays(net64))
    code, stdout, err = run_cli(["relax", src, "--out", tmp_path / "a.npz", "--method", "fire"], capsys)
    assert code == 0 and err == "" and json.loads(stdout.splitlines()[-1])["method"] == "fire"

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    term = Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    assert main(["relax", str(src), "--out", str(tmp_path / "b.npz"), "--method", "fire"]) == 0
    drawn = term.getvalue()
    assert "fire" in drawn and "max|F| = " in drawn and "step" in drawn
    np.testing.assert_array_equal(load_network(tmp_path / "a.npz").pos, load_network(tmp_path / "b.npz").pos)


def test_relax_of_a_random_overlapping_start_continues_newton(tmp_path, capsys):
    """256 disks at random positions (packing fraction 0.8): Newton's 100 iterations are not
    enough, the fallback's continued Newton is (57 more iterations), and FIRE is not needed."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))
    import fuzz_newton
    from agf_net import Network, build_bonds

    start = [s for s in fuzz_newton.large_starts(0, 6)][5]
    _, _, pos, diam, box, cut = start
    net = Network(pos, diam, build_bonds(pos, diam, box, cutoff=cut), box)
    src, out = tmp_path / "random.npz", tmp_path / "out.npz"
    save_network(net, src)
    code, stdout, err = run_cli(["relax", src, "--out", out], capsys)
    assert code == 0, err
    last = json.loads(stdout.strip().splitlines()[-1])
    (record,) = last["fallbacks"]
    assert "no convergence in 100 Newton iterations" in record["failure"]
    assert record["fallback"] == "newton continued" and record["fire_steps"] == 0
    assert 0 < record["continued_iterations"] < 1000 and last["max_force"] <= 1e-12


def _tiny_disks_at_the_edge(isolated: bool):
    """30 disks of diameter ~1e-3 (bond stiffness ~1e6) just right of x = 0 in a periodic box
    of Lx = 20: relaxing moves one to x < 0, which the written file wraps to x ~ 20, where an ulp
    (3.6e-15) moves the forces by ~1e-9.  ``isolated`` adds a lone disk at x = 19."""
    from agf_net.network import build_bonds

    r = np.random.default_rng(0)
    pos = r.uniform(0, 5.0, (30, 2))
    diam = r.choice([1.0, 1.1], 30)
    bonds = build_bonds(pos, diam, Box([5.0, 5.0], [False, False]))
    pos = pos * 1e-3
    pos[:, 0] += 1e-6 - pos[:, 0].min()
    diam = diam * 1e-3
    if isolated:
        pos, diam = np.vstack([pos, [[19.0, 2.5e-3]]]), np.append(diam, 1e-3)
    return dict(pos=pos, diam=diam, bonds=bonds, box=np.array([20.0, 20.0]), periodic=np.array([True, False]))


@pytest.mark.parametrize("isolated", [False, True])
def test_relax_json_is_true_of_the_written_file_after_a_wrap(tmp_path, capsys, isolated):
    """A helper's find: the file's max|F| was 1e-9 with --ftol 1e-10 while the JSON said
    converged at 4.6e-12 (exit 0). The wrap's round-off bound took the unwrapped |x| (5e-3), not
    the wrapped one (~20); and where the check did run (with a disk at x = 19), a failed re-run
    from the wrapped positions was ignored. Now the written file meets --ftol and the JSON says
    its max|F|, or the command exits 3 and writes nothing."""
    src = write(tmp_path, **_tiny_disks_at_the_edge(isolated))
    out = tmp_path / "out.npz"
    code, stdout, err = run_cli(["relax", src, "--out", out, "--ftol", "1e-10"], capsys)
    if code == 0:
        res = json.loads(stdout.splitlines()[-1])
        _, F = mech.net_energy_forces(load_network(out))
        assert res["converged"] and mech.max_force(F) == res["max_force"] <= 1e-10
    else:
        assert code == 3 and not out.exists() and len(err.strip().splitlines()) == 1
        assert "wrapping the positions into the box" in err


@pytest.mark.parametrize("isolated", [False, True])
def test_run_equilibria_are_equilibria_as_written(isolated):
    """The run's Equilibrator on the same two networks: the state it passes on (and writes) meets
    ftol with wrapped positions, or it raises ConvergenceError; before, a failed re-run from the
    wrapped positions was ignored ("not seen"; it is seen with the lone disk at x = 19)."""
    from agf_net.errors import ConvergenceError
    from agf_net.network import Network
    from agf_net.run import Equilibrator

    a = _tiny_disks_at_the_edge(isolated)
    net = Network(a["pos"], a["diam"], a["bonds"], Box(a["box"], a["periodic"]))
    eq = Equilibrator("newton", 1e-10)
    try:
        out, _ = eq(net)
    except ConvergenceError as exc:
        assert isolated and "wrapping the positions into the box" in str(exc)
        return
    wrapped = out.with_positions(out.box.wrap(out.pos))
    assert mech.max_force(mech.net_energy_forces(wrapped)[1]) <= 1e-10
