"""Stage 4, the alignment: ICP in the Kinect's principal frame, coarse to fine.

The paper's common frame (section 2.3): both clouds go into the Kinect's principal frame (the
laser through a start of :mod:`rangefuse.fusion.global_registration`), where ICP runs coarse to
fine (:func:`icp_pyramid`); every start's first pass is scored by the trust measure and the
best goes on (:func:`best_start`). Then
``refine_rounds`` rounds on the points away from what only one sensor saw
(:func:`refine_rounds`, :func:`rangefuse.fusion.regions.one_sided_cells`).

Both clouds are voxel-averaged once, on the finest voxel of the pyramids and on one grid (the
Kinect's principal frame), and the laser's normals are estimated once on them
(:func:`icp_clouds`); every level at that voxel (the last one of the pyramid and of each
refinement round) reuses them, the coarser levels run ICP's own pyramid on the averaged clouds.
(Re-averaging and re-estimating the normals per call and per level took ~1.2 s per finest level
on ~165k averaged laser points, on the loaded 2-core machine.)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..geometry import apply_rotation
from ..geometry import apply_transform as _transform
from ..geometry import invert_transform as _inv
from ..ground import GroundGrid
from .config import AlignConfig
from .global_registration import Hypothesis
from .kinect_frame import KinectFrame
from .regions import one_sided_cells
from .trust import SAME_PLACEMENT, Candidate, SurfaceScore, placement_distance


@dataclass(frozen=True)
class Alignment:
    """What :func:`align_clouds` found.

    Attributes
    ----------
    t_kinect_laser : (4, 4) float64
        Laser points (metres) into the Kinect frame (metres).
    icp : IcpResult
        The last ICP run (in the Kinect's principal frame; ``rmse`` in metres).
    start : str
        The name of the hypothesis it started from.
    candidates : tuple of Candidate
        Every start after ICP's first pass with its trust measure, the chosen one first.
    """

    t_kinect_laser: np.ndarray
    icp: Any
    start: str
    candidates: Tuple[Candidate, ...] = ()


@dataclass(frozen=True)
class IcpClouds:
    """The two clouds as ICP sees them: in the Kinect's principal frame, voxel-averaged once.

    Attributes
    ----------
    t_pca_kinect : (4, 4) float64
        Kinect points into the Kinect's principal frame.
    kinect : (K, 3) float64
        The Kinect's points averaged on ``voxel_m`` voxels, principal frame.
    laser : (L', 3) float64
        The laser's points averaged on the same grid (placed by the first start), laser frame.
    voxel_m : float
        The finest voxel of the pyramids, metres (0: no averaging).
    want_normals : bool
        Whether the levels at ``voxel_m`` use the laser's normals (point-to-plane onto it).
    """

    t_pca_kinect: np.ndarray
    kinect: np.ndarray
    laser: np.ndarray
    voxel_m: float
    want_normals: bool
    num_threads: Optional[int] = None
    _normals: Dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    def laser_normals(self) -> np.ndarray:
        """The averaged laser's normals, ``(L', 3)`` laser frame, estimated once."""
        from ..registration import estimate_normals

        if "n" not in self._normals:
            n = estimate_normals(self.laser, num_threads=self.num_threads)
            self._normals["n"] = np.asarray(n, dtype=np.float64)
        return self._normals["n"]


def _icp_robust(name: str) -> Optional[str]:
    return None if name == "none" else name


def finest_voxel(cfg: AlignConfig) -> float:
    """The finest voxel of the first pass's pyramid and, when refinement rounds run, of theirs,
    metres (0 when a pyramid has a 0 level or none)."""
    finest = [float(v) for v in cfg.voxel_sizes_m]
    if cfg.refine_rounds > 0:
        finest += [float(v) for v in cfg.refine_voxel_sizes_m]
    return min(finest) if finest and min(finest) > 0 else 0.0


def icp_clouds(
    laser: np.ndarray,
    kinect: np.ndarray,
    cfg: AlignConfig,
    t_kinect_laser: np.ndarray,
    num_threads: Optional[int] = None,
) -> IcpClouds:
    """Both clouds in the Kinect's principal frame, averaged on :func:`finest_voxel` voxels of
    one grid: the laser placed there by ``t_kinect_laser`` (the first start) and brought back
    into its own frame. Measured on simulated seed 4: 0.023 deg against 0.084 deg when the
    laser was averaged in its own frame; re-averaging at every refinement round left ICP
    creeping (50 iterations, not converged, on seed 3)."""
    from ..geometry import principal_frame, voxel_downsample

    t_pca_kinect = np.asarray(principal_frame(kinect).t_frame_input, dtype=np.float64)
    kin_c = _transform(t_pca_kinect, kinect)
    base = finest_voxel(cfg)
    want_normals = cfg.method == "point_to_plane" and cfg.direction == "kinect_to_laser"
    if not base:
        return IcpClouds(t_pca_kinect, kin_c, laser, 0.0, want_normals, num_threads)
    kin_d = np.asarray(voxel_downsample(kin_c, base, num_threads=num_threads))
    t_cl = t_pca_kinect @ t_kinect_laser
    avg = np.asarray(voxel_downsample(_transform(t_cl, laser), base, num_threads=num_threads))
    return IcpClouds(
        t_pca_kinect, kin_d, _transform(_inv(t_cl), avg), base, want_normals, num_threads
    )


def _icp(
    src: np.ndarray,
    tgt: np.ndarray,
    cfg: AlignConfig,
    init: Optional[np.ndarray],
    voxels: Sequence[float],
    dist: float,
    normals: Optional[np.ndarray],
    num_threads: Optional[int],
) -> Any:
    from ..registration import icp

    return icp(
        src, tgt, method=cfg.method, max_correspondence_distance=dist,
        max_iterations=cfg.max_iterations, init=init, robust=_icp_robust(cfg.robust),
        voxel_sizes=list(voxels) or None, target_normals=normals, num_threads=num_threads,
    )  # fmt: skip


#: Points left out of a refinement round: the ground grid, its bad cells, the ground frame,
#: and the averaged Kinect points to keep.
Keep = Tuple[GroundGrid, np.ndarray, np.ndarray, np.ndarray]


def icp_level(
    clouds: IcpClouds,
    cfg: AlignConfig,
    t_kl: np.ndarray,
    voxels: Sequence[float],
    dist: float,
    normals: bool,
    keep: Optional[Keep] = None,
) -> Tuple[np.ndarray, Any]:
    """One ICP call from ``t_kl`` on the averaged clouds, all points or, with ``keep``, the
    Kinect's kept points and the laser's outside the bad cells; returns ``(t_kinect_laser,
    IcpResult)``."""
    las, kin = clouds.laser, clouds.kinect
    ls = None
    if keep is not None:
        grid, bad, t_ground_kinect, ks = keep
        ls = ~grid.lookup(bad, grid.index(las, t_ground_kinect @ t_kl))
        las, kin = las[ls], kin[ks]
    t_pk, inv_f = clouds.t_pca_kinect, _inv(clouds.t_pca_kinect)
    if cfg.direction == "laser_to_kinect":
        res = _icp(las, kin, cfg, t_pk @ t_kl, voxels, dist, None, clouds.num_threads)
        return inv_f @ np.asarray(res.t_target_source), res
    t_cl = t_pk @ t_kl
    tn = None
    if normals and clouds.want_normals:
        nrm = clouds.laser_normals()
        tn = apply_rotation(t_cl[:3, :3], nrm if ls is None else nrm[ls])
    res = _icp(kin, _transform(t_cl, las), cfg, None, voxels, dist, tn, clouds.num_threads)
    return inv_f @ _inv(np.asarray(res.t_target_source)) @ t_cl, res


def icp_pyramid(
    clouds: IcpClouds,
    cfg: AlignConfig,
    t_kl: np.ndarray,
    voxels: Sequence[float],
    dist: float,
    keep: Optional[Keep] = None,
) -> Tuple[np.ndarray, Any]:
    """The pyramid ``voxels`` from ``t_kl``: its levels coarser than the averaged clouds' voxel
    in one ICP call, then that voxel's level with the laser's normals; ``dist`` applies at its
    finest level (coarser levels scale it by their voxel over the finest)."""
    base = clouds.voxel_m
    coarse = [v for v in voxels if v > base * (1 + 1e-9)]
    fine = len(coarse) < len(voxels) or not voxels
    res = None
    if coarse:
        t_kl, res = icp_level(
            clouds, cfg, t_kl, coarse, dist * coarse[-1] / min(voxels), False, keep
        )
        if fine and not res.converged and res.iterations == 0:
            return t_kl, res
    if fine:
        t_kl, res = icp_level(clouds, cfg, t_kl, [], dist, True, keep)
    return t_kl, res


def laser_fitness(
    frame: KinectFrame,
    laser: np.ndarray,
    t_kl: np.ndarray,
    rmse: float,
    num_threads: Optional[int] = None,
) -> float:
    """The share of (up to 20k) laser points with a Kinect point within max(3 RMS errors,
    1 cm): the starts' common score (ICP's own fitness counts Kinect points, most of which a
    laser scan of the fine regions only does not cover)."""
    sub = _transform(t_kl, laser[:: max(1, len(laser) // 20000)])
    d, _ = frame.tree.query(sub, num_threads=num_threads)
    return float(np.mean(d < max(3.0 * rmse, 0.01)))


#: Scores a placement ``t_kinect_laser`` of the laser by the trust measure, its tolerance
#: scaled by the second argument.
Scorer = Callable[[np.ndarray, float], SurfaceScore]

#: The starts refined by ICP's first pass, the best by the trust measure before ICP: the true
#: placement and the rivals the trust check compares it with (symmetric placements score about
#: alike before ICP as after it).
REFINED_STARTS = 3
#: Before ICP a start is scored with its tolerance scaled by this: the elevation images and the
#: features place the laser to about a degree and a centimetre, a few tolerances at its edges.
START_TOLERANCE = 2.5


def best_start(
    clouds: IcpClouds,
    frame: KinectFrame,
    laser: np.ndarray,
    starts: Sequence[Hypothesis],
    cfg: AlignConfig,
    scorer: Optional[Scorer] = None,
) -> Tuple[np.ndarray, Any, str, Tuple[Candidate, ...]]:
    """The first pass (``cfg.voxel_sizes_m``) from the best starts, each scored by ``scorer``
    (the trust measure, :func:`rangefuse.fusion.trust.surface_score`; without one, the share of
    the laser on the Kinect's surface, :func:`laser_fitness`): the best scored, ties to the
    converged and then to the lower RMS error.

    With a scorer and more than :data:`REFINED_STARTS` starts, the starts are ranked by it first
    (tolerance x :data:`START_TOLERANCE`) and only the best :data:`REFINED_STARTS` are refined.
    A start that lies in the placement an earlier one reached
    (:data:`rangefuse.fusion.trust.SAME_PLACEMENT`) is not run again.

    Returns
    -------
    t_kinect_laser, IcpResult, name, candidates
        The best start's first pass, and every refined start's (:class:`Candidate`, the best
        first).
    """
    centre = laser[:: max(1, len(laser) // 20000)].mean(axis=0)
    order = list(starts)
    limit = len(order)
    if scorer is not None and len(order) > REFINED_STARTS:
        pre = [scorer(h.t_kinect_laser, START_TOLERANCE).value for h in order]
        order = [order[i] for i in np.argsort(pre, kind="stable")[::-1]]
        limit = REFINED_STARTS
    done: List[Tuple[Tuple[float, bool, float], np.ndarray, Any, Candidate]] = []
    for start in order:
        if len(done) >= limit:
            break
        t0 = start.t_kinect_laser
        if any(_same(placement_distance(c.t_kinect_laser, t0, centre)) for *_, c in done):
            continue
        t_kl, res = icp_pyramid(
            clouds, cfg, t0, cfg.voxel_sizes_m, cfg.max_correspondence_distance_m
        )
        if scorer is not None:
            sc = scorer(t_kl, 1.0)
        else:
            sc = SurfaceScore(laser_fitness(frame, laser, t_kl, res.rmse, clouds.num_threads),
                              float("nan"))  # fmt: skip
        rank = (sc.value, bool(res.converged), -float(res.rmse))
        done.append((rank, t_kl, res, Candidate(start.name, t_kl, sc)))
    if not done:
        raise ValueError("no start to align from")
    done.sort(key=lambda x: x[0], reverse=True)
    _, t_kl, res, best = done[0]
    return t_kl, res, best.name, tuple(d[3] for d in done)


def _same(distance: Tuple[float, float]) -> bool:
    return distance[0] < SAME_PLACEMENT[0] and distance[1] < SAME_PLACEMENT[1]


def refine_rounds(
    clouds: IcpClouds,
    frame: KinectFrame,
    laser: np.ndarray,
    cfg: AlignConfig,
    t_kl: np.ndarray,
    res: Any,
) -> Tuple[np.ndarray, Any]:
    """``cfg.refine_rounds`` pyramids ``cfg.refine_voxel_sizes_m`` on the points away from the
    cells only one sensor saw (:func:`rangefuse.fusion.regions.one_sided_cells`), each from the
    last; a round that cannot start (under 100 points kept, or no iteration) ends them."""
    t_gk = frame.t_ground_kinect
    grid = frame.grid
    # the averaged Kinect points' cells (they move with nothing: once for every round)
    kin_cells = grid.index(clouds.kinect, t_gk @ _inv(clouds.t_pca_kinect), clouds.num_threads)
    for _ in range(cfg.refine_rounds):
        bad, las_idx = one_sided_cells(
            frame, laser, t_gk @ t_kl, cfg.refine_hole_margin_m, clouds.num_threads
        )
        ks = ~grid.lookup(bad, kin_cells)
        if ks.sum() < 100 or np.sum(~grid.lookup(bad, las_idx)) < 100:
            break
        t_new, res_new = icp_pyramid(
            clouds, cfg, t_kl, cfg.refine_voxel_sizes_m,
            cfg.refine_max_correspondence_distance_m, (grid, bad, t_gk, ks),
        )  # fmt: skip
        if not res_new.converged and res_new.iterations == 0:
            break
        t_kl, res = t_new, res_new
    return t_kl, res


def align_clouds(
    laser: np.ndarray,
    frame: KinectFrame,
    starts: List[Hypothesis],
    cfg: AlignConfig,
    *,
    num_threads: Optional[int] = None,
    scorer: Optional[Scorer] = None,
) -> Alignment:
    """ICP of the laser cloud onto the Kinect's, from the best of ``starts``, then refined.

    Parameters
    ----------
    laser : (L, 3) float64, metres, laser frame
    frame : KinectFrame
    starts : list of Hypothesis
        The candidate starts, the likelier first (:func:`rangefuse.fusion.hypotheses`).
    cfg : AlignConfig
        (the refinement rounds' one-sided cells are drawn on ``frame.grid``)
    num_threads : int, optional
    scorer : callable ((4, 4), float) -> SurfaceScore, optional
        The trust measure the starts are ranked by (see :func:`best_start`).

    Returns
    -------
    Alignment
    """
    clouds = icp_clouds(laser, frame.points, cfg, starts[0].t_kinect_laser, num_threads)
    t_kl, res, name, cands = best_start(clouds, frame, laser, starts, cfg, scorer)
    if len(starts) > 1:
        # The laser is averaged on the Kinect's voxel grid as the first start placed it: once
        # the best start is known, on the grid as its first pass places it.
        clouds = icp_clouds(laser, frame.points, cfg, t_kl, num_threads)
    base = clouds.voxel_m
    finer = bool(base) and min(cfg.voxel_sizes_m, default=0.0) > base

    def fine_pass(t_kl: np.ndarray) -> Tuple[np.ndarray, Any]:
        """The first pass's last step at the finest voxel, on all points."""
        return icp_pyramid(clouds, cfg, t_kl, [base], cfg.max_correspondence_distance_m)

    if cfg.refine_rounds > 0 and finer and not res.converged and res.iterations > 0:
        # The coarse pass crept to its iteration cap (seed 7 of the simulated scenes at 8 mm):
        # finish it at the finest voxel before refining.
        t_kl, res = fine_pass(t_kl)
        finer = False
    if not (cfg.refine_rounds > 0 and res.converged):
        return Alignment(t_kl, res, name, cands)
    t_ref, res_ref = refine_rounds(clouds, frame, laser, cfg, t_kl, res)
    if res_ref.converged or not finer:
        return Alignment(t_ref, res_ref, name, cands)
    # The refinement crept (no convergence) from the coarse pass: take the first pass down to
    # the finest voxel on all points, as a better start, and refine again.
    t_fine, res_fine = fine_pass(t_kl)
    if res_fine.converged:
        return Alignment(*refine_rounds(clouds, frame, laser, cfg, t_fine, res_fine), name, cands)
    return Alignment(t_ref, res_ref, name, cands)


__all__ = [
    "Alignment",
    "IcpClouds",
    "align_clouds",
    "REFINED_STARTS",
    "START_TOLERANCE",
    "best_start",
    "finest_voxel",
    "icp_clouds",
    "icp_level",
    "icp_pyramid",
    "laser_fitness",
    "refine_rounds",
]
