"""The alternating minimisation and :func:`segment`: starts on a coarse level, the lowest
energy refined at full resolution.

One resolution of the problem is a :class:`Level` (the features, the window ``G``, the
regulariser's coupling and the core's copy of the image); a :class:`State` is a point of the
alternation (memberships, parameters, bias). :func:`run` sweeps V, W, M, S, B from a state,
each an exact block minimiser (the V step a majorise-minimise step with the default
regulariser), so the energy it records never rises.

The starts (:mod:`rangefuse.segmentation.start`) are run for ``coarse_iterations`` sweeps on
a coarse level (the image averaged to about ``coarse_width_px`` columns: the noise averages
out and a sweep costs a fraction), the lowest energy kept; split-and-merge moves are tried on
it; the winner's labels and bias, brought up to full resolution, start the full-resolution
sweeps. Every energy compared is the same function on the same coarse image, so the choice is
the model's own (the energy the paper minimises), not a rule fitted to examples.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from .. import _core
from .._validate import as_mask, check_num_threads
from ..errors import InvalidInputError, InvalidTypeError
from .config import SegmentationConfig, SegmentationWarning
from .features import as_features, depth_channel, masked_moments
from .filters import Coupling, Window, edge_indicator
from .result import Segmentation, StartRecord
from .start import (
    check_distinct,
    kmeans_labels,
    split_merge_labels,
    start_features,
)
from .steps import Params, bias_step, class_terms, initial_params, parameter_step

__all__ = ["DEAD_WEIGHT", "Level", "State", "run", "segment"]

# A class of a smaller weight has emptied (the weight floor of docs/segmentation_model.rst).
DEAD_WEIGHT = 1e-3
# Pixels the starts' k-means is fitted on at the coarse level (of 19,200 at 160 x 120).
COARSE_KMEANS_SAMPLE = 8000


class Level:
    """One resolution of the problem: what depends only on the image.

    Parameters
    ----------
    feat : (C, H, W) float32
        The features (colour, standardised depth channel; 0 outside ``valid``).
    valid : (H, W) bool
    chan_var : (C,) float
        Each channel's variance over the full-resolution image (the variance floors).
    cfg : SegmentationConfig
        With ``sigma_px`` and ``bias_downsample`` of this level.
    """

    def __init__(
        self, feat: np.ndarray, valid: np.ndarray, chan_var: np.ndarray, biased: np.ndarray,
        cfg: SegmentationConfig, threads: Optional[int],
    ) -> None:  # fmt: skip
        c, h, w = feat.shape
        self.feat, self.valid, self.biased = feat, valid, biased
        self.cfg, self.threads = cfg, threads
        self.shape = (h, w)
        self.diagonal = cfg.covariance == "diagonal"
        self.m1 = valid.ravel().astype(np.uint8)
        self.n_inc = int(self.m1.sum())
        _, var_here = masked_moments(feat, valid)
        self.edge = edge_indicator(feat, valid, np.sqrt(np.maximum(var_here, 0.0)), cfg)
        self.coupling = Coupling(cfg, self.edge, valid)
        self.window = Window((h, w), cfg.sigma_px, cfg.bias_downsample)
        self.floors = np.maximum(chan_var * cfg.variance_floor, 1e-12)
        f = self.window.factor
        self.block_count = self.window.down(valid.astype(np.float32)) * np.float32(f * f)
        scale = self.coupling.scale if cfg.lam > 0 else None
        self.frame = _core.SegmentFrame(feat.reshape(c, -1), self.m1, w, scale)

    def smooth(self, b: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """``G*b`` and ``G*b^2`` (flattened) of a full-size bias ``b`` (H, W)."""
        win = self.window
        return (win.up(win.blur(win.down(b))).ravel(),
                win.up(win.blur(win.down(b * b))).ravel())  # fmt: skip


@dataclass
class State:
    """A point of the alternation: memberships ``v`` (K, N) float32, parameters, the bias
    (``b_small`` on the window's block grid, or ``b`` (H, W) before a B step ran) with its
    smoothed ``gb``, ``gb2``, and the entropy ``sum v log v`` of ``v``."""

    v: np.ndarray
    params: Params
    b: np.ndarray
    b_small: Optional[np.ndarray]
    gb: np.ndarray
    gb2: np.ndarray
    entropy: float

    def bias(self, level: Level) -> np.ndarray:
        """The bias field (H, W) float32."""
        return level.window.up(self.b_small) if self.b_small is not None else self.b


def state_from_labels(level: Level, labels: np.ndarray, b: np.ndarray, tied: bool) -> State:
    """Hard memberships of ``labels`` (N,) (-1 excluded), the parameters in closed form under
    the bias ``b`` (H, W)."""
    k = level.cfg.n_classes
    gb, gb2 = level.smooth(b)
    v = (labels[None, :] == np.arange(k, dtype=labels.dtype)[:, None]).astype(np.float32)
    stats = level.frame.stats(gb, gb2, v, level.biased.tolist(), level.diagonal, level.threads)
    c = level.feat.shape[0]
    params = initial_params(stats, c, k, level.biased, level.floors, level.diagonal, tied=tied)
    return State(v, params, b, None, gb, gb2, 0.0)


def run(level: Level, st: State, max_sweeps: int, warmup: int,
        stop: bool = True) -> Tuple[State, List[float], bool]:  # fmt: skip
    """Sweep from ``st``: at most ``max_sweeps`` sweeps, the first ``warmup`` with tied
    covariances and uniform weights; stop early on the convergence criteria when ``stop``.
    Returns the last state, its energies (one per state visited, the first ``st``'s) and
    whether a criterion was met."""
    cfg, lv = level.cfg, level
    biased_list = lv.biased.tolist()
    use_bias = bool(cfg.bias and lv.biased.any())
    scale_tol = math.sqrt(cfg.delta)
    v, params, gb, gb2, b_small, entropy = st.v, st.params, st.gb, st.gb2, st.b_small, st.entropy
    cpl = lv.coupling(v) if cfg.lam > 0 else np.zeros_like(v)
    energies: List[float] = []
    converged = False
    last_changed = lv.n_inc
    it = 0
    while True:
        terms = class_terms(params, lv.diagonal)
        vnew, cost, new_entropy, cpl_sum, stats, changed = lv.frame.sweep(
            gb, gb2, v, cpl, terms, biased_list, float(cfg.lam), lv.threads
        )
        energies.append(cost + entropy + cfg.lam * (lv.coupling.constant - 0.5 * cpl_sum))
        if stop and it > warmup and len(energies) >= 2:
            prev = energies[-2]
            if abs(prev - energies[-1]) <= scale_tol * max(abs(prev), lv.n_inc):
                converged = True
                break
            if it > warmup + 1 and last_changed < cfg.min_label_change * lv.n_inc:
                converged = True
                break
        if it >= max_sweeps:
            break
        it += 1
        v, entropy, last_changed = vnew, new_entropy, changed
        params = parameter_step(stats, params, lv.biased, lv.diagonal, lv.floors,
                                tied=it <= warmup)  # fmt: skip
        if use_bias:
            terms = class_terms(params, lv.diagonal)
            num, den = lv.frame.bias_terms(v, terms, biased_list, lv.window.factor, lv.threads)
            b_small, s = bias_step(num, den, lv.window.blur, lv.block_count, lv.n_inc)
            params.means[:, lv.biased] *= s
            gb = lv.window.up(lv.window.blur(b_small)).ravel()
            gb2 = lv.window.up(lv.window.blur(b_small * b_small)).ravel()
        if cfg.lam > 0:
            cpl = lv.coupling(v)
    out = State(v, params, st.b, b_small, gb, gb2, entropy)
    return out, energies, converged


def hard_labels(v: np.ndarray, m1: np.ndarray) -> np.ndarray:
    """The arg-max class of each pixel (N,) int32, -1 where excluded."""
    lab = np.argmax(v, axis=0).astype(np.int32)
    lab[m1 == 0] = -1
    return lab


def coarse_level(
    feat: np.ndarray, valid: np.ndarray, chan_var: np.ndarray, biased: np.ndarray,
    cfg: SegmentationConfig, threads: Optional[int],
) -> Optional[Level]:  # fmt: skip
    """The image averaged to about ``cfg.coarse_width_px`` columns (area means over the
    included pixels), with the window and the bias grid scaled alike; None when the image
    is not at least 1.5 times wider."""
    import cv2

    c, h, w = feat.shape
    if cfg.coarse_width_px <= 0 or w < 1.5 * cfg.coarse_width_px:
        return None
    wc = max(2, int(round(cfg.coarse_width_px)))
    hc = max(2, int(round(h * wc / w)))
    m = cv2.resize(valid.astype(np.float32), (wc, hc), interpolation=cv2.INTER_AREA)
    vc = m >= 0.5
    if int(vc.sum()) < 4 * cfg.n_classes:
        return None
    inv = np.float32(1.0) / np.maximum(m, np.float32(1e-6))
    fc = np.empty((c, hc, wc), dtype=np.float32)
    for d in range(c):
        fc[d] = cv2.resize(feat[d], (wc, hc), interpolation=cv2.INTER_AREA) * inv
    fc[:, ~vc] = 0.0
    fx = w / wc
    ccfg = cfg.replace(sigma_px=cfg.sigma_px / fx,
                       bias_downsample=max(1, int(round(cfg.bias_downsample / fx))))  # fmt: skip
    # One thread: on a few thousand pixels a parallel call costs more in synchronisation
    # than it saves (and the result does not depend on the thread count).
    return Level(fc, vc, chan_var, biased, ccfg, 1)


def corrected_features(level: Level, b: np.ndarray) -> np.ndarray:
    """The features with the bias divided out of the biased channels, standardised, (C, N)."""
    c = level.feat.shape[0]
    x = level.feat.reshape(c, -1).copy()
    if level.biased.any():
        x[level.biased] /= np.maximum(b.reshape(1, -1), np.float32(1e-6))
    mean, var = masked_moments(x.reshape(level.feat.shape), level.valid)
    for d in range(c):
        x[d] = (x[d] - np.float32(mean[d])) * np.float32(1.0 / math.sqrt(max(var[d], 1e-30)))
    return x


def class_pairs(p: Params) -> List[Tuple[float, Tuple[int, int]]]:
    """Every pair of classes with its separation, closest first: the squared difference of
    the bias-free means over the summed variances, summed over the channels."""
    k = p.means.shape[0]
    var = np.maximum(np.einsum("kii->ki", p.covs), 1e-30)
    pairs = []
    for i in range(k):
        for j in range(i + 1, k):
            d = float(np.sum((p.means[i] - p.means[j]) ** 2 / (var[i] + var[j])))
            pairs.append((d, (i, j)))
    pairs.sort()
    return pairs


def split_merge_moves(p: Params, trials: int) -> List[Tuple[Tuple[int, int], int]]:
    """Candidate (merge pair, split class) moves: the pairs of classes closest in their
    bias-free means (:func:`class_pairs`) with the broadest other classes (the largest
    log-determinant: a class holding two colours)."""
    var = np.maximum(np.einsum("kii->ki", p.covs), 1e-30)
    pairs = class_pairs(p)
    broad = np.argsort(-np.sum(np.log(var), axis=1), kind="stable")
    moves = []
    for _d, pair in pairs[:2]:
        for s in broad:
            if s not in pair:
                moves.append((pair, int(s)))
                if sum(1 for m in moves if m[0] == pair) == 2:
                    break
    return moves[:trials]


def try_starts(
    level: Level, names: Tuple[str, ...], n_colour: int, cfg: SegmentationConfig,
    start_feat: Optional[np.ndarray] = None, full_shape: Tuple[int, int] = (0, 0),
) -> Tuple[State, List[float], List[StartRecord]]:  # fmt: skip
    """Every start of ``names`` run ``cfg.coarse_iterations`` sweeps on ``level``, then the
    split-and-merge moves on the best; the best state, its energies and the records.
    ``start_feat`` (default the level's features) is what the starts' k-means sees."""
    sf = level.feat if start_feat is None else start_feat
    # On the coarse level (noise averaged over the blocks) a smaller sample does.
    sample = COARSE_KMEANS_SAMPLE if level.shape != full_shape else None
    k = cfg.n_classes
    best: Optional[Tuple[float, State, List[float], str]] = None
    tried: List[Tuple[str, float, int]] = []

    def better(e: float, state: State, than: float) -> bool:
        # A state with an emptied class is the model's degenerate minimum (the bias field
        # explains the image, one class stands for the rest), lower in energy than any real
        # K-class segmentation: it is taken only when nothing else is at hand.
        return e < than and bool(state.params.weights.min() >= DEAD_WEIGHT)

    for name in names:
        if name == "chromaticity" and n_colour != 3:
            continue
        x, b0 = start_features(name, sf, level.valid, level.biased, n_colour, cfg)
        lab = kmeans_labels(x, level.m1, k, cfg, level.threads, sample=sample)
        st, en, _ = run(level, state_from_labels(level, lab, b0, tied=True),
                        cfg.coarse_iterations, cfg.warmup_iterations)  # fmt: skip
        tried.append((name, en[-1], len(en) - 1))
        if (
            best is None
            or better(en[-1], st, best[0])
            or (best[1].params.weights.min() < DEAD_WEIGHT and en[-1] < best[0])
        ):
            best = (en[-1], st, en, name)
    assert best is not None  # the config has at least one start that applies
    e_best, st, en, chosen = best
    for _round in range(cfg.split_merge_rounds if k >= 3 else 0):
        inc, en_inc, _ = run(level, st, cfg.coarse_iterations, 0)
        # The incumbent, run as long as each move: the moves must beat it, not its past.
        e_best, st, improved = en_inc[-1], inc, False
        en = en + en_inc[1:]
        lab = hard_labels(st.v, level.m1)
        x = corrected_features(level, st.bias(level))
        sep = class_pairs(st.params)[0][0]
        smallest = float(st.params.weights.min())
        for merge, split in split_merge_moves(st.params, cfg.split_merge_trials):
            lab2 = split_merge_labels(lab, x, merge, split, cfg.seed)
            if lab2 is None:
                continue
            name = f"split-merge {merge[0]}+{merge[1]}/{split}"
            # Run to convergence (at most three times as long as a start): a move that leads
            # towards the degenerate minimum shows it by then, as a class emptying.
            st2, en2, _ = run(level, state_from_labels(level, lab2, st.bias(level), tied=True),
                              3 * cfg.coarse_iterations, cfg.warmup_iterations)  # fmt: skip
            tried.append((name, en2[-1], len(en2) - 1))
            # A move repairs a class split in two (the closest pair) and two classes taken
            # for one (a broad class): its closest pair must then lie further apart than the
            # incumbent's, and both halves of the split must be real classes (none smaller
            # than half the incumbent's smallest). A move that lowers the energy by making
            # two classes closer, or by leaving a sliver, is the bias taking over a class
            # (the model's degenerate minimum), not a repair.
            ok = (class_pairs(st2.params)[0][0] > sep
                  and st2.params.weights.min() >= 0.5 * smallest)  # fmt: skip
            if ok and better(en2[-1], st2, e_best):
                e_best, best_move, improved = en2[-1], (st2, en2, name), True
        if not improved:
            break
        st, en, chosen = best_move
    records = [StartRecord(n, float(e), it, n == chosen) for n, e, it in tried]
    return st, en, records


def refine(coarse: Level, st: State, full: Level) -> State:
    """The coarse state brought to full resolution: the memberships interpolated and
    hardened, the bias interpolated, the parameters in closed form."""
    import cv2

    h, w = full.shape
    hc, wc = coarse.shape
    k = st.v.shape[0]
    up = np.empty((k, h * w), dtype=np.float32)
    for i in range(k):
        plane = st.v[i].reshape(hc, wc)
        up[i] = cv2.resize(plane, (w, h), interpolation=cv2.INTER_LINEAR).ravel()
    lab = hard_labels(up, full.m1)
    b = cv2.resize(st.bias(coarse), (w, h), interpolation=cv2.INTER_LINEAR)
    b = (b / np.float32(b[full.valid].mean())).astype(np.float32)
    return state_from_labels(full, lab, b, tied=False)


def _smoothed(feat: np.ndarray, valid: np.ndarray, px: float) -> np.ndarray:
    """The features blurred inside the mask (a normalised Gaussian of ``px`` pixels)."""
    import cv2

    den = cv2.GaussianBlur(valid.astype(np.float32), (0, 0), px, borderType=cv2.BORDER_REFLECT)
    inv = np.float32(1.0) / np.maximum(den, np.float32(1e-6))
    out = np.empty_like(feat)
    for d in range(feat.shape[0]):
        out[d] = cv2.GaussianBlur(feat[d], (0, 0), px, borderType=cv2.BORDER_REFLECT) * inv
    out[:, ~valid] = 0.0
    return out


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
    The starts (``config.init``, ``config.starts``) are tried on a coarse level and the one of
    lowest energy is refined at full resolution; :attr:`Segmentation.starts` lists them with
    their energies. The result is deterministic (seeded k-means).

    A constant image (every included pixel the same) gives one class: every included pixel
    gets label 0 (the other classes are empty, weight 0) and a :class:`SegmentationWarning`
    says so.
    """
    t_start = time.perf_counter()
    cfg = _checked_config(config, n_classes)
    threads = check_num_threads(num_threads if num_threads is not None else cfg.num_threads)
    timings: Dict[str, float] = {}
    feat, valid, names, n_colour, offset, unit, chan_var = _inputs(
        image, depth, mask, intrinsics, cfg
    )
    k = cfg.n_classes
    c = feat.shape[0]
    biased = np.array([nm != cfg.depth_channel for nm in names], dtype=bool)
    if not cfg.bias:
        biased[:] = False
    timings["inputs"] = time.perf_counter() - t_start
    if np.all(chan_var <= 0):
        first = np.flatnonzero(valid.ravel())[0]
        return constant_result(feat.reshape(c, -1)[:, first], valid, k, names, cfg, timings)
    m1 = valid.ravel().astype(np.uint8)
    check_distinct(feat, m1, k, cfg.seed)

    t0 = time.perf_counter()
    full = Level(feat, valid, chan_var, biased, cfg, threads)
    timings["edges"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    starts = cfg.starts if cfg.init == "multi" else (cfg.init,)
    coarse = coarse_level(feat, valid, chan_var, biased, cfg, threads)
    if coarse is not None:
        st_c, _en_c, records = try_starts(coarse, starts, n_colour, cfg, full_shape=full.shape)
        st = refine(coarse, st_c, full)
        timings["starts"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        st, energies, converged = run(full, st, cfg.max_iterations, 0)
    else:
        smooth_px = cfg.init_smooth * feat.shape[2]
        sf = _smoothed(feat, valid, smooth_px) if smooth_px >= 1.0 else None
        st, energies, records = try_starts(
            full, starts, n_colour, cfg, start_feat=sf, full_shape=full.shape
        )
        timings["starts"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        rest = max(cfg.max_iterations - (len(energies) - 1), 0)
        st, more, converged = run(full, st, rest, 0)
        energies = energies + more[1:]
    timings["iterations"] = time.perf_counter() - t0
    return _result(full, st, energies, converged, names, offset, unit, cfg, timings, records)


def _checked_config(config: Any, n_classes: Any) -> SegmentationConfig:
    cfg = config if config is not None else SegmentationConfig()
    if not isinstance(cfg, SegmentationConfig):
        raise InvalidTypeError(f"`config` must be a SegmentationConfig, got {type(cfg).__name__}")
    if n_classes is not None:
        if isinstance(n_classes, bool) or not isinstance(n_classes, (int, np.integer)):
            raise InvalidTypeError(f"`n_classes` must be an int, got {type(n_classes).__name__}")
        if n_classes < 1:
            raise InvalidInputError(f"`n_classes` must be >= 1, got {n_classes}")
        cfg = cfg.replace(n_classes=int(n_classes))
    return cfg


def _inputs(
    image: Any, depth: Any, mask: Any, intrinsics: Any, cfg: SegmentationConfig
) -> Tuple[np.ndarray, np.ndarray, Tuple[str, ...], int, np.ndarray, np.ndarray, np.ndarray]:
    """The features as planes (C, H, W) float32 (0 outside the included pixels; unbiased
    channels standardised), the included pixels, the channel names, the colour channel
    count, the standardisation (offset, unit) and each channel's variance."""
    colour, names = as_features(image)
    if intrinsics is not None:
        from ..camera import as_intrinsics

        intrinsics = as_intrinsics(intrinsics)
    h, w = colour.shape[:2]
    valid = np.ones((h, w), dtype=bool)
    if mask is not None:
        m = as_mask(mask, "mask")
        if m.shape != (h, w):
            raise InvalidInputError(f"`mask` has shape {m.shape} but `image` is {(h, w)}")
        valid &= m
    dchan = None
    if depth is not None:
        dchan, dvalid = depth_channel(depth, (h, w), cfg, intrinsics)
        valid &= dvalid
        names = names + (cfg.depth_channel,)
    if not valid.any():
        raise InvalidInputError("no pixel is included (the mask and the depth's valid pixels)")
    nc = colour.shape[2]
    c = nc + (dchan is not None)
    # Planes: every per-pixel pass runs over contiguous memory.
    feat = np.empty((c, h, w), dtype=np.float32)
    for d in range(nc):
        feat[d] = colour[..., d]
    if dchan is not None:
        feat[nc] = dchan
    if not valid.all():
        feat[:, ~valid] = 0.0
    chan_mean, chan_var = masked_moments(feat, valid)
    # Unbiased channels (depth) are standardised: the same model, and float32 keeps its digits.
    offset, unit = np.zeros(c), np.ones(c)
    for d in range(nc, c):
        if chan_var[d] > 0:
            offset[d], unit[d] = chan_mean[d], math.sqrt(chan_var[d])
            feat[d] = (feat[d] - np.float32(offset[d])) * np.float32(1.0 / unit[d])
            feat[d][~valid] = 0.0
            chan_var[d] = 1.0
    return feat, valid, names, nc, offset, unit, chan_var


def _result(
    full: Level, st: State, energies: List[float], converged: bool, names: Tuple[str, ...],
    offset: np.ndarray, unit: np.ndarray, cfg: SegmentationConfig, timings: Dict[str, float],
    records: List[StartRecord],
) -> Segmentation:  # fmt: skip
    h, w = full.shape
    k = cfg.n_classes
    lab, perm = order_classes(st.v, full.valid, st.params, full.biased)
    means = st.params.means * unit[None, :] + offset[None, :]
    covs = st.params.covs * np.outer(unit, unit)[None]
    return Segmentation(
        labels=lab,
        memberships=np.ascontiguousarray(st.v[perm].reshape(k, h, w).transpose(1, 2, 0)),
        bias_field=np.where(full.valid, st.bias(full), np.float32(1.0)).astype(np.float32),
        means=means[perm],
        covariances=covs[perm],
        weights=st.params.weights[perm],
        energy=np.asarray(energies, dtype=np.float64),
        iterations=len(energies) - 1,
        converged=converged,
        channels=names,
        mask=full.valid,
        edge=full.edge,
        config=cfg,
        timings_s=timings,
        starts=tuple(records),
    )


def order_classes(
    v: np.ndarray, valid: np.ndarray, p: Params, biased: np.ndarray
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


def constant_result(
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
