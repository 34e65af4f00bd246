"""The laser stripe in a frame: one centre per column, or none, chosen by what a laser line is.

A laser line seen by a camera is (1) **narrow**: its width across the rows is the beam's
waist through the optics, a few pixels, not the tens of a specular patch or an ambient blob;
(2) **continuous**: the laser sheet meets a surface along a curve, so from one column to the
next its row moves by at most the surface's slope (a depth step breaks it into pieces, each
continuous); (3) **the brightest line-like thing in its columns**: a reflection of the line
(interreflection off a shiny part, a second laser, a window) carries a fraction of its light.

The chain (:mod:`.peaks` measures the candidates):

1. Candidate peaks per column whose prominence is at least ``min_peak`` grey levels and ``snr``
   times the column's noise; candidates wider than ``max_width_px`` are **blobs** (counted,
   rejected).
2. Candidates are linked into **tracks** across columns: a candidate continues the nearest
   track that ended within ``max_gap_columns`` columns, ``max_step_px`` rows per column away.
   A candidate more than twice as wide or less than half as wide as its track's local median
   width is dropped (a speckle clump riding on the line). Tracks shorter than
   ``min_track_columns`` are **spots** (speckle, glints; counted, rejected).
3. Each track's score is its median prominence. In every column, the tracks whose span covers
   it compete (a track covers the columns between its ends, so a line missing in one column
   still takes part there): the best wins the column if every rival scores below
   ``ambiguity_ratio`` times it; otherwise the column is **ambiguous** and reports nothing. A
   track that loses more than half the columns it covers is a **second line** and is rejected
   wholly (so a reflection never fills a gap in the line it reflects).
4. The winner's centre is the sub-pixel fit of :func:`.peaks.fit_centres`; its confidence is
   ``1 - best rival score / its score`` (1: no rival). A centre farther from the running
   median of its track's neighbours than 2.5 robust sigmas of the track's scatter (and 0.5 px)
   is dropped (``off_line``: the line's own speckle pulled it away).

Frame-level checks (``check_frame``), raising :class:`FrameRejected`:

- **motion blur** (or defocus): the line is there, continuous, but wider than
  ``max_width_px`` over more columns than a narrow stripe is found in;
- **interlacing**: the even and the odd rows (the two fields, exposed at different times) see
  the line at rows that differ consistently by more than ``max_field_shift_px``: the scene
  moved between the fields, and the frame's profile is two half-profiles of two positions.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Tuple, Union

import numpy as np

from ...errors import DegenerateInputError, InvalidInputError
from .frames import to_gray
from .peaks import Candidates, column_noise, find_candidates, fit_centres

__all__ = ["FrameRejected", "StripeDetection", "StripeSettings", "detect_stripe", "stripe_centres"]


class FrameRejected(DegenerateInputError):
    """A frame whose stripe cannot be trusted as a whole (motion blur, interlacing); ``reason``
    is ``"motion_blur"`` or ``"interlaced"``."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class StripeSettings:
    """How a stripe is found (see the module docstring for each rule).

    Parameters
    ----------
    method : {"gaussian", "cog"}
        The sub-pixel centre: the pixel-integrated Gaussian fit, or the centre of gravity above
        ``rel_threshold`` of the peak.
    min_peak : float
        Least prominence of a candidate, grey levels (of the frame's dtype).
    snr : float
        Least prominence in units of the column's pixel noise.
    window : int
        Largest half-height of the fitting window, rows.
    max_width_px : float
        Widest line (FWHM at half prominence, px); wider candidates are blobs. A saturated
        line measures wider than its beam: leave room for it.
    min_track_columns, max_step_px, max_gap_columns
        Continuity: the shortest track, the largest row change per column, the longest gap
        bridged within a track.
    ambiguity_ratio : float
        A rival scoring at least this fraction of the best makes a column ambiguous (0, 1).
    max_candidates : int
        Candidates kept per column (the most prominent).
    smooth_sigma_px : float
        The peak search's smoothing across rows.
    rel_threshold : float
        For ``method="cog"``.
    check_frame : bool
        Reject motion-blurred and interlaced frames.
    max_field_shift_px : float
        The interlace check's bound on the fields' consistent disagreement.
    channel : {"red", "green", "blue", "gray"} or int
        The laser's channel in a colour or Bayer frame.
    bayer : {"RGGB", "BGGR", "GRBG", "GBRG"}, optional
        The frames are raw Bayer mosaics of this pattern (demosaiced by OpenCV).
    """

    method: str = "gaussian"
    min_peak: float = 20.0
    snr: float = 6.0
    window: int = 9
    max_width_px: float = 10.0
    min_track_columns: int = 12
    max_step_px: float = 2.0
    max_gap_columns: int = 3
    ambiguity_ratio: float = 0.5
    max_candidates: int = 6
    smooth_sigma_px: float = 0.8
    rel_threshold: float = 0.15
    check_frame: bool = True
    max_field_shift_px: float = 3.0
    channel: Union[str, int] = "red"
    bayer: Optional[str] = None

    def __post_init__(self) -> None:
        if self.method not in ("gaussian", "cog"):
            raise InvalidInputError(f"`method` must be 'gaussian' or 'cog', got {self.method!r}")
        for name in ("min_peak", "snr", "max_width_px", "max_step_px", "smooth_sigma_px",
                     "max_field_shift_px"):  # fmt: skip
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not (np.isfinite(v) and v > 0)
            ):
                raise InvalidInputError(f"`{name}` must be a number > 0, got {v!r}")
        for name in ("window", "min_track_columns", "max_candidates"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise InvalidInputError(f"`{name}` must be an int >= 1, got {v!r}")
        g = self.max_gap_columns
        if isinstance(g, bool) or not isinstance(g, (int, np.integer)) or g < 0:
            raise InvalidInputError(f"`max_gap_columns` must be an int >= 0, got {g!r}")
        if not 0.0 < self.ambiguity_ratio < 1.0:
            raise InvalidInputError(
                f"`ambiguity_ratio` must be in (0, 1), got {self.ambiguity_ratio}"
            )
        if not 0.0 < self.rel_threshold < 1.0:
            raise InvalidInputError(f"`rel_threshold` must be in (0, 1), got {self.rel_threshold}")


@dataclass(frozen=True)
class StripeDetection:
    """The stripe of one frame.

    ``centres`` (W,) float64 row per column (pixel centres at integers; NaN: none);
    ``confidence`` (W,) float64 in [0, 1] (``1 - best rival / winner``; 0 where none);
    ``width_px`` and ``peak`` (W,) float64, the winner's FWHM and prominence (NaN where none);
    ``counts``: columns with a stripe (``stripe``), whose brightest pixel is not the stripe's
    (``outshone``: a specular patch, an ambient blob or a reflection is brighter there), with a
    blob rejected (``blobs``: a candidate wider than a line), with a spot rejected (``spots``:
    tracks too short), where a second line was rejected (``second_lines``), left empty as
    ambiguous (``ambiguous``), dropped off their track's running median (``off_line``);
    candidates dropped for a width off their track's (``width_outliers``).
    """

    centres: np.ndarray
    confidence: np.ndarray
    width_px: np.ndarray
    peak: np.ndarray
    counts: Dict[str, int] = field(default_factory=dict)


# --- tracks -------------------------------------------------------------------------------------
def _link(cand: Candidates, max_step: float, max_gap: int) -> np.ndarray:
    """Track id of each candidate (N,) int64 (candidates sorted by column)."""
    n = len(cand)
    tid = np.full(n, -1, np.int64)
    ends: List[List[float]] = []  # per track: [last column, last row]
    active: List[int] = []
    starts = np.searchsorted(cand.col, np.arange(cand.col.max() + 2 if n else 1))
    for u in range(starts.size - 1):
        a, b = starts[u], starts[u + 1]
        active = [t for t in active if u - ends[t][0] <= max_gap + 1]
        if a == b:
            continue
        idx = np.arange(a, b)[np.argsort(-cand.prominence[a:b])]
        taken = set()
        for i in idx:
            best, bd = -1, np.inf
            for t in active:
                if t in taken:
                    continue
                du = u - ends[t][0]
                d = abs(cand.centre[i] - ends[t][1])
                if d <= max_step * du and d < bd:
                    best, bd = t, d
            if best < 0:
                best = len(ends)
                ends.append([u, cand.centre[i]])
                active.append(best)
            ends[best][0], ends[best][1] = u, cand.centre[i]
            taken.add(best)
            tid[i] = best
    return tid


def _local_median(x: np.ndarray, half: int) -> np.ndarray:
    if x.size <= 2 * half + 1:
        return np.full(x.size, np.median(x))
    p = np.pad(x, half, mode="edge")
    return np.median(np.lib.stride_tricks.sliding_window_view(p, 2 * half + 1), axis=1)


# --- selection ------------------------------------------------------------------------------------
def _select(
    cand: Candidates, tid: np.ndarray, width: int, st: StripeSettings
) -> Tuple[np.ndarray, np.ndarray, Dict[str, int]]:
    """The winning candidate per column ((W,) int64, -1: none), its confidence, the counts."""
    n_tracks = int(tid.max()) + 1 if tid.size else 0
    win = np.full(width, -1, np.int64)
    conf = np.zeros(width)
    counts = {"spots": 0, "second_lines": 0, "ambiguous": 0}
    if n_tracks == 0:
        return win, conf, counts
    size = np.bincount(tid, minlength=n_tracks)
    valid = size >= st.min_track_columns
    counts["spots"] = int(np.unique(cand.col[~valid[tid]]).size)
    tracks = np.flatnonzero(valid)
    if tracks.size == 0:
        return win, conf, counts
    score = np.zeros(n_tracks)
    first = np.full(n_tracks, width)
    last = np.full(n_tracks, -1)
    member = np.full((n_tracks, width), -1, np.int64)
    for t in tracks:
        idx = np.flatnonzero(tid == t)
        score[t] = np.median(cand.prominence[idx])
        first[t], last[t] = cand.col[idx].min(), cand.col[idx].max()
        member[t, cand.col[idx]] = idx
    cover = np.zeros((tracks.size, width), bool)
    for k, t in enumerate(tracks):
        cover[k, first[t] : last[t] + 1] = True
    sc = np.where(cover, score[tracks][:, None], -np.inf)
    order = np.argsort(-sc, axis=0)
    top = order[0]
    top_sc = sc[top, np.arange(width)]
    if tracks.size > 1:
        rival = np.where(cover.sum(0) > 1, sc[order[1], np.arange(width)], 0.0)
    else:
        rival = np.zeros(width)
    has = np.isfinite(top_sc)
    ambiguous = has & (rival >= st.ambiguity_ratio * np.where(has, top_sc, 1.0))
    winner = np.where(has & ~ambiguous, top, -1)
    # A track losing most of what it covers is a second line: rejected wholly.
    lost = cover & (winner[None, :] != np.arange(tracks.size)[:, None])
    second = lost.sum(1) > 0.5 * cover.sum(1)
    winner = np.where((winner >= 0) & ~second[np.maximum(winner, 0)], winner, -1)
    cols = np.arange(width)
    w_idx = np.where(winner >= 0, member[tracks[np.maximum(winner, 0)], cols], -1)
    win[:] = w_idx
    with np.errstate(invalid="ignore", divide="ignore"):
        conf = np.where(win >= 0, 1.0 - np.maximum(rival, 0.0) / top_sc, 0.0)
    present = member[tracks] >= 0
    counts["second_lines"] = int((present & (win[None, :] != member[tracks])).any(0).sum())
    counts["ambiguous"] = int(ambiguous.sum())
    return win, conf, counts


# --- frame checks ---------------------------------------------------------------------------------
def _check_blur(wide: Candidates, n_stripe: int, width: int, st: StripeSettings) -> None:
    line_like = wide.take(np.isfinite(wide.width))
    if len(line_like) == 0:
        return
    tid = _link(line_like, st.max_step_px, st.max_gap_columns)
    size = np.bincount(tid)
    long = size >= st.min_track_columns
    cols = np.unique(line_like.col[long[tid]])
    if cols.size > max(n_stripe, width // 3):
        w = float(np.median(line_like.width[long[tid]]))
        raise FrameRejected(
            f"the line is {w:.1f} px wide over {cols.size} of {width} columns, wider than "
            f"`max_width_px` {st.max_width_px}: motion blur (or defocus); the frame is rejected",
            "motion_blur",
        )


def _check_fields(img: np.ndarray, clipped: np.ndarray, centres: np.ndarray,
                  st: StripeSettings) -> None:  # fmt: skip
    """Each field (even rows, odd rows) is a frame of its own: where both see the line, they
    must see it at the same row (to within ``max_field_shift_px``, frame rows, as a running
    median along the columns)."""
    if img.shape[0] < 8 or np.isfinite(centres).sum() < st.min_track_columns:
        return
    half = dataclasses.replace(st, check_frame=False, max_width_px=max(st.max_width_px / 2, 2.0),
                               window=max(3, st.window // 2))  # fmt: skip
    c, wf = [], []
    for k in (0, 1):
        det = _detect(img[k::2], clipped[k::2], half)
        c.append(2.0 * det.centres + k)
        wf.append(2.0 * det.width_px)
    # A line thinner than two rows is not resolved by a field (it falls on one row of one
    # field): such columns are not compared (in the frame the comb shows as two rival lines).
    both = np.isfinite(c[0]) & np.isfinite(c[1]) & (wf[0] >= 2.5) & (wf[1] >= 2.5)
    if both.sum() < st.min_track_columns:
        return
    # Fields that moved apart do so along runs of columns (the scene's motion is smooth); a
    # weak line's field estimates scatter column by column: a running median over a track's
    # length keeps the first and removes the second.
    d = np.abs(_local_median((c[0] - c[1])[both], st.min_track_columns // 2))
    bad = int((d > st.max_field_shift_px).sum())
    if bad >= max(st.min_track_columns, 0.05 * max(both.sum(), 1)):
        raise FrameRejected(
            f"the even and odd rows see the line more than {st.max_field_shift_px} px apart in "
            f"{bad} of {both.sum()} columns (up to {d.max():.1f} px): an interlaced frame whose "
            "fields were exposed at different positions; the frame is rejected",
            "interlaced",
        )


# --- the public calls -----------------------------------------------------------------------------
def detect_stripe(
    image: np.ndarray,
    *,
    background: Optional[np.ndarray] = None,
    settings: Optional[StripeSettings] = None,
    **overrides: Any,
) -> StripeDetection:
    """The laser stripe of a frame, as the module docstring describes.

    Parameters
    ----------
    image : ndarray, (H, W) or (H, W, 3) (BGR), or a raw (H, W) Bayer mosaic; any numeric dtype
        A frame with the laser on; the stripe runs across the columns.
    background : ndarray, optional
        The same view with the laser off (same shape and channel rules): subtracted first.
    settings : StripeSettings, optional
        Defaults as documented there; ``overrides`` replace single fields
        (``detect_stripe(img, max_width_px=14)``).

    Returns
    -------
    StripeDetection

    Raises
    ------
    FrameRejected
        A motion-blurred or interlaced frame (``check_frame``).
    InvalidInputError
        A bad image, background or setting.
    """
    st = settings if settings is not None else StripeSettings()
    if overrides:
        try:
            st = dataclasses.replace(st, **overrides)
        except TypeError as exc:
            raise InvalidInputError(f"unknown stripe setting: {exc}") from exc
    img, sat = to_gray(image, st.channel, bayer=st.bayer)
    clipped = img >= sat  # judged on the frame itself, before any subtraction
    if background is not None:
        bg, _ = to_gray(background, st.channel, bayer=st.bayer)
        if bg.shape != img.shape:
            raise InvalidInputError(
                f"`background` must have the image's shape {img.shape}, got {bg.shape}"
            )
        img = img - bg
    det = _detect(img, clipped, st)
    if st.check_frame:
        _check_fields(img, clipped, det.centres, st)
    return det


def _detect(img: np.ndarray, clipped: np.ndarray, st: StripeSettings) -> StripeDetection:
    h, w = img.shape
    if h < 3 or w < 1:
        return _empty(w, {})
    reach = int(np.ceil(3.0 * st.max_width_px))
    noise = column_noise(img) * np.sqrt(np.sum(_kernel_sq(st.smooth_sigma_px)))
    thr = np.maximum(st.min_peak, st.snr * noise)
    cand = find_candidates(img, reach=reach, smooth_sigma_px=st.smooth_sigma_px,
                           threshold=thr, max_per_column=st.max_candidates)  # fmt: skip
    narrow = cand.width <= st.max_width_px
    counts: Dict[str, int] = {"blobs": int(np.unique(cand.col[~narrow]).size)}
    wide = cand.take(~narrow)
    cand = cand.take(narrow)
    if len(cand):
        cand = _width_consistent(cand, st, counts)
    tid = _link(cand, st.max_step_px, st.max_gap_columns) if len(cand) else np.zeros(0, np.int64)
    win, conf, c2 = _select(cand, tid, w, st)
    counts.update(c2)
    cols = np.flatnonzero(win >= 0)
    chosen = cand.take(win[cols])
    if st.check_frame:
        if cols.size < w // 3:
            wide = _wide_candidates(img, noise, reach, st)
        _check_blur(wide, cols.size, w, st)
    centre = fit_centres(img, cols, chosen.centre, chosen.width, chosen.base,
                         window=st.window, clipped=clipped, method=st.method,
                         rel_threshold=st.rel_threshold)  # fmt: skip
    out = np.full(w, np.nan)
    out[cols] = _continuity_gate(centre, tid[win[cols]], counts)
    ok = np.isfinite(out)
    width_px = np.full(w, np.nan)
    peak = np.full(w, np.nan)
    width_px[cols], peak[cols] = chosen.width, chosen.prominence
    counts["stripe"] = int(ok.sum())
    brightest = np.argmax(img, axis=0)
    far = np.abs(brightest - np.where(ok, out, brightest)) > 2.0 * st.max_width_px
    counts["outshone"] = int((ok & far).sum())
    return StripeDetection(out, np.where(ok, conf, 0.0), np.where(ok, width_px, np.nan),
                           np.where(ok, peak, np.nan), counts)  # fmt: skip


def _continuity_gate(centre: np.ndarray, track: np.ndarray, counts: Dict[str, int]) -> np.ndarray:
    """Drop centres that leave their own line: farther from the running median of their
    track's neighbouring columns (+-7) than 2.5 robust sigmas of the track's scatter about it
    (and at least 0.5 px). The line is continuous; a centre pulled away by the line's own
    speckle is not."""
    out = centre.copy()
    half = 7
    dropped = 0
    for t in np.unique(track):
        idx = np.flatnonzero((track == t) & np.isfinite(centre))
        if idx.size < 2 * half + 1:
            continue
        r = centre[idx] - _local_median(centre[idx], half)
        scale = 1.4826 * np.median(np.abs(r))
        bad = np.abs(r) > max(0.5, 2.5 * scale)
        out[idx[bad]] = np.nan
        dropped += int(bad.sum())
    counts["off_line"] = dropped
    return out


def _wide_candidates(img: np.ndarray, noise: np.ndarray, reach: int, st: StripeSettings):
    """Candidates wider than a line, searched at their own scale.

    A blurred line's peak falls as it widens (its light is spread over the blur), below the
    threshold of the search at a line's scale; smoothed to a width of ``max_width_px`` the
    noise falls as well, and the blurred line stands out of it once more.
    """
    sig = st.max_width_px / 2.3548
    raw_noise = noise / np.sqrt(np.sum(_kernel_sq(st.smooth_sigma_px)))
    thr = np.maximum(st.min_peak / 4, st.snr * raw_noise * np.sqrt(np.sum(_kernel_sq(sig))))
    wide = find_candidates(img, reach=2 * reach, smooth_sigma_px=sig, threshold=thr,
                           max_per_column=st.max_candidates)  # fmt: skip
    return wide.take(wide.width > st.max_width_px)


def _kernel_sq(sigma: float) -> np.ndarray:
    from .peaks import _gauss_kernel

    return _gauss_kernel(sigma) ** 2


def _width_consistent(cand: Candidates, st: StripeSettings, counts: Dict[str, int]) -> Candidates:
    """Drop candidates whose width is off their provisional track's local median by 2x."""
    tid = _link(cand, st.max_step_px, st.max_gap_columns)
    keep = np.ones(len(cand), bool)
    for t in np.unique(tid):
        idx = np.flatnonzero(tid == t)
        if idx.size < st.min_track_columns:
            continue
        ref = _local_median(cand.width[idx], st.min_track_columns)
        r = cand.width[idx] / ref
        keep[idx] = (r <= 2.0) & (r >= 0.5)
    counts["width_outliers"] = int((~keep).sum())
    return cand.take(keep)


def _empty(w: int, counts: Dict[str, int]) -> StripeDetection:
    nan = np.full(w, np.nan)
    return StripeDetection(nan, np.zeros(w), nan.copy(), nan.copy(), {"stripe": 0, **counts})


def stripe_centres(
    image: np.ndarray,
    *,
    background: Optional[np.ndarray] = None,
    method: str = "gaussian",
    min_peak: float = 20.0,
    window: int = 9,
    rel_threshold: float = 0.15,
    channel: Union[str, int] = "red",
    **settings: Any,
) -> np.ndarray:
    """The laser stripe's row in each column, sub-pixel: :func:`detect_stripe`'s centres.

    Parameters
    ----------
    image, background
        As :func:`detect_stripe`.
    method, min_peak, window, rel_threshold, channel, **settings
        Fields of :class:`StripeSettings`.

    Returns
    -------
    ndarray, (W,) float64
        The stripe centre's row (pixel centres at integers), NaN where there is none.
    """
    det = detect_stripe(image, background=background, method=method, min_peak=min_peak,
                        window=window, rel_threshold=rel_threshold, channel=channel,
                        **settings)  # fmt: skip
    return det.centres
