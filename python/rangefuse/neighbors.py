"""Nearest-neighbour queries over a point set (a k-d tree in the Rust core)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from . import _core
from ._validate import as_points, check_count, check_num_threads, check_positive


@dataclass(frozen=True)
class RadiusNeighbors:
    """Neighbours within a radius, in compressed rows.

    The neighbours of query ``i`` are ``indices[offsets[i]:offsets[i + 1]]``, closest first,
    at ``distances[offsets[i]:offsets[i + 1]]``.

    Attributes
    ----------
    offsets : (M + 1,) int64
    indices : (T,) int64, into the indexed points
    distances : (T,) float64, Euclidean, in data units
    """

    offsets: np.ndarray
    indices: np.ndarray
    distances: np.ndarray

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, i: int) -> Tuple[np.ndarray, np.ndarray]:
        """``(indices, distances)`` of query ``i``."""
        lo, hi = self.offsets[i], self.offsets[i + 1]
        return self.indices[lo:hi], self.distances[lo:hi]

    def counts(self) -> np.ndarray:
        """The number of neighbours of each query, ``(M,)`` int64."""
        return np.diff(self.offsets)


class KdTree:
    """A k-d tree over ``(N, 3)`` points, queried in parallel.

    Parameters
    ----------
    points : (N, 3) float64 or float32
        The points to index, any memory order; N >= 1, all finite.

    Examples
    --------
    >>> import numpy as np, rangefuse
    >>> tree = rangefuse.KdTree(np.array([[0.0, 0, 0], [1.0, 0, 0]]))
    >>> d, i = tree.query(np.array([[0.9, 0, 0]]))
    >>> int(i[0]), round(float(d[0]), 6)
    (1, 0.1)
    """

    def __init__(self, points: np.ndarray) -> None:
        self._tree = _core.KdTree(as_points(points, "points"))

    def __len__(self) -> int:
        return len(self._tree)

    @property
    def points(self) -> np.ndarray:
        """The indexed points, ``(N, 3)`` float64 (a copy)."""
        return self._tree.points

    def query(
        self, points: np.ndarray, k: int = 1, *, num_threads: Optional[int] = None
    ) -> Tuple[np.ndarray, np.ndarray]:
        """The ``k`` nearest indexed points of each query point.

        Returns
        -------
        distances : (M,) float64 if k == 1 else (M, k), Euclidean, closest first
        indices : (M,) int64 if k == 1 else (M, k)
        """
        q = as_points(points, "points", min_count=0)
        k = check_count(k, "k")
        if k > len(self):
            from .errors import InvalidInputError

            raise InvalidInputError(f"`k` = {k} exceeds the {len(self)} indexed points")
        sq, idx = self._tree.knn(q, k, check_num_threads(num_threads))
        dist, idx = np.sqrt(sq), idx.astype(np.int64)
        if k == 1:
            return dist[:, 0], idx[:, 0]
        return dist, idx

    def query_radius(
        self,
        points: np.ndarray,
        radius: float,
        *,
        max_neighbors: Optional[int] = None,
        num_threads: Optional[int] = None,
    ) -> RadiusNeighbors:
        """Every indexed point within ``radius`` (inclusive) of each query point.

        ``max_neighbors`` keeps only the closest ones per query.
        """
        q = as_points(points, "points", min_count=0)
        radius = check_positive(radius, "radius")
        if max_neighbors is not None:
            max_neighbors = check_count(max_neighbors, "max_neighbors")
        offsets, sq, idx = self._tree.radius(
            q, radius, max_neighbors, check_num_threads(num_threads)
        )
        return RadiusNeighbors(offsets, idx.astype(np.int64), np.sqrt(sq))
