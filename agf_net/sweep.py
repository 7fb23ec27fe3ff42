"""``agf-net sweep SWEEP.toml``: ensembles of runs on ``dask.distributed``.

Sweep file::

    [sweep]
    metrics_n = [25, 50, 75, 100, 125, 141]   # snapshot n values measured in every run

    [base]                                    # scene overrides common to every run
    run = { n_target = 141 }

    [grid]                                    # every combination of these scene keys
    "packing.seed" = [1, 2, 3]
    "run.seed" = [0]
    "activity.beta" = [1e4, 10, 0, -10, -1e4]

One Dask task per packing (its runs share the packing, made once); each run's
rows are written atomically to ``OUT/runs/<run_id>.json`` as soon as the run
ends, so a killed sweep loses at most the runs in flight, and a rerun skips the
runs already there.  ``OUT/table.csv`` (one row per run and measured snapshot:
parameters, metrics, n*, stop reason, timings; pandas reads it) is rewritten
atomically at the end.
"""
from __future__ import annotations

import contextlib
import copy
import csv
import hashlib
import io as _io
import itertools
import json
import math
import os
import time
import warnings
from pathlib import Path

from .blas import single_threaded
from .cli import EXIT_OK, extra_command, print_json
from .errors import InputError


def load_sweep(path) -> dict:
    from .scene import default_scene, load_scene, merge, read_toml

    data = read_toml(path, "sweep")
    unknown = set(data) - {"sweep", "base", "grid"}
    if unknown:
        raise InputError(f"unknown sweep section [{sorted(unknown)[0]}]; known: sweep, base, grid")
    for sec in ("sweep", "base", "grid"):
        if not isinstance(data.get(sec, {}), dict):
            raise InputError(f"[{sec}] must be a table, got {type(data[sec]).__name__}")
    opts = data.get("sweep", {})
    bad = set(opts) - {"metrics_n"}
    if bad:
        raise InputError(f"unknown key 'sweep.{sorted(bad)[0]}'")
    metrics_n = opts.get("metrics_n", [25, 50, 75, 100, 125, 141])
    if not (isinstance(metrics_n, list)
            and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in metrics_n)):
        raise InputError("'sweep.metrics_n' must be a list of non-negative integers")
    base = copy.deepcopy(data.get("base", {}))
    here = Path(path).resolve().parent
    if isinstance(base.get("packing"), dict) and isinstance(base["packing"].get("source"), str):
        base["packing"]["source"] = _relative_to(base["packing"]["source"], here)
    base_scene = merge(default_scene(), base)  # keys and types now; the rest per combination below
    grid = data.get("grid", {})
    axes = []
    for key, values in grid.items():
        if isinstance(values, dict):
            raise InputError(f"grid key {key!r} is a table: quote dotted keys, "
                             f'"{key}.{next(iter(values), "key")}" = [...]')
        if key.count(".") != 1:
            raise InputError(f"grid key {key!r} must be 'section.key'")
        if not isinstance(values, list) or not values:
            raise InputError(f"grid '{key}' must be a non-empty list")
        if key == "packing.source":
            values = [_relative_to(v, here) if isinstance(v, str) else v for v in values]
        axes.append((key, values))
    size = math.prod(len(v) for _, v in axes)
    if size > MAX_RUNS:
        raise InputError(f"the grid has {size} combinations, more than {MAX_RUNS}: split the sweep")
    runs, seen = [], set()
    for combo in itertools.product(*[v for _, v in axes]) if axes else [()]:
        over, params = base_scene, {}
        for (key, _), value in zip(axes, combo):
            sec, k = key.split(".")
            over = merge(over, {sec: {k: value}})
            params[key] = value
        # validated as a whole: a [base] value checked alone against the defaults could be
        # refused although every combination is valid (packing.n = 64 with a grid of run.n_target)
        scene = load_scene(overrides=over)
        rid = run_id(scene)
        if rid not in seen:  # a value listed twice on an axis is one run, not two
            seen.add(rid)
            runs.append({"id": rid, "params": params, "scene": scene})
    return {"metrics_n": sorted(set(metrics_n)), "runs": runs, "axes": [k for k, _ in axes]}


MAX_RUNS = 100_000  # combinations of one sweep file (enumerating them costs ~0.6 ms each)


def _relative_to(source: str, folder: Path) -> str:
    """A relative ``packing.source`` of a sweep file names a file beside it (as in a scene file)."""
    return str(folder / source) if source and not Path(source).is_absolute() else source


def run_id(scene: dict) -> str:
    from .scene import to_toml

    return hashlib.sha1(to_toml(scene).encode()).hexdigest()[:12]


def packing_key(scene: dict) -> str:
    """What the group's shared network depends on: the packing, bonds, tethers and active band,
    and for a ``packing.source`` also ``run.ftol``, the tolerance of its first relaxation (which
    places tethers and, with ``active_by = "relaxed"``, the band; without it a sweep over ftol
    shared the network of whichever scene ran first: a helper's find)."""
    pk, nw = scene["packing"], scene["network"]
    first_ftol = scene["run"]["ftol"] if pk["source"] else None
    return json.dumps([pk, nw["bond_cutoff"], nw["boundary"], nw["tether_width"], nw["tether_k"],
                       scene["activity"]["stripe"], scene["activity"]["active_half_width"],
                       scene["activity"]["active_by"], first_ftol], sort_keys=True, default=str)


def measure_run(result, net0, metrics_n) -> list:
    """Rows of one run: the snapshot metrics at each requested n, plus n*."""
    from .analysis import percolation_onset, snapshot_metrics

    onset = percolation_onset(net0, [e.particle for e in result.events], [e.n for e in result.events])
    rows = []
    for n in metrics_n:
        fr = next((f for f in result.frames if f.n >= n), None)
        if fr is None:
            continue
        net = fr.network  # wrapped as in the snapshot files, so that rows equal `agf-net analyze` of them
        m = snapshot_metrics(net.with_positions(net.box.wrap(net.pos)))
        flat = {k: v for k, v in m.items() if isinstance(v, (int, float, bool, str)) or v is None}
        rows.append({"n_requested": n, **flat})
    common = {"n_star": onset["n_star"], "stop_reason": result.stop_reason, "n_final": result.final.n,
              "steps": result.steps, "idle_steps": result.idle_steps,
              "seconds_protocol": result.seconds["protocol"],
              "equilibria": result.solver_stats["equilibria"]}
    return [{**common, **r} for r in rows]


PACKING_COLUMNS = ("phi", "packing_energy_per_disk", "packing_converged", "n_bonds", "n_active_initial")


@single_threaded()
def run_group(runs: list, metrics_n: list, out: str) -> list:
    """Dask task: the runs that share one packing; each run's rows written atomically.

    Every row also gets the packing's ``PACKING_COLUMNS`` (empty for a ``packing.source``
    network, which has no packing of its own), so that the table itself says whether its
    packings were certified jammed states (``initial_network``'s warning of an uncertified one is
    printed by the worker process, not recorded with the results)."""
    from .io import write_json
    from .run import check_target, initial_network, run_protocol

    out = Path(out)
    done = [item["id"] for item in runs
            if reusable_rows(out / "runs" / f"{item['id']}.json", metrics_n) is not None]
    pending = [item for item in runs if item["id"] not in done]
    if not pending:
        return done
    t0 = time.perf_counter()
    initial = initial_network(pending[0]["scene"])
    t_pack = time.perf_counter() - t0
    for item in pending[1:]:
        check_target(item["scene"], initial[0])  # as agf-net run would, before any run of the group
    for k, item in enumerate(pending):
        t_run = time.perf_counter()
        shared = t_pack if k == 0 else 0.0  # the packing is charged to the group's first run
        result = run_protocol(initial[0], item["scene"], keep_frames=True)
        rows = measure_run(result, result.frames[0].network, metrics_n)
        for r in rows:
            r.update({"run_id": item["id"], **item["params"], "seconds_packing": shared,
                      "seconds_run": time.perf_counter() - t_run + shared,
                      **{k: initial[1].get(k) for k in PACKING_COLUMNS}})
        write_json(out / "runs" / f"{item['id']}.json", {"run_id": item["id"], "params": item["params"],
                                                          "metrics_n": list(metrics_n), "rows": rows})
        done.append(item["id"])
    return done


def run_record(path: Path) -> dict | None:
    """A finished run's ``runs/ID.json`` (a dict whose ``rows`` is a list of row dicts), or None
    when there is no such file or it is not a run result (damaged or written by something else:
    the run is done again)."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    rows = record.get("rows") if isinstance(record, dict) else None
    if not (isinstance(rows, list) and all(isinstance(r, dict) for r in rows)):
        return None
    return record


def covered_rows(record: dict | None, metrics_n) -> list | None:
    """The rows of a run record at the sweep's ``metrics_n``, or None when the run must be done
    (again): no record, or one measured at other n.  A run is keyed by its scene, which
    ``metrics_n`` is not part of: a sweep file whose ``metrics_n`` changed reused a run's rows at the
    old n (a helper's find).  Results written before ``metrics_n`` was recorded cover an n when
    they have its row or the run ended below it (``n_final``)."""
    if record is None:
        return None
    rows, wanted, measured = record["rows"], set(metrics_n), record.get("metrics_n")
    if isinstance(measured, list):
        covered = wanted <= set(measured)
    else:
        have = {r.get("n_requested") for r in rows}
        covered = bool(rows) and all(n in have or n > rows[0].get("n_final", math.inf) for n in wanted)
    return [r for r in rows if r.get("n_requested") in wanted] if covered else None


def reusable_rows(path: Path, metrics_n) -> list | None:
    """:func:`covered_rows` of the run file at ``path``."""
    return covered_rows(run_record(path), metrics_n)


def collect(out: Path, runs: list, metrics_n) -> list:
    """The table's rows: each run's rows at ``metrics_n``, with this sweep file's grid values (a
    reused run's stored rows carry the axes of the file that ran it: a helper's find)."""
    rows = []
    for item in runs:
        record = run_record(out / "runs" / f"{item['id']}.json")
        got = covered_rows(record, metrics_n)
        if got is None:
            continue
        stored = record.get("params") or {}
        for r in got:
            rows.append({**{k: v for k, v in r.items() if k not in stored}, **item["params"]})
    return rows


def table_csv(rows: list, first=()) -> str:
    keys = list(first)
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None or (isinstance(v, float) and math.isnan(v)) else v)
                    for k, v in r.items()})
    return buf.getvalue()


def sweep(path, out, scheduler=None, workers=None, progress=True) -> dict:
    """Run a sweep file on Dask; return a summary dict."""
    spec = load_sweep(path)
    cap = 8 * (os.cpu_count() or 1)  # each local worker is a process with its own solver memory
    if workers is not None and not 1 <= workers <= cap:
        raise InputError(f"--workers must be in [1, {cap}] (8 per core here), got {workers}")
    out = _sweep_dir(out)
    if (out / "table.csv").exists() and not (out / "table.csv").is_file():
        raise InputError(f"{out / 'table.csv'} exists and is not a file: cannot write the table")
    made = [p for p in (*reversed(out.parents), out, out / "runs") if not p.exists()]
    (out / "runs").mkdir(parents=True, exist_ok=True)
    try:
        with _exclusive(out):
            return _sweep_in(spec, out, scheduler, workers, progress)
    except BaseException:
        # a failed invocation leaves the runs it finished (resumable), but no empty directories
        from .io import remove_made_dirs

        remove_made_dirs(made)
        raise


@contextlib.contextmanager
def _exclusive(out: Path):
    """Hold an exclusive ``flock`` on the sweep directory: a second sweep started on the same
    ``--out`` is refused instead of computing every run a second time (a helper's find).  The
    lock goes with the process (no stale lock file)."""
    from .io import lock_nowait

    try:
        fd = lock_nowait(out)
    except BlockingIOError:
        raise InputError(f"--out {out}: another sweep is running in this directory "
                         "(wait for it to end, or use another --out)") from None
    try:  # (fd None: a file system without locks; run unguarded, as before)
        yield
    finally:
        if fd is not None:
            os.close(fd)  # releases the lock


def _sweep_dir(out) -> Path:
    """``--out``: a new directory or a sweep directory (one with ``runs/``) to resume."""
    from .rundir import check_out_dir

    if str(out).strip() and Path(out).is_dir() and (Path(out) / "runs").is_dir():
        return Path(out)  # (an empty name would be "."; check_out_dir refuses it)
    return check_out_dir(out, overwrite=None, marker="table.csv")


def _sweep_in(spec, out: Path, scheduler, workers, progress) -> dict:
    from .io import write_text

    groups = {}
    for item in spec["runs"]:
        groups.setdefault(packing_key(item["scene"]), []).append(item)
    finished = set()
    for item in spec["runs"]:
        path = out / "runs" / f"{item['id']}.json"
        record = run_record(path)  # read once
        if covered_rows(record, spec["metrics_n"]) is not None:
            finished.add(item["id"])
        elif record is not None:
            warnings.warn(f"{path} was measured at other n than sweep.metrics_n: that run is done again",
                          RuntimeWarning, stacklevel=2)
        elif path.exists():
            warnings.warn(f"{path} is not a readable run result: that run is done again",
                          RuntimeWarning, stacklevel=2)
    todo = {k: [r for r in g if r["id"] not in finished] for k, g in groups.items()}
    todo = {k: g for k, g in todo.items() if g}
    n_todo = sum(len(g) for g in todo.values())
    t0 = time.perf_counter()
    if n_todo:
        from dask.distributed import Client, LocalCluster, as_completed

        import logging

        cluster = None
        if scheduler:
            try:
                client = Client(scheduler, timeout=10)
            except (OSError, ValueError, TimeoutError) as exc:
                raise InputError(f"--scheduler {scheduler}: cannot connect ({str(exc).splitlines()[0]})") from None
        else:
            nw = workers or os.cpu_count() or 1
            # worker errors reach the caller as the re-raised exception (one line), not as logs;
            # the scheduler's HTTP server (no dashboard) moves to a free port when another
            # sweep holds 8787, and says so in a three-line warning that concerns nothing here
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="Port .* is already in use")
                before = _registered_clusters()
                try:
                    cluster = LocalCluster(n_workers=nw, threads_per_worker=1, processes=True,
                                           dashboard_address=None, silence_logs=logging.CRITICAL)
                except BaseException:  # e.g. Ctrl-C while the cluster starts
                    _forget_clusters(_registered_clusters() - before)
                    raise
            client = Client(cluster)
        try:
            futures = {client.submit(run_group, g, spec["metrics_n"], str(out), pure=False): len(g)
                       for g in todo.values()}
            bar = None
            if progress:
                from tqdm import tqdm

                bar = tqdm(total=n_todo, desc="sweep", unit="run", disable=None)
            for fut in as_completed(futures):
                fut.result()  # re-raise a worker's error here
                if bar is not None:
                    bar.update(futures[fut])
            if bar is not None:
                bar.close()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    rows = collect(out, spec["runs"], spec["metrics_n"])
    first = ["run_id", *spec["axes"], "n_requested", "n_constricted"]
    write_text(out / "table.csv", table_csv(rows, first))
    return {"runs": len(spec["runs"]), "ran": n_todo, "skipped": len(spec["runs"]) - n_todo,
            "rows": len(rows), "seconds": time.perf_counter() - t0, "table": str(out / "table.csv")}


def _registered_clusters() -> set:
    """The clusters Dask's exit handler will close."""
    from distributed.deploy.spec import SpecCluster

    return set(SpecCluster._instances)


def _forget_clusters(clusters) -> None:
    """Take ``clusters`` off Dask's exit handler: a LocalCluster interrupted while it starts has a
    worker still in ``Status.init``, and the handler's ``close()`` then fails with a 29-line
    AssertionError traceback after the one-line "interrupted" (a helper's find).  Its worker
    processes are this process's multiprocessing children, ended when it exits."""
    from distributed.deploy.spec import SpecCluster

    for cluster in clusters:
        SpecCluster._instances.discard(cluster)


def cmd_sweep(args) -> int:
    summary = sweep(args.sweep, args.out, scheduler=args.scheduler, workers=args.workers,
                    progress=not args.quiet)
    print(f"{summary['runs']} runs ({summary['ran']} run now, {summary['skipped']} already done), "
          f"{summary['rows']} rows -> {summary['table']} in {summary['seconds']:.1f} s")
    print_json(summary)
    return EXIT_OK


@extra_command("sweep")
def register(sub):
    p = sub.add_parser("sweep", help="an ensemble of runs on dask.distributed")
    p.add_argument("sweep", help="sweep TOML file")
    p.add_argument("--out", required=True,
                   help="sweep directory; an existing one is resumed: runs already in its runs/ (keyed by "
                        "a hash of their scene) are reused where measured at this file's metrics_n, others "
                        "left alone, and table.csv covers the runs of this sweep file")
    p.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler")
    p.add_argument("--workers", type=int, default=None, help="local workers (default: one per core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)
