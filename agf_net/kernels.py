"""Compiled kernels (optional): the NumPy kernels' arithmetic without their per-call overhead.

At N = 512 one evaluation of energy and forces is some twenty NumPy calls on arrays of ~2000
pairs, and the Newton loop makes about six of them and five Hessian assemblies per equilibrium:
most of that time is NumPy's per-call overhead and the temporaries, not arithmetic.
``agf_net/_kernels.c`` (built by ``pip install`` when a C compiler and Python's headers are
there; ``scripts/install.sh`` installs both) does the same arithmetic in one pass per kernel,
operation by operation in NumPy's order and without fused multiply-adds, so that the pair
kernels' results are identical to the last bit (``tests/test_kernels.py``); with the compiled CG
loop (below) a run has the same events, and states equal to round-off, with and without it.

* :func:`pair_forces` -- pair vectors, distances, the interacting mask, the force coefficients
  ``V'/r``, the energies of the interacting pairs and the forces on the disks
  (:func:`agf_net.mechanics.energy_forces`);
* :func:`hessian_data` -- the 2x2 stiffness blocks and the Hessian's CSC data through the
  pattern assembler's matrix (:meth:`agf_net.mechanics.PatternAssembler.assemble_at`);
* ``native.pcg`` -- the Newton solver's preconditioned CG loop, CHOLMOD's triangular solves called
  back (:meth:`agf_net.solvers.newton.NewtonSolver._pcg_compiled`); ``native.half_top_two`` and
  ``native.max_norm2`` -- the pair list's displacement bound and ``max_i |F_i|``;
* :func:`pairs_within` -- the candidate pairs of a pair list by a cell list instead of SciPy's
  k-d tree (the same pairs, in the same order, except for pairs at the range within round-off,
  which do not interact: the range exceeds every contact distance by the skin).

Without the extension (or with ``AGF_NET_KERNELS=numpy`` in the environment) :data:`native`
is None and agf-net runs the NumPy kernels (:func:`numpy_kernels` does that for a block of code).
The energy, force, Hessian and pair-list kernels give the NumPy kernels' bits; the CG loop
(``native.pcg``, :meth:`agf_net.solvers.newton.NewtonSolver._pcg_compiled`) sums its dot products
in a fixed order of its own instead of BLAS's, so equilibria agree with the NumPy path to
round-off, not to the bit (``tests/test_kernels.py``).  Measured against the NumPy kernels in the
same run: ``validation/bench_equilibrium.py`` (columns ``numpy_equilibrium_ms`` and
``compiled_speedup``).
"""
from __future__ import annotations

import contextlib
import os
import warnings

import numpy as np

API = 2  # the calling conventions of agf_net/_kernels.c (its module constant API)
_ASKED_NUMPY = os.environ.get("AGF_NET_KERNELS", "").strip().lower() == "numpy"
_MISSING = None  # why the extension could not be imported
if _ASKED_NUMPY:
    native = None
else:
    try:
        from . import _kernels as native
    except ImportError as exc:  # not built (no compiler at install time): the NumPy kernels
        native = None
        _MISSING = str(exc)
    else:
        if getattr(native, "API", None) != API:  # a stale build of another version of the C file
            _MISSING = (f"agf_net._kernels has API {getattr(native, 'API', None)}, this agf-net needs "
                        f"{API}: a build of another version")
            native = None
_warned = False


def warn_if_missing() -> None:
    """Say once per process that the compiled kernels are missing (a costlier path), unless the
    NumPy kernels were asked for (``AGF_NET_KERNELS=numpy``)."""
    global _warned
    if _MISSING is None or _warned:
        return
    _warned = True
    warnings.warn(f"agf-net's compiled kernels are not built ({_MISSING}): running the NumPy kernels, "
                  "about 1.2-1.4x slower at N = 512; `pip install -e .` with a C compiler and Python's "
                  "headers builds them (AGF_NET_KERNELS=numpy silences this)", stacklevel=3)


@contextlib.contextmanager
def numpy_kernels():
    """Run the NumPy kernels inside the ``with`` block (e.g. to time them against the compiled
    ones in one process); the compiled ones, where built, again after it.  Not thread-safe."""
    global native
    saved = native
    native = None
    try:
        yield
    finally:
        native = saved


def check_index(a, bound: int, what: str) -> None:
    """Raise ValueError unless every entry of ``a`` lies in ``[0, bound)``.  The compiled kernels
    follow their index arrays without checking them on every call; the structures that hold them
    (:class:`~agf_net.mechanics.PairList`, :class:`~agf_net.mechanics.HessianPattern`,
    :class:`~agf_net.mechanics.PatternAssembler`) call this once, where they build them."""
    a = np.asarray(a)
    if a.size and (int(a.min()) < 0 or int(a.max()) >= bound):
        raise ValueError(f"agf-net internal error: {what} index out of range [0, {bound})")


def backend() -> str:
    """``"compiled"`` or ``"numpy"``: which pair kernels this process uses."""
    return "numpy" if native is None else "compiled"


def contiguous_f8(a) -> bool:
    """Is ``a`` a C-contiguous float64 ndarray (what the kernels read without a copy)?"""
    return isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous


def box_args(box) -> tuple:
    """``(Lx, 1/Lx, px, Ly, 1/Ly, py)`` of a :class:`~agf_net.box.Box` for the kernels (the
    reciprocal computed as :meth:`Box.minimum_image` computes it)."""
    out = []
    for k in range(2):
        L = box.lengths[k]
        out += [float(L), float(1.0 / L), int(bool(box.periodic[k]))]
    return tuple(out)


def pair_forces(pos, i, j, bonded, dij, box, scatter):
    """Geometry, interacting pairs' energies and forces of a pair list in one pass.

    Parameters
    ----------
    pos : (N, 2) float64, C-contiguous
    i, j : (P,) int64
    bonded : (P,) bool
    dij : (P,) float64
    box : tuple from :func:`box_args`
    scatter : RawCSR (N, P) with int32 indices (``PairList.scatter``; its +-1 weights are implied)

    Returns
    -------
    dr (P, 2), r (P,), on (P,) bool, coef (P,), e_on (m,), forces (N, 2)
        ``e_on`` holds the energies of the ``m`` interacting pairs in pair order.
    """
    P, N = len(i), len(pos)
    dr = np.empty((P, 2))
    r = np.empty(P)
    on = np.empty(P, dtype=bool)
    coef = np.empty(P)
    e = np.empty(P)
    forces = np.empty((N, 2))
    m = native.pair_forces(pos, i, j, bonded, dij, box, scatter.indptr, scatter.indices,
                           dr, r, on, coef, e, forces)
    return dr, r, on, coef, e[:m], forces


def hessian_data(dr, r, on, coef, d2e, M, out, extra=None, extra_dst=None, extra_src=None):
    """Write the Hessian data ``M @ K.ravel()`` into ``out`` (nnz,), ``K`` the pairs' 2x2
    stiffness blocks (:func:`agf_net.mechanics.pair_stiffness`), then add
    ``extra[extra_src]`` at ``extra_dst`` (distinct slots; int64) unless ``extra`` is None.
    ``M`` is a RawCSR whose ``indptr`` and ``indices`` have the same integer type."""
    K = np.empty(4 * len(r))
    native.hessian_data(dr, r, on, coef, d2e, M.indptr, M.indices, M.data, K, out,
                        M.indices.dtype == np.int64, extra, extra_dst, extra_src)
    return out


def pairs_within(pos, box, rmax: float):
    """All pairs ``i < j`` within ``rmax`` (minimum image), ``(P, 2)`` int64 in lexicographic
    order, by a cell list; None for positions that are not all finite (the caller's k-d tree
    decides what to do with them).  ``box`` is a :class:`~agf_net.box.Box`."""
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    geo = box_args(box)
    out = np.empty((8 * len(pos) + 16, 2), dtype=np.int64)
    m = native.pairs_within(pos, geo, float(rmax), out)
    if m < 0:
        return None
    if m > len(out):
        out = np.empty((m, 2), dtype=np.int64)
        native.pairs_within(pos, geo, float(rmax), out)
    return out[:m].copy() if m < len(out) // 2 else out[:m]
