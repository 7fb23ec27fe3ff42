"""One BLAS thread in every solver entry point: results independent of the thread count.

NumPy's bundled OpenBLAS splits dot products of more than 10,000 elements between
threads (other partial sums, other last bits), which made Newton equilibria at
N > 5000 depend on ``OPENBLAS_NUM_THREADS``.
"""
import numpy as np
import pytest

from agf_net import blas
from agf_net.box import Box
from agf_net.network import Network, build_bonds


def _threads():
    handles = blas._openblas_handles()
    return [int(get()) for get, _ in handles]


@pytest.fixture
def two_threads():
    """The bundled OpenBLAS set to 2 threads (skipped where it cannot have 2)."""
    handles = blas._openblas_handles()
    if not handles:
        pytest.skip("no bundled OpenBLAS found (other BLAS build)")
    old = _threads()
    for _, set_ in handles:
        set_(2)
    if any(k != 2 for k in _threads()):
        for (_, set_), k in zip(handles, old):
            set_(k)
        pytest.skip("OpenBLAS cannot use 2 threads on this machine")
    yield
    for (_, set_), k in zip(handles, old):
        set_(k)


def test_single_threaded_sets_and_restores(two_threads):
    with blas.single_threaded():
        assert set(_threads()) == {1}
        with blas.single_threaded():  # nested
            assert set(_threads()) == {1}
        assert set(_threads()) == {1}
    assert set(_threads()) == {2}


def test_long_dot_products_are_thread_independent_inside(two_threads):
    rng = np.random.default_rng(3)
    x = rng.standard_normal(40001) * 10.0 ** rng.uniform(-8, 8, 40001)  # sums that depend on the order
    y = rng.standard_normal(40001)
    with blas.single_threaded():
        inside = float(x @ y)
    two = float(x @ y)
    handles = blas._openblas_handles()
    for _, set_ in handles:
        set_(1)
    one = float(x @ y)
    for _, set_ in handles:
        set_(2)
    if two == one:
        pytest.skip("this OpenBLAS gives the same sum with 2 threads: nothing to tell apart")
    assert inside == one


def test_blocks_overlapping_in_two_threads(two_threads):
    """A enters, B enters, A leaves: B must still run on one thread, and the counts come back
    only when B leaves (each block restoring its own saved counts undid the other's)."""
    import threading

    a_in, b_in, a_out, b_check = (threading.Event() for _ in range(4))
    seen = {}

    def a():
        with blas.single_threaded():
            a_in.set()
            b_in.wait(10)
        a_out.set()

    def b():
        a_in.wait(10)
        with blas.single_threaded():
            b_in.set()
            a_out.wait(10)
            seen["b_after_a_left"] = _threads()
        seen["after_both"] = _threads()

    ta, tb = threading.Thread(target=a), threading.Thread(target=b)
    ta.start(), tb.start()
    ta.join(20), tb.join(20)
    assert set(seen["b_after_a_left"]) == {1}
    assert set(seen["after_both"]) == {2}


def _tiny():
    pos = np.array([[0.5, 2.0], [1.5, 2.1], [2.5, 2.0]])
    box = Box([3.0, 6.0])
    return Network(pos, np.ones(3), build_bonds(pos, np.ones(3), box), box)


def test_entry_points_run_single_threaded(two_threads, monkeypatch):
    from agf_net import check, solvers
    from agf_net.solvers.newton import NewtonSolver

    seen = []
    original = NewtonSolver.minimize

    def recording(self, net):
        seen.append(tuple(_threads()))
        return original(self, net)

    monkeypatch.setattr(NewtonSolver, "minimize", recording)
    solvers.relax(_tiny())
    check.check_equilibrium(solvers.relax(_tiny()).network)
    assert seen and all(set(s) == {1} for s in seen)
    assert set(_threads()) == {2}  # restored after each call


def test_cli_and_protocol_entry_points_are_wrapped(two_threads, monkeypatch, tmp_path):
    """``agf-net`` commands, sweep workers and ``run_protocol`` run under the guard."""
    from agf_net import cli, io, run, sweep

    seen = []
    monkeypatch.setattr(run, "Equilibrator", lambda *a, **k: (seen.append(tuple(_threads())),
                                                              (_ for _ in ()).throw(RuntimeError("stop")))[1])
    net = _tiny()
    net = Network(net.pos, net.diam, net.bonds, net.box, state=np.array([0, 1, 0]))
    scene = {"activity": {"constriction_factor": 0.6},
             "run": {"seed": 0, "solver": "newton", "ftol": 1e-12, "snapshots": [], "n_target": 1}}
    with pytest.raises(RuntimeError):
        run.run_protocol(net, scene)
    assert seen == [(1,) * len(_threads())]
    # the Dask task: stopped at its first step, which must see one thread
    seen.clear()

    def first_step(scene):
        seen.append(tuple(_threads()))
        raise RuntimeError("stop")

    monkeypatch.setattr(run, "initial_network", first_step)
    with pytest.raises(RuntimeError):
        sweep.run_group([{"id": "x", "scene": scene}], [], str(tmp_path))
    assert seen == [(1,) * len(_threads())] and set(_threads()) == {2}
    # the command line: relax a file under two threads outside
    io.save_network(_tiny(), tmp_path / "in.npz")
    seen.clear()
    from agf_net.solvers.newton import NewtonSolver

    original = NewtonSolver.minimize
    monkeypatch.setattr(NewtonSolver, "minimize",
                        lambda self, n: (seen.append(tuple(_threads())), original(self, n))[1])
    assert cli.main(["relax", str(tmp_path / "in.npz"), "--out", str(tmp_path / "out.npz")]) == 0
    assert seen and all(set(s) == {1} for s in seen)


def test_kernels_name_the_openblas_core_that_was_chosen():
    """``kernels`` reads the bundled libraries themselves: a core forced by ``OPENBLAS_CORETYPE``
    before they load is the one reported (for NumPy's and SciPy's copies alike)."""
    import json
    import os
    import platform
    import subprocess
    import sys

    here = blas.kernels()
    if not here:
        pytest.skip("no bundled OpenBLAS found (not the NumPy/SciPy wheels)")
    if platform.machine() not in ("x86_64", "AMD64"):
        pytest.skip("Nehalem is an x86-64 core type")
    code = "import json; from agf_net.blas import kernels; print(json.dumps(kernels()))"
    env = {**os.environ, "OPENBLAS_CORETYPE": "Nehalem"}  # SSE4.2: any x86-64 CPU since 2008
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    forced = json.loads(out.stdout)
    assert set(forced) == set(here) and set(forced.values()) == {"Nehalem"}


def test_block_in_a_second_thread_after_the_main_thread(two_threads):
    """A block entered from another thread, after one in the main thread, runs on one thread.

    threadpoolctl 3.8 lets only the first live thread that set OpenBLAS's count change it, so
    limiting the wheels' OpenBLAS through it did nothing in the second thread (where it is
    installed; without it this is the plain path)."""
    import threading

    with blas.single_threaded():
        pass
    seen = {}

    def worker():
        with blas.single_threaded():
            seen["inside"] = _threads()

    t = threading.Thread(target=worker)
    t.start(), t.join(20)
    assert set(seen["inside"]) == {1}
    assert set(_threads()) == {2}


class _FakeLib:
    def __init__(self, path, user_api="blas"):
        self.filepath, self.user_api = path, user_api


class _FakeController:
    """threadpoolctl's controller as far as single_threaded uses it."""

    def __init__(self, paths):
        self.lib_controllers = [_FakeLib(p) for p in paths] + [_FakeLib("/x/libgomp.so", "openmp")]
        self.selected, self.restored = None, 0

    def select(self, filepath):
        self.selected = list(filepath)
        return self

    def limit(self, limits):
        assert limits == 1
        return self

    def restore_original_limits(self):
        self.restored += 1


def test_threadpoolctl_sets_only_the_other_blas_libraries(two_threads, monkeypatch):
    fake = _FakeController(sorted(blas._openblas_paths()) + ["/usr/lib/libopenblas.so.0"])
    monkeypatch.setattr(blas, "_threadpool_controller", lambda: fake)
    with blas.single_threaded():
        assert set(_threads()) == {1}  # the wheels' copies through their own functions
        assert fake.selected == ["/usr/lib/libopenblas.so.0"]
        assert fake.restored == 0
    assert fake.restored == 1
    assert set(_threads()) == {2}
    only_bundled = _FakeController(sorted(blas._openblas_paths()))
    monkeypatch.setattr(blas, "_threadpool_controller", lambda: only_bundled)
    with blas.single_threaded():
        assert set(_threads()) == {1}
    assert only_bundled.selected is None  # nothing else to limit: threadpoolctl not asked
