"""Network files (``.npz``) as specified in INTERFACES.md; atomic writes."""
from __future__ import annotations

import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from .box import Box
from .errors import InputError
from .network import Network

REQUIRED = ("pos", "diam", "bonds", "box")


def load_network(path) -> Network:
    """Read and validate a network file; raise :class:`InputError` with one line on any problem."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(f"{path}: not a readable .npz file ({exc.__class__.__name__})") from None
    try:
        return network_from_arrays(arrays)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def network_from_arrays(arrays: dict) -> Network:
    for key in REQUIRED:
        if key not in arrays:
            raise InputError(f"missing required key '{key}'")
    try:
        pos = np.asarray(arrays["pos"], dtype=np.float64)
        diam = np.asarray(arrays["diam"], dtype=np.float64)
        box_len = np.asarray(arrays["box"], dtype=np.float64)
        bonds = np.asarray(arrays["bonds"])
    except (TypeError, ValueError):
        raise InputError("pos, diam and box must be numeric arrays") from None
    if bonds.size and not np.issubdtype(bonds.dtype, np.integer):
        if not np.all(np.isfinite(bonds)) or np.any(bonds != np.round(bonds)):
            raise InputError("bonds must be integer indices")
    bonds = bonds.astype(np.int64).reshape(-1, 2) if bonds.size else np.zeros((0, 2), np.int64)
    if bonds.size and bonds.shape[1] != 2:
        raise InputError(f"bonds must have shape (M, 2), got {arrays['bonds'].shape}")
    if box_len.shape != (2,):
        raise InputError(f"box must have shape (2,), got {box_len.shape}")
    if not np.all(np.isfinite(box_len)) or np.any(box_len <= 0):
        raise InputError(f"box lengths must be finite and positive, got {box_len.tolist()}")
    periodic = np.asarray(arrays.get("periodic", [True, False]))
    if periodic.shape != (2,):
        raise InputError(f"periodic must have shape (2,), got {periodic.shape}")
    box = Box(box_len, periodic.astype(bool))
    state = arrays.get("state")
    anchor, k = arrays.get("tether_anchor"), arrays.get("tether_k")
    if "stress" in arrays:
        s = np.asarray(arrays["stress"], dtype=np.float64)
        if s.shape != diam.shape or not np.all(np.isfinite(s)):
            raise InputError("stress must be finite with shape (N,)")
    return Network(pos, diam, bonds, box, state=state, tether_anchor=anchor, tether_k=k)


def network_arrays(net: Network, stress=None) -> dict:
    """The arrays written for ``net`` (positions wrapped along periodic x)."""
    from .mechanics import particle_stress

    out = {
        "pos": net.box.wrap(net.pos),
        "diam": net.diam,
        "bonds": net.bonds.astype(np.int64),
        "box": np.asarray(net.box.lengths, dtype=np.float64),
        "periodic": np.asarray(net.box.periodic, dtype=bool),
        "stress": particle_stress(net) if stress is None else np.asarray(stress, dtype=np.float64),
    }
    if net.state is not None:
        out["state"] = net.state.astype(np.int8)
    if net.tether_k is not None:
        out["tether_anchor"] = net.tether_anchor
        out["tether_k"] = net.tether_k
    return out


def atomic_write(path, write_fn, suffix=""):
    """Write through a temporary file in the same folder, then rename into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=suffix + ".part", dir=path.parent)
    os.close(fd)
    try:
        write_fn(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_network(net: Network, path, stress=None) -> None:
    """Write ``net`` as a network file; ``stress`` defaults to sigma(i) of the given positions."""
    arrays = network_arrays(net, stress)

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    atomic_write(path, write)
