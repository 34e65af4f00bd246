"""The tiles put together: vertices welded across tile borders, the union checked.

Two tiles that use the same input point give it the same float64 coordinates (each pair's file
is mapped into the site frame whole, by the same matrix, before any crop), so vertices are
welded by exact equality. The checks are the border's: no edge shared by more than two
triangles, no triangle twice.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, Sequence, Tuple

import numpy as np


def read_tile(path: Path) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A tile PLY: ``(vertices (V, 3) float64, triangles (T, 3) int64, pair (V,) int32,
    source (V,) uint8)``."""
    from plyfile import PlyData

    ply = PlyData.read(str(path), known_list_len={"face": {"vertex_indices": 3}})
    v = ply["vertex"].data
    verts = np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float64)
    faces = ply["face"].data["vertex_indices"]
    tris = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    return verts, tris, np.asarray(v["pair"]), np.asarray(v["source"])


def weld(
    parts: Sequence[Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Concatenate tile meshes, merging exactly equal vertices; same tuple layout as
    :func:`read_tile`."""
    verts, tris, pair, src = [], [], [], []
    base = 0
    for v, t, p, s in parts:
        verts.append(v)
        tris.append(t + base)
        pair.append(p)
        src.append(s)
        base += len(v)
    if not verts:
        return (
            np.zeros((0, 3)),
            np.zeros((0, 3), np.int64),
            np.zeros(0, np.int32),
            np.zeros(0, np.uint8),
        )
    v = np.ascontiguousarray(np.concatenate(verts))
    rows = v.view(np.dtype((np.void, v.dtype.itemsize * 3))).ravel()  # bitwise row equality
    _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
    t = inverse.ravel()[np.concatenate(tris)]
    return v[first], t, np.concatenate(pair)[first], np.concatenate(src)[first]


def edge_report(triangles: np.ndarray) -> Dict[str, Any]:
    """How the triangles share edges: ``edges``, ``boundary_edges`` (one triangle),
    ``nonmanifold_edges`` (more than two), ``max_triangles_per_edge``,
    ``duplicate_triangles`` (the same three vertices twice)."""
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if len(t) == 0:
        return {"edges": 0, "boundary_edges": 0, "nonmanifold_edges": 0,
                "max_triangles_per_edge": 0, "duplicate_triangles": 0}  # fmt: skip
    n = int(t.max()) + 1
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
    st = np.ascontiguousarray(np.sort(t, axis=1))
    _, tcounts = np.unique(st.view(np.dtype((np.void, 24))).ravel(), return_counts=True)
    return {
        "edges": int(len(counts)),
        "boundary_edges": int((counts == 1).sum()),
        "nonmanifold_edges": int((counts > 2).sum()),
        "max_triangles_per_edge": int(counts.max()),
        "duplicate_triangles": int((tcounts - 1).sum()),
    }


__all__ = ["edge_report", "read_tile", "weld"]
