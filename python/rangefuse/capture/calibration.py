"""Calibration between sensors: camera intrinsics, stereo extrinsics and the Kinect's
RGB-to-depth mapping, with OpenCV's chessboard tools; saved and loaded as JSON.

- :func:`calibrate_camera`: intrinsics of one camera (the Kinect's RGB or IR camera, the laser
  scanner's camera) from chessboard views (``cv2.findChessboardCorners``, ``cornerSubPix``,
  ``cv2.calibrateCamera``).
- :func:`stereo_calibrate`: the rigid transform between two cameras that saw the same boards
  (``cv2.stereoCalibrate`` with the intrinsics fixed): Kinect IR to RGB, or the laser camera to
  the Kinect. The paper follows Herrera et al. 2012 (a joint depth-and-colour calibration);
  here the depth camera is calibrated as an IR camera on the same boards, the usual OpenCV way.
- :class:`KinectCalibration`: depth and RGB intrinsics and ``t_rgb_depth``, and the mapping the
  segmentation needs: where each depth pixel falls in the RGB image
  (:meth:`KinectCalibration.depth_to_rgb_pixels`), RGB images and masks resampled into the depth
  image (:meth:`~KinectCalibration.register_rgb_to_depth`,
  :meth:`~KinectCalibration.map_rgb_mask_to_depth`), and depth re-projected into the RGB image
  (:meth:`~KinectCalibration.register_depth_to_rgb`).

Transforms are (4, 4) float64 named for their frames: ``t_b_a`` maps points of camera a's frame
into camera b's (``x_b = R x_a + T``, OpenCV's stereoCalibrate convention with a as the first
camera). JSON files carry a ``"type"`` key (:func:`save_calibration`, :func:`load_calibration`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from ..camera import Intrinsics, as_intrinsics
from ..errors import DegenerateInputError, FileFormatError, InvalidInputError
from ..geometry import apply_transform
from ..io import PathLike, read_json

__all__ = [
    "CameraCalibration",
    "KinectCalibration",
    "StereoCalibration",
    "board_points",
    "calibrate_camera",
    "calibrate_camera_from_points",
    "find_chessboard",
    "load_calibration",
    "save_calibration",
    "stereo_calibrate",
    "stereo_calibrate_from_points",
    "t_kinect_laser",
]

log = logging.getLogger("rangefuse.capture")

ImageLike = Union[np.ndarray, PathLike]


def board_points(pattern_size: Tuple[int, int], square_size_m: float) -> np.ndarray:
    """The board's inner corners in its own frame (z = 0), (cols*rows, 3) float32, metres, in
    ``findChessboardCorners``' order (row by row)."""
    cols, rows = (int(x) for x in pattern_size)
    if cols < 2 or rows < 2:
        raise InvalidInputError(
            f"`pattern_size` must be >= (2, 2) inner corners, got {pattern_size}"
        )
    if not (np.isfinite(square_size_m) and square_size_m > 0):
        raise InvalidInputError(f"`square_size_m` must be > 0, got {square_size_m}")
    g = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2).astype(np.float32) * np.float32(square_size_m)
    return np.column_stack([g, np.zeros(len(g), np.float32)])


def _load_gray(image: ImageLike) -> np.ndarray:
    import cv2

    if isinstance(image, np.ndarray):
        a = image
    else:
        a = cv2.imread(str(image), cv2.IMREAD_UNCHANGED)
        if a is None:
            raise FileFormatError(f"{image}: not a readable image")
    if a.ndim == 3:
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    if a.ndim != 2:
        raise InvalidInputError(f"an image must be (H, W) or (H, W, 3), got shape {a.shape}")
    if a.dtype != np.uint8:
        a = cv2.normalize(a, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return a


def find_chessboard(
    image: ImageLike, pattern_size: Tuple[int, int] = (9, 6)
) -> Optional[np.ndarray]:
    """The board's inner corners refined to sub-pixel, (N, 1, 2) float32, or None if the board
    is not (wholly) visible."""
    import cv2

    g = _load_gray(image)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(g, tuple(int(x) for x in pattern_size), flags=flags)
    if not ok or corners is None:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    return cv2.cornerSubPix(g, corners, (11, 11), (-1, -1), crit)


def _rigid(rot: np.ndarray, t: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = np.asarray(t, dtype=np.float64).ravel()
    return m


@dataclass(frozen=True)
class CameraCalibration:
    """One camera's calibration.

    ``intrinsics`` (with distortion), ``rms_px`` (OpenCV's RMS reprojection error),
    ``t_camera_board`` (one (4, 4) per view used), ``views_used`` (indices into the input),
    ``image_size`` (width, height).
    """

    intrinsics: Intrinsics
    rms_px: float
    t_camera_board: List[np.ndarray]
    views_used: List[int]
    image_size: Tuple[int, int]

    def to_dict(self) -> Dict[str, Any]:
        """JSON form."""
        return {
            "type": "camera",
            "intrinsics": self.intrinsics.to_dict(),
            "rms_px": self.rms_px,
            "views_used": list(self.views_used),
            "t_camera_board": [t.tolist() for t in self.t_camera_board],
        }

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "CameraCalibration":
        """The inverse of :meth:`to_dict`."""
        k = Intrinsics.from_dict(d["intrinsics"])
        return cls(k, float(d["rms_px"]), [np.asarray(t) for t in d.get("t_camera_board", [])],
                   list(d.get("views_used", [])), (k.width, k.height))  # fmt: skip


def calibrate_camera_from_points(
    object_points: Sequence[np.ndarray],
    image_points: Sequence[np.ndarray],
    image_size: Tuple[int, int],
    *,
    fix_aspect_ratio: bool = False,
    views_used: Optional[List[int]] = None,
) -> CameraCalibration:
    """``cv2.calibrateCamera`` on corner lists (one (N, 3) and (N, 1, 2) array per view)."""
    import cv2

    if len(object_points) < 3 or len(object_points) != len(image_points):
        raise DegenerateInputError(
            f"camera calibration needs >= 3 views with corners, got {len(image_points)}"
        )
    w, h = (int(x) for x in image_size)
    flags = cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect_ratio else 0
    k0 = np.array([[1.0, 0, w / 2], [0, 1.0, h / 2], [0, 0, 1]]) if fix_aspect_ratio else None
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(
        [np.asarray(o, np.float32) for o in object_points],
        [np.asarray(i, np.float32).reshape(-1, 1, 2) for i in image_points],
        (w, h), k0, None, flags=flags,
    )  # fmt: skip
    intr = Intrinsics(k[0, 0], k[1, 1], k[0, 2], k[1, 2], w, h, tuple(np.ravel(dist)[:5]))
    poses = [_rigid(cv2.Rodrigues(r)[0], t) for r, t in zip(rvecs, tvecs)]
    used = views_used if views_used is not None else list(range(len(object_points)))
    return CameraCalibration(intr, float(rms), poses, used, (w, h))


def _detect(
    images: Sequence[ImageLike], pattern_size: Tuple[int, int]
) -> Tuple[List, List[int], Tuple[int, int]]:
    corners, used, size = [], [], None
    for i, im in enumerate(images):
        g = _load_gray(im)
        if size is None:
            size = (g.shape[1], g.shape[0])
        elif size != (g.shape[1], g.shape[0]):
            raise InvalidInputError(f"`images`: view {i} is {g.shape[::-1]}, the first {size}")
        c = find_chessboard(g, pattern_size)
        if c is None:
            log.warning("calibration: no %s board in view %d: skipped", pattern_size, i)
            corners.append(None)
            continue
        corners.append(c)
        used.append(i)
    if size is None:
        raise InvalidInputError("`images` is empty")
    return corners, used, size


def calibrate_camera(
    images: Sequence[ImageLike],
    pattern_size: Tuple[int, int] = (9, 6),
    square_size_m: float = 0.025,
    *,
    fix_aspect_ratio: bool = False,
) -> CameraCalibration:
    """Intrinsics from chessboard views.

    Parameters
    ----------
    images : sequence of ndarray or path
        Views of the board (grey or BGR), all the same size; views without the whole board are
        skipped (logged).
    pattern_size : (columns, rows)
        Inner corners (OpenCV's sample boards: (9, 6)).
    square_size_m : float
    fix_aspect_ratio : bool
        Keep fx = fy.

    Returns
    -------
    CameraCalibration

    Raises
    ------
    DegenerateInputError
        Fewer than 3 views with a board.
    """
    corners, used, size = _detect(images, pattern_size)
    obj = board_points(pattern_size, square_size_m)
    pts = [corners[i] for i in used]
    return calibrate_camera_from_points(
        [obj] * len(used), pts, size, fix_aspect_ratio=fix_aspect_ratio, views_used=used
    )


@dataclass(frozen=True)
class StereoCalibration:
    """Two cameras: ``intrinsics_a``, ``intrinsics_b``, ``t_b_a`` (4, 4: maps camera a's points
    into camera b's frame, metres), ``rms_px``, ``views_used``."""

    intrinsics_a: Intrinsics
    intrinsics_b: Intrinsics
    t_b_a: np.ndarray
    rms_px: float
    views_used: List[int]

    def to_dict(self) -> Dict[str, Any]:
        """JSON form."""
        return {
            "type": "stereo",
            "intrinsics_a": self.intrinsics_a.to_dict(),
            "intrinsics_b": self.intrinsics_b.to_dict(),
            "t_b_a": self.t_b_a.tolist(),
            "rms_px": self.rms_px,
            "views_used": list(self.views_used),
        }

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "StereoCalibration":
        """The inverse of :meth:`to_dict`."""
        return cls(Intrinsics.from_dict(d["intrinsics_a"]), Intrinsics.from_dict(d["intrinsics_b"]),
                   np.asarray(d["t_b_a"], dtype=np.float64), float(d["rms_px"]),
                   list(d.get("views_used", [])))  # fmt: skip


def stereo_calibrate_from_points(
    object_points: Sequence[np.ndarray],
    image_points_a: Sequence[np.ndarray],
    image_points_b: Sequence[np.ndarray],
    intrinsics_a: Intrinsics,
    intrinsics_b: Intrinsics,
    *,
    views_used: Optional[List[int]] = None,
) -> StereoCalibration:
    """``cv2.stereoCalibrate`` with both cameras' intrinsics fixed, on corner lists."""
    import cv2

    ka, kb = (
        as_intrinsics(intrinsics_a, "intrinsics_a"),
        as_intrinsics(intrinsics_b, "intrinsics_b"),
    )
    n = len(object_points)
    if n < 1 or not (n == len(image_points_a) == len(image_points_b)):
        raise DegenerateInputError(f"stereo calibration needs >= 1 common view, got {n}")
    da = np.asarray(ka.distortion or np.zeros(5), np.float64)
    db = np.asarray(kb.distortion or np.zeros(5), np.float64)
    crit = (cv2.TERM_CRITERIA_MAX_ITER + cv2.TERM_CRITERIA_EPS, 100, 1e-6)
    out = cv2.stereoCalibrate(
        [np.asarray(o, np.float32) for o in object_points],
        [np.asarray(i, np.float32).reshape(-1, 1, 2) for i in image_points_a],
        [np.asarray(i, np.float32).reshape(-1, 1, 2) for i in image_points_b],
        ka.matrix, da, kb.matrix, db, (ka.width, ka.height),
        flags=cv2.CALIB_FIX_INTRINSIC, criteria=crit,
    )  # fmt: skip
    rms, r, t = out[0], out[5], out[6]
    used = views_used if views_used is not None else list(range(n))
    return StereoCalibration(ka, kb, _rigid(r, t), float(rms), used)


def stereo_calibrate(
    images_a: Sequence[ImageLike],
    images_b: Sequence[ImageLike],
    pattern_size: Tuple[int, int] = (9, 6),
    square_size_m: float = 0.025,
    *,
    intrinsics_a: Optional[Intrinsics] = None,
    intrinsics_b: Optional[Intrinsics] = None,
) -> StereoCalibration:
    """The transform between two cameras from simultaneous chessboard views.

    ``images_a[i]`` and ``images_b[i]`` must be taken at the same time. Intrinsics not given are
    calibrated first from the same views (:func:`calibrate_camera`). Only views where both
    cameras see the whole board are used.

    Returns
    -------
    StereoCalibration
        ``t_b_a`` maps camera a's points into camera b's frame.
    """
    if len(images_a) != len(images_b):
        raise InvalidInputError(
            f"`images_a` and `images_b` must pair up, got {len(images_a)} and {len(images_b)}"
        )
    ca, _, _ = _detect(images_a, pattern_size)
    cb, _, _ = _detect(images_b, pattern_size)
    both = [i for i in range(len(ca)) if ca[i] is not None and cb[i] is not None]
    obj = board_points(pattern_size, square_size_m)
    if intrinsics_a is None:
        intrinsics_a = calibrate_camera(images_a, pattern_size, square_size_m).intrinsics
    if intrinsics_b is None:
        intrinsics_b = calibrate_camera(images_b, pattern_size, square_size_m).intrinsics
    return stereo_calibrate_from_points([obj] * len(both), [ca[i] for i in both],
                                        [cb[i] for i in both], intrinsics_a, intrinsics_b,
                                        views_used=both)  # fmt: skip


# --- the Kinect's two cameras ----------------------------------------------------------------
@dataclass(frozen=True)
class KinectCalibration:
    """The Kinect's depth (IR) and RGB cameras and the transform between them.

    Parameters
    ----------
    depth : Intrinsics
        The depth camera (the depth image's pixels).
    rgb : Intrinsics
        The colour camera.
    t_rgb_depth : (4, 4) array
        Maps depth-camera points into the RGB camera's frame (metres).
    device : dict, optional
        The device's own calibration (zero plane, const shift; fakenect layout), for the record.
    """

    depth: Intrinsics
    rgb: Intrinsics
    t_rgb_depth: np.ndarray = field(default_factory=lambda: np.eye(4))
    device: Optional[Dict[str, Any]] = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "depth", as_intrinsics(self.depth, "depth"))
        object.__setattr__(self, "rgb", as_intrinsics(self.rgb, "rgb"))
        t = np.asarray(self.t_rgb_depth, dtype=np.float64)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise InvalidInputError(f"`t_rgb_depth` must be a finite (4, 4), got {t.shape}")
        r = t[:3, :3]
        if np.abs(r.T @ r - np.eye(3)).max() > 1e-4 or np.linalg.det(r) < 0:
            raise InvalidInputError("`t_rgb_depth` is not a rigid transform")
        object.__setattr__(self, "t_rgb_depth", t)

    @classmethod
    def from_stereo(
        cls, s: StereoCalibration, device: Optional[Dict[str, Any]] = None
    ) -> "KinectCalibration":
        """From :func:`stereo_calibrate` run with the IR camera as ``a`` and RGB as ``b``."""
        return cls(s.intrinsics_a, s.intrinsics_b, s.t_b_a, device)

    @classmethod
    def from_rgbdemo_yaml(cls, path: PathLike) -> "KinectCalibration":
        """Read RGBDemo's ``kinect_calibration.yml`` (OpenCV FileStorage: rgb_intrinsics,
        rgb_distortion, depth_intrinsics, depth_distortion, R, T, depth_size/rgb_size).

        ``R, T`` are taken as mapping depth-camera points into the RGB camera (``x_rgb = R
        x_depth + T``, stereoCalibrate with the depth camera first): an assumption about
        RGBDemo's convention that the stored copy does not state.
        """
        import cv2

        try:
            fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        except (cv2.error, SystemError) as exc:  # OpenCV's parse errors surface as SystemError
            raise FileFormatError(f"{path}: not an OpenCV YAML/XML file ({exc})") from None
        if not fs.isOpened():
            raise FileFormatError(f"{path}: not an OpenCV YAML file")
        try:

            def mat(name: str) -> np.ndarray:
                m = fs.getNode(name).mat()
                if m is None:
                    raise FileFormatError(f"{path}: no `{name}` matrix")
                return np.asarray(m, dtype=np.float64)

            def size(name: str) -> Tuple[int, int]:
                node = fs.getNode(name)
                m = node.mat() if not node.empty() else None
                return (640, 480) if m is None else (int(m.ravel()[0]), int(m.ravel()[1]))

            kd, dd, kr, dr = (
                mat("depth_intrinsics"),
                mat("depth_distortion"),
                mat("rgb_intrinsics"),
                mat("rgb_distortion"),
            )
            wd, hd = size("depth_size")
            wr, hr = size("rgb_size")
            depth = Intrinsics(kd[0, 0], kd[1, 1], kd[0, 2], kd[1, 2], wd, hd, tuple(dd.ravel()))
            rgb = Intrinsics(kr[0, 0], kr[1, 1], kr[0, 2], kr[1, 2], wr, hr, tuple(dr.ravel()))
            return cls(depth, rgb, _rigid(mat("R"), mat("T")))
        finally:
            fs.release()

    def to_dict(self) -> Dict[str, Any]:
        """JSON form (``"type": "kinect"``)."""
        return {
            "type": "kinect",
            "depth_intrinsics": self.depth.to_dict(),
            "rgb_intrinsics": self.rgb.to_dict(),
            "t_rgb_depth": self.t_rgb_depth.tolist(),
            "device": self.device,
        }

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "KinectCalibration":
        """The inverse of :meth:`to_dict`."""
        try:
            depth = Intrinsics.from_dict(d["depth_intrinsics"])
            rgb = Intrinsics.from_dict(d["rgb_intrinsics"])
            return cls(depth, rgb, np.asarray(d["t_rgb_depth"], dtype=np.float64), d.get("device"))
        except KeyError as exc:
            raise InvalidInputError(f"a Kinect calibration lacks {exc}") from exc

    # --- the mapping ---------------------------------------------------------------------
    def _depth_rays(self) -> np.ndarray:
        cached = getattr(self, "_rays_cache", None)
        if cached is not None:
            return cached
        from .laser import pixel_rays

        k = self.depth
        v, u = np.mgrid[0 : k.height, 0 : k.width]
        rays = pixel_rays(u.ravel(), v.ravel(), k).reshape(k.height, k.width, 3)
        object.__setattr__(self, "_rays_cache", rays)
        return rays

    def _check_depth(self, depth_m: np.ndarray) -> np.ndarray:
        d = np.asarray(depth_m, dtype=np.float64)
        if d.shape != self.depth.shape:
            raise InvalidInputError(f"`depth_m` must have shape {self.depth.shape}, got {d.shape}")
        return np.where(np.isfinite(d) & (d > 0), d, 0.0)

    def depth_points(self, depth_m: np.ndarray) -> np.ndarray:
        """Each depth pixel as a point in the depth camera's frame (lens distortion undone),
        (H, W, 3) float64 metres; zeros where depth is 0/NaN."""
        d = self._check_depth(depth_m)
        return self._depth_rays() * d[..., None]

    def depth_to_rgb_pixels(self, depth_m: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Where each depth pixel's surface point appears in the RGB image.

        Parameters
        ----------
        depth_m : ndarray, (H, W) float, metres (0 or NaN = none)

        Returns
        -------
        u_rgb, v_rgb : ndarray, (H, W) float32
            RGB pixel coordinates (with the RGB lens distortion); NaN for pixels without depth
            or behind the RGB camera.
        """
        import cv2

        d = self._check_depth(depth_m)
        p = self.depth_points(d).reshape(-1, 3)
        t = self.t_rgb_depth
        q = apply_transform(t, p)
        ok = (d.ravel() > 0) & (q[:, 2] > 1e-6)
        k = self.rgb
        dist = np.asarray(k.distortion or np.zeros(5), np.float64)
        uv = np.full((q.shape[0], 2), np.nan, np.float32)
        if ok.any():
            proj, _ = cv2.projectPoints(
                q[ok].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k.matrix, dist
            )
            uv[ok] = proj.reshape(-1, 2)
        h, w = d.shape
        return uv[:, 0].reshape(h, w), uv[:, 1].reshape(h, w)

    def register_rgb_to_depth(self, rgb: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """The RGB image resampled onto the depth image's pixels (bilinear), (H, W, C) of the
        input dtype; 0 where a pixel has no depth or falls outside the RGB image."""
        import cv2

        a = np.asarray(rgb)
        if a.shape[:2] != self.rgb.shape:
            raise InvalidInputError(f"`rgb` must be {self.rgb.shape} (+ channels), got {a.shape}")
        mu, mv = self.depth_to_rgb_pixels(depth_m)
        bad = ~np.isfinite(mu)
        mu, mv = np.where(bad, -1, mu).astype(np.float32), np.where(bad, -1, mv).astype(np.float32)
        return cv2.remap(a, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def map_rgb_mask_to_depth(self, mask: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
        """A mask (or label image) on the RGB image, carried to the depth image (nearest RGB
        pixel): (H, W) of the mask's dtype; False/0 where a pixel has no depth or falls
        outside. This is how a segmentation of the colour image becomes a depth-image mask."""
        m = np.asarray(mask)
        if m.shape != self.rgb.shape:
            raise InvalidInputError(f"`mask` must have shape {self.rgb.shape}, got {m.shape}")
        mu, mv = self.depth_to_rgb_pixels(depth_m)
        ok = np.isfinite(mu)
        iu = np.rint(np.where(ok, mu, -1)).astype(np.int64)
        iv = np.rint(np.where(ok, mv, -1)).astype(np.int64)
        ok &= (iu >= 0) & (iu < m.shape[1]) & (iv >= 0) & (iv < m.shape[0])
        out = np.zeros(mu.shape, dtype=m.dtype)
        out[ok] = m[iv[ok], iu[ok]]
        return out

    def register_depth_to_rgb(self, depth_m: np.ndarray) -> np.ndarray:
        """Depth re-projected into the RGB image: (rgb H, W) float32 metres along the RGB
        camera's axis, the nearest surface where several depth pixels land on one RGB pixel;
        0 where none lands (the RGB image is not filled between samples)."""
        d = self._check_depth(depth_m)
        mu, mv = self.depth_to_rgb_pixels(d)
        p = self.depth_points(d).reshape(-1, 3)
        t = self.t_rgb_depth
        z = apply_transform(t, p)[:, 2]
        ok = np.isfinite(mu.ravel())
        iu = np.rint(np.where(ok, mu.ravel(), -1)).astype(np.int64)
        iv = np.rint(np.where(ok, mv.ravel(), -1)).astype(np.int64)
        h, w = self.rgb.shape
        ok &= (iu >= 0) & (iu < w) & (iv >= 0) & (iv < h)
        out = np.full(h * w, np.inf)
        np.minimum.at(out, iv[ok] * w + iu[ok], z[ok])
        out[~np.isfinite(out)] = 0.0
        return out.reshape(h, w).astype(np.float32)


def t_kinect_laser(t_rgb_lasercam: np.ndarray, kinect: KinectCalibration) -> np.ndarray:
    """The laser scanner's frame in the Kinect's depth frame, (4, 4) metres.

    Parameters
    ----------
    t_rgb_lasercam : (4, 4) array
        From :func:`stereo_calibrate` with the laser scanner's camera as ``a`` and the Kinect's
        RGB camera as ``b`` (``StereoCalibration.t_b_a``), on boards both saw. The scanner frame
        of :class:`~rangefuse.capture.laser.LaserLineCapture` is its camera's frame at stage
        position 0, so the boards must be shot with the stage there.
    kinect : KinectCalibration
        For ``t_rgb_depth``.

    Returns
    -------
    ndarray, (4, 4)
        ``t_kinect_laser``: maps scanner-frame points into the depth camera's frame (the frame of
        the Kinect's point clouds), as the fusion pipeline names it.
    """
    t = np.asarray(t_rgb_lasercam, dtype=np.float64)
    if t.shape != (4, 4) or not np.all(np.isfinite(t)):
        raise InvalidInputError(f"`t_rgb_lasercam` must be a finite (4, 4), got {t.shape}")
    return np.linalg.inv(kinect.t_rgb_depth) @ t


# --- JSON -------------------------------------------------------------------------------------
def save_calibration(path: PathLike, calibration: Any) -> None:
    """Write a calibration (:class:`KinectCalibration`, :class:`StereoCalibration`,
    :class:`CameraCalibration`, or the laser plane's
    :class:`~rangefuse.capture.laser.LaserPlaneCalibration`) as JSON, atomically."""
    from ..report import write_json

    if not hasattr(calibration, "to_dict"):
        raise InvalidInputError(f"`calibration` cannot be saved: {type(calibration).__name__}")
    d = calibration.to_dict()
    d.setdefault("type", "laser_plane")
    write_json(path, d)


def load_calibration(path: PathLike) -> Any:
    """Read a file written by :func:`save_calibration`; the class follows its ``"type"``."""
    from .laser import LaserPlane

    d = read_json(path)
    if not isinstance(d, dict) or "type" not in d:
        raise FileFormatError(f"{path}: not a rangefuse calibration (no `type`)")
    kind = d["type"]
    try:
        if kind == "kinect":
            return KinectCalibration.from_dict(d)
        if kind == "stereo":
            return StereoCalibration.from_dict(d)
        if kind == "camera":
            return CameraCalibration.from_dict(d)
        if kind == "laser_plane":
            return LaserPlane.from_dict(d["laser_plane"])
    except (KeyError, TypeError, ValueError) as exc:
        raise FileFormatError(
            f"{path}: a `{kind}` calibration with bad or missing fields ({exc})"
        ) from exc
    raise FileFormatError(f"{path}: unknown calibration type {kind!r}")
