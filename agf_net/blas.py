"""One BLAS thread: results independent of the thread count, and faster here.

NumPy's bundled OpenBLAS splits a dot product of more than 10,000 elements
between threads, and the partial sums then add up in another order: the Newton
solver's CG and line search (``2N - 2`` unknowns) give other last bits at
N > 5000 with ``OPENBLAS_NUM_THREADS=2`` than with 1, and so do the constriction
runs that follow from them.  Every entry point of agf-net that runs a solver
(the command line, sweep workers, :func:`agf_net.relax`,
:func:`agf_net.protocol.run_protocol`, the packing) therefore runs under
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

__all__ = ["single_threaded"]


@functools.lru_cache(maxsize=1)
def _openblas_handles() -> tuple:
    """(get, set) thread-count functions of the OpenBLAS copies bundled with NumPy and SciPy."""
    handles = []
    try:
        import ctypes
        import glob
        import os

        import numpy as np
        import scipy

        for mod in (np, scipy):
            libdir = os.path.join(os.path.dirname(os.path.dirname(mod.__file__)), mod.__name__ + ".libs")
            for path in sorted(glob.glob(os.path.join(libdir, "*openblas*"))):
                lib = ctypes.CDLL(path)
                for get_name, set_name in (("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
                                           ("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                                           ("openblas_get_num_threads", "openblas_set_num_threads")):
                    get, set_ = getattr(lib, get_name, None), getattr(lib, set_name, None)
                    if get is not None and set_ is not None:
                        get.restype = ctypes.c_int
                        set_.argtypes = [ctypes.c_int]
                        handles.append((get, set_))
                        break
    except Exception:  # pragma: no cover - other platforms / builds
        handles = []
    return tuple(handles)


@contextlib.contextmanager
def single_threaded():
    """Run the block with one BLAS thread (the old counts are restored afterwards).

    Uses ``threadpoolctl`` when it is installed (it also reaches other BLAS
    libraries, e.g. the one CHOLMOD links), else the thread-count functions of
    the OpenBLAS copies bundled with the NumPy/SciPy wheels; a no-op where
    neither exists.  The setting is process-wide while the block runs; nested
    blocks are fine.  Without threadpoolctl it costs a few microseconds.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        threadpool_limits = None
    if threadpool_limits is not None:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
        return
    handles = _openblas_handles()
    old = []
    for get, set_ in handles:
        old.append(int(get()))
        set_(1)
    try:
        yield
    finally:
        for (get, set_), k in zip(handles, old):
            set_(max(k, 1))
