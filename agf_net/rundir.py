"""Run directories (INTERFACES.md): written in a ``.partial`` sibling, renamed into place at the end.

An interrupted or failed run therefore never leaves a directory that looks
complete: either ``DIR`` holds every file, or only ``DIR.partial-*`` exists
(removed on failure).  A run killed outright (SIGKILL, a power cut) cannot remove
its partial directory; the next command writing the same ``DIR`` does, telling it
from a concurrent command's by the ``flock`` every writer holds on its own.
"""
from __future__ import annotations

import errno
import math
import os
import re
import secrets
import shutil
import tempfile
import time
from pathlib import Path


from . import io
from .errors import InputError
from .scene import to_toml


PARTIAL_MARKER = ".agf-net-partial"  # in every partial folder until commit: only such folders are removed


class SnapshotWriter:
    def __init__(self, folder: Path):
        self.folder = folder / "snapshots"
        self.folder.mkdir(parents=True, exist_ok=True)

    def __call__(self, kind, frame):
        # the initial state too (n000.npz, or named by a source's constricted count), so that
        # the events can be replayed from it (`agf-net analyze`)
        if kind in ("snapshot", "final") or (kind == "equilibrium" and frame.step == 0):
            io.save_network(frame.network, self.folder / io.snapshot_name(frame.n), stress=frame.stress)


class TrajectoryWriter:
    def __init__(self, path: Path, box):
        self.traj = io.GSDTrajectory(path, box)

    def __call__(self, kind, frame):
        if kind == "equilibrium":
            self.traj.append(frame.network, frame.stress, frame.step, frame.n)
        elif kind == "final":
            self.traj.close()


def extremes_csv(extremes) -> str:
    cols = ["n", "step"]
    pops = ("active", "constricted", "inactive")
    for p in pops:
        cols += [f"{p}_min", f"{p}_max"]
    lines = [",".join(cols)]
    for row in extremes:
        vals = [str(row["n"]), str(row["step"])]
        for p in pops:
            lo, hi = row[p]
            vals += ["" if math.isnan(lo) else repr(lo), "" if math.isnan(hi) else repr(hi)]
        lines.append(",".join(vals))
    return "\n".join(lines) + "\n"


def check_out_dir(out, overwrite: bool | None, marker: str) -> Path:
    """Validate an output directory argument before anything is written.

    Refused (:class:`InputError`): an empty path; the current directory, one of its
    ancestors, the home directory or ``/`` (``--overwrite`` would delete them); an
    existing non-directory; a non-empty directory without ``overwrite``; and, with
    ``overwrite``, a non-empty directory that is not an agf-net output (no ``marker``
    file in it): only agf-net's own results are ever replaced.  ``overwrite=None``: the
    command has no ``--overwrite`` (the message does not offer it).
    """
    if str(out).strip() == "":
        raise InputError("--out must name a directory, got an empty path")
    out = Path(out)
    if out.is_symlink():  # replacing it would replace the link, not the results it points to
        raise InputError(f"--out {out} is a symbolic link: name the directory itself")
    here, target = Path.cwd().resolve(), out.resolve()
    if target == here or target in here.parents or target == Path.home().resolve() or target == Path("/"):
        raise InputError(f"--out {out} is the current directory, one of its parents, the home "
                         "directory or /: name a new directory for the results")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a directory")
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            hint = "" if overwrite is None else " (use --overwrite)"
            raise InputError(f"--out {out} exists and is not empty{hint}")
        if not (out / marker).is_file():
            raise InputError(f"--overwrite replaces only agf-net results, and {out} has no {marker}: "
                             "name another directory")
    io.check_parents(out)
    return out


def _short(name: str) -> str:
    """At most 200 bytes of ``name`` (UTF-8), so that a suffix keeps it below the 255-byte limit."""
    return name.encode()[:200].decode("utf-8", "ignore")


class OutDir:
    """A results directory written in a ``.partial-*`` sibling and renamed into place.

    ``open()`` creates missing parents (remembered) and the partial directory;
    ``commit()`` replaces ``out`` by it, with the permissions the umask gives (not
    mkdtemp's 0700); ``discard()`` removes the partial directory and the parents this
    object created, so a failed command leaves nothing behind.
    """

    def __init__(self, out, overwrite: bool = False, marker: str = "summary.json"):
        self.out = check_out_dir(out, overwrite, marker)
        self.created = []
        self.tmp = None
        self.lock = None  # descriptor holding a flock on tmp while this process writes it

    def open(self) -> Path:
        missing = [p for p in reversed(self.out.parents) if not p.exists()]
        try:
            for p in missing:
                p.mkdir()
                self.created.append(p)
            # (a name of up to 255 bytes must leave room for the suffix)
            self._locked_partial()
            remove_stale_partials(self.out, keep=self.tmp)
        except OSError as exc:
            self.discard()
            where = Path(exc.filename).parent if exc.filename else self.out.parent
            raise InputError(f"--out {self.out}: cannot create a directory in {where} "
                             f"({exc.strerror or exc.__class__.__name__})") from None
        except BaseException:  # Ctrl-C or SIGTERM right after the folder was made
            self.discard()
            raise
        return self.tmp

    def _locked_partial(self) -> None:
        """A new partial folder (``self.tmp``) and the descriptor of its lock (``self.lock``).
        Another command's :func:`remove_stale_partials` may lock and remove the folder in the
        instant between ``mkdtemp`` and our lock: then we take a new one."""
        prefix = _short(self.out.name) + ".partial-"
        for _ in range(100):
            # the name is recorded before the folder exists, so that an interrupt at any point
            # leaves nothing discard() does not know of (a signal mask would not hold it off
            # once another thread runs: a reviewer's find)
            self.tmp = self.out.parent / (prefix + secrets.token_hex(4))
            try:
                os.mkdir(self.tmp, 0o700)
            except FileExistsError:
                self.tmp = None
                continue
            try:
                (self.tmp / PARTIAL_MARKER).write_text(f"{os.getpid()}\n")
                self.lock = io.lock_nowait(self.tmp)
                return
            except (BlockingIOError, FileNotFoundError):
                self.tmp = None  # (the other command removes it)
        raise BlockingIOError(errno.EAGAIN, "cannot lock a new partial folder", str(self.out.parent / (prefix + "*")))

    def commit(self) -> None:
        """Move the results into place; an old directory (``--overwrite``) is moved aside
        first and removed only once the new one is in place."""
        (self.tmp / PARTIAL_MARKER).unlink(missing_ok=True)
        os.chmod(self.tmp, 0o777 & ~io.umask())
        old = None
        if self.out.exists():
            old = Path(tempfile.mkdtemp(prefix=_short(self.out.name) + ".old-", dir=self.out.parent))
            self.out.rename(old / "d")
        try:
            self.tmp.rename(self.out)
        except BaseException:
            if old is not None:
                (old / "d").rename(self.out)
                old.rmdir()
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        self.created = []
        self._unlock()

    def discard(self) -> None:
        if self.tmp is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
        self._unlock()
        for p in reversed(self.created):
            try:
                p.rmdir()
            except OSError:
                break
        self.created = []

    def _unlock(self) -> None:
        if self.lock is not None:
            os.close(self.lock)
            self.lock = None


def remove_stale_partials(out: Path, keep=None) -> list:
    """Remove the ``out.partial-*`` folders left by killed writers of ``out``; return them.

    Only folders named as :class:`OutDir` names them (the prefix and an eight-character
    suffix), holding its marker file ``PARTIAL_MARKER``, owned by this user and whose
    ``flock`` can be taken are removed: a live writer holds its folder's lock, and the
    kernel drops it when the writer dies.  On a file system without locks nothing is
    removed.  Not safe where ``flock`` is local to each node of a cluster file system
    (BeeGFS by default, Lustre with ``localflock``) and one user writes the same ``DIR``
    from two nodes at once; NFS and local file systems are fine.
    """
    name = re.compile(re.escape(_short(out.name) + ".partial-") + r"[a-z0-9_]{8}")
    removed = []
    try:
        siblings = list(out.parent.iterdir())
    except OSError:
        return removed
    for p in siblings:
        if p == keep or not name.fullmatch(p.name) or p.is_symlink() or not p.is_dir():
            continue
        try:  # only agf-net's own partial folders (the marker), and only this user's
            if p.stat().st_uid != os.getuid() or not (p / PARTIAL_MARKER).is_file():
                continue
            fd = io.lock_nowait(p)
        except OSError:  # BlockingIOError: its writer is alive; else it went or is unreadable
            continue
        if fd is None:
            return removed
        try:
            shutil.rmtree(p, ignore_errors=True)
        finally:
            os.close(fd)
        removed.append(p)
    return removed


def platform_info() -> dict:
    """Provenance of a run's bits besides its scene: agf-net's, Python's, NumPy's, SciPy's and
    scikit-sparse's versions, the machine and the CPU kernels of OpenBLAS
    (:func:`agf_net.blas.kernels`).  Not recorded: NumPy's own CPU dispatch of some ufuncs and
    the BLAS that CHOLMOD links (README, Reproducibility)."""
    import platform
    from importlib import metadata

    import numpy as np
    import scipy

    from . import __version__
    from . import kernels as pair_kernels
    from .blas import kernels

    try:
        sksparse = metadata.version("scikit-sparse")
    except metadata.PackageNotFoundError:
        sksparse = None
    return {"agf_net": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "scikit_sparse": sksparse, "machine": platform.machine(),
            "blas_kernels": kernels(), "pair_kernels": pair_kernels.backend()}


def execute(scene: dict, out, overwrite: bool = False, progress: bool = True, figures=None,
            initial=None, keep_frames=None):
    """Run ``scene`` and write its run directory at ``out``; return (RunResult, summary dict).

    ``initial`` = (network, info) skips making the initial network (several runs
    on one packing); ``keep_frames`` keeps every equilibrium in the result
    (default: when figures are drawn).
    """
    from .run import initial_network, packing_progress, run_protocol

    t_start = time.perf_counter()
    target = OutDir(out, overwrite)
    tmp = target.open()
    try:
        if initial is None:
            with packing_progress(scene, progress) as tick:
                net, info = initial_network(scene, progress=tick)
        else:
            net, info = initial
        t_setup = time.perf_counter() - t_start
        observers = [SnapshotWriter(tmp)]
        if scene["run"]["trajectory"]:
            observers.append(TrajectoryWriter(tmp / "trajectory.gsd", net.box))
        want_figures = scene["run"]["figures"] if figures is None else figures
        keep = want_figures if keep_frames is None else keep_frames
        result = run_protocol(net, scene, observers, progress=progress, keep_frames=keep)
        result.info.update(info)
        if initial is not None:
            result.info["seconds_packing_shared"] = result.info.pop("seconds_packing", 0.0)
        io.write_text(tmp / "scene.toml", to_toml(scene))
        io.write_text(tmp / "events.csv", io.events_csv(result.events))
        io.write_text(tmp / "stress_extremes.csv", extremes_csv(result.extremes))
        t_fig = time.perf_counter()
        figs = []
        if want_figures:
            from .run_figures import run_figures

            figs = run_figures(result, tmp / "figures")
        t_end = time.perf_counter()
        result.seconds.update({"setup": t_setup, "figures": t_end - t_fig, "total": t_end - t_start})
        summary = result.summary()
        n_eq = max(result.solver_stats.get("equilibria", 1), 1)
        summary["ms_per_equilibrium_step"] = 1e3 * result.seconds["protocol"] / n_eq
        summary["figures"] = figs
        summary["platform"] = platform_info()
        io.write_json(tmp / "summary.json", summary)
        target.commit()
    except BaseException:
        target.discard()
        raise
    return result, summary
