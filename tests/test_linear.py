"""Linear-response variants: superposition equals a direct solve; one-step = one Newton step."""
import numpy as np
import pytest
import scipy.sparse.linalg as spla

from agf_net import mechanics as mech
from agf_net.network import ACTIVE, constrict
from agf_net.solvers import relax
from agf_net.solvers.linear import LinearElasticNetwork, OneStepSolver


@pytest.fixture(scope="module")
def reference(net64):
    from dataclasses import replace
    L = net64.box.lengths[1]
    state = np.where((net64.pos[:, 1] > 0.25 * L) & (net64.pos[:, 1] < 0.75 * L), 1, 0).astype(np.int8)
    res = relax(replace(net64, state=state))
    assert res.converged
    return res.network


def test_superposition_equals_direct_solve(reference):
    lin = LinearElasticNetwork(reference)
    picks = np.flatnonzero(reference.state == ACTIVE)[:4]
    diam = reference.diam.copy()
    diam[picks] *= 0.6
    pos = lin.respond(diam)
    # direct: total load = sum of single-disk loads, one solve of the full (unpinned) system with
    # the translation modes removed by least squares
    total = sum(lin.load(int(k), float(diam[k])) for k in picks)
    plist = mech.PairList(reference)
    _, _, _, on = mech._geometry(reference.pos, reference, plist)
    pat = mech.HessianPattern(plist.i[on], plist.j[on], reference.n, lower=False)
    H = pat.assemble(mech.pair_stiffness(reference.pos, reference, plist)[on]).toarray()
    u, *_ = np.linalg.lstsq(H, total.ravel(), rcond=None)
    u = u.reshape(-1, 2)
    du = (pos - reference.pos) - u
    du -= du.mean(axis=0)  # the pinned solution differs by a rigid translation only
    assert np.abs(du).max() < 1e-9
    # H0 u = f holds for the superposed response
    uu = (pos - reference.pos).ravel()
    np.testing.assert_allclose(H @ uu, total.ravel(), atol=1e-9)


def test_single_load_is_the_force_imbalance_at_reference(reference):
    """A constriction's load equals the force the full model feels at the reference positions."""
    lin = LinearElasticNetwork(reference)
    k = int(np.flatnonzero(reference.state == ACTIVE)[0])
    c = constrict(reference, [k], 0.6)
    _, F = mech.net_energy_forces(c)
    np.testing.assert_allclose(lin.load(k, c.diam[k]), F, atol=1e-12)


def test_linear_elastic_error_grows_with_constriction_strength(reference):
    k = int(np.flatnonzero(reference.state == ACTIVE)[0])
    errs = []
    for factor in (0.95, 0.8, 0.6):
        lin = LinearElasticNetwork(reference)
        c = constrict(reference, [k], factor)
        pos = lin.respond(c.diam)
        exact = relax(c).network
        u = exact.pos - pos
        u -= u.mean(axis=0)
        errs.append(np.abs(u).max())
    assert errs[0] < errs[1] < errs[2]
    # the error of the linearisation is second order in the size change: ~(1 - factor)^2
    ratio = (errs[1] / errs[0]) / ((0.2 / 0.05) ** 2)
    assert 0.2 < ratio < 5.0, errs


def test_one_step_solver_is_one_newton_step(reference):
    k = int(np.flatnonzero(reference.state == ACTIVE)[1])
    c = constrict(reference, [k], 0.6)
    res = OneStepSolver().minimize(c)
    assert res.iterations == 1 and not res.converged
    assert 1e-4 < res.max_force < res.history[0]  # better than nothing, far from exact
    # the step solves H p = F at the start (pinned system)
    plist = mech.PairList(c)
    H = mech.hessian(c, plist=plist).toarray()
    _, F = mech.net_energy_forces(c)
    p = (res.network.pos - c.pos).ravel()
    r = H @ p - F.ravel()
    assert np.abs(r).max() < 1e-9


def test_linear_elastic_network_with_an_exact_zero_mode(reference):
    """A disk hanging on one unstressed bond makes the reference Hessian singular: the network is
    still built (floppy shift / zero-mode floor, recorded) and its response stays finite and small."""
    from dataclasses import replace

    from agf_net.network import Network

    top = int(np.argmax(reference.pos[:, 1]))
    d = 0.5 * (reference.diam[top] + 1.0)
    new = reference.pos[top] + np.array([0.0, d])  # bond exactly at rest length: zero mode
    hung = Network(np.vstack([reference.pos, new]), np.append(reference.diam, 1.0),
                   np.vstack([reference.bonds, [[top, reference.n]]]), reference.box)
    hung = replace(hung, state=np.append(reference.state, 0).astype(np.int8))
    eq = relax(hung)
    assert eq.converged
    lin = LinearElasticNetwork(eq.network)
    diam = eq.network.diam.copy()
    k = int(np.flatnonzero(eq.network.state == ACTIVE)[0])
    diam[k] *= 0.9
    pos = lin.respond(diam)
    assert np.all(np.isfinite(pos)) and np.abs(pos - eq.network.pos).max() < 0.5
