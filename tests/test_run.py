"""The AGF run: scenes, protocol loop, run directory, reproducibility, refused scenes."""
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from agf_net import mechanics as mech
from agf_net.cli import main
from agf_net.errors import InputError
from agf_net.io import load_network
from agf_net.io import read_events as _read_events
from agf_net.network import ACTIVE, CONSTRICTED
from agf_net.run import initial_network, run_protocol
from agf_net.scene import load_scene
from conftest import brute_force_bonds, brute_force_mechanics


def read_events(path):
    return {k: np.asarray(v) for k, v in _read_events(path).items()}

SMALL = {"packing": {"n": 64, "seed": 7}, "run": {"n_target": 8, "snapshots": [2, 5]}}


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "r"
    code = main(["run", "--out", str(out), "--particles", "64", "--packing-seed", "7", "--n-target", "8",
                 "--snapshots", "2,5", "--quiet"])
    assert code == 0
    return out


def test_run_directory_contents(small_run):
    for name in ("scene.toml", "events.csv", "summary.json", "trajectory.gsd", "snapshots/n000.npz",
                 "snapshots/n002.npz", "snapshots/n005.npz", "figures/configurations.png"):
        assert (small_run / name).is_file(), name
    summary = json.loads((small_run / "summary.json").read_text())
    assert summary["stop_reason"] == "n_target reached" and summary["n"] >= 8
    assert {"numpy", "scipy", "blas_kernels"} <= set(summary["platform"])  # what the bits depend on
    assert (small_run / f"snapshots/n{summary['n']:03d}.npz").is_file()
    ev = read_events(small_run / "events.csv")
    assert ev["n"][-1] == summary["n"] and len(ev["n"]) == summary["n"]
    assert np.all(np.diff(ev["step"]) >= 0) and ev["step"][-1] == summary["steps"]
    assert len(set(ev["particle"].tolist())) == len(ev["particle"])  # nobody constricts twice
    assert not list(small_run.parent.glob("*.partial-*"))


def test_summary_records_the_initial_packings_hexatic_order(small_run):
    """summary.json says how crystalline the initial packing is: the hexatic order of the
    initial (unrelaxed) network's bonds, against the plain loop of tests/test_order.py."""
    from test_order import _by_loop

    summary = json.loads((small_run / "summary.json").read_text())
    net, _ = initial_network(load_scene(small_run / "scene.toml"))
    g, loc, _ = _by_loop(net)
    assert summary["initial_psi6_global"] == pytest.approx(g, abs=1e-13)
    assert summary["initial_psi6_local"] == pytest.approx(loc, abs=1e-13)


def test_snapshots_are_equilibria_with_consistent_stress(small_run):
    ev = read_events(small_run / "events.csv")
    for path in sorted((small_run / "snapshots").glob("n*.npz")):
        net = load_network(path)
        _, F = mech.net_energy_forces(net)
        assert mech.max_force(F) <= 1e-11, path.name
        with np.load(path) as d:
            np.testing.assert_allclose(d["stress"], mech.particle_stress(net), atol=1e-12)
            np.testing.assert_allclose(d["stress"], brute_force_mechanics(net)[2], atol=1e-12)
            n_here = int(np.sum(d["state"] == CONSTRICTED))
        name_n = int(path.stem[1:])
        assert n_here >= name_n
        # the constricted set is exactly the first n_here events
        assert set(np.flatnonzero(net.state == CONSTRICTED)) == set(ev["particle"][:n_here].tolist())


def test_events_record_stress_of_the_equilibrium_drawn_from(small_run):
    ev = read_events(small_run / "events.csv")
    snap0 = load_network(small_run / "snapshots/n000.npz")
    first = ev["n"] == ev["n"][0]
    with np.load(small_run / "snapshots/n000.npz") as d:
        s0 = d["stress"]
    np.testing.assert_allclose(ev["stress"][first], s0[ev["particle"][first]], rtol=1e-12)
    active = snap0.state == ACTIVE
    assert ev["stress_max"][0] == pytest.approx(np.max(s0[active]))  # beta > 0: max tensile


def test_gsd_trajectory_readable(small_run):
    import gsd.hoomd

    with gsd.hoomd.open(str(small_run / "trajectory.gsd"), "r") as traj:
        summary = json.loads((small_run / "summary.json").read_text())
        assert len(traj) == summary["equilibria"]
        f = traj[-1]
        assert f.particles.types == ["inactive", "active", "constricted"]
        assert np.sum(f.particles.typeid == 2) == summary["n"]
        assert "particles/stress" in f.log
        bonds = load_network(small_run / "snapshots" / "n000.npz").bonds
        for f in (traj[0], traj[-1]):  # written once, read in every frame (OVITO draws them)
            assert f.bonds.N == len(bonds) and f.bonds.types == ["bond"]
            np.testing.assert_array_equal(f.bonds.group, bonds)
            assert np.all(f.bonds.typeid == 0)


def test_same_seeds_same_results_bit_for_bit(net64):
    from dataclasses import replace

    scene = load_scene(overrides=SMALL)
    L = net64.box.lengths[1]
    state = np.where((net64.pos[:, 1] > 0.25 * L) & (net64.pos[:, 1] < 0.75 * L), 1, 0).astype(np.int8)
    net = replace(net64, state=state)
    a = run_protocol(net, scene)
    b = run_protocol(net, scene)
    assert [(e.step, e.particle, e.stress) for e in a.events] == [(e.step, e.particle, e.stress) for e in b.events]
    assert np.array_equal(a.final.network.pos, b.final.network.pos)
    c = run_protocol(net, load_scene(overrides={**SMALL, "run": {**SMALL["run"], "seed": 99}}))
    assert [e.particle for e in c.events] != [e.particle for e in a.events]


def _stateful(net64):
    from dataclasses import replace

    L = net64.box.lengths[1]
    state = np.where((net64.pos[:, 1] > 0.25 * L) & (net64.pos[:, 1] < 0.75 * L), 1, 0).astype(np.int8)
    return replace(net64, state=state)


def test_injected_equilibrator_and_observer_stop(net64):
    """run_protocol with an injected equilibrator gives the default run's events; StopRun ends a run
    at the last equilibrium, before the constricted state is relaxed."""
    from agf_net.run import Equilibrator, StopRun

    scene = load_scene(overrides=SMALL)
    net = _stateful(net64)
    ref = run_protocol(net, scene)
    calls = []

    def equilibrate(state, _eq=Equilibrator("newton", 1e-12)):
        calls.append(1)
        return _eq(state)

    inj = run_protocol(net, scene, equilibrate=equilibrate)
    assert [(e.step, e.particle) for e in inj.events] == [(e.step, e.particle) for e in ref.events]
    assert len(calls) == ref.solver_stats["equilibria"]

    def stop_after_three(kind, frame):
        if kind == "constriction" and int(np.sum(frame.network.state == CONSTRICTED)) >= 3:
            assert frame.stress is None  # not yet relaxed
            raise StopRun("three constrictions")

    cut = run_protocol(net, scene, observers=[stop_after_three])
    assert cut.stop_reason == "three constrictions"
    assert cut.final.stress is not None and cut.final.n < 3 <= len(cut.events)
    fin = cut.final.network
    assert mech.max_force(mech.energy_forces(fin.pos, fin, mech.PairList(fin))[1]) <= 1e-12


def test_stop_rule_sigma_max_nonpositive(net64):
    """All active disks compressed and beta > 0: the paper's normalisation vanishes, the run stops."""
    from dataclasses import replace

    scene = load_scene(overrides={**SMALL, "activity": {"beta": 1e4}})
    # one active disk among inactive ones, squeezed: its stress is compressive
    net = replace(net64, diam=net64.diam * 1.05, state=np.zeros(net64.n, np.int8))
    state = net.state.copy(); state[0] = ACTIVE
    net = replace(net, state=state)
    r = run_protocol(net, scene)
    if r.final.stress[0] <= 0:
        assert r.stop_reason == "sigma_max^A <= 0" and r.final.n == 0
    else:  # the single disk is under tension: it constricts, then no active disk is left
        assert r.stop_reason in ("no active disks left", "n_target reached")



@pytest.mark.parametrize("beta,alpha,p", [(1e4, 1.0, 3), (10.0, 2.0, 1), (-1e4, 1.0, 5)])
def test_events_follow_eq7_with_the_scene_alpha_and_p(net64, beta, alpha, p):
    """Every draw of a run is the paper's Eq. (7)-(8), recomputed here by hand from the stresses of
    the equilibrium it was drawn from, with the scene's alpha and p: replaying the sampler on those
    hand probabilities with the run's seed gives the run's events and its sigma_max^A."""
    from agf_net.protocol import next_event

    run = {**SMALL["run"], "n_target": 12, "seed": 3}
    scene = load_scene(overrides={**SMALL, "run": run, "activity": {"beta": beta, "alpha": alpha, "p": p}})
    res = run_protocol(_stateful(net64), scene, keep_frames=True)
    assert res.stop_reason == "n_target reached"
    rng = np.random.default_rng(3)
    replay = []
    for frame in res.frames[:-1]:  # every equilibrium that a draw was made from
        active = np.flatnonzero(frame.network.state == ACTIVE)
        s = frame.stress[active]
        smax = max(np.sign(beta) * s)  # Eq. (8)
        hand = alpha * (1.0 + beta * (s / smax) ** p) / ((1.0 + abs(beta)) * active.size)  # Eq. (7)
        idle, chosen = next_event(np.clip(hand, 0.0, 1.0), rng)
        replay += [(int(i), smax) for i in active[chosen]]
    assert [e.particle for e in res.events] == [i for i, _ in replay]
    np.testing.assert_allclose([e.stress_max for e in res.events], [m for _, m in replay], rtol=1e-14)



@pytest.mark.parametrize("network,stripe", [({}, None),
                                            ({"bond_cutoff": 1.2}, [0.4, 0.9]),
                                            ({"boundary": "periodic-xy"}, None)])
def test_initial_network_bonds_and_stripe_by_brute_force(network, stripe):
    """The scene's network: bonds exactly the pairs within ``bond_cutoff * d_ij`` (through the x
    edge, and through the y edge only for periodic-xy), active exactly the disks of the stripe
    ``lo L < y < hi L`` of the packing, every other disk inactive."""
    from agf_net.packing import jammed_packing
    from agf_net.run import initial_network

    activity = {} if stripe is None else {"stripe": stripe}
    scene = load_scene(overrides={**SMALL, "network": network, "activity": activity})
    net, info = initial_network(scene)
    packing = jammed_packing(64, np.random.default_rng(7))
    L = packing.box.lengths
    periodic = (True, network.get("boundary") == "periodic-xy")
    assert np.array_equal(net.pos, packing.pos) and tuple(net.box.periodic) == periodic
    want = brute_force_bonds(packing.pos, packing.diam, L, periodic, network.get("bond_cutoff", 1.1))
    assert set(map(tuple, net.bonds.tolist())) == want and net.n_bonds == len(want) == info["n_bonds"]
    lo, hi = stripe or (0.25, 0.75)
    y = packing.pos[:, 1]
    assert np.array_equal(net.state == ACTIVE, (y > lo * L[1]) & (y < hi * L[1]))
    assert np.all((net.state == ACTIVE) | (net.state == 0))

REFUSED = [
    ("[packing]\nnope = 1\n", "packing.nope"),
    ("[nosection]\na = 1\n", "nosection"),
    ("[packing]\nn = \"many\"\n", "packing.n"),
    ("[activity]\nbeta = nan\n", "activity.beta"),
    ("[activity]\nalpha = inf\n", "activity.alpha"),
    ("[activity]\nconstriction_factor = 1.0\n", "constriction_factor"),
    ("[activity]\nconstriction_factor = 0.0\n", "constriction_factor"),
    ("[activity]\np = 2\n", "activity.p"),
    ("[activity]\np = -3\n", "activity.p"),
    ("[activity]\nalpha = 0.0\n", "activity.alpha"),
    ("[activity]\nstripe = [0.6, 0.4]\n", "activity.stripe"),
    ("[activity]\nstripe = [0.5, 1.5]\n", "activity.stripe"),
    ("[packing]\nn = 8\n", "packing.n"),
    ("[run]\nn_target = 0\n", "run.n_target"),
    ("[run]\nsolver = \"magic\"\n", "run.solver"),
    ("this is = = not toml\n", "TOML"),
    ("[network]\ntether_width = 1.0\ntether_k = 0.03\n", "packing.source"),
    ("[packing]\nfirst_relaxation = \"slow\"\n", "packing.first_relaxation"),
    ("[packing]\nn = 9223372036854775807\n", "packing.n"),
    ("[activity]\nbeta = 1e308\n", "activity.beta"),
    ("[packing]\nenergy_window = [2e-14, 1e-14]\n", "packing.energy_window"),
    ("[packing]\nenergy_window = [0.0, 1e-14]\n", "packing.energy_window"),
    ("[packing]\nenergy_window = [1e-4, 1e-2]\n", "packing.energy_window"),
    ("[packing]\nenergy_window = [1e-14]\n", "packing.energy_window"),
    ("[packing]\nenergy_window = [1e-14, \"x\"]\n", "packing.energy_window"),
    ("[packing]\nenergy_window = [1e-14, inf]\n", "packing.energy_window"),
    ("[activity]\nstripe = [0.25]\n", "activity.stripe"),
    # beyond double precision, Python's digit limit, or the parser's recursion: one line, not a traceback
    ("[activity]\nbeta = 1" + "0" * 400 + "\n", "activity.beta"),
    ("[packing]\nenergy_window = [1, 1" + "0" * 400 + "]\n", "packing.energy_window"),
    ("[packing]\nn = " + "9" * 5000 + "\n", "TOML"),
    ("x = " + "[" * 100000 + "]" * 100000 + "\n", "TOML"),
    ("[packing]\nsize_ratio = 1e154\n", "packing.size_ratio"),
    ("[packing]\nenergy_window = [5e-324, 1e-323]\n", "packing.energy_window"),
    ("[packing]\nsize_ratio = 1.0\nfraction_small = 5.0\n", "packing.fraction_small"),
    ("[activity]\nactive_half_width = -inf\n", "activity.active_half_width' must be finite (or nan"),
    ("[activity]\nconstriction_factor = 1e-300\n", "constriction_factor"),
    ("[run]\nmax_steps = 10000000000000000\n", "run.max_steps"),
]


@pytest.mark.parametrize("text,word", REFUSED)
def test_refused_scenes(tmp_path, capsys, text, word):
    scene = tmp_path / "scene.toml"
    scene.write_text(text)
    out = tmp_path / "out"
    code = main(["run", str(scene), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and word in err
    assert not out.exists() and not list(tmp_path.glob("out.partial-*"))


def test_refused_missing_scene_and_too_large_target(tmp_path, capsys):
    code = main(["run", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o"), "--quiet"])
    assert code == 2 and "does not exist" in capsys.readouterr().err
    for scene, word in ((tmp_path, "is not a regular file"), ("", "file name is empty")):
        code = main(["run", str(scene), "--out", str(tmp_path / "o"), "--quiet"])
        assert code == 2 and word in capsys.readouterr().err
    # more than the disks: refused with the scene, before any packing; more than the active
    # disks (known once the packing is made): refused then
    for target, word in (("1000", "exceeds the 64 disks"), ("60", "active disks")):
        code = main(["run", "--particles", "64", "--packing-seed", "7", "--n-target", target,
                     "--out", str(tmp_path / "o"), "--quiet"])
        err = capsys.readouterr().err
        assert code == 2 and "run.n_target" in err and word in err and not (tmp_path / "o").exists()
        assert not list(tmp_path.glob("o.partial-*"))


CHEAP = ["--particles", "64", "--packing-seed", "7", "--n-target", "2", "--quiet", "--no-figures",
         "--no-trajectory"]


@pytest.mark.parametrize("out", [".", "", ".."])
def test_out_never_the_current_directory_or_a_parent(tmp_path, capsys, monkeypatch, out):
    """``--out .`` with ``--overwrite`` once replaced the current directory (rmtree)."""
    work = tmp_path / "work"
    work.mkdir()
    (work / "precious.txt").write_text("keep me")
    monkeypatch.chdir(work)
    code = main(["run", "--out", out, "--overwrite", *CHEAP])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert (work / "precious.txt").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["work"]


def test_overwrite_replaces_only_agf_net_results(tmp_path, capsys, small_run):
    other = tmp_path / "notes"
    other.mkdir()
    (other / "a.txt").write_text("mine")
    code = main(["run", "--out", str(other), "--overwrite", *CHEAP])
    assert code == 2 and "summary.json" in capsys.readouterr().err
    assert (other / "a.txt").read_text() == "mine"
    import shutil

    old = tmp_path / "old_run"
    shutil.copytree(small_run, old)
    assert main(["run", "--out", str(old), "--overwrite", *CHEAP]) == 0  # a run directory: replaced
    assert json.loads((old / "summary.json").read_text())["n"] >= 2 and not (old / "figures").exists()
    # nothing is left beside it (the old directory, moved aside first, is removed at the end)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes", "old_run"]


def test_symlinked_and_long_out_paths(tmp_path, capsys):
    """A symbolic link as --out is refused at once (replacing it would replace the link); a
    250-byte name works although its temporary sibling would exceed 255 bytes."""
    (tmp_path / "real").mkdir()
    for target in (tmp_path / "real", tmp_path / "nowhere"):
        link = tmp_path / "link"
        link.symlink_to(target)
        code = main(["run", "--out", str(link), "--overwrite", *CHEAP])
        err = capsys.readouterr().err
        assert code == 2 and "symbolic link" in err and len(err.strip().splitlines()) == 1
        link.unlink()
    for name in ("r" * 250, "\u3042" * 83):  # 250 and 249 bytes (UTF-8)
        long = tmp_path / name
        assert main(["run", "--out", str(long), *CHEAP]) == 0
        assert (long / "summary.json").is_file()


def test_failed_run_leaves_no_parent_directories(tmp_path, capsys):
    out = tmp_path / "a" / "b" / "out"
    code = main(["run", "--particles", "64", "--packing-seed", "7", "--n-target", "1000", "--out", str(out),
                 "--quiet"])
    assert code == 2 and "run.n_target" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()


def test_unusable_out_paths_exit_2(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    for out in (tmp_path / "f", tmp_path / "f" / "sub"):
        code = main(["run", "--out", str(out), *CHEAP])
        err = capsys.readouterr().err
        assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]


def test_results_readable_as_the_umask_allows(small_run):
    import os

    mask = os.umask(0)
    os.umask(mask)
    assert (small_run.stat().st_mode & 0o777) == 0o777 & ~mask
    files = [p for p in small_run.rglob("*") if p.is_file()]
    assert len(files) >= 8  # every file, trajectory.gsd too (gsd made it 0o640; a helper noticed)
    for path in files:
        assert (path.stat().st_mode & 0o777) == 0o666 & ~mask, path
    for path in (p for p in small_run.rglob("*") if p.is_dir()):
        assert (path.stat().st_mode & 0o777) == 0o777 & ~mask, path


def test_negative_beta_flag(tmp_path, capsys):
    scene = load_scene(overrides={"activity": {"beta": -1e4}})
    assert scene["activity"]["beta"] == -1e4
    from agf_net.run_cli import overrides_from_args
    from agf_net.cli import build_parser, _load_extra_commands

    _load_extra_commands()
    args = build_parser().parse_args(["run", "--beta=-1e4", "--out", "x"])
    assert overrides_from_args(args)["activity"]["beta"] == -1e4


def test_resolved_scene_reruns_identically(small_run, tmp_path):
    out = tmp_path / "again"
    assert main(["run", str(small_run / "scene.toml"), "--out", str(out), "--quiet", "--no-figures"]) == 0
    assert (out / "events.csv").read_text() == (small_run / "events.csv").read_text()


def test_resolved_scene_with_control_characters_in_the_source_reruns(small_run, tmp_path):
    """A packing source whose name has a tab and a newline is written to scene.toml escaped, so the
    run can be repeated from it (a helper found the raw characters making it invalid TOML)."""
    import tomllib
    import shutil

    name = "a\tb\nc \u00e9.npz"
    shutil.copy(small_run / "snapshots" / "n000.npz", tmp_path / name)
    scene = tmp_path / "s.toml"
    scene.write_text('[packing]\nsource = "a\\tb\\nc \u00e9.npz"\n[run]\nn_target = 3\n', encoding="utf-8")
    first, again = tmp_path / "first", tmp_path / "again"
    assert main(["run", str(scene), "--out", str(first), "--quiet", "--no-figures", "--no-trajectory"]) == 0
    written = (first / "scene.toml").read_text(encoding="utf-8")
    assert tomllib.loads(written)["packing"]["source"] == str(tmp_path / name)
    assert main(["run", str(first / "scene.toml"), "--out", str(again), "--quiet", "--no-figures",
                 "--no-trajectory"]) == 0
    assert (again / "events.csv").read_text() == (first / "events.csv").read_text()


def test_a_source_in_a_folder_of_undecodable_bytes_is_refused_in_one_line(small_run, tmp_path, capsys):
    """A scene file in a folder named by bytes that are not UTF-8 gives its relative source a
    lone surrogate once resolved; scene.toml could not record that (TOML has no such escape),
    so the run is refused with one line (exit 2) before anything is written."""
    import os
    import shutil

    folder = os.fsencode(tmp_path) + b"/\xff"
    try:
        os.mkdir(folder)
    except OSError:  # a file system that takes UTF-8 names only (APFS, ZFS utf8only)
        pytest.skip("this file system refuses names that are not UTF-8")
    shutil.copy(small_run / "snapshots" / "n000.npz", os.fsdecode(folder + b"/ic.npz"))
    scene = os.fsdecode(folder + b"/s.toml")
    Path(scene).write_text('[packing]\nsource = "ic.npz"\n[run]\nn_target = 3\n', encoding="utf-8")
    out = tmp_path / "out"
    code = main(["run", scene, "--out", str(out), "--quiet", "--no-figures", "--no-trajectory"])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "'packing.source' is not valid UTF-8" in err
    assert not out.exists() and not list(tmp_path.glob("out.partial-*"))


def test_fallback_is_used_recorded_and_exact(net64):
    """Newton limited to one iteration fails; the run falls back, records it, and stays exact."""
    from dataclasses import replace
    from agf_net.run import Equilibrator

    L = net64.box.lengths[1]
    state = np.where((net64.pos[:, 1] > 0.25 * L) & (net64.pos[:, 1] < 0.75 * L), 1, 0).astype(np.int8)
    net = replace(net64, state=state)
    eq = Equilibrator("newton", 1e-12, options={"maxiter": 1})
    out, stress = eq(net)
    assert len(eq.fallbacks) == 1 and eq.fallbacks[0]["converged"]
    assert "no convergence" in eq.fallbacks[0]["failure"]
    _, F = mech.net_energy_forces(out)
    assert mech.max_force(F) <= 1e-12
    np.testing.assert_allclose(stress, mech.particle_stress(out), atol=1e-13)
    record = eq.stats()["fallbacks"][0]
    assert record["fallback"] == "newton continued" and record["fire_steps"] == 0  # the cheap stage did it
    assert eq.iterations == 1 + record["continued_iterations"]


def test_failed_fallback_raises(net64):
    from agf_net.errors import ConvergenceError
    from agf_net.run import Equilibrator
    from dataclasses import replace

    eq = Equilibrator("newton", 1e-300, options={"maxiter": 1})  # unreachable tolerance
    with pytest.raises(ConvergenceError):
        eq(replace(net64, state=np.zeros(net64.n, np.int8)))
    assert eq.fallbacks and not eq.fallbacks[0]["converged"]
    record = eq.fallbacks[0]
    # Newton continues while its blocks of 50 iterations halve max|F|: here until round-off
    assert record["fallback"] == "newton continued, then fire(1e-6) + newton"
    assert 0 < record["continued_iterations"] < 1000 and record["fire_steps"] > 0
    assert eq.iterations == 1 + record["continued_iterations"] + record["fire_steps"] + record["newton_iterations"]


def test_unconverged_packing_is_said_on_one_line_and_recorded(tmp_path, capsys, monkeypatch, packing64):
    """A packing that is not a certified jammed state is used, but never silently."""
    import dataclasses

    import agf_net.packing

    def uncertified(*args, **kwargs):
        return dataclasses.replace(packing64, converged=False, stable=False)

    monkeypatch.setattr(agf_net.packing, "jammed_packing", uncertified)
    out = tmp_path / "r"
    code = main(["run", "--out", str(out), "--particles", "64", "--n-target", "3", "--snapshots", "1",
                 "--quiet", "--no-trajectory", "--no-figures"])
    assert code == 0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "warning" in ln]
    assert len(lines) == 1 and lines[0].startswith("agf-net: warning: the packing of 64 disks is not a "
                                                   "certified jammed state")
    assert "stability certificate failed" in lines[0]
    assert json.loads((out / "summary.json").read_text())["packing_converged"] is False
    # a certified packing says nothing
    monkeypatch.undo()
    code = main(["run", "--out", str(tmp_path / "ok"), "--particles", "64", "--packing-seed", "7",
                 "--n-target", "3", "--snapshots", "1", "--quiet", "--no-trajectory", "--no-figures"])
    assert code == 0 and "warning" not in capsys.readouterr().err


def test_progress_bars_on_a_terminal_unless_quiet(tmp_path, capsys, monkeypatch):
    """The packing's and the constrictions' bars are drawn on a terminal, not into a redirected
    stderr (a helper found a log file filled with their carriage-return lines), and never with
    --quiet; the run is the same either way."""
    import io
    import sys

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    args = ["run", "--particles", "64", "--packing-seed", "7", "--n-target", "2", "--snapshots", "1",
            "--no-trajectory", "--no-figures"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert capsys.readouterr().err == ""
    for name, extra in (("b", []), ("c", ["--quiet"])):
        term = Terminal()
        monkeypatch.setattr(sys, "stderr", term)
        assert main(args + ["--out", str(tmp_path / name)] + extra) == 0
        monkeypatch.undo()
        drawn = term.getvalue()
        assert ("packing N=64" in drawn and "beta=" in drawn) == (not extra), drawn
        assert (tmp_path / name / "events.csv").read_text() == (tmp_path / "a" / "events.csv").read_text()


def test_packing_window_flag_reaches_that_window(tmp_path, capsys):
    """``--packing-window`` (scene key ``packing.energy_window``) is the packing's window."""
    out = tmp_path / "w"
    code = main(["run", "--out", str(out), "--particles", "64", "--packing-seed", "7", "--n-target", "2",
                 "--snapshots", "1", "--packing-window", "1e-8,2e-8", "--quiet", "--no-trajectory",
                 "--no-figures"])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert 1e-8 <= summary["packing_energy_per_disk"] <= 2e-8 and summary["packing_converged"]
    assert "energy_window = [1e-08, 2e-08]" in (out / "scene.toml").read_text()
    default = load_scene()["packing"]["energy_window"]
    assert default == [1e-14, 2e-14]
    capsys.readouterr()
    for bad in ("1e-8", "1e-8,x", "2e-8,1e-8"):
        code = main(["run", "--out", str(tmp_path / "bad"), "--particles", "64", "--packing-window", bad,
                     "--quiet"])
        err = capsys.readouterr().err
        assert code == 2 and len(err.strip().splitlines()) == 1 and "window" in err
        assert not (tmp_path / "bad").exists()


def test_sigterm_leaves_nothing_behind(tmp_path):
    """A run stopped by SIGTERM (a batch system's kill) exits 143 and removes its partial output,
    like Ctrl-C (exit 130)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "r"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cli = "import sys; from agf_net.cli import main; sys.exit(main(sys.argv[1:]))"  # the console script
    proc = subprocess.Popen([sys.executable, "-c", cli, "run", "--out", str(out), "--quiet", "--no-figures"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not list(tmp_path.glob("r.partial-*")) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before it could be stopped"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1] == "agf-net: terminated" and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("flag", ["--beta=1", "--n-target=5", "--snapshots=3,4"])
def test_reproduce_refuses_the_flags_it_sets_itself(tmp_path, flag, capsys):
    """reproduce runs the paper's five betas to n = 141 with its own snapshots: a flag that would
    be silently overridden is a usage error, not accepted and ignored."""
    code = main(["reproduce", "--out", str(tmp_path / "rep"), flag])
    err = capsys.readouterr().err
    assert code == 2 and "unrecognized arguments" in err and len(err.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("particles,word", [("64", "only 64 disks"), ("200", "active disks")])
def test_reproduce_says_a_too_small_system_in_its_own_terms(tmp_path, particles, word, capsys):
    """Its n_target of 141 is not a flag of reproduce: the message says so, and what to change."""
    code = main(["reproduce", "--out", str(tmp_path / "rep"), "--particles", particles, "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "reproduce runs to n = 141" in err and word in err and "--particles" in err
    assert len(err.strip().splitlines()) == 1 and not list(tmp_path.iterdir())


def test_sigterm_handler_only_where_sigterm_would_kill():
    """agf-net takes SIGTERM over only from its default action: an inherited SIG_IGN (nohup-like
    launchers) and a host program's own handler are left in place."""
    import signal

    from agf_net import cli

    before = signal.getsignal(signal.SIGTERM)
    try:
        for other in (signal.SIG_IGN, lambda signum, frame: None):
            signal.signal(signal.SIGTERM, other)
            assert cli._on_sigterm(cli._terminate) is None
            assert signal.getsignal(signal.SIGTERM) is other
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        assert cli._on_sigterm(cli._terminate) is signal.SIG_DFL
        assert signal.getsignal(signal.SIGTERM) is cli._terminate
    finally:
        signal.signal(signal.SIGTERM, before)


def test_fig6c_chain_of_four_is_tensile_with_compressed_sides(net64):
    """The paper's Sec. IV.B mechanism on the 64-disk network: a straight chain of four constricted
    disks is tensile, the disks alongside it compressed, those beyond its ends tensile."""
    from agf_net.network import constrict
    from agf_net.reproduce import chain_neighbourhood, straight_chain
    from agf_net.solvers import relax

    eq = relax(_stateful(net64), ftol=1e-12).network
    chain = straight_chain(eq, 4)
    assert len(chain) == 4 == len(set(chain)) and all(eq.state[chain] == ACTIVE)
    bonds = set(map(tuple, eq.bonds.tolist()))
    for a, b in zip(chain, chain[1:]):
        assert (min(a, b), max(a, b)) in bonds
        d = eq.box.minimum_image(eq.pos[b] - eq.pos[a])
        assert abs(np.degrees(np.arctan2(d[1], d[0]))) <= 25.0
    c = relax(constrict(eq, chain, 0.6), ftol=1e-12)
    assert c.converged
    m = chain_neighbourhood(c.network, chain, mech.particle_stress(c.network))
    assert m["chain"] > 0 and m["alongside"] < 0 and m["beyond_ends"] > 0, m
    assert m["n_alongside"] > 0 and m["n_beyond_ends"] > 0


def test_snapshots_beyond_the_target_are_said_and_uncreatable_out_is_one_line(tmp_path, capsys):
    code = main(["run", "--out", str(tmp_path / "r"), "--particles", "64", "--packing-seed", "7",
                 "--n-target", "3", "--snapshots", "2,50", "--quiet", "--no-figures", "--no-trajectory"])
    err = capsys.readouterr().err
    assert code == 0 and "--snapshots 50 lie beyond n_target = 3" in err
    assert sorted(p.name for p in (tmp_path / "r" / "snapshots").iterdir()) == ["n000.npz", "n002.npz", "n003.npz"]
    if Path("/proc/self").is_dir():  # a directory no one can create entries in
        code = main(["run", "--out", "/proc/agf-net-test/r", "--particles", "64", "--n-target", "2", "--quiet"])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and "cannot create" in err and ".partial" not in err


def test_max_steps_counts_the_idle_steps_it_ends_in():
    """A run that reaches max_steps while nothing constricts spent all those steps idle."""
    scene = load_scene(overrides={**SMALL, "activity": {"beta": 0.0, "alpha": 1e-300},
                                  "run": {"n_target": 5, "max_steps": 1000}})
    net, _ = initial_network(scene)
    r = run_protocol(net, scene)
    assert r.stop_reason == "max_steps reached" and r.steps == 1000 and r.idle_steps == 1000
    assert r.final.n == 0


def test_negative_infinity_after_a_space_is_a_value(tmp_path, capsys):
    for v in ("-inf", "-NaN", "-Infinity"):
        code = main(["run", "--beta", v, "--out", str(tmp_path / "o"), *CHEAP])
        err = capsys.readouterr().err
        assert code == 2 and "'activity.beta' must be finite" in err, err


def test_run_certify_every_end_reaches_the_solver(monkeypatch):
    """Runs use Newton's cheap end-point rule; ``run.certify_every_end`` asks for a certificate
    at every end point (a symmetric lattice needs it: NewtonSolver, "Certificate")."""
    import numpy as np

    from agf_net import run
    from agf_net.box import Box
    from agf_net.network import Network

    assert run.Equilibrator("newton", 1e-12).solver.certify_end is False
    assert run.Equilibrator("newton", 1e-12, None, True).solver.certify_end is True
    seen = []

    class Stop(Exception):
        pass

    def recorder(method, ftol, options=None, exact_end=False):
        seen.append(exact_end)
        raise Stop

    monkeypatch.setattr(run, "Equilibrator", recorder)
    pos = np.array([[0.5, 2.0], [1.5, 2.1], [2.5, 2.0]])
    net = Network(pos, np.ones(3), np.array([[0, 1], [1, 2]]), Box([3.0, 6.0]), state=np.array([0, 1, 0]))
    for every, expected in ((False, False), (True, True)):
        scene = {"activity": {"constriction_factor": 0.6},
                 "run": {"seed": 0, "solver": "newton", "ftol": 1e-12, "snapshots": [], "n_target": 1,
                         "certify_every_end": every}}
        with pytest.raises(Stop):
            run.run_protocol(net, scene)
        assert seen[-1] is expected


def test_a_packing_beyond_the_certified_sizes_is_said_before_it_starts(monkeypatch):
    """Above 20,000 disks at the default window the packing was never certified (N = 50,000: 80 min
    to the window, not certified there): said once before the packing starts, with the window that
    is certified."""
    import agf_net.run as run_mod

    scene = load_scene(None, {"packing": {"n": 25000}})
    started = []

    def stop(*args, **kwargs):
        started.append(True)
        raise KeyboardInterrupt  # the packing itself is not the point here

    monkeypatch.setattr("agf_net.packing.jammed_packing", stop)
    with pytest.warns(UserWarning, match=r"25000 disks.*--packing-window 5e-06,1e-05.*authors' own") as record:
        with pytest.raises(KeyboardInterrupt):
            run_mod.initial_network(scene)
    assert started and len(record) == 1
    for quiet in ({"n": 20000}, {"n": 50000, "energy_window": [5e-6, 1e-5]}):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            run_mod.advise_large_packing(load_scene(None, {"packing": quiet})["packing"])


def test_an_approximate_run_is_labelled_approximate(tmp_path, capsys):
    """--solver linear-elastic (and linear): summary.json and the last-line JSON say
    ``approximate``, stderr says it, and the residual says over how many states it was taken
    (a helper found the run unlabelled, its sampled residual 2.8x below the worst snapshot)."""
    out = tmp_path / "r"
    code = main(["run", "--out", str(out), "--particles", "64", "--packing-seed", "7", "--n-target", "6",
                 "--solver", "linear-elastic", "--quiet", "--no-figures", "--no-trajectory"])
    stdout, err = capsys.readouterr()
    assert code == 0 and "is approximate" in err
    last = json.loads(stdout.strip().splitlines()[-1])
    summary = json.loads((out / "summary.json").read_text())
    assert last["approximate"] is True and summary["approximate"] is True
    sv = summary["solver"]
    assert sv["approximate"] is True and sv["residual_every"] == 10 and sv["residual_states"] >= 1


def test_an_exact_run_is_labelled_exact(small_run):
    summary = json.loads((small_run / "summary.json").read_text())
    assert summary["approximate"] is False and summary["solver"]["approximate"] is False


def test_every_state_meets_ftol_as_it_is_written():
    """Files hold wrapped positions; the wrap's rounding, times the stiffness 400 of bonds
    between disks constricted by 0.05, took a snapshot to max|F| = 1.02e-12 while its
    equilibrium in memory had 9.2e-13 (a helper's scene).  Now the wrapped state of every
    frame meets ftol.  At this stiffness ftol = 1e-12 is near the forces' round-off, and whether a
    run reaches it depends on the packing (seed 1 did on the earlier sessions' machine, not on
    this session's BLAS kernels: README, Reproducibility); a run that does not must say that it
    stopped at the round-off, and the first packing seed whose run completes is checked."""
    from agf_net.errors import ConvergenceError

    for seed in (1, 2, 3, 4):
        scene = load_scene(None, {"packing": {"n": 128, "seed": seed}, "network": {"boundary": "periodic-xy"},
                                  "activity": {"constriction_factor": 0.05, "beta": -1e4},
                                  "run": {"n_target": 60}})
        net, _ = initial_network(scene)
        try:
            res = run_protocol(net, scene, keep_frames=True)
            break
        except ConvergenceError as exc:
            assert "round-off of the forces" in str(exc)
    else:
        pytest.fail("no packing seed of 1-4 gave a run that completes")
    worst = 0.0
    for f in res.frames:
        w = f.network.with_positions(f.network.box.wrap(f.network.pos))
        worst = max(worst, mech.max_force(mech.net_energy_forces(w)[1]))
    assert len(res.frames) > 30 and worst <= 1e-12


def test_a_run_from_constricted_disks_snapshots_its_initial_state(tmp_path, capsys):
    """The first equilibrium of a run is written as a snapshot also when the source has
    constricted disks (named by their count), so that ``analyze`` replays the events from it:
    its n* is the onset from the source's state, here below the first requested snapshot."""
    from agf_net.analysis import percolation_onset

    first = tmp_path / "first"
    assert main(["run", "--out", str(first), "--particles", "64", "--packing-seed", "7", "--beta=1e4",
                 "--n-target", "20", "--snapshots", "4", "--quiet", "--no-figures"]) == 0
    scene = tmp_path / "from4.toml"
    scene.write_text(f'[packing]\nsource = "{first / "snapshots" / "n004.npz"}"\n'
                     '[activity]\nbeta = 1e4\n[run]\nn_target = 20\nsnapshots = [16]\n')
    out = tmp_path / "second"
    assert main(["run", str(scene), "--out", str(out), "--quiet", "--no-figures"]) == 0
    names = sorted(p.name for p in (out / "snapshots").glob("n*.npz"))
    assert names[0] == "n004.npz" and "n000.npz" not in names and "n016.npz" in names
    start = load_network(out / "snapshots" / "n004.npz")
    np.testing.assert_array_equal(start.state, load_network(first / "snapshots" / "n004.npz").state)
    ev = read_events(out / "events.csv")
    expected = percolation_onset(start, ev["particle"].tolist(), ev["n"].tolist())["n_star"]
    assert expected is not None and expected < 16, expected  # the case that needs the replay
    capsys.readouterr()
    for drop in (False, True):  # also without the initial snapshot (run directories of older versions)
        if drop:
            (out / "snapshots" / "n004.npz").unlink()
        assert main(["analyze", str(out), "--no-figure"]) == 0
        res = json.loads((out / "analysis.json").read_text())
        assert res["n_star"] == expected and res["warnings"] == [], (drop, res["warnings"])


def test_analyze_keys_its_table_and_points_a_reproduce_folder_to_its_runs(small_run, tmp_path, capsys):
    """The table's abbreviated columns are explained under it; a reproduce output (run folders
    beta_*) is refused with the names of the run folders to analyze instead."""
    import shutil

    run = tmp_path / "r"
    shutil.copytree(small_run, run)
    capsys.readouterr()
    assert main(["analyze", str(run), "--no-figure"]) == 0
    out = capsys.readouterr().out.splitlines()
    key = next(line for line in out if line.startswith("columns:"))
    for word in ("perc percolates", "<z_c> mean constricted neighbours", "asph", "lin"):
        assert word in key
    rep = tmp_path / "rep"
    for beta in ("beta_10", "beta_-10"):
        shutil.copytree(small_run, rep / beta)
    assert main(["analyze", str(rep)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "(beta_-10, beta_10) one by one" in err


# From a mutation audit (twenty-first session): each test kills a mutant that survived the suite.
def test_event_steps_include_the_idle_steps(net64):
    """With beta = 0 every active disk constricts with alpha / N_A per step, whatever the
    stresses: replaying next_event on those probabilities with the run's seed gives the step of
    every event (idle steps + 1 per draw) and the run's idle total."""
    from agf_net.network import ACTIVE
    from agf_net.protocol import next_event
    from agf_net.run import run_protocol
    from agf_net.scene import load_scene
    alpha = 0.2
    scene = load_scene(overrides={"activity": {"beta": 0.0, "alpha": alpha},
                                  "run": {"n_target": 6, "snapshots": [], "seed": 11}})
    res = run_protocol(_stateful(net64), scene, keep_frames=True)
    assert res.stop_reason == "n_target reached"
    rng = np.random.default_rng(11)
    step = idle_total = 0
    want = []
    for frame in res.frames[:-1]:
        na = int(np.sum(frame.network.state == ACTIVE))
        idle, chosen = next_event(np.full(na, alpha / na), rng)
        step += idle + 1
        idle_total += idle
        want += [step] * len(chosen)
    assert [e.step for e in res.events] == want
    assert res.steps == step and res.idle_steps == idle_total and idle_total > 0


def _writer(out, then):
    """A subprocess that opens an OutDir on ``out`` (its partial folder, locked) and then
    either kills itself with SIGKILL ("kill") or waits for its stdin to close ("wait")."""
    import subprocess
    import sys

    code = ("import os, signal, sys; from agf_net.rundir import OutDir; d = OutDir(sys.argv[1]); "
            "t = d.open(); (t / 'half.txt').write_text('x'); print(t, flush=True); "
            "os.kill(os.getpid(), signal.SIGKILL) if sys.argv[2] == 'kill' else sys.stdin.read()")
    return subprocess.Popen([sys.executable, "-c", code, str(out), then], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)


def test_a_killed_writers_partial_folder_is_removed_by_the_next_one(tmp_path):
    """SIGKILL leaves ``DIR.partial-*`` (nothing can remove it then); the next command writing
    DIR removes it, but not a live writer's partial folder nor anything else named alike."""
    from agf_net.rundir import OutDir

    out = tmp_path / "r"
    dead = _writer(out, "kill")
    dead_tmp = Path(dead.stdout.readline().strip())
    assert dead.wait(timeout=60) < 0 and (dead_tmp / "half.txt").is_file()
    live = _writer(out, "wait")
    live_tmp = Path(live.stdout.readline().strip())
    others = [tmp_path / "r.partial-notes.txt", tmp_path / "r.partial-abc", tmp_path / "rr.partial-abcdefgh",
              tmp_path / "r.old-abcdefgh", tmp_path / "r.partial-20241201"]  # the last: named alike, no marker
    for p in others:
        p.mkdir()
    try:
        d = OutDir(out)
        mine = d.open()
        assert not dead_tmp.exists(), "a killed writer's partial folder was left"
        assert (live_tmp / "half.txt").is_file(), "a live writer's partial folder was removed"
        assert all(p.exists() for p in others) and mine.is_dir()
        d.commit()
        assert out.is_dir() and live_tmp.is_dir()
    finally:
        live.communicate("", timeout=60)
    # the live writer ended without committing (it had no commit call): its folder is now stale
    d2 = OutDir(tmp_path / "r", overwrite=True)
    d2.open()
    assert not live_tmp.exists()
    d2.discard()


def test_reproduce_reports_n_star_and_the_neighbour_counts():
    """report.md's chain columns: n* by replaying the events, and the metrics of the first state
    with at least n constricted disks, as analyze gives them (a helper missed them there)."""
    from agf_net.analysis import percolation_onset, snapshot_metrics
    from agf_net.reproduce import _chain_numbers
    from agf_net.scene import default_scene, merge, validate

    scene = validate(merge(default_scene(), {"packing": {"n": 64, "seed": 7}, "run": {"n_target": 12}}))
    net, _ = initial_network(scene)
    res = run_protocol(net, scene, keep_frames=True)
    ev = res.events
    want = percolation_onset(res.frames[0].network, [e.particle for e in ev], [e.n for e in ev])["n_star"]
    fr = next(f for f in res.frames if f.n >= 6)
    m = snapshot_metrics(fr.network.with_positions(fr.network.box.wrap(fr.network.pos)))
    got = _chain_numbers(res, 6)
    assert got["n_star"] == want and got["n_constricted"] == fr.n >= 6
    for key in ("largest", "mean_constricted_neighbors", "frac_neighbors_3plus"):
        assert got[key] == m[key], key
    assert _chain_numbers(res, 10**6) == {"n_star": want}


def test_an_interrupt_while_the_partial_folder_is_made_leaves_nothing(tmp_path, monkeypatch):
    """Ctrl-C or SIGTERM arriving right after the partial folder exists (here: while it is being
    locked) removes it: OutDir.open cleans up on any exception, and knows the folder as soon as
    it exists (a fresh clone's SIGTERM test once left one, signalled in that instant)."""
    from agf_net import io as agf_io
    from agf_net.rundir import OutDir

    def interrupted(path):
        raise KeyboardInterrupt

    monkeypatch.setattr(agf_io, "lock_nowait", interrupted)
    with pytest.raises(KeyboardInterrupt):
        OutDir(tmp_path / "sub" / "r").open()
    assert list(tmp_path.iterdir()) == []  # neither the partial folder nor the parent it made
