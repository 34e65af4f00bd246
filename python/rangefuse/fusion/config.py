"""The fusion's settings: one frozen dataclass per stage, :class:`FusionConfig` over them all.

The ground and fine-region settings (:class:`GroundConfig`, :class:`FineConfig`) live with the
ground (:mod:`rangefuse.ground`, shared with the segmentation) and are re-exported here.
``rangefuse dump-config fuse`` writes :class:`FusionConfig`'s defaults (it is registered as the
``fuse`` command's config).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from .. import config as _config
from ..config import setting
from ..ground import FineConfig, GroundConfig


@dataclass(frozen=True)
class InputConfig:
    """Units of the two inputs."""

    kinect_units: str = setting(
        "m", "Units of the Kinect cloud's coordinates.", choices=("m", "cm", "mm", "um", "ft")
    )
    laser_units: str = setting(
        "m", "Units of the laser cloud's coordinates.", choices=("m", "cm", "mm", "um", "ft")
    )
    max_scale_ratio: float = setting(
        30.0,
        "The clouds' sizes (RMS distance from their centroids) may differ by at most this factor;\n"
        "beyond it the inputs are refused (a ratio near 1000 means one is in mm, the other in m).",
        minimum=1.0,
    )


@dataclass(frozen=True)
class AlignConfig:
    """The common frame and the ICP alignment of the laser cloud onto the Kinect cloud."""

    initial: str = setting(
        "global",
        "global: every start of the global registration (elevation images of the levelled\n"
        "clouds, FPFH + RANSAC for a laser without ground, the PCA frame), each refined by ICP\n"
        "and scored by the trust measure. pca: the paper's common frame only (principal axes of\n"
        "each cloud). identity: the clouds are already roughly aligned. given: init.",
        choices=("global", "pca", "identity", "given"),
    )
    init: Optional[list] = setting(
        None, 'With initial = "given": t_kinect_laser as 4 rows of 4 numbers (metres).'
    )
    method: str = setting(
        "point_to_plane", "ICP error metric.", choices=("point_to_plane", "point_to_point")
    )
    voxel_sizes_m: list = setting(
        [0.02, 0.008],
        "Coarse-to-fine voxel sizes of the first ICP pass, metres; the refinement rounds then\n"
        "run at `refine_voxel_sizes_m` (a first pass down to 3 mm cost 1.2 s and changed\n"
        "nothing the refinement does not redo: seeds 0-4 measured 0.040 deg / 0.40 mm at worst\n"
        "without it, 0.043 deg / 0.45 mm with it).",
    )
    max_correspondence_distance_m: float = setting(
        0.01, "Pairs farther apart are ignored at the finest level, metres; coarser levels\n"
        "scale it by their voxel size over the finest one (0.067 m at 2 cm voxels).",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    max_iterations: int = setting(50, "ICP iterations per level.", minimum=1)
    direction: str = setting(
        "kinect_to_laser",
        "kinect_to_laser: the Kinect points are moved onto the laser surface (whose sharp edges\n"
        "and normals make the better target: measured 0.1-0.2 mm against 0.7-1.8 mm the other\n"
        "way on simulated scenes). laser_to_kinect: the reverse.",
        choices=("kinect_to_laser", "laser_to_kinect"),
    )
    refine_rounds: int = setting(
        1, "Refinement rounds after the coarse-to-fine ICP, each on the points away from what\n"
        "only one sensor saw (occlusion shadows, the edges of the laser's footprint); a second\n"
        "round cost ~0.5 s on 1M laser points and did not help (simulated seeds 0-9: seed 5\n"
        "0.133 deg / 0.60 mm with two, 0.127 / 0.52 with one; seed 6 0.52 mm, 0.49 mm).", minimum=0,
    )  # fmt: skip
    refine_hole_margin_m: float = setting(
        0.03, "Points closer than this (on the ground) to a cell that only one sensor saw are\n"
        "left out of the refinement, metres: pairs there pull the alignment sideways.",
        minimum=0.0,
    )  # fmt: skip
    refine_voxel_sizes_m: list = setting(
        [0.003],
        "Voxel pyramid of each refinement round, metres (levels at the finest voxel of\n"
        "`voxel_sizes_m` reuse its averaged clouds and normals).",
    )
    refine_max_correspondence_distance_m: float = setting(
        0.006, "Pair distance at the finest refinement level, metres.",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    window_refine: str = setting(
        "auto",
        "Refine against the laser's surface seen through the Kinect's correlation window\n"
        "(see fusion.window_refine), in place of the ICP refinement rounds. auto: when the\n"
        "Kinect came as a depth image (no distortion) and the laser scan as a grid of profiles\n"
        "x angles spaced under `window_max_spacing_px` Kinect pixels; on: whatever the spacing;\n"
        "off: never (ICP refinement rounds only).",
        choices=("auto", "on", "off"),
    )
    kinect_window_px: int = setting(
        9, "Side of the box over which the Kinect averages disparity, pixels (odd; 1 = none):\n"
        "its 9x9 correlation window (ROS kinect_calibration/technical).", minimum=1,
    )  # fmt: skip
    window_iterations: int = setting(8, "Window refinement steps at most.", minimum=1)
    window_max_edge_m: float = setting(
        0.04, "Laser grid neighbours farther apart than this are not joined into the surface\n"
        "(the gaps the scanner did not see stay open), metres. Once a step's samples move to its\n"
        "edge, a ground sample behind a wall lies a laser shadow away from its next neighbour\n"
        "(h tan a: 2 cm for a 5 cm box at 22 deg), and that ground must stay joined. Simulated\n"
        "seeds 0-39 at a 2 mm stage step within 0.05 deg / 0.5 mm: 35 with 2 cm, 38 with 3 cm,\n"
        "39 with 4 cm.",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    window_max_spacing_px: float = setting(
        3.0, "auto refines only when the laser grid's coarser spacing is under this many Kinect\n"
        "pixels (at the median depth). Measured on simulated scenes against ICP alone, within\n"
        "0.05 deg / 0.5 mm: a 0.55 mm stage step (1.0 px) 20 of 20 seeds (ICP 9), 2 mm (1.2 px)\n"
        "39 of 40 (ICP 31), 4 mm (2.4 px) 4 of 5 (ICP 3); 8 mm (4.7 px) 0 of 5 at 1.1-2.5 mm\n"
        "(ICP 1, 0.2-2.6 mm).", minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    robust: str = setting(
        "none", "Robust kernel of the ICP residuals.", choices=("none", "huber", "tukey")
    )
    min_fitness: float = setting(
        0.5, "Trust: at least this share of laser points must have a Kinect point nearby.",
        minimum=0.0, maximum=1.0,
    )  # fmt: skip
    min_fine_fitness: float = setting(
        0.5, "Trust: the same share among the laser's fine (raised) points: the objects match.",
        minimum=0.0, maximum=1.0,
    )  # fmt: skip
    min_overlap: float = setting(
        0.3, "Trust: share of the laser's ground footprint that the Kinect also covers.",
        minimum=0.0, maximum=1.0,
    )  # fmt: skip
    max_rmse_m: float = setting(
        0.01, "Trust: largest acceptable alignment RMS error, metres.",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    on_untrusted: str = setting(
        "raise", "raise: an untrusted alignment raises RegistrationError. warn: fuse anyway,\n"
        "with a FusionWarning and trust.trusted = false in the report.", choices=("raise", "warn"),
    )  # fmt: skip


@dataclass(frozen=True)
class MergeConfig:
    """Fusing the two clouds, and each sensor's error model."""

    laser_voxel_m: float = setting(
        0.002, "Laser points inside the fine regions are averaged on this voxel grid, metres\n"
        "(0 keeps every point).", minimum=0.0,
    )  # fmt: skip
    kinect_sigma_k_per_m: float = setting(
        1.43e-3, "Kinect depth noise model sigma = k * z^2 (z in metres): 1.4 mm at 1 m\n"
        "(Khoshelham & Elberink, Sensors 12(2), 2012).", minimum=0.0,
    )  # fmt: skip
    laser_sigma_m: float = setting(
        0.0, "Laser scanner noise along its rays, metres (the paper: 2-3 mm); 0: estimated from\n"
        "the samples' residuals to their local planes.", minimum=0.0,
    )  # fmt: skip
    laser_fit_neighbors: int = setting(
        24, "0: off. >= 8: each laser voxel mean in the fine regions is projected onto a robust\n"
        "weighted plane of this many nearest means (a moving-least-squares fit: the surface\n"
        "to about sigma / sqrt(samples) instead of each sample's sigma).", minimum=0,
    )  # fmt: skip
    kinect_edge_step_m: float = setting(
        0.01, "0: off. > 0: inside the fine regions, where the laser did not see, drop the Kinect\n"
        "points of cells whose 3x3 neighbourhood spans more than this in elevation, and those\n"
        "within half a correlation window of a laser point more than this above or below them\n"
        "(the Kinect's depth edges are smeared by its correlation window), metres.", minimum=0.0,
    )  # fmt: skip
    front_tolerance_m: float = setting(
        0.0, "0: off (terrain). > 0: keep, per ground cell, only the laser points within this of\n"
        "the laser's front-most (highest) one, and use the laser in a cell only if that front is\n"
        "within this of the Kinect's: for objects seen from different sides (the bunny), where\n"
        "the laser may see surfaces hidden from the Kinect, metres.", minimum=0.0,
    )  # fmt: skip


@dataclass(frozen=True)
class SurfaceConfig:
    """The 2.5D Delaunay surface."""

    max_edge_length_m: float = setting(
        0.006, "Triangles with an edge longer than this on the ground (x-y) are dropped, so that\n"
        "occlusion shadows stay open instead of being bridged, metres; 0 keeps all.",
        minimum=0.0,
    )  # fmt: skip


@dataclass(frozen=True)
class OutputConfig:
    """What `rangefuse fuse` writes."""

    frame: str = setting(
        "kinect", "Frame of the written cloud and mesh: the Kinect's, or the ground frame\n"
        "(x-y on the ground plane, z = elevation).", choices=("kinect", "ground"),
    )  # fmt: skip
    units: str = setting(
        "input", "Units of the written cloud and mesh and of the report's transforms (beside\n"
        "metres): input = the Kinect input's (inputs.kinect_units; mm in, mm out).",
        choices=("input", "m", "cm", "mm", "um", "ft"),
    )  # fmt: skip
    figures: bool = setting(True, "Write the PNG figures.")
    obj: bool = setting(
        False, "Also write mesh.obj (the mesh of mesh.ply as text, for mesh viewers: 1.6 times\n"
        "its size, 23 MB beside 14 MB for the demo's scene).",
    )  # fmt: skip


@_config.register("fuse")
@dataclass(frozen=True)
class FusionConfig(_config.Settings):
    """Settings of the terrain fusion pipeline (rangefuse fuse / rangefuse.fuse)."""

    inputs: InputConfig = field(default_factory=InputConfig, metadata={"doc": "Inputs."})
    ground: GroundConfig = field(default_factory=GroundConfig, metadata={"doc": "Ground plane."})
    fine: FineConfig = field(default_factory=FineConfig, metadata={"doc": "Fine regions."})
    align: AlignConfig = field(default_factory=AlignConfig, metadata={"doc": "Alignment."})
    merge: MergeConfig = field(default_factory=MergeConfig, metadata={"doc": "Fusion."})
    surface: SurfaceConfig = field(default_factory=SurfaceConfig, metadata={"doc": "Surface."})
    output: OutputConfig = field(default_factory=OutputConfig, metadata={"doc": "Outputs."})
    num_threads: Optional[int] = setting(
        None, "Threads of the core's kernels (unset: all cores).", minimum=1
    )


__all__ = [
    "AlignConfig",
    "FineConfig",
    "FusionConfig",
    "GroundConfig",
    "InputConfig",
    "MergeConfig",
    "OutputConfig",
    "SurfaceConfig",
]
