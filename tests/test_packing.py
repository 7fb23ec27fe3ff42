"""Jammed packings (agf_net.packing): reproducibility, energy window, force balance, stability."""
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from agf_net import mechanics as mech
from agf_net.box import Box
from agf_net.errors import InputError
from agf_net.network import Network
from agf_net.packing import default_ftol, jammed_packing


@pytest.fixture(scope="module")
def p64():
    return jammed_packing(64, np.random.default_rng(11))


@pytest.fixture(scope="module")
def p128():
    return jammed_packing(128, np.random.default_rng(3))


def _repulsive(p):
    """The packing as a repulsive network (no bonds) in a fully periodic box, built here."""
    return Network(p.pos, p.diam, np.zeros((0, 2), np.int64), Box(p.box.lengths, (True, True)))


def test_same_seed_same_packing_bit_for_bit(p64):
    q = jammed_packing(64, np.random.default_rng(11))
    assert np.array_equal(q.pos, p64.pos)
    assert np.array_equal(q.diam, p64.diam)
    assert q.phi == p64.phi
    assert q.energy_per_disk == p64.energy_per_disk
    assert q.minimizations == p64.minimizations


def test_different_seed_different_packing(p64):
    q = jammed_packing(64, np.random.default_rng(12))
    assert not np.allclose(q.pos, p64.pos)
    assert q.phi != p64.phi


@pytest.mark.parametrize("name", ["p64", "p128"])
def test_converged_in_window_and_plausible_phi(name, request):
    p = request.getfixturevalue(name)
    assert p.converged
    assert p.stable
    assert 1e-14 <= p.energy_per_disk <= 2e-14
    assert 0.80 < p.phi < 0.88  # small systems scatter around phi_J ~ 0.84
    assert p.pos.shape == (p.n, 2) and np.all(p.pos >= 0) and np.all(p.pos < p.box.lengths)
    assert tuple(p.box.periodic) == (True, True)
    # the box matches phi
    assert np.isclose(np.sum(np.pi * p.diam**2 / 4) / p.box.area(), p.phi, rtol=1e-12)
    assert 1 <= p.minimizations == len(p.trials)


@pytest.mark.parametrize("name", ["p64", "p128"])
def test_energy_and_forces_recomputed(name, request):
    p = request.getfixturevalue(name)
    net = _repulsive(p)
    E, F = mech.energy_forces(net.pos, net, mech.PairList(net))
    assert E / p.n == pytest.approx(p.energy_per_disk, rel=1e-9)
    fmax = mech.max_force(F)
    assert fmax == pytest.approx(p.max_force, rel=1e-6, abs=1e-15)
    assert fmax <= p.ftol == default_ftol(p.box.lengths[0]) <= 1e-13
    # force balance relative to the contact forces (~1e-7): a real equilibrium
    assert fmax < 1e-5 * np.sqrt(2 * p.energy_per_disk)


@pytest.mark.parametrize("name", ["p64", "p128"])
def test_mechanically_stable(name, request):
    """The Hessian of the repulsive packing has no negative eigenvalue beyond round-off."""
    p = request.getfixturevalue(name)
    H = mech.hessian(_repulsive(p)).toarray()
    assert np.allclose(H, H.T, atol=1e-14)
    w = np.linalg.eigvalsh(H)
    assert w[0] > -1e-10 * w[-1]
    # zero modes: the 2 translations, 2 per rattler (no contact); at most a few more from
    # disks that merely touch (fewer than 3 contacts, zero force)
    net = _repulsive(p)
    pl = mech.PairList(net)
    _, r, dij, on = mech._geometry(net.pos, net, pl)
    degree = np.bincount(pl.pairs[on].ravel(), minlength=p.n)
    n_zero = int(np.sum(np.abs(w) < 1e-9))
    assert 2 + 2 * np.sum(degree == 0) <= n_zero <= 2 + 2 * np.sum(degree < 3)


def test_custom_window_and_progress():
    calls = []
    p = jammed_packing(32, np.random.default_rng(5), e_low=1e-10, e_high=2e-10,
                       progress=lambda c, phi, e: calls.append((c, phi, e)))
    assert p.converged and 1e-10 <= p.energy_per_disk <= 2e-10
    assert [c for c, _, _ in calls] == list(range(1, p.minimizations + 1))
    assert calls[-1][1] == p.phi and calls[-1][2] == pytest.approx(p.energy_per_disk)


@pytest.mark.parametrize("method", ["legacy", "staged"])
def test_observer_sees_every_trial_state(method):
    """``observer(count, trial)`` gets each trial's record; the returned packing is the last
    trial's state, so an observer can checkpoint a long run."""
    seen = []
    p = jammed_packing(64 if method == "legacy" else 128, np.random.default_rng(3), method=method,
                       observer=lambda c, t: seen.append((c, t["phi"], t["kind"], t["unit"].copy(), t["L"])))
    assert [c for c, *_ in seen] == list(range(1, p.minimizations + 1))
    c, phi, kind, unit, L = seen[-1]
    assert p.converged and kind == "jammed" and phi == p.phi
    assert L == pytest.approx(p.box.lengths[0], rel=1e-15)
    assert np.allclose(unit * L, p.pos, rtol=0, atol=1e-12)


def test_staged_resume_from_checkpoint_continues_bit_for_bit(tmp_path):
    """A staged run resumed from a checkpoint file of one of its trials (bench_packing.py
    --checkpoint) ends in the same packing, bit for bit, with the remaining trials only."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))
    from bench_packing import checkpointer

    p = jammed_packing(128, np.random.default_rng(3), method="staged",
                       observer=checkpointer(tmp_path, 128, 3))
    files = sorted(tmp_path.glob("n128_seed3_trial*.npz"))
    assert len(files) == p.minimizations >= 4 and not list(tmp_path.glob("*.part.npz"))
    k = 3
    q = jammed_packing(128, np.random.default_rng(999), method="staged", resume=np.load(files[k - 1]))
    assert q.converged and np.array_equal(q.pos, p.pos) and q.phi == p.phi
    assert q.minimizations == p.minimizations - k + 1  # the resumed trial counts as the first
    assert [t["phi"] for t in q.trials] == [t["phi"] for t in p.trials[k - 1:]]
    # resumed with checkpoints into the same directory: the file resumed from keeps its own
    # trial's record (seconds included); the later trials are written again, not as resumed
    before = files[k - 1].read_bytes()
    jammed_packing(128, np.random.default_rng(999), method="staged", resume=np.load(files[k - 1]),
                   observer=checkpointer(tmp_path, 128, 3, first=k))
    assert files[k - 1].read_bytes() == before
    assert not bool(np.load(files[k])["resumed"]) and np.array_equal(np.load(files[-1])["pos"], p.pos)
    # bench_equilibrium.py --packing builds the run's network from such a file
    from bench_equilibrium import checkpoint_network

    from agf_net.run import network_from_packing
    from agf_net.scene import load_scene

    net, what = checkpoint_network(files[-1])
    ref = network_from_packing(p, load_scene())
    assert "jammed" in what and net.n_bonds == ref.n_bonds > 128
    assert np.array_equal(net.bonds, ref.bonds) and np.array_equal(net.state, ref.state)
    assert np.allclose(net.pos, ref.pos, rtol=0, atol=1e-12)


@pytest.mark.parametrize("bad, match", [
    ({"phi": 0.85, "kind": "jammed"}, "unit"),
    ({"unit": np.zeros((3, 2)), "phi": 0.85, "kind": "jammed"}, "shape"),
    ({"unit": np.full((128, 2), np.nan), "phi": 0.85, "kind": "jammed"}, "finite"),
    ({"unit": np.zeros((128, 2)), "phi": 1.2, "kind": "jammed"}, "phi"),
    ({"unit": np.zeros((128, 2)), "phi": 0.85, "kind": "unjammed"}, "unjammed"),
    ({"unit": np.zeros((128, 2)), "pos": np.ones((128, 2)), "phi": 0.85, "kind": "jammed"}, "disagree"),
    ({"unit": np.zeros((128, 2)), "phi": 0.85, "kind": "jammed", "continued": 7}, "continued"),
    ({"unit": np.zeros((128, 2)), "phi": 0.85, "kind": "jammed", "continued": "x"}, "continued"),
    ({"unit": np.zeros((128, 2)), "phi": 0.85, "kind": "jammed", "continued": 1.7}, "continued"),
    ({"unit": np.zeros((128, 2)), "phi": 0.85, "kind": "jammed", "continued": True}, "continued"),
])
def test_resume_rejects_bad_records(bad, match):
    with pytest.raises(InputError, match=match):
        jammed_packing(128, np.random.default_rng(1), method="staged", resume=bad)


def test_resume_is_staged_only():
    with pytest.raises(InputError, match="staged"):
        jammed_packing(64, np.random.default_rng(1), resume={"unit": np.zeros((64, 2)), "phi": 0.85,
                                                              "kind": "jammed"})


def test_network_of_packing(p64):
    net = p64.network()
    assert net.n == 64 and net.n_bonds > 64
    assert tuple(net.box.periodic) == (True, False)
    assert p64.network(periodic=(True, True)).n_bonds >= net.n_bonds


def test_input_errors():
    rng = np.random.default_rng(0)
    with pytest.raises(InputError):
        jammed_packing(15, rng)
    with pytest.raises(InputError):
        jammed_packing(64)
    with pytest.raises(InputError):
        jammed_packing(64, rng=None)
    with pytest.raises(InputError):
        jammed_packing(64, rng=7)
    with pytest.raises(InputError):
        jammed_packing(64, rng, e_low=2e-14, e_high=1e-14)


# ----------------------------------------------------------------------------
# large-N path (method="staged"), exercised on a small system
@pytest.fixture(scope="module")
def p_staged():
    return jammed_packing(256, np.random.default_rng(1), method="staged")


def test_staged_converged_certified_in_window(p_staged):
    p = p_staged
    assert p.converged and p.stable
    assert 1e-14 <= p.energy_per_disk <= 2e-14
    assert p.max_force <= p.ftol == default_ftol(p.box.lengths[0])
    assert 0.80 < p.phi < 0.88
    assert np.all(p.pos >= 0) and np.all(p.pos < p.box.lengths)
    assert all("factorizations" in t for t in p.trials) and 1 <= p.minimizations == len(p.trials)
    # independent check with the reference kernels
    net = _repulsive(p)
    E, F = mech.energy_forces(net.pos, net, mech.PairList(net))
    assert E / p.n == pytest.approx(p.energy_per_disk, rel=1e-9)
    assert mech.max_force(F) <= p.ftol
    w = np.linalg.eigvalsh(mech.hessian(net).toarray())
    assert w[0] > -1e-10 * w[-1]


def test_staged_same_seed_same_packing_bit_for_bit(p_staged):
    q = jammed_packing(256, np.random.default_rng(1), method="staged")
    assert np.array_equal(q.pos, p_staged.pos)
    assert q.phi == p_staged.phi and q.energy_per_disk == p_staged.energy_per_disk


def test_auto_is_legacy_below_staged_from(p64):
    from agf_net.packing import STAGED_FROM

    assert STAGED_FROM == 5000
    q = jammed_packing(64, np.random.default_rng(11), method="legacy")
    assert np.array_equal(q.pos, p64.pos)
    with pytest.raises(InputError):
        jammed_packing(64, np.random.default_rng(11), method="bogus")


def _spoil(out, diam, ftol, scale=1e-9):
    """Make a staged trial's record unfinished: undo its last Newton work with a displacement of
    ``scale`` (at N = 256: max|F| / ftol about 860 for 1e-11, 8.5e4 for 1e-9) and re-evaluate it
    as not certified (kind "unstable")."""
    import agf_net.packing as pk

    pos = out["box"].wrap(out["pos"] + scale * np.random.default_rng(0).standard_normal(out["pos"].shape))
    out["stable"] = False
    pk._finish_trial(out, pos, diam, out["box"], out["L"], {"e_zero": 0.0}, ftol, time.perf_counter())


def test_staged_unfinished_trial_in_the_window_is_continued_at_its_phi(p_staged, monkeypatch):
    """A staged trial that lands in the window unfinished (here: made so, by undoing its last
    Newton work with a small displacement) is minimised further at the same phi -- Newton from
    its positions, no predictor and no L-BFGS -- instead of being re-aimed from scratch."""
    import agf_net.packing as pk

    real = pk._staged_trial
    spoiled = []

    def staged_trial(unit, phi, diam, ftol, e_exp, opts, bilateral=None, quench=False, resume_pos=None):
        out = real(unit, phi, diam, ftol, e_exp, opts, bilateral, quench, resume_pos)
        if resume_pos is None and not spoiled and 1e-14 <= out["energy_per_disk"] <= 2e-14:
            _spoil(out, diam, ftol)
            assert out["kind"] == "unstable" and out["max_force"] > ftol
            spoiled.append(out)
        return out

    monkeypatch.setattr(pk, "_staged_trial", staged_trial)
    q = jammed_packing(256, np.random.default_rng(1), method="staged")
    assert len(spoiled) == 1 and q.converged
    last, before = q.trials[-1], q.trials[-2]
    assert last["phi"] == before["phi"] == spoiled[0]["phi"] == q.phi
    assert last["lbfgs_iterations"] == 0 and last["predictor_iterations"] == 0 and last["newton_iterations"] >= 1
    assert q.minimizations == p_staged.minimizations + 1
    assert np.max(np.abs(q.box.minimum_image(q.pos - p_staged.pos))) < 1e-6  # the same minimum


@pytest.mark.parametrize("flag, scale, reaimed", [(False, 1e-11, False), (True, 1e-11, True), (True, 1e-9, False)])
def test_staged_unfinished_in_window_trial_with_an_indefinite_hessian(flag, scale, reaimed, monkeypatch):
    """``STAGED_REAIM_INDEFINITE`` (an experiment, off by default): an unfinished in-window trial
    in the end game (``max|F| <= REG_NEAR_FROM ftol``) whose polish found the pinned contact
    Hessian not positive definite is re-aimed (a new phi, from the predictor) instead of
    continued at its phi; farther from its minimum (here max|F| = 8.5e4 ftol) it is continued,
    and so it is with the flag off."""
    import agf_net.packing as pk

    real = pk._staged_trial
    spoiled = []

    def staged_trial(unit, phi, diam, ftol, e_exp, opts, bilateral=None, quench=False, resume_pos=None):
        out = real(unit, phi, diam, ftol, e_exp, opts, bilateral, quench, resume_pos)
        if resume_pos is None and not spoiled and 1e-14 <= out["energy_per_disk"] <= 2e-14:
            assert out["positive_definite"] is True  # the real polish's verdict on this state
            _spoil(out, diam, ftol, scale)
            assert (out["max_force"] <= pk.REG_NEAR_FROM * ftol) == (scale < 1e-10)
            out["positive_definite"] = False
            spoiled.append(out)
        return out

    monkeypatch.setattr(pk, "_staged_trial", staged_trial)
    monkeypatch.setattr(pk, "STAGED_REAIM_INDEFINITE", flag)
    q = jammed_packing(256, np.random.default_rng(1), method="staged")
    assert len(spoiled) == 1 and q.converged
    k = next(i for i, t in enumerate(q.trials) if t["phi"] == spoiled[0]["phi"])
    after = q.trials[k + 1]
    if reaimed:
        assert after["continued"] == 0 and after["phi"] != spoiled[0]["phi"] and after["predictor_iterations"] > 0
    else:
        assert after["continued"] == 1 and after["phi"] == spoiled[0]["phi"] and after["predictor_iterations"] == 0


def test_staged_unfinished_base_whose_decompression_unjams_is_continued_at_its_phi(monkeypatch):
    """The trap of N = 10,000 seed 3 (validation/packing_large_n.md): a trial ends unfinished just
    above the window, the decompression from it unjams, and midpoints towards its phi kept
    unjamming (16 trials).  Forced here: the last trial above the window is spoiled (made
    unfinished) and the next one reported unjammed.  The run must then go on with Newton at the
    spoiled trial's phi from its positions (no predictor, no L-BFGS), and only then decompress,
    between the unjammed phi and that one."""
    import agf_net.packing as pk

    real = pk._staged_trial
    seen = {}

    def staged_trial(unit, phi, diam, ftol, e_exp, opts, bilateral=None, quench=False, resume_pos=None):
        out = real(unit, phi, diam, ftol, e_exp, opts, bilateral, quench, resume_pos)
        if "spoiled" in seen and "unjammed" not in seen:
            out["kind"] = "unjammed"
            seen["unjammed"] = phi
        elif "spoiled" not in seen and 2e-14 < out["energy_per_disk"] < 1e-13:
            _spoil(out, diam, ftol)
            assert out["kind"] == "unstable" and out["max_force"] > ftol
            seen["spoiled"] = out
        return out

    monkeypatch.setattr(pk, "_staged_trial", staged_trial)
    q = jammed_packing(256, np.random.default_rng(1), method="staged")
    kinds = [t["kind"] for t in q.trials]
    k = kinds.index("unjammed")  # 0-based: the forced unjamming; the spoiled trial is k - 1
    spoiled, cont = q.trials[k - 1], q.trials[k + 1]
    assert spoiled["phi"] == seen["spoiled"]["phi"] and spoiled["kind"] == "unstable"
    assert q.trials[k]["phi"] == seen["unjammed"] < spoiled["phi"]
    assert cont["phi"] == spoiled["phi"] and cont["continued"] == 1
    assert cont["lbfgs_iterations"] == 0 and cont["predictor_iterations"] == 0 and cont["newton_iterations"] >= 1
    assert cont["kind"] == "jammed"  # the spoiled state was a minimum all along
    assert seen["unjammed"] < q.trials[k + 2]["phi"] < spoiled["phi"]  # the bracket from the unjamming holds
    assert q.converged and 1e-14 <= q.energy_per_disk <= 2e-14


def test_staged_resume_from_a_continuation_keeps_its_count(tmp_path, monkeypatch):
    """Resumed from a trial that was itself the last allowed continuation of an unfinished
    in-window trial, the run re-aims as the original did, instead of starting the count of
    continuations again (it used to add up to STAGED_CONTINUATIONS more rounds at that phi)."""
    import agf_net.packing as pk

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "validation"))
    from bench_packing import checkpointer

    real = pk._staged_trial
    first = {}

    def staged_trial(unit, phi, diam, ftol, e_exp, opts, bilateral=None, quench=False, resume_pos=None):
        out = real(unit, phi, diam, ftol, e_exp, opts, bilateral, quench, resume_pos)
        if 1e-14 <= out["energy_per_disk"] <= 2e-14 and first.setdefault("phi", phi) == phi:
            # every trial at the first in-window phi ends unfinished: the fresh one and its continuations
            _spoil(out, diam, ftol)
        return out

    monkeypatch.setattr(pk, "_staged_trial", staged_trial)
    p = jammed_packing(128, np.random.default_rng(3), method="staged", observer=checkpointer(tmp_path, 128, 3))
    counts = [t.get("continued", 0) for t in p.trials]
    assert pk.STAGED_CONTINUATIONS in counts and p.converged
    k = counts.index(pk.STAGED_CONTINUATIONS) + 1  # the trial (1-based) that was the last continuation
    files = sorted(tmp_path.glob("n128_seed3_trial*.npz"))
    assert int(np.load(files[k - 1])["continued"]) == pk.STAGED_CONTINUATIONS
    q = jammed_packing(128, np.random.default_rng(999), method="staged", resume=np.load(files[k - 1]))
    assert [t["phi"] for t in q.trials] == [t["phi"] for t in p.trials[k - 1:]]
    assert q.minimizations == p.minimizations - k + 1
    assert np.array_equal(q.pos, p.pos)


@pytest.mark.parametrize("n, seeds", [(16, (14,)), (128, (10, 2, 5))])
def test_a_basin_that_unjams_abruptly_does_not_stall_the_trials(n, seeds):
    """Seeds whose jammed state stays far above the window down to where it unjams abruptly (a
    helper found 1-3 % of seeds at N = 16-512): the midpoint rule used to approach that phi
    for all 40 trials (E/N ~ 1e-7-1e-6, not converged); now the run starts again from the
    unjammed positions and reaches the window, certified.  Which seeds take the restart path
    depends on the BLAS kernels (README, Reproducibility): N = 16 seed 14 on every kernel set
    tried; at N = 128 seed 10 on the earlier sessions' machine, seeds 2 and 5 on this session's
    Haswell, Nehalem and Sandybridge kernels (the restart itself is common at N = 128: a reviewer
    found it in 2-3 of seeds 0-11 per kernel set; the stall it cures was rarer).  The first seed
    of the list that restarts is checked, and one must."""
    for seed in seeds:
        p = jammed_packing(n, np.random.default_rng(seed))
        assert p.converged and 1e-14 <= p.energy_per_disk <= 2e-14, seed
        phis = [t["phi"] for t in p.trials]
        kinds = [t["kind"] for t in p.trials]
        # the restart: a trial dphi above an unjammed one, after two stable trials
        if any(kinds[k] == "unjammed" and abs(phis[j] - (phis[k] + 0.005)) < 1e-12
               for j in range(len(phis)) for k in range(j)):
            assert p.minimizations < 25
            return
    pytest.fail(f"none of the seeds {seeds} took the restart path at N = {n}")


@pytest.mark.parametrize("kw", [{"ratio": 0.9}, {"e_high": np.inf}, {"max_ratio": 0}, {"max_ratio": np.nan},
                                {"ftol": 0.0}, {"ftol": -1.0}, {"max_minimizations": 0}])
def test_impossible_packing_parameters_are_refused_at_once(kw):
    """A helper's list: ratio < 1 (the 'small' disks larger), an infinite window, max_ratio 0
    (a ZeroDivisionError) or NaN, ftol <= 0 (all trials run, then a misleading message), no trial."""
    with pytest.raises(InputError):
        jammed_packing(16, np.random.default_rng(1), **kw)


@pytest.mark.parametrize("method, trials", [("legacy", 40), ("staged", 60)])
def test_default_trial_budget_depends_on_the_path(method, trials):
    """``max_minimizations=None`` gives the legacy path 40 trials and the staged path 60 (its end
    game at the window needs more: N = 10,000 and 20,000 seeds took up to 47).  A window far below
    round-off (E/N ~ 1e-40; the smallest nonzero E/N of 32 disks is ~1e-33) is never reached,
    so the run uses its whole budget and says it did not converge."""
    p = jammed_packing(32, np.random.default_rng(3), method=method, e_low=1e-40, e_high=2e-40)
    assert len(p.trials) == trials and not p.converged


@pytest.mark.parametrize("cutoff", [np.nan, -1.0, 0.0, np.inf])
def test_build_bonds_refuses_a_meaningless_cutoff(cutoff):
    from agf_net.network import build_bonds

    with pytest.raises(InputError, match="cutoff"):
        build_bonds(np.array([[0.0, 0.0], [1.0, 0.0]]), np.ones(2), Box([5.0, 5.0]), cutoff=cutoff)


def _reg_newton_run(monkeypatch, stall, escalations=None, seed=0):
    """The staged path's regularised Newton from random positions of 64 disks at phi = 0.88."""
    import agf_net.packing as pk

    monkeypatch.setattr(pk, "REG_STALL", stall)
    diam = pk.bidisperse_diameters(64)
    L = pk.box_length(diam, 0.88)
    pos = np.random.default_rng(seed).random((64, 2)) * L
    rn = pk._RegNewton(pk._Disks(diam, L), 1e-10, escalations=escalations)
    out = rn.minimize(pos, 1e-12, 300)
    return out, rn.stats


def test_reg_newton_raises_the_shift_instead_of_gauss_newton_once_stalled(monkeypatch):
    """Where H + mu I is indefinite, Gauss-Newton steps (the prestress dropped) serve until
    max|F| stops halving; then the shift is raised 10x at a time (Levenberg-Marquardt on the
    true Hessian).  Never stalled: the same steps as without escalations, bit for bit."""
    (pos0, E0, f0, it0, conv0), s0 = _reg_newton_run(monkeypatch, 10, escalations=0)
    (pos1, E1, f1, it1, conv1), s1 = _reg_newton_run(monkeypatch, 10 ** 9)
    assert conv0 and s0["gauss_newton_steps"] > 0 and s0["shift_escalations"] == 0
    assert np.array_equal(pos1, pos0) and it1 == it0 and s1 == s0
    (pos2, E2, f2, it2, conv2), s2 = _reg_newton_run(monkeypatch, 0)  # escalate at once
    assert conv2 and f2 <= 1e-12
    assert s2["shift_escalations"] > 0 and s2["gauss_newton_steps"] == 0
    assert s2["failed_factorizations"] == s2["shift_escalations"]  # each failure led to a raise


def test_reg_newton_end_game_hessian_adds_near_pairs_as_normal_springs():
    """``hessian(geo, near=delta)``: the contacts' Hessian plus, for each pair within ``delta``
    of contact, the spring ``V'' n n^T`` (``V'' = 1/d_ij^2``) along its normal, no transverse
    term (it carries no force); a pair farther than ``delta`` is left out.  Built by hand: disks
    0 and 1 overlap, disk 2 is 1e-9 from touching disk 1 at an angle, disk 3 far away."""
    import agf_net.packing as pk

    diam = np.array([1.0, 1.0, 1.4, 1.0])
    L = 20.0
    a = 0.7
    d12 = 0.5 * (diam[1] + diam[2]) + 1e-9
    pos = np.array([[5.0, 5.0], [5.99, 5.0],
                    [5.99 + d12 * math.cos(a), 5.0 + d12 * math.sin(a)], [15.0, 15.0]])
    rn = pk._RegNewton(pk._Disks(diam, L), 1e-10)
    geo = rn.disks.energy_forces(pos)[2]
    dense = {}
    for near in (0.0, 1e-10, 1e-6):
        H = rn.hessian(geo, near=near).toarray()
        dense[near] = np.tril(H) + np.tril(H, -1).T  # the matrix from its stored lower triangle
    assert np.array_equal(dense[1e-10], dense[0.0])  # the gap (1e-9) is beyond 1e-10
    n = np.array([math.cos(a), math.sin(a)])
    k = np.outer(n, n) / (0.5 * (diam[1] + diam[2])) ** 2
    expected = np.zeros((8, 8))
    for (p, q), sign in {(1, 1): 1, (2, 2): 1, (1, 2): -1, (2, 1): -1}.items():
        expected[2 * p:2 * p + 2, 2 * q:2 * q + 2] = sign * k
    assert np.allclose(dense[1e-6] - dense[0.0], expected, rtol=1e-12, atol=1e-15)
    assert np.count_nonzero(dense[0.0][:4, :4]) and not np.any(dense[0.0][4:6])  # 0-1 in, 2 out


def test_reg_newton_end_game_keeps_the_minimum(monkeypatch):
    """The end game's model Hessian changes the steps, not their fixed point: from random
    positions (64 disks, phi = 0.88) with the near pairs in the Hessian of every step from
    ``max|F| <= 1e-4`` on, Newton still ends at ``max|F| <= 1e-12`` at a minimum of the true
    energy (dense eigenvalues of its Hessian: none below -1e-9).  (From the start on, pairs
    within ``100 max|F|`` -- a diameter -- would stiffen the model so much that it stalls at
    ``max|F| ~ 3e-3``: the rule is for the end game only.)"""
    import agf_net.packing as pk

    diam = pk.bidisperse_diameters(64)
    L = pk.box_length(diam, 0.88)
    pos = np.random.default_rng(3).random((64, 2)) * L
    rn = pk._RegNewton(pk._Disks(diam, L), 1e-10)
    calls = []  # near of every Hessian
    hessian = rn.hessian
    monkeypatch.setattr(rn, "hessian", lambda geo, gauss_newton=False, near=0.0:
                        calls.append(near) or hessian(geo, gauss_newton, near))
    pos1, E1, f1, it1, conv1 = rn.minimize(pos, 1e-12, 300, near_below=1e-4)
    assert conv1 and f1 <= 1e-12 and calls[0] == 0 and max(calls) > 0
    assert 0 < rn.stats["end_game_steps"] < it1
    box = Box([L, L], (True, True))
    net = Network(box.wrap(pos1), diam, np.zeros((0, 2), np.int64), box)
    lam = np.linalg.eigvalsh(mech.hessian(net).toarray())
    assert lam[0] > -1e-9 and np.count_nonzero(lam > 1e-9) > 0
