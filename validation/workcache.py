"""Cached networks of the validation scripts, keyed by the code that made them.

The benchmarks cache packings and relaxed networks in ``validation/_work/`` (git-ignored), because
a packing takes seconds (N = 512) to minutes (N = 5000).  A cache file must never outlive the code
that produced it: until the eighth session the N = 512 benchmarks read a ``relaxed_n512_seed1.npz``
made by an earlier version of the packing code (1249 bonds; the current code makes 1257 from the same seed),
so their committed numbers were not what a fresh clone measures.  Every cache path therefore
carries :func:`code_digest`, a hash of the package's source and data files: after any change of
``agf_net`` the old files are no longer read (:func:`work_path` deletes them), and the network is
rebuilt.

Usage::

    from workcache import work_path
    path = work_path("relaxed_n512_seed1")   # validation/_work/relaxed_n512_seed1.<digest>.npz
"""
from __future__ import annotations

import functools
import hashlib
from pathlib import Path

HERE = Path(__file__).resolve().parent
WORK = HERE / "_work"
PACKAGE = HERE.parent / "agf_net"


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """First 12 hex digits of the sha256 over the package's ``*.py``, ``*.c`` and ``data/*`` files
    (relative path and bytes, in sorted order), the pair kernels in use (compiled or NumPy: their
    CG loops differ in the last bits) and the CPU kernels of NumPy's and SciPy's OpenBLAS
    (``agf_net.blas.kernels()``: another choice, e.g. under ``OPENBLAS_CORETYPE=Sandybridge``,
    makes another packing of the same seed, which must not be read back as this one's)."""
    from agf_net import blas, kernels

    tag = f"{kernels.backend()} {sorted(blas.kernels().items())}"
    h = hashlib.sha256(tag.encode() + b"\0")
    files = sorted(p for p in PACKAGE.rglob("*") if p.is_file()
                   and (p.suffix in (".py", ".c") or p.parent.name == "data") and "__pycache__" not in p.parts)
    for p in files:
        h.update(p.relative_to(PACKAGE).as_posix().encode() + b"\0")
        h.update(p.read_bytes() + b"\0")
    return h.hexdigest()[:12]


def work_path(stem: str, suffix: str = ".npz") -> Path:
    """``validation/_work/<stem>.<code digest><suffix>``; creates ``validation/_work/``.

    Files of the same stem made by other versions of the code are deleted: they can never be
    read again."""
    digest = code_digest()
    WORK.mkdir(exist_ok=True)
    for old in WORK.glob(f"{stem}.*{suffix}"):
        tag = old.name[len(stem) + 1:len(old.name) - len(suffix)]
        if len(tag) == len(digest) and tag != digest and all(c in "0123456789abcdef" for c in tag):
            old.unlink(missing_ok=True)
    return WORK / f"{stem}.{digest}{suffix}"
