"""The segmentation's settings (``rangefuse segment``, :func:`rangefuse.segment`) and its
warning class."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

from .. import config as _config
from ..config import setting

__all__ = ["STARTS", "SegmentationConfig", "SegmentationWarning"]

# The starts :func:`rangefuse.segment` can try (see :mod:`rangefuse.segmentation.start`).
STARTS = ("homomorphic", "log_highpass", "chromaticity", "kmeans")


class SegmentationWarning(UserWarning):
    """The segmentation ran, but its input or result deserves a look (e.g. a constant image)."""


@_config.register("segment")
@dataclass(frozen=True)
class SegmentationConfig(_config.Settings):
    """Settings of the RGB-D segmentation (rangefuse segment / rangefuse.segment)."""

    n_classes: int = setting(4, "Number of classes K (the paper's N).", minimum=1)
    covariance: str = setting(
        "diagonal", "Covariance of each class over the channels.", choices=("diagonal", "full")
    )
    sigma_px: float = setting(
        16.0, "Width (standard deviation) of the local Gaussian window G of the data term and\n"
        "of the bias field, pixels: small follows the bias closely but lets it absorb objects.",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    bias_downsample: int = setting(
        4, "The window G is applied at 1/this of the resolution (block mean, blur, replicate:\n"
        "a symmetric operator); 1 = full resolution. Lowered to a divisor of the image size.",
        minimum=1,
    )  # fmt: skip
    bias: bool = setting(True, "Estimate the multiplicative bias field (false: b = 1).")
    regularizer: str = setting(
        "gaussian", "gaussian: the symmetric edge term with a Gaussian neighbourhood kernel\n"
        "(the energy provably never rises). box: the paper's eq. (12) literally.",
        choices=("gaussian", "box"),
    )  # fmt: skip
    eta_px: int = setting(1, "Neighbourhood radius eta of the edge term, pixels.", minimum=1)
    lam: float = setting(
        0.3, "lambda of eq. (13), weight of the edge term (0 = none).", minimum=0.0
    )
    edge_sigma_px: float = setting(
        1.0, "Width of the Gaussian G_sigma* of the edge indicator, pixels.",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    edge_percentile: float = setting(
        99.0, "kappa = this percentile of |grad G*f|: e = 1 / (1 + |grad G*f| / kappa) (90 made\n"
        "e small over noisy flat areas: Dice 0.57-0.96 against 0.96-0.99 on synthetic cases).",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    max_iterations: int = setting(200, "Cap on the alternating sweeps.", minimum=1)
    delta: float = setting(
        1e-8, "Stop when (L_t - L_t+1)^2 < delta * max(|L_t|, pixels)^2 (the paper's criterion\n"
        "with its scale floored at one nat per pixel).", minimum=0.0,
    )  # fmt: skip
    min_label_change: float = setting(
        0.001, "Also stop when a sweep changes the hard label of fewer than this share of the\n"
        "pixels (0 = only the energy criterion).", minimum=0.0, maximum=1.0,
    )  # fmt: skip
    warmup_iterations: int = setting(
        5, "Sweeps with tied covariances and uniform weights before they are freed (guards\n"
        "against a class collapsing early).", minimum=0,
    )  # fmt: skip
    init: str = setting(
        "multi", "multi: try every start of `starts` on the coarse level, keep the lowest\n"
        "energy. Or one start alone: homomorphic (bias exp(G_s0 * log grey), then k-means on\n"
        "the corrected features), log_highpass (the same at s0 / 3), chromaticity (k-means on\n"
        "(r, g) / (r + g + b): blind to the lighting), kmeans (the raw features).",
        choices=("multi",) + STARTS,
    )  # fmt: skip
    starts: Tuple[str, ...] = setting(
        STARTS, "The starts `init = multi` tries (chromaticity only on colour images).",
    )  # fmt: skip
    coarse_width_px: int = setting(
        160, "Columns of the coarse level the starts run on (the image averaged; window and\n"
        "bias grid scaled alike); 0 = none. Images under 1.5 times as wide have none.",
        minimum=0,
    )  # fmt: skip
    coarse_iterations: int = setting(
        15, "Sweeps of each start (and of each split-and-merge move) on the coarse level.",
        minimum=1,
    )  # fmt: skip
    split_merge_rounds: int = setting(
        1, "Rounds of split-and-merge moves (merge the two closest classes, split a broad\n"
        "one; kept when the energy falls) on the best start, 3 classes or more; 0 = none.",
        minimum=0,
    )  # fmt: skip
    split_merge_trials: int = setting(
        3, "Moves tried per round.", minimum=1,
    )  # fmt: skip
    init_bias_scale: float = setting(
        0.25, "s0 of the homomorphic start, as a fraction of the image width.",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    seed: int = setting(0, "Seed of the k-means++ start (the result is deterministic).")
    init_smooth: float = setting(
        0.003125, "Without a coarse level, the starts' k-means runs on the features blurred by\n"
        "a Gaussian of this width, as a fraction of the image width (none below 1 px): less\n"
        "noise in the start; the iterations see the raw image.", minimum=0.0,
    )  # fmt: skip
    init_em_iterations: int = setting(
        0, "EM iterations of a plain diagonal GMM on the k-means sample before the labels are\n"
        "taken (0 = k-means labels). Off: on the synthetic cases it helped nowhere.",
        minimum=0,
    )  # fmt: skip
    kmeans_restarts: int = setting(
        8,
        "k-means++ restarts of each start; the lowest inertia wins (with 2, the start chosen\n"
        "on a real frame depended on the seed: 0.72 agreement between seeds; with 8, 1.0).",
        minimum=1,
    )
    kmeans_sample: int = setting(
        40000,
        "Pixels k-means is fitted on (a seeded sample; all are then assigned). Smaller\n"
        "samples make the start, and so the result, depend on the seed (8000: 0.70 agreement\n"
        "between seeds on the TUM frame; 40000: 0.99).",
        minimum=1,
    )
    variance_floor: float = setting(
        1e-4, "Least variance of a class on a channel, as a fraction of that channel's variance\n"
        "over the image (eigenvalue floor with full covariances).",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    depth_channel: str = setting(
        "inverse_depth", "How a depth map enters: inverse_depth (1/z), elevation (above a\n"
        "RANSAC ground plane; needs the depth intrinsics), given (the array is the channel).",
        choices=("inverse_depth", "elevation", "given"),
    )  # fmt: skip
    depth_scale: float = setting(
        1.0, "Multiplies the depth values into metres (0.001 for millimetre PNGs).",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    num_threads: Optional[int] = setting(
        None, "Threads of the core's kernels (unset: all cores).", minimum=1
    )

    def __post_init__(self) -> None:
        bad = [s for s in self.starts if s not in STARTS]
        if bad or not self.starts:
            raise ValueError(
                f"`starts` must be a non-empty list of {list(STARTS)}, got {list(self.starts)}"
            )
