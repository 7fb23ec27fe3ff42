"""One BLAS thread: results independent of the thread count, and faster here.

NumPy's bundled OpenBLAS splits a dot product of more than 10,000 elements
between threads, and the partial sums then add up in another order: the Newton
solver's CG and line search (``2N - 2`` unknowns) give other last bits at
N > 5000 with ``OPENBLAS_NUM_THREADS=2`` than with 1, and so do the constriction
runs that follow from them.  Every entry point of agf-net that runs a solver
(the command line, sweep workers, :func:`agf_net.relax`,
:func:`agf_net.run.run_protocol`, :func:`agf_net.check.check_equilibrium`, the
packing) therefore runs under
:func:`single_threaded`.  It also is the faster setting on small machines: the
vectors are short, and threads cost more in wake-ups than they save (SciPy's
L-BFGS-B on N = 512: 5x slower with OpenBLAS's default threads on a loaded
2-core machine).

A caller that times or drives the solvers directly (``NewtonSolver.minimize``)
gets the same results by running them inside ``with single_threaded():`` or
with ``OMP_NUM_THREADS=1`` in the environment, as the benchmark scripts do.

Examples
--------
>>> from agf_net.blas import single_threaded
>>> with single_threaded():
...     pass  # BLAS calls here use one thread; the old counts come back afterwards
"""
from __future__ import annotations

import contextlib
import functools
import threading

__all__ = ["kernels", "single_threaded"]


@functools.lru_cache(maxsize=1)
def _openblas_libraries() -> tuple:
    """``(package, ctypes library, path)`` of the OpenBLAS copies bundled with the NumPy and SciPy wheels."""
    libs = []
    try:
        import ctypes
        import glob
        import os

        import numpy as np
        import scipy

        for mod in (np, scipy):
            libdir = os.path.join(os.path.dirname(os.path.dirname(mod.__file__)), mod.__name__ + ".libs")
            for path in sorted(glob.glob(os.path.join(libdir, "*openblas*"))):
                libs.append((mod.__name__, ctypes.CDLL(path), path))
    except Exception:  # pragma: no cover - other platforms / builds
        libs = []
    return tuple(libs)


@functools.lru_cache(maxsize=1)
def _openblas_paths() -> frozenset:
    """Resolved file paths of the OpenBLAS copies bundled with the NumPy and SciPy wheels."""
    import os

    return frozenset(os.path.realpath(path) for _, _, path in _openblas_libraries())


def _symbol(lib, *names):
    """The first of ``names`` that ``lib`` exports (the wheels' OpenBLAS prefixes and suffixes)."""
    for name in names:
        fn = getattr(lib, name, None)
        if fn is not None:
            return fn
    return None


@functools.lru_cache(maxsize=1)
def _openblas_handles() -> tuple:
    """(get, set) thread-count functions of the OpenBLAS copies bundled with NumPy and SciPy."""
    import ctypes

    handles = []
    for _, lib, _ in _openblas_libraries():
        for get_name, set_name in (("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
                                   ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                                   ("openblas_get_num_threads", "openblas_set_num_threads")):
            get, set_ = _symbol(lib, get_name), _symbol(lib, set_name)
            if get is not None and set_ is not None:
                get.restype = ctypes.c_int
                set_.argtypes = [ctypes.c_int]
                handles.append((get, set_))
                break
    return tuple(handles)


def kernels() -> dict:
    """``{package: core}``: the CPU kernel set that each bundled OpenBLAS chose (e.g. ``"Haswell"``,
    also on AMD Zen, ``"Sandybridge"``, ``"SkylakeX"``; ``OPENBLAS_CORETYPE`` overrides it before
    the library loads, and the name reported is that of the kernels it selects).

    Results are bit for bit the same only with the same kernels: their dot products and
    ``daxpy`` round differently (vector width, fused multiply-add), SciPy's L-BFGS-B calls
    them, and a jammed packing, reached by a chaotic descent, then ends elsewhere (README,
    "Reproducibility").  Only the copies bundled with the NumPy and SciPy wheels are named:
    empty for other builds (conda's, a system OpenBLAS, Accelerate, MKL), whose dispatch
    ``threadpoolctl.threadpool_info()`` reports where it is installed.
    """
    import ctypes

    out = {}
    for package, lib, _ in _openblas_libraries():
        fn = _symbol(lib, "scipy_openblas_get_corename", "scipy_openblas_get_corename64_",
                     "openblas_get_corename")
        if fn is not None:
            fn.restype = ctypes.c_char_p
            name = fn()
            out[package] = name.decode(errors="replace") if name else "unknown"
    return out


_LOCK = threading.Lock()
_STATE = {"depth": 0, "undo": None}  # open blocks in the process, and how to restore the counts


@functools.lru_cache(maxsize=1)
def _threadpool_controller():
    """threadpoolctl's view of the BLAS libraries loaded at the first use (None without it).

    Made once: finding the libraries costs about 0.3 ms, a limit through the kept
    controller about 14 us.
    """
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:  # absent, or older than 3.0
        return None
    return ThreadpoolController()


def _limit_to_one():
    """Set one BLAS thread; return a function that restores the counts found.

    The OpenBLAS copies of the NumPy and SciPy wheels are set through their own functions:
    threadpoolctl 3.8 lets only one live Python thread (the first to set a count) change
    OpenBLAS's, so a block entered from another thread (a sweep's worker thread, say) did not
    get one thread through it.  threadpoolctl serves the other BLAS libraries it sees (for
    them its restriction remains).
    """
    handles = _openblas_handles()
    old = [int(get()) for get, _ in handles]
    for _, set_ in handles:
        set_(1)
    restore_others = _limit_others_to_one()

    def undo():
        restore_others()
        for (_, set_), k in zip(handles, old):
            set_(max(k, 1))
    return undo


def _limit_others_to_one():
    """threadpoolctl's limit of the BLAS libraries other than the wheels' OpenBLAS (its undo)."""
    controller = _threadpool_controller()
    if controller is None:
        return lambda: None
    import os

    others = [lib.filepath for lib in controller.lib_controllers
              if lib.user_api == "blas" and os.path.realpath(lib.filepath) not in _openblas_paths()]
    if not others:
        return lambda: None
    return controller.select(filepath=others).limit(limits=1).restore_original_limits


@contextlib.contextmanager
def single_threaded():
    """Run the block with one BLAS thread (the old counts are restored afterwards).

    Sets the OpenBLAS copies bundled with the NumPy/SciPy wheels through their own
    thread-count functions and, where ``threadpoolctl`` (3.0 or later) is installed, the
    other BLAS libraries it sees (loaded before the first use); a no-op where neither
    exists.  The setting is
    process-wide: blocks may nest and may overlap in several threads (a depth
    count under a lock sets one thread at the first entry and restores the old
    counts at the last exit).  Costs about 10 us (14 us with threadpoolctl).
    """
    with _LOCK:
        if _STATE["depth"] == 0:
            _STATE["undo"] = _limit_to_one()
        _STATE["depth"] += 1
    try:
        yield
    finally:
        with _LOCK:
            _STATE["depth"] -= 1
            if _STATE["depth"] == 0:
                undo, _STATE["undo"] = _STATE["undo"], None
                undo()
