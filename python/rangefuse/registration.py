"""Registration: ICP (point-to-point and point-to-plane) and k-NN surface normals.

All the work runs in the Rust core with the GIL released. Transforms are ``(4, 4)`` float64 and
named for their frames: ``t_target_source`` maps points given in the source frame into the
target frame, ``p_target = t[:3, :3] @ p_source + t[:3, 3]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, Optional, Sequence, Tuple, Union, overload

import numpy as np

from . import _core
from ._validate import (
    as_matrix4,
    as_points,
    check_count,
    check_num_threads,
    check_positive,
)
from .errors import DegenerateInputError, InvalidInputError, InvalidTypeError

__all__ = ["IcpHistory", "IcpResult", "estimate_normals", "icp", "local_covariances"]

Method = Literal["point_to_plane", "point_to_point", "gicp"]
Robust = Union[None, str, Tuple[str, float]]

_METHODS = ("point_to_plane", "point_to_point", "gicp")
_KERNELS = ("huber", "tukey")


@dataclass(frozen=True)
class IcpHistory:
    """One entry per evaluation of the correspondences: before each update, and once at the
    returned transform (so the last entry matches :attr:`IcpResult.rmse` and ``fitness``).

    Attributes
    ----------
    level : (K,) int64
        Pyramid level of the entry (0 without a pyramid).
    rmse : (K,) float64
        RMS distance of the correspondences within the gate, data units (NaN when none).
    fitness : (K,) float64
        Correspondences within the gate over the level's source points.
    num_correspondences : (K,) int64
    """

    level: np.ndarray
    rmse: np.ndarray
    fitness: np.ndarray
    num_correspondences: np.ndarray

    def __len__(self) -> int:
        return len(self.rmse)


@dataclass(frozen=True, repr=False)
class IcpResult:
    """The outcome of :func:`icp`.

    Attributes
    ----------
    t_target_source : (4, 4) float64
        Maps source points into the target frame.
    rmse : float
        RMS Euclidean distance of the inlier correspondences at ``t_target_source``, data units;
        NaN when there is no correspondence.
    fitness : float
        Inlier fraction of the source points (of the last pyramid level) at ``t_target_source``.
    iterations : int
        Updates applied, over all levels.
    converged : bool
        True only when a convergence test passed at the last level.
    stop_reason : str
        ``"converged"``, ``"max_iterations"``, ``"too_few_correspondences"`` (fewer than 3 for
        point-to-point or 6 for point-to-plane within the gate) or ``"degenerate"`` (the
        geometry does not determine every degree of freedom, e.g. a plane slid along itself;
        no transform is claimed).
    message : str
        The stop reason in words.
    conditioning : float
        How well the last solve's correspondences fix all six degrees of freedom, in [0, 1]
        (point-to-plane: smallest over largest eigenvalue of the normal equations, rotations
        scaled by the source radius; point-to-point: middle over largest singular value of the
        cross-covariance). At most 1e-6 is ``"degenerate"``; below about 1e-3 some motion is
        barely constrained (e.g. a noisy plane slid along itself) and the transform along it
        should not be trusted. NaN when no solve happened.
    history : IcpHistory
    """

    t_target_source: np.ndarray
    rmse: float
    fitness: float
    iterations: int
    converged: bool
    stop_reason: str
    message: str
    conditioning: float
    history: IcpHistory

    def __repr__(self) -> str:
        return (
            f"IcpResult(converged={self.converged}, stop_reason={self.stop_reason!r}, "
            f"iterations={self.iterations}, rmse={self.rmse:.6g}, fitness={self.fitness:.4f}, "
            f"conditioning={self.conditioning:.3g})"
        )


def _robust(robust: Robust) -> Tuple[str, Optional[float]]:
    """``(kernel name, scale or None)`` from the ``robust`` argument."""
    if robust is None:
        return "none", None
    if isinstance(robust, str):
        name, scale = robust, None
    elif isinstance(robust, tuple) and len(robust) == 2 and isinstance(robust[0], str):
        name, scale = robust[0], check_positive(robust[1], "robust")
    else:
        raise InvalidTypeError(
            f'`robust` must be None, "huber", "tukey" or a (name, scale) tuple, got {robust!r}'
        )
    if name not in _KERNELS:
        raise InvalidInputError(f'`robust` must be None, "huber" or "tukey", got {name!r}')
    return name, scale


def _distances(
    max_correspondence_distance: Union[float, Sequence[float]],
    voxel_sizes: Optional[Sequence[float]],
) -> Tuple[float, Optional[list], Optional[list]]:
    """``(finest distance, voxel sizes, per-level distances)``, checked."""
    voxels = None
    if voxel_sizes is not None:
        if isinstance(voxel_sizes, (str, bytes)) or not hasattr(voxel_sizes, "__len__"):
            raise InvalidTypeError("`voxel_sizes` must be None or a sequence of floats")
        voxels = [check_positive(v, "voxel_sizes") for v in voxel_sizes] or None
    if np.ndim(max_correspondence_distance) == 0:
        return (
            check_positive(max_correspondence_distance, "max_correspondence_distance"),
            voxels,
            None,
        )
    per_level: Sequence[float] = max_correspondence_distance  # type: ignore[assignment]
    levels = [check_positive(d, "max_correspondence_distance") for d in per_level]
    if voxels is None or len(levels) != len(voxels):
        raise InvalidInputError(
            "`max_correspondence_distance` must be a number, or one distance per voxel size "
            f"({0 if voxels is None else len(voxels)}), got {len(levels)} distances"
        )
    return levels[-1], voxels, levels


def _message(d: dict) -> str:
    reason = d["stop_reason"]
    if reason == "too_few_correspondences":
        return (
            f"{d['found']} correspondences within the gate, {d['needed']} needed: move `init` "
            "closer or raise `max_correspondence_distance`"
        )
    return {
        "converged": "a convergence test passed",
        "max_iterations": "max_iterations reached before a convergence test passed",
        "degenerate": "the normal equations are rank-deficient: the geometry does not fix "
        "every degree of freedom (plane, line, sphere)",
    }.get(reason, reason)


def icp(
    source: np.ndarray,
    target: np.ndarray,
    *,
    method: Method = "point_to_plane",
    max_correspondence_distance: Union[float, Sequence[float]],
    max_iterations: int = 50,
    init: Optional[np.ndarray] = None,
    robust: Robust = None,
    voxel_sizes: Optional[Sequence[float]] = None,
    relative_rmse: float = 1e-6,
    relative_rotation: float = 1e-6,
    relative_translation: float = 1e-6,
    target_normals: Optional[np.ndarray] = None,
    normal_neighbors: int = 20,
    num_threads: Optional[int] = None,
) -> IcpResult:
    """Rigidly align ``source`` onto ``target`` with iterative closest point.

    Each iteration pairs every source point with its nearest target point (a k-d tree over the
    target, built once per level), ignores pairs farther apart than
    ``max_correspondence_distance``, and solves for the update: closed-form (Kabsch) for
    point-to-point, Gauss-Newton for point-to-plane and GICP. The result does not depend on
    ``num_threads``.

    Parameters
    ----------
    source, target : (N, 3), (M, 3) float64 or float32
        Points in data units, any memory order; finite; ``source`` has at least 3 points (6 for
        point-to-plane), ``target`` at least 3.
    method : {"point_to_plane", "point_to_point", "gicp"}
        ``"gicp"`` is generalised ICP (Segal, Haehnel and Thrun, "Generalized-ICP", RSS 2009):
        each pair's residual is weighted by the inverse of the sum of both points' covariances
        from ``normal_neighbors`` neighbours, each regularised to a plane (eigenvalues 1e-3, 1,
        1, as small_gicp and fast_gicp do); ``target_normals`` are not used. It is the method
        to use on lidar scans (see the README's numbers).
    max_correspondence_distance : float or sequence of float
        Pairs farther apart than this (data units) are ignored. With ``voxel_sizes``, a number
        applies to the finest level and coarser levels scale it by their voxel size over the
        finest one; a sequence gives one distance per level.
    max_iterations : int
        Most updates per level (>= 0).
    init : (4, 4) float64, optional
        Initial ``t_target_source`` (rigid); the identity when omitted.
    robust : None, "huber", "tukey" or (name, scale)
        IRLS kernel on the residuals. The scale (data units, at the finest level) defaults to a
        third of ``max_correspondence_distance`` for Huber and to the distance itself for Tukey.
    voxel_sizes : sequence of float, optional
        Coarse-to-fine pyramid, strictly decreasing (data units); each level runs on the voxel
        means of both clouds. Omitted or empty: one level at full resolution.
    relative_rmse : float
        Converged when the RMSE changes by at most this fraction with the same correspondences.
    relative_rotation, relative_translation : float
        Converged when an update rotates by at most ``relative_rotation`` radians and moves the
        source centroid by at most ``relative_translation`` data units.
    target_normals : (M, 3) float64, optional
        Target normals for point-to-plane (normalised here; zero rows are ignored); estimated
        from ``normal_neighbors`` neighbours when omitted. Point-to-point ignores them.
    normal_neighbors : int
        Neighbours per target normal (>= 3).
    num_threads : int, optional
        Threads of the call's own pool; omitted: the current pool. More than the machine's
        CPUs is capped at their number, with a ``RuntimeWarning``.

    Returns
    -------
    IcpResult
        An ICP that cannot continue (too few correspondences, a degenerate system) returns with
        ``converged=False`` and the reason instead of raising.

    Raises
    ------
    InvalidInputError
        Empty or too small clouds, NaN/inf rows, a distance <= 0, a non-rigid ``init``, a bad
        pyramid, an unknown ``method`` or ``robust`` name; the message names the argument.
    InvalidTypeError
        An argument of the wrong type or dtype.
    DegenerateInputError
        Every point of ``source`` or of ``target`` is the same point.

    Examples
    --------
    >>> import numpy as np, rangefuse
    >>> g = np.linspace(-1, 1, 60)
    >>> x, y = np.meshgrid(g, g)
    >>> z = 0.1 * np.sin(3 * x) * np.cos(2 * y)
    >>> target = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    >>> source = target - [0.02, -0.01, 0.005]
    >>> r = rangefuse.icp(source, target, max_correspondence_distance=0.1)
    >>> r.converged, np.round(r.t_target_source[:3, 3], 6).tolist()
    (True, [0.02, -0.01, 0.005])
    """
    if method not in _METHODS:
        raise InvalidInputError(
            f'`method` must be "point_to_plane", "point_to_point" or "gicp", got {method!r}'
        )
    src = as_points(source, "source")
    tgt = as_points(target, "target")
    for name, p in (("source", src), ("target", tgt)):
        if len(p) > 1 and not np.ptp(p, axis=0).any():
            raise DegenerateInputError(
                f"`{name}`: all {len(p)} points are identical: no surface to align"
            )
    finest, voxels, levels = _distances(max_correspondence_distance, voxel_sizes)
    kernel, scale = _robust(robust)
    init_m = None if init is None else as_matrix4(init, "init")
    normals = None if target_normals is None else as_points(target_normals, "target_normals")
    k_normals = check_count(normal_neighbors, "normal_neighbors", minimum=3)
    if method == "point_to_plane" and normals is None and k_normals > tgt.shape[0]:
        raise InvalidInputError(
            f"`normal_neighbors` = {k_normals} exceeds the {tgt.shape[0]} `target` points "
            "(each normal is fitted to that many target neighbours)"
        )
    d: dict[str, Any] = _core.icp(
        src,
        tgt,
        method,
        finest,
        check_count(max_iterations, "max_iterations", minimum=0),
        init_m,
        kernel,
        scale,
        voxels,
        levels,
        _nonnegative(relative_rmse, "relative_rmse"),
        _nonnegative(relative_rotation, "relative_rotation"),
        _nonnegative(relative_translation, "relative_translation"),
        normals,
        k_normals,
        check_num_threads(num_threads),
    )
    history = IcpHistory(
        d["history_level"],
        d["history_rmse"],
        d["history_fitness"],
        d["history_num_correspondences"],
    )
    return IcpResult(
        d["t_target_source"],
        float(d["rmse"]),
        float(d["fitness"]),
        int(d["iterations"]),
        bool(d["converged"]),
        str(d["stop_reason"]),
        _message(d),
        float(d["conditioning"]),
        history,
    )


def _nonnegative(value: Any, name: str) -> float:
    if isinstance(value, (str, bytes, bool)) or value is None:
        raise InvalidTypeError(f"`{name}` must be a number, got {type(value).__name__}")
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"`{name}` must be a number, got {type(value).__name__}") from exc
    if not np.isfinite(v) or v < 0:
        raise InvalidInputError(f"`{name}` must be finite and >= 0, got {value}")
    return v


def _viewpoint(viewpoint: Any) -> Tuple[float, float, float]:
    v = np.asarray(viewpoint)
    if v.dtype.kind not in "fiu":
        raise InvalidTypeError(f"`viewpoint` must be 3 numbers, got dtype {v.dtype}")
    if v.shape != (3,):
        raise InvalidInputError(f"`viewpoint` must have shape (3,), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise InvalidInputError(f"`viewpoint` must be finite, got {v.tolist()}")
    x, y, z = (float(c) for c in v)
    return x, y, z


def _check_k(k: Any, n: int) -> int:
    k = check_count(k, "k", minimum=3)
    if k > n:
        raise InvalidInputError(f"`k` = {k} exceeds the {n} points")
    return k


@overload
def estimate_normals(
    points: np.ndarray,
    k: int = ...,
    *,
    viewpoint: Sequence[float] = ...,
    return_curvature: Literal[False] = ...,
    num_threads: Optional[int] = ...,
) -> np.ndarray: ...


@overload
def estimate_normals(
    points: np.ndarray,
    k: int = ...,
    *,
    viewpoint: Sequence[float] = ...,
    return_curvature: Literal[True],
    num_threads: Optional[int] = ...,
) -> Tuple[np.ndarray, np.ndarray]: ...


def estimate_normals(
    points: np.ndarray,
    k: int = 20,
    *,
    viewpoint: Sequence[float] = (0.0, 0.0, 0.0),
    return_curvature: bool = False,
    num_threads: Optional[int] = None,
) -> Union[np.ndarray, Tuple[np.ndarray, np.ndarray]]:
    """Unit surface normals from the ``k`` nearest neighbours of each point, facing a viewpoint.

    Each normal is the eigenvector of the smallest eigenvalue of the covariance of the point's
    ``k`` nearest neighbours (itself included), flipped to point towards ``viewpoint`` (the
    sensor position). Results do not depend on ``num_threads``.

    Parameters
    ----------
    points : (N, 3) float64 or float32
        Data units, any memory order, finite, N >= 3.
    k : int
        Neighbours per point, 3 <= k <= N.
    viewpoint : (3,) float
        The sensor position in the frame of ``points``.
    return_curvature : bool
        Also return the surface variation.
    num_threads : int, optional

    Returns
    -------
    normals : (N, 3) float64
        Unit normals; ``[0, 0, 0]`` where the neighbourhood spans no plane (all neighbours
        identical or collinear).
    curvature : (N,) float64, only with ``return_curvature``
        Surface variation ``l0 / (l0 + l1 + l2)`` of the covariance eigenvalues (0 on a plane,
        at most 1/3); NaN where the normal is zero.

    Examples
    --------
    >>> import numpy as np, rangefuse
    >>> g = np.linspace(0, 1, 20)
    >>> x, y = np.meshgrid(g, g)
    >>> plane = np.column_stack([x.ravel(), y.ravel(), np.zeros(400)])
    >>> n = rangefuse.estimate_normals(plane, viewpoint=(0, 0, 10))
    >>> np.allclose(n, [0, 0, 1])
    True
    """
    pts = as_points(points, "points", min_count=3)
    normals, curvature = _core.estimate_normals(
        pts, _check_k(k, len(pts)), _viewpoint(viewpoint), check_num_threads(num_threads)
    )
    return (normals, curvature) if return_curvature else normals


def local_covariances(
    points: np.ndarray, k: int = 20, *, num_threads: Optional[int] = None
) -> np.ndarray:
    """The covariance of each point's ``k`` nearest neighbours (itself included).

    Parameters
    ----------
    points : (N, 3) float64 or float32
        Data units, any memory order, finite, N >= 3.
    k : int
        Neighbours per point, 3 <= k <= N.
    num_threads : int, optional

    Returns
    -------
    (N, 3, 3) float64
        Symmetric covariances normalised by ``k``, squared data units.

    Examples
    --------
    >>> import numpy as np, rangefuse
    >>> pts = np.random.default_rng(0).normal(size=(1000, 3)) * [1.0, 0.5, 0.01]
    >>> c = rangefuse.local_covariances(pts, k=10)
    >>> c.shape
    (1000, 3, 3)
    """
    pts = as_points(points, "points", min_count=3)
    return _core.local_covariances(pts, _check_k(k, len(pts)), check_num_threads(num_threads))
