"""Co-registering a range camera to a reference scanner from their intensity images.

The co-registration paper's chain (its Figure 1 and section 4): control points are measured in
the device's intensity image and in the reference scanner's grid intensity image; each gets the
3D point the scanner measured there, interpolated on the scan grid at its sub-pixel position;
the device's pose is estimated from these 3D-to-2D correspondences with EPnP (Lepetit, Moreno-
Noguer and Fua, IJCV 81(2), 2009) inside RANSAC (Fischler and Bolles 1981), which the paper
uses to discard wrong control points. Here RANSAC is followed by a Levenberg-Marquardt
refinement of the reprojection error on the inliers, re-selecting the inliers with the refined
pose, because EPnP's closed form leaves the last few hundredths of a degree on the table.

- **Automatic control points**: SIFT (Lowe, IJCV 60(2), 2004; ``cv2.SIFT_create``) in both
  images, nearest-neighbour matching with Lowe's ratio test (0.8 in his paper).
- **Semi-automatic control points**: a CSV of ``u_device, v_device, u_reference, v_reference``
  measured by hand (pixels; the reference's on its grid image, row 0 at the top).
- **3D points**: bilinear interpolation of the grid's x, y, z at the sub-pixel position, rejected
  where the 4 x 4 cells around it are not all valid or do not lie on one plane (within
  ``max_plane_residual_m`` measured along the scanner's ray): the paper's observation that
  distinctive points sit on corners and blobs, where the interpolated 3D information is
  unreliable.

Frames: ``t_device_scanner`` maps the scan's points (the scanner's own frame) into the device's
camera frame (x right, y down, z forward, metres); ``t_device_registered`` maps the registered
(project) frame of the scan's header into it, ``t_device_scanner @ inv(t_registered_scanner)``,
the pose a survey of several scans needs. Pixel centres are at integer coordinates (OpenCV's).

The pose is checked (:mod:`rangefuse.pose_trust`): ``CoregResult.trust`` says whether it can be
trusted and why not.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from pathlib import Path
from typing import Any, Dict, Optional, Union

import numpy as np

from ._validate import check_count
from .camera import Intrinsics, as_intrinsics
from .config import Settings, register, setting
from .errors import (
    DegenerateInputError,
    FileFormatError,
    InvalidInputError,
    InvalidTypeError,
    RegistrationError,
)
from .geometry import apply_transform, transform_from_rotvec
from .io import PathLike
from .pose_trust import PoseTrust, check_pose
from .ptx import ReferenceScan, as_reference_scan
from .report import Report

__all__ = [
    "ControlPoints",
    "CoregConfig",
    "CoregWarning",
    "CoregResult",
    "coregister",
    "estimate_pose",
    "interpolate_grid_points",
    "match_keypoints",
    "pose_uncertainty",
    "read_control_points",
    "reprojection_residuals",
]


@register("coreg")
@dataclasses.dataclass(frozen=True)
class CoregConfig(Settings):
    """Settings of :func:`coregister` (``rangefuse dump-config coreg``)."""

    ratio: float = setting(
        0.8, "Lowe's ratio test: keep a match when its distance < ratio x the second's",
        minimum=0.0, maximum=1.0, exclusive_minimum=True,
    )  # fmt: skip
    sift_contrast_threshold: float = setting(
        0.02, "SIFT's contrastThreshold (OpenCV's default 0.04; lower finds more blobs)",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    max_features: int = setting(0, "SIFT's nfeatures: 0 keeps every keypoint", minimum=0)
    max_plane_residual_m: float = setting(
        0.015, "a control point's 4x4 grid cells must lie within this of one plane, metres",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    max_incidence_deg: float = setting(
        60.0, "control points on surfaces the scanner saw more obliquely are dropped, degrees",
        minimum=0.0, maximum=90.0, exclusive_minimum=True,
    )  # fmt: skip
    min_control_points: int = setting(6, "fewer usable control points is an error", minimum=4)
    ransac_threshold_px: float = setting(
        2.0, "RANSAC's inlier threshold on the reprojection error, pixels",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    ransac_iterations: int = setting(5000, "RANSAC's iteration cap", minimum=1)
    ransac_confidence: float = setting(
        0.9999, "RANSAC's confidence", minimum=0.0, maximum=1.0, exclusive_minimum=True
    )
    refine: bool = setting(True, "refine the pose on the inliers (Levenberg-Marquardt)")
    refine_threshold_px: float = setting(
        1.0, "inliers of the refinement: reprojection error below this, pixels",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    refine_rounds: int = setting(3, "rounds of inlier selection and refinement", minimum=1)
    trust_min_inlier_share: float = setting(
        0.2, "trust: the pose must keep at least this share of the usable control points",
        minimum=0.0, maximum=1.0,
    )  # fmt: skip
    trust_min_image_coverage: float = setting(
        0.1, "trust: the inliers' convex hull must cover at least this share of the image",
        minimum=0.0, maximum=1.0,
    )  # fmt: skip
    trust_chance_factor: float = setting(
        3.0, "trust: inliers must be this many times those RANSAC finds on shuffled pairs",
        minimum=0.0,
    )  # fmt: skip
    trust_depth_tolerance_m: float = setting(
        0.05, "trust: a control point agrees with the device's depth within this, metres ...",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    trust_depth_tolerance_rel: float = setting(
        0.03, "... plus this share of its depth", minimum=0.0
    )
    on_untrusted: str = setting(
        "raise", "raise: an untrusted pose raises RegistrationError. warn: return it with a\n"
        "CoregWarning and trust.trusted = false.", choices=("raise", "warn"),
    )  # fmt: skip
    trust_min_depth_agreement: float = setting(
        0.5, "trust: at least this share of the inliers must agree with the device's depth",
        minimum=0.0, maximum=1.0,
    )  # fmt: skip


class CoregWarning(UserWarning):
    """A co-registration kept although it failed a check (``on_untrusted = "warn"``)."""


# --------------------------------------------------------------------------------------------
# control points

#: OpenCV's SIFT reports a blob centred at pixel (x, y) at (x + 0.25, y + 0.25): measured here on
#: Gaussian blobs at known sub-pixel centres (opencv-python-headless 5.1, offsets 0.20-0.27 px,
#: mean 0.24; tests/test_coreg.py checks it), the trace of its doubled first octave being halved
#: without the half-pixel shift between the two grids' pixel centres. Left uncorrected it biases
#: the pose whenever the two images have different angular pixel sizes (0.14 deg for the scanner
#: grid, 0.096 deg for the Kinect): the residuals of the true pose then average -0.15 px.
SIFT_OFFSET_PX = 0.25


def _gray(image: np.ndarray, name: str) -> np.ndarray:
    """An intensity image as (H, W) uint8: uint8 as it is, uint16 / 257, floats in [0, 1]
    times 255 (or in [0, 255] as they are); RGB(A) to grey after that scaling."""
    import cv2

    if not isinstance(image, np.ndarray):
        raise InvalidTypeError(f"`{name}` must be a numpy image, got {type(image).__name__}")
    if image.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise InvalidTypeError(
            f"`{name}` must be uint8, uint16, float32 or float64, got dtype {image.dtype}"
        )
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (3, 4))):
        raise InvalidInputError(f"`{name}` must be (H, W) or (H, W, 3), got shape {image.shape}")
    img = image[..., :3] if image.ndim == 3 else image
    if img.dtype.kind == "f" and img.size:
        bad = ~np.isfinite(img)
        if bad.any():
            row, col = np.argwhere(bad)[0][:2]
            raise InvalidInputError(
                f"`{name}` has a non-finite value (NaN or inf) at pixel (row {row}, col {col})"
            )
        lo, hi = float(img.min()), float(img.max())
        if lo < 0 or hi > 255:
            raise InvalidInputError(
                f"`{name}`: a float image must hold intensities in [0, 1] (or [0, 255]), got "
                f"[{lo:g}, {hi:g}]"
            )
        img = np.rint(img * (255.0 if hi <= 1.0 else 1.0)).astype(np.uint8)
    elif img.dtype == np.uint16:
        img = (img / 257.0).astype(np.uint8)
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(img)


def match_keypoints(
    device_image: np.ndarray,
    reference_image: np.ndarray,
    *,
    ratio: float = 0.8,
    contrast_threshold: float = 0.02,
    max_features: int = 0,
    reference_mask: Optional[np.ndarray] = None,
) -> tuple[np.ndarray, np.ndarray]:
    """SIFT keypoints matched between two intensity images with Lowe's ratio test.

    Parameters
    ----------
    device_image, reference_image : ndarray, (H, W) uint8 (or float in [0, 1], or RGB)
    ratio : float
        Keep a match when its descriptor distance is below ``ratio`` times the second nearest's.
    contrast_threshold, max_features
        ``cv2.SIFT_create``'s ``contrastThreshold`` and ``nfeatures``.
    reference_mask : ndarray (H, W) bool, optional
        Where keypoints may lie in the reference image (e.g. cells with a return).

    Returns
    -------
    uv_device, uv_reference : ndarray, (N, 2) float64
        Matched positions ``(column, row)``, pixels, pixel centres at integers.
    """
    import cv2

    dev = _gray(device_image, "device_image")
    ref = _gray(reference_image, "reference_image")
    sift = cv2.SIFT_create(nfeatures=int(max_features), contrastThreshold=float(contrast_threshold))
    mask = None
    if reference_mask is not None:
        mask = (np.asarray(reference_mask, dtype=bool) * 255).astype(np.uint8)
    kd, dd = sift.detectAndCompute(dev, None)
    kr, dr = sift.detectAndCompute(ref, mask)
    if dd is None or dr is None or len(kd) < 2 or len(kr) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    pairs = matcher.knnMatch(dd, dr, k=2)
    good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    # One reference keypoint may be matched by several device keypoints: keep the best.
    best: Dict[int, Any] = {}
    for m in good:
        if m.trainIdx not in best or m.distance < best[m.trainIdx].distance:
            best[m.trainIdx] = m
    kept = sorted(best.values(), key=lambda m: m.queryIdx)
    uv_d = np.array([kd[m.queryIdx].pt for m in kept], dtype=np.float64).reshape(-1, 2)
    uv_r = np.array([kr[m.trainIdx].pt for m in kept], dtype=np.float64).reshape(-1, 2)
    return uv_d - SIFT_OFFSET_PX, uv_r - SIFT_OFFSET_PX


def read_control_points(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read hand-measured control points: one ``u_device, v_device, u_reference, v_reference``
    a line (pixels; a header line and ``#`` comments are allowed).

    Returns
    -------
    uv_device, uv_reference : ndarray, (N, 2) float64

    Raises
    ------
    FileFormatError
        A missing file, a line without 4 numbers (its number named).
    """
    p = Path(path)
    if not p.is_file():
        raise FileFormatError(f"{p}: no such file")
    rows = []
    for lineno, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = [t for t in text.replace(";", ",").replace("\t", ",").split(",")]
        if len(parts) == 1:
            parts = text.split()
        try:
            vals = [float(t) for t in parts]
        except ValueError:
            if not rows and lineno == 1:
                continue  # a header line
            raise FileFormatError(
                f"{p}:{lineno}: expected u_device, v_device, u_reference, v_reference; got "
                f"{line[:60]!r}"
            ) from None
        if len(vals) != 4 or not all(np.isfinite(vals)):
            raise FileFormatError(
                f"{p}:{lineno}: expected 4 finite numbers (u_device, v_device, u_reference, "
                f"v_reference), got {len(vals)}"
            )
        rows.append(vals)
    arr = np.array(rows, dtype=np.float64).reshape(-1, 4)
    return arr[:, :2].copy(), arr[:, 2:].copy()


def interpolate_grid_points(
    xyz: np.ndarray,
    valid: np.ndarray,
    uv_reference: np.ndarray,
    *,
    max_plane_residual_m: float = 0.015,
    max_incidence_deg: float = 90.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The 3D points of sub-pixel grid positions, and whether each can be trusted.

    Each position ``(u, v)`` (column, row; cell centres at integers) gets the bilinear
    interpolation of the grid's points of its 4 surrounding cells. It is rejected when one of
    the 4 x 4 cells around it has no return, when those 16 points do not lie within
    ``max_plane_residual_m`` of their least-squares plane, measured along the scanner's ray (a
    depth edge or a corner), or when that plane is seen more obliquely than
    ``max_incidence_deg``.

    Parameters
    ----------
    xyz : ndarray, (rows, cols, 3) float64
        The scan grid, metres.
    valid : ndarray, (rows, cols) bool
    uv_reference : ndarray, (N, 2) float64
    max_plane_residual_m : float

    Returns
    -------
    points : ndarray, (N, 3) float64
        NaN where rejected.
    ok : ndarray, (N,) bool
    """
    uv = np.asarray(uv_reference, dtype=np.float64).reshape(-1, 2)
    rows, cols = valid.shape
    n = uv.shape[0]
    out = np.full((n, 3), np.nan)
    if n == 0:
        return out, np.zeros(0, dtype=bool)
    c0 = np.floor(uv[:, 0]).astype(np.int64)
    r0 = np.floor(uv[:, 1]).astype(np.int64)
    ok = np.isfinite(uv).all(axis=1) & (c0 >= 1) & (r0 >= 1) & (c0 + 2 < cols) & (r0 + 2 < rows)
    idx = np.flatnonzero(ok)
    if idx.size:
        dr, dc = np.meshgrid(np.arange(-1, 3), np.arange(-1, 3), indexing="ij")
        rr = r0[idx, None] + dr.ravel()[None, :]
        cc = c0[idx, None] + dc.ravel()[None, :]
        block = xyz[rr, cc]  # (K, 16, 3)
        full = valid[rr, cc].all(axis=1)
        centred = block - block.mean(axis=1, keepdims=True)
        # The plane's normal: the singular vector of the smallest singular value.
        _, _, vt = np.linalg.svd(centred)
        # The residuals measured along the scanner's ray (orthogonal residual / cos incidence):
        # range noise shows at its own size whatever the incidence, while a depth edge, which a
        # total-least-squares plane can fit almost edge-on, shows at the size of the jump.
        ray = block[:, 5] / np.maximum(np.linalg.norm(block[:, 5], axis=1, keepdims=True), 1e-12)
        cos_inc = np.abs(np.einsum("kj,kj->k", ray, vt[:, 2, :]))
        orth = np.abs(np.einsum("kij,kj->ki", centred, vt[:, 2, :])).max(axis=1)
        resid = orth / np.maximum(cos_inc, 1e-6)
        flat = full & (resid <= max_plane_residual_m)
        if max_incidence_deg < 90:
            flat &= cos_inc >= np.cos(np.radians(max_incidence_deg))
        fu = (uv[idx, 0] - c0[idx])[:, None]
        fv = (uv[idx, 1] - r0[idx])[:, None]
        # Cells (r0, c0), (r0, c0+1), (r0+1, c0), (r0+1, c0+1) are block entries 5, 6, 9, 10.
        p = (
            block[:, 5] * (1 - fu) * (1 - fv)
            + block[:, 6] * fu * (1 - fv)
            + block[:, 9] * (1 - fu) * fv
            + block[:, 10] * fu * fv
        )
        out[idx[flat]] = p[flat]
        ok[idx] = flat
    return out, ok


@dataclasses.dataclass(frozen=True)
class ControlPoints:
    """Control points and what became of them.

    Attributes
    ----------
    uv_device, uv_reference : ndarray, (N, 2) float64
        Every matched (or hand-measured) pair, pixels.
    points_reference : ndarray, (N, 3) float64
        Their interpolated 3D points, scanner frame, metres; NaN where rejected.
    usable : ndarray, (N,) bool
        Has a trusted 3D point (the "available" control points).
    inliers : ndarray, (N,) bool
        Used by the final pose (RANSAC and refinement inliers).
    source : str
        ``"sift"`` or ``"csv"``.
    """

    uv_device: np.ndarray
    uv_reference: np.ndarray
    points_reference: np.ndarray
    usable: np.ndarray
    inliers: np.ndarray
    source: str


# --------------------------------------------------------------------------------------------
# pose


def reprojection_residuals(
    points_reference: np.ndarray,
    uv_device: np.ndarray,
    t_device_reference: np.ndarray,
    intrinsics: Union[Intrinsics, Dict[str, Any]],
) -> np.ndarray:
    """Distances (pixels) between ``uv_device`` and the projections of ``points_reference``
    through ``t_device_reference`` and the device's camera (with its distortion), (N,)."""
    import cv2

    k = as_intrinsics(intrinsics)
    pts = np.asarray(points_reference, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] == 0:
        return np.zeros(0)
    t = np.asarray(t_device_reference, dtype=np.float64)
    rvec = cv2.Rodrigues(t[:3, :3])[0]
    proj, _ = cv2.projectPoints(pts, rvec, t[:3, 3], k.matrix, np.asarray(k.distortion or []))
    res = np.linalg.norm(proj.reshape(-1, 2) - np.asarray(uv_device).reshape(-1, 2), axis=1)
    behind = apply_transform(t, pts)[:, 2] <= 0
    res[behind] = np.inf
    return res


def _check_configuration(obj: np.ndarray, img: np.ndarray, minimum: int) -> None:
    if obj.shape[0] < minimum:
        raise DegenerateInputError(
            f"too few control points: {obj.shape[0]} usable (with a trusted 3D point), at "
            f"least {minimum} needed"
        )
    for what, pts in (("3D", obj), ("image", img)):
        c = pts - pts.mean(axis=0)
        s = np.linalg.svd(c, compute_uv=False)
        if s[0] <= 0 or s[1] / s[0] < 1e-3:
            raise DegenerateInputError(
                f"degenerate control points: their {what} positions lie on a line "
                f"(singular values {', '.join(f'{v:.3g}' for v in s)}); the pose is not "
                f"determined"
            )


@dataclasses.dataclass(frozen=True)
class PoseEstimate:
    """The result of :func:`estimate_pose`."""

    t_device_reference: np.ndarray
    t_device_reference_ransac: np.ndarray
    inliers: np.ndarray
    ransac_inliers: np.ndarray
    reprojection_error_px: float
    ransac_reprojection_error_px: float
    residuals_px: np.ndarray
    std_rotation_deg: float = float("nan")
    std_translation_m: float = float("nan")


def pose_uncertainty(
    points_reference: np.ndarray,
    uv_device: np.ndarray,
    t_device_reference: np.ndarray,
    intrinsics: Union[Intrinsics, Dict[str, Any]],
) -> tuple[float, float]:
    """The pose's standard deviations from its control points' scatter: rotation (degrees) and
    translation (metres), each along its worst-determined axis.

    The Gauss-Newton covariance of the reprojection least squares, ``s^2 (J^T J)^-1``, with
    ``J`` the projections' Jacobian with respect to the rotation vector and the translation
    (OpenCV's ``projectPoints``) and ``s^2`` the residuals' variance (``2N - 6`` degrees of
    freedom). It holds for independent pixel errors: errors shared by the control points (a
    calibration's, a keypoint detector's bias) are not in it.

    Returns
    -------
    (float, float)
        NaN for fewer than 4 points or a singular Jacobian.
    """
    import cv2

    k = as_intrinsics(intrinsics)
    obj = np.asarray(points_reference, dtype=np.float64).reshape(-1, 3)
    img = np.asarray(uv_device, dtype=np.float64).reshape(-1, 2)
    n = obj.shape[0]
    if n < 4:
        return float("nan"), float("nan")
    t = np.asarray(t_device_reference, dtype=np.float64)
    rvec = cv2.Rodrigues(t[:3, :3])[0]
    proj, jac = cv2.projectPoints(obj, rvec, t[:3, 3], k.matrix, np.asarray(k.distortion or []))
    r = (proj.reshape(-1, 2) - img).ravel()
    j = jac[:, :6]
    s2 = float(r @ r) / max(2 * n - 6, 1)
    try:
        cov = s2 * np.linalg.inv(j.T @ j)
    except np.linalg.LinAlgError:
        return float("nan"), float("nan")
    rot = math.degrees(math.sqrt(max(np.linalg.eigvalsh(cov[:3, :3]).max(), 0.0)))
    return rot, math.sqrt(max(np.linalg.eigvalsh(cov[3:, 3:]).max(), 0.0))


def estimate_pose(
    points_reference: np.ndarray,
    uv_device: np.ndarray,
    intrinsics: Union[Intrinsics, Dict[str, Any]],
    config: Optional[CoregConfig] = None,
    *,
    seed: int = 0,
) -> PoseEstimate:
    """The device's pose from 3D-to-2D control points: EPnP inside RANSAC
    (``cv2.solvePnPRansac`` with ``SOLVEPNP_EPNP``), then rounds of inlier selection and
    Levenberg-Marquardt refinement (``cv2.solvePnPRefineLM``).

    Parameters
    ----------
    points_reference : ndarray, (N, 3) float64
        Control points in the reference frame, metres.
    uv_device : ndarray, (N, 2) float64
        Their pixels in the device image.
    intrinsics : Intrinsics or dict
        The device's camera (with its distortion, if any).
    config : CoregConfig, optional
    seed : int
        Seeds OpenCV's RANSAC (``cv2.setRNGSeed``), for repeatable results.

    Returns
    -------
    PoseEstimate
        ``reprojection_error_px`` is the RMS reprojection error over the final inliers.

    Raises
    ------
    DegenerateInputError
        Fewer control points than ``config.min_control_points``, or all on a line.
    RegistrationError
        RANSAC found no pose with enough inliers.
    """
    import cv2

    cfg = config or CoregConfig()
    k = as_intrinsics(intrinsics)
    obj = np.ascontiguousarray(np.asarray(points_reference, dtype=np.float64).reshape(-1, 3))
    img = np.ascontiguousarray(np.asarray(uv_device, dtype=np.float64).reshape(-1, 2))
    if obj.shape[0] != img.shape[0]:
        raise InvalidInputError(
            f"`points_reference` ({obj.shape[0]}) and `uv_device` ({img.shape[0]}) must hold "
            f"as many control points"
        )
    if not (np.isfinite(obj).all() and np.isfinite(img).all()):
        raise InvalidInputError("control points must be finite")
    _check_configuration(obj, img, cfg.min_control_points)
    kmat = k.matrix
    dist = np.asarray(k.distortion, dtype=np.float64) if k.distortion else None
    cv2.setRNGSeed(int(seed))
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        obj,
        img,
        kmat,
        dist,
        iterationsCount=int(cfg.ransac_iterations),
        reprojectionError=float(cfg.ransac_threshold_px),
        confidence=float(cfg.ransac_confidence),
        flags=cv2.SOLVEPNP_EPNP,
    )
    if not ok or inl is None or len(inl) < cfg.min_control_points:
        raise RegistrationError(
            f"RANSAC found no pose: {0 if inl is None else len(inl)} inliers of {obj.shape[0]} "
            f"control points within {cfg.ransac_threshold_px} px (at least "
            f"{cfg.min_control_points} needed)"
        )
    t_ransac = transform_from_rotvec(rvec, tvec)
    ransac_inl = np.zeros(obj.shape[0], dtype=bool)
    ransac_inl[np.asarray(inl).ravel()] = True
    res = reprojection_residuals(obj, img, t_ransac, k)
    rms_ransac = float(np.sqrt(np.mean(res[ransac_inl] ** 2)))
    t = t_ransac
    inliers = ransac_inl
    if cfg.refine:
        # Refine on the RANSAC inliers, then re-select with the refined pose and refine again.
        sel = ransac_inl
        for _ in range(int(cfg.refine_rounds)):
            if sel.sum() < cfg.min_control_points:
                break
            rvec, tvec = cv2.solvePnPRefineLM(obj[sel], img[sel], kmat, dist, rvec, tvec)
            t = transform_from_rotvec(rvec, tvec)
            res = reprojection_residuals(obj, img, t, k)
            new = res < cfg.refine_threshold_px
            inliers = sel
            if np.array_equal(new, sel):
                break
            sel = new
        if inliers.sum() < cfg.min_control_points:
            raise RegistrationError(
                f"the refined pose keeps {int(inliers.sum())} control points within "
                f"{cfg.refine_threshold_px} px (at least {cfg.min_control_points} needed)"
            )
    res = reprojection_residuals(obj, img, t, k)
    rms = float(np.sqrt(np.mean(res[inliers] ** 2)))
    std_rot, std_trans = pose_uncertainty(obj[inliers], img[inliers], t, k)
    return PoseEstimate(t, t_ransac, inliers, ransac_inl, rms, rms_ransac, res, std_rot, std_trans)


# --------------------------------------------------------------------------------------------
# the whole co-registration


@dataclasses.dataclass
class CoregResult:
    """The result of :func:`coregister`.

    Attributes
    ----------
    t_device_scanner : ndarray, (4, 4) float64
        Maps the scan's points (scanner frame) into the device's camera frame, metres.
    t_device_registered : ndarray, (4, 4) float64
        Maps the scan's registered frame (its header's) into the device's camera frame.
    t_registered_scanner : ndarray, (4, 4) float64
        The scan's header matrix.
    t_device_scanner_ransac : ndarray, (4, 4) float64
        The pose RANSAC (EPnP) alone gave, before the refinement.
    reprojection_error_px : float
        RMS reprojection error over the control points used (the paper's Table 1).
    ransac_reprojection_error_px : float
        The same for the RANSAC pose and its inliers.
    control_points_matched : int
        Pairs found (SIFT matches after the ratio test, or CSV lines).
    control_points_available : int
        Pairs with a trusted 3D point (the paper's "number of control points").
    control_points_used : int
        Pairs the final pose keeps (the paper's "selected by RANSAC").
    control_points : ControlPoints
    intrinsics : Intrinsics
    device_image, reference_image : ndarray, uint8
        The two intensity images matched.
    timings_s : dict
    config : CoregConfig
    trust : PoseTrust
        The pose's checks (:func:`rangefuse.pose_trust.check_pose`).
    scan : dict
        Which scan of the file (``index``, ``count``) and its grid's orientation.
    std_rotation_deg, std_translation_m : float
        The pose's standard deviations from its control points' scatter
        (:func:`pose_uncertainty`; without errors the control points share).
    """

    t_device_scanner: np.ndarray
    t_device_registered: np.ndarray
    t_registered_scanner: np.ndarray
    t_device_scanner_ransac: np.ndarray
    reprojection_error_px: float
    ransac_reprojection_error_px: float
    control_points_matched: int
    control_points_available: int
    control_points_used: int
    control_points: ControlPoints
    intrinsics: Intrinsics
    device_image: np.ndarray
    reference_image: np.ndarray
    timings_s: Dict[str, float]
    config: CoregConfig
    trust: PoseTrust
    scan: Dict[str, Any] = dataclasses.field(default_factory=dict)
    std_rotation_deg: float = float("nan")
    std_translation_m: float = float("nan")

    @property
    def t_device_reference(self) -> np.ndarray:
        """``t_device_scanner`` (the reference scan's own frame)."""
        return self.t_device_scanner

    @property
    def t_device_reference_ransac(self) -> np.ndarray:
        """``t_device_scanner_ransac``."""
        return self.t_device_scanner_ransac

    def results(self) -> Dict[str, Any]:
        """The numbers of ``report.json``'s ``results`` (the control points themselves go to
        ``control_points.csv``)."""
        cp = self.control_points
        return {
            "t_device_scanner": self.t_device_scanner,
            "t_device_registered": self.t_device_registered,
            "t_registered_scanner": self.t_registered_scanner,
            "t_device_scanner_ransac": self.t_device_scanner_ransac,
            "scan": self.scan,
            "reprojection_error_px": self.reprojection_error_px,
            "pose_std": {
                "rotation_deg": self.std_rotation_deg,
                "translation_m": self.std_translation_m,
            },  # fmt: skip
            "ransac_reprojection_error_px": self.ransac_reprojection_error_px,
            "control_points_source": cp.source,
            "control_points_matched": self.control_points_matched,
            "control_points_available": self.control_points_available,
            "control_points_used": self.control_points_used,
            "control_points_used_share": self.control_points_used
            / max(self.control_points_available, 1),
            "control_points_file": "control_points.csv",
        }

    def report(self, command: str = "coreg") -> Report:
        """A :class:`~rangefuse.report.Report` of this result (its ``trust`` filled in)."""
        rep = Report(command)
        rep.parameters = {
            "coreg": dataclasses.asdict(self.config),
            "intrinsics": self.intrinsics.to_dict(),
        }
        rep.timings_s = dict(self.timings_s)
        rep.results = self.results()
        rep.trust = self.trust.to_dict()
        return rep

    def control_points_table(self) -> str:
        """Every control point as CSV: its pixels, 3D point (scanner frame), whether it was
        usable and used, and its reprojection residual under the final pose."""
        cp = self.control_points
        res = np.full(cp.uv_device.shape[0], np.nan)
        if cp.usable.any():
            res[cp.usable] = reprojection_residuals(
                cp.points_reference[cp.usable], cp.uv_device[cp.usable], self.t_device_scanner,
                self.intrinsics,
            )  # fmt: skip
        lines = ["u_device,v_device,u_reference,v_reference,x_scanner_m,y_scanner_m,z_scanner_m,"
                 "usable,used,residual_px"]  # fmt: skip
        for i in range(cp.uv_device.shape[0]):
            vals = [*cp.uv_device[i], *cp.uv_reference[i], *cp.points_reference[i]]
            text = ",".join("" if not np.isfinite(v) else f"{v:.6f}" for v in vals)
            r = "" if not np.isfinite(res[i]) else f"{res[i]:.4f}"
            lines.append(f"{text},{int(cp.usable[i])},{int(cp.inliers[i])},{r}")
        return "\n".join(lines) + "\n"

    def write(self, out_dir: PathLike, report: Optional[Report] = None) -> Dict[str, Path]:
        """Write the match figures, ``control_points.csv`` and ``report.json`` (last) into
        ``out_dir``, atomically."""
        from .evaluation_figures import coreg_figures
        from .io import write_text_atomic

        out = Path(out_dir)
        paths = coreg_figures(self, out)
        paths["control_points"] = write_text_atomic(
            out / "control_points.csv", self.control_points_table()
        )
        rep = report or self.report()
        paths["report"] = rep.write(out / "report.json")
        return paths


def coregister(
    reference: Union[ReferenceScan, PathLike, Any],
    device_image: np.ndarray,
    intrinsics: Union[Intrinsics, Dict[str, Any]],
    *,
    control_points: Optional[Union[PathLike, tuple[np.ndarray, np.ndarray]]] = None,
    config: Optional[CoregConfig] = None,
    seed: int = 0,
    depth: Optional[np.ndarray] = None,
) -> CoregResult:
    """Co-register a range camera to a reference scan (the co-registration paper's method).

    Parameters
    ----------
    reference : ReferenceScan, a PTX/E57 path, or a simulated ScanGrid
        The reference scan on its grid (scanner frame, metres).
    device_image : ndarray, (H, W) uint8 (or float in [0, 1], or RGB)
        The device's intensity image; its size must be the intrinsics' ``(height, width)``.
    intrinsics : Intrinsics or dict
        The device's camera.
    control_points : path or (uv_device (N, 2), uv_reference (N, 2)), optional
        Hand-measured control points (a CSV, see :func:`read_control_points`) instead of SIFT.
    config : CoregConfig, optional
    seed : int
        Seeds RANSAC.
    depth : ndarray, (H, W) float (metres) or uint16 (millimetres), optional
        The device's depth (e.g. the mean of its frames; 0 = none), for the trust check of the
        control points' depths.

    Returns
    -------
    CoregResult
        Also when the pose is not trusted: ``result.trust`` says why.

    Raises
    ------
    InvalidInputError
        The image does not fit the intrinsics' size.
    DegenerateInputError
        Too few usable control points, or all on a line.
    RegistrationError
        RANSAC found no consistent pose, or the pose failed the trust check and
        ``config.on_untrusted`` is "raise".
    """
    cfg = config or CoregConfig()
    k = as_intrinsics(intrinsics)
    check_count(seed, "seed", minimum=0)
    times: Dict[str, float] = {}
    t0 = time.perf_counter()
    ref = as_reference_scan(reference)
    dev = _gray(device_image, "device_image")
    if dev.shape != k.shape:
        raise InvalidInputError(
            f"`intrinsics` are for images of (height, width) = {k.shape}, but the device "
            f"image is {dev.shape}"
        )
    ref_img = ref.intensity_image()
    valid = ref.valid
    if control_points is None:
        uv_d, uv_r = match_keypoints(
            dev,
            ref_img,
            ratio=cfg.ratio,
            contrast_threshold=cfg.sift_contrast_threshold,
            max_features=cfg.max_features,
            reference_mask=valid,
        )
        source = "sift"
    else:
        if isinstance(control_points, (str, Path)):
            uv_d, uv_r = read_control_points(control_points)
        else:
            uv_d, uv_r = _pixel_pairs(control_points)
        source = "csv"
    times["control_points"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    pts, usable = interpolate_grid_points(
        ref.xyz,
        valid,
        uv_r,
        max_plane_residual_m=cfg.max_plane_residual_m,
        max_incidence_deg=cfg.max_incidence_deg,
    )
    times["points_3d"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    pose = estimate_pose(pts[usable], uv_d[usable], k, cfg, seed=seed)
    times["pose"] = time.perf_counter() - t0
    inliers = np.zeros(uv_d.shape[0], dtype=bool)
    inliers[np.flatnonzero(usable)[pose.inliers]] = True
    cp = ControlPoints(uv_d, uv_r, pts, usable, inliers, source)
    t0 = time.perf_counter()
    z = _depth_metres(depth, k)
    trust = check_pose(pts[usable], uv_d[usable], pose.inliers, pose.t_device_reference, k,
                       pose.reprojection_error_px, cfg, depth=z, seed=seed)  # fmt: skip
    times["trust"] = time.perf_counter() - t0
    if not trust.trusted:
        msg = "the pose is not trusted: " + "; ".join(trust.reasons)
        if cfg.on_untrusted == "raise":
            raise RegistrationError(
                msg + ' (set on_untrusted = "warn", --allow-untrusted, to keep it)'
            )
        warnings.warn(msg, CoregWarning, stacklevel=2)
    t_reg = np.asarray(ref.t_registered_scanner, dtype=np.float64)
    order = ref.grid_order.to_dict() if ref.grid_order is not None else None
    return CoregResult(
        t_device_scanner=pose.t_device_reference,
        t_device_registered=pose.t_device_reference @ np.linalg.inv(t_reg),
        t_registered_scanner=t_reg,
        t_device_scanner_ransac=pose.t_device_reference_ransac,
        reprojection_error_px=pose.reprojection_error_px,
        ransac_reprojection_error_px=pose.ransac_reprojection_error_px,
        control_points_matched=int(uv_d.shape[0]),
        control_points_available=int(usable.sum()),
        control_points_used=int(inliers.sum()),
        control_points=cp,
        intrinsics=k,
        device_image=dev,
        reference_image=ref_img,
        timings_s=times,
        config=cfg,
        trust=trust,
        scan={"index": ref.scan_index, "count": ref.scan_count, "grid_order": order},
        std_rotation_deg=pose.std_rotation_deg,
        std_translation_m=pose.std_translation_m,
    )


def _pixel_pairs(control_points: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(uv_device, uv_reference)``, both (N, 2) finite float64, from the pair given."""
    if not isinstance(control_points, (tuple, list)) or len(control_points) != 2:
        raise InvalidTypeError(
            "`control_points` must be a CSV path or a pair (uv_device (N, 2), uv_reference "
            f"(N, 2)), got {type(control_points).__name__}"
        )
    out = []
    for name, a in zip(("uv_device", "uv_reference"), control_points):
        arr = np.asarray(a)
        if arr.dtype.kind not in "fiu":
            raise InvalidTypeError(f"`control_points` {name} must be numeric, got {arr.dtype}")
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise InvalidInputError(
                f"`control_points` {name} must have shape (N, 2), got {arr.shape}"
            )
        if not np.isfinite(arr).all():
            raise InvalidInputError(f"`control_points` {name} holds NaN or inf")
        out.append(arr.astype(np.float64))
    if out[0].shape != out[1].shape:
        raise InvalidInputError(
            f"`control_points`: device and reference arrays differ in shape "
            f"({out[0].shape} and {out[1].shape})"
        )
    return out[0], out[1]


def _depth_metres(depth: Optional[np.ndarray], k: Intrinsics) -> Optional[np.ndarray]:
    if depth is None:
        return None
    d = np.asarray(depth)
    if d.dtype != np.uint16 and d.dtype not in (np.float32, np.float64):
        raise InvalidTypeError(
            f"`depth` must be uint16 (mm), float32 or float64 (m), got dtype {d.dtype}"
        )
    if d.shape != k.shape:
        raise InvalidInputError(
            f"`depth` is {d.shape} but the intrinsics are for (height, width) = {k.shape}"
        )
    if d.dtype == np.uint16:
        return np.where(d > 0, d * 0.001, np.nan)
    return np.where(np.isfinite(d) & (d > 0), d.astype(np.float64), np.nan)
