"""Readers of the calibration files other range-camera tools write, as :class:`Intrinsics`.

- Kinect v2: the per-device directory of iai_kinect2 (``calib_color.yaml``, ``calib_ir.yaml``,
  ``calib_pose.yaml``, optionally ``calib_depth.yaml``; OpenCV FileStorage YAML);
- Azure Kinect: the factory calibration JSON (``calibration.json``, also embedded in every
  k4arecorder MKV), converted to the pixels of a depth mode and a colour resolution;
- ROS ``sensor_msgs/CameraInfo`` YAML (camera_calibration_parsers' format);
- OpenNI / PCL image-grabber intrinsics XML (``<rgb>`` and ``<depth>`` blocks).

Each reader raises :class:`~rangefuse.FileFormatError` naming the file and what is wrong; the
OpenCV calibration itself (chessboards, stereo) is in :mod:`rangefuse.capture.calibration`.
"""

from __future__ import annotations

import json
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Iterator, Tuple, Union

import numpy as np

from ..camera import Intrinsics
from ..errors import FileFormatError
from .calibration import KinectCalibration

PathLike = Union[str, "os.PathLike[str]"]

__all__ = [
    "AZURE_COLOR_MODES",
    "AZURE_DEPTH_MODES",
    "OpenNIIntrinsics",
    "read_azure_kinect_calibration",
    "read_kinect2_calibration",
    "read_openni_intrinsics",
    "read_ros_camera_info",
]


def cv2_error() -> type:
    import cv2

    return cv2.error


class _Storage:
    """An OpenCV FileStorage that reports every failure as a FileFormatError naming the file."""

    def __init__(self, path: Path) -> None:
        import cv2

        self.path = path
        if not path.is_file():
            raise FileFormatError(f"{path}: no such file")
        try:
            self.fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        except (cv2.error, SystemError) as exc:  # the parser's error surfaces as SystemError
            raise FileFormatError(f"{path}: not an OpenCV YAML/XML file ({exc})") from None
        if not self.fs.isOpened():
            raise FileFormatError(f"{path}: not an OpenCV YAML/XML file")

    def node(self, name: str) -> Any:
        node = self.fs.getNode(name)
        if node.empty():
            raise FileFormatError(f"{self.path}: no `{name}` entry")
        return node

    def values(self, name: str) -> np.ndarray:
        """The numbers of an ``!!opencv-matrix`` entry or of a ROS ``{rows, cols, data}`` map."""
        node = self.node(name)
        if node.isMap() and not node.getNode("dt").empty():  # !!opencv-matrix
            try:
                m = node.mat()
            except cv2_error() as exc:
                raise FileFormatError(f"{self.path}: `{name}` is malformed ({exc})") from None
            if m is None:
                raise FileFormatError(f"{self.path}: `{name}` is not a matrix")
            return np.asarray(m, dtype=np.float64).ravel()
        data = node.getNode("data") if node.isMap() else node
        if not data.isSeq() or not all(data.at(i).isReal() or data.at(i).isInt()
                                       for i in range(data.size())):  # fmt: skip
            raise FileFormatError(f"{self.path}: `{name}` is not a matrix of numbers")
        return np.array([data.at(i).real() for i in range(data.size())], dtype=np.float64)

    def matrix(self, name: str, shape: Tuple[int, int]) -> np.ndarray:
        """The entry ``name`` as a matrix of ``shape``."""
        m = self.values(name)
        if m.size != shape[0] * shape[1]:
            raise FileFormatError(f"{self.path}: `{name}` has {m.size} values, expected {shape}")
        return m.reshape(shape)

    def distortion(self, name: str) -> np.ndarray:
        """OpenCV distortion coefficients: 4, 5, 8, 12 or 14 numbers."""
        m = self.values(name)
        if m.size not in (0, 4, 5, 8, 12, 14):
            raise FileFormatError(f"{self.path}: `{name}` has {m.size} coefficients")
        return m

    def number(self, name: str) -> float:
        node = self.node(name)
        if not node.isReal() and not node.isInt():
            raise FileFormatError(f"{self.path}: `{name}` is not a number")
        return float(node.real())

    def close(self) -> None:
        self.fs.release()


def _intrinsics(path: Path, k: np.ndarray, size: Tuple[int, int], dist: Any) -> Intrinsics:
    """Intrinsics from a 3x3 camera matrix, raising a FileFormatError naming ``path``."""
    try:
        return Intrinsics(
            float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), int(size[0]),
            int(size[1]), tuple(float(d) for d in np.ravel(dist)),
        )  # fmt: skip
    except ValueError as exc:  # InvalidInputError: a non-positive focal length, ...
        raise FileFormatError(f"{path}: {exc}") from None


# --- Kinect v2 (iai_kinect2) ------------------------------------------------------------------

#: Image sizes of the Kinect v2's cameras (iai_kinect2 does not store them).
KINECT2_COLOR_SIZE = (1920, 1080)
KINECT2_IR_SIZE = (512, 424)


def read_kinect2_calibration(directory: PathLike) -> KinectCalibration:
    """Read a Kinect v2 calibration directory of iai_kinect2 (``kinect2_calibration``).

    Parameters
    ----------
    directory : str or PathLike
        Holds ``calib_color.yaml`` and ``calib_ir.yaml`` (``cameraMatrix``,
        ``distortionCoefficients``), ``calib_pose.yaml`` (``rotation``, ``translation`` in
        metres) and optionally ``calib_depth.yaml`` (``depthShift``, millimetres).

    Returns
    -------
    KinectCalibration
        ``depth``: the IR/ToF camera at 512 x 424, ``rgb``: the colour camera at 1920 x 1080,
        ``t_rgb_depth``: ``rotation``, ``translation`` (iai_kinect2 runs OpenCV's
        ``stereoCalibrate`` with the IR camera first, so they map IR-camera points into the
        colour camera's frame), ``device``: ``{"depth_shift_mm": ...}`` (the offset
        kinect2_bridge adds to every depth, 0 without ``calib_depth.yaml``).

    Raises
    ------
    FileFormatError
        A file is missing, not OpenCV YAML, or lacks an entry (named).
    """
    d = Path(directory)
    if not d.is_dir():
        raise FileFormatError(f"{d}: not a directory of iai_kinect2 calibration files")

    def camera(name: str, size: Tuple[int, int]) -> Intrinsics:
        fs = _Storage(d / name)
        try:
            k = fs.matrix("cameraMatrix", (3, 3))
            return _intrinsics(fs.path, k, size, fs.distortion("distortionCoefficients"))
        finally:
            fs.close()

    depth = camera("calib_ir.yaml", KINECT2_IR_SIZE)
    rgb = camera("calib_color.yaml", KINECT2_COLOR_SIZE)
    fs = _Storage(d / "calib_pose.yaml")
    try:
        t = np.eye(4)
        t[:3, :3] = fs.matrix("rotation", (3, 3))
        t[:3, 3] = fs.matrix("translation", (3, 1)).ravel()
    finally:
        fs.close()
    shift = 0.0
    if (d / "calib_depth.yaml").exists():
        fs = _Storage(d / "calib_depth.yaml")
        try:
            shift = fs.number("depthShift")
        finally:
            fs.close()
    try:
        return KinectCalibration(depth, rgb, t, {"depth_shift_mm": shift})
    except ValueError as exc:
        raise FileFormatError(f"{d / 'calib_pose.yaml'}: {exc}") from None


# --- Azure Kinect ------------------------------------------------------------------------------

# (binned calibration resolution, crop offset, output size) per mode, in pixels: the Azure Kinect
# SDK's table (transformation_get_mode_specific_*_camera_calibration). The raw calibration is
# normalised by the sensor size with (0, 0) at the top-left pixel's corner; OpenCV's convention
# puts (0, 0) at that pixel's centre, hence the -0.5.
AZURE_DEPTH_MODES: Dict[str, Tuple[Tuple[int, int], Tuple[int, int], Tuple[int, int]]] = {
    "NFOV_2X2BINNED": ((512, 512), (96, 90), (320, 288)),
    "NFOV_UNBINNED": ((1024, 1024), (192, 180), (640, 576)),
    "WFOV_2X2BINNED": ((512, 512), (0, 0), (512, 512)),
    "WFOV_UNBINNED": ((1024, 1024), (0, 0), (1024, 1024)),
    "PASSIVE_IR": ((1024, 1024), (0, 0), (1024, 1024)),
}
AZURE_COLOR_MODES: Dict[str, Tuple[Tuple[int, int], Tuple[int, int], Tuple[int, int]]] = {
    "720P": ((1280, 960), (0, 120), (1280, 720)),
    "1080P": ((1920, 1440), (0, 180), (1920, 1080)),
    "1440P": ((2560, 1920), (0, 240), (2560, 1440)),
    "1536P": ((2048, 1536), (0, 0), (2048, 1536)),
    "2160P": ((3840, 2880), (0, 360), (3840, 2160)),
    "3072P": ((4096, 3072), (0, 0), (4096, 3072)),
}


def _azure_cameras(path: Path, doc: Any) -> Iterator[Dict[str, Any]]:
    try:
        cams = doc["CalibrationInformation"]["Cameras"]
        if not isinstance(cams, list):
            raise TypeError("`Cameras` is not a list")
        yield from cams
    except (KeyError, TypeError) as exc:
        raise FileFormatError(
            f"{path}: not an Azure Kinect calibration (no CalibrationInformation.Cameras: {exc})"
        ) from None


def _azure_camera(
    path: Path, cam: Dict[str, Any], mode: Tuple[Tuple[int, int], Tuple[int, int], Tuple[int, int]]
) -> Intrinsics:
    try:
        p = [float(v) for v in cam["Intrinsics"]["ModelParameters"]]
        model = cam["Intrinsics"]["ModelType"]
    except (KeyError, TypeError, ValueError) as exc:
        raise FileFormatError(f"{path}: a camera has no readable Intrinsics ({exc!r})") from None
    if model != "CALIBRATION_LensDistortionModelBrownConrady" or len(p) < 14:
        raise FileFormatError(f"{path}: unsupported lens model {model!r} ({len(p)} parameters)")
    (bw, bh), (ox, oy), size = mode
    # Parameters: cx cy fx fy (normalised), k1..k6, codx cody (0 for this model), p2 p1.
    cx, cy, fx, fy, k1, k2, k3, k4, k5, k6, _, _, p2, p1 = p[:14]
    k = np.array([[fx * bw, 0, cx * bw - ox - 0.5], [0, fy * bh, cy * bh - oy - 0.5], [0, 0, 1]])
    return _intrinsics(path, k, size, (k1, k2, p1, p2, k3, k4, k5, k6))


def read_azure_kinect_calibration(
    path: PathLike, *, depth_mode: str = "NFOV_UNBINNED", color_resolution: str = "720P"
) -> KinectCalibration:
    """Read an Azure Kinect factory calibration (``calibration.json``) for one camera mode.

    Parameters
    ----------
    path : str or PathLike
        The JSON (``CalibrationInformation.Cameras``: the depth camera ``..._CameraLocationD0``
        and the colour camera ``..._CameraLocationPV0``, Brown-Conrady lens model).
    depth_mode : str
        One of :data:`AZURE_DEPTH_MODES` (the recording's ``K4A_DEPTH_MODE``).
    color_resolution : str
        One of :data:`AZURE_COLOR_MODES` (the recording's ``K4A_COLOR_MODE`` resolution).

    Returns
    -------
    KinectCalibration
        ``depth`` and ``rgb`` in the pixels of the chosen modes (OpenCV's convention, pixel
        centres at integer coordinates; the distortion is OpenCV's rational model ``k1 k2 p1
        p2 k3 k4 k5 k6``), ``t_rgb_depth`` the colour camera's ``Rt`` (metres), ``device``
        the modes and the depth camera's ``MetricRadius``.

    Raises
    ------
    FileFormatError
        Not JSON, not an Azure Kinect calibration, or a camera missing (named).
    ValueError
        An unknown mode name.
    """
    p = Path(path)
    if depth_mode not in AZURE_DEPTH_MODES:
        raise ValueError(f"`depth_mode` must be one of {', '.join(AZURE_DEPTH_MODES)}")
    if color_resolution not in AZURE_COLOR_MODES:
        raise ValueError(f"`color_resolution` must be one of {', '.join(AZURE_COLOR_MODES)}")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise FileFormatError(f"{p}: cannot be read ({exc.strerror})") from None
    except ValueError as exc:
        raise FileFormatError(f"{p}: not valid JSON ({exc})") from None
    cams = {str(c.get("Location", "")).rsplit("_", 1)[-1]: c for c in _azure_cameras(p, doc)}
    for loc in ("CameraLocationD0", "CameraLocationPV0"):
        if loc not in cams:
            raise FileFormatError(f"{p}: no camera with Location CALIBRATION_{loc}")
    d, c = cams["CameraLocationD0"], cams["CameraLocationPV0"]
    if (d.get("SensorWidth"), d.get("SensorHeight")) != (1024, 1024):
        raise FileFormatError(f"{p}: the depth sensor is not 1024 x 1024")
    if c.get("SensorWidth", 0) * 3 != c.get("SensorHeight", 0) * 4:
        raise FileFormatError(f"{p}: the colour sensor is not 4:3 (legacy 16:9 calibrations)")
    depth = _azure_camera(p, d, AZURE_DEPTH_MODES[depth_mode])
    rgb = _azure_camera(p, c, AZURE_COLOR_MODES[color_resolution])
    try:
        t = np.eye(4)
        t[:3, :3] = np.asarray(c["Rt"]["Rotation"], dtype=np.float64).reshape(3, 3)
        t[:3, 3] = np.asarray(c["Rt"]["Translation"], dtype=np.float64).reshape(3)
        device = {"depth_mode": depth_mode, "color_resolution": color_resolution,
                  "metric_radius": float(d.get("MetricRadius", 0.0))}  # fmt: skip
        return KinectCalibration(depth, rgb, t, device)
    except (KeyError, TypeError, ValueError) as exc:
        raise FileFormatError(
            f"{p}: the colour camera's Rt is not a rigid transform ({exc})"
        ) from None


# --- ROS camera_info ------------------------------------------------------------------------------


def read_ros_camera_info(path: PathLike) -> Intrinsics:
    """Read a ROS ``camera_info`` YAML (camera_calibration_parsers: ``image_width``,
    ``image_height``, ``camera_matrix``, ``distortion_model``, ``distortion_coefficients``).

    Returns
    -------
    Intrinsics
        From ``camera_matrix`` (the raw, distorted image's K, not ``projection_matrix``), with
        ``distortion_coefficients`` as OpenCV's (``plumb_bob``: k1 k2 p1 p2 k3;
        ``rational_polynomial``: 8 coefficients).

    Raises
    ------
    FileFormatError
        Not YAML, an entry missing or malformed, or a ``distortion_model`` other than
        ``plumb_bob`` / ``rational_polynomial`` (``equidistant`` is a fisheye model that
        :class:`Intrinsics` does not carry).
    """
    fs = _Storage(Path(path))
    try:
        size = (int(fs.number("image_width")), int(fs.number("image_height")))
        k = fs.matrix("camera_matrix", (3, 3))
        model = fs.fs.getNode("distortion_model").string() or "plumb_bob"
        if model not in ("plumb_bob", "rational_polynomial"):
            raise FileFormatError(f"{fs.path}: unsupported distortion_model {model!r}")
        has_dist = not fs.fs.getNode("distortion_coefficients").empty()
        dist = fs.distortion("distortion_coefficients") if has_dist else ()
        return _intrinsics(fs.path, k, size, dist)
    finally:
        fs.close()


# --- OpenNI / PCL image grabber XML -------------------------------------------------------------


@dataclass(frozen=True)
class OpenNIIntrinsics:
    """The two cameras of an OpenNI intrinsics XML.

    Attributes
    ----------
    rgb, depth : Intrinsics
        No distortion (the format has none).
    depth_scale_m : float
        ``z_multiplication_factor``: metres per depth-image unit (0.001 for millimetres).
    """

    rgb: Intrinsics
    depth: Intrinsics
    depth_scale_m: float


def read_openni_intrinsics(path: PathLike, *, width: int, height: int) -> OpenNIIntrinsics:
    """Read the intrinsics XML of PCL's OpenNI / image grabbers (``<rgb>`` and ``<depth>``
    blocks of ``focal_length_x/y``, ``principal_point_x/y``; ``z_multiplication_factor``).

    Parameters
    ----------
    path : str or PathLike
        The XML. It has two top-level elements, which XML parsers (and OpenCV's FileStorage)
        refuse as it stands; they are read inside a wrapping root.
    width, height : int
        The image size in pixels, which the file does not give (640 x 480 for the VGA streams).

    Returns
    -------
    OpenNIIntrinsics

    Raises
    ------
    FileFormatError
        Not XML, or a block or value missing or not a number (named).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise FileFormatError(f"{p}: cannot be read ({exc.strerror})") from None
    if text.lstrip().startswith("<?xml"):
        text = text[text.index("?>") + 2 :]
    try:
        root = ET.fromstring(f"<openni>{text}</openni>")
    except ET.ParseError as exc:
        raise FileFormatError(f"{p}: not an OpenNI intrinsics XML ({exc})") from None

    def value(block: str, name: str) -> float:
        el = root.find(f"{block}/{name}")
        if el is None or el.text is None:
            raise FileFormatError(f"{p}: no <{block}><{name}>")
        try:
            return float(el.text)
        except ValueError:
            raise FileFormatError(f"{p}: <{block}><{name}> is not a number: {el.text!r}") from None

    def camera(block: str) -> Intrinsics:
        k = np.array([[value(block, "focal_length_x"), 0, value(block, "principal_point_x")],
                      [0, value(block, "focal_length_y"), value(block, "principal_point_y")],
                      [0, 0, 1]])  # fmt: skip
        return _intrinsics(p, k, (width, height), ())

    scale = value("depth", "z_multiplication_factor")
    if not (np.isfinite(scale) and scale > 0):
        raise FileFormatError(f"{p}: z_multiplication_factor must be > 0, got {scale}")
    return OpenNIIntrinsics(camera("rgb"), camera("depth"), scale)
