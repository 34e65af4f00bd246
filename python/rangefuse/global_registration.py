"""Global registration: two clouds aligned from any relative pose, with no initial guess.

FPFH descriptors (Rusu, Blodow and Beetz, "Fast Point Feature Histograms (FPFH) for 3D
registration", ICRA 2009) on voxel-downsampled clouds, matched with mutual and ratio filters,
RANSAC with edge-length and distance checks, then point-to-plane ICP at full resolution. All
of it runs in the Rust core with the GIL released.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Sequence, Tuple

import numpy as np

from . import _core
from ._validate import as_points, check_count, check_num_threads, check_positive
from .errors import InvalidInputError, InvalidTypeError

__all__ = ["RegistrationResult", "fpfh", "register"]


@dataclass(frozen=True, repr=False)
class RegistrationResult:
    """The outcome of :func:`register`.

    Attributes
    ----------
    t_target_source : (4, 4) float64
        Maps source points into the target frame, ``p_target = t[:3, :3] @ p + t[:3, 3]``.
    fitness : float
        Share of the (full-resolution) source points within the fine ICP distance
        (``fine_distance_factor * spacing``) of the target at ``t_target_source``.
    rmse : float
        RMS distance of those points, data units.
    global_method : str
        The global method that gave ICP its start: ``"ransac"``.
    hypotheses : int
        RANSAC hypotheses drawn.
    scored_hypotheses : int
        Hypotheses that passed the edge-length and distance checks and were scored.
    matches : int
        Feature matches left by the mutual and ratio filters.
    inliers : int
        Matches the global motion explains.
    candidates : int
        Distinct RANSAC hypotheses (more than 10 degrees or 5 inlier distances apart, up to
        5) refined by point-to-plane ICP on the downsampled clouds, the winner included.
    coarse_fitness : float
        The winner's fitness in that coarse ICP (share of downsampled source points within
        ``icp_distance_factor * voxel_size`` of the target).
    runner_up_fitness : float
        The best coarse fitness of a refined motion distinct from the winner (0 when none):
        above ``max_ambiguity`` times ``coarse_fitness`` is an error (ambiguous).
    voxel_size : float
        The voxel size used, data units.
    spacing : float
        The median nearest-neighbour spacing of the two clouds, data units.
    feature_points : (int, int)
        Downsampled points of the source and the target.
    t_global : (4, 4) float64
        The global stage's motion, before ICP.
    icp_iterations : int
    icp_converged : bool
    conditioning : float
        ICP's conditioning (see :attr:`rangefuse.IcpResult.conditioning`).
    """

    t_target_source: np.ndarray
    fitness: float
    rmse: float
    global_method: str
    hypotheses: int
    scored_hypotheses: int
    matches: int
    inliers: int
    candidates: int
    coarse_fitness: float
    runner_up_fitness: float
    voxel_size: float
    spacing: float
    feature_points: Tuple[int, int]
    t_global: np.ndarray
    icp_iterations: int
    icp_converged: bool
    conditioning: float

    def __repr__(self) -> str:
        return (
            f"RegistrationResult(fitness={self.fitness:.4f}, rmse={self.rmse:.6g}, "
            f"global_method={self.global_method!r}, hypotheses={self.hypotheses}, "
            f"inliers={self.inliers}/{self.matches}, voxel_size={self.voxel_size:.4g})"
        )


def fpfh(
    points: np.ndarray,
    normals: np.ndarray,
    radius: float,
    *,
    max_neighbors: Optional[int] = None,
    num_threads: Optional[int] = None,
) -> np.ndarray:
    """Fast Point Feature Histograms: a 33-bin descriptor of the surface around each point.

    For each point and each neighbour within ``radius``, the two normals are compared in a
    Darboux frame (Rusu et al. 2009, Sec. III) by three angles, each binned into 11 bins
    (``theta`` in bins 0-10, ``alpha`` in 11-21, ``phi`` in 22-32, Open3D's order); a point's
    own histogram (SPFH, 100 per angle) is added to its neighbours' histograms weighted by the
    inverse squared distance and scaled to 100 per angle (Open3D's weighting, so the features
    are comparable with ``open3d.pipelines.registration.compute_fpfh_feature`` given
    ``KDTreeSearchParamRadius(radius)``). The descriptors are invariant under rigid motions of
    the points with their normals, and do not depend on ``num_threads``.

    Parameters
    ----------
    points : (N, 3) float64 or float32
        Data units, finite, N >= 1.
    normals : (N, 3) float64 or float32
        One normal per point (normalised here), oriented consistently: flipping a normal
        changes the descriptors (orient them towards the sensor, e.g. with
        :func:`rangefuse.estimate_normals`). A zero row (no plane there) takes part in no pair.
    radius : float
        Neighbourhood radius, data units, > 0; about five times the point spacing or more.
    max_neighbors : int, optional
        Use at most this many nearest neighbours within ``radius`` (faster on dense clouds).
    num_threads : int, optional
        Threads of the call's own pool; capped at the machine's CPUs with a warning.

    Returns
    -------
    (N, 33) float32
        One descriptor per point; all zeros for a point with no neighbour of a defined normal
        within ``radius``.

    Raises
    ------
    InvalidInputError
        Shapes that differ, NaN/inf rows, ``radius <= 0``.

    Examples
    --------
    >>> import numpy as np, rangefuse
    >>> rng = np.random.default_rng(0)
    >>> p = rng.normal(size=(2000, 3))
    >>> p /= np.linalg.norm(p, axis=1, keepdims=True)          # a unit sphere
    >>> f = rangefuse.fpfh(p, p, radius=0.3)                     # radial normals
    >>> f.shape, f.dtype
    ((2000, 33), dtype('float32'))
    """
    pts = as_points(points, "points")
    nor = as_points(normals, "normals")
    if nor.shape != pts.shape:
        raise InvalidInputError(
            f"`normals` must have shape {pts.shape}, one per point, got {nor.shape}"
        )
    mx = None if max_neighbors is None else check_count(max_neighbors, "max_neighbors")
    return _core.fpfh(
        pts, nor, check_positive(radius, "radius"), mx, check_num_threads(num_threads)
    )


def _viewpoint(value: Any, name: str) -> Optional[Tuple[float, float, float]]:
    if value is None:
        return None
    v = np.asarray(value)
    if v.dtype.kind not in "fiu":
        raise InvalidTypeError(f"`{name}` must be None or 3 numbers, got dtype {v.dtype}")
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise InvalidInputError(f"`{name}` must be None or 3 finite numbers, got {value!r}")
    x, y, z = (float(c) for c in v)
    return x, y, z


def _fraction(value: Any, name: str, *, open_low: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"`{name}` must be a number, got {type(value).__name__}") from exc
    if not np.isfinite(v) or v > 1 or v < 0 or (open_low and v == 0) or (open_low and v == 1):
        interval = "(0, 1)" if open_low else "[0, 1]"
        raise InvalidInputError(f"`{name}` must be in {interval}, got {value}")
    return v


def register(
    source: np.ndarray,
    target: np.ndarray,
    *,
    voxel_size: Optional[float] = None,
    source_viewpoint: Optional[Sequence[float]] = None,
    target_viewpoint: Optional[Sequence[float]] = None,
    feature_radius_factor: float = 5.0,
    max_feature_neighbors: Optional[int] = 100,
    mutual_filter: bool = True,
    ratio: float = 0.95,
    ransac_distance_factor: float = 1.5,
    max_hypotheses: int = 100_000,
    confidence: float = 0.999,
    max_ambiguity: float = 0.9,
    min_conditioning: float = 1e-2,
    icp_distance_factor: float = 2.0,
    fine_distance_factor: float = 2.0,
    icp_max_iterations: int = 50,
    min_fitness: float = 0.1,
    normal_neighbors: int = 20,
    seed: int = 0,
    num_threads: Optional[int] = None,
) -> RegistrationResult:
    """Align ``source`` onto ``target`` from any relative pose: global, then local registration.

    1. Both clouds are voxel-downsampled to ``voxel_size`` (voxel means).
    2. Normals from ``normal_neighbors`` neighbours, oriented towards the viewpoint when given,
       else towards the centroid of each point's feature neighbourhood (its concave side: the
       same side in any frame, so no sensor position is needed).
    3. FPFH descriptors (:func:`fpfh`) within ``feature_radius_factor * voxel_size``.
    4. Each source descriptor's nearest target descriptor, kept when mutual (with
       ``mutual_filter``) and below ``ratio`` times the second nearest (Lowe's ratio test).
    5. RANSAC over the matches (three per hypothesis): sampled edge lengths must agree to 0.9,
       the three fitted points must land within ``ransac_distance_factor * voxel_size``; the
       hypothesis explaining most matches wins, and is refit on them. Sampling stops at
       ``confidence`` or ``max_hypotheses``; it is seeded, and the result does not depend on
       ``num_threads``. Up to five distinct hypotheses (more than 10 degrees or 5 inlier
       distances apart) are each refined by point-to-plane ICP on the downsampled clouds, and
       the one that most of the source fits wins.
    6. Point-to-plane ICP at full resolution from the winner, correspondences within
       ``fine_distance_factor`` median point spacings.

    A result is returned only when every stage can vouch for it; otherwise the call raises,
    saying which stage failed and what it measured. It never returns the identity as a guess.

    Parameters
    ----------
    source, target : (N, 3), (M, 3) float64 or float32
        Points in data units (any frames), finite, at least 30 each.
    voxel_size : float, optional
        The feature stage's voxel edge, data units. Default: 8 times the median
        nearest-neighbour spacing of the two clouds (up to 4,096 points of each), made coarser
        when a cloud would keep more than 20,000 voxels. The Stanford bunny scans (about
        0.5 mm spacing) get about 4 mm. The accuracy comes from the full-resolution ICP, not
        from this voxel.
    source_viewpoint, target_viewpoint : (3,) float, optional
        The sensor's position in each cloud's frame, to orient normals towards (e.g.
        ``(0, 0, 0)`` for scans in their sensor's frame). Omitted: the frame-free rule above.
    feature_radius_factor : float
        FPFH radius in voxels (Open3D's tutorial: 5).
    max_feature_neighbors : int, optional
        At most this many neighbours per descriptor (Open3D's tutorial: 100); None: all.
    mutual_filter : bool
        Keep only mutual nearest matches.
    ratio : float
        Lowe's ratio on descriptor distances, > 0; 1 or more turns the test off.
    ransac_distance_factor : float
        RANSAC's inlier distance in voxels (Open3D's tutorial: 1.5).
    max_hypotheses : int
        Most RANSAC hypotheses drawn.
    confidence : float
        RANSAC stops when an all-inlier sample has been drawn with this probability, in (0, 1).
    max_ambiguity : float
        A refined motion distinct from the winner may fit at most this share of the winner's
        coarse fitness, in [0, 1]; more raises (a symmetric or repetitive surface that neither
        the features nor ICP can decide on).
    min_conditioning : float
        The least ICP conditioning accepted (:attr:`rangefuse.IcpResult.conditioning`), in
        [0, 1]; less raises: some motion is barely constrained by the surfaces (a sphere's
        rotations, a plane's or a cylinder's slides). The bunny scans give about 0.1.
    icp_distance_factor : float
        The coarse ICP's correspondence distance (downsampled clouds), in voxels.
    fine_distance_factor : float
        The fine ICP's correspondence distance (full resolution), in median point spacings.
        Aligned to within about a spacing, every pair of the overlap is closer than two
        spacings, and the points beyond the overlap's border (whose nearest target point lies
        sideways) drop out instead of pulling the border: with a gate of two voxels instead,
        the bunny scans 90 degrees apart stayed 0.4-3 degrees from the truth.
    icp_max_iterations : int
    min_fitness : float
        The least share of source points within the fine ICP's distance of the target,
        in [0, 1]; less raises (too little overlap, or a wrong global motion).
    normal_neighbors : int
        Neighbours per normal (>= 3), on the downsampled clouds and in ICP.
    seed : int
        RANSAC's seed (>= 0).
    num_threads : int, optional
        Threads of the call's own pool; capped at the machine's CPUs with a warning.

    Returns
    -------
    RegistrationResult

    Raises
    ------
    InvalidInputError
        Bad shapes, NaN/inf rows, fewer than 30 points, a parameter out of range.
    DegenerateInputError
        A cloud keeps fewer than 30 points at ``voxel_size``, or fewer than 30 points with a
        normal and neighbours within the feature radius: too small to register.
    RegistrationError
        Too few feature matches or RANSAC inliers (a featureless surface such as a plane or a
        sphere, or no overlap), an ambiguous match, an ICP conditioning below
        ``min_conditioning`` or a fitness below ``min_fitness``; the message gives the numbers.

    Examples
    --------
    >>> import numpy as np, rangefuse
    >>> g = np.linspace(0, 1, 80)
    >>> x, y = np.meshgrid(g, g)
    >>> z = 0.15 * np.sin(4 * x + 1) * np.cos(3 * y) + 0.1 * np.sin(9 * x * y)
    >>> target = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    >>> c, s = np.cos(2.5), np.sin(2.5)                    # turned 143 degrees, and moved
    >>> r_true = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    >>> source = (target - [2.0, -1.0, 0.5]) @ r_true      # p_source = R^T (p_target - t)
    >>> r = rangefuse.register(source, target, voxel_size=0.04)
    >>> bool(np.allclose(r.t_target_source[:3, :3], r_true, atol=1e-3))
    True
    """
    src = as_points(source, "source")
    tgt = as_points(target, "target")
    vox = None if voxel_size is None else check_positive(voxel_size, "voxel_size")
    mx = (
        None
        if max_feature_neighbors is None
        else check_count(max_feature_neighbors, "max_feature_neighbors")
    )
    if not isinstance(mutual_filter, (bool, np.bool_)):
        raise InvalidTypeError(
            f"`mutual_filter` must be a bool, got {type(mutual_filter).__name__}"
        )
    d: dict[str, Any] = _core.register(
        src,
        tgt,
        vox,
        check_positive(feature_radius_factor, "feature_radius_factor"),
        mx,
        bool(mutual_filter),
        check_positive(ratio, "ratio"),
        check_positive(ransac_distance_factor, "ransac_distance_factor"),
        check_count(max_hypotheses, "max_hypotheses"),
        _fraction(confidence, "confidence", open_low=True),
        _fraction(max_ambiguity, "max_ambiguity"),
        _fraction(min_conditioning, "min_conditioning"),
        check_positive(icp_distance_factor, "icp_distance_factor"),
        check_positive(fine_distance_factor, "fine_distance_factor"),
        check_count(icp_max_iterations, "icp_max_iterations", minimum=0),
        _fraction(min_fitness, "min_fitness"),
        _viewpoint(source_viewpoint, "source_viewpoint"),
        _viewpoint(target_viewpoint, "target_viewpoint"),
        check_count(normal_neighbors, "normal_neighbors", minimum=3),
        check_count(seed, "seed", minimum=0),
        check_num_threads(num_threads),
    )
    fp = d["feature_points"]
    return RegistrationResult(
        t_target_source=d["t_target_source"],
        fitness=float(d["fitness"]),
        rmse=float(d["rmse"]),
        global_method=str(d["global_method"]),
        hypotheses=int(d["hypotheses"]),
        scored_hypotheses=int(d["scored_hypotheses"]),
        matches=int(d["matches"]),
        inliers=int(d["inliers"]),
        candidates=int(d["candidates"]),
        coarse_fitness=float(d["coarse_fitness"]),
        runner_up_fitness=float(d["runner_up_fitness"]),
        voxel_size=float(d["voxel_size"]),
        spacing=float(d["spacing"]),
        feature_points=(int(fp[0]), int(fp[1])),
        t_global=d["t_global"],
        icp_iterations=int(d["icp_iterations"]),
        icp_converged=bool(d["icp_converged"]),
        conditioning=float(d["conditioning"]),
    )
