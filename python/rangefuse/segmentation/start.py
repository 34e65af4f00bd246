"""Starts of the alternation: labels and a bias field to begin from.

The energy of the model has many local minima under a strong lighting field (the bias
explaining a class's brightness, or a class split along the lighting gradient), and the
alternation only descends from where it starts: the start decides. So several deterministic
starts are tried, each seeing the lighting differently:

* ``homomorphic``: the bias as the smooth part of the log image, ``b0 = exp(G_s0 * log g)``
  with ``s0`` a quarter of the width (docs/segmentation_model.rst), then k-means on the corrected,
  standardised features;
* ``log_highpass``: the same at a twelfth of the width: the log image with more of its low
  frequencies removed (it follows a sharper lighting change, a shadow's soft edge, but takes
  some of a large region's own brightness for lighting);
* ``chromaticity`` (colour images): k-means on ``(r, g) / (r + g + b)`` and the unbiased
  channels: a multiplicative gain, the model's bias, cancels in the ratios exactly, so no
  lighting field can move a pixel there (classes of one hue at two brightnesses merge in it);
* ``kmeans``: k-means on the raw standardised features (right when the lighting is even).

Each gives hard labels; the parameters follow from them in closed form. The solver runs each
on a coarse level, keeps the lowest energy, tries split-and-merge moves on it
(:func:`split_merge_labels`) and refines the winner at full resolution.
"""

from __future__ import annotations

import math
from typing import Optional, Tuple

import numpy as np

from .. import _core
from ..errors import InvalidInputError
from .config import SegmentationConfig
from .features import masked_moments

__all__ = [
    "assign",
    "check_distinct",
    "count_distinct",
    "homomorphic_bias",
    "kmeans",
    "kmeans_labels",
    "split_merge_labels",
    "start_features",
]


def homomorphic_bias(grey: np.ndarray, mask: np.ndarray, scale: float) -> np.ndarray:
    """``b0 = exp(G_s0 * (m log g) / G_s0 * m)``, mean 1 over the mask."""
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


def kmeans(
    x: np.ndarray, k: int, rng: np.random.Generator, restarts: int, iterations: int = 40
) -> np.ndarray:
    """k-means++ and Lloyd on ``x`` (n, d) through OpenCV's ``cv2.kmeans``: ``restarts``
    attempts of a few iterations each, the one of lowest inertia then run to ``iterations``
    (most of the attempts' cost was in polishing the losers). Seeded from ``rng`` (OpenCV's
    generator of this thread is reseeded, so the result is deterministic). Returns the
    centres (k, d)."""
    import cv2

    pts = np.ascontiguousarray(x, dtype=np.float32)
    cv2.setRNGSeed(int(rng.integers(2**31 - 1)))
    eps = cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER
    if restarts <= 1:
        _, _, centres = cv2.kmeans(pts, k, None, (eps, iterations, 1e-6), 1,
                                   cv2.KMEANS_PP_CENTERS)  # fmt: skip
        return np.asarray(centres, dtype=np.float64)
    _, labels, _ = cv2.kmeans(pts, k, None, (eps, 8, 1e-6), restarts, cv2.KMEANS_PP_CENTERS)
    _, _, centres = cv2.kmeans(pts, k, labels, (eps, iterations, 1e-6), 1,
                               cv2.KMEANS_USE_INITIAL_LABELS)  # fmt: skip
    return np.asarray(centres, dtype=np.float64)


def assign(x: np.ndarray, centres: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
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


def gmm_labels(
    x: np.ndarray, sample: np.ndarray, centres: np.ndarray, iterations: int
) -> np.ndarray:
    """Labels of a plain diagonal GMM (EM on the sample, started from the k-means centres):
    unlike k-means it lets the classes differ in size and spread, so a large class (the
    ground) is not split to even out the clusters."""
    k, d = centres.shape
    lab, _ = assign(sample, centres)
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


def count_distinct(feat: np.ndarray, cap: int) -> int:
    """Distinct rows of ``feat`` (n, d), at most ``cap``."""
    rows = np.ascontiguousarray(feat).view(np.dtype((np.void, feat.dtype.itemsize * feat.shape[1])))
    return int(min(np.unique(rows.ravel()).size, cap))


def check_distinct(feat: np.ndarray, m1: np.ndarray, k: int, seed: int) -> None:
    """Raise when the included pixels of ``feat`` (C, H, W) have fewer than ``k`` distinct
    values; a short sample settles it almost always."""
    if k <= 1:
        return
    c = feat.shape[0]
    raw = feat.reshape(c, -1)
    vi = np.flatnonzero(m1)
    rng = np.random.default_rng([int(seed), 0xD15])
    head = vi[rng.choice(vi.size, min(vi.size, 2000), replace=False)]
    if count_distinct(np.ascontiguousarray(raw[:, head].T), k) >= k:
        return
    distinct = count_distinct(np.ascontiguousarray(raw[:, vi].T), k)
    if distinct < k:
        raise InvalidInputError(
            f"`n_classes` = {k} but the included pixels have only {distinct} distinct "
            f"value(s): use n_classes <= {distinct}"
        )


def start_features(
    name: str, feat: np.ndarray, valid: np.ndarray, biased: np.ndarray, n_colour: int,
    cfg: SegmentationConfig,
) -> Tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The features k-means runs on for start ``name`` and the start's bias field.

    Parameters
    ----------
    name : str
        One of :data:`rangefuse.segmentation.config.STARTS`.
    feat : (C, H, W) float32
        The features (the first ``n_colour`` planes the colour, biased when ``biased``).
    valid : (H, W) bool
    biased : (C,) bool

    Returns
    -------
    x : (D, H*W) float32
        Features for k-means, standardised over the valid pixels.
    b0 : (H, W) float32
        The bias to start from (mean 1 over the valid pixels; ones for ``kmeans``).
    """
    c, h, w = feat.shape
    ones = np.ones((h, w), dtype=np.float32)
    grey = feat[0] if n_colour == 1 else feat[:n_colour].sum(axis=0) / np.float32(n_colour)
    on = bool(cfg.bias and biased.any())
    if name == "kmeans" or not on:
        b0 = ones
    elif name == "log_highpass":
        b0 = homomorphic_bias(grey, valid, cfg.init_bias_scale / 3.0)
    else:
        b0 = homomorphic_bias(grey, valid, cfg.init_bias_scale)
    x = feat.reshape(c, -1).copy()
    if name == "chromaticity" and n_colour == 3:
        s = np.maximum(x[0] + x[1] + x[2], np.float32(1e-3))
        x = np.concatenate([x[:2] / s, x[3:]], axis=0)
    elif on:
        x[biased] /= b0.reshape(1, -1)
    mean, var = masked_moments(x.reshape(x.shape[0], h, w), valid)
    for d in range(x.shape[0]):
        x[d] -= np.float32(mean[d])
        if var[d] > 0:
            x[d] *= np.float32(1.0 / math.sqrt(var[d]))
    return np.ascontiguousarray(x), b0


def kmeans_labels(
    x: np.ndarray, m1: np.ndarray, k: int, cfg: SegmentationConfig, threads: Optional[int],
    sample: Optional[int] = None,
) -> np.ndarray:  # fmt: skip
    """k-means labels (0..k-1, -1 where excluded) of the pixels, ``(N,)`` int32; ``x`` (D, N)
    float32 features. Fitted on a seeded sample of ``sample`` (default
    ``cfg.kmeans_sample``) pixels, then every pixel goes to its nearest centre
    (deterministic)."""
    vi = np.flatnonzero(m1)
    rng = np.random.default_rng([int(cfg.seed), 0x5E6])
    n = vi.size
    size = cfg.kmeans_sample if sample is None else min(sample, cfg.kmeans_sample)
    pick = np.arange(n) if n <= size else rng.choice(n, size, replace=False)
    sample = np.ascontiguousarray(x[:, vi[pick]].T)
    centres = kmeans(sample, k, rng, cfg.kmeans_restarts)
    if cfg.init_em_iterations > 0 and k > 1:
        lab = np.full(m1.size, -1, dtype=np.int32)
        xv = x[:, vi].T.astype(np.float64)
        lab[vi] = gmm_labels(xv, sample.astype(np.float64), centres, cfg.init_em_iterations)
        return lab
    lab = _core.segment_nearest(x, m1, centres, threads)
    counts = np.bincount(lab[vi], minlength=k)
    # An empty cluster (a centre nobody is nearest to) is re-seeded on the worst-fitted pixel.
    for j in np.flatnonzero(counts == 0):
        _, d = assign(x[:, vi].T.astype(np.float64), centres)
        centres[j] = x[:, vi[int(np.argmax(d))]]
        lab = _core.segment_nearest(x, m1, centres, threads)
    return lab


def split_merge_labels(
    labels: np.ndarray, x: np.ndarray, merge: Tuple[int, int], split: int, seed: int
) -> Optional[np.ndarray]:
    """Labels with classes ``merge = (i, j)`` joined (as ``i``) and class ``split`` cut in
    two by 2-means on ``x`` (D, N) (its second half becomes ``j``): one move of the SMEM
    algorithm (Ueda, Nakano, Ghahramani, Hinton, "SMEM algorithm for mixture models", Neural
    Computation 12(9), 2000), which keeps the class count. None if the split class is too
    small to cut."""
    i, j = merge
    lab = labels.copy()
    lab[lab == j] = i
    sel = np.flatnonzero(lab == split)
    if sel.size < 16:
        return None
    rng = np.random.default_rng([int(seed), 0x53, split])
    pts = np.ascontiguousarray(x[:, sel].T)
    if pts.shape[0] > 20000:
        pts = pts[rng.choice(pts.shape[0], 20000, replace=False)]
    centres = kmeans(pts, 2, rng, 2)
    near, _ = assign(np.ascontiguousarray(x[:, sel].T).astype(np.float64), centres)
    if near.min() == near.max():
        return None
    lab[sel[near == 1]] = j
    return lab
