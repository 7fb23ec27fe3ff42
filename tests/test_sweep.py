"""Dask sweeps: grid expansion, one table, resumability, bad sweep files."""
import csv
import json

import numpy as np
import pytest

from agf_net.cli import main
from agf_net.errors import InputError
from agf_net.sweep import load_sweep

SWEEP = """
[sweep]
metrics_n = [3, 6]
[base]
packing = { n = 64 }
run = { n_target = 6 }
[grid]
"packing.seed" = [7]
"activity.beta" = [1e4, -1e4]
"run.seed" = [0, 1]
"""


def test_grid_expansion(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(SWEEP)
    spec = load_sweep(p)
    assert len(spec["runs"]) == 4 and len({r["id"] for r in spec["runs"]}) == 4
    assert {(r["params"]["activity.beta"], r["params"]["run.seed"]) for r in spec["runs"]} == \
        {(1e4, 0), (1e4, 1), (-1e4, 0), (-1e4, 1)}


def test_sweep_runs_and_resumes(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text(SWEEP)
    out = tmp_path / "out"
    assert main(["sweep", str(p), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    first = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert first["ran"] == 4 and first["rows"] == 8
    with open(out / "table.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 8 and {r["n_requested"] for r in rows} == {"3", "6"}
    for key in ("run_id", "activity.beta", "n_constricted", "n_star", "stop_reason", "seconds_run",
                "mean_constricted_neighbors"):
        assert key in rows[0]
    # the packing's provenance: one certified packing shared by every run
    provenance = {(r["phi"], r["packing_converged"], r["n_bonds"]) for r in rows}
    assert provenance == {(rows[0]["phi"], "True", rows[0]["n_bonds"])}
    assert 0.8 < float(rows[0]["phi"]) < 0.9 and 1e-14 <= float(rows[0]["packing_energy_per_disk"]) <= 2e-14
    # a killed sweep: one run's file is missing; a rerun runs just that one
    victim = sorted((out / "runs").glob("*.json"))[0]
    victim.unlink()
    assert main(["sweep", str(p), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    second = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert second["ran"] == 1 and second["skipped"] == 3 and second["rows"] == 8
    with open(out / "table.csv") as fh:
        again = list(csv.DictReader(fh))
    key = lambda r: (r["run_id"], r["n_requested"])
    strip = lambda r: {k: v for k, v in r.items() if not k.startswith("seconds")}
    assert sorted(map(strip, again), key=key) == sorted(map(strip, rows), key=key)  # same numbers
    # damaged result files (not JSON; JSON but not a result) are said and done again, not fatal
    files = sorted((out / "runs").glob("*.json"))
    files[0].write_text('{"garbage')
    files[1].write_text('{"rows": 3}')
    assert main(["sweep", str(p), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    cap = capsys.readouterr()
    third = json.loads(cap.out.strip().splitlines()[-1])
    assert third["ran"] == 2 and third["rows"] == 8
    assert cap.err.count("is not a readable run result") == 2 and "Traceback" not in cap.err
    with open(out / "table.csv") as fh:
        assert sorted(map(strip, csv.DictReader(fh)), key=key) == sorted(map(strip, rows), key=key)
    # a non-empty directory that is not a sweep's is refused without offering a missing flag
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x").write_text("x")
    assert main(["sweep", str(p), "--out", str(tmp_path / "busy"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "not empty" in err and "--overwrite" not in err


def test_bad_workers_refused_before_anything_is_written(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text("[base]\npacking = { n = 64 }\nrun = { n_target = 2 }\n")
    for bad in ("-1", "100000"):
        assert main(["sweep", str(p), "--out", str(tmp_path / "o"), "--workers", bad, "--quiet"]) == 2
        assert "--workers" in capsys.readouterr().err and not (tmp_path / "o").exists()


@pytest.mark.parametrize("text,word", [
    ("[grid]\n\"activity.beta\" = 3\n", "activity.beta"),
    ("[grid]\n\"beta\" = [1]\n", "section.key"),
    ("[grid]\n\"activity.nope\" = [1]\n", "activity.nope"),
    ("[bogus]\n", "bogus"),
    ("[sweep]\nmetrics_n = \"x\"\n", "metrics_n"),
    ("[sweep]\nmetrics_n = [true]\n", "metrics_n"),
    ("sweep = 3\n", "sweep] must be a table"),
    ("grid = 3\n", "grid] must be a table"),
    ("[grid]\npacking.seed = [1]\n", "quote dotted keys"),
    ("[grid]\n\"activity.beta\" = [" + "9" * 400 + "]\n", "activity.beta"),
    ("[grid]\n\"run.seed\" = [" + ", ".join(map(str, range(400))) + "]\n"
     "\"packing.seed\" = [" + ", ".join(map(str, range(1, 400))) + "]\n", "combinations"),
])
def test_bad_sweep_files(tmp_path, capsys, text, word):
    p = tmp_path / "s.toml"
    p.write_text(text)
    with pytest.raises(InputError, match=word):
        load_sweep(p)
    assert main(["sweep", str(p), "--out", str(tmp_path / "o")]) == 2
    assert word in capsys.readouterr().err


def test_a_busy_dashboard_port_gives_no_warning(tmp_path, capsys):
    import socket

    held = socket.socket()
    try:
        held.bind(("", 8787))  # as another running sweep's scheduler would
        held.listen(1)
    except OSError:
        pass  # something else holds it already: the same situation
    p = tmp_path / "s.toml"
    p.write_text(SWEEP.replace('"run.seed" = [0, 1]', '"run.seed" = [0]').replace("[1e4, -1e4]", "[1e4]"))
    try:
        assert main(["sweep", str(p), "--out", str(tmp_path / "out"), "--workers", "1", "--quiet"]) == 0
    finally:
        held.close()
    err = capsys.readouterr().err
    assert "already in use" not in err and "warning" not in err


def _table(out):
    strip = lambda r: {k: v for k, v in r.items() if not k.startswith("seconds")}
    with open(out / "table.csv") as fh:
        return sorted(map(strip, csv.DictReader(fh)), key=lambda r: (r["run_id"], int(r["n_requested"])))


def test_a_resumed_sweep_with_a_changed_file_equals_a_fresh_one(tmp_path, capsys):
    """Runs are keyed by their scene, which neither ``metrics_n`` nor the grid's axes are part of:
    a resumed directory reused rows at the old n and the old file's axis columns (a helper's find).
    Now its table equals a fresh sweep's of the new file."""
    import shutil

    first, changed, regrid = (tmp_path / f"{k}.toml" for k in ("first", "changed", "regrid"))
    first.write_text(SWEEP)
    changed.write_text(SWEEP.replace("metrics_n = [3, 6]", "metrics_n = [3, 5]")
                       .replace('"activity.beta" = [1e4, -1e4]', '"activity.beta" = [1e4, 10.0]'))
    regrid.write_text('[sweep]\nmetrics_n = [3]\n[base]\npacking = { n = 64, seed = 7 }\n'
                      'run = { n_target = 6 }\nactivity = { beta = 1e4 }\n[grid]\n"run.seed" = [0, 1]\n')
    old = tmp_path / "old"
    assert main(["sweep", str(first), "--out", str(old), "--workers", "1", "--quiet"]) == 0
    for new, name in ((changed, "c"), (regrid, "g")):
        resumed, fresh = tmp_path / f"resumed_{name}", tmp_path / f"fresh_{name}"
        shutil.copytree(old, resumed)
        assert main(["sweep", str(new), "--out", str(resumed), "--workers", "1", "--quiet"]) == 0
        assert main(["sweep", str(new), "--out", str(fresh), "--workers", "1", "--quiet"]) == 0
        assert _table(resumed) == _table(fresh), name
    err = capsys.readouterr().err
    assert "measured at other n than sweep.metrics_n" in err  # the beta = 1e4 runs, done again
    with open(tmp_path / "resumed_g" / "table.csv") as fh:
        header = next(csv.reader(fh))
    assert "activity.beta" not in header and "run.seed" in header


def test_grid_values_listed_twice_are_one_run(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(SWEEP.replace('"run.seed" = [0, 1]', '"run.seed" = [1, 1]'))
    spec = load_sweep(p)
    assert len(spec["runs"]) == 2 and len({r["id"] for r in spec["runs"]}) == 2


@pytest.mark.parametrize("base, grid", [
    ("packing = { n = 64 }", '"run.n_target" = [3, 5]'),      # the default n_target 100 > 64 disks
    ("run = { n_target = 3 }", '"packing.n" = [64, 128]'),
    ("", '"packing.n" = [64]\n"run.n_target" = [3, 5]'),       # an intermediate merge would be 100 > 64
])
def test_base_and_grid_are_validated_together(tmp_path, base, grid):
    """A [base] value is checked with each combination, not alone against the defaults (a helper
    found ``packing.n = 64`` in [base] refused for the default ``run.n_target`` = 100, which every
    combination of the grid replaces)."""
    p = tmp_path / "s.toml"
    p.write_text(f"[base]\n{base}\n[grid]\n{grid}\n")
    spec = load_sweep(p)
    assert len(spec["runs"]) == 2
    for r in spec["runs"]:
        assert r["scene"]["run"]["n_target"] <= r["scene"]["packing"]["n"]


def test_targets_beyond_the_active_disks_are_refused_before_any_run(tmp_path, capsys):
    """As ``agf-net run`` refuses them, whatever the grid order: no run is done or kept."""
    for grid in ("[3, 40]", "[40, 3]"):
        p = tmp_path / "s.toml"
        p.write_text(f"[base]\npacking = {{ n = 64, seed = 7 }}\nrun = {{ n_target = 3 }}\n"
                     f"[grid]\n\"run.n_target\" = {grid}\n")
        out = tmp_path / f"o{grid[1]}"
        assert main(["sweep", str(p), "--out", str(out), "--workers", "1", "--quiet"]) == 2
        err = capsys.readouterr().err
        assert "run.n_target' = 40 exceeds" in err and len(err.strip().splitlines()) == 1
        assert not out.exists()


def test_relative_source_in_base_is_beside_the_sweep_file(tmp_path, monkeypatch):
    import numpy as np

    from agf_net import save_network
    from agf_net.packing import jammed_packing
    from agf_net.run import network_from_packing
    from agf_net.scene import load_scene

    (tmp_path / "sub").mkdir()
    pk = jammed_packing(64, np.random.default_rng(7))
    save_network(network_from_packing(pk, load_scene()), tmp_path / "sub" / "net.npz")
    p = tmp_path / "sub" / "s.toml"
    p.write_text('[base]\npacking = { source = "net.npz" }\n[grid]\n"packing.source" = ["net.npz"]\n')
    monkeypatch.chdir(tmp_path)  # not the sweep file's folder
    spec = load_sweep(p)
    assert spec["runs"][0]["scene"]["packing"]["source"] == str((tmp_path / "sub" / "net.npz").resolve())


def test_a_table_path_that_is_a_directory_is_refused_first(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text(SWEEP)
    out = tmp_path / "out"
    (out / "runs").mkdir(parents=True)
    (out / "table.csv").mkdir()
    assert main(["sweep", str(p), "--out", str(out), "--workers", "1", "--quiet"]) == 2
    assert "table.csv exists and is not a file" in capsys.readouterr().err
    assert not list((out / "runs").iterdir())


def test_rows_equal_the_analysis_of_the_snapshot_files(tmp_path):
    """A sweep measures in-memory frames, whose x may lie outside the box (disks drift across
    the periodic boundary); ``analyze`` measures the snapshot files, which store x wrapped.
    The rows must be the same bits."""
    from dataclasses import replace

    import numpy as np

    from agf_net.analysis import snapshot_metrics
    from agf_net.io import load_network, save_network
    from agf_net.run import initial_network, run_protocol
    from agf_net.sweep import measure_run

    p = tmp_path / "s.toml"
    p.write_text(SWEEP)
    scene = load_sweep(p)["runs"][0]["scene"]
    net0 = initial_network(scene)[0]
    result = run_protocol(net0, scene, keep_frames=True)
    rng = np.random.default_rng(0)
    lx = net0.box.lengths[0]

    def moved(fr):  # disks in other periodic images along x, as a long run leaves them
        k = rng.integers(-2, 3, fr.network.n)
        return replace(fr, network=fr.network.with_positions(fr.network.pos + np.outer(k * lx, [1.0, 0.0])))

    shifted = replace(result, frames=[moved(fr) for fr in result.frames])
    rows = measure_run(shifted, shifted.frames[0].network, [3, 6])
    for row in rows:
        fr = next(f for f in shifted.frames if f.n >= row["n_requested"])
        assert np.any(fr.network.pos[:, 0] >= lx) and np.any(fr.network.pos[:, 0] < 0)
        save_network(fr.network, tmp_path / "snap.npz")
        from_file = snapshot_metrics(load_network(tmp_path / "snap.npz"))
        differ = [k for k, v in from_file.items() if k in row and row[k] != v]
        assert not differ, differ


def test_source_networks_are_shared_only_at_the_same_first_relaxation_ftol(tmp_path):
    """A ``packing.source`` network is relaxed at ``run.ftol`` before the run (tethers and a
    relaxed active band are placed there), so scenes that differ in ftol must not share it: a
    sweep over ftol gave rows that depended on which ran first (a helper's find).  Generated
    packings do not depend on ftol and are still shared."""
    from agf_net.scene import load_scene
    from agf_net.sweep import packing_key

    src = tmp_path / "ic.npz"
    np.savez(src, pos=np.array([[0.0, 0.0], [1.0, 0.0]]), diam=np.ones(2), box=np.array([5.0, 5.0]))
    keys = {}
    for source in ("", str(src)):
        for ftol in (1e-3, 1e-12):
            over = {"run": {"ftol": ftol, "n_target": 1}, "packing": {"source": source} if source else {"n": 64}}
            keys[(bool(source), ftol)] = packing_key(load_scene(None, over))
    assert keys[(False, 1e-3)] == keys[(False, 1e-12)]
    assert keys[(True, 1e-3)] != keys[(True, 1e-12)]


def test_an_interrupt_while_the_cluster_starts_leaves_no_cluster_for_dasks_exit_handler(tmp_path, monkeypatch):
    """Ctrl-C while LocalCluster starts: exit 130 (one line from the CLI), and the
    half-started cluster is off Dask's exit handler, whose close() of it printed a 29-line
    AssertionError traceback (a helper's find; the race itself is timed, so it is simulated)."""
    import dask.distributed
    from distributed.deploy.spec import SpecCluster

    made = []  # (a strong reference: the registry is a WeakSet)

    class Starting:  # registers itself, as SpecCluster.__init__ does, then is interrupted
        def __init__(self, **kw):
            made.append(self)
            SpecCluster._instances.add(self)
            raise KeyboardInterrupt

    monkeypatch.setattr(dask.distributed, "LocalCluster", Starting)
    p = tmp_path / "s.toml"
    p.write_text(SWEEP)
    before = set(SpecCluster._instances)
    assert main(["sweep", str(p), "--out", str(tmp_path / "out"), "--workers", "1", "--quiet"]) == 130
    assert len(made) == 1 and set(SpecCluster._instances) == before
    assert not (tmp_path / "out").exists()


def test_a_second_sweep_on_a_busy_directory_is_refused(tmp_path, capsys):
    """While a sweep holds its --out (an exclusive flock), another on it is exit 2 with one line and
    runs nothing; once the lock is gone it runs (a helper found two concurrent sweeps both
    computing every run)."""
    import fcntl
    import os

    p = tmp_path / "s.toml"
    p.write_text(SWEEP.replace('"run.seed" = [0, 1]', '"run.seed" = [0]'))
    out = tmp_path / "out"
    (out / "runs").mkdir(parents=True)
    fd = os.open(out, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as the running sweep holds it
    try:
        assert main(["sweep", str(p), "--out", str(out), "--workers", "1", "--quiet"]) == 2
        err = capsys.readouterr().err
        assert "another sweep is running" in err and len(err.strip().splitlines()) == 1
        assert list((out / "runs").iterdir()) == [] and not (out / "table.csv").exists()
    finally:
        os.close(fd)
    assert main(["sweep", str(p), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    assert len(list((out / "runs").glob("*.json"))) == 2
