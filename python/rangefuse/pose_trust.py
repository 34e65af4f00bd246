"""Whether a co-registration's pose can be trusted: checks that follow from what a right pose
implies, each reported with its numbers.

1. **Inliers**: the share of the usable control points the pose keeps, and their spread over
   the device image (the area of their convex hull over the image's): a pose held up by a few
   points in one corner is not determined by the rest of the image.
2. **Against chance**: the same RANSAC (the same threshold and iterations) run on the control
   points with their pairs shuffled finds the inliers chance gives for this many points and
   this threshold, with no pose behind them; a real pose keeps several times as many and
   reprojects them better than chance does. Chance is never taken below a minimal sample (4
   points for EPnP): any 4 pairs fit some pose, whatever they are, so a pose kept by a handful
   of points is not told apart from chance, even when RANSAC on the shuffled pairs gives up.
3. **Depth** (where the device's depth is given): the device measured the control points too.
   Each inlier's reference point, moved into the device frame, must lie at the depth the device
   reads at its pixel, within the tolerance. A pose that reprojects well but sits in the wrong
   place (control points with the device and reference columns swapped still reproject
   smoothly) puts the points metres from where the device saw them.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Dict, List, Optional

import numpy as np

from .camera import Intrinsics
from .geometry import apply_transform

__all__ = ["MINIMAL_SAMPLE", "PoseTrust", "check_pose"]

#: EPnP's minimal sample: any this many pairs fit a pose.
MINIMAL_SAMPLE = 4


@dataclasses.dataclass(frozen=True)
class PoseTrust:
    """The verdict of :func:`check_pose` and its numbers.

    Attributes
    ----------
    trusted : bool
    reasons : list of str
        Why not, one line a failed check (empty when trusted).
    inlier_share : float
        Inliers over usable control points.
    image_coverage : float
        Area of the inliers' convex hull over the device image's area.
    shuffled_inliers : int
        Inliers RANSAC found on shuffled pairs.
    shuffled_reprojection_error_px : float or None
        Their RMS reprojection error (None when RANSAC found no pose there).
    depth_checked : int
        Inliers with a device depth reading at their pixel (0 without a depth image).
    depth_agreeing_share : float or None
        The share of those within the depth tolerance.
    depth_median_difference_m : float or None
        Median of device depth minus the reference point's depth, metres.
    """

    trusted: bool
    reasons: List[str]
    inlier_share: float
    image_coverage: float
    shuffled_inliers: int
    shuffled_reprojection_error_px: Optional[float]
    depth_checked: int = 0
    depth_agreeing_share: Optional[float] = None
    depth_median_difference_m: Optional[float] = None

    def to_dict(self) -> Dict[str, Any]:
        """Plain data for ``report.json``'s ``trust``."""
        return dataclasses.asdict(self)


def _coverage(uv: np.ndarray, shape: tuple[int, int]) -> float:
    import cv2

    if uv.shape[0] < 3:
        return 0.0
    hull = cv2.convexHull(np.ascontiguousarray(uv, dtype=np.float32))
    return float(cv2.contourArea(hull) / (shape[0] * shape[1]))


def _shuffled_ransac(obj, img, k: Intrinsics, cfg, seed: int) -> tuple[int, Optional[float]]:
    import cv2

    from .coregistration import reprojection_residuals
    from .geometry import transform_from_rotvec

    rng = np.random.default_rng([seed, 0x5A1F])
    img_s = np.ascontiguousarray(img[rng.permutation(img.shape[0])])
    dist = np.asarray(k.distortion, dtype=np.float64) if k.distortion else None
    cv2.setRNGSeed(int(seed) + 1)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        obj, img_s, k.matrix, dist, iterationsCount=int(cfg.ransac_iterations),
        reprojectionError=float(cfg.ransac_threshold_px), confidence=float(cfg.ransac_confidence),
        flags=cv2.SOLVEPNP_EPNP,
    )  # fmt: skip
    if not ok or inl is None or len(inl) == 0:
        return 0, None
    sel = np.asarray(inl).ravel()
    res = reprojection_residuals(obj[sel], img_s[sel], transform_from_rotvec(rvec, tvec), k)
    return int(sel.size), float(np.sqrt(np.mean(res**2)))


def _depth_check(obj, img, t, k: Intrinsics, depth: np.ndarray, cfg):
    q = apply_transform(t, obj)
    u = np.rint(img[:, 0]).astype(np.int64)
    v = np.rint(img[:, 1]).astype(np.int64)
    inside = (u >= 0) & (u < depth.shape[1]) & (v >= 0) & (v < depth.shape[0])
    z_dev = np.full(obj.shape[0], np.nan)
    z_dev[inside] = depth[v[inside], u[inside]]
    has = np.isfinite(z_dev) & (z_dev > 0)
    if not has.any():
        return 0, None, None
    d = z_dev[has] - q[has, 2]
    tol = cfg.trust_depth_tolerance_m + cfg.trust_depth_tolerance_rel * np.abs(q[has, 2])
    return int(has.sum()), float(np.mean(np.abs(d) <= tol)), float(np.median(d))


def check_pose(
    points_reference: np.ndarray,
    uv_device: np.ndarray,
    inliers: np.ndarray,
    t_device_scanner: np.ndarray,
    intrinsics: Intrinsics,
    reprojection_error_px: float,
    config: Any,
    *,
    depth: Optional[np.ndarray] = None,
    seed: int = 0,
) -> PoseTrust:
    """Check a pose against its control points (see the module docstring).

    Parameters
    ----------
    points_reference : ndarray, (N, 3) float64
        The usable control points' 3D points, scanner frame, metres.
    uv_device : ndarray, (N, 2) float64
        Their device pixels.
    inliers : ndarray, (N,) bool
        The ones the pose keeps.
    t_device_scanner : ndarray, (4, 4)
    intrinsics : Intrinsics
    reprojection_error_px : float
        The pose's RMS over its inliers.
    config : CoregConfig
        Its ``trust_*`` settings and RANSAC's.
    depth : ndarray, (H, W) float, metres, optional
        The device's depth (0 or NaN: none), e.g. the mean of its frames.
    seed : int

    Returns
    -------
    PoseTrust
    """
    cfg = config
    obj = np.ascontiguousarray(points_reference, dtype=np.float64).reshape(-1, 3)
    img = np.ascontiguousarray(uv_device, dtype=np.float64).reshape(-1, 2)
    inl = np.asarray(inliers, dtype=bool)
    reasons: List[str] = []
    n_in = int(inl.sum())
    share = n_in / max(obj.shape[0], 1)
    if share < cfg.trust_min_inlier_share:
        reasons.append(
            f"the pose keeps {100 * share:.0f}% of the usable control points (at least "
            f"{100 * cfg.trust_min_inlier_share:.0f}% needed)"
        )
    cover = _coverage(img[inl], intrinsics.shape)
    if cover < cfg.trust_min_image_coverage:
        reasons.append(
            f"the inliers cover {100 * cover:.1f}% of the device image (their convex hull; at "
            f"least {100 * cfg.trust_min_image_coverage:.0f}% needed)"
        )
    n_shuf, rms_shuf = _shuffled_ransac(obj, img, intrinsics, cfg, seed)
    chance = max(n_shuf, MINIMAL_SAMPLE)
    if n_in < cfg.trust_chance_factor * chance:
        reasons.append(
            f"{n_in} inliers, not {cfg.trust_chance_factor:g}x the {chance} of chance (RANSAC on "
            f"the same control points with shuffled pairs found {n_shuf}; a minimal sample is "
            f"{MINIMAL_SAMPLE})"
        )
    elif rms_shuf is not None and not reprojection_error_px < rms_shuf:
        reasons.append(
            f"the reprojection error {reprojection_error_px:.3f} px is not below chance's "
            f"{rms_shuf:.3f} px (RANSAC on shuffled pairs)"
        )
    checked, agree, med = 0, None, None
    if depth is not None:
        checked, agree, med = _depth_check(obj[inl], img[inl], t_device_scanner, intrinsics,
                                           np.asarray(depth, dtype=np.float64), cfg)  # fmt: skip
        if checked and agree is not None and agree < cfg.trust_min_depth_agreement:
            reasons.append(
                f"{100 * agree:.0f}% of {checked} inliers lie at the device's depth within "
                f"{1000 * cfg.trust_depth_tolerance_m:.0f} mm + "
                f"{100 * cfg.trust_depth_tolerance_rel:.0f}% (median device - reference "
                f"{1000 * med:.0f} mm; at least {100 * cfg.trust_min_depth_agreement:.0f}% needed)"
            )
    return PoseTrust(not reasons, reasons, float(share), cover, n_shuf, rms_shuf, checked, agree,
                     med)  # fmt: skip
