"""Network files (``.npz``) as specified in INTERFACES.md; atomic writes."""
from __future__ import annotations

import csv
import errno
import fcntl
import os
import tempfile
import zipfile
import zlib
from pathlib import Path

import numpy as np

from .box import Box
from .errors import InputError
from .network import Network, real_array

REQUIRED = ("pos", "diam", "bonds", "box")
KEYS = REQUIRED + ("periodic", "state", "stress", "tether_anchor", "tether_k")  # INTERFACES.md


def load_network(path) -> Network:
    """Read and validate a network file; raise :class:`InputError` with one line on any problem.

    Besides the checks of INTERFACES.md (required keys, shapes, NaN/inf, bond indices,
    self-bonds, non-positive diameters or box lengths) a file is rejected when it is a bare
    ``.npy`` array, when any of its keys but ``periodic`` (booleans) holds other than real
    numbers (complex values are not silently cast, strings not parsed;
    :func:`~agf_net.network.real_array`), or when two disks coincide (minimum-image distance at
    most ``COINCIDENT``: their pair direction, and so the forces, are undefined).  Keys that
    INTERFACES.md does not define are ignored.  x is wrapped into ``[0, Lx)`` when x is periodic,
    and y into ``[0, Ly)`` when y is.
    """
    arrays = read_arrays(path)
    try:
        return network_from_arrays(arrays)
    except InputError as exc:
        raise InputError(f"{Path(path)}: {exc}") from None


def read_arrays(path, keys=KEYS) -> dict:
    """The arrays of an ``.npz`` file that have one of ``keys`` (others are not read);
    :class:`InputError` ``"{path}: ..."`` for a missing, unreadable or non-``.npz`` file and for a
    key that holds an object array."""
    path = Path(path)
    if not path.is_file():
        what = ("a directory, not a network file" if path.is_dir() else
                "not a regular file" if path.exists() else "no such file")
        raise InputError(f"{path}: {what}")
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(f"{path}: not a readable .npz file ({exc.__class__.__name__})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):  # a single .npy array
        raise InputError(f"{path}: not an .npz archive (a single array: use numpy.savez with named keys)")
    arrays = {}
    with data:
        for key in data.files:
            if key not in keys:
                continue  # keys INTERFACES.md does not define are left alone (not even read)
            try:
                arrays[key] = data[key]
            except ValueError as exc:  # e.g. an object array, which needs pickle
                what = "an object array" if "allow_pickle" in str(exc) else "unreadable"
                raise InputError(f"{path}: key '{key}' is {what}") from None
            except (OSError, zipfile.BadZipFile, EOFError, zlib.error) as exc:
                raise InputError(f"{path}: not a readable .npz file ({exc.__class__.__name__} "
                                 f"reading '{key}')") from None
            except MemoryError:  # a header claiming a shape far beyond the file's data
                raise InputError(f"{path}: key '{key}' declares an array too large to allocate "
                                 f"(a corrupt header?)") from None
    return arrays


def network_from_arrays(arrays: dict) -> Network:
    for key in REQUIRED:
        if key not in arrays:
            raise InputError(f"missing required key '{key}'")
    for key in ("pos", "diam", "box"):  # cast here; the other keys are checked where they are
        real_array(arrays[key], key)     # cast (Network's validate, check_stress)
    pos = np.asarray(arrays["pos"], dtype=np.float64)
    diam = np.asarray(arrays["diam"], dtype=np.float64)
    box_len = np.asarray(arrays["box"], dtype=np.float64)
    bonds = np.asarray(arrays["bonds"])
    if bonds.size and (bonds.ndim != 2 or bonds.shape[1] != 2):
        raise InputError(f"bonds must have shape (M, 2), got {bonds.shape}")
    if not bonds.size:
        bonds = np.zeros((0, 2), np.int64)
    if box_len.shape != (2,):
        raise InputError(f"box must have shape (2,), got {box_len.shape}")
    if not np.all(np.isfinite(box_len)) or np.any(box_len <= 0):
        raise InputError(f"box lengths must be finite and positive, got {box_len.tolist()}")
    periodic = np.asarray(arrays.get("periodic", [True, False]))
    if periodic.shape != (2,):
        raise InputError(f"periodic must have shape (2,), got {periodic.shape}")
    if periodic.dtype != bool and not (np.issubdtype(periodic.dtype, np.integer)
                                       and np.all(np.isin(periodic, (0, 1)))):
        raise InputError(f"periodic must be two booleans, got {periodic.tolist()}")
    box = Box(box_len, periodic.astype(bool))
    if pos.ndim == 2 and pos.shape[1] == 2 and np.all(np.isfinite(pos)):
        # any finite x is accepted (INTERFACES.md): wrapped here, so that a solver's steps keep
        # full precision (at x ~ 100 Lx a double resolves only ~1e-13, and forces could not reach
        # 1e-12); so is y where it is periodic (as written: at y ~ 1e10 a periodic-xy triangle
        # could not be relaxed, a helper's find); a free y is left as given
        pos = box.wrap(pos)
    state = arrays.get("state")
    anchor, k = arrays.get("tether_anchor"), arrays.get("tether_k")
    net = Network(pos, diam, bonds, box, state=state, tether_anchor=anchor, tether_k=k)
    if "stress" in arrays:
        check_stress(arrays["stress"], net.n)
    reject_coincident(net)
    return net


def check_stress(stress, n: int) -> np.ndarray:
    """``stress`` as (n,) float64 if it is finite and real, else :class:`InputError`."""
    s = real_array(stress, "stress")
    if s.shape != (n,) or not np.all(np.isfinite(s)):
        raise InputError(f"stress must be finite and real with shape ({n},)")
    return s.astype(np.float64)


COINCIDENT = 1e-12  # disks closer than this (minimum image, small-disk diameters) coincide


def reject_coincident(net: Network) -> None:
    """Two disks at the same point (to ``COINCIDENT``, e.g. ``x`` and ``x + Lx``) have no pair
    direction: bad input.  O(N log N): each disk's nearest neighbour in a k-d tree."""
    from scipy.spatial import cKDTree

    wrapped, boxsize = net.box.kdtree_boxsize(net.pos)
    dist, idx = cKDTree(wrapped, boxsize=boxsize).query(wrapped, k=2)
    close = np.flatnonzero(dist[:, 1] <= COINCIDENT)
    if close.size:
        i = int(close[0])
        j = int(idx[i, 1]) if int(idx[i, 1]) != i else int(idx[i, 0])
        raise InputError(f"disks {min(i, j)} and {max(i, j)} are at the same position (distance "
                         f"{float(dist[i, 1]):.1e}; {close.size} disk(s) in such pairs): their "
                         "pair direction is undefined")


def network_arrays(net: Network, stress=None) -> dict:
    """The arrays written for ``net`` (positions wrapped along periodic x)."""
    from .mechanics import particle_stress

    out = {
        "pos": net.box.wrap(net.pos),
        "diam": net.diam,
        "bonds": net.bonds.astype(np.int64),
        "box": np.asarray(net.box.lengths, dtype=np.float64),
        "periodic": np.asarray(net.box.periodic, dtype=bool),
        "stress": particle_stress(net) if stress is None else check_stress(stress, net.n),
    }
    if net.state is not None:
        out["state"] = net.state.astype(np.int8)
    if net.tether_k is not None:
        out["tether_anchor"] = net.tether_anchor
        out["tether_k"] = net.tether_k
    return out


def check_out_file(path) -> Path:
    """Validate an output file argument before any work: :class:`InputError` for an empty
    path, an existing directory or other non-regular file (a FIFO, a device, a socket: the
    atomic rename would replace it), or a parent that is a file or not writable."""
    if str(path).strip() == "":
        raise InputError("--out must name a file, got an empty path")
    path = Path(path)
    if path.is_dir():
        raise InputError(f"--out {path} is a directory: name the .npz file to write")
    if path.exists() and not path.is_file():
        raise InputError(f"--out {path} exists and is not a regular file (a FIFO, device or socket): "
                         "it is not replaced")
    check_parents(path)
    return path


def check_parents(path: Path) -> None:
    """The nearest existing ancestor of ``path`` must be a writable directory (what is missing
    below it can be created)."""
    for parent in Path(path).parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"--out {path}: {parent} is not a directory")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise InputError(f"--out {path}: {parent} is not writable")
            return


_UMASK = None


def umask() -> int:
    """The process umask (read once): results get ``0o666`` / ``0o777`` less it, not the
    ``0600`` / ``0700`` of mkstemp / mkdtemp."""
    global _UMASK
    if _UMASK is None:
        _UMASK = os.umask(0)
        os.umask(_UMASK)
    return _UMASK


def atomic_write(path, write_fn, suffix=""):
    """Write through a temporary file in the same folder, then rename into place."""
    atomic_write_all([(path, write_fn, suffix)])


def atomic_write_all(items) -> None:
    """Write several files all or none: ``items`` = ``[(path, write_fn, suffix), ...]``.

    Every file is first written to a temporary file beside its target
    (``write_fn(tmp)``); only when all are written are they renamed into place.
    A failure while writing (or a target that is a directory) removes the
    temporaries and the folders made for them and leaves the targets as they
    were.  The renames themselves are not one atomic step: an interrupt between
    two of them leaves the first target new and the second old.
    """
    for path, _, _ in items:
        if Path(path).is_dir():  # os.replace would fail only after the others were replaced
            raise IsADirectoryError(errno.EISDIR, "is a directory, not a file", str(path))
        if Path(path).exists() and not Path(path).is_file():  # a FIFO or device: never replaced
            raise OSError(errno.EEXIST, "exists and is not a regular file (not replaced)", str(path))
    made, temps = [], []
    try:
        for path, write_fn, suffix in items:
            path = Path(path)
            for p in reversed([path.parent, *path.parent.parents]):
                if not p.exists():
                    try:
                        p.mkdir()
                    except FileExistsError:  # made by someone else meanwhile: not ours to remove
                        continue
                    made.append(p)
            fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=suffix + ".part", dir=path.parent)
            os.close(fd)
            temps.append((tmp, path))
            write_fn(tmp)
            os.chmod(tmp, 0o666 & ~umask())
        for tmp, path in temps:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in temps:
            if os.path.exists(tmp):
                os.unlink(tmp)
        remove_made_dirs(made)
        raise


def lock_nowait(path) -> int | None:
    """Open ``path`` (a file or folder) and take an exclusive ``flock`` on it without waiting.

    Returns the descriptor, which holds the lock until ``os.close`` (or until the process
    ends, however it ends: no stale lock file); ``None`` on a file system without locks.
    Raises ``BlockingIOError`` when another process holds the lock.
    """
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise
    except OSError:
        os.close(fd)
        return None
    return fd


def remove_made_dirs(made) -> None:
    """Remove the folders ``made`` (outermost first in the list) innermost first, stopping at
    the first that is not empty or cannot be removed: undoes the ``mkdir`` calls of a failed
    write without touching what someone else put there."""
    for p in reversed(made):
        try:
            Path(p).rmdir()
        except OSError:
            break


def save_network(net: Network, path, stress=None) -> None:
    """Write ``net`` as a network file; ``stress`` defaults to sigma(i) of the given positions."""
    arrays = network_arrays(net, stress)

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    atomic_write(path, write)


# ----------------------------------------------------------------------------
# run directories
EVENT_COLUMNS = ("step", "n", "particle", "stress", "stress_max")
EVENTS_HEADER = ",".join(EVENT_COLUMNS)


def write_text(path, text: str) -> None:
    def write(tmp):
        with open(tmp, "w") as fh:
            fh.write(text)

    atomic_write(path, write)


def write_json(path, obj) -> None:
    import json

    from .cli import _json_default

    write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def events_csv(events) -> str:
    lines = [EVENTS_HEADER]
    lines += [f"{e.step},{e.n},{e.particle},{e.stress!r},{e.stress_max!r}" for e in events]
    return "\n".join(lines) + "\n"


def read_events(path) -> dict:
    """Parse ``events.csv`` (header ``step,n,particle,stress,stress_max``).

    Returns
    -------
    dict of lists: ``step``, ``n``, ``particle`` (int) and ``stress``,
    ``stress_max`` (float, None where the column is absent).

    Raises
    ------
    InputError
        Missing file or columns, non-numeric values, decreasing ``step`` or ``n``.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file (a run directory needs events.csv)")
    try:
        with open(path, newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                raise InputError(f"{path}: empty file, expected header {','.join(EVENT_COLUMNS)}")
            header = [h.strip() for h in header]
            missing = [c for c in ("step", "n", "particle") if c not in header]
            if missing:
                raise InputError(f"{path}: missing column(s) {', '.join(missing)} "
                                 f"(header {','.join(header)})")
            col = {c: header.index(c) for c in EVENT_COLUMNS if c in header}
            out = {c: [] for c in EVENT_COLUMNS}
            for lineno, row in enumerate(reader, start=2):
                if not row or all(not f.strip() for f in row):
                    continue
                if len(row) != len(header):
                    raise InputError(f"{path}: line {lineno} has {len(row)} fields, "
                                     f"header has {len(header)}")
                try:
                    for c in ("step", "n", "particle"):
                        out[c].append(int(row[col[c]]))
                    for c in ("stress", "stress_max"):
                        out[c].append(float(row[col[c]]) if c in col else None)
                except ValueError:
                    raise InputError(f"{path}: line {lineno}: non-numeric value") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: unreadable ({exc.__class__.__name__})") from None
    for c in ("step", "n", "particle"):
        v = out[c]
        if v and min(v) < 0:
            raise InputError(f"{path}: column '{c}' has a negative value ({min(v)})")
        if c != "particle" and any(b < a for a, b in zip(v, v[1:])):
            raise InputError(f"{path}: column '{c}' decreases")
    return out


def snapshot_name(n: int) -> str:
    return f"n{int(n):03d}.npz"


class GSDTrajectory:
    """Append one frame per equilibrium to a GSD (HOOMD schema) file.

    In a run: the n = 0 state, then one frame per protocol step that constricted at
    least one disk (several disks constricted in one step share its frame; ``agf/step``
    and ``agf/n`` link the frames to the rows of ``events.csv``).

    Types are the states (``inactive``, ``active``, ``constricted``); the particle
    stress is logged as ``particles/stress``; the step and n as ``agf/step`` and
    ``agf/n``.  The bonds (one type, ``bond``) are in frame 0 and so, for a reader, in every
    frame (they do not change in a run).  GSD boxes are periodic in every direction: along a free y the box
    height is the span of the disks plus a margin, and y is centred on zero.
    """

    TYPES = ["inactive", "active", "constricted"]

    def __init__(self, path, box):
        import gsd.fl

        self.box = box
        self.path = path
        # the low-level writer: a frame costs a few chunk writes instead of gsd.hoomd's
        # per-field comparison with frame 0 (readers take absent chunks from frame 0)
        self._file = gsd.fl.open(name=str(path), mode="w", application="agf-net",
                                 schema="hoomd", schema_version=[1, 4])
        self._y0 = None
        self._ly = None
        self._frames = 0

    def append(self, net, stress, step: int, n: int) -> None:
        pos = net.box.wrap(net.pos)
        Lx, Ly = net.box.lengths
        x = pos[:, 0] - 0.5 * Lx if net.box.periodic[0] else pos[:, 0]
        if self._y0 is None:
            if net.box.periodic[1]:
                self._y0, self._ly = 0.5 * Ly, Ly
            else:
                self._y0 = 0.5 * (pos[:, 1].min() + pos[:, 1].max())
                self._ly = 2.0 * (np.ptp(pos[:, 1]) + 4.0)
        y = pos[:, 1] - self._y0
        if net.box.periodic[1]:
            y = y - Ly * np.floor(y / Ly + 0.5)
        w = self._file.write_chunk
        w("configuration/step", np.array([step], dtype=np.uint64))
        if self._frames == 0:
            w("configuration/dimensions", np.array([2], dtype=np.uint8))
            w("configuration/box", np.array([Lx, self._ly, 1.0, 0.0, 0.0, 0.0], dtype=np.float32))
            width = max(len(t) for t in self.TYPES) + 1
            names = np.array(self.TYPES, dtype=np.dtype((bytes, width)))
            w("particles/types", names.view(np.int8).reshape(len(names), width))
            # the bonds never change in a run (constriction changes rest lengths, not pairs):
            # written once, in frame 0, from which readers take them for every frame
            w("bonds/N", np.array([net.n_bonds], dtype=np.uint32))
            if net.n_bonds:
                bond_type = np.array(["bond"], dtype=np.dtype((bytes, 5)))
                w("bonds/types", bond_type.view(np.int8).reshape(1, 5))
                w("bonds/typeid", np.zeros(net.n_bonds, dtype=np.uint32))
                w("bonds/group", np.asarray(net.bonds, dtype=np.uint32))
        w("particles/N", np.array([net.n], dtype=np.uint32))
        w("particles/typeid", np.asarray(net.state, dtype=np.uint32))
        xyz = np.zeros((net.n, 3), dtype=np.float32)
        xyz[:, 0], xyz[:, 1] = x, y
        w("particles/position", xyz)
        w("particles/diameter", net.diam.astype(np.float32))
        w("log/particles/stress", np.asarray(stress, dtype=np.float64))
        w("log/agf/n", np.array([n], dtype=np.int64))
        w("log/agf/step", np.array([step], dtype=np.int64))
        self._file.end_frame()
        self._frames += 1

    def close(self) -> None:
        self._file.close()
        os.chmod(self.path, 0o666 & ~umask())  # gsd creates it 0o640: give it the other results' mode
