"""Candidate peaks in every image column, and the sub-pixel centre of a chosen one.

Each column is smoothed across the rows (a Gaussian of ``smooth_sigma_px``: it takes the
sharpest speckle and noise out of the peak search, and is undone in the width) and every local
maximum is a candidate. A candidate is measured against its own surroundings, not the column:

- its **prominence**: its height above the higher of the two lowest points between it and the
  next higher point on either side (or the end of ``reach`` rows). A ridge on a bright plateau
  (a specular patch, an ambient blob) has the plateau around it, so only its ripple counts; a
  laser line over the dark floor stands its whole height;
- its **width**: the full width at half prominence, from the sub-pixel crossings of that level
  on both sides (one side twice where the other runs into a higher neighbour first; ``inf``
  where neither side falls to it within ``reach``: a blob, not a line).

The centre of a chosen candidate is the least-squares fit of a line's profile to the pixels
around it: a Gaussian of width s **integrated over each pixel** (a pixel's value is the light
falling on it), on a linear background (an ambient gradient), ``A (Phi(a) - Phi(b)) + b0 + b1 x``
with ``a, b = (x -+ 0.5 - c) / s``. Clipped pixels (at the frame's saturation level) are left
out: they say only that the light there was at least that much, and the flanks of a saturated
line still fix its centre. Under Gaussian pixel noise this is the maximum-likelihood centre; its
error is measured against the Cramer-Rao bound in ``benches/robustness_stripe.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Candidates", "find_candidates", "fit_centres", "column_noise"]

FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))


@dataclass(frozen=True)
class Candidates:
    """Candidate peaks, one entry each (N,): ``col`` and ``row`` (int64, the smoothed maximum),
    ``centre`` (float64, the midpoint of the half-prominence crossings, px), ``height`` (the
    smoothed value there), ``prominence`` and ``base`` (grey levels), ``width`` (FWHM at half
    prominence with the smoothing taken out, px; ``inf`` for no crossing within reach)."""

    col: np.ndarray
    row: np.ndarray
    centre: np.ndarray
    height: np.ndarray
    prominence: np.ndarray
    base: np.ndarray
    width: np.ndarray

    def take(self, keep: np.ndarray) -> "Candidates":
        """The candidates where ``keep`` (a mask or indices)."""
        return Candidates(*(getattr(self, f)[keep] for f in self.__dataclass_fields__))

    def __len__(self) -> int:
        return int(self.col.size)


def _gauss_kernel(sigma: float) -> np.ndarray:
    r = max(1, int(math.ceil(3.0 * sigma)))
    x = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def column_noise(img: np.ndarray) -> np.ndarray:
    """Each column's pixel noise, (W,) float64: 1.4826 MAD of the row-to-row differences over
    sqrt(2) (a line or a blob occupies few of the differences; the median ignores them)."""
    d = np.abs(np.diff(img, axis=0))
    return 1.4826 * np.median(d, axis=0) / math.sqrt(2.0)


def _side(win: np.ndarray, peak: np.ndarray, level: np.ndarray | None):
    """Along one side of each window (N, L), nearest first: the lowest point before the first
    higher one (or the end), and the sub-pixel offset where the values fall below ``level``
    before that higher point (NaN: they do not)."""
    n, L = win.shape
    higher = win > peak[:, None]
    has_h = higher.any(axis=1)
    fh = np.where(has_h, np.argmax(higher, axis=1), L)
    cm = np.minimum.accumulate(win, axis=1)
    low = cm[np.arange(n), np.maximum(fh - 1, 0)]
    low = np.where(fh == 0, peak, low)
    if level is None:
        return low, None
    below = win < level[:, None]
    j = np.argmax(below, axis=1)
    found = below.any(axis=1) & (j < fh)
    prev = np.where(j > 0, win[np.arange(n), np.maximum(j - 1, 0)], peak)
    cur = win[np.arange(n), j]
    with np.errstate(invalid="ignore", divide="ignore"):
        off = j + (prev - level) / (prev - cur)
    return low, np.where(found, off, np.nan)


def find_candidates(
    img: np.ndarray,
    *,
    reach: int,
    smooth_sigma_px: float,
    threshold: np.ndarray,
    max_per_column: int,
) -> Candidates:
    """Local maxima of each column whose prominence is at least ``threshold`` (W,), the
    ``max_per_column`` most prominent per column, measured as the module docstring says.

    ``img`` (H, W) float64 (background removed or not: only local differences are used).
    """
    import cv2

    h, w = img.shape
    k = _gauss_kernel(smooth_sigma_px)
    s = cv2.sepFilter2D(img, cv2.CV_64F, np.ones(1), k, borderType=cv2.BORDER_REPLICATE)
    # A cheap first cut: the value above the lowest point within reach bounds the prominence.
    lo = cv2.erode(s, np.ones((2 * reach + 1, 1), np.uint8), borderType=cv2.BORDER_REPLICATE)
    mid = s[1:-1]
    is_max = (mid > s[:-2]) & (mid >= s[2:]) & (mid - lo[1:-1] >= threshold[None, :])
    rr, cc = np.nonzero(is_max)
    rr = rr + 1
    if rr.size == 0:
        z = np.zeros(0)
        zi = np.zeros(0, np.int64)
        return Candidates(zi, zi, z, z, z, z, z)
    offs = np.arange(1, reach + 1)
    peak = s[rr, cc]
    right = s[np.clip(rr[:, None] + offs, 0, h - 1), cc[:, None]]
    left = s[np.clip(rr[:, None] - offs, 0, h - 1), cc[:, None]]
    low_r, _ = _side(right, peak, None)
    low_l, _ = _side(left, peak, None)
    base = np.maximum(low_r, low_l)
    prom = peak - base
    keep = prom >= threshold[cc]
    rr, cc, peak, base, prom = rr[keep], cc[keep], peak[keep], base[keep], prom[keep]
    right, left = right[keep], left[keep]
    # The most prominent few of each column.
    order = np.lexsort((-prom, cc))
    rank = np.arange(order.size) - np.searchsorted(cc[order], cc[order], side="left")
    sel = order[rank < max_per_column]
    rr, cc, peak, base, prom = rr[sel], cc[sel], peak[sel], base[sel], prom[sel]
    level = peak - 0.5 * prom
    _, off_r = _side(right[sel], peak, level)
    _, off_l = _side(left[sel], peak, level)
    both = np.isfinite(off_r) & np.isfinite(off_l)
    one = np.where(np.isfinite(off_r), off_r, off_l)
    width_s = np.where(both, off_r + off_l, 2.0 * one)
    width_s = np.where(np.isfinite(width_s), width_s, np.inf)
    centre = rr + np.where(both, 0.5 * (off_r - off_l), 0.0)
    blur = FWHM_PER_SIGMA * smooth_sigma_px
    width = np.sqrt(np.maximum(width_s**2 - blur**2, 0.25))
    return Candidates(cc.astype(np.int64), rr.astype(np.int64), centre, peak, prom, base, width)


# --- the sub-pixel centre ------------------------------------------------------------------------
def _erf(x: np.ndarray) -> np.ndarray:
    """The error function (Abramowitz and Stegun 7.1.26, absolute error < 1.5e-7)."""
    s = np.sign(x)
    a = np.abs(x)
    t = 1.0 / (1.0 + 0.3275911 * a)
    poly = t * (
        0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429)))
    )
    return s * (1.0 - poly * np.exp(-a * a))


def _profile(x: np.ndarray, c: np.ndarray, s: np.ndarray):
    """Pixel-integrated unit Gaussian and its derivatives in c and s, (rows, M) each."""
    r2 = math.sqrt(2.0)
    a = (x + 0.5 - c) / s
    b = (x - 0.5 - c) / s
    g = 0.5 * (_erf(a / r2) - _erf(b / r2))
    pa = np.exp(-0.5 * a * a) / math.sqrt(2.0 * math.pi)
    pb = np.exp(-0.5 * b * b) / math.sqrt(2.0 * math.pi)
    dg_dc = -(pa - pb) / s
    dg_ds = -(a * pa - b * pb) / s
    return g, dg_dc, dg_ds


def fit_centres(
    img: np.ndarray,
    cols: np.ndarray,
    centre0: np.ndarray,
    width0: np.ndarray,
    base0: np.ndarray,
    *,
    window: int,
    clipped: np.ndarray | None = None,
    method: str = "gaussian",
    rel_threshold: float = 0.15,
    row_mask: np.ndarray | None = None,
) -> np.ndarray:
    """Sub-pixel centres (M,) float64 of the chosen candidates (NaN where the fit fails).

    ``img`` (H, W) float64; ``cols``, ``centre0`` (px), ``width0`` (FWHM, px), ``base0`` (M,);
    the window is ``+-min(window, 1.5 FWHM + 2)`` rows. ``row_mask`` (H,) bool, optional, keeps
    only some rows (one field of an interlaced frame); ``clipped`` (H, W) bool marks saturated
    pixels, left out of the fit. ``method="cog"``: the centre of gravity
    of the window's intensity above ``base + rel_threshold * (peak - base)`` instead of the fit.
    """
    h = img.shape[0]
    m = cols.size
    if m == 0:
        return np.zeros(0)
    r0 = np.rint(centre0).astype(np.int64)
    x = np.arange(-window, window + 1, dtype=np.float64)[:, None]  # (L, 1)
    rows = r0[None, :] + x.astype(np.int64)
    half = np.minimum(window, np.ceil(1.5 * np.minimum(width0, 2.0 * window) + 2.0))
    use = (rows >= 0) & (rows < h) & (np.abs(x) <= half[None, :])
    vals = img[np.clip(rows, 0, h - 1), cols[None, :]]
    if row_mask is not None:
        use &= row_mask[np.clip(rows, 0, h - 1)]
    clip = (
        np.zeros(vals.shape, bool)
        if clipped is None
        else clipped[np.clip(rows, 0, h - 1), cols[None, :]]
    )
    if method == "cog":
        pk = np.where(use, vals, -np.inf).max(axis=0)
        thr = base0 + rel_threshold * (pk - base0)
        wgt = np.where(use, np.maximum(vals - thr[None, :], 0.0), 0.0)
        sw = wgt.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            c = (wgt * x).sum(axis=0) / sw
        return np.where(sw > 0, r0 + c, np.nan)
    fit = use & ~clip
    wt = fit.astype(np.float64)
    c = centre0 - r0
    s = np.clip(width0 / FWHM_PER_SIGMA, 0.3, window)
    b0 = base0.astype(np.float64).copy()
    b1 = np.zeros(m)
    g0, _, _ = _profile(np.zeros((1, 1)), np.zeros((1, m)), s[None, :])
    top = np.where(use, vals, -np.inf).max(axis=0)
    amp = np.maximum(top - b0, 1.0) / np.maximum(g0[0], 1e-6)
    ok = fit.sum(axis=0) >= 6
    lam = np.full(m, 1e-3)
    for _ in range(12):
        g, gc, gs = _profile(x, c[None, :], s[None, :])
        r = (vals - (amp * g + b0 + b1 * x)) * wt
        jj = np.stack([g, amp * gc, amp * gs, np.ones_like(g), np.broadcast_to(x, g.shape)], -1)
        jj = jj * wt[..., None]
        hh = np.einsum("lmi,lmj->mij", jj, jj)
        gr = np.einsum("lmi,lm->mi", jj, r)
        diag = np.einsum("mii->mi", hh)
        hd = hh + (lam[:, None] * diag + 1e-9 * (1.0 + diag))[:, :, None] * np.eye(5)
        good = ok & np.all(np.isfinite(hd), axis=(1, 2))
        step = np.zeros((m, 5))
        if np.any(good):
            step[good] = np.linalg.solve(hd[good], gr[good][..., None])[..., 0]
        amp = amp + step[:, 0]
        c = c + np.clip(step[:, 1], -1.0, 1.0)
        s = np.clip(s + np.clip(step[:, 2], -0.5 * s, s), 0.15, 2.0 * window)
        b0, b1 = b0 + step[:, 3], b1 + step[:, 4]
    conv = ok & np.isfinite(c) & (np.abs(c) <= half) & (amp > 0) & (s < window)
    return np.where(conv, r0 + c, np.nan)
