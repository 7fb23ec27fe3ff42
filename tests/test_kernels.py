"""The compiled pair kernels (agf_net/_kernels.c) give the bits of the NumPy kernels."""
import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from conftest import random_network

from agf_net import kernels
from agf_net import mechanics as mech
from agf_net.box import Box
from agf_net.network import Network, constrict
from agf_net.solvers import newton
from agf_net.solvers.newton import NewtonSolver

compiled = pytest.mark.skipif(kernels.native is None, reason="agf_net._kernels is not built")


def test_compiled_kernels_are_built_in_ci():
    if os.environ.get("CI"):
        assert kernels.native is not None, "CI must exercise the compiled kernels (pip install builds them)"
    assert kernels.backend() == ("numpy" if kernels.native is None else "compiled")


def _networks():
    yield "periodic x", random_network(14, seed=1, overlap_frac=0.5)
    yield "periodic xy", random_network(14, seed=2, periodic=(True, True), overlap_frac=0.7)
    yield "free", random_network(12, seed=3, periodic=(False, False), overlap_frac=0.3)
    net = random_network(16, seed=4, overlap_frac=0.6)
    yield "tethered", replace(net, tether_anchor=net.pos + 0.05, tether_k=np.linspace(0.0, 1.0, net.n))


def _both(fn, monkeypatch):
    """``fn()`` with the compiled kernels, then with the NumPy ones."""
    a = fn()
    with monkeypatch.context() as m:
        m.setattr(kernels, "native", None)
        b = fn()
    return a, b


@compiled
@pytest.mark.parametrize("name,net", list(_networks()), ids=[n for n, _ in _networks()])
def test_energy_forces_and_geometry_are_bit_identical(name, net, monkeypatch):
    rng = np.random.default_rng(0)
    for scale in (0.0, 0.05, 0.3):
        pos = net.pos + rng.normal(0.0, scale, net.pos.shape)

        def ev():
            plist = mech.PairList(net)
            E, F = mech.energy_forces(pos, net, plist)
            dr, r, dij, on = mech._geometry(pos, net, plist)
            coef = mech._pair_coefficient(pos, net, plist)
            return E, F, dr, r, on, coef

        a, b = _both(ev, monkeypatch)
        assert a[0] == b[0], (name, scale)
        for x, y in zip(a[1:], b[1:]):
            assert x.dtype == y.dtype and x.shape == y.shape
            assert x.tobytes() == y.tobytes(), (name, scale)


@compiled
def test_energy_forces_of_a_non_contiguous_or_non_finite_state(monkeypatch):
    net = random_network(14, seed=5, overlap_frac=0.8)
    plist = mech.PairList(net)
    fortran = np.asfortranarray(net.pos + 0.01)
    a, b = _both(lambda: mech.energy_forces(fortran, net, plist), monkeypatch)
    assert a[0] == b[0] and a[1].tobytes() == b[1].tobytes()
    bad = net.pos.copy()
    bad[3] = np.nan
    with np.errstate(invalid="ignore"):
        a, b = _both(lambda: mech.energy_forces(bad, net, plist), monkeypatch)
    assert np.isnan(a[0]) and np.isnan(b[0])
    assert np.array_equal(np.isnan(a[1]), np.isnan(b[1]))
    assert np.array_equal(a[1], b[1], equal_nan=True)


@compiled
@pytest.mark.parametrize("name,net", list(_networks()), ids=[n for n, _ in _networks()])
def test_hessian_data_is_bit_identical(name, net, monkeypatch):
    """The Newton solver's assembled (pinned, lower, padded) Hessian, with the local shift of
    dangling disks and tethers on its diagonal."""
    pos = net.pos + np.random.default_rng(1).normal(0.0, 0.05, net.pos.shape)

    def assemble():
        s = NewtonSolver()
        plist = s._pair_list(net)
        fixed = s._fixed_dofs(net, pos, plist)
        mech.energy_forces(pos, net, plist)
        H, _ = s._hessian(pos, net, plist, fixed)
        return H.data.copy(), H.indices.copy(), s._assembled_floppy

    a, b = _both(assemble, monkeypatch)
    assert a[0].tobytes() == b[0].tobytes() and np.array_equal(a[1], b[1])
    assert (a[2] is None) == (b[2] is None)


@compiled
def test_hessian_matches_finite_differences_of_compiled_forces():
    """An independent check of the compiled path: its Hessian against central differences of its
    own forces (including overlapping non-bonded pairs and pairs through the periodic boundary)."""
    net = random_network(12, seed=6, overlap_frac=0.9)
    pos = net.pos + np.random.default_rng(3).normal(0.0, 0.03, net.pos.shape)
    s = NewtonSolver(floppy_shift=False)
    plist = s._pair_list(net)
    mech.energy_forces(pos, net, plist)
    H, pat = s._hessian(pos, net, plist, ())
    A = H.toarray()
    A = A + np.tril(A, -1).T
    h = 1e-6
    for k in range(2 * net.n):
        e = np.zeros(2 * net.n)
        e[k] = h
        fp = mech.energy_forces(pos + e.reshape(-1, 2), net, plist)[1].ravel()
        fm = mech.energy_forces(pos - e.reshape(-1, 2), net, plist)[1].ravel()
        np.testing.assert_allclose(-(fp - fm) / (2 * h), A[:, k], atol=1e-7)


def _sequence(net64):
    """Relax, then constrict five disks one after another (one solver)."""
    s = NewtonSolver()
    res = s.minimize(net64)
    out = [res]
    for i in (3, 17, 29, 40, 51):
        res = s.minimize(constrict(res.network, [i], 0.6))
        assert res.converged, res.message
        out.append(res)
    return out


@compiled
def test_constriction_sequence_agrees_with_the_numpy_kernels(net64, monkeypatch):
    """The compiled CG sums its dot products in its own order (not BLAS's): the equilibria agree
    to round-off, with the same iterations and factorisations."""
    a, b = _both(lambda: _sequence(net64), monkeypatch)
    for x, y in zip(a, b):
        assert x.converged and y.converged
        assert x.iterations == y.iterations and x.stats["factorizations"] == y.stats["factorizations"]
        assert x.stats["krylov_iterations"] == y.stats["krylov_iterations"]
        d = net64.box.minimum_image(x.network.pos - y.network.pos)
        assert np.abs(d).max() < 1e-11
        assert abs(x.energy - y.energy) <= 1e-14 * max(1.0, abs(x.energy))


@compiled
def test_compiled_path_is_deterministic(net64):
    a, b = _sequence(net64), _sequence(net64)
    assert [r.network.pos.tobytes() for r in a] == [r.network.pos.tobytes() for r in b]


@compiled
def test_compiled_pcg_matches_the_numpy_loop(net64, monkeypatch):
    """One preconditioned CG solve from a stale factorisation (the Hessian before a 0.6
    constriction preconditioning the one after it): the same iterations, solutions within
    round-off of each other, and the residual |H x + g| <= eta |g|."""
    s = NewtonSolver()
    res = s.minimize(net64)
    c = constrict(res.network, [12], 0.6)
    plist = s._pair_list(c)
    fixed = s._fixed_dofs(c, c.pos, plist)
    E, F = mech.energy_forces(c.pos, c, plist)
    H, pat = s._hessian(c.pos, c, plist, fixed)
    g = -F.ravel()[pat.keep]
    for eta in (0.05, 1e-3, 1e-8):
        xa, ka = s._pcg(H, g, eta)
        with monkeypatch.context() as m:
            m.setattr(kernels, "native", None)
            xb, kb = s._pcg(H, g, eta)
        assert ka == kb
        if xa is None:
            assert xb is None
            continue
        A = H.toarray()
        A = A + np.tril(A, -1).T
        assert np.linalg.norm(A @ xa + g) <= eta * np.linalg.norm(g) * (1 + 1e-9)
        np.testing.assert_allclose(xa, xb, rtol=0, atol=1e-12 * np.abs(xb).max())
    s.krylov_maxiter = 2  # gives up: None, as the NumPy loop does
    xa, ka = s._pcg(H, g, 1e-12)
    with monkeypatch.context() as m:
        m.setattr(kernels, "native", None)
        xb, kb = s._pcg(H, g, 1e-12)
    assert xa is None and xb is None and ka == kb


@compiled
def test_empty_pair_list_takes_the_numpy_path():
    box = Box([10.0, 10.0], [True, False])
    net = Network([[1.0, 1.0], [6.0, 5.0]], [1.0, 1.0], np.zeros((0, 2), np.int64), box)
    plist = mech.PairList(net)
    E, F = mech.energy_forces(net.pos, net, plist)
    assert E == 0.0 and not F.any()


def test_numpy_kernels_when_asked_for():
    """``AGF_NET_KERNELS=numpy`` (or no extension) runs the NumPy kernels, which converge too."""
    code = ("import numpy as np; from agf_net import kernels; assert kernels.native is None;"
            "from conftest import random_network; from agf_net import relax;"
            "r = relax(random_network(20, seed=7, L=(6.0, 6.0), overlap_frac=0.8));"
            "assert r.converged, r.message; print(kernels.backend())")
    env = dict(os.environ, AGF_NET_KERNELS="numpy")
    out = subprocess.run([sys.executable, "-c", code], cwd=os.path.dirname(__file__), env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "numpy", out.stderr[-2000:]


@compiled
def test_pair_list_check_is_bit_identical(monkeypatch):
    """PairList.update's bound (half the sum of the two largest displacements), NaN included."""
    net = random_network(30, seed=9, L=(8.0, 8.0))
    rng = np.random.default_rng(10)
    for scale in (1e-9, 1e-3, 0.05, 0.2):
        pos = net.pos + rng.normal(0.0, scale, net.pos.shape)

        def bound():
            plist = mech.PairList(net, skin=0.6)
            return plist.update(pos), plist.max_disp

        a, b = _both(bound, monkeypatch)
        assert a == b
    pos = net.pos.copy()
    pos[4, 1] = np.nan

    def nan_bound():
        plist = mech.PairList(net, skin=0.6)
        return plist.update(pos), plist.max_disp

    a, b = _both(nan_bound, monkeypatch)
    assert a[0] == b[0] and np.isnan(a[1]) and np.isnan(b[1])


@compiled
def test_cell_list_pairs_match_the_kd_tree(monkeypatch):
    """pairs_within by the compiled cell list and by SciPy's k-d tree: the same pairs in the same
    order, periodic in x, y, both or neither, positions outside the box, clustered or spread out,
    ranges up to nearly half the box."""
    from agf_net.network import pairs_within

    rng = np.random.default_rng(11)
    for trial in range(400):
        n = int(rng.integers(0, 80))
        L = rng.uniform(2.0, 12.0, 2)
        per = rng.random(2) < 0.6
        box = Box(L, per)
        pos = rng.uniform(-3.0, 15.0, (n, 2)) * (1.0 if trial % 3 else 0.2)
        if trial % 7 == 0 and n:
            pos[0] = (1e4, -1e4)  # a far outlier along the free direction(s)
        lim = 0.5 * L[per].min() if per.any() else 5.0
        rmax = rng.uniform(0.05, 0.999) * lim
        a, b = _both(lambda: pairs_within(pos, box, rmax), monkeypatch)
        assert a.dtype == b.dtype == np.int64 and a.shape == b.shape and np.array_equal(a, b), trial


@compiled
def test_cell_list_leaves_non_finite_positions_to_the_kd_tree():
    from agf_net.network import pairs_within

    pos = np.array([[0.0, 0.0], [0.5, 0.0], [np.inf, 1.0]])
    assert kernels.pairs_within(pos, Box([10.0, 10.0], [True, False]), 1.0) is None
    with pytest.raises(ValueError), np.errstate(invalid="ignore"):
        pairs_within(pos, Box([10.0, 10.0], [True, False]), 1.0)  # as SciPy's k-d tree has it


def _warnings_of_a_solver(hide: str, phrase: str, **env_extra) -> str:
    """In a fresh interpreter, with ``hide`` run first (it replaces the extension), count the
    warnings containing ``phrase`` of creating two Newton solvers."""
    code = (f"import sys, types, warnings; {hide};"
            "from agf_net import kernels; assert kernels.native is None;"
            "from agf_net.solvers.newton import NewtonSolver\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always'); NewtonSolver(); NewtonSolver()\n"
            f"print(sum({phrase!r} in str(x.message) for x in w))")
    env = {k: v for k, v in os.environ.items() if k != "AGF_NET_KERNELS"}
    env.update(env_extra)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip()


def test_missing_extension_is_said_once():
    """Without the extension (hidden in a fresh interpreter), the first Newton solver warns once
    that the NumPy kernels run; asking for them (AGF_NET_KERNELS=numpy) is silent."""
    hide = "sys.modules['agf_net._kernels'] = None"
    assert _warnings_of_a_solver(hide, "compiled kernels are not built") == "1"
    assert _warnings_of_a_solver(hide, "compiled kernels are not built", AGF_NET_KERNELS="numpy") == "0"


@compiled
def test_kernels_refuse_buffers_of_the_wrong_size_or_indices_out_of_range():
    """The C kernels check the extent of every buffer they read or write (ValueError, not a
    crash); the index arrays they follow are checked where they are built."""
    net = random_network(10, seed=12, overlap_frac=0.8)
    plist = mech.PairList(net)
    P, N = len(plist.i), net.n
    dij = mech._contact_distance(net, plist)
    box = kernels.box_args(net.box)
    sc = plist.scatter

    def outs(p=P, n=N):
        return (np.empty((p, 2)), np.empty(p), np.empty(p, bool), np.empty(p), np.empty(p), np.empty((n, 2)))

    args = (net.pos, plist.i, plist.j, plist.bonded, dij, box, sc.indptr, sc.indices)
    assert kernels.native.pair_forces(*args, *outs()) >= 0
    with pytest.raises(ValueError, match="argument buffer 0"):
        kernels.native.pair_forces(net.pos[:-1].copy(), *args[1:], *outs())
    with pytest.raises(ValueError, match="argument buffer 12"):
        kernels.native.pair_forces(*args, *outs(n=N - 1))
    with pytest.raises(ValueError, match="argument buffer 1"):
        kernels.native.pair_forces(net.pos, plist.i.astype(np.int32), *args[2:], *outs())
    with pytest.raises(ValueError, match="pair index out of range"):
        kernels.check_index(np.array([[0, 3], [2, N]]), N, "pair")  # where the structures are built
    kernels.check_index(np.array([0, N - 1]), N, "pair")
    with pytest.raises(ValueError):
        kernels.native.max_norm2(np.zeros(5))
    with pytest.raises(ValueError):
        kernels.native.half_top_two(np.zeros((4, 2)), np.zeros((3, 2)))
    with pytest.raises(ValueError):
        kernels.native.pairs_within(np.zeros(5), (10.0, 0.1, 1, 10.0, 0.1, 0), 1.0, np.empty((4, 2), np.int64))


def test_a_stale_build_is_not_used():
    """An extension built from another version of the C file (another API) is left unused, and
    said so, as a missing one."""
    hide = "m = types.ModuleType('agf_net._kernels'); m.API = 0; sys.modules['agf_net._kernels'] = m"
    assert _warnings_of_a_solver(hide, "another version") == "1"
    if kernels.native is not None:
        assert kernels.native.API == kernels.API
