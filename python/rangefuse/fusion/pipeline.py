"""The pipeline: :func:`fuse`, the stages' calls in the order of the terrain paper.

Section 2.3 of the terrain paper (Singh et al., "Range Data Fusion for Accurate Surface
Generation from Heterogeneous Range Scanners"): the inputs in metres; the Kinect's ground plane
and, in its frame, the fine regions; the common frame and ICP; the window refinement; the trust
check; Kinect outside the fine regions and laser inside; the 2.5D surface. Each stage lives in
its own module of :mod:`rangefuse.fusion`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, List, Optional, Tuple

import numpy as np

from .._validate import as_mask
from ..geometry import apply_transform
from ..ground import fit_ground_plane
from ..io import unit_scale
from ..progress import Stages
from .alignment import Alignment, align_clouds
from .config import FusionConfig
from .global_registration import Hypothesis, hypotheses
from .inputs import SensorData, check_config, read_inputs
from .kinect_frame import KinectFrame, kinect_frame
from .merge import merge, surface
from .regions import check_fine_regions, find_fine_regions
from .result import FusionResult, Notes, fusion_counts
from .trust import SurfaceScore, check_trust, enforce_trust, surface_score, surface_tolerance
from .window import WindowCheck, WindowRefinement, window_available, window_refine

#: The timed stages; "icp" includes the common frame's hypotheses; "window" is the window
#: refinement (see :func:`rangefuse.fusion.window.window_refine`; about 0 s when it does not
#: apply).
STAGES = ("inputs", "ground", "fine_regions", "icp", "window", "trust", "fusion", "surface")


def fuse(
    kinect: Any,
    laser: Any,
    config: Optional[FusionConfig] = None,
    *,
    mask: Optional[np.ndarray] = None,
    kinect_intrinsics: Any = None,
    progress: bool = False,
) -> FusionResult:
    """Fuse a Kinect cloud and a laser scan into one surface (the terrain paper, section 2.3).

    Parameters
    ----------
    kinect : (N, 3) float array, rangefuse.io.PointCloud, or a Kinect frame
        The Kinect's points in its camera frame (units: ``config.inputs.kinect_units``), or an
        object with ``depth`` (H, W) and ``intrinsics`` (converted with ``depth_to_points``).
    laser : (L, 3) float array, rangefuse.io.PointCloud, or a laser scan
        The laser scanner's points in its own frame (units: ``config.inputs.laser_units``, or
        the scan's own ``units``).
    config : FusionConfig, optional
        Every setting (defaults: the paper's 4 cm threshold, a 3 cm buffer, ...).
    mask : (H, W) bool array, optional
        Fine-region mask over the Kinect depth image (with ``config.fine.method = "mask"``;
        giving a mask with the default method switches to it).
    kinect_intrinsics : Intrinsics, optional
        The Kinect depth camera, to map a mask onto an unorganized cloud.
    progress : bool
        Show a progress bar of the stages on stderr.

    Returns
    -------
    FusionResult

    Raises
    ------
    InvalidInputError
        Bad arrays (NaN, wrong shapes; a cloud of fewer than 100 points), units that cannot be
        right (a size ratio near 1000), a ``depth_scale`` <= 0, a config value out of range
        (``align.init`` not a finite rigid transform), a mask of the wrong size or not 0/1, a
        threshold that selects no Kinect point, a laser scan outside the fine regions.
    InvalidTypeError
        An input or setting of the wrong type or dtype.
    RegistrationError
        The alignment is not trustworthy (low fitness, not converged, barely overlapping
        clouds, large RMS error) and ``config.align.on_untrusted`` is "raise".
    """
    cfg = _config_for(config, mask)
    mask = None if mask is None else as_mask(mask, "mask")
    notes = Notes()
    threads = cfg.num_threads
    with Stages(STAGES, quiet=not progress, desc="fuse") as st:
        with st.stage("inputs"):
            kin, las, ratio = read_inputs(kinect, laser, cfg.inputs, kinect_intrinsics, notes)
        with st.stage("ground"):
            kin_scale = unit_scale(cfg.inputs.kinect_units, "inputs.kinect_units")
            ground = fit_ground_plane(
                kin.points, cfg.ground, sensor_at_origin=kin.sensor_at_origin, strict=True,
                origin_scale=kin_scale,
            )  # fmt: skip
            origin = None  # the sensor where the settings state it, metres
            if cfg.ground.kinect_origin is not None:
                origin = kin_scale * np.asarray(cfg.ground.kinect_origin, dtype=np.float64)
            frame = kinect_frame(kin, ground, cfg.fine, threads, origin=origin)
            _check_ground(frame, cfg, notes)
            if frame.range_m is not None and len(frame.range_m) and np.isnan(frame.range_m[0]):
                notes.warn(
                    "the Kinect's position is unknown (its cloud's origin lies on the ground "
                    "plane, not at the sensor): its points' sigma is NaN"
                )
        with st.stage("fine_regions"):
            fine = find_fine_regions(frame, cfg.fine, mask)
            check_fine_regions(fine, frame, cfg.fine, notes)
        with st.stage("icp"):
            starts = hypotheses(
                las.points, frame, cfg.align, kin.points[fine.kinect_in], cfg.ground, threads
            )
            checked = window_available(kin, las, cfg.align)
            aligned = _align(las, frame, starts, cfg, rounds=bool(checked.why))
        with st.stage("window"):
            aligned, window = _window(kin, las, frame, starts, aligned, checked, cfg, notes)
        with st.stage("trust"):
            las_k = apply_transform(aligned.t_kinect_laser, las.points)
            las_g = apply_transform(ground.t_ground_kinect, las_k)
            las_cells = frame.grid.index(las_g)
            trust = check_trust(
                frame, las_k, las_g, las_cells, aligned.icp, ratio, cfg, window,
                aligned.candidates, aligned.candidates[0] if aligned.candidates else None,
                las.points[:: max(1, len(las.points) // 20000)].mean(axis=0),
            )  # fmt: skip
            enforce_trust(trust, cfg.align, notes)
        with st.stage("fusion"):
            merged = merge(frame, las_k, las_g, las_cells, fine.labels, cfg)
        with st.stage("surface"):
            mesh, mesh_source = surface(merged, ground.t_ground_kinect, cfg.surface)
    return FusionResult(
        t_kinect_laser=aligned.t_kinect_laser, t_ground_kinect=ground.t_ground_kinect,
        icp=aligned.icp, trust=trust, points=merged.points, source=merged.source,
        sigma_m=merged.sigma_m, region=merged.region, mesh=mesh, mesh_source=mesh_source,
        regions=fine.regions, grid=frame.grid, labels=fine.labels,
        laser_cells=merged.laser_cells, kinect_ground=frame.points_ground, laser_ground=las_g,
        kinect_seed=fine.kinect_seed, counts=fusion_counts(kin, las, fine, merged, frame.grid),
        seam=merged.seam, timings_s=dict(st.timings_s), config=cfg, warnings=list(notes),
        window=window, start=aligned.start, up_sides=_up_sides(ground, starts),
    )  # fmt: skip


def _config_for(config: Optional[FusionConfig], mask: Optional[np.ndarray]) -> FusionConfig:
    """The run's config: the defaults without one; "mask" fine regions when a mask is given
    with the default elevation method."""
    cfg = check_config(config if config is not None else FusionConfig())
    if mask is not None and cfg.fine.method == "elevation":
        cfg = cfg.replace(**{"fine.method": "mask"})
    return cfg


def _check_ground(frame: KinectFrame, cfg: FusionConfig, notes: Notes) -> None:
    """A warning where a stated up side contradicts the relief, or where many Kinect points lie
    well below the fitted plane: not the ground?"""
    if cfg.ground.method != "ransac":
        return
    if frame.ground.up is not None and frame.ground.up.warning:
        notes.warn(frame.ground.up.warning)
    below = float(np.mean(frame.points_ground[:, 2] < -cfg.fine.threshold_m))
    if below > 0.05:
        notes.warn(
            f"{100 * below:.0f}% of the Kinect points lie more than "
            f"{cfg.fine.threshold_m} m below the fitted ground plane: is it the ground?"
        )


def _up_sides(ground: Any, starts: List[Hypothesis]) -> dict:
    """Which rule chose each cloud's up side, for the report."""
    out = {"kinect": ground.up.as_dict() if ground.up is not None else {"rule": "camera axis"}}
    laser = getattr(starts, "laser_up", None)
    if laser is not None:
        out["laser"] = laser
    return out


def _align(
    las: SensorData,
    frame: KinectFrame,
    starts: List[Hypothesis],
    cfg: FusionConfig,
    *,
    rounds: bool,
) -> Alignment:
    """ICP from the best start; its refinement rounds only with ``rounds`` (the window
    refinement, where it applies, takes their place)."""
    a_cfg = cfg.align if rounds else dataclasses.replace(cfg.align, refine_rounds=0)
    tol = surface_tolerance(frame, cfg)
    raised = cfg.fine.threshold_m if cfg.fine.method == "elevation" else None

    def scorer(t_kl: np.ndarray, scale: float) -> SurfaceScore:
        return surface_score(frame, las.points, t_kl, scale * tol, raised, cfg.num_threads)

    return align_clouds(
        las.points, frame, starts, a_cfg, num_threads=cfg.num_threads, scorer=scorer
    )


def _window(
    kin: SensorData,
    las: SensorData,
    frame: KinectFrame,
    starts: List[Hypothesis],
    aligned: Alignment,
    checked: WindowCheck,
    cfg: FusionConfig,
    notes: Notes,
) -> Tuple[Alignment, WindowRefinement]:
    """The window refinement from ICP's result; where it was meant to replace ICP's refinement
    rounds but did not apply, those rounds run after all (the whole alignment again; rare: 2
    of 6 fine-regions-only scans)."""
    t_kl, window = window_refine(
        kin, las, aligned.t_kinect_laser, cfg.align, cfg.num_threads, checked,
        frame.t_ground_kinect,
    )  # fmt: skip
    if window.applied:
        return dataclasses.replace(aligned, t_kinect_laser=t_kl), window
    if not checked.why:
        notes.warn(f"the window refinement did not apply ({window.reason}): ICP refines")
        return _align(las, frame, starts, cfg, rounds=True), window
    return aligned, window


__all__ = ["STAGES", "fuse"]
