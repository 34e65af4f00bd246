"""rangefuse: fuse range-sensor data into one accurate surface, and measure each sensor.

Arrays in and out are numpy: point sets are ``(N, 3)`` float64 (float32 accepted), transforms
are ``(4, 4)`` float64 named for the frames they map between (``t_target_source`` maps points
given in the source frame into the target frame).
"""

from __future__ import annotations

from ._core import __version__
from .errors import (
    DegenerateInputError,
    EndOfStream,
    FileFormatError,
    InvalidInputError,
    InvalidTypeError,
    MissingDependencyError,
    RangefuseError,
    RegistrationError,
    SensorError,
)
from .geometry import (
    Mesh,
    MeshDistance,
    PrincipalFrame,
    delaunay_2_5d,
    mesh_distance,
    pca_align,
    principal_frame,
    remove_statistical_outliers,
    transform_points,
    voxel_downsample,
)
from .camera import Intrinsics
from .depth import depth_to_points, project_points
from .neighbors import KdTree, RadiusNeighbors
from .registration import IcpResult, estimate_normals, icp, local_covariances
from .global_registration import RegistrationResult, fpfh, register

__all__ = [
    "__version__",
    "DegenerateInputError",
    "FileFormatError",
    "InvalidInputError",
    "InvalidTypeError",
    "RangefuseError",
    "RegistrationError",
    "MissingDependencyError",
    "SensorError",
    "EndOfStream",
    "Intrinsics",
    "depth_to_points",
    "project_points",
    "simulate",
    "KdTree",
    "RadiusNeighbors",
    "IcpResult",
    "estimate_normals",
    "icp",
    "local_covariances",
    "RegistrationResult",
    "fpfh",
    "register",
    "Mesh",
    "MeshDistance",
    "PrincipalFrame",
    "delaunay_2_5d",
    "mesh_distance",
    "pca_align",
    "principal_frame",
    "remove_statistical_outliers",
    "transform_points",
    "voxel_downsample",
    "fuse",
    "FusionConfig",
    "FusionResult",
    "config",
    "io",
    "report",
]

from . import simulate  # noqa: E402  (imports the names above)
from . import config, io, report  # noqa: E402
from .fusion import FusionConfig, FusionResult, fuse  # noqa: E402

# Co-registration and evaluation (the co-registration paper): `coregistration`, `evaluation`.
from .coregistration import CoregConfig, CoregResult, coregister  # noqa: E402
from .evaluation import EvaluationResult, evaluate  # noqa: E402
from .ptx import ReferenceScan, list_scans, read_e57, read_ptx, read_reference, write_ptx  # noqa: E402

__all__ += ["CoregConfig", "CoregResult", "coregister", "EvaluationResult", "evaluate",
            "ReferenceScan", "list_scans", "read_e57", "read_ptx", "read_reference",
            "write_ptx"]  # fmt: skip

# RGB-D segmentation (section 2.2 of the terrain paper).
from .segmentation import Segmentation, SegmentationConfig, segment  # noqa: E402

__all__ += ["Segmentation", "SegmentationConfig", "segment"]

# Surveys of many pairs on Dask, stitched by tiles (`rangefuse.surveys`).
from .surveys import SurveyConfig, SurveyResult, survey  # noqa: E402

__all__ += ["SurveyConfig", "SurveyResult", "survey"]
