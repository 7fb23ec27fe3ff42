"""agf-net check on an exact equilibrium, on a perturbed one, and on bad input."""
import json

import numpy as np
import pytest

from agf_net.cli import main
from agf_net.io import save_network
from agf_net.solvers import relax


def run(args, capsys):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_check_exact_and_perturbed(tmp_path, capsys, net64):
    from dataclasses import replace
    L = net64.box.lengths[1]
    state = np.where((net64.pos[:, 1] > 0.25 * L) & (net64.pos[:, 1] < 0.75 * L), 1, 0).astype(np.int8)
    eq = relax(replace(net64, state=state)).network
    exact = tmp_path / "exact.npz"
    save_network(eq, exact)
    code, out, err = run(["check", exact], capsys)
    assert code == 0, err
    r = json.loads(out.strip().splitlines()[-1])
    assert r["max_force_input"] <= 1e-11 and r["max_displacement"] < 1e-9
    assert r["verdict"] == "equilibrium"
    # a rigidly translated equilibrium is still one: translation is removed
    shifted = tmp_path / "shifted.npz"
    save_network(eq.with_positions(eq.pos + np.array([0.3, 0.7])), shifted)
    r = json.loads(run(["check", shifted], capsys)[1].strip().splitlines()[-1])
    assert r["max_displacement"] < 1e-9 and r["verdict"] == "equilibrium"
    # perturbed: residual forces, a displacement of the size of the perturbation, stress changes
    rng = np.random.default_rng(1)
    pert = eq.with_positions(eq.pos + rng.normal(0, 0.02, eq.pos.shape))
    ppath = tmp_path / "pert.npz"
    save_network(pert, ppath)
    r = json.loads(run(["check", ppath], capsys)[1].strip().splitlines()[-1])
    assert r["max_force_input"] > 1e-3
    assert 0.005 < r["max_displacement"] < 0.2
    assert r["max_stress_diff"] > 1e-3 and r["verdict"].startswith("not an equilibrium")
    for key in ("max_force_input", "max_displacement", "max_stress_diff", "rms_stress_diff", "verdict"):
        assert key in r


def test_check_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    np.savez(bad, pos=np.zeros((3, 2)))
    code, out, err = run(["check", bad], capsys)
    assert code == 2 and "missing required key" in err and len(err.strip().splitlines()) == 1


def test_check_tethered_state(tmp_path, capsys, net64):
    """Tethered networks (the authors' 2021 model): no translation is removed, no zero modes."""
    from dataclasses import replace
    k = np.zeros(net64.n); k[:8] = 0.03
    t = relax(replace(net64, tether_anchor=net64.pos.copy(), tether_k=k)).network
    rng = np.random.default_rng(2)
    loose = t.with_positions(t.pos + rng.normal(0, 0.01, t.pos.shape))
    path = tmp_path / "tethered.npz"
    save_network(loose, path)
    code, out, err = run(["check", path], capsys)
    assert code == 0, err
    r = json.loads(out.strip().splitlines()[-1])
    assert r["tethered"] is True and r["max_force_input"] > 1e-4
    # the reference equilibrium is the tethered one we started from (unique: tethers pin it)
    u = np.abs(loose.pos - t.pos).max()
    assert abs(r["max_displacement"] - np.sqrt(np.max(np.sum((loose.pos - t.pos) ** 2, axis=1)))) < 1e-6 or \
        r["max_displacement"] <= 2 * u


def test_check_two_disks_by_hand(tmp_path, capsys):
    """Two bonded unit disks at r = 1.2: the equilibrium is r = 1 (each moves 0.1), stresses 0.2 -> 0;
    both disks are dangling, so nothing is left for the rigid displacement (0, and no warning)."""
    path = tmp_path / "two.npz"
    np.savez(path, pos=np.array([[1.0, 1.0], [2.2, 1.0]]), diam=np.ones(2), bonds=np.array([[0, 1]]),
             box=np.array([10.0, 10.0]))
    assert main(["check", str(path)]) == 0
    out, err = capsys.readouterr()
    last = json.loads(out.strip().splitlines()[-1])
    assert err == ""
    assert last["max_force_input"] == pytest.approx(0.2) and last["max_displacement"] == pytest.approx(0.1)
    assert last["max_stress_diff"] == pytest.approx(0.2) and last["max_displacement_rigid"] == 0.0
    assert last["dangling_disks"] == 2
    assert last["energy_input"] == pytest.approx(0.02) and last["energy_equilibrium"] == pytest.approx(0.0, abs=1e-24)
    assert last["max_displacement_disk"] == 0 and last["max_stress_diff_disk"] == 0  # equal: the first
    assert "(disk 0)" in out.splitlines()[0]


def test_a_state_within_ftol_is_compared_with_a_finer_equilibrium(net64):
    """A state that already meets ``ftol`` (here 1e-9, its max|F| ~ 3e-10) was its own reference
    (0 Newton iterations: displacement and stress difference exactly 0, a helper's find); the
    reference is now resolved to 1e-3 of its max|F|, and the displacement is the perturbation."""
    from agf_net.check import check_equilibrium

    eq = relax(net64, ftol=1e-13).network
    rng = np.random.default_rng(3)
    delta = rng.normal(0, 3e-11, eq.pos.shape)
    state = eq.with_positions(eq.pos + delta)
    r = check_equilibrium(state, ftol=1e-9)
    assert 1e-11 < r["max_force_input"] <= 1e-9 and r["verdict"] == "equilibrium"
    assert r["newton_iterations"] >= 1 and r["reference_ftol"] < 1e-2 * r["max_force_input"]
    d = delta - delta.mean(axis=0)
    expected = np.sqrt(np.max(np.sum(d * d, axis=1)))
    assert r["max_displacement"] == pytest.approx(expected, rel=0.05)
    assert r["max_stress_diff"] > 0


def test_newton_failing_from_the_state_falls_back_as_relax_does(tmp_path, capsys, net64, monkeypatch):
    """Where Newton does not converge from the given state, the fallback of ``agf-net relax`` finds
    the reference (before, ``check`` exited 3 where ``relax`` converged); recorded and said."""
    import agf_net.check as chk

    real = chk.relax
    monkeypatch.setattr(chk, "relax", lambda net, **kw: real(net, maxiter=1, **kw))  # Newton gives up
    eq = relax(net64).network
    pert = eq.with_positions(eq.pos + np.random.default_rng(4).normal(0, 0.02, eq.pos.shape))
    path = tmp_path / "pert.npz"
    save_network(pert, path)
    code, out, err = run(["check", path], capsys)
    assert code == 0, err
    r = json.loads(out.strip().splitlines()[-1])
    assert len(r["fallbacks"]) == 1 and r["fallbacks"][0]["converged"]
    assert r["newton_max_force"] <= 1e-12
    assert "did not converge" in err and len(err.strip().splitlines()) == 1
    # the same reference as without the fallback, up to the tolerance
    monkeypatch.setattr(chk, "relax", real)
    r0 = chk.check_equilibrium(pert)
    assert r0["fallbacks"] == [] and r0["mechanism_disks"] == r["mechanism_disks"]
    assert r["max_stress_diff"] == pytest.approx(r0["max_stress_diff"], abs=1e-9)


def test_tethered_disks_are_not_mechanism_disks():
    """Tethers pin the positions of disks with fewer than two partners: they are neither dangling
    nor in a mechanism (they were counted as both, and left out of max_displacement_rigid)."""
    from agf_net import Box, Network
    from agf_net.check import check_equilibrium

    pos = np.array([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0], [6.0, 5.0]])
    net = Network(pos, np.ones(4), [[0, 1], [1, 2]], Box([10.0, 10.0]),
                  tether_anchor=pos.copy(), tether_k=np.full(4, 0.05))
    pulled = net.with_positions(pos + [[0.0, 0.05], [0.0, 0.0], [0.03, 0.0], [0.02, 0.01]])
    r = check_equilibrium(pulled)
    assert r["tethered"] and r["mechanism_disks"] == 0 and r["dangling_disks"] == 0
    assert r["max_displacement_rigid"] == pytest.approx(r["max_displacement"])


def test_a_disk_between_two_collinear_unstressed_bonds_is_a_mechanism_disk():
    """A disk with two partners can be in a mechanism too: between two tethered disks, on two
    collinear bonds at rest length, its turning across the line has no stiffness.  It is a
    mechanism disk (not dangling), and moved along the line it relaxes back without moving the
    rest: ``max_displacement_rigid`` leaves it out (a check that left out only disks with fewer
    than two partners survived every test on the default networks where the only mechanism disk
    dangles)."""
    from agf_net import Box, Network
    from agf_net.check import check_equilibrium, mechanism_disks

    pos = np.array([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]])
    net = Network(pos, np.ones(3), [[0, 1], [1, 2]], Box([10.0, 10.0]),
                  tether_anchor=pos.copy(), tether_k=np.array([0.5, 0.0, 0.5]))
    assert mechanism_disks(net).tolist() == [False, True, False]
    r = check_equilibrium(net.with_positions(pos + [[0.0, 0.0], [0.05, 0.0], [0.0, 0.0]]))
    assert r["mechanism_disks"] == 1 and r["dangling_disks"] == 0
    assert r["max_displacement"] == pytest.approx(0.05, rel=1e-6) and r["max_displacement_rigid"] < 1e-9
