"""The terrain paper's fusion pipeline: a Kinect cloud and a laser scan -> one accurate surface.

Sections 2.3 and 3 of the terrain paper (Singh et al., "Range Data Fusion for Accurate Surface
Generation from Heterogeneous Range Scanners"), one module per stage:

1. :mod:`~rangefuse.fusion.inputs`: the Kinect cloud (or depth image) and the laser cloud, each
   in its own frame, in metres (``units`` converts);
2. :mod:`rangefuse.ground` and :mod:`~rangefuse.fusion.kinect_frame`: the ground plane (RANSAC,
   refined by least squares) of the Kinect cloud, its points in the ground frame, on the ground
   grid and in a k-d tree, once; :mod:`~rangefuse.fusion.regions`: *fine* where the elevation
   above the plane exceeds 4 cm (the paper's threshold), grown into regions with a buffer band
   on the ground, or an external mask over the Kinect depth image;
3. :mod:`~rangefuse.fusion.global_registration`: the hypotheses to start from (the paper's
   common frame: the PCA principal frames of both clouds);
4. :mod:`~rangefuse.fusion.alignment`: ICP in that frame, coarse to fine;
   :mod:`~rangefuse.fusion.window`: the window refinement (the laser's grid surface through
   the Kinect's 9x9 correlation window); :mod:`~rangefuse.fusion.trust`: the trust check;
5. :mod:`~rangefuse.fusion.merge`: Kinect points outside the fine regions, laser points inside
   (where the laser saw); the seam lies on the ground inside the buffer band, where both
   sensors agree; the surface: 2.5D Delaunay of the fused points in the ground frame;
6. :mod:`~rangefuse.fusion.result`, :mod:`~rangefuse.fusion.output`,
   :mod:`~rangefuse.fusion.figures`: what a run produced and the files it writes;
   :mod:`~rangefuse.fusion.accuracy`: errors against a known surface.

:func:`fuse` (:mod:`~rangefuse.fusion.pipeline`) runs them; :class:`FusionConfig` holds every
setting; :class:`FusionResult` holds the outputs and writes them (:meth:`FusionResult.write`).
"""

from ..ground import FineConfig as FineConfig
from ..ground import GroundConfig as GroundConfig
from ..ground import GroundGrid as GroundGrid
from ..ground import GroundPlane as GroundPlane
from ..ground import fit_ground_plane as fit_ground_plane
from .accuracy import surface_errors, surface_heights
from .alignment import Alignment, align_clouds
from .config import (
    AlignConfig,
    FusionConfig,
    InputConfig,
    MergeConfig,
    OutputConfig,
    SurfaceConfig,
)
from .global_registration import Hypothesis, hypotheses
from .inputs import DepthInput, SensorData, as_sensor_data
from .kinect_frame import KinectFrame, kinect_frame
from .merge import KINECT, LASER
from .pipeline import STAGES, fuse
from .regions import FineRegion, FineRegions, find_fine_regions
from .result import FusionResult, FusionWarning
from .trust import TrustVerdict
from .window import WindowRefinement, window_refine

# GroundGrid, GroundPlane, fit_ground_plane, GroundConfig and FineConfig are importable from here
# too; they belong to rangefuse.ground (documented there).
__all__ = [
    "KINECT",
    "LASER",
    "STAGES",
    "AlignConfig",
    "Alignment",
    "DepthInput",
    "FineRegion",
    "FineRegions",
    "FusionConfig",
    "FusionResult",
    "FusionWarning",
    "Hypothesis",
    "InputConfig",
    "KinectFrame",
    "MergeConfig",
    "OutputConfig",
    "SensorData",
    "SurfaceConfig",
    "TrustVerdict",
    "WindowRefinement",
    "align_clouds",
    "as_sensor_data",
    "find_fine_regions",
    "fuse",
    "hypotheses",
    "kinect_frame",
    "surface_errors",
    "surface_heights",
    "window_refine",
]
