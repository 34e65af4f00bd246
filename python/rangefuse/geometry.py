"""Geometry: the PCA principal frame, 2.5D Delaunay meshes, point-to-mesh distance, filters.

Every kernel runs in the Rust core with the GIL released. Point sets are ``(N, 3)`` float64 or
float32 arrays in any memory order, in the units of the data (metres unless said).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import _core
from ._validate import as_points, as_rigid, check_count, check_num_threads, check_positive
from .errors import InvalidInputError, InvalidTypeError
from .interop import mesh_arrays, mesh_to_open3d, mesh_to_trimesh

__all__ = [
    "Mesh",
    "MeshDistance",
    "PrincipalFrame",
    "delaunay_2_5d",
    "mesh_distance",
    "pca_align",
    "principal_frame",
    "remove_statistical_outliers",
    "voxel_downsample",
]


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _check_finite_rows(arr: np.ndarray, name: str) -> None:
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise InvalidInputError(
            f"`{name}` has a non-finite value (NaN or inf) in row {int(np.argmax(bad))}"
        )


def _as_triangles(value: Any, n_vertices: int) -> np.ndarray:
    """``value`` as a C-contiguous ``(M, 3)`` uint32 array of indices below ``n_vertices``."""
    arr = np.asarray(value)
    if arr.size == 0 and arr.dtype.kind == "f" and not isinstance(value, np.ndarray):
        arr = arr.astype(np.int64)  # an empty Python list
    if arr.dtype.kind not in "iu":
        raise InvalidTypeError(f"`triangles` must be an integer array, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidInputError(f"`triangles` must have shape (M, 3), got {arr.shape}")
    if arr.size:
        lo, hi = int(arr.min()), int(arr.max())
        if lo < 0:
            raise InvalidInputError(f"`triangles` holds the negative index {lo}")
        if hi >= n_vertices:
            raise InvalidInputError(
                f"`triangles` holds index {hi}, out of range for {n_vertices} vertices"
            )
    return np.ascontiguousarray(arr, dtype=np.uint32)


@dataclass(frozen=True)
class PrincipalFrame:
    """The principal frame of a point set (the terrain paper's common reference frame).

    Attributes
    ----------
    centroid : (3,) float64
        The mean of the points, in data units.
    axes : (3, 3) float64
        The principal axes as columns, in the input frame, ordered by decreasing variance and
        right-handed (``det = +1``). Each axis's sign is fixed by the data (the third moment of
        the projections on the first two axes is positive), so the frame rotates with the
        cloud.
    variances : (3,) float64
        The variances along the axes (eigenvalues of the covariance divided by N, like
        ``numpy.var``), decreasing, in squared data units.
    t_frame_input : (4, 4) float64
        Maps input points into the frame: ``p_frame = axes.T @ (p - centroid)``.
    """

    centroid: np.ndarray
    axes: np.ndarray
    variances: np.ndarray
    t_frame_input: np.ndarray

    def to_frame(self, points: np.ndarray) -> np.ndarray:
        """``points`` (N, 3) expressed in the frame, ``(N, 3)`` float64."""
        p = as_points(points, "points", min_count=0)
        return (p - self.centroid) @ self.axes


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh: ``vertices`` (N, 3) float64 and ``triangles`` (M, 3) uint32.

    Built by :func:`delaunay_2_5d`, or by users from their own arrays, which are validated
    (finite vertices, integer indices in range) and copied into read-only arrays.

    Attributes
    ----------
    vertices : (N, 3) float64
        Vertex positions, in data units.
    triangles : (M, 3) uint32
        Indices into ``vertices``. Delaunay meshes are counter-clockwise seen from +z.
    vertex_of_input : (P,) uint32 or None
        From :func:`delaunay_2_5d`: for each input point, the vertex it became or was merged
        into.
    duplicates_merged : int
        From :func:`delaunay_2_5d`: the number of input points merged into an earlier one.
    triangles_dropped : int
        From :func:`delaunay_2_5d`: the number of triangles dropped by ``max_edge_length``.

    Examples
    --------
    >>> import numpy as np, rangefuse
    >>> m = rangefuse.Mesh(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), [[0, 1, 2]])
    >>> float(m.area())
    0.5
    """

    vertices: np.ndarray
    triangles: np.ndarray
    vertex_of_input: np.ndarray | None = None
    duplicates_merged: int = 0
    triangles_dropped: int = 0
    _index: list = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        v = as_points(self.vertices, "vertices")
        if v is self.vertices:
            v = v.copy()
        _check_finite_rows(v, "vertices")
        t = _as_triangles(self.triangles, len(v))
        if t is self.triangles:
            t = t.copy()
        object.__setattr__(self, "vertices", _readonly(v))
        object.__setattr__(self, "triangles", _readonly(t))
        if self.vertex_of_input is not None:
            object.__setattr__(self, "vertex_of_input", _readonly(np.asarray(self.vertex_of_input)))

    @classmethod
    def _from_core(
        cls,
        vertices: np.ndarray,
        triangles: np.ndarray,
        vertex_of_input: np.ndarray,
        duplicates_merged: int,
        triangles_dropped: int,
    ) -> Mesh:
        """A mesh from fresh arrays the core built and validated: no checks, no copies."""
        mesh = object.__new__(cls)
        for name, value in (
            ("vertices", _readonly(vertices)),
            ("triangles", _readonly(triangles)),
            ("vertex_of_input", _readonly(vertex_of_input)),
            ("duplicates_merged", duplicates_merged),
            ("triangles_dropped", triangles_dropped),
            ("_index", []),
        ):
            object.__setattr__(mesh, name, value)
        return mesh

    def __len__(self) -> int:
        """The number of triangles."""
        return len(self.triangles)

    def triangle_areas(self) -> np.ndarray:
        """The area of each triangle, ``(M,)`` float64, in squared data units."""
        return 0.5 * np.linalg.norm(self._cross(), axis=1)

    def area(self) -> float:
        """The total area of the triangles, in squared data units."""
        return float(self.triangle_areas().sum())

    def normals(self) -> np.ndarray:
        """Unit face normals ``(M, 3)`` float64 by the right-hand rule (+z for ccw triangles
        seen from above); zero for degenerate triangles."""
        n = self._cross()
        length = np.linalg.norm(n, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(length > 0, n / np.where(length > 0, length, 1.0), 0.0)

    def to_open3d(self) -> Any:
        """This mesh as an Open3D ``geometry.TriangleMesh`` (a copy; needs Open3D).

        Raises
        ------
        MissingDependencyError
            Open3D is not installed.
        """
        return mesh_to_open3d(self.vertices, self.triangles)

    def to_trimesh(self) -> Any:
        """This mesh as a ``trimesh.Trimesh`` (a copy, vertices and faces kept in order; needs
        trimesh).

        Raises
        ------
        MissingDependencyError
            trimesh is not installed.
        """
        return mesh_to_trimesh(self.vertices, self.triangles)

    def _cross(self) -> np.ndarray:
        a, b, c = (self.vertices[self.triangles[:, k]] for k in range(3))
        return np.cross(b - a, c - a)

    def _mesh_index(self) -> Any:
        """The core's BVH over the triangles, built once per mesh."""
        if not self._index:
            self._index.append(_core.MeshIndex(self.vertices, self.triangles))
        return self._index[0]


@dataclass(frozen=True)
class MeshDistance:
    """Distances from query points to a mesh (:func:`mesh_distance`), one row per point.

    Attributes
    ----------
    distances : (P,) float64
        Euclidean distance to the closest point of the mesh, in data units.
    signed_distances : (P,) float64
        ``distances`` signed by the side: positive where the triangle normals point (above a
        Delaunay terrain mesh), by the angle-weighted pseudo-normal of the closest face, edge
        or vertex (Baerentzen and Aanaes 2005), so that the sign is right at edges too.
    closest_points : (P, 3) float64
        The closest point of the mesh, in data units.
    triangle_indices : (P,) int64
        The triangle holding the closest point (the lowest index on ties).
    vertical_offsets : (P,) float64 or None
        With ``vertical=True``: ``z - z_mesh(x, y)``, the elevation of each point above the
        surface directly below or above it, NaN outside the mesh's x-y footprint.
    """

    distances: np.ndarray
    signed_distances: np.ndarray
    closest_points: np.ndarray
    triangle_indices: np.ndarray
    vertical_offsets: np.ndarray | None = None


def apply_rotation(r: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """``r`` (3, 3) applied to each row of ``vectors`` (N, 3), unchecked (normals, directions).

    einsum rather than ``vectors @ r.T``: numpy's matmul sends a 3-wide inner dimension to
    BLAS, which measured 67 ms against 6 ms for 300k points on this 2-core machine.
    """
    return np.einsum("ij,nj->ni", r, vectors)


def apply_transform(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``t`` (4, 4) applied to ``points`` (N, 3), unchecked: the internal fast path.

    Large float64 clouds go through the core's parallel loop (equal to the einsum up to the
    sums' rounding; 1M points: 17-38 ms against 35-74 ms in a one-off timing under load, not a
    kept benchmark).
    """
    if points.ndim == 2 and points.shape[1] == 3 and len(points) >= 50_000:
        if points.dtype == np.float64:
            return _core.apply_transform(points, np.ascontiguousarray(t, dtype=np.float64))
    return apply_rotation(t[:3, :3], points) + t[:3, 3]


def invert_transform(t: np.ndarray) -> np.ndarray:
    """The inverse of a rigid (4, 4) transform (transposed rotation), unchecked."""
    r = t[:3, :3]
    out = np.eye(4)
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ t[:3, 3]
    return out


def transform_from_rotvec(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """The (4, 4) rigid transform of a rotation vector (axis times angle, radians; OpenCV's
    Rodrigues) and a translation."""
    import cv2

    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]
    t[:3, 3] = np.asarray(tvec, dtype=np.float64).ravel()
    return t


def transform_error(t_est: np.ndarray, t_true: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in the transforms' units) of ``t_est``
    against ``t_true``: the angle and the translation of ``inv(t_true) @ t_est``."""
    d = invert_transform(np.asarray(t_true, dtype=np.float64)) @ np.asarray(t_est, np.float64)
    c = np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(c))), float(np.linalg.norm(d[:3, 3]))


def transform_points(t_target_source: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map points from the source frame into the target frame.

    Parameters
    ----------
    t_target_source : ndarray, shape (4, 4), float
        A rigid transform (checked: orthonormal rotation, last row ``0 0 0 1``).
    points : ndarray, shape (N, 3), float64 or float32
        Points in the source frame, any units (the translation's).

    Returns
    -------
    ndarray, shape (N, 3), float64
        ``R p + t`` for each point.

    Raises
    ------
    InvalidInputError
        ``points`` not (N, 3) or not finite (the row is named), ``t_target_source`` not a
        rigid 4x4 transform.
    """
    t = as_rigid(t_target_source, "t_target_source")
    return apply_transform(t, as_points(points, "points", min_count=0))


def principal_frame(points: np.ndarray) -> PrincipalFrame:
    """The principal frame (PCA) of a point set.

    Parameters
    ----------
    points : (N, 3) float64 or float32
        N >= 3 finite points, not all identical.

    Returns
    -------
    PrincipalFrame

    Raises
    ------
    InvalidInputError
        Wrong shape, fewer than 3 points, a NaN/inf row.
    DegenerateInputError
        All points identical.

    Examples
    --------
    >>> import numpy as np, rangefuse
    >>> pts = np.array([[0.0, 0, 0], [0.1, 1, 0], [0, 2, 0.1], [0, 3, 0]])
    >>> f = rangefuse.principal_frame(pts)
    >>> round(abs(float(f.axes[1, 0])), 2), round(float(f.variances[0]), 2)
    (1.0, 1.25)
    """
    p = as_points(points, "points", min_count=3)
    centroid, axes, variances, t = _core.principal_frame(p)
    return PrincipalFrame(centroid, axes, variances, t)


def pca_align(
    source: np.ndarray, target: np.ndarray, *, num_threads: int | None = None
) -> np.ndarray:
    """An initial ``t_target_source`` that maps the principal frame of ``source`` onto that of
    ``target``, for ICP to refine.

    The axes' signs leave four proper rotations; each is scored by the median distance from up
    to 4096 evenly spaced source points, mapped by it, to their nearest target point, and the
    lowest wins. The median ignores source points outside the overlap as long as at least half
    of the source overlaps the target.

    Parameters
    ----------
    source, target : (N, 3) float64 or float32
        Each at least 3 finite points, not all identical.
    num_threads : int, optional
        Threads for this call (default: rayon's pool).

    Returns
    -------
    (4, 4) float64
        ``t_target_source``: maps source points into the target frame.
    """
    s = as_points(source, "source", min_count=3)
    t = as_points(target, "target", min_count=3)
    m, _, _ = _core.pca_align(s, t, check_num_threads(num_threads))
    return m


def delaunay_2_5d(
    points: np.ndarray,
    *,
    max_edge_length: float | None = None,
    edge_metric: str = "xy",
    duplicates: str = "first",
    merge_distance: float = 0.0,
    num_threads: int | None = None,
) -> Mesh:
    """Triangulate points on x-y (2.5D Delaunay, spade), keeping z.

    Parameters
    ----------
    points : (N, 3) float64 or float32
        At least 3 finite points with at least 3 distinct, non-collinear x-y positions.
    max_edge_length : float, optional
        Drop triangles with an edge longer than this (data units), so holes stay open.
    edge_metric : {"xy", "3d"}
        How ``max_edge_length`` measures edges: on x-y (ground distance, default) or in 3D
        (also drops triangles across steep z jumps).
    duplicates : {"first", "mean"}
        Points with equal x-y (or within ``merge_distance``) become one vertex at the first
        point's x-y, with the first point's z or the group's mean z.
    merge_distance : float
        Merge points closer than this on x-y (data units, inclusive); 0 merges exact equals.
    num_threads : int, optional
        Threads for this call (default: rayon's pool).

    Returns
    -------
    Mesh
        Vertices are the kept points in input order; triangles counter-clockwise from +z.

    Raises
    ------
    InvalidInputError
        Bad shape, NaN/inf rows, fewer than 3 points, bad option values.
    DegenerateInputError
        Fewer than 3 distinct x-y positions, or all collinear.

    Examples
    --------
    >>> import numpy as np, rangefuse
    >>> pts = np.array([[0.0, 0, 1], [1, 0, 2], [1, 1, 3], [0, 1, 4]])
    >>> m = rangefuse.delaunay_2_5d(pts)
    >>> m.vertices.shape, m.triangles.shape
    ((4, 3), (2, 3))
    """
    p = as_points(points, "points", min_count=3)
    if max_edge_length is not None:
        max_edge_length = check_positive(max_edge_length, "max_edge_length")
    if edge_metric not in ("xy", "3d"):
        raise InvalidInputError(f'`edge_metric` must be "xy" or "3d", got {edge_metric!r}')
    if duplicates not in ("first", "mean"):
        raise InvalidInputError(f'`duplicates` must be "first" or "mean", got {duplicates!r}')
    merge = _check_non_negative(merge_distance, "merge_distance")
    v, t, vertex_of_input, merged, dropped = _core.delaunay_2_5d(
        p, max_edge_length, edge_metric, duplicates, merge, check_num_threads(num_threads)
    )
    return Mesh._from_core(v, t, vertex_of_input, merged, dropped)


def as_mesh(mesh: Any) -> Mesh:
    """``mesh`` itself, or a validated :class:`Mesh` of a ``(vertices, triangles)`` tuple or of
    a mesh object of :mod:`rangefuse.interop` (Open3D ``TriangleMesh``, ``trimesh.Trimesh``)."""
    if isinstance(mesh, Mesh):
        return mesh
    arrays = mesh_arrays(mesh)
    if arrays is not None:
        return Mesh(*arrays)
    if isinstance(mesh, tuple) and len(mesh) == 2:
        return Mesh(*mesh)
    raise InvalidTypeError(
        f"`mesh` must be a rangefuse.Mesh, an Open3D TriangleMesh, a trimesh.Trimesh or a "
        f"(vertices, triangles) tuple, got {type(mesh).__name__}"
    )


def mesh_distance(
    mesh: Any,
    points: np.ndarray,
    *,
    vertical: bool = False,
    num_threads: int | None = None,
) -> MeshDistance:
    """Distances from points to a triangle mesh, in parallel.

    Computed in float64 (parry's bounding-volume tree culls the triangles), exact to rounding
    even at georeferenced coordinates. The mesh's tree is built on first use and kept with the
    :class:`Mesh`.

    Parameters
    ----------
    mesh : Mesh, (vertices, triangles), Open3D TriangleMesh or trimesh.Trimesh
        At least one triangle; degenerate triangles act as segments.
    points : (P, 3) float64 or float32
        Query points, finite (P may be 0).
    vertical : bool
        Also compute the vertical offsets ``z - z_mesh(x, y)``.
    num_threads : int, optional
        Threads for this call (default: rayon's pool).

    Returns
    -------
    MeshDistance
    """
    mesh = as_mesh(mesh)
    if len(mesh.triangles) == 0:
        raise InvalidInputError("`triangles` must have shape (M, 3) with M >= 1, got (0, 3)")
    q = as_points(points, "points", min_count=0)
    if not isinstance(vertical, (bool, np.bool_)):
        raise InvalidTypeError(f"`vertical` must be a bool, got {type(vertical).__name__}")
    d, s, c, tri, vert = mesh._mesh_index().distances(
        q, bool(vertical), check_num_threads(num_threads)
    )
    return MeshDistance(d, s, c, tri.astype(np.int64), vert)


def voxel_downsample(
    points: np.ndarray,
    voxel_size: float,
    *,
    return_index: bool = False,
    num_threads: int | None = None,
) -> np.ndarray | tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Replace the points of each occupied voxel by their mean.

    The grid is anchored at the origin (cell ``floor(p / voxel_size)``), so clouds in one frame
    share it; outputs are ordered by voxel index (x, then y, then z).

    Parameters
    ----------
    points : (N, 3) float64 or float32
        N >= 1 finite points.
    voxel_size : float
        The cell edge, in data units, > 0.
    return_index : bool
        Also return the count per voxel and, for each input point, its output row (to average
        attributes the same way: ``np.bincount(voxel_of_input, weights=a) / counts``).
    num_threads : int, optional
        Threads for this call (default: rayon's pool).

    Returns
    -------
    points : (V, 3) float64
    counts : (V,) int64, only with ``return_index``
    voxel_of_input : (N,) int64, only with ``return_index``
    """
    p = as_points(points, "points")
    size = check_positive(voxel_size, "voxel_size")
    out, counts, voxel_of_input = _core.voxel_downsample(p, size, check_num_threads(num_threads))
    if return_index:
        return out, counts.astype(np.int64), voxel_of_input.astype(np.int64)
    return out


def remove_statistical_outliers(
    points: np.ndarray,
    k: int = 20,
    std_ratio: float = 2.0,
    *,
    num_threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Remove points whose mean distance to their k nearest neighbours is unusually large.

    As PCL's ``StatisticalOutlierRemoval``: for each point the mean distance ``d`` to its k
    nearest other points; a point is kept when ``d <= mean(d) + std_ratio * std(d)`` (sample
    standard deviation). Open3D counts the point itself among its k neighbours.

    Parameters
    ----------
    points : (N, 3) float64 or float32
        N >= 2 finite points.
    k : int
        Neighbours per point, 1 <= k < N.
    std_ratio : float
        Threshold in standard deviations (finite; negative is allowed and strict).
    num_threads : int, optional
        Threads for this call (default: rayon's pool).

    Returns
    -------
    points : (K, 3) float64
        The kept points, in input order.
    mask : (N,) bool
        True for the kept points.
    """
    p = as_points(points, "points", min_count=2)
    k = check_count(k, "k")
    if k >= len(p):
        raise InvalidInputError(f"`k` = {k} must be below the number of points ({len(p)})")
    ratio = _check_finite(std_ratio, "std_ratio")
    mask, _, _ = _core.remove_statistical_outliers(p, k, ratio, check_num_threads(num_threads))
    return p[mask], mask


def _check_finite(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidTypeError(f"`{name}` must be a number, got {type(value).__name__}")
    v = float(value)
    if not np.isfinite(v):
        raise InvalidInputError(f"`{name}` must be finite, got {value}")
    return v


def _check_non_negative(value: Any, name: str) -> float:
    v = _check_finite(value, name)
    if v < 0:
        raise InvalidInputError(f"`{name}` must be >= 0, got {value}")
    return v
