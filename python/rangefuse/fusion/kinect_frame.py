"""The Kinect in the ground frame: its points, their ground cells and their k-d tree, once.

Every later stage looks the Kinect's points up on the ground grid (fine regions, the
alignment's one-sided cells, trust, merge) or searches them for the laser's nearest points
(the alignment's fitness, trust): :func:`kinect_frame` computes each of these once, into a
frozen :class:`KinectFrame` that the stages share.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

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
    """

    data: SensorData
    ground: GroundPlane
    points_ground: np.ndarray
    grid: GroundGrid
    cells: np.ndarray
    occupied: np.ndarray
    tree: Any

    @property
    def points(self) -> np.ndarray:
        """The points in the Kinect frame, ``(N, 3)`` float64 metres."""
        return self.data.points

    @property
    def t_ground_kinect(self) -> np.ndarray:
        """Kinect points into the ground frame, ``(4, 4)`` float64."""
        return self.ground.t_ground_kinect


def kinect_frame(
    kinect: SensorData, ground: GroundPlane, cfg: FineConfig, num_threads: Optional[int] = None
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

    Returns
    -------
    KinectFrame
    """
    from ..neighbors import KdTree

    pg = apply_transform(ground.t_ground_kinect, kinect.points)
    grid = GroundGrid.covering(pg[:, :2], cfg.cell_m, cfg.buffer_m + 2 * cfg.cell_m)
    cells = grid.index(pg, num_threads=num_threads)
    occupied = grid.count(cells) > 0
    return KinectFrame(kinect, ground, pg, grid, cells, occupied, KdTree(kinect.points))


__all__ = ["KinectFrame", "kinect_frame"]
