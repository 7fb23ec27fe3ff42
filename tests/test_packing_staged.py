"""The large-N packing path (``method="staged"``) on a small system: convergence, window,
stability certificate, order of the returned disks and bit-for-bit determinism."""
import numpy as np
import pytest

from agf_net import mechanics as mech
from agf_net.box import Box
from agf_net.network import Network
from agf_net.packing import (STAGED_STEP_RATIO, bidisperse_diameters, default_ftol, jammed_packing,
                             polish)

N = 400


@pytest.fixture(scope="module")
def staged():
    return jammed_packing(N, np.random.default_rng(7), method="staged")


def _net(p):
    return Network(p.pos, p.diam, np.zeros((0, 2), np.int64), Box(p.box.lengths, (True, True)))


def test_converged_in_window_and_certified(staged):
    p = staged
    assert p.converged and p.stable
    assert 1e-14 <= p.energy_per_disk <= 2e-14
    assert p.ftol == default_ftol(p.box.lengths[0])
    assert p.max_force <= p.ftol
    assert 0.80 < p.phi < 0.88
    assert np.all(p.pos >= 0) and np.all(p.pos < p.box.lengths)
    assert p.minimizations == len(p.trials) >= 2
    assert p.trials[-1]["kind"] == "jammed"
    assert all("factorizations" in t and "predictor_iterations" in t for t in p.trials)


def test_geometric_decompression_steps(staged):
    """After the quench each trial lowers E/N by at most ~10x (phi - phi_J by sqrt(10)),
    apart from trials that unjam."""
    es = [t["energy_per_disk"] for t in staged.trials if t["kind"] != "unjammed"]
    assert STAGED_STEP_RATIO == pytest.approx(np.sqrt(10.0))
    for a, b in zip(es, es[1:]):
        assert b > a / 10.0**1.6  # the jamming estimate is good to tens of per cent


def test_independent_check_reference_kernels(staged):
    """Energy, forces and the certificate recomputed here, in the order of diam."""
    p = staged
    assert np.array_equal(p.diam, bidisperse_diameters(N))
    net = _net(p)
    E, F = mech.energy_forces(net.pos, net, mech.PairList(net))
    assert E / p.n == pytest.approx(p.energy_per_disk, rel=1e-9)
    assert mech.max_force(F) <= p.ftol
    _, _, fmax, stable, _ = polish(net, p.ftol, maxiter=0)
    assert stable and fmax <= p.ftol
    w = np.linalg.eigvalsh(mech.hessian(net).toarray())
    assert w[0] > -1e-10 * w[-1]


def test_same_seed_same_packing_bit_for_bit(staged):
    q = jammed_packing(N, np.random.default_rng(7), method="staged")
    assert np.array_equal(q.pos, staged.pos)
    assert q.phi == staged.phi and q.energy_per_disk == staged.energy_per_disk
    assert q.minimizations == staged.minimizations
    assert [t["energy_per_disk"] for t in q.trials] == [t["energy_per_disk"] for t in staged.trials]


def _compressing_third_trial(real_next, seen):
    """A ``_next_trial`` that makes the third trial (``len(seen) == 2``) a compression of the
    second by 1e-4 in phi and leaves every other choice to ``real_next``."""
    def next_trial(phi, e, n, virial, e_aim, max_ratio, lo):
        new, e_exp = real_next(phi, e, n, virial, e_aim, max_ratio, lo)
        return (phi * (1 + 1e-4), e_exp) if len(seen) == 2 else (new, e_exp)
    return next_trial


def test_run_starts_again_when_a_compression_of_the_last_state_unjams(monkeypatch):
    """If a trial *above* the last jammed state's phi comes back unjammed, that state's basin
    unjams: the run starts again from the unjammed positions, compressed by STAGED_RESTART_DPHI
    and minimised as the quench (no predictor), instead of repeating the same deterministic trial
    up to ``max_minimizations``; then it decompresses to the window as before.  The compression
    and its unjamming are forced here (the third trial)."""
    import agf_net.packing as pk

    real_trial, real_next = pk._staged_trial, pk._next_trial
    seen, calls = [], []

    next_trial = _compressing_third_trial(real_next, seen)

    def trial(unit, phi, diam, ftol, e_exp, opts, bilateral=None, quench=False, resume_pos=None):
        calls.append({"unit": unit, "quench": quench, "bilateral": bilateral})
        out = real_trial(unit, phi, diam, ftol, e_exp, opts, bilateral, quench, resume_pos)
        if len(seen) == 2:
            assert phi > seen[-1]
            out["kind"] = "unjammed"
        seen.append(phi)
        calls[-1]["out"] = out
        return out

    monkeypatch.setattr(pk, "_next_trial", next_trial)
    monkeypatch.setattr(pk, "_staged_trial", trial)
    p = jammed_packing(N, np.random.default_rng(7), method="staged", max_minimizations=30)
    kinds = [t["kind"] for t in p.trials]
    assert kinds[2] == "unjammed" and kinds[1] != "unjammed" and p.trials[2]["phi"] > p.trials[1]["phi"]
    restart = p.trials[3]
    assert restart["phi"] == p.trials[2]["phi"] + pk.STAGED_RESTART_DPHI
    assert np.array_equal(calls[3]["unit"], calls[2]["out"]["unit"])  # from the unjammed positions
    assert calls[3]["quench"] and calls[3]["bilateral"] is None and restart["predictor_iterations"] == 0
    assert not calls[4]["quench"] and calls[4]["bilateral"] is not None  # then the staged decompression
    assert p.converged and 1e-14 <= p.energy_per_disk <= 2e-14
    assert "unjammed" not in kinds[3:]


def test_run_ends_when_a_restart_does_not_jam(monkeypatch):
    """A restart whose compressed state is unjammed (forced here) ends the run, not converged,
    with the last jammed state before it."""
    import agf_net.packing as pk

    real_trial, real_next = pk._staged_trial, pk._next_trial
    seen = []

    next_trial = _compressing_third_trial(real_next, seen)

    def trial(unit, phi, *args, **kw):
        out = real_trial(unit, phi, *args, **kw)
        if len(seen) >= 2:
            out["kind"] = "unjammed"
        seen.append(phi)
        return out

    monkeypatch.setattr(pk, "_next_trial", next_trial)
    monkeypatch.setattr(pk, "_staged_trial", trial)
    p = jammed_packing(N, np.random.default_rng(7), method="staged", max_minimizations=12)
    assert [t["kind"] for t in p.trials][2:] == ["unjammed", "unjammed"]
    assert not p.converged and p.phi == p.trials[1]["phi"]


def test_two_level_candidate_list_equals_a_direct_tree_query():
    """_Disks filters its outer list (rc + outer) to rc at each rebuild: the same pairs, in the
    same order, as a tree query at rc -- while the outer list is reused and after it is renewed."""
    from agf_net.packing import _Disks, box_length

    rng = np.random.default_rng(3)
    diam = bidisperse_diameters(N)
    L = box_length(diam, 0.85)
    pos = rng.random((N, 2)) * L
    d = _Disks(diam, L)
    for _ in range(40):
        d.rebuild(pos)
        i, j = d._query(pos, d.rc)
        assert np.array_equal(d.i, i) and np.array_equal(d.j, j)
        pos = pos + rng.normal(0.0, 0.03, pos.shape)
    queries = d.queries - 40  # without the direct queries of this test
    assert d.rebuilds == 40 and 1 < queries < 40
