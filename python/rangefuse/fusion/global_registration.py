"""Stage 3, the global registration: hypotheses of ``t_kinect_laser`` to start ICP from.

Three sources, none of which needs the clouds to share their extents or principal frames:

- **Elevation images** (:func:`elevation_hypotheses`). Terrain is 2.5D and both sensors see its
  ground. Levelled on its own ground plane (z = elevation, x-y on the plane), each cloud is a
  height field, and two levelled clouds of one terrain differ by a yaw about the vertical and an
  x-y offset only: the planes fix the tilt and the height. The core's
  :func:`rangefuse._core.register_elevation` finds yaw and offset by the masked normalised
  cross-correlation of the two elevation images over a full-circle yaw sweep. The correlation
  is blind to a constant offset of the elevations, so a laser whose plane is a box's top places
  as well; the height is then the median elevation difference over the cells both hold. The
  laser's up side comes from its relief (:func:`rangefuse.upside.choose_up`; its frame's origin
  says nothing: a scanner's frame may be anywhere), and both sides are tried when the relief
  cannot tell.
- **Local features** (:func:`feature_hypothesis`, FPFH + RANSAC, :func:`rangefuse.register`),
  for a laser scan with no ground of its own to level on (the fine regions only).
- **The paper's common frame** (:func:`pca_hypotheses`): the laser's principal frame onto the
  Kinect's, or onto that of the Kinect's fine regions.

:func:`hypotheses` returns them as a :class:`Hypotheses` list of named :class:`Hypothesis`;
:func:`rangefuse.fusion.alignment.align_clouds` refines each by ICP and scores it by the trust
measure (:func:`rangefuse.fusion.trust.surface_score`), and keeps the best.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ..errors import InvalidInputError, RegistrationError
from ..geometry import apply_transform as _transform
from ..geometry import invert_transform as _inv
from ..ground import GroundConfig, fit_ground_plane
from ..upside import choose_up
from .config import AlignConfig
from .inputs import rms_size
from .kinect_frame import KinectFrame


@dataclass(frozen=True)
class Hypothesis:
    """A named candidate ``t_kinect_laser``, computed when first asked for.

    Attributes
    ----------
    name : str
        Where it comes from ("pca", "pca_fine", "identity", "given", ...): the report names it.
    compute : callable () -> (4, 4) float64
        Makes the transform (laser points, metres, into the Kinect frame, metres); a hypothesis
        that is not needed (an earlier one converged) is never computed.
    """

    name: str
    compute: Callable[[], np.ndarray] = field(repr=False, compare=False)
    _cache: Dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def fixed(cls, name: str, t_kinect_laser: np.ndarray) -> Hypothesis:
        """A hypothesis whose transform is known already."""
        t = np.asarray(t_kinect_laser, dtype=np.float64)
        return cls(name, lambda: t)

    @property
    def t_kinect_laser(self) -> np.ndarray:
        """The ``(4, 4)`` float64 transform (computed once)."""
        if "t" not in self._cache:
            self._cache["t"] = np.asarray(self.compute(), dtype=np.float64)
        return self._cache["t"]


def pca_hypotheses(
    laser: np.ndarray, kinect: np.ndarray, kinect_fine: Optional[np.ndarray] = None
) -> List[Hypothesis]:
    """The paper's common frame: the laser's principal frame onto the Kinect's ("pca"), and,
    with ``kinect_fine`` (the Kinect's points in the fine regions, ``(F, 3)`` metres), onto
    theirs ("pca_fine"), the first when the laser cloud is under 0.75x the Kinect's size (a
    laser that scanned the fine regions only, the slow sensor where it is needed).

    Parameters
    ----------
    laser : (L, 3) float64, metres, laser frame
    kinect : (N, 3) float64, metres, Kinect frame
    kinect_fine : (F, 3) float64, optional

    Returns
    -------
    list of Hypothesis
        The likelier first.
    """
    from ..geometry import pca_align

    whole = Hypothesis("pca", lambda: pca_align(laser, kinect))
    if kinect_fine is None or not 100 <= len(kinect_fine) <= 0.9 * len(kinect):
        return [whole]
    fine = Hypothesis("pca_fine", lambda: pca_align(laser, kinect_fine))
    return [fine, whole] if rms_size(laser) < 0.75 * rms_size(kinect) else [whole, fine]


class Hypotheses(list):  # type: ignore[type-arg]
    """A list of :class:`Hypothesis`, with ``laser_up``: which rule chose the up side of the
    laser's ground plane (a dict as :meth:`rangefuse.upside.UpSide.as_dict`, empty when the
    laser was not levelled)."""

    laser_up: Dict[str, object]

    def __init__(self, items: Sequence[Hypothesis] = (), laser_up: Optional[dict] = None):
        super().__init__(items)
        self.laser_up = dict(laser_up or {})


#: The most points of each cloud the elevation images are made from (evenly spaced): about 4
#: per 5 mm cell (the finest image's) over a square metre.
ELEVATION_MAX_POINTS = 150_000


def yaw_offset(yaw: float, ox: float, oy: float) -> np.ndarray:
    """The (4, 4) transform of a turn by ``yaw`` (radians) about z and a shift by ``(ox, oy)``
    (metres) in x-y: a placement of one levelled cloud on another."""
    c, s = np.cos(yaw), np.sin(yaw)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    t[:2, 3] = [ox, oy]
    return t


def vertical_offset(fixed: np.ndarray, moving: np.ndarray, cell_m: float = 0.01) -> float:
    """The median elevation difference ``fixed - moving`` over the ``cell_m`` cells both clouds
    hold (``(N, 3)``, ``(M, 3)`` metres, levelled), metres; 0 when they share none."""
    lo = np.minimum(fixed[:, :2].min(axis=0), moving[:, :2].min(axis=0))
    hi = np.maximum(fixed[:, :2].max(axis=0), moving[:, :2].max(axis=0))
    cols = int((hi[0] - lo[0]) / cell_m) + 1
    rows = int((hi[1] - lo[1]) / cell_m) + 1
    if rows * cols > 50_000_000:
        return 0.0

    def means(p: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        ij = np.floor((p[:, :2] - lo) / cell_m).astype(np.int64)
        k = ij[:, 1] * cols + ij[:, 0]
        n = np.bincount(k, minlength=rows * cols)
        return n, np.bincount(k, weights=p[:, 2], minlength=rows * cols)

    (nf, sf), (nm, sm) = means(fixed), means(moving)
    both = (nf > 0) & (nm > 0)
    if not both.any():
        return 0.0
    return float(np.median(sf[both] / nf[both] - sm[both] / nm[both]))


def laser_levellings(
    laser: np.ndarray, cfg: GroundConfig
) -> Tuple[List[Tuple[str, np.ndarray]], dict, float]:
    """The laser's ground frame(s): ``[(name, t_ground_laser)]`` (one, or both up sides when its
    relief cannot tell), which rule decided (a dict), and the plane's inlier share.

    Parameters
    ----------
    laser : (L, 3) float64, metres, laser frame
    cfg : GroundConfig
        The plane fit's settings (its stated up and sensor belong to the Kinect and are not used).
    """
    plain = GroundConfig(
        method="ransac", inlier_distance_m=cfg.inlier_distance_m, iterations=cfg.iterations,
        sample_size=cfg.sample_size, seed=cfg.seed,
    )  # fmt: skip
    plane = fit_ground_plane(laser, plain, name="laser")
    up = choose_up(
        laser, plane.normal, plane.offset_m, relief_m=2.0 * cfg.inlier_distance_m, name="laser",
        origin_may_be_sensor=False, allow_both=True,
    )  # fmt: skip
    t_gl = plane.t_ground_kinect
    turn = np.diag([1.0, -1.0, -1.0, 1.0])  # half a turn about the plane's x: the other side up
    if up.rule == "both tried":
        return (
            [("elevation", t_gl), ("elevation (laser turned over)", turn @ t_gl)],
            (up.as_dict()),
            plane.inlier_fraction,
        )
    return [("elevation", turn @ t_gl if up.flip else t_gl)], up.as_dict(), plane.inlier_fraction


def elevation_hypotheses(
    frame: KinectFrame,
    laser: np.ndarray,
    levellings: Sequence[Tuple[str, np.ndarray]],
    *,
    per_side: int = 3,
    min_overlap: float = 0.3,
    num_threads: Optional[int] = None,
) -> List[Hypothesis]:
    """Starts from the elevation images of the levelled clouds (see the module docs).

    Parameters
    ----------
    frame : KinectFrame
        The Kinect, levelled on its ground plane (``frame.points_ground``).
    laser : (L, 3) float64, metres, laser frame
    levellings : list of (name, (4, 4) float64)
        The laser's ground frame(s) (:func:`laser_levellings`).
    per_side : int
        Per levelling, the most placements kept (the best local maxima over the yaw circle).
    min_overlap : float
        Least share of the laser's cells the Kinect's image must hold at a placement.
    num_threads : int, optional

    Returns
    -------
    list of Hypothesis
        The best correlation first; empty where the images share no relief.
    """
    from .. import _core

    kin_g = frame.points_ground
    fixed = np.ascontiguousarray(kin_g[:: max(1, len(kin_g) // ELEVATION_MAX_POINTS)])
    lsub = laser[:: max(1, len(laser) // ELEVATION_MAX_POINTS)]
    inv_gk = _inv(frame.t_ground_kinect)
    found: List[Tuple[float, Hypothesis]] = []
    for name, t_gl in levellings:
        moving = np.ascontiguousarray(_transform(t_gl, lsub))
        rows = np.asarray(
            _core.register_elevation(
                fixed,
                moving,
                hypotheses=per_side,
                min_overlap=min_overlap,
                num_threads=num_threads,
            )  # fmt: skip
        )
        for yaw, ox, oy, _ncc, _overlap, score in rows.reshape(-1, 6):
            t2 = yaw_offset(float(yaw), float(ox), float(oy))
            t2[2, 3] = vertical_offset(fixed, _transform(t2, moving))
            found.append((float(score), Hypothesis.fixed(name, inv_gk @ t2 @ t_gl)))
    found.sort(key=lambda x: -x[0])
    return [h for _, h in found]


def feature_hypothesis(
    laser: np.ndarray, kinect: np.ndarray, num_threads: Optional[int] = None
) -> List[Hypothesis]:
    """FPFH + RANSAC (:func:`rangefuse.register`) of the laser onto the Kinect: one hypothesis,
    or none when the features cannot vouch for one (the error's words are not needed: the
    hypotheses are scored by the trust measure anyway).

    Parameters
    ----------
    laser : (L, 3) float64, metres, laser frame
    kinect : (N, 3) float64, metres, Kinect frame
    """
    from ..global_registration import register

    try:
        r = register(laser, kinect, num_threads=num_threads)
    except (RegistrationError, InvalidInputError):
        return []
    return [Hypothesis.fixed("fpfh", np.asarray(r.t_target_source, dtype=np.float64))]


def hypotheses(
    laser: np.ndarray,
    frame: KinectFrame,
    cfg: AlignConfig,
    kinect_fine: Optional[np.ndarray] = None,
    ground: Optional[GroundConfig] = None,
    num_threads: Optional[int] = None,
) -> Hypotheses:
    """The candidate ``t_kinect_laser`` to start ICP from, as ``cfg.initial`` asks: "global"
    (the elevation images', then FPFH + RANSAC's where the laser has no ground of its own or
    the images give nothing, then the paper's PCA frame), "pca" (the PCA frame only), the
    identity, or the given ``cfg.init``.

    Parameters
    ----------
    laser : (L, 3) float64, metres, laser frame
    frame : KinectFrame
    cfg : AlignConfig
    kinect_fine : (F, 3) float64, optional
        The Kinect's points in the fine regions.
    ground : GroundConfig, optional
        The plane fit's settings, for the laser's ground (defaults); with its method "camera"
        (not terrain) only the PCA frame is tried.
    num_threads : int, optional

    Returns
    -------
    Hypotheses
    """
    if cfg.initial == "identity":
        return Hypotheses([Hypothesis.fixed("identity", np.eye(4))])
    if cfg.initial == "given":
        if cfg.init is None:
            raise InvalidInputError('`align.init` must be given when `align.initial` = "given"')
        from .._validate import as_matrix4

        t = as_matrix4(np.asarray(cfg.init, float), "align.init")
        return Hypotheses([Hypothesis.fixed("given", t)])
    pca = pca_hypotheses(laser, frame.points, kinect_fine)
    if cfg.initial == "pca" or (ground is not None and ground.method == "camera"):
        # no ground plane ("camera": a scan that is not terrain): nothing to level on
        return Hypotheses(pca)
    levels, laser_up, inliers = laser_levellings(laser, ground or GroundConfig())
    out = elevation_hypotheses(frame, laser, levels, num_threads=num_threads)
    # A laser whose plane holds under a third of its points has no ground of its own to level
    # on (a scan of the objects only): its elevation image is the objects' tops, not a height
    # field over a shared ground, and local features are the other way to place it.
    if not out or inliers < 1.0 / 3.0:
        out += feature_hypothesis(laser, frame.points, num_threads)
    return Hypotheses(out + pca, laser_up)


__all__ = [
    "Hypotheses",
    "Hypothesis",
    "elevation_hypotheses",
    "feature_hypothesis",
    "hypotheses",
    "laser_levellings",
    "pca_hypotheses",
    "vertical_offset",
    "yaw_offset",
]
