"""From a segmentation into the fusion: labels into the depth image, the fine regions (the
connected regions above the ground plane), the regions the laser scanner should scan."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, List, Optional, Tuple

import numpy as np

from ..errors import DegenerateInputError, InvalidInputError
from ..geometry import apply_transform

__all__ = [
    "FineRegionMask",
    "SegmentRegion",
    "elevation_threshold_mask",
    "fine_regions_from_segmentation",
    "labels_to_depth",
]


def labels_to_depth(
    labels: np.ndarray,
    depth: Optional[np.ndarray] = None,
    *,
    depth_intrinsics: Any = None,
    rgb_intrinsics: Any = None,
    t_rgb_depth: Optional[np.ndarray] = None,
    depth_scale: float = 1.0,
) -> np.ndarray:
    """Map a label image of the colour camera into the depth image.

    With no calibration given, the colour image is taken as registered to the depth image
    (a Kinect's registered mode, ``rangefuse.simulate``'s frames): the labels are returned as
    they are (their shape must then equal ``depth``'s, when ``depth`` is given). Otherwise each
    valid depth pixel is back-projected with ``depth_intrinsics``, moved into the colour
    camera's frame by ``t_rgb_depth`` and projected with ``rgb_intrinsics`` (the calibration
    of Herrera et al. 2012 that the paper uses); it takes the label of the nearest colour pixel.

    Parameters
    ----------
    labels : (Hc, Wc) integer array
        The classes in the colour image (-1 = none).
    depth : (Hd, Wd) array, optional
        The depth image (times ``depth_scale`` in metres; 0 or NaN = no reading). Needed for
        the general mapping.
    depth_intrinsics, rgb_intrinsics : Intrinsics or dict, optional
    t_rgb_depth : (4, 4) array, optional
        Maps points of the depth camera's frame into the colour camera's frame (metres).
    depth_scale : float

    Returns
    -------
    (Hd, Wd) int32
        The label of each depth pixel; -1 where the depth pixel has no reading or falls
        outside the colour image.
    """
    lab = np.asarray(labels)
    if lab.ndim != 2 or lab.dtype.kind not in "iu":
        raise InvalidInputError(
            f"`labels` must be a 2-D integer image, got shape {lab.shape}, dtype {lab.dtype}"
        )
    general = (depth_intrinsics, rgb_intrinsics, t_rgb_depth)
    if all(g is None for g in general):
        if depth is not None and np.shape(depth) != lab.shape:
            raise InvalidInputError(
                f"`labels` has shape {lab.shape} but `depth` is {np.shape(depth)}: give "
                "depth_intrinsics, rgb_intrinsics and t_rgb_depth to map between the cameras"
            )
        return lab.astype(np.int32)
    if any(g is None for g in general) or depth is None:
        raise InvalidInputError(
            "the general mapping needs `depth`, `depth_intrinsics`, `rgb_intrinsics` and "
            "`t_rgb_depth` together"
        )
    from .._validate import as_matrix4
    from ..camera import as_intrinsics
    from ..depth import depth_to_points, project_points

    kd = as_intrinsics(depth_intrinsics)
    kc = as_intrinsics(rgb_intrinsics)
    if lab.shape != kc.shape:
        raise InvalidInputError(
            f"`labels` has shape {lab.shape} but `rgb_intrinsics` are for {kc.shape}"
        )
    t = as_matrix4(t_rgb_depth, "t_rgb_depth")
    d = np.asarray(depth)
    d = np.where(np.isfinite(d.astype(np.float64)), d, 0).astype(np.float64)
    pts, pix = depth_to_points(d, kd, depth_scale=depth_scale)
    pc = apply_transform(t, pts)
    uvz = project_points(pc, kc)
    u = np.rint(uvz[:, 0])
    vv = np.rint(uvz[:, 1])
    ok = np.isfinite(u) & (u >= 0) & (u < kc.width) & (vv >= 0) & (vv < kc.height)
    out = np.full(kd.shape, -1, dtype=np.int32)
    out[pix[ok, 0], pix[ok, 1]] = lab[vv[ok].astype(np.int64), u[ok].astype(np.int64)]
    return out


@dataclass(frozen=True)
class SegmentRegion:
    """One fine region found from the segmentation.

    Attributes
    ----------
    id : int
        >= 1, its value in :attr:`FineRegionMask.region_ids`.
    label : int
        The class it belongs to.
    pixels : int
        Its pixels in the depth image.
    bbox_px : (row0, col0, row1, col1)
        Pixel bounding box (inclusive-exclusive), depth image.
    bbox_kinect_m : (xmin, ymin, zmin, xmax, ymax, zmax)
        Of its valid depth pixels' points, Kinect (depth camera) frame, metres: the format of
        :func:`rangefuse.simulate.kinect_boxes_to_regions`.
    bbox_ground_m : (xmin, ymin, xmax, ymax)
        The same points in the fitted ground frame (x-y on the ground plane), metres.
    median_elevation_m, max_elevation_m : float
        Above the ground plane, metres.
    """

    id: int
    label: int
    pixels: int
    bbox_px: Tuple[int, int, int, int]
    bbox_kinect_m: Tuple[float, float, float, float, float, float]
    bbox_ground_m: Tuple[float, float, float, float]
    median_elevation_m: float
    max_elevation_m: float


@dataclass(frozen=True)
class FineRegionMask:
    """The fine regions from a segmentation, over the depth image.

    Attributes
    ----------
    mask : (H, W) bool
        The fine-region mask, for ``rangefuse.fuse(..., mask=mask)`` (``--mask``).
    region_ids : (H, W) int32
        0 = coarse, k = :attr:`regions` ``[k - 1]``.
    regions : list of SegmentRegion
    elevation : (H, W) float64
        Elevation above the fitted ground plane, metres; NaN without a depth reading.
    t_ground_kinect : (4, 4) float64
        The fitted ground frame (see :class:`rangefuse.ground.GroundPlane`).
    threshold_m : float
    """

    mask: np.ndarray
    region_ids: np.ndarray
    regions: List[SegmentRegion]
    elevation: np.ndarray
    t_ground_kinect: np.ndarray
    threshold_m: float

    def laser_regions(
        self, t_world_kinect: np.ndarray, margin_m: float = 0.02
    ) -> List[Tuple[float, float, float, float]]:
        """World ground boxes ``(xmin, ymin, xmax, ymax)`` (metres) around each region, grown
        by ``margin_m``: the ``regions`` of :meth:`rangefuse.simulate.LaserLineScanner.scan`."""
        from ..simulate import kinect_boxes_to_regions

        boxes = [r.bbox_kinect_m for r in self.regions]
        out = kinect_boxes_to_regions(boxes, t_world_kinect)
        return [(x0 - margin_m, y0 - margin_m, x1 + margin_m, y1 + margin_m)
                for x0, y0, x1, y1 in out]  # fmt: skip


def fine_regions_from_segmentation(
    labels: np.ndarray,
    depth: np.ndarray,
    intrinsics: Any,
    *,
    threshold_m: float = 0.04,
    min_region_px: int = 50,
    depth_scale: float = 1.0,
    ground: Any = None,
) -> FineRegionMask:
    """The fine-region mask from a segmentation: its connected regions that rise above the
    ground plane by more than ``threshold_m`` (the paper's 4 cm criterion, section 2.3).

    Each connected region of one class (8-connected, in the depth image) is fine when the
    median elevation of its depth pixels exceeds ``threshold_m``; the whole region is then
    fine, including its pixels without a depth reading and its edges, where the Kinect's
    depth is smeared by its correlation window but the colour boundary is sharp.

    Parameters
    ----------
    labels : (H, W) integer array
        The segmentation in the depth image (:func:`labels_to_depth`); -1 = none.
    depth : (H, W) array
        Depth, times ``depth_scale`` in metres; 0 or NaN = no reading.
    intrinsics : Intrinsics or dict
        The depth camera.
    threshold_m : float
        The paper's 4 cm.
    min_region_px : int
        Regions with fewer valid depth pixels are left coarse (noise).
    depth_scale : float
    ground : GroundPlane, optional
        The ground plane; default fitted by RANSAC (``rangefuse.ground.fit_ground_plane``).

    Returns
    -------
    FineRegionMask
    """
    import cv2

    from .._validate import check_count, check_positive
    from ..camera import as_intrinsics
    from ..depth import depth_to_points
    from ..ground import GroundConfig, fit_ground_plane

    k = as_intrinsics(intrinsics)
    lab = np.asarray(labels)
    if lab.ndim != 2 or lab.dtype.kind not in "iu":
        raise InvalidInputError(f"`labels` must be a 2-D integer image, got shape {lab.shape}")
    d = np.asarray(depth)
    if d.shape != lab.shape or d.shape != k.shape:
        raise InvalidInputError(
            f"`labels` {lab.shape}, `depth` {d.shape} and `intrinsics` {k.shape} must agree"
        )
    thr = check_positive(threshold_m, "threshold_m")
    min_px = check_count(min_region_px, "min_region_px", minimum=0)
    z = np.where(np.isfinite(d.astype(np.float64)), d, 0).astype(np.float64)
    pts, pix = depth_to_points(z, k, depth_scale=depth_scale)
    if pts.shape[0] < 3:
        raise DegenerateInputError("`depth` has fewer than 3 valid pixels")
    plane = ground if ground is not None else fit_ground_plane(pts, GroundConfig())
    elev = np.full(k.shape, np.nan)
    elev[pix[:, 0], pix[:, 1]] = pts @ plane.normal + plane.offset_m
    point_at = np.full(k.shape, -1, dtype=np.int64)
    point_at[pix[:, 0], pix[:, 1]] = np.arange(pts.shape[0])
    t_gk = plane.t_ground_kinect
    ids = np.zeros(k.shape, dtype=np.int32)
    regions: List[SegmentRegion] = []
    for cls in np.unique(lab[lab >= 0]):
        n, comp = cv2.connectedComponents((lab == cls).astype(np.uint8), connectivity=8)
        if n <= 1:
            continue
        flat = comp.ravel()
        e = elev.ravel()
        has = np.isfinite(e) & (flat > 0)
        counts = np.bincount(flat[has], minlength=n)
        for j in np.flatnonzero(counts >= max(min_px, 1)):
            if j == 0:
                continue
            sel = has & (flat == j)
            ej = e[sel]
            med = float(np.median(ej))
            if med <= thr:
                continue
            rid = len(regions) + 1
            region = comp == j
            ids[region] = rid
            rows, cols = np.nonzero(region)
            p = pts[point_at.ravel()[sel]]
            pg = apply_transform(t_gk, p)
            regions.append(
                SegmentRegion(
                    id=rid,
                    label=int(cls),
                    pixels=int(region.sum()),
                    bbox_px=(
                        int(rows.min()),
                        int(cols.min()),
                        int(rows.max()) + 1,
                        int(cols.max()) + 1,
                    ),
                    bbox_kinect_m=tuple(float(x) for x in np.r_[p.min(axis=0), p.max(axis=0)]),
                    bbox_ground_m=(
                        float(pg[:, 0].min()),
                        float(pg[:, 1].min()),
                        float(pg[:, 0].max()),
                        float(pg[:, 1].max()),
                    ),
                    median_elevation_m=med,
                    max_elevation_m=float(ej.max()),
                )  # fmt: skip
            )
    return FineRegionMask(ids > 0, ids, regions, elev, t_gk.copy(), thr)


def elevation_threshold_mask(
    depth: np.ndarray, intrinsics: Any, *, threshold_m: float = 0.04, depth_scale: float = 1.0
) -> np.ndarray:
    """The baseline: depth pixels more than ``threshold_m`` above the RANSAC ground plane,
    ``(H, W)`` bool (what :func:`rangefuse.fuse` does without a mask, per pixel)."""
    from ..camera import as_intrinsics
    from ..depth import depth_to_points
    from ..ground import GroundConfig, fit_ground_plane

    k = as_intrinsics(intrinsics)
    d = np.asarray(depth).astype(np.float64)
    z = np.where(np.isfinite(d), d, 0.0)
    pts, pix = depth_to_points(z, k, depth_scale=depth_scale)
    plane = fit_ground_plane(pts, GroundConfig())
    out = np.zeros(k.shape, dtype=bool)
    out[pix[:, 0], pix[:, 1]] = (pts @ plane.normal + plane.offset_m) > threshold_m
    return out
