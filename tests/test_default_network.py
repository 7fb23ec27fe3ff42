"""The default network itself (N = 512, packing seed 1, the scene of ``agf-net run``) at equilibrium.

``test_newton.py`` checks "a minimum with exactly two zero modes" on a 64-disk network, where it
holds.  The default network can have more: beyond the two translations, the turning of a disk
that hangs on a single bond and small mechanisms (on the packing of the earlier sessions' machine
disk 159 and the three disks 451, 30 and 14; which ones depends on the packing, and so on the
BLAS kernels: README, Reproducibility).  The extra modes are floppy modes of the bond network,
not a numerical artefact: here they are counted independently, by the rank of the rigidity
(compatibility) matrix of the interacting pairs (Maxwell-Calladine: its null space is the set of
first-order motions that stretch no pair), and the Hessian is checked to vanish on that null
space (the floppy parts carry no tension) and to be positive on its complement.
"""
import numpy as np
import pytest
import scipy.linalg as sla

from agf_net import mechanics as mech
from agf_net.run import initial_network
from agf_net.scene import load_scene
from agf_net.solvers import relax


@pytest.fixture(scope="module")
def default_eq():
    """The relaxed default network, its build info and the dense spectrum of its Hessian."""
    net, info = initial_network(load_scene(None))  # ~9 s: the N = 512 packing of seed 1
    res = relax(net, ftol=1e-12)
    assert res.converged and res.max_force <= 1e-12
    H = mech.hessian(res.network).toarray()
    w, V = sla.eigh(H)
    return res.network, info, H, w, V


def translations(n: int) -> np.ndarray:
    """``(2N, 2)`` orthonormal rigid translations in x and y."""
    t = np.zeros((2 * n, 2))
    t[0::2, 0] = t[1::2, 1] = 1.0 / np.sqrt(n)
    return t


def rigidity_matrix(net) -> np.ndarray:
    """``(P, 2N)`` dense: row p is ``u_p . (v_j - v_i)``, the first-order stretch of pair p."""
    plist = mech.PairList(net)
    dr, r, _, on = mech._geometry(net.pos, net, plist)
    pairs, u = plist.pairs[on], dr[on] / r[on, None]
    R = np.zeros((len(pairs), 2 * net.n))
    rows = np.arange(len(pairs))
    for c in (0, 1):
        R[rows, 2 * pairs[:, 1] + c] = u[:, c]
        R[rows, 2 * pairs[:, 0] + c] = -u[:, c]
    return R


def test_default_network_equilibrium_is_a_minimum_whose_zero_modes_are_its_floppy_modes(default_eq):
    net, info, H, w, V = default_eq
    assert net.n == 512 and info["packing_converged"]
    scale = np.abs(w).max()
    assert w[0] > -1e-10 * scale, "negative eigenvalue at the default equilibrium"
    n_zero = int(np.sum(np.abs(w) < 1e-9 * scale))

    R = rigidity_matrix(net)
    _, s, vt = sla.svd(R)
    rank = int(np.sum(s > 1e-9 * s.max()))
    floppy = vt[rank:].T  # (2N, 2N - rank): motions that stretch no interacting pair
    assert n_zero == 2 * net.n - rank, (n_zero, 2 * net.n - rank)
    assert n_zero >= 2  # the translations, and the packing's mechanisms if it has any

    # the two translations are floppy, and H vanishes on the whole floppy space (no tension there)
    t = translations(net.n)
    assert np.linalg.norm(t - floppy @ (floppy.T @ t)) < 1e-8
    assert np.abs(floppy.T @ H @ floppy).max() < 1e-9 * scale
    # the zero eigenvectors of H span the same space (principal angles ~ 0)
    zero_vecs = V[:, np.abs(w) < 1e-9 * scale]
    assert sla.subspace_angles(zero_vecs, floppy).max() < 1e-6


def test_default_network_extra_zero_modes_are_local(default_eq):
    """Beyond the translations, every zero mode lives on a handful of disks with few bonds."""
    net, _, _, w, V = default_eq
    Z = V[:, np.abs(w) < 1e-9 * np.abs(w).max()]
    t = translations(net.n)
    Z = Z - t @ (t.T @ Z)  # remove the translations
    q, s, _ = sla.svd(Z, full_matrices=False)
    q = q[:, s > 1e-6]
    assert q.shape[1] == Z.shape[1] - 2
    weight = (q ** 2).sum(axis=1).reshape(-1, 2).sum(axis=1)  # per disk, over the extra modes
    degree = np.bincount(net.bonds.ravel(), minlength=net.n)
    carriers = np.flatnonzero(weight > 1e-3 * weight.max())
    assert len(carriers) <= 3 * q.shape[1]
    assert np.all(degree[carriers] <= 3), degree[carriers]


def test_end_points_not_certified_by_their_own_factorisation_are_minima(default_eq):
    """With the run loop's cheap rule (``certify_end=False``) Newton certifies the end point of
    a constriction by a factorisation there, unless its
    last factorisation stands for it (unshifted, and its local shift of dangling disks hid nothing
    the end point has); the uncertified kind is checked here by a dense eigensolve.  Which kinds
    occur depends on the packing: both in the first 40 constrictions of the packing of the
    earlier sessions' machine, only the uncertified one in all 253 of this session's (README,
    Reproducibility); the certified kind is also tested on built networks (test_newton.py)."""
    from agf_net.network import ACTIVE, constrict
    from agf_net.solvers.newton import NewtonSolver

    net = default_eq[0]
    solver = NewtonSolver(certify_start=False, certify_end=False)  # the run loop's cheap rule
    solver.minimize(net)
    checked = 0
    for i in np.flatnonzero(net.state == ACTIVE)[:40]:
        res = solver.minimize(constrict(net, [i], 0.6))
        assert res.converged
        covered = res.stats["end_covered"]
        assert ("certified" in res.stats) == (not covered)
        if not covered:
            assert res.stats["certified"]
        elif checked < 3:
            w = sla.eigvalsh(mech.hessian(res.network).toarray())
            assert w[0] > -1e-10 * w[-1]  # no negative eigenvalue beyond round-off
            checked += 1
        net = res.network
    assert checked == 3


def dense_mechanism_disks(net, H, w, V) -> list:
    """The disks that move in the zero modes of the full dense Hessian other than the two
    translations (an independent computation of ``check.mechanism_disks``: no pinning, the
    translations projected out of the zero-mode space, the same thresholds)."""
    from agf_net.check import MECHANISM_WEIGHT, ZERO_MODE

    Z = V[:, np.abs(w) < ZERO_MODE * np.median(np.abs(np.diag(H)))]
    T = translations(net.n)
    U, sv, _ = np.linalg.svd(Z - T @ (T.T @ Z), full_matrices=False)
    B = U[:, sv > 0.5]  # an orthonormal basis of the zero modes that are not translations
    weight = np.sum(B.reshape(net.n, 2, -1) ** 2, axis=(1, 2))
    return np.flatnonzero(weight > MECHANISM_WEIGHT).tolist()


def test_check_leaves_the_mechanisms_out_of_the_rigid_displacement(default_eq):
    """``check``'s mechanism disks are those of the extra zero modes (found by shift-invert
    Lanczos at this size), here against a dense eigensolve, and not only the dangling disks:
    with them moved (their bonds stretched), a state relaxes back with no displacement of the
    rest.  (On the packing of the earlier sessions' machine they were 159 and the three-disk
    mechanism 451, 30, 14, and a helper found ``max_displacement_rigid`` = 0.084 when only
    dangling disks were left out; which mechanisms a packing has depends on the packing, see
    README, Reproducibility.)"""
    from agf_net.check import check_equilibrium, mechanism_disks

    net, _, H, w, V = default_eq
    expected = dense_mechanism_disks(net, H, w, V)
    assert np.flatnonzero(mechanism_disks(net)).tolist() == expected
    if not expected:
        pytest.skip("this packing has no mechanism (test_check.py covers one on a built network)")
    plist = mech.PairList(net)
    dangling = int(np.sum(mech.partner_counts(net.pos, net, plist) == 1))
    # each mechanism disk moved by 0.05 away from the mean of its partners: its bonds stretched
    dr, _, _, on = mech._geometry(net.pos, net, plist)
    pos = net.pos.copy()
    for q in expected:
        away = np.concatenate([-dr[on & (plist.i == q)], dr[on & (plist.j == q)]]).mean(axis=0)
        pos[q] += 0.05 * away / np.linalg.norm(away)
    r = check_equilibrium(net.with_positions(pos))
    assert r["mechanism_disks"] == len(expected) and r["dangling_disks"] == dangling
    assert r["max_displacement"] > 0.01 and r["max_displacement_rigid"] < 1e-9


def test_stiff_constricted_pairs_do_not_turn_soft_modes_into_mechanisms(default_eq):
    """The zero-mode threshold scales with the median diagonal of the Hessian, not its largest:
    with ten bonded pairs constricted to 0.03 (stiffness ~1e3) the largest diagonal lifted it to
    the soft elastic modes, and 466 of the 512 disks were called mechanism disks (a reviewer's
    find); the mechanism disks are still among those of the unconstricted network."""
    from agf_net.check import mechanism_disks
    from agf_net.network import constrict

    net = default_eq[0]
    b = net.bonds[np.random.default_rng(0).choice(len(net.bonds), 10, replace=False)]
    eq = relax(constrict(net, np.unique(b.ravel()), 0.03), ftol=1e-10)
    assert eq.converged
    m = np.flatnonzero(mechanism_disks(eq.network, force=eq.max_force)).tolist()
    assert set(m) <= set(dense_mechanism_disks(net, *default_eq[2:])), m
