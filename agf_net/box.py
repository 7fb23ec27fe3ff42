"""Simulation box: the only place that knows about periodicity.

A :class:`Box` owns minimum image, wrap and image counting.  Everything else
receives displacements that were already passed through
:meth:`Box.minimum_image`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    """Rectangular 2-D box, each direction periodic or free.

    Parameters
    ----------
    lengths : (2,) float
        ``[Lx, Ly]``.  A free direction's length is kept only as metadata.
    periodic : (2,) bool
        Default ``[True, False]``: periodic in x, free in y (the paper's geometry).

    Examples
    --------
    >>> b = Box([10.0, 10.0])
    >>> b.minimum_image(np.array([[9.0, 9.0]]))
    array([[-1.,  9.]])
    """

    lengths: np.ndarray
    periodic: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self):
        lengths = np.asarray(self.lengths, dtype=np.float64).reshape(2)
        periodic = np.array([True, False] if self.periodic is None else self.periodic,
                            dtype=bool).reshape(2)
        if not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
            raise ValueError(f"box lengths must be finite and positive, got {lengths.tolist()}")
        lengths.setflags(write=False)
        periodic.setflags(write=False)
        object.__setattr__(self, "lengths", lengths)
        object.__setattr__(self, "periodic", periodic)
        object.__setattr__(self, "_periodic_axes", tuple(int(k) for k in np.flatnonzero(periodic)))

    # ------------------------------------------------------------------
    @property
    def periodic_lengths(self) -> np.ndarray:
        """(2,) lengths along periodic directions, 0 along free ones."""
        return np.where(self.periodic, self.lengths, 0.0)

    def minimum_image(self, dr: np.ndarray, inplace: bool = False) -> np.ndarray:
        """Map displacements ``(..., 2)`` to their minimum image (a new array, or ``dr`` itself
        when ``inplace`` and ``dr`` is a float64 array)."""
        out = dr if inplace and isinstance(dr, np.ndarray) and dr.dtype == np.float64 else \
            np.array(dr, dtype=np.float64, copy=True)
        for k in self._periodic_axes:
            L = self.lengths[k]
            col = out[..., k]
            col -= L * np.rint(col * (1.0 / L))
        return out

    def image_shift(self, dr: np.ndarray) -> np.ndarray:
        """Integer image counts ``(..., 2)`` with ``minimum_image(dr) = dr - shift * L``."""
        shift = np.rint(dr / self.lengths)
        shift[..., ~self.periodic] = 0.0
        return shift

    def wrap(self, pos: np.ndarray, axes=(0, 1)) -> np.ndarray:
        """Wrap positions ``(N, 2)`` into ``[0, L)`` along the periodic directions among ``axes``."""
        out = np.array(pos, dtype=np.float64, copy=True)
        for k in np.flatnonzero(self.periodic):
            if k not in axes:
                continue
            out[:, k] = np.mod(out[:, k], self.lengths[k])
            out[out[:, k] >= self.lengths[k], k] = 0.0  # mod can round up to L
        return out

    def unwrap(self, pos: np.ndarray, images: np.ndarray) -> np.ndarray:
        """Undo :meth:`wrap` given integer image counts ``(N, 2)``."""
        return np.asarray(pos) + np.asarray(images) * self.periodic_lengths

    def kdtree_boxsize(self, pos: np.ndarray):
        """Arguments for ``scipy.spatial.cKDTree``: (wrapped positions, boxsize)."""
        return self.wrap(pos), self.periodic_lengths

    def area(self) -> float:
        return float(self.lengths[0] * self.lengths[1])
