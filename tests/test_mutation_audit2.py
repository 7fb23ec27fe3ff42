"""Tests from the thirty-third session's mutation audit (a helper's 83 mutants of the code at
d47ce8c: 33 survived the suite, 29 of them real gaps; each test here fails on its mutant, named
in its docstring as "kills ...")."""
import json
import math
import warnings

import numpy as np
import pytest
from conftest import random_network
from test_stability_paths import compressed_ring

SWEEP = """
[sweep]
metrics_n = {metrics}
[base]
packing = {{ n = 64, seed = 7 }}
run = {{ n_target = 6 }}
[grid]
"run.seed" = [0, 1]
"""


class _RunStarted(Exception):
    pass


def _no_runs(monkeypatch):
    """Make any attempt to compute a run raise _RunStarted: the sweep's first step towards a local
    Dask cluster (nothing imports Dask, nothing starts, while no run is to be done)."""
    import agf_net.sweep as sweep_mod

    def refuse():
        raise _RunStarted
    monkeypatch.setattr(sweep_mod, "_registered_clusters", refuse)


def _prefilled_sweep(tmp_path, metrics_now, record):
    """A sweep file at ``metrics_now`` and a sweep directory whose runs/ holds, for each of its
    runs, ``record(run_id)`` (a hand-made run result)."""
    from agf_net.sweep import load_sweep

    tmp_path.mkdir(parents=True, exist_ok=True)
    p = tmp_path / "s.toml"
    p.write_text(SWEEP.format(metrics=metrics_now))
    out = tmp_path / "out"
    (out / "runs").mkdir(parents=True)
    for item in load_sweep(p)["runs"]:
        (out / "runs" / f"{item['id']}.json").write_text(json.dumps(record(item)))
    return p, out


def _row(item, n, n_final=6):
    return {"run_id": item["id"], **item["params"], "n_requested": n, "n_constricted": n, "n_final": n_final}


def test_sweep_reuses_runs_measured_at_a_superset_of_metrics_n(tmp_path, monkeypatch):
    """Runs measured at metrics_n = [3, 6] cover a sweep file at [3]: nothing is run again, and
    the table holds just the n = 3 rows (kills covered = wanted >= measured)."""
    from agf_net.sweep import sweep

    _no_runs(monkeypatch)
    p, out = _prefilled_sweep(tmp_path, "[3]", lambda item: {
        "run_id": item["id"], "params": item["params"], "metrics_n": [3, 6],
        "rows": [_row(item, 3), _row(item, 6)]})
    summary = sweep(p, out, workers=1, progress=False)
    assert summary["ran"] == 0 and summary["skipped"] == 2 and summary["rows"] == 2
    table = (out / "table.csv").read_text().splitlines()
    assert len(table) == 3 and all(",3," in line for line in table[1:])


def test_sweep_redoes_a_legacy_run_that_ended_at_a_requested_n_without_its_row(tmp_path, monkeypatch):
    """A result written before metrics_n was recorded covers n only if it has its row or ended
    below n: a run that ended at n_final = 4 with rows at n = 3 only was measured at other n, so a
    sweep at [3, 4] runs it again (kills ``n >= n_final``)."""
    from agf_net.sweep import sweep

    _no_runs(monkeypatch)
    p, out = _prefilled_sweep(tmp_path, "[3, 4]", lambda item: {
        "run_id": item["id"], "params": item["params"], "rows": [_row(item, 3, n_final=4)]})
    with pytest.warns(RuntimeWarning, match="measured at other n"), pytest.raises(_RunStarted):
        sweep(p, out, workers=1, progress=False)
    # and one that ended below n = 5 does cover it: nothing to run
    p2, out2 = _prefilled_sweep(tmp_path / "b", "[3, 5]", lambda item: {
        "run_id": item["id"], "params": item["params"], "rows": [_row(item, 3, n_final=4)]})
    assert sweep(p2, out2, workers=1, progress=False)["ran"] == 0


def test_two_sweeps_on_one_directory_exclude_each_other(tmp_path, monkeypatch, capsys):
    """The lock a running sweep holds refuses a second sweep on the same --out, whatever kind of
    lock the two take (kills a shared flock, LOCK_SH, which two sweeps would both get)."""
    from agf_net.cli import main
    from agf_net.sweep import _exclusive

    _no_runs(monkeypatch)
    p = tmp_path / "s.toml"
    p.write_text(SWEEP.format(metrics="[3]"))
    out = tmp_path / "out"
    (out / "runs").mkdir(parents=True)
    with _exclusive(out):  # the first sweep, running
        assert main(["sweep", str(p), "--out", str(out), "--workers", "1", "--quiet"]) == 2
    assert "another sweep is running" in capsys.readouterr().err


def test_a_groups_packing_time_is_charged_to_its_first_run_only(tmp_path):
    """Runs sharing a packing: ``seconds_packing`` is the packing's time on the group's first run
    and 0 on the others (kills ``shared = t_pack`` for every run, which multiplies it)."""
    from agf_net.sweep import load_sweep, packing_key, run_group

    p = tmp_path / "s.toml"
    p.write_text(SWEEP.format(metrics="[1]").replace("n_target = 6", "n_target = 1")
                 .replace("seed = 7 }", "seed = 7, energy_window = [5e-6, 1e-5] }"))  # a quick packing
    spec = load_sweep(p)
    runs = spec["runs"]
    assert len({packing_key(r["scene"]) for r in runs}) == 1  # one group
    (tmp_path / "runs").mkdir()
    assert sorted(run_group(runs, spec["metrics_n"], str(tmp_path))) == sorted(r["id"] for r in runs)
    rows = [json.loads((tmp_path / "runs" / f"{r['id']}.json").read_text())["rows"][0] for r in runs]
    assert rows[0]["seconds_packing"] > 0 and rows[1]["seconds_packing"] == 0.0


def test_metrics_n_may_include_zero_the_initial_state(tmp_path):
    """'sweep.metrics_n' is a list of non-negative integers: n = 0 (the initial equilibrium) is
    accepted, -1 is not (kills ``v > 0``)."""
    from agf_net.errors import InputError
    from agf_net.sweep import load_sweep

    p = tmp_path / "s.toml"
    p.write_text(SWEEP.format(metrics="[3, 0, 3]"))
    assert load_sweep(p)["metrics_n"] == [0, 3]
    p.write_text(SWEEP.format(metrics="[-1]"))
    with pytest.raises(InputError, match="metrics_n"):
        load_sweep(p)


def _chain(states):
    """A row of len(states) touching unit disks (free box), with the given states."""
    from agf_net.box import Box
    from agf_net.network import Network

    n = len(states)
    pos = np.column_stack([np.arange(n, dtype=float), np.zeros(n)])
    bonds = np.column_stack([np.arange(n - 1), np.arange(1, n)])
    return Network(pos, np.ones(n), bonds, Box([100.0, 100.0], [False, False]),
                   state=np.array(states, dtype=np.int8))


def test_the_target_counts_the_already_constricted_disks():
    """``run.n_target`` counts constricted disks: with 3 active and 2 already constricted, 5 is
    reachable and 6 is not (kills ``nt > active``, which refused 4 and 5)."""
    from agf_net.errors import TargetError
    from agf_net.run import check_target
    from agf_net.scene import load_scene

    net = _chain([1, 1, 1, 2, 2, 0])
    for nt in (1, 3, 4, 5):
        check_target(load_scene(None, {"packing": {"n": 64}, "run": {"n_target": nt}}), net)
    with pytest.raises(TargetError, match="exceeds the 3 active disks"):
        check_target(load_scene(None, {"packing": {"n": 64}, "run": {"n_target": 6}}), net)


def _scene(**run_and_activity):
    from agf_net.scene import load_scene

    rn = {k: v for k, v in run_and_activity.items() if k in ("n_target", "snapshots", "max_steps", "seed", "solver")}
    ac = {k: v for k, v in run_and_activity.items() if k in ("alpha", "beta")}
    return load_scene(None, {"packing": {"n": 64}, "run": rn, "activity": ac})


def _frozen(net):
    """An ``equilibrate`` for run_protocol that takes every state as it is, stress 0: the
    protocol's bookkeeping without mechanics."""
    return net, np.zeros(net.n)


def test_a_snapshot_at_n_target_is_taken_when_one_step_overshoots_it():
    """beta = 0 and a huge alpha give P = 1: all four active disks constrict in the first step
    (n = 0 -> 4).  The requested snapshot n = 2 = n_target is the first state at n >= 2, as every
    other requested snapshot is (kills ``s < n_target``, which dropped it)."""
    from agf_net.run import run_protocol

    res = run_protocol(_chain([1, 1, 1, 1, 0]), _scene(n_target=2, snapshots=[1, 2], beta=0.0, alpha=1e6),
                       equilibrate=_frozen)
    assert res.final.n == 4 and res.steps == 1
    assert sorted(res.snapshots) == [0, 1, 2, 4]
    assert res.snapshots[2].network is res.final.network


def test_no_event_happens_after_max_steps():
    """``run.max_steps`` caps the protocol steps: no event is at a step beyond it and the run's
    step count never exceeds it, whatever the draws (kills ``steps + idle > max_steps``, which let
    an event happen at step max_steps + 1)."""
    from agf_net.run import run_protocol

    net = _chain([1] * 6)
    seen_stop = False
    for seed in range(60):
        res = run_protocol(net, _scene(n_target=6, max_steps=2, seed=seed, beta=0.0, alpha=0.6),
                           equilibrate=_frozen)
        assert res.steps <= 2 and all(e.step <= 2 for e in res.events), seed
        seen_stop |= res.stop_reason == "max_steps reached"
    assert seen_stop


def test_md_masses_come_from_the_initial_diameters(monkeypatch):
    """The paper's MD masses are those of the unconstricted disks: a run starting from a state
    with a constricted disk (diameter 0.6 of its initial 1) gives its equilibrator the masses of
    diameter 1 (kills masses from the current diameters)."""
    import agf_net.run as run_mod
    from agf_net.solvers.md import default_masses

    class Captured(Exception):
        pass

    def spy(method, ftol, options=None, exact_end=False):
        raise Captured(options)

    monkeypatch.setattr(run_mod, "Equilibrator", spy)
    net = _chain([0, 2, 1, 1])
    net = net.__class__(net.pos, np.array([1.0, 0.6, 1.0, 1.0]), net.bonds, net.box, state=net.state)
    with pytest.raises(Captured) as got:
        run_mod.run_protocol(net, _scene(n_target=2, solver="md"))
    np.testing.assert_array_equal(got.value.args[0]["masses"], default_masses(np.ones(4)))
    assert not np.array_equal(default_masses(np.ones(4)), default_masses(net.diam))


def test_stress_extremes_csv_columns_hold_each_populations_min_and_max():
    """stress_extremes.csv: ``<pop>_min`` and ``<pop>_max`` are the smallest and largest stress of
    that population, read back exactly; empty populations are blank (kills swapped columns)."""
    import csv
    import io as _io

    from agf_net.figures import population_extremes
    from agf_net.rundir import extremes_csv

    stress = np.array([0.3, -0.2, 0.1, 0.7, -0.05])
    state = np.array([1, 1, 0, 0, 1])
    rows = list(csv.DictReader(_io.StringIO(extremes_csv(
        [{"n": 0, "step": 0, **population_extremes(stress, state)}]))))
    assert rows[0]["active_min"] == repr(-0.2) and rows[0]["active_max"] == repr(0.3)
    assert rows[0]["inactive_min"] == repr(0.1) and rows[0]["inactive_max"] == repr(0.7)
    assert rows[0]["constricted_min"] == "" and rows[0]["constricted_max"] == ""


def test_out_may_not_be_a_parent_of_the_current_directory(tmp_path, monkeypatch):
    """--overwrite would delete the directory one works in: a parent of the current directory is
    refused as --out, like the current directory itself (kills the dropped ``in here.parents``)."""
    from agf_net.errors import InputError
    from agf_net.rundir import check_out_dir

    inner = tmp_path / "a" / "b"
    inner.mkdir(parents=True)
    (tmp_path / "a" / "summary.json").write_text("{}")  # looks like an agf-net result
    monkeypatch.chdir(inner)
    for out in (tmp_path / "a", tmp_path, "..", "../.."):
        with pytest.raises(InputError, match="one of its parents"):
            check_out_dir(out, overwrite=True, marker="summary.json")


def test_gsd_positions_lie_in_the_gsd_box_centred_on_zero(tmp_path):
    """HOOMD's box is centred on 0: a periodic-xy network's frame holds ``wrap(pos) - L/2`` in
    [-L/2, L/2) along both axes (kills y folded into [0, L) by ``floor(y / L)``)."""
    import gsd.hoomd

    from agf_net.box import Box
    from agf_net.io import GSDTrajectory
    from agf_net.network import Network

    rng = np.random.default_rng(3)
    L = np.array([8.0, 6.0])
    pos = rng.random((40, 2)) * L * 3 - L  # any images
    net = Network(pos, np.full(40, 0.5), np.zeros((0, 2), np.int64), Box(L, [True, True]),
                  state=np.ones(40, np.int8))
    path = tmp_path / "t.gsd"
    traj = GSDTrajectory(path, net.box)
    traj.append(net, np.zeros(40), 0, 0)
    traj.close()
    with gsd.hoomd.open(str(path), "r") as t:
        f = t[0]
        xy = f.particles.position[:, :2].astype(np.float64)
        assert np.allclose(f.configuration.box[:2], L)
    assert np.all(xy >= -L / 2 - 1e-6) and np.all(xy < L / 2 + 1e-6)
    np.testing.assert_allclose(xy, net.box.wrap(pos) - L / 2, atol=1e-5)


def test_events_of_several_disks_in_one_step_are_read_back(tmp_path):
    """Several disks constricted in one step share its ``step`` in events.csv (n still grows):
    read_events accepts equal steps, and refuses a decreasing one (kills ``b <= a``)."""
    from agf_net.errors import InputError
    from agf_net.io import read_events

    p = tmp_path / "events.csv"
    p.write_text("step,n,particle,stress,stress_max\n3,2,5,0.1,0.2\n3,2,7,0.05,0.2\n9,3,1,0.3,0.3\n")
    ev = read_events(p)  # (run_protocol gives the disks of one step the same step and n)
    assert ev["step"] == [3, 3, 9] and ev["n"] == [2, 2, 3] and ev["particle"] == [5, 7, 1]
    p.write_text("step,n,particle,stress,stress_max\n3,1,5,0.1,0.2\n2,2,7,0.05,0.2\n")
    with pytest.raises(InputError, match="'step' decreases"):
        read_events(p)


def test_platform_info_records_every_version_it_promises():
    """summary.json's ``platform``: the versions of agf-net, scikit-sparse, NumPy and SciPy, and
    the pair kernels' backend (kills a dropped key)."""
    from importlib import metadata

    import numpy
    import scipy

    import agf_net
    from agf_net import kernels
    from agf_net.rundir import platform_info

    info = platform_info()
    assert info["agf_net"] == agf_net.__version__
    assert info["scikit_sparse"] == metadata.version("scikit-sparse")
    assert info["numpy"] == numpy.__version__ and info["scipy"] == scipy.__version__
    assert info["pair_kernels"] == kernels.backend()


@pytest.mark.parametrize("name", ["a\x01b.npz", "del\x7f.npz", "esc\x1b[0m.npz", "tab\tnl\n.npz", 'q"\\.npz',
                                  "sep\u2028.npz", "emoji\U0001F600.npz"])
def test_to_toml_round_trips_any_source_name(name):
    """scene.toml is read back to the same scene whatever characters packing.source holds:
    control characters other than the named escapes too (kills emitting them raw)."""
    import tomllib

    from agf_net.scene import default_scene, to_toml

    scene = default_scene()
    scene["packing"]["source"] = name
    assert tomllib.loads(to_toml(scene))["packing"]["source"] == name


def test_scene_bounds_at_their_edges():
    """Edge values of two scene checks: the floored probability divides by 1 + beta, so
    beta = -1 is refused (kills ``beta < -1``); n_target may equal packing.n but not exceed it
    (kills ``n_target >= n``)."""
    from agf_net.errors import InputError, TargetError
    from agf_net.scene import load_scene

    with pytest.raises(InputError, match="must be > -1 for the floored"):
        load_scene(None, {"activity": {"probability": "floored", "beta": -1.0}})
    load_scene(None, {"activity": {"probability": "floored", "beta": -0.999}})
    assert load_scene(None, {"packing": {"n": 64}, "run": {"n_target": 64}})["run"]["n_target"] == 64
    with pytest.raises(TargetError):
        load_scene(None, {"packing": {"n": 64}, "run": {"n_target": 65}})


def test_disk_index_n_and_factor_zero_are_input_errors():
    """Index n is one past the last disk, refused as an InputError by every function taking disk
    indices (kills ``a.max() > n``, which let IndexError out or indexed past the end); a factor of
    0 would make a disk of diameter 0 in an unvalidated network (kills ``0.0 <= factor``)."""
    from agf_net.analysis import percolation_onset, unwrap_component
    from agf_net.errors import InputError
    from agf_net.network import constrict

    net = _chain([1, 1, 1, 0])
    for call in (lambda: constrict(net, [net.n], 0.6), lambda: constrict(net, [0, net.n], 0.6),
                 lambda: percolation_onset(net, [net.n]), lambda: unwrap_component(net, [0, net.n])):
        with pytest.raises(InputError, match="out of range"):
            call()
    assert constrict(net, [net.n - 1], 0.6).diam[-1] == 0.6
    for factor in (0.0, -0.5, 1.5):
        with pytest.raises(InputError, match="constriction factor"):
            constrict(net, [0], factor)


@pytest.mark.parametrize("method", ["lbfgs", "newton", "fire"])
def test_history_has_one_entry_per_iteration_after_the_start(method):
    """MinimizeResult.history is max|F| at the start and after every iteration: its length is
    iterations + 1 and it ends at the result's max_force, also for L-BFGS's convergence inside a
    line search (kills ``iters = len(history) - 1``)."""
    from agf_net.solvers import relax

    for seed in range(3):
        res = relax(random_network(seed=seed), method=method, ftol=1e-10)
        assert res.converged and res.iterations > 0
        assert len(res.history) == res.iterations + 1, (seed, len(res.history), res.iterations)
        assert res.history[-1] == res.max_force
    start = relax(res.network, method=method, ftol=1e-10)
    assert start.iterations == 0 and len(start.history) == 1


def test_the_suggested_ftol_is_the_round_off_reach_rounded_up():
    """A Newton failure at the forces' round-off suggests ``ftol >= X`` with X the reach
    ``ROUNDOFF_REACH * force_roundoff`` rounded *up* to two digits, so any state within reach meets
    it (kills rounding down, which suggests an ftol below the reach)."""
    from agf_net import Box, Network
    from agf_net.solvers.newton import ROUNDOFF_REACH, NewtonSolver

    for d, x0 in ((0.01, 1000.0), (0.05, 300.0), (1.0, 1000.0)):
        net = Network([[x0, 5.0], [x0 + 1.05 * d, 5.0], [x0 + 0.5 * d, 5 + 0.9 * d]], [d, d, d],
                      [[0, 1], [0, 2], [1, 2]], Box([1e4, 10.0], [True, False]))
        res = NewtonSolver(ftol=1e-17, maxiter=20).minimize(net)
        assert not res.converged and "within reach" in res.message
        reach = ROUNDOFF_REACH * res.stats["force_roundoff"]
        suggested = float(res.message.split("ftol >= ")[1].split()[0])
        assert reach <= suggested <= reach * 1.1 and suggested >= res.max_force, (reach, suggested)


def test_lbfgs_certify_false_leaves_a_saddle_uncertified():
    """``certify=False`` (the packing's quenches) skips the Cholesky certificate: the straight
    compressed ring, a stationary saddle L-BFGS reaches from a symmetric start, is then reported
    converged, and with ``certify=True`` it is not (kills certifying regardless of the flag)."""
    from agf_net import Box, Network
    from agf_net.solvers.lbfgs import LBFGSSolver

    n, a = 6, 0.8
    pos = np.column_stack([a * np.arange(n), np.full(n, 1.0)])
    pos[1, 0] += 0.05
    bonds = np.sort(np.array([[i, (i + 1) % n] for i in range(n)]), axis=1)
    ring = Network(pos, np.ones(n), bonds, Box([a * n, 5.0], (True, False)))
    plain = LBFGSSolver(ftol=1e-12, certify=False).minimize(ring)
    checked = LBFGSSolver(ftol=1e-12, certify=True).minimize(ring)
    assert plain.converged and np.allclose(plain.network.pos[:, 1], 1.0)
    assert not checked.converged and "saddle" in checked.message


def test_md_check_every_zero_is_an_input_error():
    """check_every is the period of the force check (``step % check_every``): 0 is refused when
    the solver is made, not a ZeroDivisionError at its first step (kills ``check_every < 0``)."""
    from agf_net.errors import InputError
    from agf_net.solvers import make_solver

    with pytest.raises(InputError, match="check_every"):
        make_solver("md", check_every=0)
    assert make_solver("md", check_every=1).check_every == 1


def test_newton_with_the_cheap_end_rule_still_refuses_a_saddle():
    """certify_end=False (the run loop's rule) trusts the last factorisation only if it was of the
    unshifted Hessian; a run along the straight ring (no negative-curvature step) ends at the
    saddle with a shifted last factorisation, so the end point must be certified and refused
    (kills ``covered`` without ``unshifted_last``)."""
    from agf_net import mechanics as mech
    from agf_net.solvers.newton import NewtonSolver

    res = NewtonSolver(ftol=1e-12, certify_end=False, negative_curvature=False).minimize(compressed_ring())
    assert np.linalg.eigvalsh(mech.hessian(res.network).toarray())[0] < -0.5  # it is at the saddle
    assert not res.converged and "not a minimum" in res.message and not res.stats["end_covered"]


def test_linear_refuses_maxiter_true_as_the_other_methods_do():
    """maxiter=True is refused by every method's step cap (step_count); 'linear', whose one step is
    maxiter=1, must not take True == 1 for it (kills the dropped bool check)."""
    from agf_net.errors import InputError
    from agf_net.solvers import make_solver

    for method in ("newton", "lbfgs", "fire", "md", "linear"):
        with pytest.raises(InputError, match="maxiter"):
            make_solver(method, maxiter=True)
    assert make_solver("linear", maxiter=1).maxiter == 1


def _line_of_constricted(points, lengths=(100.0, 100.0), periodic=(False, False)):
    from agf_net import Box, Network

    pts = np.asarray(points, dtype=float)
    n = len(pts)
    bonds = np.column_stack([np.arange(n - 1), np.arange(1, n)])
    return Network(pts, np.ones(n), bonds, Box(list(lengths), list(periodic)),
                   state=np.full(n, 2, np.int8))


def test_a_three_disk_component_enters_the_shape_averages():
    """SHAPE_MIN_SIZE = 3: one straight 3-disk chain is a shape component, asphericity 1 (a line)
    and axis along x (kills ``size > SHAPE_MIN_SIZE``)."""
    from agf_net.analysis import snapshot_metrics

    m = snapshot_metrics(_line_of_constricted([[10, 10], [11, 10], [12, 10]]))
    assert m["n_shape_components"] == 1
    assert m["mean_asphericity"] == pytest.approx(1.0) and m["mean_axis_cos2"] == pytest.approx(1.0)


def test_bond_nematic_is_the_modulus_of_the_mean_of_exp_2i_theta():
    """Constricted bonds all at +45 degrees: <cos 2 theta> = 0 but they are perfectly aligned,
    |<exp(2 i theta)>| = 1; at +45 and -45 degrees both are 0 (kills nematic = |<cos 2 theta>|)."""
    from agf_net.analysis import snapshot_metrics

    m = snapshot_metrics(_line_of_constricted([[10, 10], [11, 11], [12, 12], [13, 13]]))
    assert m["bond_order_cos2"] == pytest.approx(0.0, abs=1e-12) and m["bond_nematic"] == pytest.approx(1.0)
    m = snapshot_metrics(_line_of_constricted([[10, 10], [11, 11], [12, 10], [13, 11], [14, 10]]))
    assert m["bond_nematic"] == pytest.approx(0.0, abs=1e-12)


def test_wrap_never_returns_L():
    """Box.wrap maps into [0, L): np.mod(-1e-17, L) rounds up to L itself, which must become 0
    (kills the dropped ``col >= L`` fix)."""
    from agf_net import Box

    box = Box([10.0, 7.0], [True, True])
    w = box.wrap(np.array([[-1e-17, -1e-300], [10.0, 7.0], [-10.0, 14.0]]))
    assert np.all(w >= 0) and np.all(w < box.lengths)
    np.testing.assert_array_equal(w, np.zeros((3, 2)))


def test_nothing_winds_along_a_free_direction():
    """A free direction's box length is only metadata: a chain of constricted disks spanning many
    such lengths along free y has no image shifts along y and does not percolate there (kills
    image_shift leaving free axes unzeroed)."""
    from agf_net.analysis import percolates, snapshot_metrics

    pts = [[1.0, 0.9 * k] for k in range(12)]
    net = _line_of_constricted(pts, lengths=(50.0, 1.0), periodic=(True, False))
    assert not net.bond_images().any()
    assert not percolates(net, "y") and not percolates(net, "any")
    m = snapshot_metrics(net)
    assert m["percolates_y"] is False and m["n_shape_components"] == 1


def test_box_lengths_must_be_positive():
    """A zero box length would divide by zero in minimum_image and wrap: refused like a negative
    one (kills ``lengths < 0``)."""
    from agf_net import Box
    from agf_net.errors import InputError

    for lengths in ([0.0, 10.0], [10.0, 0.0], [-1.0, 10.0]):
        with pytest.raises(InputError, match="finite and positive"):
            Box(lengths, [True, False])


def test_a_step_that_needed_a_shift_is_not_reported_unshifted():
    """``stats["unshifted_last"]`` (on which the cheap end-point certificate rests) is False once
    the factorisation had to be shifted past the floppy floor: one linear-response step on the
    compressed ring starts unshifted and escalates to a shift of 2 (kills ``... or start <= base``,
    which called every step that started unshifted unshifted)."""
    from agf_net.solvers import make_solver

    res = make_solver("linear", ftol=1e-12).minimize(compressed_ring())
    assert res.stats["shifts"] and res.stats["last_shift"] > 0.1
    assert res.stats["unshifted_last"] is False
