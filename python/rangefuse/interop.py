"""Objects of other libraries as rangefuse inputs, and rangefuse objects as theirs.

Inputs: every function that takes points or a mesh accepts, besides NumPy arrays,

- anything with ``__array__`` (array-likes of other libraries),
- an Open3D ``geometry.PointCloud`` (its ``points``) or ``geometry.TriangleMesh`` (its
  ``vertices`` and ``triangles``),
- a trimesh ``PointCloud`` or ``Trimesh`` (its ``vertices`` and ``faces``),
- rangefuse's own :class:`rangefuse.io.PointCloud` and :class:`rangefuse.io.MeshData`.

The objects are recognised by their type's module and name, so neither Open3D nor trimesh is
imported by rangefuse to read its inputs: they are never runtime dependencies. Outputs
(:func:`mesh_to_open3d`, :func:`mesh_to_trimesh`, :func:`points_to_open3d`, behind
``Mesh.to_open3d()`` and friends) import them on call and say which package to install when it
is missing.
"""

from __future__ import annotations

from typing import Any, Optional, Tuple

import numpy as np

from .errors import MissingDependencyError

__all__ = [
    "mesh_arrays",
    "mesh_to_open3d",
    "mesh_to_trimesh",
    "point_array",
    "points_to_open3d",
]


def _kind(value: Any) -> Tuple[str, str]:
    """(top-level package, class name) of ``value``'s type, without importing anything."""
    t = type(value)
    return (t.__module__ or "").split(".")[0], t.__name__


def point_array(value: Any) -> Optional[np.ndarray]:
    """The ``(N, 3)`` coordinates held by a point or mesh object of another library, or None.

    Parameters
    ----------
    value : object
        An Open3D ``PointCloud`` / ``TriangleMesh``, a trimesh ``PointCloud`` / ``Trimesh``,
        a :class:`rangefuse.io.PointCloud` / :class:`rangefuse.io.MeshData`, or an object
        with ``__array__``.

    Returns
    -------
    ndarray or None
        The coordinates (dtype as the object holds them: float64 for Open3D and trimesh), or
        None when ``value`` is none of these (a NumPy array, a list: the caller converts it).
    """
    if isinstance(value, np.ndarray):
        return None
    package, name = _kind(value)
    if package == "open3d":
        if name == "PointCloud":
            return np.asarray(value.points)
        if name == "TriangleMesh":
            return np.asarray(value.vertices)
    elif package == "trimesh":
        if name in ("PointCloud", "Trimesh"):
            return np.asarray(value.vertices)
    elif package == "rangefuse" and name in ("PointCloud", "MeshData"):
        return np.asarray(value.points if name == "PointCloud" else value.vertices)
    if hasattr(value, "__array__"):
        return np.asarray(value)
    return None


def mesh_arrays(value: Any) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """``(vertices (V, 3), triangles (T, 3))`` of a mesh object of another library, or None.

    Parameters
    ----------
    value : object
        An Open3D ``TriangleMesh``, a trimesh ``Trimesh`` or a
        :class:`rangefuse.io.MeshData`.

    Returns
    -------
    tuple of ndarray or None
        The vertex coordinates and the triangles' vertex indices, unvalidated (the
        :class:`rangefuse.Mesh` built from them checks them); None for any other object.
    """
    package, name = _kind(value)
    if package == "open3d" and name == "TriangleMesh":
        return np.asarray(value.vertices), np.asarray(value.triangles)
    if package == "trimesh" and name == "Trimesh":
        return np.asarray(value.vertices), np.asarray(value.faces)
    if package == "rangefuse" and name == "MeshData":
        return np.asarray(value.vertices), np.asarray(value.triangles)
    return None


def _import(package: str, purpose: str) -> Any:
    import importlib

    try:
        return importlib.import_module(package)
    except ImportError:
        raise MissingDependencyError(
            f"{purpose} needs the `{package}` package, which is not installed: "
            f"pip install {package}"
        ) from None


def mesh_to_open3d(vertices: np.ndarray, triangles: np.ndarray) -> Any:
    """An Open3D ``geometry.TriangleMesh`` of ``vertices`` (V, 3) float64 and ``triangles``
    (T, 3) integer indices (copied).

    Raises
    ------
    MissingDependencyError
        Open3D is not installed.
    """
    o3d = _import("open3d", "Mesh.to_open3d()")
    return o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(np.array(vertices, dtype=np.float64, order="C")),
        o3d.utility.Vector3iVector(np.array(triangles, dtype=np.int32, order="C")),
    )


def mesh_to_trimesh(vertices: np.ndarray, triangles: np.ndarray) -> Any:
    """A ``trimesh.Trimesh`` of ``vertices`` (V, 3) float64 and ``triangles`` (T, 3) integer
    indices, kept as given (``process=False``: no vertex merging or reordering).

    Raises
    ------
    MissingDependencyError
        trimesh is not installed.
    """
    trimesh = _import("trimesh", "Mesh.to_trimesh()")
    return trimesh.Trimesh(
        vertices=np.array(vertices, dtype=np.float64),
        faces=np.array(triangles, dtype=np.int64),
        process=False,
    )


def points_to_open3d(
    points: np.ndarray,
    *,
    colors: Optional[np.ndarray] = None,
    normals: Optional[np.ndarray] = None,
) -> Any:
    """An Open3D ``geometry.PointCloud`` of ``points`` (N, 3), with optional per-point
    ``colors`` (N, 3) (uint8 0-255 or float 0-1; Open3D holds float 0-1) and unit
    ``normals`` (N, 3).

    Raises
    ------
    MissingDependencyError
        Open3D is not installed.
    """
    o3d = _import("open3d", "PointCloud.to_open3d()")
    pc = o3d.geometry.PointCloud(
        o3d.utility.Vector3dVector(np.array(points, dtype=np.float64, order="C"))
    )
    if colors is not None:
        c = np.asarray(colors)
        c = c / 255.0 if c.dtype.kind in "iu" else c
        pc.colors = o3d.utility.Vector3dVector(np.array(c, dtype=np.float64, order="C"))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.array(normals, dtype=np.float64, order="C"))
    return pc
