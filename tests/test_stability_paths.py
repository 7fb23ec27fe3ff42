"""Every failure / fallback path of the solvers is reported, never a silent wrong answer.

Each test forces one path and checks what the result says about it:

* damped MD with a time step far beyond its stability limit (with and without damping):
  ``converged`` False, an "unstable integration" message naming dt, a finite state returned;
* FIRE with an absurd ``dt_max`` / ``max_step``: either ``converged`` False with a message, or
  converged -- and then the state really is a minimum (max|F| <= ftol, recomputed here);
* Newton from a state whose Hessian is not positive definite (all disks grown 30%, or a
  strong 0.2 constriction): converged with the shifts recorded, or not converged with a message;
* Newton with ``maxiter=1``; the one-step linear solver (``converged`` is honest);
* the SPD factorisation (Newton's only indefiniteness detector) rejects an indefinite matrix;
* saddles: a compressed ring whose straight state is a saddle -- no method may call it converged
  (FIRE, MD and L-BFGS certify their end point with one Cholesky);
* FIRE ending far above its start energy with huge steps is not converged; MD just beyond its
  time-step limit (the unstable mode saturates below the energy guard) is labelled unstable by
  ``dt * omega_max`` against the scheme's linear stability limit;
* non-finite input (two disks on top of each other): every method says so;
* the run's Equilibrator raises :class:`ConvergenceError` instead of proceeding.

Networks are small (a jittered 8 x 8 triangular lattice, built in milliseconds) so the
file runs in a few seconds.
"""
from dataclasses import replace

import numpy as np
import pytest

from agf_net.errors import InputError

from agf_net import mechanics as mech
from agf_net.box import Box
from agf_net.errors import ConvergenceError
from agf_net.network import Network, constrict, pairs_within
from agf_net.solvers import relax
from agf_net.solvers.fire import FIRESolver
from agf_net.solvers.linear import OneStepSolver
from agf_net.solvers.md import DampedMDSolver, default_masses
from agf_net.solvers.newton import NewtonSolver


def lattice(seed=3, nx=8, ny=8, drop=0.15, jitter=0.05, periodic=(True, False)):
    """A rigid, prestressed 64-disk bonded network (periodic x, free y), unconstricted."""
    rng = np.random.default_rng(seed)
    row, col = np.divmod(np.arange(nx * ny), nx)
    pos = np.column_stack([col + 0.5 * (row % 2), row * np.sqrt(3) / 2])
    pos = pos + rng.normal(0.0, jitter, pos.shape)
    diam = rng.choice([1.0, 1.1], nx * ny)
    ly = ny * np.sqrt(3) / 2 + (0.0 if periodic[1] else 2.0)
    box = Box([float(nx), ly], periodic)
    pairs = pairs_within(pos, box, 1.3)
    return Network(pos, diam, pairs[rng.random(len(pairs)) >= drop], box)


def true_max_force(net):
    """max_i |F_i| recomputed from scratch at the network's positions (fresh pair list)."""
    _, F = mech.energy_forces(net.pos, net, mech.PairList(net))
    return mech.max_force(F)


def min_eig(net):
    return float(np.linalg.eigvalsh(mech.hessian(net).toarray())[0])


@pytest.fixture(scope="module")
def eq():
    """Newton equilibrium of the lattice, and its masses."""
    net = lattice()
    res = relax(net, ftol=1e-12)
    assert res.converged
    return res.network, default_masses(net.diam)


@pytest.fixture(scope="module")
def constricted(eq):
    net, m0 = eq
    rng = np.random.default_rng(1)
    return constrict(net, rng.choice(net.n, 6, replace=False), 0.6), m0


# ---------------------------------------------------------------------------------------------
# damped MD
@pytest.mark.parametrize("damping", [0.5, 0.0])
def test_md_huge_time_step_is_reported_unstable(constricted, damping):
    net, m0 = constricted
    res = DampedMDSolver(ftol=1e-8, dt=5.0, damping=damping, masses=m0, maxsteps=5000).minimize(net)
    assert not res.converged
    assert res.stats["stopped_by"] == "unstable"
    assert "unstable integration" in res.message and "dt = 5" in res.message
    assert res.iterations < 5000  # detected, not run out of steps
    # the returned state is finite and its reported residual is the true one (not a blown-up state)
    assert np.all(np.isfinite(res.network.pos)) and np.isfinite(res.energy)
    assert true_max_force(res.network) == pytest.approx(res.max_force, rel=1e-9)
    assert res.max_force > 1e-8
    assert np.isnan(res.stats["kinetic_energy"])


def test_md_without_damping_never_converges_and_large_dt_is_caught(constricted):
    """Undamped MD never converges at all: at a stable dt it runs out of steps, beyond it is unstable."""
    net, m0 = constricted
    stable = DampedMDSolver(ftol=1e-8, dt=0.1, damping=0.0, masses=m0, maxsteps=3000).minimize(net)
    assert not stable.converged and stable.stats["stopped_by"] == "maxsteps"
    assert "no convergence in 3000 MD steps" in stable.message
    unstable = DampedMDSolver(ftol=1e-8, dt=1.5, damping=0.0, masses=m0, maxsteps=3000).minimize(net)
    assert not unstable.converged and unstable.stats["stopped_by"] == "unstable"


def _omega_max(net, masses):
    H = mech.hessian(net).toarray()
    minv = np.repeat(1.0 / np.sqrt(masses), 2)
    return float(np.sqrt(np.linalg.eigvalsh(minv[:, None] * H * minv[None, :]).max()))


@pytest.fixture(scope="module")
def just_beyond(constricted):
    """MD at 1.03 x the damped stability limit 1.82/omega_max: a mode grows, then saturates."""
    net, m0 = constricted
    w = _omega_max(relax(net, ftol=1e-12).network, m0)
    return DampedMDSolver(ftol=1e-8, dt=1.03 * 1.82 / w, damping=0.5, masses=m0, maxsteps=4000).minimize(net)


def test_md_just_beyond_limit_is_not_converged(just_beyond):
    res = just_beyond
    assert not res.converged and res.message != "converged"
    assert true_max_force(res.network) == pytest.approx(res.max_force, rel=1e-9)
    assert res.max_force > 1e-2


def test_md_just_beyond_limit_is_reported_as_unstable(just_beyond):
    """The saturated unstable mode keeps the energy below the guard; the run ends at maxsteps and
    is labelled by the linear stability limit (dt * omega_max > 1.82 with damping)."""
    assert just_beyond.stats["stopped_by"] == "unstable"
    assert "stability limit" in just_beyond.message
    assert just_beyond.stats["omega_max"] * just_beyond.stats["dt"] > 1.82


def test_omega_max_matches_dense_eigenvalues(constricted):
    from agf_net.solvers.md import omega_max

    net, m0 = constricted
    assert omega_max(net, m0) == pytest.approx(_omega_max(net, m0), rel=1e-8)


def test_md_just_below_limit_out_of_steps_is_not_labelled_unstable(constricted):
    net, m0 = constricted
    w = _omega_max(relax(net, ftol=1e-12).network, m0)
    res = DampedMDSolver(ftol=1e-14, dt=0.9 * 1.82 / w, damping=0.5, masses=m0, maxsteps=300).minimize(net)
    assert res.stats["stopped_by"] == "maxsteps" and "no convergence in 300 MD steps" in res.message


def test_md_energy_rule_stop_is_not_called_converged(constricted):
    net, m0 = constricted
    res = DampedMDSolver(ftol=1e-12, dt=0.01, masses=m0, stop_rule="energy_change",
                         window=200).minimize(net)
    assert res.stats["stopped_by"] == "energy_change"
    assert not res.converged and "force rule not met" in res.message
    assert true_max_force(res.network) == pytest.approx(res.max_force, rel=1e-9) and res.max_force > 1e-12


# ---------------------------------------------------------------------------------------------
# FIRE
@pytest.mark.parametrize("kw", [
    {"dt": 2.0, "dt_max": 50.0, "max_step": 5.0},       # absurd steps, no displacement cap
    {"dt": 1.0, "dt_max": 1e3, "max_step": 1e3, "f_inc": 1.5},
    {"dt": 0.5, "dt_max": 20.0, "max_step": 2.0, "variant": "1.0"},
])
def test_fire_absurd_steps_fail_loudly_or_reach_a_true_minimum(constricted, kw):
    net, _ = constricted
    ftol = 1e-9
    res = FIRESolver(ftol=ftol, maxsteps=20000, **kw).minimize(net)
    fresh = true_max_force(res.network)
    assert np.all(np.isfinite(res.network.pos))
    if res.converged:
        assert fresh <= ftol and res.max_force <= ftol
        assert res.message in ("converged", "already at equilibrium")
    else:
        assert res.message and res.message != "converged"
        assert fresh == pytest.approx(res.max_force, rel=1e-6) or not np.isfinite(res.max_force)


def energy_of(net):
    return mech.energy(net.pos, net, mech.PairList(net))


@pytest.mark.parametrize("kw", [
    pytest.param({"dt": 2.0, "dt_max": 50.0, "max_step": 5.0}, id="dt2-dtmax50-step5"),
    pytest.param({"dt": 1.0, "dt_max": 1e3, "max_step": 1e3, "f_inc": 1.5}, id="dt1-dtmax1e3"),
])
def test_fire_never_ends_above_its_start_energy(constricted, kw):
    net, _ = constricted
    res = FIRESolver(ftol=1e-9, maxsteps=20000, **kw).minimize(net)
    assert not res.converged or res.energy <= energy_of(net) + 1e-12


def test_fire_default_settings_reach_newtons_minimum(constricted):
    net, _ = constricted
    res = FIRESolver(ftol=1e-10).minimize(net)
    ref = relax(net, ftol=1e-12)
    assert res.converged and res.energy <= energy_of(net)
    np.testing.assert_allclose(mech.particle_stress(res.network), mech.particle_stress(ref.network), atol=1e-7)


def test_fire_exhausted_steps_reported(constricted):
    net, _ = constricted
    res = FIRESolver(ftol=1e-12, maxsteps=10).minimize(net)
    assert not res.converged and "no convergence in 10 FIRE steps" in res.message
    assert true_max_force(res.network) == pytest.approx(res.max_force, rel=1e-9)


def test_fire_uphill_halt_reported(constricted):
    """FIRE 2.0 with a time step so large that every step is uphill stops with the uphill message."""
    net, _ = constricted
    res = FIRESolver(ftol=1e-12, dt=50.0, dt_max=50.0, dt_min=50.0, max_step=50.0, max_uphill=5,
                     maxsteps=5000).minimize(net)
    assert not res.converged
    assert res.message
    assert np.all(np.isfinite(res.network.pos))


# ---------------------------------------------------------------------------------------------
# Newton
def test_newton_grown_disks_indefinite_start_is_shifted(eq):
    net, _ = eq
    grown = replace(net, diam=net.diam * 1.3)
    assert min_eig(grown) < -1e-6  # really indefinite at the start (beyond the 2 zero modes)
    res = NewtonSolver(ftol=1e-10, maxiter=300).minimize(grown)
    if res.converged:
        assert len(res.stats["shifts"]) > 0 and all(s["shift"] > 0 for s in res.stats["shifts"])
        assert true_max_force(res.network) <= 1e-10
    else:
        assert res.message != "converged"


@pytest.mark.parametrize("factor", [0.2, 0.3])
def test_newton_strong_constriction(eq, factor):
    """Constricting a bonded cluster to 0.2-0.3 d: converged to a true equilibrium or reported."""
    net, _ = eq
    idx = np.arange(20, 36)  # two neighbouring rows: a compact cluster with many bonds between
    c = constrict(net, idx, factor)
    solver = NewtonSolver(ftol=1e-12, maxiter=200)
    res = solver.minimize(c)
    if res.converged:
        assert true_max_force(res.network) <= 1e-12
        # every shift is recorded with its size and reason
        assert all(s["shift"] > 0 and s["why"] for s in res.stats["shifts"])
        assert res.stats["line_search_backtracks"] >= 0
    else:
        assert res.message and "converged" != res.message


def test_spd_solver_rejects_an_indefinite_matrix():
    """Newton's only indefiniteness detector: the factorisation of H + shift I must fail when it is not SPD.

    CHOLMOD's simplicial mode computes an LDL^T factorisation, which succeeds for indefinite
    matrices (negative D); if it is accepted, Newton never shifts and can converge to saddles
    (validation/stability_map.md, section C).
    """
    import scipy.sparse as sp
    from agf_net.solvers.linalg import NotPositiveDefinite, SPDSolver

    A = sp.csc_matrix(np.array([[2.0, 0.5, 0.0], [0.5, 1.0, 0.0], [0.0, 0.0, -1.0]]))
    solver = SPDSolver()
    M = sp.tril(A).tocsc() if solver.lower_only else A
    with pytest.raises(NotPositiveDefinite):
        solver.factorize(M, None, 0.0)
    solver.factorize(M, None, 1.5)  # shifted past the negative eigenvalue: SPD, must pass


def compressed_ring(n=6, a=0.8):
    """A ring of n unit disks bonded in a periodic-x chain at spacing a < 1: the straight chain is a saddle."""
    pos = np.column_stack([a * np.arange(n), np.full(n, 1.0)])
    pos[1, 0] += 0.05
    bonds = np.sort(np.array([[i, (i + 1) % n] for i in range(n)]), axis=1)
    return Network(pos, np.ones(n), bonds, Box([a * n, 5.0], (True, False)))


def test_newton_does_not_report_a_saddle_as_converged():
    """From a symmetric start the gradient never leaves the straight chain: Newton must not call it converged."""
    net = compressed_ring()
    res = NewtonSolver(ftol=1e-12).minimize(net)
    if res.converged:
        assert min_eig(res.network) > -1e-8, "converged to a saddle point"
    else:
        assert ("no convergence" in res.message or "not a minimum" in res.message) and len(res.stats["shifts"]) > 0


@pytest.mark.parametrize("path", ["fire", "equilibrator-fallback"])
def test_saddle_is_never_returned_as_an_equilibrium(path):
    from agf_net.run import Equilibrator

    net = compressed_ring()
    if path == "fire":
        res = FIRESolver(ftol=1e-12).minimize(net)
        out = res.network if res.converged else None
    else:
        try:
            out, _ = Equilibrator("newton", 1e-12)(net)
        except ConvergenceError:
            out = None
    assert out is None or min_eig(out) > -1e-8, "a saddle was returned as an equilibrium"


def test_newton_maxiter_one_is_not_converged(constricted):
    net, _ = constricted
    res = NewtonSolver(ftol=1e-12, maxiter=1).minimize(net)
    assert not res.converged
    assert "no convergence in 1 Newton iterations" in res.message
    assert res.iterations == 1 and res.max_force > 1e-12
    assert true_max_force(res.network) == pytest.approx(res.max_force, rel=1e-9)


def test_newton_raise_on_failure(constricted):
    net, _ = constricted
    with pytest.raises(ConvergenceError) as err:
        relax(net, method="newton", ftol=1e-12, maxiter=1, raise_on_failure=True)
    assert not err.value.result.converged


def test_one_step_linear_solver_is_honest(constricted):
    net, _ = constricted
    res = OneStepSolver(ftol=1e-12).minimize(net)
    assert res.iterations == 1
    assert not res.converged and "approximate" in res.message
    assert true_max_force(res.network) == pytest.approx(res.max_force, rel=1e-9) and res.max_force > 1e-12


# ---------------------------------------------------------------------------------------------
# non-finite input: two disks on the same spot (r = 0, the pair direction is undefined)
@pytest.fixture(scope="module")
def coincident(eq):
    net, m0 = eq
    pos = net.pos.copy()
    a, b = net.bonds[0]
    pos[b] = pos[a]
    return net.with_positions(pos), m0


def _relax_quiet(net, method, m0, ftol=1e-10):
    """The solver object itself (relax() refuses coincident disks before any solver runs)."""
    from agf_net.solvers import make_solver

    kw = {"masses": m0, "maxsteps": 2000} if method == "md" else {"maxsteps": 2000} if method == "fire" else {}
    with np.errstate(all="ignore"):
        return make_solver(method, ftol=ftol, **kw).minimize(net)


@pytest.mark.parametrize("method", ["newton", "fire", "md", "linear"])
def test_coincident_disks_are_never_called_converged(coincident, method):
    net, m0 = coincident
    with pytest.raises(InputError, match="same position"):
        relax(net, method=method)
    res = _relax_quiet(net, method, m0)
    assert not res.converged
    assert not np.isfinite(res.max_force)  # the residual is reported as what it is


@pytest.mark.parametrize("method", ["newton", "fire", "md", "linear"])
def test_coincident_disks_message_names_the_problem(coincident, method):
    net, m0 = coincident
    res = _relax_quiet(net, method, m0)
    assert res.message and "converged" != res.message and res.message != "already at equilibrium"


# ---------------------------------------------------------------------------------------------
# the run loop never proceeds from a state that is not an equilibrium
def test_equilibrator_fallback_is_recorded(constricted):
    """A primary method that fails (FIRE capped at 5 steps) triggers the recorded fallback."""
    from agf_net.run import Equilibrator

    net, _ = constricted
    eqr = Equilibrator("fire", 1e-12, options={"maxsteps": 5})
    out, stress = eqr(net)
    assert len(eqr.fallbacks) == 1
    fb = eqr.fallbacks[0]
    assert fb["method"] == "fire" and "no convergence in 5 FIRE steps" in fb["failure"] and fb["converged"]
    assert true_max_force(out) <= 1e-12
    np.testing.assert_allclose(stress, mech.particle_stress(out), atol=1e-12)
    assert eqr.stats()["fallbacks"] == eqr.fallbacks


def test_equilibrator_raises_when_fallback_fails_too(coincident):
    from agf_net.run import Equilibrator

    net, _ = coincident
    eqr = Equilibrator("newton", 1e-12)
    with np.errstate(all="ignore"), pytest.raises(ConvergenceError) as err:
        eqr(net)
    assert "max|F| = nan" in str(err.value)
    assert len(eqr.fallbacks) == 1 and not eqr.fallbacks[0]["converged"]


def test_equilibrator_escapes_a_saddle_and_records_it():
    """The run's equilibrator never hands on a saddle: it escapes it (recorded) or refuses."""
    from agf_net.run import Equilibrator

    net = compressed_ring()
    eq = Equilibrator("fire", 1e-12)
    try:
        out, _ = eq(net)
    except ConvergenceError:
        assert eq.fallbacks and not eq.fallbacks[-1]["converged"]
        return
    assert min_eig(out) > -1e-8
    assert any("saddle" in f["failure"] for f in eq.fallbacks)


def test_certificate_allows_the_curvature_of_a_residual_near_a_mechanism(monkeypatch):
    """A ring of unit disks at rest spacing is a minimum with zero modes (transverse zig-zags
    cost only quartic energy).  Moving one disk by e along the ring leaves max|F| = 2e and
    a negative eigenvalue -sqrt(3) e: the residual of an end point that stopped at
    ftol ~ 2e next to that minimum, not a saddle.  The certificate allows curvatures down
    to -CURVATURE_PER_FORCE max|F|, and still rejects the compressed ring's saddle."""
    from agf_net.solvers import newton
    from agf_net.solvers.result import MinimizeResult

    n, e = 8, 1e-6
    pos = np.column_stack([np.arange(n, dtype=float), np.full(n, 1.0)])
    pos[0, 0] += e
    bonds = np.sort(np.array([[i, (i + 1) % n] for i in range(n)]), axis=1)
    net = Network(pos, np.ones(n), bonds, Box([float(n), 5.0], (True, False)))
    E, F = mech.energy_forces(net.pos, net, mech.PairList(net))
    f = mech.max_force(F)
    assert f == pytest.approx(2 * e, rel=1e-6)
    assert min_eig(net) == pytest.approx(-np.sqrt(3) * e, rel=1e-3)
    res = MinimizeResult(net, E, f, 1, True, "converged", [f], "md", {})
    assert NewtonSolver().certify(res) and res.stats["certified"]
    with monkeypatch.context() as m:  # without the residual's slack the same state is a "saddle"
        m.setattr(newton, "CURVATURE_PER_FORCE", 0.0)
        assert not NewtonSolver().certify(res)
    # the compressed ring's straight state (forces ~ 0 by symmetry, curvature -0.2-ish): a saddle
    ring = compressed_ring()
    straight = ring.with_positions(np.column_stack([0.8 * np.arange(6), np.full(6, 1.0)]))
    E, F = mech.energy_forces(straight.pos, straight, mech.PairList(straight))
    f = mech.max_force(F)
    assert f < 1e-12 and min_eig(straight) < -0.1
    res = MinimizeResult(straight, E, f, 1, True, "converged", [f], "md", {})
    assert not NewtonSolver().certify(res)


def test_fallback_from_a_stationary_saddle_does_not_loop():
    """Newton from a certified saddle takes no step; the fallback's first stage must stop there
    (it looped for ever when a block that ended early still counted as progress)."""
    from agf_net.solvers import _continue_newton, fallback

    net = compressed_ring()
    at_saddle = relax(net, method="fire")
    assert not at_saddle.converged and "saddle" in at_saddle.message
    res, done = _continue_newton(at_saddle.network, at_saddle, 1e-12)
    assert done == 0 and not res.converged and "not a minimum" in res.message
    out, record = fallback(net, at_saddle, 1e-12)
    assert record["continued_iterations"] == 0 and record["fallback"] == "fire(1e-6) + newton"
    assert not out.converged and not record["converged"]


@pytest.mark.parametrize("scale", [1.0, 1e4])
def test_the_certificate_slack_does_not_depend_on_the_unit_of_length(scale):
    """The straight ring of four disks compressed by 3e-5, a saddle (transverse curvature
    -strain / d^2), with a residual force of 0.9e-12: certified as a minimum nowhere.
    With the slack 10 max|F| (no length in it) the ring in units 1e4 times larger passed
    (eigenvalue -1.2e-12 against a slack of 9e-12; a helper's find); the slack is now
    10 max|F| / d_max, so the rule is the same in any unit."""
    from agf_net.solvers.result import MinimizeResult

    s = 1 - 3e-5
    box = Box([4 * s * scale, 6.0 * scale], (True, False))
    pos = scale * np.array([[0.5 + s * k, 1.0] for k in range(4)])
    pos[1, 0] += 0.45e-12 * scale * scale
    net = Network(pos, scale * np.ones(4), [[0, 1], [1, 2], [2, 3], [0, 3]], box)
    E, F = mech.energy_forces(net.pos, net, mech.PairList(net))
    f = mech.max_force(F)
    assert f == pytest.approx(0.9e-12, rel=1e-2, abs=0)  # the same residual force in both units
    assert min_eig(net) * scale**2 == pytest.approx(-1.2e-4, rel=0.1)  # the same saddle in both units
    res = MinimizeResult(net, E, f, 1, True, "converged", [f], "md", {})
    assert not NewtonSolver().certify(res)


def test_fallback_starts_from_the_input_where_the_method_went_uphill(net64):
    """A failed method whose end point lies above the input's energy (a diverged FIRE or MD)
    is not where the fallback starts: the input is (its record says which). From the relaxed
    default-like network the continued Newton then needs at most one iteration; from the
    uphill point (every disk kicked by 0.05) it would need many."""
    from agf_net.solvers import fallback, relax
    from agf_net.solvers.result import MinimizeResult

    eq = relax(net64).network
    kicked = eq.with_positions(eq.pos + 0.05 * np.random.default_rng(3).standard_normal(eq.pos.shape))
    E, F = mech.energy_forces(kicked.pos, kicked, mech.PairList(kicked))
    failed = MinimizeResult(kicked, E, mech.max_force(F), 10, False, "diverged", [], "fire", {})
    res, record = fallback(eq, failed, 1e-12)
    assert res.converged and record["start"] == "input" and record["continued_iterations"] <= 1
    np.testing.assert_allclose(res.network.pos, eq.pos, atol=1e-9)
    downhill = MinimizeResult(kicked, -1.0, mech.max_force(F), 10, False, "stalled", [], "fire", {})
    res, record = fallback(eq, downhill, 1e-12)  # (an energy below the input's: its end point is kept)
    assert record["start"] == "failed end point" and record["continued_iterations"] > 1
