"""Laser-plane calibration from checkerboard views."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np

from ...camera import Intrinsics, as_intrinsics
from ...errors import DegenerateInputError
from .geometry import triangulate
from .plane import LaserPlane, fit_plane
from .stripe import stripe_centres

__all__ = ["LaserPlaneCalibration", "calibrate_laser_plane"]

log = logging.getLogger("rangefuse.capture")


@dataclass(frozen=True)
class LaserPlaneCalibration:
    """Result of :func:`calibrate_laser_plane`.

    ``plane`` (camera frame), ``rms_m`` (RMS distance of the inlier points to it), ``points``
    (N, 3) the board-plane points used, ``inliers`` (N,) bool, ``views_used`` (indices),
    ``board_poses`` (list of (4, 4) t_camera_board).
    """

    plane: LaserPlane
    rms_m: float
    points: np.ndarray
    inliers: np.ndarray
    views_used: List[int]
    board_poses: List[np.ndarray]

    def to_dict(self) -> Dict[str, Any]:
        """JSON form (the plane, rms, counts)."""
        return {
            "laser_plane": self.plane.to_dict(),
            "rms_m": self.rms_m,
            "n_points": int(self.inliers.sum()),
            "views_used": list(self.views_used),
        }


def calibrate_laser_plane(
    views: Sequence[Tuple[np.ndarray, np.ndarray]],
    intrinsics: Intrinsics,
    *,
    pattern_size: Tuple[int, int] = (9, 6),
    square_size_m: float = 0.025,
    method: str = "gaussian",
    min_peak: float = 20.0,
) -> LaserPlaneCalibration:
    """Calibrate the laser plane from checkerboard views.

    Parameters
    ----------
    views : sequence of (board_image, laser_image)
        Each pair is one board pose: the board with the laser off (its pose) and with the laser
        on (the stripe across it). Images (H, W) or (H, W, 3) uint8.
    intrinsics : Intrinsics
        The camera's (e.g. from :func:`rangefuse.capture.calibration.calibrate_camera`).
    pattern_size : (columns, rows)
        Inner corners of the board.
    square_size_m : float
    method, min_peak
        As :func:`stripe_centres`.

    Returns
    -------
    LaserPlaneCalibration

    Raises
    ------
    DegenerateInputError
        Fewer than two usable views, or all their stripe points on one line (the board poses
        did not differ in orientation).
    """
    import cv2

    from ..calibration import board_points, find_chessboard

    k = as_intrinsics(intrinsics)
    obj = board_points(pattern_size, square_size_m)
    dist = np.asarray(k.distortion if k.distortion else np.zeros(5))
    pts: List[np.ndarray] = []
    used: List[int] = []
    poses: List[np.ndarray] = []
    for i, (board_img, laser_img) in enumerate(views):
        corners = find_chessboard(board_img, pattern_size)
        if corners is None:
            log.warning("laser-plane calibration: no %s board in view %d: skipped", pattern_size, i)
            continue
        ok, rvec, tvec = cv2.solvePnP(obj, corners, k.matrix, dist)
        if not ok:
            continue
        rot, _ = cv2.Rodrigues(rvec)
        t_cb = np.eye(4)
        t_cb[:3, :3], t_cb[:3, 3] = rot, tvec.ravel()
        board = LaserPlane.through(tvec.ravel(), rot[:, 2])
        v = stripe_centres(laser_img, background=board_img, method=method, min_peak=min_peak)
        u = np.flatnonzero(np.isfinite(v)).astype(np.float64)
        vv = v[np.isfinite(v)]
        # Only the stripe on the board: inside the hull of the outer corners.
        hull = cv2.convexHull(corners.reshape(-1, 2).astype(np.float32))
        inside = np.array(
            [cv2.pointPolygonTest(hull, (float(a), float(b)), False) > 0 for a, b in zip(u, vv)],
            dtype=bool,
        )
        if inside.sum() < 10:
            log.warning("laser-plane calibration: view %d has %d stripe pixels on the board", i,
                        int(inside.sum()))  # fmt: skip
            continue
        x, _ = triangulate(u[inside], vv[inside], k, board)
        pts.append(x)
        used.append(i)
        poses.append(t_cb)
    if len(used) < 2:
        raise DegenerateInputError(
            f"`views`: the laser plane needs >= 2 usable board views, got {len(used)}"
        )
    allp = np.vstack(pts)
    # Each view gives one line; the lines must be told apart from their own noise, otherwise
    # the tilt of the plane about them is left to the noise (the same pose twice, or poses
    # whose stripes fall on one line).
    line_rms = []
    for x in pts:
        _, sv, _ = np.linalg.svd(x - x.mean(axis=0), full_matrices=False)
        line_rms.append(float(np.hypot(sv[1], sv[2]) / np.sqrt(len(x))))
    _, sv, _ = np.linalg.svd(allp - allp.mean(axis=0), full_matrices=False)
    spread = float(sv[1] / np.sqrt(len(allp)))
    if spread < 10.0 * float(np.median(line_rms)):
        raise DegenerateInputError(
            f"`views`: the stripe lines of the {len(used)} views are (nearly) collinear "
            f"(spread {spread * 1e3:.3f} mm vs line noise {np.median(line_rms) * 1e3:.3f} mm): "
            "use board poses that differ in orientation or distance"
        )
    plane, inl = fit_plane(allp)
    rms = float(np.sqrt(np.mean(plane.distance(allp[inl]) ** 2)))
    return LaserPlaneCalibration(plane, rms, allp, inl, used, poses)
