"""What :func:`rangefuse.fusion.fuse` produced: :class:`FusionResult`, and its report."""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Union

import numpy as np

from ..geometry import apply_transform as _transform
from ..ground import GroundGrid
from .config import FusionConfig
from .inputs import SensorData
from .merge import KINECT, LASER, Merged
from .regions import FineRegion, FineRegions
from .trust import TrustVerdict
from .window import WindowRefinement


class FusionWarning(UserWarning):
    """The pipeline ran but something in its inputs or result deserves a look."""


class Notes(List[str]):
    """The warnings of a run: each kept (for the report) and issued as a :class:`FusionWarning`."""

    def warn(self, message: str) -> None:
        """Keep ``message`` and warn with it."""
        self.append(message)
        warnings.warn(message, FusionWarning, stacklevel=3)


def fusion_counts(
    kinect: SensorData, laser: SensorData, fine: FineRegions, merged: Merged, grid: GroundGrid
) -> Dict[str, Any]:
    """The ``counts`` of a run: points in and used, per region, areas (m^2)."""
    src, reg = merged.source, merged.region
    return {
        "kinect_input": int(len(kinect.points)),
        "laser_input": int(len(laser.points)),
        "kinect_used": int(merged.kinect_used),
        "laser_used_raw": int(merged.laser_used),
        "laser_used": int(np.sum(src == LASER)),
        "kinect_replaced": int(merged.kinect_replaced),
        "kinect_fine_seed": int(fine.kinect_seed.sum()),
        "fused": int(len(merged.points)),
        "fine_regions": len(fine.regions),
        "fine_area_m2": float((fine.labels > 0).sum() * grid.cell_m**2),
        "laser_area_m2": float(merged.laser_cells.sum() * grid.cell_m**2),
        "per_region": [
            {
                "id": r.id,
                "kinect": int(np.sum((reg == r.id) & (src == KINECT))),
                "laser": int(np.sum((reg == r.id) & (src == LASER))),
            }
            for r in fine.regions
        ],
    }


@dataclass
class FusionResult:
    """Everything :func:`rangefuse.fusion.fuse` produced.

    Attributes
    ----------
    t_kinect_laser : (4, 4) float64
        Laser points (metres) into the Kinect frame (metres).
    t_ground_kinect : (4, 4) float64
        Kinect points into the ground frame (z = elevation above the ground plane).
    icp : IcpResult
        The final ICP result (in the Kinect's principal frame; ``rmse`` in metres).
    trust : TrustVerdict
    points : (M, 3) float64, metres
        The fused cloud, in the Kinect frame.
    source : (M,) uint8
        :data:`KINECT` (0) or :data:`LASER` (1) for each fused point.
    sigma_m : (M,) float64
        Each point's standard uncertainty from its sensor's error model, metres.
    region : (M,) int32
        The fine region of each fused point (0 = coarse).
    mesh : Mesh
        The surface, vertices in the Kinect frame (metres), ``triangles`` (T, 3) uint32.
    mesh_source : (V,) uint8
        Source label of each mesh vertex.
    regions : list of FineRegion
    grid : GroundGrid
    labels : (rows, cols) int32
        The fine regions on the ground grid.
    laser_cells : (rows, cols) bool
        The cells where fused points come from the laser.
    kinect_ground, laser_ground : (N, 3), (L, 3) float64
        Both inputs in the ground frame (the laser aligned), for figures and checks.
    counts : dict
    seam : dict
        ``step_mm`` (median laser minus Kinect elevation across the seam, on the ground) and
        ``gap_p95_mm`` (95th percentile distance from seam laser points to the nearest Kinect
        point on the other side, on the ground plane).
    timings_s : dict of str -> float
    config : FusionConfig
    warnings : list of str
    window : WindowRefinement
        What the window refinement did (see :func:`rangefuse.fusion.window.window_refine`).
    start : str
        The name of the global registration's hypothesis the alignment started from.
    """

    t_kinect_laser: np.ndarray
    t_ground_kinect: np.ndarray
    icp: Any
    trust: TrustVerdict
    points: np.ndarray
    source: np.ndarray
    sigma_m: np.ndarray
    region: np.ndarray
    mesh: Any
    mesh_source: np.ndarray
    regions: List[FineRegion]
    grid: GroundGrid
    labels: np.ndarray
    laser_cells: np.ndarray
    kinect_ground: np.ndarray
    laser_ground: np.ndarray
    kinect_seed: np.ndarray
    counts: Dict[str, Any]
    seam: Dict[str, float]
    timings_s: Dict[str, float]
    config: FusionConfig
    warnings: List[str] = field(default_factory=list)
    window: WindowRefinement = field(default_factory=lambda: WindowRefinement(False, "not run"))
    start: str = ""

    @property
    def points_ground(self) -> np.ndarray:
        """The fused cloud in the ground frame, ``(M, 3)`` metres."""
        return _transform(self.t_ground_kinect, self.points)

    @property
    def alignment_rmse_m(self) -> float:
        """The final alignment's RMS error, metres: the window refinement's residual when it
        applied (Kinect pixels against the windowed laser surface), else ICP's
        (``trust.rmse_m``)."""
        return self.trust.rmse_m

    def output_transform(self) -> np.ndarray:
        """The transform from the Kinect frame into the configured output frame (metres)."""
        return self.t_ground_kinect if self.config.output.frame == "ground" else np.eye(4)

    @property
    def output_units(self) -> str:
        """The units of the written files and of the report's ``*_<units>`` transforms:
        ``config.output.units``, or the Kinect input's for "input"."""
        units = self.config.output.units
        return self.config.inputs.kinect_units if units == "input" else units

    def in_output_units(self, t_metres: np.ndarray) -> np.ndarray:
        """A ``(4, 4)`` rigid transform between frames in metres, for frames in
        :attr:`output_units` (its translation scaled; the rotation is the same)."""
        from ..io import unit_scale

        t = np.array(t_metres, dtype=np.float64)
        t[:3, 3] /= unit_scale(self.output_units, "output.units")
        return t

    def results_dict(self) -> Dict[str, Any]:
        """The ``results`` section of report.json."""
        icp = self.icp
        units = self.output_units
        transforms: Dict[str, Any] = {
            "t_kinect_laser_m": self.t_kinect_laser,
            "t_ground_kinect_m": self.t_ground_kinect,
        }
        if units != "m":
            transforms[f"t_kinect_laser_{units}"] = self.in_output_units(self.t_kinect_laser)
            transforms[f"t_ground_kinect_{units}"] = self.in_output_units(self.t_ground_kinect)
        return {
            **transforms,
            "units": {
                "output": units,
                "kinect_input": self.config.inputs.kinect_units,
                "laser_input": self.config.inputs.laser_units,
            },
            "output_frame": self.config.output.frame,
            "alignment": {
                "rmse_mm": 1000.0 * self.alignment_rmse_m,
                "icp_rmse_mm": 1000.0 * float(icp.rmse),
                "fitness": float(self.trust.fitness),
                "icp_fitness": float(icp.fitness),
                "iterations": int(icp.iterations),
                "converged": bool(icp.converged),
                "stop_reason": str(getattr(icp, "stop_reason", "")),
                "window": dataclasses.asdict(self.window),
                "start": self.start,
            },
            "counts": self.counts,
            "regions": [dataclasses.asdict(r) for r in self.regions],
            "seam": self.seam,
            "mesh": {
                "vertices": int(len(self.mesh.vertices)),
                "triangles": int(len(self.mesh.triangles)),
            },
        }

    def report(self, command: str = "fuse") -> Any:
        """A :class:`rangefuse.report.Report` of this run (not yet written)."""
        from ..report import Report

        rep = Report(command)
        rep.parameters = self.config.to_dict()
        rep.timings_s = dict(self.timings_s)
        rep.results = self.results_dict()
        rep.trust = dataclasses.asdict(self.trust)
        rep.warnings = list(self.warnings)
        return rep

    def write(
        self, out_dir: Union[str, Path], *, report: Any = None, quiet: bool = True
    ) -> Dict[str, Path]:
        """Write mesh.ply, fused.ply, the figures, mesh.obj (``output.obj``) and report.json
        into ``out_dir``.

        Every file is written atomically; report.json comes last, so its presence means the
        run's outputs are complete. ``quiet=False`` shows a progress bar per file. Returns the
        paths written, by name.
        """
        from .output import write_outputs

        return write_outputs(self, out_dir, report=report, quiet=quiet)


__all__ = ["FusionResult", "FusionWarning", "Notes", "fusion_counts"]
