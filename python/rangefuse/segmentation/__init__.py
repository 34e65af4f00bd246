"""RGB-D segmentation: a local Gaussian mixture under convex relaxation, with a bias field and an
edge term (section 2.2 of the terrain paper).

The model (Singh et al. 2015, eqs. (1)-(15), made consistent): the pixel values ``f`` (grey,
colour, or colour plus a depth-derived channel) are a mixture of ``K`` Gaussians whose means
are multiplied, on the colour channels, by a smooth non-negative bias field ``b`` (non-uniform
lighting, ``f = b g``: Li et al. 2008 / 2011), fitted in local windows weighted by a Gaussian
``G`` of width ``sigma_px``. The log-sum lemma (eq. (3), whose ``beta - alpha`` is a typo for
``beta - log alpha``) turns the likelihood into an energy over soft memberships ``v`` on the
simplex and the parameters (weights, means, covariances, bias); an edge-weighted regulariser
``R(v)`` (eq. (12), Wang et al. 2009) with ``e = 1/(1 + |grad G*f| / kappa)`` weighed by
``lambda`` smooths the memberships away from edges. The energy is minimised by alternating
exact block steps, V (a softmax), W, M, S (closed forms) and B (``b = G*num / G*den``), each of
which cannot raise it; iteration stops on the paper's relative criterion
``(L_t - L_{t+1})^2 < delta L_t^2`` (its scale floored at one nat per pixel), or when a sweep
changes fewer than ``min_label_change`` of the hard labels, or at ``max_iterations``.

Where this differs from the paper's text, and why:

- eq. (8)'s Gaussian has mean ``b(y) mu_i`` (the paper drops the bias there), and eq. (11) is
  replaced by the consistent expansion ``d_i(x) = sum_y G(y - x) (f(x) - b(y) mu_i)^2 /
  (2 sigma_i^2) + log(2 pi sigma_i^2) / 2``;
- ``R(v)`` is, by default, the symmetric form ``sum_i sum_xy sqrt(e(x)) k(x-y) sqrt(e(y))
  v_i(x) (1 - v_i(y))`` with a Gaussian neighbourhood kernel ``k`` of the spread and mass of the
  ``(2 eta + 1)^2`` box: it is concave, so the linearised V-step is a majorise-minimise step and
  the energy provably never rises. ``regularizer = "box"`` is the literal eq. (12);
- the Gaussian window of the data term and of the bias is applied at ``1/bias_downsample`` of
  the resolution as ``U G D`` with ``D`` the block mean and ``U = D^T`` scaled (replication):
  a symmetric operator with rows summing to 1, so the bias step stays the exact minimiser;
- the paper gives no initialisation, and under a strong lighting field the start decides the
  result: several deterministic starts (:mod:`.start`) are run on a coarse level, the lowest
  energy is kept, split-and-merge moves are tried on it, and the winner is refined at full
  resolution (:mod:`.solver`).

The package: :mod:`.config` (settings), :mod:`.features` (image and depth as feature planes),
:mod:`.filters` (the window, the regulariser, the edge indicator; OpenCV), :mod:`.start`
(the starts), :mod:`.steps` (the closed-form parameter and bias steps), :mod:`.solver` (the
alternation, the coarse level, :func:`segment`), :mod:`.result` (:class:`Segmentation`),
:mod:`.regions` (labels into the depth image, fine regions for the fusion). The per-pixel
arithmetic over the classes runs in the Rust core (``rangefuse._core``) in float32.

Depth enters as one more channel, never as raw depth (its noise grows with the square of the
range, so one variance per class does not fit it): as inverse depth (disparity-like, default),
as elevation above a fitted ground plane, or as given.
"""

from .config import SegmentationConfig, SegmentationWarning
from .regions import (
    FineRegionMask,
    SegmentRegion,
    elevation_threshold_mask,
    fine_regions_from_segmentation,
    labels_to_depth,
)
from .result import Segmentation, StartRecord
from .solver import segment

__all__ = [
    "FineRegionMask",
    "SegmentRegion",
    "Segmentation",
    "SegmentationConfig",
    "SegmentationWarning",
    "StartRecord",
    "elevation_threshold_mask",
    "fine_regions_from_segmentation",
    "labels_to_depth",
    "segment",
]
