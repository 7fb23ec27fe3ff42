"""FIRE and damped MD (Appendix C.2) reach Newton's minimum; failures are reported, never silent.

Networks: a jittered triangular lattice of 8 x 8 bidisperse disks (periodic x, free y), bonds
on 85% of the nearest-neighbour pairs (so some non-bonded pairs overlap and repel), four
disks constricted to 0.6 d.  It is rigid (exactly two zero modes, checked) and prestressed,
and builds in milliseconds (a 64-disk jammed packing takes seconds).

Agreement is checked against what the tolerances imply: for residual forces F the distance to
the minimum is |u| <= |F|_2 / lambda_min <= sqrt(N) max|F| / lambda_min (lambda_min: smallest
non-zero Hessian eigenvalue), the energy differs by <= |F|_2^2 / (2 lambda_min), and a particle
stress by <= z_max * 2 max|u| / d_min.
"""
import numpy as np
import pytest

from agf_net import mechanics as mech
from agf_net.box import Box
from agf_net.errors import ConvergenceError, InputError
from agf_net.network import Network, constrict, pairs_within
from agf_net.solvers import METHODS, relax
from agf_net.solvers.fire import FIRESolver
from agf_net.solvers.md import DampedMDSolver, default_masses, dissipative_forces

FTOL = 1e-10  # for FIRE / MD; Newton's reference is at 1e-12


def lattice_network(seed=3, nx=8, ny=8, drop=0.15, jitter=0.05, n_constrict=4, tethers=False):
    """Returns (constricted network, initial masses)."""
    rng = np.random.default_rng(seed)
    row, col = np.divmod(np.arange(nx * ny), nx)
    pos = np.column_stack([col + 0.5 * (row % 2), row * np.sqrt(3) / 2])
    pos = pos + rng.normal(0.0, jitter, pos.shape)
    diam = rng.choice([1.0, 1.1], nx * ny)
    box = Box([float(nx), ny * np.sqrt(3) / 2 + 2.0], (True, False))
    pairs = pairs_within(pos, box, 1.3)
    bonds = pairs[rng.random(len(pairs)) >= drop]
    kw = {}
    if tethers:  # bottom and top rows tethered to points near their sites
        k = np.where((row == 0) | (row == ny - 1), 0.03, 0.0)
        kw = dict(tether_anchor=pos + rng.normal(0.0, 0.1, pos.shape), tether_k=k)
    net = Network(pos, diam, bonds, box, **kw)
    masses = default_masses(diam)
    idx = rng.choice(nx * ny, n_constrict, replace=False)
    return constrict(net, idx, 0.6), masses


def reference(net):
    """Newton minimum at 1e-12 and the smallest non-zero Hessian eigenvalue there."""
    ref = relax(net, method="newton", ftol=1e-12)
    assert ref.converged
    w = np.linalg.eigvalsh(mech.hessian(ref.network).toarray())
    nzero = 0 if net.has_tethers else 2
    assert np.all(np.abs(w[:nzero]) < 1e-10), "translation modes expected"
    assert w[nzero] > 1e-3, f"network not rigid enough for a unique minimum: {w[:nzero + 2]}"
    return ref, float(w[nzero])


@pytest.fixture(scope="module")
def case():
    net, masses = lattice_network()
    ref, lam = reference(net)
    return net, masses, ref, lam


def assert_same_minimum(res, ref, lam, remove_translation=True):
    assert res.converged, res.message
    net = ref.network
    n = net.n
    # the result reports the residual of the state it returns
    _, F = mech.energy_forces(res.network.pos, res.network, mech.PairList(res.network))
    assert mech.max_force(F) == pytest.approx(res.max_force, rel=1e-6, abs=1e-15)
    resid = np.sqrt(n) * (res.max_force + ref.max_force)
    u_bound = 2.0 * resid / lam  # factor 2: anharmonicity over distances of order 1e-8
    u = res.network.pos - net.pos
    if remove_translation:
        u = u - u.mean(axis=0)
    umax = float(np.sqrt(np.max(np.einsum("ij,ij->i", u, u))))
    assert umax <= u_bound, f"{res.method}: max|u| = {umax:.3e} > {u_bound:.3e}"
    e_tol = resid**2 / lam + 1e-14 * abs(ref.energy)
    assert abs(res.energy - ref.energy) <= e_tol, (res.energy, ref.energy, e_tol)
    plist = mech.PairList(net)
    _, _, dij, on = mech._geometry(net.pos, net, plist)
    zmax = int(np.max(np.bincount(plist.pairs[on].ravel(), minlength=n)))
    s_tol = zmax * 2.0 * u_bound / float(dij[on].min())
    ds = mech.particle_stress(res.network) - mech.particle_stress(net)
    assert np.max(np.abs(ds)) <= s_tol, (np.max(np.abs(ds)), s_tol)
    return umax


# ---------------------------------------------------------------------------------------------
def test_registered():
    assert METHODS["fire"] is FIRESolver and METHODS["md"] is DampedMDSolver


def test_dissipative_force_acts_on_bonds_and_overlaps_only():
    # 0-1 bonded and stretched, 1-2 non-bonded overlapping, 0-2 non-bonded apart, 3 far away
    pos = np.array([[0.0, 0.0], [1.2, 0.0], [1.2, 0.9], [5.0, 5.0]])
    net = Network(pos, np.ones(4), np.array([[0, 1]]), Box([20.0, 20.0], (False, False)))
    v = np.array([[0.3, 0.7], [-0.1, 0.2], [0.5, -0.4], [1.0, 1.0]])
    b = 0.7
    F = dissipative_forces(pos, v, net, b=b)
    expected = np.zeros((4, 2))
    for i, j in [(0, 1), (1, 2)]:
        n = (pos[i] - pos[j]) / np.linalg.norm(pos[i] - pos[j])
        f = -b * np.dot(v[i] - v[j], n) * n
        expected[i] += f
        expected[j] -= f
    np.testing.assert_allclose(F, expected, atol=1e-15)
    assert np.all(F[3] == 0) and np.abs(F[0, 1]) < 1e-15  # nothing along 0-2, nothing on 3
    # a rigid translation is not damped
    assert np.max(np.abs(dissipative_forces(pos, np.tile([0.4, -0.2], (4, 1)), net, b=b))) < 1e-15


def test_default_masses_and_validation(case):
    np.testing.assert_array_equal(default_masses(np.array([1.0, 1.1, 1.1, 1.0])), [1.0, 1.21, 1.21, 1.0])
    net, masses, _, _ = case
    assert set(np.unique(masses)) == {1.0, 1.21}
    with pytest.raises(InputError):
        DampedMDSolver(masses=np.ones(3)).minimize(net)
    with pytest.raises(InputError):
        DampedMDSolver(masses=-np.ones(net.n)).minimize(net)
    with pytest.raises(InputError):
        DampedMDSolver(stop_rule="sometime")
    with pytest.raises(InputError):
        FIRESolver(variant="3.0")


@pytest.mark.parametrize("variant", ["2.0", "1.0"])
def test_fire_reaches_newton_minimum(case, variant):
    net, _, ref, lam = case
    res = relax(net, method="fire", ftol=FTOL, variant=variant)
    assert res.method == "fire" and res.stats["variant"] == variant
    assert res.iterations > 10
    assert_same_minimum(res, ref, lam)
    # unit masses, zero-sum forces, momentum-preserving mixing: the mean position does not move
    drift = np.abs((res.network.pos - net.pos).mean(axis=0)).max()
    assert drift < 1e-10


def test_fire_tight_tolerance(case):
    net, _, ref, lam = case
    res = relax(net, method="fire", ftol=1e-12)
    assert res.max_force <= 1e-12
    assert_same_minimum(res, ref, lam)


@pytest.mark.parametrize("masses,b", [("ones", 0.5), ("initial", 1.0)])
def test_md_reaches_newton_minimum_for_any_masses_and_damping(case, masses, b):
    net, m0, ref, lam = case
    m = np.ones(net.n) if masses == "ones" else m0
    res = relax(net, method="md", ftol=FTOL, dt=0.3, damping=b, masses=m)
    assert res.method == "md" and res.stats["steps"] == res.iterations > 100
    assert res.stats["mass_source"] == "given"
    assert res.stats["kinetic_energy"] < 1e-12
    assert_same_minimum(res, ref, lam)
    # pair forces and damping obey Newton's third law: the centre of mass does not move
    com = (m[:, None] * (res.network.pos - net.pos)).sum(axis=0) / m.sum()
    assert np.abs(com).max() < 1e-10


def test_tethered_network_same_minimum():
    net, masses = lattice_network(seed=0, tethers=True)
    ref, lam = reference(net)
    # pair damping cannot damp the collective motion against the tethers: add a drag on them
    md = relax(net, method="md", ftol=FTOL, dt=0.3, damping=1.0, masses=masses, tether_damping=0.5)
    assert md.iterations < 20000
    fire = relax(net, method="fire", ftol=FTOL)
    # tethers pin the translations: compare positions as they are
    assert_same_minimum(md, ref, lam, remove_translation=False)
    assert_same_minimum(fire, ref, lam, remove_translation=False)


def test_already_at_equilibrium(case):
    _, m0, ref, _ = case
    for res in (relax(ref.network, method="md", masses=m0), relax(ref.network, method="fire")):
        assert res.converged and res.iterations == 0 and res.message == "already at equilibrium"
        np.testing.assert_array_equal(res.network.pos, ref.network.pos)


# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("method", ["md", "fire"])
def test_non_convergence_is_reported(case, method):
    net, m0, _, _ = case
    kw = {"masses": m0, "dt": 0.3} if method == "md" else {}
    res = relax(net, method=method, ftol=FTOL, maxsteps=25, **kw)
    assert not res.converged
    assert res.iterations == 25
    assert "no convergence in 25" in res.message
    assert res.max_force > FTOL
    _, F = mech.energy_forces(res.network.pos, res.network, mech.PairList(res.network))
    assert mech.max_force(F) == pytest.approx(res.max_force, rel=1e-9)
    with pytest.raises(ConvergenceError) as err:
        relax(net, method=method, ftol=FTOL, maxsteps=25, raise_on_failure=True, **kw)
    assert err.value.result is not None and not err.value.result.converged


def omega_max(net, masses):
    H = mech.hessian(net).toarray()
    minv = np.repeat(1.0 / np.sqrt(masses), 2)
    return float(np.sqrt(np.linalg.eigvalsh(minv[:, None] * H * minv[None, :]).max()))


@pytest.mark.parametrize("factor", [1.1, 5.0])
def test_time_step_beyond_stability_limit_is_detected(case, factor):
    net, m0, ref, _ = case
    dt = factor * 2.0 / omega_max(ref.network, m0)
    res = relax(net, method="md", ftol=FTOL, dt=dt, masses=m0, maxsteps=20000)
    assert not res.converged
    assert "unstable" in res.message and "dt" in res.message
    assert res.iterations < 20000  # detected, not just run out of steps
    assert np.all(np.isfinite(res.network.pos)) and np.isfinite(res.energy)
    _, F = mech.energy_forces(res.network.pos, res.network, mech.PairList(res.network))
    assert mech.max_force(F) == pytest.approx(res.max_force, rel=1e-9)


def test_time_step_below_stability_limit_is_not_flagged(case):
    net, m0, ref, _ = case
    dt = 0.7 * 2.0 / omega_max(ref.network, m0)  # h omega = 1.4: the guard must stay silent
    res = relax(net, method="md", ftol=1e-6, dt=dt, masses=m0)
    assert res.converged, res.message


def test_energy_change_stop_rule(case):
    net, m0, ref, _ = case
    res = relax(net, method="md", ftol=FTOL, dt=0.1, masses=m0, stop_rule="energy_change",
                energy_rtol=1e-3, window=100)
    assert res.stats["stopped_by"] == "energy_change"
    assert res.iterations % 100 == 0 and res.iterations >= 200
    assert "energy-change rule" in res.message and "force rule not met" in res.message
    assert not res.converged and res.max_force > FTOL  # the 2021 rule leaves residual forces
    assert res.max_force < 0.1 * ref.history[0]  # ... but it did relax
    # with a loose force tolerance the force rule stops it first and it converged
    loose = relax(net, method="md", ftol=1e-2, dt=0.1, masses=m0, stop_rule="energy_change",
                  energy_rtol=1e-3, window=100)
    assert loose.converged and loose.message == "converged" and loose.stats["stopped_by"] == "force"
    assert loose.iterations < res.iterations


def test_progress_observer_of_the_step_methods(net64):
    """FIRE and damped MD call ``progress(step, max_force)`` every PROGRESS_EVERY steps, with the
    residual of that step; nothing else changes (same result with and without an observer)."""
    from agf_net.solvers.md import PROGRESS_EVERY

    for method, kw in (("fire", {}), ("md", {"maxsteps": 3 * PROGRESS_EVERY})):
        calls = []
        res = relax(net64, method=method, ftol=1e-12, progress=lambda s, f: calls.append((s, f)), **kw)
        plain = relax(net64, method=method, ftol=1e-12, **kw)
        np.testing.assert_array_equal(res.network.pos, plain.network.pos)
        assert [s for s, _ in calls] == list(range(PROGRESS_EVERY, res.iterations + 1, PROGRESS_EVERY))
        assert all(f > 1e-12 for _, f in calls) and len(calls) >= 1, (method, res.iterations)
        if method == "md":
            assert calls[-1][1] == res.history[-1]  # the residual at that step


def test_omega_max_at_equal_masses_and_md_out_of_steps():
    """A uniform Lanczos start vector is a rigid translation at equal masses (the Hessian maps it
    to zero: ARPACK stopped with "starting vector is zero" and MD out of steps with a traceback)."""
    import numpy as np

    from agf_net import Box, Network, relax
    from agf_net import mechanics as mech
    from agf_net.solvers.md import omega_max

    pos = np.array([[1.0, 1.0], [1.8, 1.0], [2.6, 1.0], [5.0, 5.0]])
    net = Network(pos, np.ones(4), np.zeros((0, 2), int), Box([10, 10]))
    dense = np.sqrt(np.linalg.eigvalsh(mech.hessian(net).toarray()).max())
    assert omega_max(net, np.ones(4)) == pytest.approx(dense, rel=1e-8)
    res = relax(Network(pos[:2], np.ones(2), np.zeros((0, 2), int), Box([10, 10])), method="md", maxiter=10)
    assert not res.converged and "no convergence in 10 MD steps" in res.message


def test_fire_never_moves_a_disk_more_than_max_step(case):
    """No step moves a disk more than ``max_step``; a step after P <= 0 adds the backstep, half the
    last step, so at most 1.5 ``max_step``.  Before, the backstep took half of ``dt v`` where the
    last step had been capped below ``dt`` (LAMMPS takes ``dtv``): 2.58 ``max_step`` here, at
    step 61.  (The second cap of a capped step's recomputed, mixed velocity is a guard that this
    sequence does not reach.)  Runs stopped after
    1, 2, ... steps from the same start differ by exactly one step."""
    from agf_net.solvers.fire import FIRESolver

    net, _, _, _ = case
    start = net.with_positions(net.pos + np.random.default_rng(5).normal(0, 0.05, net.pos.shape))
    cap = 0.01
    prev, uphill_before = start.pos, 0
    plain, with_backstep = [], []
    for k in range(1, 80):
        res = FIRESolver(ftol=1e-14, max_step=cap, maxsteps=k).minimize(start)
        step = net.box.minimum_image(res.network.pos - prev)
        moved = float(np.sqrt(np.max(np.sum(step * step, axis=1)))) / cap
        (with_backstep if res.stats["uphill_steps"] > uphill_before else plain).append(moved)
        prev, uphill_before = res.network.pos, res.stats["uphill_steps"]
    assert with_backstep and max(plain) <= 1 + 1e-12 and max(with_backstep) <= 1.5 + 1e-12
    assert max(plain) > 0.99  # the cap was active


def test_fire_stops_at_a_runaway_step_with_a_consistent_state():
    """A step far beyond any box (here dt = 1e100) stops the run at the last finite state, its
    energy and forces those of that state (before, it ended with max|F| = nan at the input's
    positions and the energy of another state; a helper's find)."""
    from agf_net import Box, Network
    from agf_net.solvers.fire import FIRESolver

    net = Network([[1.0, 1.0], [2.3, 1.0]], [1.0, 1.0], [[0, 1]], Box([10.0, 10.0]))
    res = FIRESolver(dt=1e100, max_step=1e308).minimize(net)
    assert not res.converged and "runaway positions" in res.message
    E, F = mech.net_energy_forces(res.network)
    assert res.energy == E and res.max_force == mech.max_force(F)
