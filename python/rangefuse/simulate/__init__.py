"""Simulated scenes with ground truth, and the sensor models that sample them.

One simulator for every pipeline (fusion, segmentation, co-registration, capture):

- :func:`terrain_scene` builds a :class:`TerrainScene` (a sandy ground with boxes, an aluminium
  log or a plywood board with sticks, as in the terrain paper's experiments), world frame in
  metres, z up, ground at z = 0, with its true height, labels, fine regions and surface mesh.
- :class:`KinectV1` samples it as a Kinect v1 (raw 11-bit disparity, depth, registered RGB
  under non-uniform lighting): :class:`KinectFrame`.
- :class:`LaserLineScanner` samples it as a camera-plus-laser-line scanner on a moving stage:
  :class:`LaserScan`.
- :func:`kinect_laser_pair` gives both with the true ``t_kinect_laser``.
- :class:`TerrestrialScanner` (a TLS grid: :class:`ScanGrid`) and :class:`ToFCamera` (a
  CamCube-like time-of-flight camera: :class:`ToFFrame`) sample any :class:`RayScene`.
- :class:`SimulatedKinect`, :class:`SimulatedToF` and :class:`SimulatedLaserScanner` put the
  models behind the :class:`rangefuse.capture.Sensor` protocol (successive noisy frames of a
  still scene).
- :func:`pack_depth_11bit` and :func:`rgb_to_bayer` give the Kinect's wire formats, for
  simulated devices.

A new kind of scene (e.g. an indoor room) only needs the three methods of :class:`RayScene`
(``cast_rays``, ``occluded``, ``albedo``) for the Kinect, TLS and ToF models to sample it.
"""

from __future__ import annotations

from ._geometry import look_down_pose
from ._texture import sand_texture
from .kinect import (
    KINECT_RAW_INVALID,
    KinectFrame,
    KinectV1,
    kinect_depth_to_disparity,
    kinect_disparity_to_depth,
    pack_depth_11bit,
    rgb_to_bayer,
    unpack_depth_11bit,
)
from .laser import (
    PAPER_R_KINECT_LASER,
    PAPER_T_KINECT_LASER_MM,
    LaserLineScanner,
    LaserScan,
    kinect_boxes_to_regions,
    paper_t_kinect_laser,
)
from .pair import SimulatedPair, kinect_laser_pair
from .scene import (
    FINE_THRESHOLD_M,
    SCENE_KINDS,
    RayScene,
    SceneObject,
    TerrainScene,
    terrain_scene,
)
from .sensors import LaserProfile, SimulatedKinect, SimulatedLaserScanner
from .tls import ScanGrid, TerrestrialScanner
from .tof import SimulatedToF, ToFCamera, ToFFrame
from .stripe import (  # laser-stripe camera images with exact truth
    StripeImage,
    StripeRig,
    demo_heights,
    heightfield_surface,
    plane_surface,
    render_chessboard,
)
from .room import (  # the co-registration paper's indoor scene
    CoregSimulation,
    RoomScene,
    coreg_simulation,
    room_scene,
    write_coreg_inputs,
)

__all__ = [
    "CoregSimulation",
    "RoomScene",
    "coreg_simulation",
    "room_scene",
    "write_coreg_inputs",
    "StripeImage",
    "StripeRig",
    "demo_heights",
    "heightfield_surface",
    "plane_surface",
    "render_chessboard",
    "FINE_THRESHOLD_M",
    "KINECT_RAW_INVALID",
    "PAPER_R_KINECT_LASER",
    "PAPER_T_KINECT_LASER_MM",
    "SCENE_KINDS",
    "KinectFrame",
    "KinectV1",
    "LaserLineScanner",
    "LaserProfile",
    "LaserScan",
    "RayScene",
    "ScanGrid",
    "SceneObject",
    "SimulatedKinect",
    "SimulatedLaserScanner",
    "SimulatedPair",
    "SimulatedToF",
    "TerrainScene",
    "TerrestrialScanner",
    "ToFCamera",
    "ToFFrame",
    "kinect_boxes_to_regions",
    "kinect_depth_to_disparity",
    "kinect_disparity_to_depth",
    "kinect_laser_pair",
    "look_down_pose",
    "pack_depth_11bit",
    "paper_t_kinect_laser",
    "rgb_to_bayer",
    "sand_texture",
    "terrain_scene",
    "unpack_depth_11bit",
]
