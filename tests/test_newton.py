"""Newton-Cholesky equilibria: convergence, zero modes, minimum, fallbacks, backends."""
import os

import numpy as np
import pytest
import scipy.linalg as sla

from agf_net import mechanics as mech
from agf_net.network import ACTIVE, Network, build_bonds, constrict
from agf_net.solvers import relax
from agf_net.solvers.linalg import HAVE_CHOLMOD
from agf_net.solvers.newton import NewtonSolver
from conftest import brute_force_mechanics


@pytest.fixture(scope="module")
def eq64(net64):
    res = relax(net64, ftol=1e-12)
    assert res.converged
    return res


def test_cholmod_is_the_path_in_ci():
    if os.environ.get("CI"):
        assert HAVE_CHOLMOD, "CI must exercise the CHOLMOD fast path"


def test_equilibrium_is_minimum_with_two_zero_modes(eq64):
    net = eq64.network
    assert eq64.max_force <= 1e-12
    H = mech.hessian(net).toarray()
    w = sla.eigh(H, eigvals_only=True)
    scale = np.abs(w).max()
    assert w[0] > -1e-10 * scale, "negative eigenvalue at the equilibrium"
    zero = np.sum(np.abs(w) < 1e-9 * scale)
    assert zero == 2, f"expected exactly two translation zero modes, found {zero}"


def test_relaxing_an_equilibrium_takes_at_most_one_iteration(eq64):
    res = relax(eq64.network, ftol=1e-12)
    assert res.converged and res.iterations <= 1


def test_quadratic_convergence_visible(eq64):
    net = eq64.network
    i = np.flatnonzero(net.state == ACTIVE)[0] if net.state is not None else 0
    res = NewtonSolver(ftol=1e-13, chord=False).minimize(constrict(net, [i], 0.9))
    h = np.array(res.history)
    assert res.converged
    # somewhere the residual drops at least quadratically: f_{k+1} <= C f_k^2 with C of order 10
    ratios = [h[k + 1] / h[k] ** 2 for k in range(len(h) - 1) if h[k] < 1e-2 and h[k + 1] > 1e-15]
    assert ratios and min(ratios) < 100.0, h


def test_constriction_changes_rest_lengths_and_is_balanced(eq64):
    net = eq64.network
    i = int(np.argmax(np.bincount(net.bonds.ravel(), minlength=net.n)))
    c = constrict(net, [i], 0.6)
    assert c.diam[i] == pytest.approx(0.6 * net.diam[i])
    E0, F0 = mech.net_energy_forces(c)
    assert mech.max_force(F0) > 0.05  # a 0.6 constriction is not a small perturbation
    # the constricted state's energy and forces, summed here pair by pair over all pairs: the
    # bonds of i have the rest length (0.6 d_i + d_j) / 2, every other pair is unchanged
    E_hand, F_hand, _ = brute_force_mechanics(c)
    assert E0 == pytest.approx(E_hand, rel=1e-12)
    np.testing.assert_allclose(F0, F_hand, atol=1e-13)
    res = relax(c)
    assert res.converged and res.max_force <= 1e-12 and res.energy < E0
    E1, F1, _ = brute_force_mechanics(res.network)
    assert res.energy == pytest.approx(E1, rel=1e-12)
    assert np.abs(F1).max() <= 2e-12  # balanced by the independent sum too
    np.testing.assert_allclose(mech.net_energy_forces(res.network)[1].sum(axis=0), 0, atol=1e-12)



@pytest.mark.skipif(not HAVE_CHOLMOD, reason="needs scikit-sparse")
def test_scipy_fallback_agrees_with_cholmod(eq64):
    net = eq64.network
    c = constrict(net, [3, 10], 0.6)
    a = NewtonSolver(backend="cholmod").minimize(c)
    b = NewtonSolver(backend="scipy").minimize(c)
    assert a.converged and b.converged
    u = a.network.pos - b.network.pos
    u -= u.mean(axis=0)
    assert np.abs(u).max() < 1e-9
    np.testing.assert_allclose(mech.particle_stress(a.network), mech.particle_stress(b.network), atol=1e-10)


def test_non_convergence_is_reported(eq64):
    c = constrict(eq64.network, [5], 0.6)
    res = NewtonSolver(ftol=1e-12, maxiter=1).minimize(c)
    assert not res.converged and "no convergence" in res.message and res.max_force > 1e-12


def test_indefinite_start_is_shifted_and_recorded(eq64):
    """A strongly compressed state (all disks grown 30%) is far from convex: shifts are used."""
    from dataclasses import replace
    grown = replace(eq64.network, diam=eq64.network.diam * 1.3)
    res = NewtonSolver(ftol=1e-10, maxiter=300).minimize(grown)
    assert res.converged
    assert len(res.stats["shifts"]) > 0
    assert all(s["shift"] > 0 for s in res.stats["shifts"])


def test_tethered_network_is_not_pinned(eq64):
    from dataclasses import replace
    net = eq64.network
    k = np.zeros(net.n); k[:5] = 0.05
    t = replace(net, tether_anchor=net.pos.copy(), tether_k=k)
    res = relax(constrict(t, [20], 0.6))
    assert res.converged and res.stats["pinned_dofs"] == []
    H = mech.hessian(res.network).toarray()
    assert sla.eigh(H, eigvals_only=True)[0] > 0  # tethers remove the zero modes


def test_importable_and_correct_without_cholmod():
    """With scikit-sparse hidden (in a fresh interpreter), agf_net imports, warns, and Newton converges."""
    import subprocess
    import sys

    code = """
import sys, warnings
sys.modules['sksparse'] = None
sys.modules['sksparse.cholmod'] = None
import numpy as np
import agf_net.solvers.linalg as linalg
assert not linalg.HAVE_CHOLMOD and linalg.default_backend() == 'scipy'
from conftest import random_network
from agf_net.solvers.newton import NewtonSolver
from agf_net.network import constrict
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter('always')
    s = NewtonSolver()
assert any('SuperLU' in str(w.message) for w in caught)
net = random_network(30, seed=4, L=(7.0, 7.0), overlap_frac=0.9)
res = s.minimize(constrict(net, [3], 0.6))
assert res.stats['backend'] == 'scipy', res.stats
assert res.converged, res.message
try:
    linalg.SPDSolver('cholmod')
    raise SystemExit('cholmod backend accepted without scikit-sparse')
except ValueError:
    pass
print('ok')
"""
    import os
    here = os.path.dirname(__file__)
    out = subprocess.run([sys.executable, "-c", code], cwd=here, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]


def constriction_sequence(net, solvers: dict, disks):
    """Constrict ``disks`` one by one (factor 0.6), each solver from its own last equilibrium.

    Returns the final networks and, per solver, the sums of its numeric ``stats`` entries.
    """
    states = {k: net for k in solvers}
    totals = {k: {} for k in solvers}
    for i in disks:
        for k, s in solvers.items():
            res = s.minimize(constrict(states[k], [int(i)], 0.6))
            assert res.converged, (k, res.message)
            states[k] = res.network
            for key, v in res.stats.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    totals[k][key] = totals[k].get(key, 0) + v
    return states, totals


def test_krylov_chord_and_plain_newton_reach_the_same_equilibrium(eq64):
    """Three independent step strategies on one constriction sequence: same minima, and the
    factorisation-preconditioned CG needs fewer factorisations than plain Newton."""
    net = eq64.network
    active = np.flatnonzero(net.state == ACTIVE)[:4] if net.state is not None else [0, 5, 9, 13]
    solvers = {"krylov": NewtonSolver(ftol=1e-12), "chord": NewtonSolver(ftol=1e-12, krylov=False),
               "plain": NewtonSolver(ftol=1e-12, chord=False)}
    states, totals = constriction_sequence(net, solvers, active)
    facs = {k: totals[k]["factorizations"] for k in solvers}
    ref = states["plain"]
    for k in ("krylov", "chord"):
        d = ref.box.minimum_image(states[k].pos - ref.pos)
        d -= d.mean(axis=0)  # translation zero modes
        assert np.abs(d).max() < 1e-8, k
        np.testing.assert_allclose(mech.particle_stress(states[k]), mech.particle_stress(ref), atol=1e-9)
    assert facs["krylov"] < facs["plain"], facs


def test_dangling_disk_needs_no_shift_escalation(eq64):
    """A disk hanging on one bond turns freely about it (an exact zero mode at equilibrium): the
    local shift of floppy_diagonal handles it without shifting the whole Hessian."""
    from agf_net.network import Network

    net = eq64.network
    top = int(np.argmax(net.pos[:, 1]))  # the free y edge: hang a disk above the top one
    new = net.pos[top] + np.array([0.29, 0.92]) * 0.5 * (net.diam[top] + 1.0)  # bond compressed to 0.965
    pos = np.vstack([net.pos, new])
    bonds = np.vstack([net.bonds, [[top, net.n]]])
    hung = Network(pos, np.append(net.diam, 1.0), bonds, net.box)
    with_local = NewtonSolver(ftol=1e-12).minimize(hung)
    without = NewtonSolver(ftol=1e-12, floppy_shift=False).minimize(hung)
    assert with_local.converged and with_local.stats["shifts"] == [], with_local.stats["shifts"]
    assert with_local.stats["unshifted_last"] is True
    assert without.stats["shifts"], "without the local shift the zero mode forces global shifts"
    d = with_local.network.pos[net.n] - with_local.network.pos[top]
    assert np.hypot(*d) == pytest.approx(0.5 * (net.diam[top] + 1.0), abs=1e-11)  # bond at rest


def test_preconditioner_refresh_keeps_the_minimum_and_saves_cg(eq64):
    """Refreshing a stale preconditioner once per constriction (NewtonSolver._stale) reaches the
    same equilibria as never refreshing it, with fewer CG iterations in total."""
    net = eq64.network
    active = [0, 5, 9, 13, 21, 30]
    solvers = {"refresh": NewtonSolver(ftol=1e-12), "never": NewtonSolver(ftol=1e-12, refresh_ratio=0.0)}
    states, totals = constriction_sequence(net, solvers, active)
    cg = {k: totals[k]["krylov_iterations"] for k in solvers}
    refreshes = totals["refresh"]["refreshes"]
    assert totals["never"]["refreshes"] == 0
    d = net.box.minimum_image(states["refresh"].pos - states["never"].pos)
    assert np.abs(d - d.mean(axis=0)).max() < 1e-8
    assert refreshes >= 1 and cg["refresh"] < cg["never"], (refreshes, cg)


def _floppy_reference(pos, net, plist):
    """floppy_diagonal computed from scratch (no cache): every interacting pair of every disk."""
    from agf_net.solvers.newton import FLOPPY_SHIFT, floppy_diagonal

    _, r, dij, on = mech._geometry(pos, net, plist)
    ii, jj = plist.i[on], plist.j[on]
    deg = np.bincount(ii, minlength=net.n) + np.bincount(jj, minlength=net.n)
    bdeg = np.bincount(net.bonds.ravel(), minlength=net.n)
    weak = (bdeg <= 1) & (deg <= 1)
    t = -(1.0 - r[on] / dij[on]) / dij[on] / r[on]  # V'(r)/r
    tmin = np.zeros(net.n)
    np.minimum.at(tmin, ii, t)
    np.minimum.at(tmin, jj, t)
    return np.repeat(np.where(weak, FLOPPY_SHIFT - 2.0 * tmin, 0.0), 2), weak


def test_floppy_diagonal_cache_matches_a_direct_computation():
    """The dangling-disk shift is cached per contact set: a cache hit at moved positions and a
    new contact that turns the dangling disk into a supported one give the direct result."""
    from agf_net.box import Box
    from agf_net.network import Network
    from agf_net.solvers.newton import floppy_diagonal

    # a bonded triangle, a disk hanging on one bond (compressed), two disks with no partner
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.87], [0.5, 1.8], [0.5, -1.05], [2.05, 0.0]])
    bonds = np.array([[0, 1], [1, 2], [0, 2], [2, 3]])
    net = Network(pos, np.ones(6), bonds, Box([8.0, 8.0], (True, False)))
    plist = mech.PairList(net, skin=1.0)  # no rebuild below: the cache of one list is tested
    ref, weak = _floppy_reference(pos, net, plist)
    assert weak[[3, 4, 5]].all() and not weak[:3].any()
    np.testing.assert_array_equal(floppy_diagonal(pos, net, plist), ref)
    moved = pos + np.array([[0, 0], [0, 0], [0, 0], [0.01, -0.03], [0, 0], [0, 0]])
    np.testing.assert_array_equal(floppy_diagonal(moved, net, plist), _floppy_reference(moved, net, plist)[0])
    touch = moved.copy()
    touch[5] = [1.9, 0.0]  # disk 5 now overlaps disk 1: one non-bonded contact
    ref2, weak2 = _floppy_reference(touch, net, plist)
    assert weak2[5] and ref2[10] > ref[10]  # still dangling (one partner), now with a compressed contact
    np.testing.assert_array_equal(floppy_diagonal(touch, net, plist), ref2)
    touch = touch.copy()  # a new array: geometry is cached per position array
    touch[4] = [0.5, -0.8]  # disk 4 overlaps 0 and 1: two partners, no longer dangling
    ref3, weak3 = _floppy_reference(touch, net, plist)
    assert not weak3[4] and weak3[5]
    np.testing.assert_array_equal(floppy_diagonal(touch, net, plist), ref3)
    assert not plist.update(touch) and plist.epoch == 0


@pytest.mark.parametrize("method", ["newton", "fire", "md", "lbfgs", "linear"])
def test_a_stationary_saddle_start_is_not_converged(method):
    """A compressed periodic ring of four disks is stationary by symmetry but a saddle (its
    bonds buckle).  Started there, every method must say so -- through relax() and through its
    solver object alike -- instead of "already at equilibrium"."""
    from agf_net import Box, Network, build_bonds, make_solver, relax

    box = Box([3.6, 10.0])
    pos = np.c_[np.arange(4) * 0.9 + 0.45, np.full(4, 5.0)]
    net = Network(pos, np.ones(4), build_bonds(pos, np.ones(4), box), box)
    H = mech.hessian(net).toarray()
    assert np.linalg.eigvalsh(H)[0] < -0.1  # a saddle, by the Hessian
    for res in (relax(net, method, ftol=1e-10), make_solver(method, ftol=1e-10).minimize(net)):
        assert res.iterations == 0 and not res.converged
        assert "saddle" in res.message and np.array_equal(res.network.pos, net.pos)
    # an actual minimum started at is still "already at equilibrium", with no iteration
    ok = relax(relax(net.with_positions(pos + [[0.0, 0.02], [0, -0.03], [0, 0.01], [0, 0]])).network, method,
               ftol=1e-10)
    assert ok.converged and ok.iterations == 0 and ok.message == "already at equilibrium"


def test_a_saddle_reached_through_new_contacts_is_not_a_converged_minimum(tmp_path):
    """Contacts that close after the last factorisation can make the end point a saddle that
    CG never sees (the steps follow an x-only gradient): here the disks close into a compressed
    straight ring.  The factorisation at the start was unshifted -- the dangling disks' local shift
    hid their compressed bonds' negative curvature -- and this used to be reported as converged."""
    from agf_net import Box, Network, make_solver
    from agf_net.cli import main
    from agf_net.io import save_network

    pos = [[1.0, 2.0], [1.5, 2.0], [2.9, 2.0], [3.4, 2.0]]  # two compressed dimers
    net = Network(np.array(pos), np.ones(4), np.array([[0, 1], [2, 3]]), Box([3.75, 10.0]))
    solver = make_solver("newton")
    res = solver.minimize(net)
    assert res.iterations > 0 and res.stats["unshifted_last"] and not res.stats["end_covered"]
    assert not res.converged and "not a minimum" in res.message
    assert np.linalg.eigvalsh(mech.hessian(res.network).toarray())[0] < -0.1  # a saddle indeed
    assert not relax(net).converged
    save_network(net, tmp_path / "in.npz")
    assert main(["relax", str(tmp_path / "in.npz"), "--out", str(tmp_path / "out.npz")]) == 3
    assert not (tmp_path / "out.npz").exists()



def test_a_reused_solver_takes_a_network_of_another_size():
    """The pinned disk is chosen per pair list; a new network (a new list, epoch 0 again) must not
    inherit the last network's pin (disk 5 of six pinned, then dofs 10, 11 of three disks)."""
    from agf_net import Box, Network, make_solver

    s = make_solver("newton")
    pos = np.array([[3.9, 5], [6, 5], [5, 4], [5, 6.0], [8, 8], [5, 5]])
    a = s.minimize(Network(pos, np.ones(6), [[0, 5], [1, 5], [2, 5], [3, 5]], Box([10, 10])))
    assert a.converged and a.stats["pinned_dofs"] == [10, 11]
    b = s.minimize(Network([[1, 1], [1.8, 1], [2.5, 1.3]], np.ones(3), np.zeros((0, 2), int), Box([10, 10])))
    assert b.converged and max(b.stats["pinned_dofs"]) < 6
    ref = make_solver("newton").minimize(Network([[1, 1], [1.8, 1], [2.5, 1.3]], np.ones(3),
                                                 np.zeros((0, 2), int), Box([10, 10])))
    assert b.stats["pinned_dofs"] == ref.stats["pinned_dofs"] and np.array_equal(b.network.pos, ref.network.pos)


@pytest.mark.parametrize("options", [{}, {"krylov": False}, {"krylov": False, "chord": False}])
def test_every_newton_variant_certifies_its_end_point(options):
    """Three overlapping disks on a line in a small periodic box: without negative-curvature
    steps the end point is a saddle (two eigenvalues of -1.09).  The chord path
    (``krylov=False``) used to skip the certificate and report it converged.  With them (the
    default) Newton leaves the line and ends where no disks overlap (energy 0), a minimum."""
    from agf_net import Box, Network

    net = Network(np.array([[0.5, 1.1], [1.2, 1.1], [1.9, 1.1]]), np.ones(3), np.zeros((0, 2), int),
                  Box([2.2, 2.2]))
    res = relax(net, negative_curvature=False, **options)
    assert not res.converged and "not a minimum" in res.message
    assert np.linalg.eigvalsh(mech.hessian(res.network).toarray())[0] < -1.0
    if HAVE_CHOLMOD:
        escaped = relax(net, **options)
        assert escaped.converged and escaped.energy == 0.0 and escaped.stats["negative_curvature_steps"] >= 1


def test_which_covered_dangling_disks_need_a_certificate():
    """The local shift of a dangling disk covers a compressed bond's negative curvature.  That
    hides nothing the end point has if the disk still dangles there (its bond is then unloaded);
    it does if the disk has gained a partner since.  Disks that start to dangle are no concern
    (their curvature was factorised unshifted)."""
    from agf_net import Box, Network
    from agf_net.solvers.newton import FLOPPY_SHIFT, floppy_diagonal

    pos = np.array([[1.0, 2.0], [1.95, 2.0], [2.9, 2.0], [6.0, 2.0]])  # chain 0-1-2, disk 3 alone
    net = Network(pos, np.ones(4), np.array([[0, 1], [1, 2]]), Box([8.0, 10.0]))
    s = NewtonSolver()
    plist = mech.PairList(net)
    end = floppy_diagonal(pos, net, plist)
    assert np.flatnonzero(end > 0).tolist() == [0, 1, 4, 5, 6, 7]  # dangling at the end: 0, 2, 3
    for factored, ok in [
        (None, True),  # no local shift at the last factorisation
        (np.repeat([FLOPPY_SHIFT, 0, 0, FLOPPY_SHIFT], 2), True),  # shifts that cover no compression
        (np.repeat([0.1, 0, 0.1, 0], 2), True),  # covered compressions of disks that still dangle
        (np.repeat([0, 0.1, 0, 0], 2), False),  # disk 1 dangled compressed, has two partners now
    ]:
        s._factored_floppy = factored
        assert s._floppy_hid_nothing(pos, net, plist) is ok


def test_a_mirror_symmetric_start_needs_the_default_end_point_certificate():
    """Four disks mirror-symmetric about y = 5, all six pairs bonded: the start is positive
    definite, and Newton's steps keep the symmetry while the bond tensions turn compressive; the
    end point is a saddle along an antisymmetric mode that no CG iterate contains (found by a
    helper trying to break the cheap rule).  The default certifies every end point and says so;
    the run loop's cheap rule (``certify_end=False``) takes its last factorisation, from the
    start, to stand for this end point -- its documented blind spot."""
    from agf_net import Box, Network, make_solver

    pos = np.array([[0, 5], [1.865, 4.469], [1.042, 5], [1.865, 5.531]], float)
    bonds = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
    net = Network(pos, np.ones(4), bonds, Box([2.662, 10.0], [True, False]))
    assert np.linalg.eigvalsh(mech.hessian(net).toarray())[2] > 0.02  # a stable start
    res = relax(net)
    assert not res.converged and "not a minimum" in res.message
    assert np.linalg.eigvalsh(mech.hessian(res.network).toarray())[0] < -0.05
    cheap = make_solver("newton", certify_end=False).minimize(net)
    assert cheap.stats["end_covered"] and cheap.stats["unshifted_last"]


def _nearly_collinear_network(case):
    """Random networks of a geometry fuzz (disks on a line, 1e-6 noise across it) on which
    Newton crept through its 100 iterations before the seventeenth session: nearly coincident
    disks (pairs overlapping by more than half) and compressed chains that must buckle."""
    from agf_net import Box, Network

    if case == "coincident":  # 9 disks; disks 1 and 2 are 0.0064 apart, 7 and 8 0.15
        pos = [[0.172430626967059, 1.9999993182253564], [1.6699270863318505, 2.0000009735815887],
               [1.6763136653847615, 1.9999990445614224], [2.5017078564804627, 2.0000003339905708],
               [2.7655856101164003, 1.9999999618698159], [4.176793736485711, 2.000001643576839],
               [6.512967008728055, 2.0000001394085816], [7.116188409153837, 1.9999981228756794],
               [7.269763371738488, 1.999999577337311]]
        diam = [1.1, 1.1, 1.1, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
        bonds = [[1, 2], [1, 3], [2, 3], [3, 4], [6, 7], [6, 8], [7, 8]]
        box = Box([8.752576667181096, 10.0], [True, False])
    else:  # 7 disks, periodic x
        pos = [[0.5925035055152056, 2.000000423880573], [0.7601174566141435, 2.0000003101678083],
               [1.5492163066384756, 1.9999996398999544], [4.60282598018284, 1.9999974301085632],
               [5.247439351357479, 1.999999964878665], [5.3173903319096585, 2.000000476835956],
               [6.567838198726573, 2.000000526167845]]
        diam = [1.0, 1.0, 1.0, 1.0, 1.1, 1.0, 1.1]
        bonds = [[0, 1], [0, 2], [1, 2], [3, 4], [3, 5], [4, 5]]
        box = Box([8.347979608164119, 10.0], [True, False])
    return Network(np.array(pos), np.array(diam), np.array(bonds), box)


@pytest.mark.skipif(not HAVE_CHOLMOD, reason="the negative-curvature direction comes from CHOLMOD's LDL^T")
@pytest.mark.parametrize("case", ["coincident", "chains"])
def test_strongly_indefinite_starts_converge_to_a_minimum(case):
    """Negative-curvature steps: a certified minimum (independently: brute-force forces and a
    finite-difference Hessian), where the shift ladder alone (``negative_curvature=False``)
    crept: to the iteration cap ("coincident") or through 77 iterations and 144
    factorisations ("chains")."""
    net = _nearly_collinear_network(case)
    res = NewtonSolver(ftol=1e-12).minimize(net)
    assert res.converged and res.stats["certified"], res.message
    assert res.stats["negative_curvature_steps"] >= 1
    end = res.network
    assert np.abs(brute_force_mechanics(end)[1]).max() <= 1.01e-12
    # the Hessian by central differences of the brute-force forces (error ~1e-9): no negative
    # eigenvalue (the starts' Hessians have -0.2 to -280)
    h, x = 1e-6, end.pos.ravel()
    cols = []
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = h
        fp = brute_force_mechanics(end.with_positions((x + e).reshape(-1, 2)))[1].ravel()
        fm = brute_force_mechanics(end.with_positions((x - e).reshape(-1, 2)))[1].ravel()
        cols.append(-(fp - fm) / (2 * h))
    hess = np.array(cols)
    assert np.linalg.eigvalsh(0.5 * (hess + hess.T))[0] > -1e-6
    old = NewtonSolver(ftol=1e-12, negative_curvature=False).minimize(net)
    assert old.stats["negative_curvature_steps"] == 0
    assert (not old.converged and "no convergence in 100" in old.message) or old.iterations > 60
    assert res.iterations < old.iterations


@pytest.mark.skipif(not HAVE_CHOLMOD, reason="CHOLMOD's simplicial LDL^T")
def test_negative_curvature_direction_of_a_failed_factorisation():
    """x = P^T L^-T e_k of the most negative pivot d_k has x^T A x = d_k < 0; there is none
    after a successful factorisation.  The same from SciPy's SuperLU (diagonal pivots in a
    symmetric order), which until the eighteenth session gave none: Newton without CHOLMOD then
    stayed on collinear saddles that CHOLMOD leaves (a helper's find)."""
    import scipy.sparse as sp
    from agf_net.solvers.linalg import NotPositiveDefinite, SPDSolver

    rng = np.random.default_rng(3)
    m = rng.normal(size=(12, 12))
    full = m + m.T  # indefinite
    A = sp.csc_matrix(np.tril(full))
    s = SPDSolver("cholmod")
    with pytest.raises(NotPositiveDefinite):
        s.factorize(A, key=1)
    x = s.negative_curvature()
    assert x is not None and x @ full @ x < 0
    assert x @ full @ x == pytest.approx(s.last_min_pivot, rel=1e-10)
    s.factorize(sp.csc_matrix(np.tril(full + 20 * np.eye(12))), key=1)
    assert s.negative_curvature() is None
    sc = SPDSolver("scipy")
    for k in range(5):
        m = rng.normal(size=(12, 12))
        full = m + m.T
        with pytest.raises(NotPositiveDefinite):
            sc.factorize(sp.csc_matrix(full), key=1)
        x = sc.negative_curvature()
        assert sc.last_min_pivot < 0 and x @ full @ x == pytest.approx(sc.last_min_pivot, rel=1e-10)
        assert np.linalg.eigvalsh(full)[0] <= (x @ full @ x) / (x @ x) < 0  # a Rayleigh quotient
    sc.factorize(sp.csc_matrix(full + 40 * np.eye(12)), key=1)
    assert sc.negative_curvature() is None and sc.last_min_pivot is None


def test_scipy_backend_leaves_a_collinear_saddle_as_cholmod_does():
    """Four collinear disks whose bonds are compressed (a helper's network): Newton without
    CHOLMOD ended at the straight saddle (exit 3) until SuperLU's pivots gave the shift guess
    and the negative-curvature direction; now both backends reach a zero-energy minimum."""
    from agf_net import Box, Network

    pos = [[1.4553508336712568, 1.0], [3.6561459929317968, 1.0], [1.0826104772279486, 1.0],
           [0.5599940192683514, 1.0]]
    net = Network(pos, [1.0, 1.0, 1.0, 0.6], [[0, 2], [0, 3], [2, 3]], Box([4.313777621388554] * 2, [False, False]))
    for backend in ("cholmod", "scipy") if HAVE_CHOLMOD else ("scipy",):
        res = NewtonSolver(ftol=1e-12, backend=backend).minimize(net)
        assert res.converged and res.energy < 1e-25, (backend, res.message)
        assert res.stats["negative_curvature_steps"] >= 1
    off = NewtonSolver(ftol=1e-12, backend="scipy", negative_curvature=False).minimize(net)
    assert not off.converged and "saddle" in off.message


def test_a_pair_list_that_empties_during_the_minimisation():
    """Two overlapping disks, no bonds, one tethered 2.5 away (found by a helper): the tether
    pulls it beyond the list's skin, the candidate list becomes empty, and the Hessian's
    assembly used to fail with an IndexError; now an equilibrium at the tether's anchor."""
    from agf_net import Box, Network

    net = Network([[1.0, 2.0], [1.5, 2.0]], [1.0, 1.0], np.zeros((0, 2), int), Box([10.0, 10.0], [True, False]),
                  tether_anchor=[[1.0, 2.0], [4.0, 2.0]], tether_k=[0.0, 0.5])
    for options in ({}, {"negative_curvature": False}):
        res = relax(net, ftol=1e-12, **options)
        assert res.converged and res.energy == pytest.approx(0.0, abs=1e-24)
        assert np.linalg.norm(res.network.pos[1] - [4.0, 2.0]) < 1e-11


def test_a_failure_at_the_forces_round_off_says_so(eq64):
    """An ftol below what double precision resolves (a helper met it at constriction factors
    0.01-0.03, bond stiffness up to 1e4): the message says the failure is at the round-off of the
    forces, with its size; a failure far above it does not."""
    eq64 = eq64.network
    res = NewtonSolver(ftol=1e-17, maxiter=20).minimize(eq64)
    assert not res.converged and "round-off of the forces" in res.message
    floor = res.stats["force_roundoff"]
    assert 1e-17 < floor < 1e-13 and res.max_force <= 10 * floor
    # the ftol it suggests is one that the state reached meets
    suggested = float(res.message.split("ftol >= ")[1].split()[0])
    assert suggested >= res.max_force and NewtonSolver(ftol=suggested).minimize(res.network).converged
    far = eq64.with_positions(eq64.pos + np.random.default_rng(1).normal(0, 0.2, eq64.pos.shape))
    res = NewtonSolver(ftol=1e-12, maxiter=2).minimize(far)
    assert not res.converged and "round-off" not in res.message and res.max_force > 1e-6


def test_force_roundoff_grows_with_stiffness_and_distance_from_the_origin():
    from agf_net import Box, Network

    values = {}
    for d, x0 in ((1.0, 1.0), (1.0, 1000.0), (0.01, 1000.0)):
        net = Network([[x0, 5.0], [x0 + 1.05 * d, 5.0]], [d, d], [[0, 1]], Box([1e4, 10.0], [True, False]))
        values[(d, x0)] = mech.force_roundoff(net)
    assert values[(1.0, 1.0)] < values[(1.0, 1000.0)] < values[(0.01, 1000.0)]
    assert values[(0.01, 1000.0)] == pytest.approx(np.spacing(1000.0) / 0.01 ** 2, rel=3)


def _tiled(net, k):
    """``net``'s disks repeated k x k in a k-times larger box (periodic x, free y), bonds rebuilt."""
    from agf_net.box import Box
    from agf_net.network import Network, build_bonds

    L = net.box.lengths
    shifts = np.array([(a, b) for a in range(k) for b in range(k)], dtype=float) * L
    pos = (net.pos[None, :, :] + shifts[:, None, :]).reshape(-1, 2)
    diam = np.tile(net.diam, k * k)
    box = Box(k * L, (True, False))
    return Network(pos, diam, build_bonds(pos, diam, box), box)


@pytest.mark.parametrize("k, margin", [(1, 0.3), (4, 0.1)])
def test_hessian_pattern_pads_near_pairs_by_the_margin_of_the_size(net64, k, margin):
    """The pattern holds the non-bonded pairs within the size's contact margin, no farther ones:
    0.3 below 1000 disks, 0.1 from 1000 on (the 4 x 4 tiling has 1024): about even at 1000
    disks, and beyond it the padding's fill costs more than the new patterns it saves
    (``validation/bench_margin.csv``)."""
    from agf_net.network import pairs_within

    c = constrict(_tiled(net64, k), [0], 0.6)
    s = NewtonSolver()
    assert s.margin_for(c.n) == margin
    assert NewtonSolver(contact_margin=0.2).margin_for(c.n) == 0.2
    assert (s.margin_for(999), s.margin_for(1000)) == (0.3, 0.1)
    plist = s._pair_list(c)
    s._hessian(c.pos, c, plist, s._fixed_dofs(c, c.pos, plist))  # the pattern at these positions
    pairs = pairs_within(c.pos, c.box, 2.0)
    bonded = set(map(tuple, c.bonds))
    nb = np.array([p for p in map(tuple, pairs) if p not in bonded])
    dr = c.box.minimum_image(c.pos[nb[:, 1]] - c.pos[nb[:, 0]])
    gap = np.hypot(dr[:, 0], dr[:, 1]) - 0.5 * (c.diam[nb[:, 0]] + c.diam[nb[:, 1]])
    padded = np.isin(nb[:, 0] * c.n + nb[:, 1], s._extra_keys)
    assert np.array_equal(padded, gap < margin)  # exactly the non-bonded pairs within the margin
    assert np.any((gap > 0.1) & (gap < 0.3))  # pairs that only the 0.3 margin takes


# From a mutation audit (twenty-first session): each test kills a mutant that survived the suite.
def test_certificate_rejects_a_saddle_whose_curvature_exceeds_the_residual_slack():
    """A compressed four-disk ring through the x edge, one disk moved by 1e-3 along the ring:
    max|F| = f ~ 1e-3, lowest Hessian eigenvalue ~ -0.2, far below -CURVATURE_PER_FORCE * f.
    certify() must reject it (a slack growing faster with f would hide genuine saddles of
    approximate end points, e.g. FIRE or MD ones certified through Equilibrator._certified)."""
    from agf_net import Box as B
    from agf_net.solvers.newton import CURVATURE_PER_FORCE, NewtonSolver
    from agf_net.solvers.result import MinimizeResult
    box = B([3.6, 10.0])
    pos = np.c_[np.arange(4) * 0.9 + 0.45, np.full(4, 5.0)]
    pos[1, 0] += 1e-3
    net = Network(pos, np.ones(4), build_bonds(pos, np.ones(4), box), box)
    E, F = mech.net_energy_forces(net)
    f = mech.max_force(F)
    lam = np.linalg.eigvalsh(mech.hessian(net).toarray())[0]
    assert 0 < f < 1e-2 and lam < -20 * CURVATURE_PER_FORCE * f
    res = MinimizeResult(net, float(E), float(f), 1, True, "converged", [f], "newton", {})
    assert not NewtonSolver(ftol=1e-12).certify(res)
    assert res.stats["certified"] is False
