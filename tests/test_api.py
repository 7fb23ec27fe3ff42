"""The Python API's contracts: immutable networks, checked arguments, one-line errors.

Found by a library walkthrough: each case here used to be accepted silently, give a wrong
answer, or fail deep inside NumPy.
"""
import numpy as np
import pytest

import agf_net
from agf_net import Box, InputError, Network, build_bonds, constrict, particle_stress, relax


def two_disks(**kw):
    return Network([[1.0, 1.0], [1.8, 1.0]], [1.0, 1.0], np.zeros((0, 2), int), Box([10.0, 10.0]), **kw)


def test_networks_own_read_only_arrays():
    P = np.array([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0]])
    net = Network(P, np.ones(3), [[0, 1], [1, 2]], Box([10.0, 10.0]))
    P[0, 0] = 9.0  # the caller's array is not the network's
    assert net.pos[0, 0] == 1.0 and not np.shares_memory(net.pos, P)
    c = constrict(net, [0], 0.6)
    for a in (net.pos, net.diam, net.bonds, c.pos, c.diam):
        assert not a.flags.writeable
    with pytest.raises(ValueError):
        c.pos[0, 0] += 0.1
    net.meta["tag"] = 1
    assert "tag" not in c.meta  # a derived network has its own meta dict
    moved = net.with_positions(P)
    P[1, 0] = 7.0
    assert moved.pos[1, 0] == 2.0 and moved.pos[0, 0] == 9.0


@pytest.mark.parametrize("make,word", [
    (lambda: Network(np.zeros((6, 2)) + np.arange(6)[:, None], np.ones(6), np.array([[0, 1, 2], [3, 4, 5]]),
                     Box([20.0, 20.0])), "shape (M, 2)"),
    (lambda: Network(np.zeros((6, 2)) + np.arange(6)[:, None], np.ones(6), np.array([0, 1, 2]),
                     Box([20.0, 20.0])), "shape (M, 2)"),
    (lambda: Network([[0, 0], [2, 0]], [1, 1], [[0, 1]], [10, 10]), "agf_net.Box"),
    (lambda: Box([-1, 3]), "finite and positive"),
    (lambda: Box([1, 2, 3]), "two numbers"),
    (lambda: Box([1, 2], periodic="xy"), "two booleans"),
    (lambda: build_bonds([[0, 0], [1, 0]], [1.0], Box([10.0, 10.0])), "diam (N,)"),
    (lambda: relax(np.zeros((2, 2))), "expects an agf_net.Network"),
    (lambda: relax(two_disks(), ftol="1e-8"), "positive number"),
    (lambda: relax(two_disks(), ftol=np.float32(0.0)), "positive number"),
    (lambda: relax(two_disks(), skin=-0.5), "skin"),
    (lambda: relax(two_disks(), maxiter=-1), "maxiter"),
    # (a helper's audit: these were a TypeError, an OverflowError, silently cut or parsed)
    *[(lambda m=m, v=v: relax(two_disks(), method=m, maxiter=v), "maxiter")
      for m in ("newton", "lbfgs", "fire", "md") for v in (float("inf"), float("nan"), 1.5, "10", True)],
    *[(lambda m=m: relax(two_disks(), method=m, foo=1), f"unknown option 'foo' for method '{m}'")
      for m in ("newton", "lbfgs", "fire", "md", "linear")],
    (lambda: agf_net.solvers.make_solver("fire", bogus=1), "unknown option 'bogus'"),
    (lambda: relax(two_disks(), method="linear", chord=True), "chord does not apply"),
    # (the same audit: NumPy / SciPy errors, an AttributeError, an all-NaN Hessian, silent truncation)
    (lambda: build_bonds([[0, 0], [1, 0]], [1.0, -1.0], Box([10.0, 10.0])), "diam must be positive"),
    (lambda: build_bonds([[0, 0], [1, 0]], [1.0, 0.0], Box([10.0, 10.0])), "diam must be positive"),
    (lambda: build_bonds([[0, np.nan], [1, 0]], [1.0, 1.0], Box([10.0, 10.0])), "finite"),
    (lambda: particle_stress("x"), "expects an agf_net.Network"),
    (lambda: agf_net.hessian(Network([[1, 1], [1, 1], [3, 3]], np.ones(3), [[0, 1]], Box([10, 10]))),
     "same position"),
    (lambda: agf_net.analysis.percolation.unwrap_component(two_disks(), [0.5, 1]), "must be integers"),
    (lambda: agf_net.analysis.percolation.percolation_onset(two_disks(), [0.7]), "must be integers"),
    (lambda: agf_net.analysis.percolation.percolation_onset(two_disks(), [1], [1.5]), "must be integers"),
    (lambda: constrict(two_disks(), [0.5], 0.6), "must be integers"),
    (lambda: relax(two_disks(), max_step=-1.0), "max_step"),
    (lambda: relax(two_disks(), backend="mkl"), "backend"),
    (lambda: relax(two_disks(), method="linear", maxiter=5), "exactly one step"),
    (lambda: relax(two_disks(), method="lbfgs", memory=0), "memory"),
    (lambda: agf_net.mechanics.PairList(two_disks(), skin=-0.1), "skin"),
    (lambda: relax(Network([[1, 1], [1, 1], [2, 2]], np.ones(3), [[0, 1]], Box([10, 10]))), "same position"),
    (lambda: constrict(two_disks(), [5], 0.6), "out of range"),
    (lambda: constrict(two_disks(), [0], 1.5), "(0, 1]"),
    (lambda: constrict(two_disks(), [0, 0], 0.6), "distinct"),
    (lambda: particle_stress(two_disks(), pos=np.zeros((3, 2))), "shape (2, 2)"),
    (lambda: agf_net.hessian(two_disks(), pos=np.zeros((4, 2))), "shape (2, 2)"),
    (lambda: two_disks().with_positions(np.full((2, 2), np.nan)), "NaN"),
    (lambda: relax(Network([[0.5, 1.0], [1.4, 1.0]], np.ones(2), [[0, 1]], Box([1.8, 5.0]))), "half the periodic"),
])
def test_bad_arguments_are_input_errors(make, word):
    with pytest.raises(InputError, match=word.replace("(", r"\(").replace(")", r"\)")):
        make()


def test_a_negative_skin_can_no_longer_hide_an_overlap():
    """It used to drop the overlapping pair from the list: converged, E = 0, max|F| = 0, where
    the true energy is 0.02 and max|F| = 0.2."""
    net = two_disks()
    E, F = agf_net.mechanics.net_energy_forces(net)
    assert E == pytest.approx(0.02) and np.abs(F).max() == pytest.approx(0.2)
    for skin in (-0.5, -1e-9, float("nan")):
        with pytest.raises(InputError, match="skin"):
            relax(net, skin=skin)
    res = relax(net)
    assert res.converged and res.network.pos[1, 0] - res.network.pos[0, 0] == pytest.approx(1.0)


def test_submodules_pickles_and_copies():
    """``agf_net.mechanics`` after a bare import; read-only arrays survive pickle and deepcopy."""
    import copy
    import pickle
    import subprocess
    import sys

    code = "import agf_net; print(agf_net.mechanics.__name__, agf_net.solvers.relax.__name__)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["agf_net.mechanics", "relax"]
    net = two_disks(state=np.array([1, 0]))
    for twin in (pickle.loads(pickle.dumps(net)), copy.deepcopy(net)):
        assert np.array_equal(twin.pos, net.pos) and twin.box == net.box
        for a in (twin.pos, twin.diam, twin.bonds, twin.state, twin.box.lengths):
            assert not a.flags.writeable


def test_a_small_periodic_box_gets_a_smaller_skin():
    """A ring of 3 disks in Lx = 2.7: Newton's default skin (0.6) would reach past half the box;
    it is reduced to fit (only rebuilds get more frequent), and the ring relaxes."""
    pos = np.c_[np.arange(3) * 0.9 + 0.45, np.full(3, 2.5)]
    box = Box([2.7, 5.0])
    net = Network(pos + [[0, 0.05], [0, -0.05], [0, 0.02]], np.ones(3), build_bonds(pos, np.ones(3), box), box)
    res = relax(net)
    assert res.converged and res.max_force <= 1e-12
    pl = agf_net.mechanics.PairList(net, skin=0.6)
    assert pl.skin_requested == 0.6 and 0 < pl.skin < 0.35 and 1.0 + pl.skin < 1.35


def test_stress_is_float_and_boxes_compare_by_value():
    net = Network([[0, 0], [3, 0]], [1, 1], np.zeros((0, 2), int), Box([10, 10]))
    assert particle_stress(net).dtype == np.float64  # also with no interacting pair
    assert Box([10, 10]) == Box([10.0, 10.0]) and hash(Box([10, 10])) == hash(Box([10.0, 10.0]))
    assert Box([10, 10]) != Box([10, 10], periodic=(True, True))
    b = Box([10.0, 10.0])
    assert b.image_shift(np.array([[12.0, 3.0]])).dtype == np.int64
    assert b.wrap(np.array([12.0, -3.0])).tolist() == [2.0, -3.0]  # one (2,) position
    assert b.wrap(np.array([[12.0, -3.0]]), axes=1).tolist() == [[12.0, -3.0]]  # y is free


def test_every_method_takes_maxiter_and_reports_history_from_the_start():
    from agf_net.packing import jammed_packing

    net = constrict(jammed_packing(64, np.random.default_rng(7)).network(), [3, 10], 0.6)
    f0 = agf_net.mechanics.max_force(agf_net.mechanics.net_energy_forces(net)[1])
    for method in ("newton", "fire", "md", "lbfgs"):
        res = relax(net, method, ftol=1e-10, maxiter=3)
        assert not res.converged and res.iterations <= 3 and "3" in res.message, (method, res.message)
        assert res.history[0] == pytest.approx(f0, rel=1e-12), method
    pos = 5.0 + 1.05 * np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.75 ** 0.5]])  # a stretched triangle
    chain = Network(pos, np.ones(3), [[0, 1], [0, 2], [1, 2]], Box([10.0, 10.0]))
    c0 = agf_net.mechanics.max_force(agf_net.mechanics.net_energy_forces(chain)[1])
    for method in ("newton", "fire", "md", "lbfgs"):
        done = relax(chain, method, ftol=1e-8)
        assert done.converged, (method, done.message)
        assert done.history[0] == pytest.approx(c0, rel=1e-12) and done.history[-1] == done.max_force, method
    assert relax(done.network, "lbfgs", ftol=1e-8).history == [done.max_force]  # a stationary start
    r = repr(res)
    assert "\n" not in r and "values]" in r and len(r) < 400


def test_maxiter_none_is_the_default_and_zero_takes_no_step():
    """For every method (a helper found lbfgs taking a step at maxiter = 0, and newton / lbfgs
    refusing None, which fire and md took as their default)."""
    pos = 5.0 + 1.05 * np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.75 ** 0.5]])  # a stretched triangle
    tri = Network(pos, np.ones(3), [[0, 1], [0, 2], [1, 2]], Box([10.0, 10.0]))
    for method in ("newton", "fire", "md", "lbfgs"):
        assert relax(tri, method, ftol=1e-8, maxiter=None).converged, method
        res = relax(tri, method, ftol=1e-8, maxiter=0)
        assert not res.converged and res.iterations == 0 and "in 0 " in res.message, (method, res.message)
        assert np.array_equal(res.network.pos, tri.pos), method


def test_md_out_of_steps_quotes_the_residual_it_returns(net64):
    """maxsteps not a multiple of check_every: the message's max|F| is that of the returned state
    (a helper found it quoting the last check's)."""
    net = constrict(net64, [3, 10], 0.6)
    res = relax(net, "md", maxiter=5)
    assert not res.converged and f"max|F| = {res.max_force:.3e}" in res.message, (res.max_force, res.message)


@pytest.mark.parametrize("module", ["agf_net", "agf_net.cli"])
def test_python_dash_m_offers_every_command(module):
    """``python -m agf_net`` and ``python -m agf_net.cli`` are the ``agf-net`` executable (the
    second used to know only ``relax``: the other commands registered on another module copy)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", module, "run", "--help"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("usage: agf-net run")
