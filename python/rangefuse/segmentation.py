"""RGB-D segmentation: a local Gaussian mixture under convex relaxation, with a bias field and an
edge term (section 2.2 of the terrain paper).

The model (Singh et al. 2015, eqs. (1)-(15); made consistent in
``../shared/notes/gmm-segmentation.md``, sections 1-4): the pixel values ``f`` (grey, colour, or
colour plus a depth-derived channel) are a mixture of ``K`` Gaussians whose means are
multiplied, on the colour channels, by a smooth non-negative bias field ``b`` (non-uniform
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
  replaced by the consistent expansion of the note's section 1;
- ``R(v)`` is, by default, the symmetric form ``sum_i sum_xy sqrt(e(x)) k(x-y) sqrt(e(y))
  v_i(x) (1 - v_i(y))`` with a Gaussian neighbourhood kernel ``k`` of the spread and mass of the
  ``(2 eta + 1)^2`` box: it is concave, so the linearised V-step is a majorise-minimise step and
  the energy provably never rises (the note's section 2). ``regularizer = "box"`` is the
  literal eq. (12) (no such guarantee, though the note never saw the energy rise);
- the Gaussian window of the data term and of the bias is applied at ``1/bias_downsample`` of
  the resolution as ``U G D`` with ``D`` the block mean and ``U = D^T`` scaled (replication):
  a symmetric operator with rows summing to 1, so the bias step stays the exact minimiser
  while the filters cost a sixteenth (the bias is smooth at ``sigma_px`` = 16 anyway);
- initialisation (the note's section 4): a homomorphic estimate of the bias
  (``exp(G_s0 * log grey)``, ``s0`` a quarter of the width), then k-means on the standardised,
  bias-corrected features; the plain k-means start is ``init = "kmeans"``.

The per-pixel arithmetic over the classes runs in the Rust core (``rangefuse._core``,
``rust/rangefuse-core/src/segment.rs``) in float32; the filters run in OpenCV.

Depth enters as one more channel, never as raw depth (its noise grows with the square of the
range, so one variance per class does not fit it): as inverse depth (disparity-like, default),
as elevation above a fitted ground plane, or as given. :func:`labels_to_depth` maps a
segmentation of the colour image into the depth image, :func:`fine_regions_from_segmentation`
turns it into the fine-region mask of :func:`rangefuse.fuse` and the regions the laser scanner
should scan.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple, Union

import numpy as np

from . import _core
from . import config as _config
from ._validate import check_num_threads
from .config import setting
from .errors import DegenerateInputError, InvalidInputError, InvalidTypeError
from .geometry import apply_transform

__all__ = [
    "FineRegionMask",
    "SegmentRegion",
    "Segmentation",
    "SegmentationConfig",
    "SegmentationWarning",
    "fine_regions_from_segmentation",
    "labels_to_depth",
    "segment",
]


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
        "homomorphic", "homomorphic: bias start exp(G_s0 * log grey), then k-means on the\n"
        "corrected, standardised features. kmeans: k-means on the raw standardised features.",
        choices=("homomorphic", "kmeans"),
    )  # fmt: skip
    init_bias_scale: float = setting(
        0.25, "s0 of the homomorphic start, as a fraction of the image width.",
        minimum=0.0, exclusive_minimum=True,
    )  # fmt: skip
    seed: int = setting(0, "Seed of the k-means++ start (the result is deterministic).")
    init_smooth: float = setting(
        0.003125, "The k-means start runs on the features blurred by a Gaussian of this width,\n"
        "as a fraction of the image width (2 px at 640; none below 1 px): less noise in the start\n"
        "(on the 640x480 benchmark frame the start lost a class without it); the\n"
        "iterations see the raw image.", minimum=0.0,
    )  # fmt: skip
    init_em_iterations: int = setting(
        0, "EM iterations of a plain diagonal GMM on the k-means sample before the labels are\n"
        "taken (0 = k-means labels). Off: on the synthetic cases it helped nowhere.",
        minimum=0,
    )  # fmt: skip
    kmeans_restarts: int = setting(
        2, "k-means++ restarts; the lowest inertia wins.",
        minimum=1,
    )
    kmeans_sample: int = setting(
        40000, "Pixels k-means is fitted on (a seeded sample; all are then assigned). Smaller\n"
        "samples make the start, and so the result, depend on the seed (8000: 0.70 agreement\n"
        "between seeds on the TUM frame; 40000: 0.99).", minimum=1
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


# --------------------------------------------------------------------------------------------
# the result


@dataclass(frozen=True)
class Segmentation:
    """The result of :func:`segment`.

    Attributes
    ----------
    labels : (H, W) int32
        The class of each pixel (the arg-max of the memberships), ``0 .. K-1``, ordered by the
        class's mean brightness (bias-corrected); -1 where the pixel was excluded (no depth
        reading, outside ``mask``).
    memberships : (H, W, K) float32
        The soft memberships ``v`` (each pixel on the simplex; 0 where excluded).
    bias_field : (H, W) float32
        The multiplicative bias ``b`` of the colour channels (mean 1 over the included pixels;
        1 where not estimated).
    means : (K, C) float64
        The class means of the bias-free image ``g`` (``f ~ b g`` on the colour channels), in
        the units of the features (colour in [0, 1] for 8/16-bit images; depth channel as
        :attr:`channels` says).
    covariances : (K, C, C) float64
        The class covariances (diagonal matrices with ``covariance = "diagonal"``).
    weights : (K,) float64
        The mixture weights.
    energy : (T,) float64
        The energy ``L`` of eq. (13), nats, after initialisation and after each sweep; it never
        rises. ``energy[-1]`` is the energy of the returned state.
    iterations : int
        Sweeps run (``len(energy) - 1``).
    converged : bool
        The relative energy criterion was met (else the iteration cap was hit).
    channels : tuple of str
        The feature channels, e.g. ``("r", "g", "b", "inverse_depth")``.
    mask : (H, W) bool
        The included pixels.
    edge : (H, W) float32
        The edge indicator ``e`` in [0, 1] (small on edges).
    config : SegmentationConfig
    timings_s : dict of str -> float
    """

    labels: np.ndarray
    memberships: np.ndarray
    bias_field: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    weights: np.ndarray
    energy: np.ndarray
    iterations: int
    converged: bool
    channels: Tuple[str, ...]
    mask: np.ndarray
    edge: np.ndarray
    config: SegmentationConfig
    timings_s: Dict[str, float]

    @property
    def n_classes(self) -> int:
        """K."""
        return int(self.memberships.shape[2])

    def label_image(self) -> np.ndarray:
        """The label map in colour (the paper's Fig. 2(c)), ``(H, W, 3)`` uint8 RGB; excluded
        pixels black."""
        return _label_colours(self.labels, self.n_classes)

    def contour_image(self, image: np.ndarray) -> np.ndarray:
        """The class boundaries drawn over ``image`` (the paper's Fig. 2(b), its "active
        contour map"), ``(H, W, 3)`` uint8 RGB."""
        return _contour_overlay(image, self.labels)

    def summary(self) -> Dict[str, Any]:
        """Plain numbers for a report: iterations, energies, class sizes and parameters."""
        inc = self.labels >= 0
        counts = np.bincount(self.labels[inc], minlength=self.n_classes)
        return {
            "n_classes": self.n_classes,
            "channels": list(self.channels),
            "iterations": self.iterations,
            "converged": self.converged,
            "energy_initial": float(self.energy[0]),
            "energy_final": float(self.energy[-1]),
            "energy": self.energy.tolist(),
            "pixels_included": int(inc.sum()),
            "class_pixels": counts.tolist(),
            "weights": self.weights.tolist(),
            "means": self.means.tolist(),
            "variances": np.diagonal(self.covariances, axis1=1, axis2=2).tolist(),
            "bias_min": float(self.bias_field[inc].min()) if inc.any() else None,
            "bias_max": float(self.bias_field[inc].max()) if inc.any() else None,
        }

    def save_figures(self, image: np.ndarray, out_dir: Union[str, Path]) -> Dict[str, Path]:
        """Write ``label_map.png`` (the colour label map), ``contours.png`` (the boundaries
        over the image) and ``segmentation.png`` (image, contours, labels, bias field side by
        side), atomically. Returns the paths by name."""
        from .figures import _pyplot, save_figure
        from .io import write_png

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {
            "label_map.png": write_png(
                out / "label_map.png", self.label_image()[..., ::-1].copy()
            ),
            "contours.png": write_png(
                out / "contours.png", self.contour_image(image)[..., ::-1].copy()
            ),
        }
        plt = _pyplot()
        h, w = self.labels.shape
        fig, axes = plt.subplots(1, 4, figsize=(16, 4.2 * h / w + 0.5))
        axes[0].imshow(_display_rgb(image))
        axes[0].set_title("(a) image", fontsize=10)
        axes[1].imshow(self.contour_image(image))
        axes[1].set_title("(b) contour map", fontsize=10)
        axes[2].imshow(self.label_image())
        axes[2].set_title(f"(c) {self.n_classes} classes", fontsize=10)
        im = axes[3].imshow(np.where(self.mask, self.bias_field, np.nan), cmap="magma")
        axes[3].set_title("bias field b", fontsize=10)
        fig.colorbar(im, ax=axes[3], shrink=0.8)
        for ax in axes:
            ax.set_xticks([])
            ax.set_yticks([])
        paths["segmentation.png"] = save_figure(fig, out / "segmentation.png")
        return paths


# 12 distinct colours (RGB) for the label maps.
_PALETTE = np.array(
    [
        [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
        [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207],
        [255, 255, 255], [90, 90, 20],
    ],
    dtype=np.uint8,
)  # fmt: skip


def _label_colours(labels: np.ndarray, k: int) -> np.ndarray:
    pal = _PALETTE[np.arange(max(k, 1)) % len(_PALETTE)]
    out = np.zeros(labels.shape + (3,), dtype=np.uint8)
    inc = labels >= 0
    out[inc] = pal[labels[inc]]
    return out


def _display_rgb(image: np.ndarray) -> np.ndarray:
    """An image as 8-bit RGB for display (grey replicated, floats scaled by their max)."""
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.dtype == np.uint8:
        img = a
    elif a.dtype == np.uint16:
        img = (a >> 8).astype(np.uint8)
    else:
        af = np.nan_to_num(a.astype(np.float64))
        hi = float(af.max()) if af.size else 1.0
        scale = 255.0 if hi <= 1.0 else 255.0 / hi
        img = np.clip(af * scale, 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return img


def _contour_overlay(image: np.ndarray, labels: np.ndarray) -> np.ndarray:
    out = _display_rgb(image).copy()
    lab = labels
    edge = np.zeros(lab.shape, dtype=bool)
    edge[:, 1:] |= lab[:, 1:] != lab[:, :-1]
    edge[1:, :] |= lab[1:, :] != lab[:-1, :]
    out[edge] = (255, 0, 0)
    return out


# --------------------------------------------------------------------------------------------
# inputs


def _as_features(image: Any) -> Tuple[np.ndarray, Tuple[str, ...]]:
    """The image as ``(H, W, C)`` float32 (8-bit /255, 16-bit /65535, floats as they are)."""
    if not isinstance(image, np.ndarray):
        raise InvalidTypeError(f"`image` must be a numpy array, got {type(image).__name__}")
    if image.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise InvalidTypeError(
            f"`image` must be uint8, uint16, float32 or float64, got dtype {image.dtype}"
        )
    if image.ndim == 2:
        img = image[..., None]
    elif image.ndim == 3 and image.shape[2] in (1, 3):
        img = image
    else:
        raise InvalidInputError(
            f"`image` must be (H, W) grey or (H, W, 3) colour (or (H, W, 1)), got shape "
            f"{image.shape}" + (" (drop the alpha channel)" if image.ndim == 3 and
                                image.shape[2] == 4 else "")
        )  # fmt: skip
    if img.shape[0] < 2 or img.shape[1] < 2:
        raise InvalidInputError(f"`image` must be at least 2 x 2 pixels, got {image.shape}")
    if img.dtype == np.uint8:
        f = img.astype(np.float32) * np.float32(1 / 255)
    elif img.dtype == np.uint16:
        f = img.astype(np.float32) * np.float32(1 / 65535)
    else:
        f = img.astype(np.float32)
        if not np.all(np.isfinite(f)):
            bad = np.argwhere(~np.isfinite(f))[0]
            raise InvalidInputError(
                f"`image` has a non-finite value (NaN or inf) at pixel (row {bad[0]}, col "
                f"{bad[1]})"
            )
    names = ("grey",) if f.shape[2] == 1 else ("r", "g", "b")
    return np.ascontiguousarray(f), names


def _depth_channel(
    depth: Any, shape: Tuple[int, int], cfg: SegmentationConfig, intrinsics: Any
) -> Tuple[np.ndarray, np.ndarray]:
    """(channel (H, W) float32, valid (H, W) bool) from a depth map."""
    if not isinstance(depth, np.ndarray):
        raise InvalidTypeError(f"`depth` must be a numpy array, got {type(depth).__name__}")
    if depth.dtype not in (np.uint16, np.float32, np.float64):
        raise InvalidTypeError(
            f"`depth` must be uint16, float32 or float64, got dtype {depth.dtype}"
        )
    if depth.ndim != 2:
        raise InvalidInputError(f"`depth` must be a 2-D (H, W) map, got shape {depth.shape}")
    if depth.shape != shape:
        raise InvalidInputError(
            f"`depth` has shape {depth.shape} but `image` is {shape}: register the depth map "
            "to the colour image first (or map the labels with labels_to_depth)"
        )
    d = depth.astype(np.float64)
    if np.isinf(d).any():
        raise InvalidInputError("`depth` holds inf: use 0 or NaN for pixels with no reading")
    mode = cfg.depth_channel
    if mode == "given":
        valid = np.isfinite(d)
        chan = np.where(valid, d, 0.0)
    else:
        z = d * cfg.depth_scale
        valid = np.isfinite(z) & (z > 0)
        if mode == "inverse_depth":
            chan = np.where(valid, 1.0 / np.where(valid, z, 1.0), 0.0)
        else:
            chan, valid = _elevation(np.where(valid, z, 0.0), intrinsics)
    if not valid.any():
        raise InvalidInputError("`depth` has no valid pixel (all 0, NaN or negative)")
    return chan.astype(np.float32), valid


def _elevation(z: np.ndarray, intrinsics: Any) -> Tuple[np.ndarray, np.ndarray]:
    """Elevation above the RANSAC ground plane of a depth map in metres, per pixel."""
    from .camera import as_intrinsics
    from .depth import depth_to_points
    from .ground import GroundConfig, fit_ground_plane

    if intrinsics is None:
        raise InvalidInputError(
            '`depth_channel` = "elevation" needs the depth camera\'s `intrinsics`'
        )
    k = as_intrinsics(intrinsics)
    pts, pix = depth_to_points(z, k)
    if pts.shape[0] < 3:
        raise InvalidInputError("`depth` has fewer than 3 valid pixels")
    ground = fit_ground_plane(pts, GroundConfig())
    elev = np.zeros(z.shape, dtype=np.float64)
    valid = np.zeros(z.shape, dtype=bool)
    elev[pix[:, 0], pix[:, 1]] = pts @ ground.normal + ground.offset_m
    valid[pix[:, 0], pix[:, 1]] = True
    return elev, valid


# --------------------------------------------------------------------------------------------
# filters (OpenCV)


class _Window:
    """The local window G as a symmetric linear operator ``U G_s D`` (see the module doc).

    ``down`` is ``D`` (the block mean), ``blur`` is ``G_s`` on the block grid, ``up`` is ``U``
    (replication); an image that is constant on the blocks (``U x``) is carried as ``x``, since
    ``D U = I``: the bias step's images live on the block grid."""

    def __init__(self, shape: Tuple[int, int], sigma_px: float, downsample: int) -> None:
        h, w = shape
        f = max(1, int(downsample))
        while f > 1 and (h % f or w % f or h // f < 2 or w // f < 2):
            f -= 1
        self.factor = f
        self.shape = shape
        self.small = (w // f, h // f)  # OpenCV's (width, height)
        self.sigma = sigma_px / f

    def down(self, u: np.ndarray) -> np.ndarray:
        import cv2

        if self.factor == 1:
            return u
        return cv2.resize(u, self.small, interpolation=cv2.INTER_AREA)

    def blur(self, small: np.ndarray) -> np.ndarray:
        import cv2

        return cv2.GaussianBlur(small, (0, 0), self.sigma, borderType=cv2.BORDER_REFLECT)

    def up(self, small: np.ndarray) -> np.ndarray:
        import cv2

        if self.factor == 1:
            return small
        return cv2.resize(small, (self.shape[1], self.shape[0]), interpolation=cv2.INTER_NEAREST)

    def __call__(self, u: np.ndarray) -> np.ndarray:
        return self.up(self.blur(self.down(u)))


class _Coupling:
    """The regulariser: coupling ``c_i`` at given memberships, and its constant."""

    def __init__(self, cfg: SegmentationConfig, edge: np.ndarray, mask: np.ndarray) -> None:
        self.kind = cfg.regularizer
        self.shape = mask.shape
        side = 2 * cfg.eta_px + 1
        self.mass = float(side * side)
        self.side = side
        m = mask.astype(np.float32)
        self.e = (edge * m).astype(np.float32)
        if self.kind == "gaussian":
            # The box's spread (variance (side^2 - 1) / 12 per axis) and mass |N|.
            self.sigma = math.sqrt((side * side - 1) / 12.0)
            self.s = np.sqrt(self.e).astype(np.float32)
            ks = self._k(self.s) * np.float32(self.mass)
            self.constant = float(np.sum(self.s.astype(np.float64) * ks))
            # c_i = 2 s |N| (k1 * (s v_i)), k1 the unit-mass kernel: the core multiplies by
            # 2 |N| s.
            self.scale: Optional[np.ndarray] = (np.float32(2.0 * self.mass) * self.s).ravel()
        else:
            bm = self._box(m)
            self.constant = float(np.sum(self.e.astype(np.float64) * bm))
            self.scale = None

    def _k(self, u: np.ndarray) -> np.ndarray:
        """The unit-mass Gaussian neighbourhood kernel."""
        import cv2

        r = max(1, math.ceil(3 * self.sigma))
        return cv2.GaussianBlur(u, (2 * r + 1, 2 * r + 1), self.sigma,
                                borderType=cv2.BORDER_REFLECT)  # fmt: skip

    def _box(self, u: np.ndarray) -> np.ndarray:
        import cv2

        return cv2.boxFilter(u, -1, (self.side, self.side), normalize=False,
                             borderType=cv2.BORDER_REFLECT)  # fmt: skip

    def __call__(self, v: np.ndarray) -> np.ndarray:
        """The coupling at memberships ``v`` (K, N) planes, before :attr:`scale` (float32,
        (K, N))."""
        out = np.empty_like(v)
        for i in range(v.shape[0]):
            vi = v[i].reshape(self.shape)
            if self.kind == "gaussian":
                out[i] = self._k(vi * self.s).ravel()
            else:
                out[i] = (self.e * self._box(vi) + self._box(vi * self.e)).ravel()
        return out


def _edge_indicator(
    planes: np.ndarray, mask: np.ndarray, sd: np.ndarray, cfg: SegmentationConfig
) -> np.ndarray:
    """``e = 1 / (1 + |grad G*f| / kappa)`` over the standardised channels (eq. (12));
    ``planes`` (C, H, W), ``sd`` each channel's standard deviation over the mask."""
    import cv2

    inc = mask
    g2 = np.zeros(mask.shape, dtype=np.float32)
    for c in range(planes.shape[0]):
        if sd[c] <= 0:
            continue
        blur = cv2.GaussianBlur(planes[c] * np.float32(1.0 / sd[c]), (0, 0), cfg.edge_sigma_px,
                                borderType=cv2.BORDER_REFLECT)  # fmt: skip
        gx = cv2.Sobel(blur, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
        gy = cv2.Sobel(blur, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
        g2 += gx * gx + gy * gy
    g = np.sqrt(g2)
    gi = g.ravel() if inc.all() else g[inc]
    kappa = float(np.percentile(gi, cfg.edge_percentile)) if gi.size else 0.0
    if kappa <= 0:
        return np.ones(mask.shape, dtype=np.float32)
    return (1.0 / (1.0 + g / np.float32(kappa))).astype(np.float32)


def _masked_moments(planes: np.ndarray, mask: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Mean and variance (population) of each plane of ``planes`` (C, H, W) over ``mask``
    (H, W) bool, float64 (OpenCV sums in double). The variance is taken about the mean, in a
    second pass (one pass, ``E[x^2] - E[x]^2``, leaves a rounding residue on a constant
    image, which must come out exactly constant)."""
    import cv2

    m8 = None if mask.all() else mask.astype(np.uint8)
    mean = np.empty(planes.shape[0])
    var = np.empty(planes.shape[0])
    for c in range(planes.shape[0]):
        mean[c] = float(cv2.meanStdDev(planes[c], mask=m8)[0][0, 0])
        sd = cv2.meanStdDev(planes[c] - np.float32(mean[c]), mask=m8)[1]
        var[c] = float(sd[0, 0]) ** 2
    return mean, var


# --------------------------------------------------------------------------------------------
# initialisation


def _homomorphic_bias(grey: np.ndarray, mask: np.ndarray, scale: float) -> np.ndarray:
    """``b0 = exp(G_s0 * (m log g) / G_s0 * m)``, mean 1 over the mask (note, section 4)."""
    import cv2

    h, w = grey.shape
    s0 = scale * w
    # The blur runs at about 1/8 of the size (b0 is very smooth), then is interpolated back.
    f = max(1, min(8, int(s0 // 4)))
    size = (max(2, w // f), max(2, h // f))
    m = mask.astype(np.float32)
    pos = grey[mask]
    floor = max(float(np.percentile(pos, 1)) * 0.5, 1e-4) if pos.size else 1e-4
    lg = np.log(np.maximum(grey, floor)).astype(np.float32) * m
    num = cv2.GaussianBlur(cv2.resize(lg, size, interpolation=cv2.INTER_AREA), (0, 0), s0 / f,
                           borderType=cv2.BORDER_REFLECT)  # fmt: skip
    den = cv2.GaussianBlur(cv2.resize(m, size, interpolation=cv2.INTER_AREA), (0, 0), s0 / f,
                           borderType=cv2.BORDER_REFLECT)  # fmt: skip
    ratio = np.where(den > 1e-6, num / np.maximum(den, 1e-6), 0.0).astype(np.float32)
    b = np.exp(cv2.resize(ratio, (w, h), interpolation=cv2.INTER_LINEAR)).astype(np.float32)
    mean = float(b[mask].mean()) if mask.any() else 1.0
    # Clipped: where the image is near 0 (a black region) the log mean says little about
    # the lighting, and an extreme start would only mislead k-means.
    return np.clip(b / np.float32(mean), 0.25, 4.0).astype(np.float32)


def _kmeans(
    x: np.ndarray, k: int, rng: np.random.Generator, restarts: int, iterations: int = 40
) -> np.ndarray:
    """k-means++ and Lloyd on ``x`` (n, d) through OpenCV's ``cv2.kmeans``; the best of
    ``restarts`` attempts, seeded from ``rng`` (OpenCV's generator of this thread is reseeded,
    so the result is deterministic). Returns the centres (k, d)."""
    import cv2

    cv2.setRNGSeed(int(rng.integers(2**31 - 1)))
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, iterations, 1e-6)
    _, _, centres = cv2.kmeans(
        np.ascontiguousarray(x, dtype=np.float32), k, None, criteria, max(restarts, 1),
        cv2.KMEANS_PP_CENTERS,
    )  # fmt: skip
    return np.asarray(centres, dtype=np.float64)


def _assign(x: np.ndarray, centres: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Nearest centre of each row and the squared distance to it."""
    # Explicit differences over the few channels: exact, and no BLAS call (whose thread
    # start-up dominated here: 22 ms per call on 40000 x 4 against 2 ms).
    k = centres.shape[0]
    d = np.zeros((x.shape[0], k))
    for j in range(k):
        for c in range(x.shape[1]):
            diff = x[:, c] - centres[j, c]
            d[:, j] += diff * diff
    lab = np.argmin(d, axis=1)
    return lab, np.take_along_axis(d, lab[:, None], axis=1)[:, 0]


def _gmm_labels(
    x: np.ndarray, sample: np.ndarray, centres: np.ndarray, iterations: int
) -> np.ndarray:
    """Labels of a plain diagonal GMM (EM on the sample, started from the k-means centres):
    unlike k-means it lets the classes differ in size and spread, so a large class (the
    ground) is not split to even out the clusters."""
    k, d = centres.shape
    lab, _ = _assign(sample, centres)
    var = np.ones((k, d))
    w = np.full(k, 1.0 / k)
    mu = centres.copy()
    for j in range(k):
        sel = lab == j
        if sel.sum() > d:
            var[j] = sample[sel].var(axis=0) + 1e-6
            w[j] = sel.mean()
    w = np.maximum(w, 1e-6)

    def log_post(z: np.ndarray) -> np.ndarray:
        lp = (
            np.log(w)[None, :]
            - 0.5 * np.sum(np.log(var), axis=1)[None, :]
            - 0.5 * (((z[:, None, :] - mu[None]) ** 2) / var[None]).sum(axis=2)
        )
        return lp

    for _ in range(iterations):
        lp = log_post(sample)
        lp -= lp.max(axis=1, keepdims=True)
        r = np.exp(lp)
        r /= r.sum(axis=1, keepdims=True)
        n = r.sum(axis=0) + 1e-12
        w = np.maximum(n / n.sum(), 1e-6)
        mu = (r.T @ sample) / n[:, None]
        var = (r.T @ (sample * sample)) / n[:, None] - mu * mu
        var = np.maximum(var, 1e-4)
    out = np.empty(x.shape[0], dtype=np.int64)
    step = 65536
    for a in range(0, x.shape[0], step):
        out[a : a + step] = np.argmax(log_post(x[a : a + step]), axis=1)
    return out


def _count_distinct(feat: np.ndarray, cap: int) -> int:
    rows = np.ascontiguousarray(feat).view(np.dtype((np.void, feat.dtype.itemsize * feat.shape[1])))
    return int(min(np.unique(rows.ravel()).size, cap))


# --------------------------------------------------------------------------------------------
# the parameter steps (closed forms of the note, sections 2-3)


@dataclass
class _Params:
    means: np.ndarray  # (K, C)
    covs: np.ndarray  # (K, C, C)
    weights: np.ndarray  # (K,)


def _terms(p: _Params, diagonal: bool) -> Dict[str, Any]:
    """The per-class terms the core reads: precisions, means, log normalisers."""
    k, c = p.means.shape
    prec = np.empty((k, c, c))
    logdet = np.empty(k)
    for i in range(k):
        if diagonal:
            var = np.diag(p.covs[i])
            prec[i] = np.diag(1.0 / var)
            logdet[i] = float(np.sum(np.log(2 * np.pi * var)))
        else:
            prec[i] = np.linalg.inv(p.covs[i])
            prec[i] = 0.5 * (prec[i] + prec[i].T)
            logdet[i] = float(np.linalg.slogdet(2 * np.pi * p.covs[i])[1])
    return {
        "diagonal": bool(diagonal),
        "precision": prec.ravel(),
        "means": p.means.ravel().astype(np.float64),
        "log_norm": 0.5 * logdet - np.log(p.weights),
    }


def _parameter_step(
    stats: np.ndarray,
    p: _Params,
    biased: np.ndarray,
    diagonal: bool,
    floors: np.ndarray,
    tied: bool,
) -> _Params:
    """W, M, S from the sufficient statistics (the exact block minimisers; tied covariances
    and uniform weights when ``tied``)."""
    k, c = p.means.shape
    cc = c * c
    n = stats[:, 0]
    ngb, ngb2 = stats[:, 1], stats[:, 2]
    fa = stats[:, 3 : 3 + cc].reshape(k, c, c)  # [i, d, c] = sum v f_d a_c
    ff = stats[:, 3 + cc :].reshape(k, c, c)
    total = float(n.sum())
    alive = n > 1e-6 * max(total, 1.0)
    # W: weights (uniform while tied); a class without pixels keeps a vanishing weight.
    if tied:
        weights = np.full(k, 1.0 / k)
    else:
        weights = np.maximum(n / max(total, 1e-300), 1e-10)
        weights /= weights.sum()
    # S_w[i, c, d] = sum v W_cd, W = Gb2 (both biased), Gb (one), 1 (none).
    bb = biased[:, None] & biased[None, :]
    one = biased[:, None] ^ biased[None, :]
    sw = np.where(bb, ngb2[:, None, None], np.where(one, ngb[:, None, None], n[:, None, None]))
    means = p.means.copy()
    scatter = np.zeros((k, c, c))
    for i in range(k):
        if not alive[i]:
            continue
        if diagonal:
            means[i] = np.diagonal(fa[i]) / np.diagonal(sw[i])
        else:
            s = np.linalg.inv(p.covs[i])
            rhs = np.diagonal(s @ fa[i])
            means[i] = np.linalg.solve(s * sw[i], rhs)
        mu = means[i]
        m1 = fa[i] * mu[None, :]  # [d, c] = mu_c sum v f_d a_c
        scatter[i] = ff[i] - m1 - m1.T + np.outer(mu, mu) * sw[i]
    if diagonal:
        scatter = scatter * np.eye(c)[None]
    covs = p.covs.copy()
    if tied:
        shared = scatter[alive].sum(axis=0) / max(float(n[alive].sum()), 1e-300)
        shared = _floor_cov(shared, floors)
        covs[:] = shared
    else:
        for i in range(k):
            if alive[i]:
                covs[i] = _floor_cov(scatter[i] / n[i], floors)
    return _Params(means, covs, weights)


def _floor_cov(cov: np.ndarray, floors: np.ndarray) -> np.ndarray:
    """The covariance with its eigenvalues (its diagonal, if diagonal) floored: the exact
    minimiser of the Gaussian term over covariances whose eigenvalues are >= the floor."""
    cov = 0.5 * (cov + cov.T)
    if np.count_nonzero(cov - np.diag(np.diagonal(cov))) == 0:
        return np.diag(np.maximum(np.diagonal(cov), floors))
    # Floor in the whitened coordinates of the per-channel floors.
    sc = np.sqrt(floors)
    w, u = np.linalg.eigh(cov / np.outer(sc, sc))
    return (u * np.maximum(w, 1.0)) @ u.T * np.outer(sc, sc)


# --------------------------------------------------------------------------------------------
# segment


def segment(
    image: np.ndarray,
    depth: Optional[np.ndarray] = None,
    *,
    n_classes: Optional[int] = None,
    config: Optional[SegmentationConfig] = None,
    mask: Optional[np.ndarray] = None,
    intrinsics: Any = None,
    num_threads: Optional[int] = None,
) -> Segmentation:
    """Segment an image (and its registered depth map) into ``n_classes`` classes.

    The local Gaussian mixture with a multiplicative bias field and an edge-weighted
    regulariser of the terrain paper's section 2.2 (see the module docstring for the model,
    and :class:`SegmentationConfig` for every setting and its default).

    Parameters
    ----------
    image : ndarray, (H, W) or (H, W, 3) (or (H, W, 1)), uint8, uint16, float32 or float64
        Grey or RGB. Integer images are scaled to [0, 1]; floats are used as they are (finite).
    depth : ndarray, (H, W), uint16, float32 or float64, optional
        A depth map registered to ``image`` (the same pixels; a Kinect's registered depth, or
        ``rangefuse.simulate`` frames), times ``config.depth_scale`` in metres; 0 or NaN = no
        reading (such pixels are excluded, label -1). With ``depth_channel = "given"`` the
        array is used as the channel itself (elevation or disparity; NaN = no reading).
    n_classes : int, optional
        K; overrides ``config.n_classes``.
    config : SegmentationConfig, optional
    mask : (H, W) bool, optional
        Only these pixels take part (the rest get label -1).
    intrinsics : Intrinsics or dict, optional
        The depth camera, for ``depth_channel = "elevation"``.
    num_threads : int, optional
        Overrides ``config.num_threads``.

    Returns
    -------
    Segmentation

    Raises
    ------
    InvalidTypeError
        ``image`` or ``depth`` is not a numpy array of a supported dtype.
    InvalidInputError
        A wrong shape or channel count (the shape is named), ``depth`` or ``mask`` of another
        size than ``image``, inf in ``depth`` or a non-finite value in a float image, no valid
        pixel, more classes than the image has distinct values.

    Notes
    -----
    A constant image (every included pixel the same) gives one class: every included pixel
    gets label 0 (the other classes are empty, weight 0) and a :class:`SegmentationWarning`
    says so.
    """
    t_start = time.perf_counter()
    cfg = config if config is not None else SegmentationConfig()
    if not isinstance(cfg, SegmentationConfig):
        raise InvalidTypeError(f"`config` must be a SegmentationConfig, got {type(cfg).__name__}")
    if n_classes is not None:
        if isinstance(n_classes, bool) or not isinstance(n_classes, (int, np.integer)):
            raise InvalidTypeError(f"`n_classes` must be an int, got {type(n_classes).__name__}")
        if n_classes < 1:
            raise InvalidInputError(f"`n_classes` must be >= 1, got {n_classes}")
        cfg = cfg.replace(n_classes=int(n_classes))
    threads = check_num_threads(num_threads if num_threads is not None else cfg.num_threads)
    timings: Dict[str, float] = {}
    colour, names = _as_features(image)
    h, w = colour.shape[:2]
    valid = np.ones((h, w), dtype=bool)
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != (h, w):
            raise InvalidInputError(f"`mask` has shape {m.shape} but `image` is {(h, w)}")
        valid &= m.astype(bool)
    dchan = None
    if depth is not None:
        dchan, dvalid = _depth_channel(depth, (h, w), cfg, intrinsics)
        valid &= dvalid
        names = names + (cfg.depth_channel,)
    if not valid.any():
        raise InvalidInputError("no pixel is included (the mask and the depth's valid pixels)")
    # The features as planes (C, H, W): every per-pixel pass runs over contiguous memory.
    nc = colour.shape[2]
    c = nc + (dchan is not None)
    feat = np.empty((c, h, w), dtype=np.float32)
    for d in range(nc):
        feat[d] = colour[..., d]
    if dchan is not None:
        feat[nc] = dchan
    all_valid = bool(valid.all())
    if not all_valid:
        feat[:, ~valid] = 0.0
    k = cfg.n_classes
    biased = np.array([nm != cfg.depth_channel for nm in names], dtype=bool)
    if not cfg.bias:
        biased[:] = False
    diagonal = cfg.covariance == "diagonal"
    chan_mean, chan_var = _masked_moments(feat, valid)
    # Unbiased channels (depth) are standardised: the same model, and float32 keeps its digits.
    offset = np.zeros(c)
    unit = np.ones(c)
    for d in np.flatnonzero(~biased):
        if chan_var[d] > 0:
            offset[d], unit[d] = chan_mean[d], math.sqrt(chan_var[d])
            feat[d] -= np.float32(offset[d])
            feat[d] *= np.float32(1.0 / unit[d])
            if not all_valid:
                feat[d][~valid] = 0.0
            chan_var[d] = 1.0
    timings["inputs"] = time.perf_counter() - t_start

    if np.all(chan_var <= 0):
        first = np.flatnonzero(valid.ravel())[0]
        return _constant_result(feat.reshape(c, -1)[:, first], valid, k, names, cfg, timings)

    # Edge indicator and regulariser.
    t0 = time.perf_counter()
    edge = _edge_indicator(feat, valid, np.sqrt(np.maximum(chan_var, 0.0)), cfg)
    coupling = _Coupling(cfg, edge, valid)
    timings["edges"] = time.perf_counter() - t0

    # Initialisation: bias, k-means labels, parameters from the hard labels.
    t0 = time.perf_counter()
    m1 = valid.ravel().astype(np.uint8)
    f2 = feat.reshape(c, -1)
    if cfg.init == "homomorphic" and cfg.bias:
        # The colour planes are not standardised (they are the biased ones here).
        grey = feat[0] if nc == 1 else (feat[0] + feat[1] + feat[2]) / np.float32(nc)
        b = _homomorphic_bias(grey, valid, cfg.init_bias_scale)
    else:
        b = np.ones((h, w), dtype=np.float32)
    init_feat = feat
    smooth_px = cfg.init_smooth * w
    if smooth_px >= 1.0:  # below a pixel the blur does little (images under 320 px wide)
        import cv2

        # Normalised blur inside the mask: the start sees less noise, edges move little.
        den = cv2.GaussianBlur(valid.astype(np.float32), (0, 0), smooth_px,
                               borderType=cv2.BORDER_REFLECT)  # fmt: skip
        inv = np.float32(1.0) / np.maximum(den, np.float32(1e-6))
        init_feat = np.empty_like(feat)
        for d in range(c):
            init_feat[d] = cv2.GaussianBlur(feat[d], (0, 0), smooth_px,
                                            borderType=cv2.BORDER_REFLECT) * inv  # fmt: skip
        if not all_valid:
            init_feat[:, ~valid] = 0.0
    labels0 = _initial_labels(init_feat, valid, m1, b, biased, k, cfg, threads, raw_feat=feat)
    window = _Window((h, w), cfg.sigma_px, cfg.bias_downsample)
    gb = window.up(window.blur(window.down(b))).ravel()
    gb2 = window.up(window.blur(window.down(b * b))).ravel()
    v = (labels0[None, :] == np.arange(k, dtype=labels0.dtype)[:, None]).astype(np.float32)
    floors = np.maximum(chan_var * cfg.variance_floor, 1e-12)
    biased_list = biased.tolist()
    cpl_scale = coupling.scale if cfg.lam > 0 else None
    # The image's constant data, copied into the core once for all the sweeps.
    frame = _core.SegmentFrame(f2, m1, w, cpl_scale)
    stats0 = frame.stats(gb, gb2, v, biased_list, diagonal, threads)
    params = _initial_params(stats0, c, k, biased, floors, diagonal)
    timings["init"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    n_inc = int(m1.sum())
    # Included pixels per block of the window's grid: the gauge's mean over the mask.
    f_blk = window.factor
    block_count = window.down(valid.astype(np.float32)) * np.float32(f_blk * f_blk)
    b_small: Optional[np.ndarray] = None  # the bias on the block grid, once a B-step ran
    scale_tol = math.sqrt(cfg.delta)
    energies: List[float] = []
    converged = False
    cpl = coupling(v) if cfg.lam > 0 else np.zeros_like(v)
    entropy = 0.0  # of the hard initial memberships
    last_changed = n_inc  # labels changed by the previous sweep's V-step
    it = 0
    while True:
        terms = _terms(params, diagonal)
        vnew, cost, new_entropy, cpl_sum, stats, changed = frame.sweep(
            gb, gb2, v, cpl, terms, biased_list, float(cfg.lam), threads
        )
        energy = cost + entropy + cfg.lam * (coupling.constant - 0.5 * cpl_sum)
        energies.append(energy)
        if it > cfg.warmup_iterations and len(energies) >= 2:
            prev = energies[-2]
            if abs(prev - energy) <= scale_tol * max(abs(prev), n_inc):
                converged = True
                break
            if it > cfg.warmup_iterations + 1 and last_changed < cfg.min_label_change * n_inc:
                converged = True
                break
        if it >= cfg.max_iterations:
            break
        it += 1
        v = vnew
        entropy = new_entropy
        last_changed = changed
        params = _parameter_step(stats, params, biased, diagonal, floors,
                                 tied=it <= cfg.warmup_iterations)  # fmt: skip
        if cfg.bias and biased.any():
            terms = _terms(params, diagonal)
            # D num and D den on the block grid, straight from the core.
            num, den = frame.bias_terms(v, terms, biased_list, f_blk, threads)
            gn = window.blur(num)
            gd = window.blur(den)
            ok = gd > 1e-12 * max(float(gd.max()), 1e-30)
            bs = np.where(ok, gn / np.where(ok, gd, 1.0), 1.0).astype(np.float32)
            # The per-window objective is a convex quadratic in b: clipping is exact.
            np.clip(bs, 0.05, 20.0, out=bs)
            s = float(np.sum(bs.astype(np.float64) * block_count)) / n_inc
            # Gauge: b mu is invariant under b -> b / s, mu -> s mu on the biased channels.
            bs /= np.float32(s)
            params.means[:, biased] *= s
            b_small = bs
            gb = window.up(window.blur(bs)).ravel()
            gb2 = window.up(window.blur(bs * bs)).ravel()
        if cfg.lam > 0:
            cpl = coupling(v)
    timings["iterations"] = time.perf_counter() - t0

    if b_small is not None:
        b = window.up(b_small)
    lab, perm = _order_classes(v, valid, params, biased)
    means = params.means * unit[None, :] + offset[None, :]
    covs = params.covs * np.outer(unit, unit)[None]
    return Segmentation(
        labels=lab,
        memberships=np.ascontiguousarray(v[perm].reshape(k, h, w).transpose(1, 2, 0)),
        bias_field=np.where(valid, b, np.float32(1.0)).astype(np.float32),
        means=means[perm],
        covariances=covs[perm],
        weights=params.weights[perm],
        energy=np.asarray(energies, dtype=np.float64),
        iterations=len(energies) - 1,
        converged=converged,
        channels=names,
        mask=valid,
        edge=edge,
        config=cfg,
        timings_s=timings,
    )


def _initial_labels(
    feat: np.ndarray,
    valid: np.ndarray,
    m1: np.ndarray,
    b: np.ndarray,
    biased: np.ndarray,
    k: int,
    cfg: SegmentationConfig,
    threads: Optional[int],
    raw_feat: Optional[np.ndarray] = None,
) -> np.ndarray:
    """k-means labels (0..k-1, -1 where excluded) of the pixels, ``(H*W,)`` int32, on the
    standardised bias-corrected features (note, section 4, step 3); ``feat`` (C, H, W) planes;
    ``raw_feat`` (default ``feat``) is what the count of distinct values is taken on."""
    c = feat.shape[0]
    x = feat.reshape(c, -1).copy()
    if biased.any():
        x[biased] /= b.reshape(1, -1)
    mean, var = _masked_moments(x.reshape(feat.shape), valid)
    for d in range(c):
        x[d] -= np.float32(mean[d])
        if var[d] > 0:
            x[d] *= np.float32(1.0 / math.sqrt(var[d]))
    vi = np.flatnonzero(m1)
    rng = np.random.default_rng([int(cfg.seed), 0x5E6])
    n = vi.size
    if n <= cfg.kmeans_sample:
        pick = np.arange(n)
    else:
        pick = rng.choice(n, cfg.kmeans_sample, replace=False)
    sample = np.ascontiguousarray(x[:, vi[pick]].T)
    raw = (feat if raw_feat is None else raw_feat).reshape(c, -1)
    # Distinct values of the raw features (the bias start makes every corrected value unique);
    # a short prefix of the sample settles it almost always.
    if k > 1:
        head = np.ascontiguousarray(raw[:, vi[pick[:2000]]].T)
        if _count_distinct(head, k) < k and _count_distinct(
            np.ascontiguousarray(raw[:, vi[pick]].T), k
        ) < k:
            distinct = _count_distinct(np.ascontiguousarray(raw[:, vi].T), k)
            if distinct < k:
                raise InvalidInputError(
                    f"`n_classes` = {k} but the included pixels have only {distinct} distinct "
                    f"value(s): use n_classes <= {distinct}"
                )
    centres = _kmeans(sample, k, rng, cfg.kmeans_restarts)
    if cfg.init_em_iterations > 0 and k > 1:
        lab = np.full(m1.size, -1, dtype=np.int32)
        xv = x[:, vi].T.astype(np.float64)
        lab[vi] = _gmm_labels(xv, sample.astype(np.float64), centres, cfg.init_em_iterations)
        return lab
    lab = _core.segment_nearest(x, m1, centres, threads)
    counts = np.bincount(lab[vi], minlength=k)
    # An empty cluster (a centre nobody is nearest to) is re-seeded on the worst-fitted pixel.
    for j in np.flatnonzero(counts == 0):
        xv = x[:, vi].T.astype(np.float64)
        d = np.min(
            np.sum((xv[:, None, :] - centres[None, :, :]) ** 2, axis=2), axis=1
        )
        centres[j] = xv[int(np.argmax(d))]
        lab = _core.segment_nearest(x, m1, centres, threads)
    return lab


def _initial_params(
    stats: np.ndarray,
    c: int,
    k: int,
    biased: np.ndarray,
    floors: np.ndarray,
    diagonal: bool,
) -> _Params:
    """Theta from the statistics of the hard labels: the closed-form steps."""
    # Means first with unit precision (diagonal form), then the covariances around them.
    start = _Params(np.zeros((k, c)), np.repeat(np.diag(floors)[None], k, axis=0),
                    np.full(k, 1.0 / k))  # fmt: skip
    diag_first = _parameter_step(stats, start, biased, True, floors, tied=True)
    if diagonal:
        return diag_first
    return _parameter_step(stats, diag_first, biased, False, floors, tied=True)


def _order_classes(
    v: np.ndarray, valid: np.ndarray, p: _Params, biased: np.ndarray
) -> Tuple[np.ndarray, np.ndarray]:
    """Labels ordered by the classes' mean brightness (bias-free), and the permutation;
    ``v`` (K, N) planes."""
    cols = biased if biased.any() else np.ones(p.means.shape[1], dtype=bool)
    key = p.means[:, cols].mean(axis=1)
    perm = np.argsort(key, kind="stable")
    rank = np.empty_like(perm)
    rank[perm] = np.arange(perm.size)
    # The arg-max over the planes (the first of equal values), one plane at a time.
    # Arithmetic on whole planes (arg < i at step i, so i - arg >= 0): several times faster than
    # numpy's argmax over the class axis or a masked assignment.
    k = v.shape[0]
    dt = np.uint8 if k < 256 else np.int32
    top = v[0].copy()
    arg = np.zeros(v.shape[1], dtype=dt)
    for i in range(1, k):
        gt = (v[i] > top).view(np.uint8).astype(dt, copy=False)
        arg += gt * (dt(i) - arg)
        np.maximum(top, v[i], out=top)
    best = rank[arg].astype(np.int32)
    lab = np.where(valid.ravel(), best, np.int32(-1)).astype(np.int32)
    return lab.reshape(valid.shape), perm


def _constant_result(
    value: np.ndarray,
    valid: np.ndarray,
    k: int,
    names: Tuple[str, ...],
    cfg: SegmentationConfig,
    timings: Dict[str, float],
) -> Segmentation:
    h, w = valid.shape
    c = value.shape[0]
    if k > 1:
        warnings.warn(
            f"the image is constant over its {int(valid.sum())} included pixels: one class "
            f"(label 0), the other {k - 1} empty",
            SegmentationWarning,
            stacklevel=3,
        )
    v = np.zeros((h, w, k), dtype=np.float32)
    v[valid, 0] = 1.0
    labels = np.where(valid, 0, -1).astype(np.int32)
    means = np.zeros((k, c))
    means[0] = value
    weights = np.zeros(k)
    weights[0] = 1.0
    return Segmentation(
        labels=labels, memberships=v, bias_field=np.ones((h, w), dtype=np.float32),
        means=means, covariances=np.zeros((k, c, c)), weights=weights,
        energy=np.zeros(1), iterations=0, converged=True, channels=names, mask=valid,
        edge=np.ones((h, w), dtype=np.float32), config=cfg, timings_s=timings,
    )  # fmt: skip

# into the pipeline: labels into the depth image, fine regions, scanner regions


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
    from ._validate import as_matrix4
    from .camera import as_intrinsics
    from .depth import depth_to_points, project_points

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
        from .simulate import kinect_boxes_to_regions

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

    from ._validate import check_count, check_positive
    from .camera import as_intrinsics
    from .depth import depth_to_points
    from .ground import GroundConfig, fit_ground_plane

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
                    bbox_px=(int(rows.min()), int(cols.min()), int(rows.max()) + 1,
                             int(cols.max()) + 1),
                    bbox_kinect_m=tuple(float(x) for x in np.r_[p.min(axis=0), p.max(axis=0)]),
                    bbox_ground_m=(float(pg[:, 0].min()), float(pg[:, 1].min()),
                                   float(pg[:, 0].max()), float(pg[:, 1].max())),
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
    from .camera import as_intrinsics
    from .depth import depth_to_points
    from .ground import GroundConfig, fit_ground_plane

    k = as_intrinsics(intrinsics)
    d = np.asarray(depth).astype(np.float64)
    z = np.where(np.isfinite(d), d, 0.0)
    pts, pix = depth_to_points(z, k, depth_scale=depth_scale)
    plane = fit_ground_plane(pts, GroundConfig())
    out = np.zeros(k.shape, dtype=bool)
    out[pix[:, 0], pix[:, 1]] = (pts @ plane.normal + plane.offset_m) > threshold_m
    return out

