"""Simulation box: the only place that knows about periodicity.

A :class:`Box` owns minimum image, wrap and image counting.  Everything else
receives displacements that were already passed through
:meth:`Box.minimum_image`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError


@dataclass(frozen=True, eq=False)
class Box:
    """Rectangular 2-D box, each direction periodic or free.

    Parameters
    ----------
    lengths : (2,) float
        ``[Lx, Ly]``.  A free direction's length is kept only as metadata.
    periodic : (2,) bool
        Default ``[True, False]``: periodic in x, free in y (the paper's geometry).

    Boxes compare equal (and hash alike) when their lengths and periodicity are equal.

    Examples
    --------
    >>> b = Box([10.0, 10.0])
    >>> b.minimum_image(np.array([[9.0, 9.0]]))
    array([[-1.,  9.]])
    >>> b.wrap(np.array([[-1.0, -1.0]]))
    array([[ 9., -1.]])
    """

    lengths: np.ndarray
    periodic: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self):
        try:
            lengths = np.asarray(self.lengths, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"box lengths must be two numbers, got {self.lengths!r}") from None
        periodic = np.asarray([True, False] if self.periodic is None else self.periodic)
        if lengths.shape != (2,):
            raise InputError(f"box lengths must be two numbers [Lx, Ly], got shape {lengths.shape}")
        if periodic.shape != (2,) or not (periodic.dtype == bool or (
                periodic.dtype.kind in "iu" and np.isin(periodic, (0, 1)).all())):
            raise InputError(f"periodic must be two booleans [x, y], got {self.periodic!r}")
        lengths, periodic = lengths.copy(), periodic.astype(bool)
        if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
            raise InputError(f"box lengths must be finite and positive, got {lengths.tolist()}")
        lengths.setflags(write=False)
        periodic.setflags(write=False)
        object.__setattr__(self, "lengths", lengths)
        object.__setattr__(self, "periodic", periodic)
        object.__setattr__(self, "_periodic_axes", tuple(int(k) for k in np.flatnonzero(periodic)))

    def __setstate__(self, state):  # pickle and deepcopy: NumPy does not keep the read-only flag
        self.__dict__.update(state)
        self.lengths.setflags(write=False)
        self.periodic.setflags(write=False)

    def __eq__(self, other) -> bool:
        if not isinstance(other, Box):
            return NotImplemented
        return (np.array_equal(self.lengths, other.lengths)
                and np.array_equal(self.periodic, other.periodic))

    def __hash__(self) -> int:
        return hash((tuple(self.lengths.tolist()), tuple(self.periodic.tolist())))

    def __repr__(self) -> str:
        return f"Box(lengths={self.lengths.tolist()}, periodic={self.periodic.tolist()})"

    # ------------------------------------------------------------------
    @property
    def periodic_lengths(self) -> np.ndarray:
        """(2,) lengths along periodic directions, 0 along free ones."""
        return np.where(self.periodic, self.lengths, 0.0)

    def minimum_image(self, dr: np.ndarray, inplace: bool = False) -> np.ndarray:
        """Map displacements ``(..., 2)`` to their minimum image (a new array, or ``dr`` itself
        when ``inplace`` and ``dr`` is a float64 array).

        Along a periodic direction the result lies in ``[-L/2, L/2]``; a displacement of
        exactly half the box (an odd multiple of ``L/2``) has two minimum images at the same
        distance, and which one is returned follows NumPy's round-half-to-even.  No pair of
        the model is ever that far apart (interaction ranges are checked to stay below L/2).
        """
        out = dr if inplace and isinstance(dr, np.ndarray) and dr.dtype == np.float64 else \
            np.array(dr, dtype=np.float64, copy=True)
        for k in self._periodic_axes:
            L = self.lengths[k]
            col = out[..., k]
            col -= L * np.rint(col * (1.0 / L))
        return out

    def image_shift(self, dr: np.ndarray) -> np.ndarray:
        """Image counts ``(..., 2)`` int64 with ``minimum_image(dr) = dr - shift * L`` for every
        ``dr`` not within round-off of an odd multiple of ``L / 2`` (there the two round the
        half differently; bonds are shorter than ``L / 2`` by validation)."""
        shift = np.rint(np.asarray(dr, dtype=np.float64) / self.lengths)
        shift[..., ~self.periodic] = 0.0
        return shift.astype(np.int64)

    def wrap(self, pos: np.ndarray, axes=(0, 1)) -> np.ndarray:
        """Wrap positions ``(..., 2)`` into ``[0, L)`` along the periodic directions among ``axes``
        (an axis index or a sequence of them).  ``unwrap(wrapped, images)`` undoes it with the
        image counts ``np.rint((pos - wrapped) / L)``."""
        axes = (axes,) if np.isscalar(axes) else tuple(axes)
        out = np.array(pos, dtype=np.float64, copy=True)
        for k in np.flatnonzero(self.periodic):
            if k not in axes:
                continue
            col = np.mod(out[..., k], self.lengths[k])
            out[..., k] = np.where(col >= self.lengths[k], 0.0, col)  # mod can round up to L
        return out

    def unwrap(self, pos: np.ndarray, images: np.ndarray) -> np.ndarray:
        """Undo :meth:`wrap` given integer image counts ``(N, 2)``."""
        return np.asarray(pos) + np.asarray(images) * self.periodic_lengths

    def kdtree_boxsize(self, pos: np.ndarray):
        """Arguments for ``scipy.spatial.cKDTree``: (wrapped positions, boxsize)."""
        return self.wrap(pos), self.periodic_lengths

    def area(self) -> float:
        return float(self.lengths[0] * self.lengths[1])
