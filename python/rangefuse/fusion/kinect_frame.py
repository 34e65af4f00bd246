"""The Kinect in the ground frame: its points, their ground cells and their k-d tree, once.

Every later stage looks the Kinect's points up on the ground grid (fine regions, the
alignment's one-sided cells, trust, merge) or searches them for the laser's nearest points
(the alignment's fitness, trust): :func:`kinect_frame` computes each of these once, into a
frozen :class:`KinectFrame` that the stages share, with each point's distance from the sensor
(:func:`view_geometry`), which its noise depends on.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Tuple

import numpy as np

from ..geometry import apply_transform
from ..ground import FineConfig, GroundGrid, GroundPlane
from .inputs import SensorData


@dataclass(frozen=True)
class KinectFrame:
    """The Kinect's points in the ground frame, on the ground grid, in a k-d tree.

    Attributes
    ----------
    data : SensorData
        The Kinect input (points in its own frame, metres; pixels, camera).
    ground : GroundPlane
        Its ground plane; ``ground.t_ground_kinect`` maps its points into the ground frame.
    points_ground : (N, 3) float64, metres
        The points in the ground frame (z = elevation above the plane).
    grid : GroundGrid
        The ground grid over them (``fine.cell_m`` cells, padded by the buffer band and two
        cells): the fine regions, the laser's footprint and the seam are drawn on it.
    cells : (N,) int64
        Each point's flat cell on ``grid`` (all inside it).
    occupied : (rows, cols) bool
        The cells holding Kinect points.
    tree : KdTree
        The points (Kinect frame) in a k-d tree, for the laser's nearest Kinect points.
    depth_m, range_m : (N,) float64, metres
        Each point's depth along the sensor's optical axis and its distance from the sensor
        along its view ray (:func:`view_geometry`); NaN where the sensor's position is unknown.
    """

    data: SensorData
    ground: GroundPlane
    points_ground: np.ndarray
    grid: GroundGrid
    cells: np.ndarray
    occupied: np.ndarray
    tree: Any
    depth_m: Optional[np.ndarray] = None
    range_m: Optional[np.ndarray] = None

    @property
    def points(self) -> np.ndarray:
        """The points in the Kinect frame, ``(N, 3)`` float64 metres."""
        return self.data.points

    @property
    def t_ground_kinect(self) -> np.ndarray:
        """Kinect points into the ground frame, ``(4, 4)`` float64."""
        return self.ground.t_ground_kinect


#: The cloud's own origin is taken for the sensor only when it lies this far off the ground
#: plane: a Kinect reads nothing nearer than 0.4 m, so a sensor that saw this ground is well
#: above it, while a levelled world frame has its origin on the ground.
SENSOR_MIN_HEIGHT_M = 0.1


def view_geometry(
    points: np.ndarray,
    ground: GroundPlane,
    origin: Optional[np.ndarray] = None,
) -> Tuple[np.ndarray, np.ndarray]:
    """Each point's depth along the sensor's optical axis and range along its view ray.

    A Kinect's disparity error moves a point along the ray from the sensor, by an amount that
    grows with the depth (Khoshelham and Elberink 2012); neither is the cloud's z unless the
    cloud is in the camera's own frame (in a z-up world frame z is the height). The sensor is

    - ``origin``, where stated (any frame): the optical axis is taken as the mean view ray, the
      direction from the sensor to the points' centroid (the axis of a pinhole camera whose
      image the points fill);
    - the frame's origin, when it lies at least :data:`SENSOR_MIN_HEIGHT_M` off the ground
      plane: a cloud in its camera's frame (a depth image's points always are, the camera at
      least 0.4 m from what it saw), with depth = z, the optical axis;
    - unknown otherwise (a levelled cloud with its origin on the ground): NaN.

    Parameters
    ----------
    points : (N, 3) float64, metres
        The Kinect's points in its input frame.
    ground : GroundPlane
        Their ground plane (``t_ground_kinect``).
    origin : (3,) float64, metres, optional
        The sensor's position in the points' frame.

    Returns
    -------
    depth_m, range_m : (N,) float64, metres
    """
    p = np.asarray(points, dtype=np.float64)
    if origin is not None:
        o = np.asarray(origin, dtype=np.float64).reshape(3)
        d = p - o
        rng = np.sqrt(np.einsum("ij,ij->i", d, d))
        axis = d.mean(axis=0)
        axis /= max(float(np.linalg.norm(axis)), 1e-300)
        return d @ axis, rng
    height = abs(float(ground.t_ground_kinect[2, 3]))  # the frame origin's distance to the plane
    if height >= SENSOR_MIN_HEIGHT_M:
        return p[:, 2].copy(), np.sqrt(np.einsum("ij,ij->i", p, p))
    nan = np.full(len(p), np.nan)
    return nan, nan.copy()


def kinect_sigma(
    frame: KinectFrame, k_per_m: float, rows: Optional[np.ndarray] = None
) -> np.ndarray:
    """The standard uncertainty of Kinect points along their view rays, metres.

    The axial model sigma_z = k z^2 (z the depth along the optical axis; Khoshelham and
    Elberink 2012) moves a point along its ray by sigma_z / cos(theta) = k z r (r the range,
    cos(theta) = z / r). NaN where the sensor's position is unknown (:func:`view_geometry`).
    ``rows`` selects points (default all).
    """
    z = frame.depth_m if frame.depth_m is not None else frame.points[:, 2]
    r = frame.range_m if frame.range_m is not None else np.abs(frame.points[:, 2])
    if rows is not None:
        z, r = z[rows], r[rows]
    return k_per_m * np.abs(z) * r


def kinect_frame(
    kinect: SensorData,
    ground: GroundPlane,
    cfg: FineConfig,
    num_threads: Optional[int] = None,
    *,
    origin: Optional[np.ndarray] = None,
) -> KinectFrame:
    """The Kinect's points mapped into the ground frame, indexed on the ground grid and put in a
    k-d tree, once.

    Parameters
    ----------
    kinect : SensorData
    ground : GroundPlane
        Its ground plane (:func:`rangefuse.ground.fit_ground_plane`).
    cfg : FineConfig
        The grid's cell (``cell_m``) and the buffer band its padding makes room for.
    num_threads : int, optional
        Threads of the core's kernels.
    origin : (3,) float64, metres, optional
        The sensor's position in the Kinect's input frame, where stated (:func:`view_geometry`).

    Returns
    -------
    KinectFrame
    """
    from ..neighbors import KdTree

    pg = apply_transform(ground.t_ground_kinect, kinect.points)
    grid = GroundGrid.covering(pg[:, :2], cfg.cell_m, cfg.buffer_m + 2 * cfg.cell_m)
    cells = grid.index(pg, num_threads=num_threads)
    occupied = grid.count(cells) > 0
    depth, rng = view_geometry(kinect.points, ground, origin)
    tree = KdTree(kinect.points)
    return KinectFrame(kinect, ground, pg, grid, cells, occupied, tree, depth, rng)


__all__ = [
    "SENSOR_MIN_HEIGHT_M",
    "KinectFrame",
    "kinect_frame",
    "kinect_sigma",
    "view_geometry",
]
