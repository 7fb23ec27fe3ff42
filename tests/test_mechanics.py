"""Energy, forces, Hessian and stress checked by independent computations."""
from dataclasses import replace

import numpy as np
import pytest

from agf_net import mechanics as mech
from agf_net.box import Box
from agf_net.network import Network, build_bonds

from conftest import random_network


def fd_forces(net, plist, h=1e-6):
    pos = net.pos.copy()
    F = np.zeros_like(pos)
    for i in range(net.n):
        for a in range(2):
            p1 = pos.copy(); p1[i, a] += h
            p2 = pos.copy(); p2[i, a] -= h
            F[i, a] = -(mech.energy(p1, net, plist) - mech.energy(p2, net, plist)) / (2 * h)
    return F


def fd_hessian(net, plist, h=1e-6):
    """``-dF/dx`` by central differences of the forces, ``(2N, 2N)`` dense."""
    num = np.zeros((2 * net.n, 2 * net.n))
    for k in range(2 * net.n):
        p1 = net.pos.copy().ravel(); p1[k] += h
        p2 = net.pos.copy().ravel(); p2[k] -= h
        _, F1 = mech.energy_forces(p1.reshape(-1, 2), net, plist)
        _, F2 = mech.energy_forces(p2.reshape(-1, 2), net, plist)
        num[:, k] = -(F1.ravel() - F2.ravel()) / (2 * h)
    return num


@pytest.mark.parametrize("periodic", [(True, False), (True, True)])
def test_forces_match_finite_differences(periodic):
    net = random_network(14, seed=3, periodic=periodic)
    plist = mech.PairList(net)
    # the configuration must contain both overlapping non-bonded pairs and pairs across the x edge
    dr = net.pos[plist.j] - net.pos[plist.i]
    assert np.any(np.abs(dr[:, 0]) > 3.0), "no pair across the periodic boundary"
    _, r, dij, on = mech._geometry(net.pos, net, plist)
    assert np.any(on & ~plist.bonded), "no overlapping non-bonded pair"
    _, F = mech.energy_forces(net.pos, net, plist)
    np.testing.assert_allclose(F, fd_forces(net, plist), atol=1e-8)


def test_hessian_matches_finite_differences_of_forces():
    net = random_network(14, seed=5)
    plist = mech.PairList(net)
    H = mech.hessian(net, plist=plist).toarray()
    num = fd_hessian(net, plist)
    np.testing.assert_allclose(H, H.T, atol=1e-14)
    np.testing.assert_allclose(H, num, atol=1e-6)


def test_newton_third_law_and_translation_invariance():
    net = random_network(20, seed=11, periodic=(True, True))
    plist = mech.PairList(net)
    E, F = mech.energy_forces(net.pos, net, plist)
    np.testing.assert_allclose(F.sum(axis=0), 0.0, atol=1e-13)
    shifted = net.pos + np.array([0.37, -1.9])
    E2, F2 = mech.energy_forces(shifted, net, mech.PairList(net.with_positions(shifted)))
    assert E2 == pytest.approx(E, rel=1e-12)
    np.testing.assert_allclose(F2, F, atol=1e-12)
    # the Hessian annihilates rigid translations
    H = mech.hessian(net, plist=plist)
    for t in (np.tile([1.0, 0.0], net.n), np.tile([0.0, 1.0], net.n)):
        np.testing.assert_allclose(H @ t, 0.0, atol=1e-12)


def test_stress_two_disks_by_hand():
    box = Box([10.0, 10.0], [True, False])
    net = Network(np.array([[1.0, 1.0], [2.2, 1.0]]), np.array([1.0, 1.0]), np.array([[0, 1]]), box)
    np.testing.assert_allclose(mech.particle_stress(net), [0.2, 0.2])
    E, F = mech.net_energy_forces(net)
    assert E == pytest.approx(0.5 * 0.2**2)
    # stretched bond pulls the disks together with |F| = eps/d * (r/d - 1)
    np.testing.assert_allclose(F, [[0.2, 0.0], [-0.2, 0.0]], atol=1e-15)
    # non-bonded overlapping pair: compressive, only while r < d
    net2 = Network(np.array([[1.0, 1.0], [1.8, 1.0]]), np.array([1.0, 1.0]), np.zeros((0, 2), int), box)
    np.testing.assert_allclose(mech.particle_stress(net2), [-0.2, -0.2])
    net3 = Network(np.array([[1.0, 1.0], [2.2, 1.0]]), np.array([1.0, 1.0]), np.zeros((0, 2), int), box)
    np.testing.assert_allclose(mech.particle_stress(net3), [0.0, 0.0])
    assert mech.net_energy_forces(net3)[0] == 0.0



@pytest.mark.parametrize("gap", [1e-9, 0.05, 0.1])
def test_non_bonded_pair_in_bond_range_is_inert(gap):
    """A non-bonded pair with d_ij < r <= 1.1 d_ij (within the bond range, a candidate of the pair
    list) has exactly no energy, force, stiffness or stress; at r = (1 - gap) d_ij it repels with
    the bond law.  d_ij = 1.05 for a 1.0-1.1 pair."""
    box = Box([10.0, 10.0], [True, False])
    diam = np.array([1.0, 1.1])
    for r, inert in ((1.05 * (1 + gap), True), (1.05 * (1 - gap), False)):
        net = Network(np.array([[1.0, 1.0], [1.0 + r, 1.0]]), diam, np.zeros((0, 2), int), box)
        plist = mech.PairList(net)
        assert len(plist.pairs) == 1  # the pair is a candidate, so the mask is what is tested
        E, F = mech.energy_forces(net.pos, net, plist)
        H = mech.hessian(net, plist=plist).toarray()
        sigma = mech.particle_stress(net)
        if inert:
            assert E == 0.0 and not F.any() and not H.any() and not sigma.any()
        else:
            strain = r / 1.05 - 1.0  # -gap
            assert E == pytest.approx(0.5 * strain**2, rel=1e-9)
            np.testing.assert_allclose(F, [[strain / 1.05, 0.0], [-strain / 1.05, 0.0]], rtol=1e-9)
            np.testing.assert_allclose(sigma, [strain, strain], rtol=1e-9)

def test_stress_triangle_by_hand():
    # equilateral triangle of side 1.1 with unit disks, all bonded: each disk has 2 bonds at strain 0.1
    box = Box([20.0, 20.0], [True, False])
    s = 1.1
    pos = np.array([[5.0, 5.0], [5.0 + s, 5.0], [5.0 + s / 2, 5.0 + s * np.sqrt(3) / 2]])
    net = Network(pos, np.ones(3), np.array([[0, 1], [0, 2], [1, 2]]), box)
    np.testing.assert_allclose(mech.particle_stress(net), [0.2, 0.2, 0.2])
    # mixed sizes: d_ij = 1.05 for a 1.0-1.1 pair
    net2 = Network(pos, np.array([1.0, 1.1, 1.0]), np.array([[0, 1], [0, 2], [1, 2]]), box)
    e01 = s / 1.05 - 1
    e02 = s / 1.0 - 1
    e12 = s / 1.05 - 1
    np.testing.assert_allclose(mech.particle_stress(net2), [e01 + e02, e01 + e12, e02 + e12])


def test_stress_chain_through_periodic_boundary():
    # three disks in a row across x = 0 of a box of length 3.3: a closed ring of three bonds
    L = 3.3
    box = Box([L, 10.0], [True, False])
    pos = np.array([[0.2, 5.0], [1.3, 5.0], [L - 0.9, 5.0]])  # spacings 1.1, 1.1, 1.1 through the edge
    net = Network(pos, np.ones(3), np.array([[0, 1], [1, 2], [0, 2]]), box)
    np.testing.assert_allclose(mech.particle_stress(net), [0.2, 0.2, 0.2], atol=1e-12)
    images = net.bond_images()
    assert images[2, 0] == -1 and images[0, 0] == 0  # bond 0-2 goes through the edge
    # the ring is in equilibrium by symmetry
    _, F = mech.net_energy_forces(net)
    np.testing.assert_allclose(F, 0.0, atol=1e-14)


def test_no_bond_through_free_boundary():
    box = Box([10.0, 10.0], [True, False])
    pos = np.array([[5.0, 0.2], [5.0, 9.8], [0.1, 5.0], [9.9, 5.0]])
    bonds = build_bonds(pos, np.ones(4), box)
    assert bonds.tolist() == [[2, 3]]
    bonds_xy = build_bonds(pos, np.ones(4), Box([10.0, 10.0], [True, True]))
    assert bonds_xy.tolist() == [[0, 1], [2, 3]]


def test_tether_energy_forces_hessian():
    net = random_network(10, seed=2)
    rng = np.random.default_rng(0)
    from dataclasses import replace
    k = np.where(rng.random(net.n) < 0.5, 0.3, 0.0)
    net = replace(net, tether_anchor=net.pos + rng.normal(0, 0.2, (net.n, 2)), tether_k=k)
    plist = mech.PairList(net)
    _, F = mech.energy_forces(net.pos, net, plist)
    np.testing.assert_allclose(F, fd_forces(net, plist), atol=1e-8)
    H = mech.hessian(net, plist=plist).toarray()
    # tethers break translation invariance: the Hessian is no longer singular along translations
    assert np.linalg.norm(H @ np.tile([1.0, 0.0], net.n)) > 0.1
    # tethers are not part of sigma(i)
    free = replace(net, tether_anchor=None, tether_k=None)
    np.testing.assert_allclose(mech.particle_stress(net), mech.particle_stress(free))


def test_scatter_forces_bit_identical_to_bincount():
    """The sparse scatter of pair forces sums in the order of the bincount formulation."""
    net = random_network(40, seed=3, periodic=(True, False), L=(9.0, 9.0))
    plist = mech.PairList(net)
    dr, r, dij, on = mech._geometry(net.pos, net, plist)
    f = np.where(on, -(1.0 - r / dij) / dij / r, 0.0)
    fx, fy = f * dr[:, 0], f * dr[:, 1]
    ref = np.stack([np.bincount(plist.ends, np.concatenate([fx, -fx]), minlength=net.n),
                    np.bincount(plist.ends, np.concatenate([fy, -fy]), minlength=net.n)], axis=1)
    _, F = mech.energy_forces(net.pos, net, plist)
    assert np.array_equal(F, ref)


def test_pattern_assembler_bit_identical_to_pattern_assembly():
    """PatternAssembler (one sparse product from the list's blocks) == HessianPattern.assemble
    (blocks gathered into pattern order), including pattern pairs absent from the list,
    pinned dofs and an extra diagonal."""
    net = random_network(40, seed=4, periodic=(True, False), L=(9.0, 9.0))
    plist = mech.PairList(net, skin=0.3)
    n, nb = net.n, net.n_bonds
    _, r, dij, on = mech._geometry(net.pos, net, plist)
    nonb = np.flatnonzero(~plist.bonded & (r < dij + 0.2))
    extra_keys = np.union1d(plist.i[nonb] * n + plist.j[nonb], [0 * n + n - 1])  # one pair not in the list
    ei, ej = np.divmod(extra_keys, n)
    pat = mech.HessianPattern(np.concatenate([plist.i[:nb], ei]), np.concatenate([plist.j[:nb], ej]),
                              n, fixed=(4, 5), lower=True)
    K = mech.pair_stiffness(net.pos, net, plist)
    Kp = np.zeros((pat.n_pairs, 2, 2))
    Kp[:nb] = K[:nb]
    keys = plist.i * n + plist.j
    for q, key in enumerate(extra_keys):
        hit = np.flatnonzero(keys == key)
        if len(hit):
            Kp[nb + q] = K[hit[0]]
    extra = np.random.default_rng(0).random(2 * n)
    ref = pat.assemble(Kp, extra).copy()
    keys_pat = np.concatenate([net.bonds[:, 0] * n + net.bonds[:, 1], extra_keys])
    asm = mech.PatternAssembler(pat, keys_pat, plist)
    got = asm.assemble(K, extra)
    assert np.array_equal(got.indptr, ref.indptr) and np.array_equal(got.indices, ref.indices)
    assert np.array_equal(got.data, ref.data)
    # covers: bonds and the pattern's non-bonded pairs present in the list, nothing else
    assert asm.covers[:nb].all() and asm.covers.sum() == nb + np.isin(keys[nb:], extra_keys).sum()


def _reference_pattern_matrix(i, j, n, fixed, lower, K, extra):
    """The pattern's matrix and structure by a plain loop: dense ``(2N, 2N)`` with each pair's
    off-diagonal block(s) ``-K_p`` and the diagonal blocks summed over the disk's pairs in pair
    order (the order the pattern sums in, so the values are bit-identical), plus ``extra`` on
    the diagonal; pinned dofs removed, only the lower triangle when ``lower``."""
    H = np.zeros((2 * n, 2 * n))
    S = np.zeros((2 * n, 2 * n), dtype=bool)  # structure: diagonal entries, full blocks of paired disks
    D = np.zeros((n, 2, 2))
    for p, (a, b) in enumerate(zip(i, j)):
        for r, c in ((a, b), (b, a)):
            H[2 * r:2 * r + 2, 2 * c:2 * c + 2] = -K[p]
            S[2 * r:2 * r + 2, 2 * c:2 * c + 2] = True
            S[2 * r:2 * r + 2, 2 * r:2 * r + 2] = True
        D[a] += K[p]
        D[b] += K[p]
    D[:, [0, 1], [0, 1]] += extra.reshape(-1, 2)
    for q in range(n):
        H[2 * q:2 * q + 2, 2 * q:2 * q + 2] = D[q]
    S[np.arange(2 * n), np.arange(2 * n)] = True
    keep = np.ones(2 * n, dtype=bool)
    keep[list(fixed)] = False
    H, S = H[np.ix_(keep, keep)], S[np.ix_(keep, keep)]
    if lower:
        H, S = np.tril(H), np.tril(S)
    return H, S


@pytest.mark.parametrize("lower", [True, False])
def test_hessian_pattern_matches_a_plain_construction(lower):
    """HessianPattern's structure, incidence and assembly (and PatternAssembler's) against the
    straightforward constructions, on random pair sets (unsorted, either orientation, disks
    without pairs, pinned dofs, no pairs at all)."""
    from types import SimpleNamespace

    import scipy.sparse as sp

    rng = np.random.default_rng(11)
    for _ in range(40):
        n = int(rng.integers(1, 25))
        every = np.stack(np.triu_indices(n, 1), axis=1)
        pairs = every[rng.permutation(len(every))[:int(rng.integers(0, len(every) + 1))]]
        flip = rng.random(len(pairs)) < 0.3
        i, j = np.where(flip, pairs[:, 1], pairs[:, 0]), np.where(flip, pairs[:, 0], pairs[:, 1])
        npin = int(rng.integers(0, min(4, 2 * n) + 1))
        fixed = tuple(rng.choice(2 * n, size=npin, replace=False).tolist())
        pat = mech.HessianPattern(i, j, n, fixed, lower=lower)
        K, extra = rng.standard_normal((len(i), 2, 2)), rng.standard_normal(2 * n)
        H, S = _reference_pattern_matrix(i, j, n, fixed, lower, K, extra)
        A = pat.assemble(K, extra)
        assert A.shape == H.shape and pat.nnz == S.sum() == A.nnz
        assert A.indices.dtype == A.indptr.dtype == np.int32
        assert np.array_equal(np.diff(A.indptr), S.sum(axis=0))  # columns, rows ascending in each
        assert np.array_equal(A.indices, np.nonzero(S.T)[1])
        assert np.array_equal(A.toarray(), H)  # bit for bit
        ref = sp.csr_matrix((np.ones(2 * len(i)), (np.stack([i, j], axis=1).ravel(),
                                                  np.repeat(np.arange(len(i)), 2))), shape=(n, len(i)))
        inc = pat._incidence
        for name in ("indptr", "indices", "data"):
            x, y = getattr(inc, name), getattr(ref, name)
            assert x.dtype == y.dtype and np.array_equal(x, y), name
        if len(i):  # the assembler, on a list with the pattern's pairs in another order
            keys = np.minimum(i, j) * n + np.maximum(i, j)
            perm = rng.permutation(len(i))
            plist = SimpleNamespace(i=keys[perm] // n, j=keys[perm] % n, n=n, epoch=0)
            asm = mech.PatternAssembler(pat, keys, plist)
            assert np.array_equal(asm.assemble(K[perm], extra).toarray(), H) and asm.covers.all()


def test_hessian_pattern_rejects_repeated_pairs():
    """An internal invariant (every caller passes distinct pairs): ValueError, not bad input."""
    with pytest.raises(ValueError, match="distinct"):
        mech.HessianPattern([0, 1, 0], [1, 2, 1], 3)
    with pytest.raises(ValueError, match="distinct"):
        mech.HessianPattern([0, 1], [1, 0], 3, lower=False)
    with pytest.raises(ValueError, match="distinct"):
        mech.HessianPattern([1], [1], 3)


def test_lower_symmetric_matvec_matches_full_matrix():
    from agf_net.solvers.linalg import lower_symmetric_matvec

    net = random_network(30, seed=8)
    full = mech.hessian(net).tocsc()
    import scipy.sparse as sp

    lower = sp.tril(full, format="csc")
    lower.sort_indices()
    x = np.random.default_rng(1).standard_normal(full.shape[0])
    np.testing.assert_allclose(lower_symmetric_matvec(lower)(x), full @ x, rtol=1e-13, atol=1e-13)


def test_pair_list_rebuilds_when_two_displacements_can_close_the_skin():
    """Verlet bound: a pair outside the list started more than max(d) + skin apart, so the list
    stays valid while the two largest displacements sum to at most the skin, and is rebuilt
    (with the new contact found) as soon as they could close it."""
    from agf_net.box import Box
    from agf_net.network import Network

    skin = 0.4
    gap = 1.0 + skin + 0.01  # just outside the candidate range of two unit disks
    pos = np.array([[2.0, 2.0], [2.0 + gap, 2.0], [6.0, 6.0]])
    net = Network(pos, np.ones(3), np.zeros((0, 2), np.int64), Box([10.0, 10.0], (True, True)))
    plist = mech.PairList(net, skin=skin)
    assert len(plist.pairs) == 0
    inward = pos.copy()
    inward[0, 0] += 0.30  # one disk beyond skin / 2, together 0.35 < skin: they cannot touch yet
    inward[1, 0] -= 0.05
    assert not plist.update(inward) and plist.max_disp == pytest.approx(0.175)
    closer = pos.copy()
    closer[0, 0] += 0.21  # each moved 0.21 < skin / 2, together 0.42 > skin: they may touch
    closer[1, 0] -= 0.21
    assert plist.update(closer) and plist.epoch == 1
    assert [tuple(p) for p in plist.pairs] == [(0, 1)]
    # a single disk may move by up to the whole skin while the others stay put
    far = mech.PairList(net, skin=skin)
    lone = pos.copy()
    lone[2, 0] += 0.7 * skin
    assert not far.update(lone)


@pytest.mark.parametrize("compiled", [True, False])
def test_sparse_kernels_match_scipy(monkeypatch, compiled):
    """spkernels (SciPy's compiled routines called directly, or the ``@`` fallback) give the bits
    of ``A @ x`` for CSR matrices and for RawCSR, vectors and (n, k) blocks."""
    import scipy.sparse as sp

    from agf_net import spkernels

    if not compiled:
        monkeypatch.setattr(spkernels, "_st", None)
    rng = np.random.default_rng(5)
    A = sp.random(40, 30, density=0.2, random_state=7, format="csr")
    raw = spkernels.RawCSR(A.data, A.indices, A.indptr, A.shape)
    x, X = rng.normal(size=30), rng.normal(size=(30, 2))
    for M in (A, raw):
        assert np.array_equal(spkernels.csr_matvec(M, x), A @ x)
        assert np.array_equal(spkernels.csr_matvecs(M, X), A @ X)
    assert np.array_equal(raw @ x, A @ x) and np.array_equal(raw @ X, A @ X)
    low = sp.tril(sp.random(30, 30, density=0.2, random_state=8) + sp.identity(30), format="csc")
    low.sort_indices()
    full = low + sp.tril(low, -1).T
    np.testing.assert_allclose(spkernels.lower_symmetric_matvec(low)(x), full @ x, rtol=1e-13, atol=1e-13)


def test_wrapped_max_force_is_evaluated_only_where_the_wrap_could_matter():
    """Files hold wrapped positions; mechanics.wrapped_max_force gives max|F| of the wrapped state
    where the wrap's rounding could lift it above ftol (stiff bonds far from the box), else None."""
    from agf_net import Box, Network

    box = Box([10.0, 10.0], [True, False])
    far = Network([[1e4 + 0.3, 5.0], [1e4 + 0.3105, 5.0]], [0.01, 0.01], [[0, 1]], box)
    f_far = mech.max_force(mech.net_energy_forces(far)[1])
    wrapped = far.with_positions(box.wrap(far.pos))
    direct = mech.max_force(mech.net_energy_forces(wrapped)[1])
    assert mech.wrapped_max_force(far, f_far, ftol=1e-12) == direct
    assert mech.wrapped_max_force(far, f_far, ftol=f_far + 1e-3) is None  # no rounding reaches 1e-3
    inside = Network([[0.3, 5.0], [1.35, 5.0]], [1.0, 1.0], [[0, 1]], box)
    assert mech.wrapped_max_force(inside, 0.0, ftol=1e-12) is None  # nothing to wrap


def test_incidence_of_more_than_65536_disks_matches_scipy():
    """Above 2**16 disks the pair ends are sorted as int64 keys (not 16-bit ones): the same CSR
    arrays as SciPy's COO conversion."""
    import scipy.sparse as sp

    rng = np.random.default_rng(3)
    for n in (65536, 65537, 70000):
        npair = 3 * n
        i = rng.integers(0, n, npair)
        j = (i + rng.integers(1, n, npair)) % n
        degree = np.bincount(np.concatenate([i, j]), minlength=n)
        inc = mech._incidence(i, j, n, degree)
        ref = sp.csr_matrix((np.ones(2 * npair), (np.stack([i, j], axis=1).ravel(),
                                                 np.repeat(np.arange(npair), 2))), shape=(n, npair))
        for name in ("indptr", "indices", "data"):
            x, y = getattr(inc, name), getattr(ref, name)
            assert x.dtype == y.dtype and np.array_equal(x, y), (n, name)


# From a mutation audit (twenty-first session): each test kills a mutant that survived the suite.
def test_tethered_hessian_matches_finite_differences_of_forces():
    """H = -dF/dx also with tethers: the tether adds k_i to both diagonal dofs of disk i.
    (The suite checks tether forces by finite differences but the tethered Hessian only by
    'H @ translation != 0', which any positive tether diagonal passes.)"""
    net = random_network(10, seed=2)
    rng = np.random.default_rng(0)
    k = np.where(rng.random(net.n) < 0.5, 0.3, 0.0)
    net = replace(net, tether_anchor=net.pos + rng.normal(0, 0.2, (net.n, 2)), tether_k=k)
    plist = mech.PairList(net)
    H = mech.hessian(net, plist=plist).toarray()
    np.testing.assert_allclose(H, fd_hessian(net, plist), atol=1e-6)
    # and the tether part alone is exactly diag(k_i, k_i)
    free = replace(net, tether_anchor=None, tether_k=None)
    Hfree = mech.hessian(free, plist=mech.PairList(free)).toarray()
    np.testing.assert_allclose(H - Hfree, np.diag(np.repeat(k, 2)), atol=1e-14)



def test_max_force_is_the_largest_disk_force_and_newton_meets_it():
    """max_force is max_i |F_i| (not an RMS or mean), checked by hand and on a Newton end point
    with an independent row-norm maximum of the forces."""
    F = np.array([[3.0, 4.0], [0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    assert mech.max_force(F) == 5.0
    from agf_net import relax
    net = random_network(14, seed=3)
    res = relax(net, "newton", ftol=1e-10)
    assert res.converged
    F = mech.net_energy_forces(res.network)[1]
    assert np.max(np.linalg.norm(F, axis=1)) <= 1e-10
    assert res.max_force == pytest.approx(np.max(np.linalg.norm(F, axis=1)), rel=1e-6, abs=1e-18)



def test_free_direction_is_never_minimum_imaged():
    """Along the free y axis the box length is metadata: a bonded pair 1.3 apart in y in a box of
    height 2 is 1.3 apart (not 0.7 through the free edge).  Energy, force and stress by hand."""
    box = Box([10.0, 2.0], [True, False])
    net = Network([[5.0, 0.2], [5.0, 1.5]], [1.0, 1.0], [[0, 1]], box)
    np.testing.assert_allclose(box.minimum_image(np.array([[0.0, 1.3]])), [[0.0, 1.3]])
    E, F = mech.net_energy_forces(net)
    assert E == pytest.approx(0.5 * 0.3 ** 2, rel=1e-12)
    np.testing.assert_allclose(F, [[0.0, 0.3], [0.0, -0.3]], atol=1e-12)  # stretched: pulls together
    np.testing.assert_allclose(mech.particle_stress(net), [0.3, 0.3], atol=1e-12)



def test_bond_criterion_includes_the_exact_cutoff():
    """Two unit disks at exactly r = 1.1 (2.1 - 1.0 == 1.1 in double precision) are bonded
    (r <= 1.1 d, Eq. 1); a hair further apart they are not.  A lattice source file hits such ties
    (sources.py counts them)."""
    box = Box([10.0, 10.0], [True, False])
    assert 2.1 - 1.0 == 1.1 * 1.0
    assert build_bonds(np.array([[1.0, 5.0], [2.1, 5.0]]), np.ones(2), box).tolist() == [[0, 1]]
    assert build_bonds(np.array([[1.0, 5.0], [np.nextafter(2.1, 3.0), 5.0]]), np.ones(2), box).size == 0
