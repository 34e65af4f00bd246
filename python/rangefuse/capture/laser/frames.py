"""One grey image from a camera frame: grey, a colour channel, or a Bayer raw frame.

A colour camera's raw frame is a mosaic: each pixel saw one colour through its filter. OpenCV
demosaics it (edge-aware interpolation for 8- and 16-bit frames) into BGR, and the laser's
channel is taken from that. The saturation level is the frame's: a pixel at the dtype's
maximum (255 for 8 bits, 65535 for 16) was clipped, and carries only "at least this much".
"""

from __future__ import annotations

from typing import Optional, Tuple, Union

import numpy as np

from ...errors import InvalidInputError

__all__ = ["BAYER_PATTERNS", "to_gray"]

#: Colour filter arrays by the colours of the first 2 x 2 block, row by row (as sensor data
#: sheets name them).
BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")

_CHANNELS = {"red": 2, "green": 1, "blue": 0}  # OpenCV images are BGR


def _demosaic(raw: np.ndarray, pattern: str) -> np.ndarray:
    import cv2

    p = pattern.upper()
    if p not in BAYER_PATTERNS:
        raise InvalidInputError(
            f"`bayer` must be one of {', '.join(BAYER_PATTERNS)}, got {pattern!r}"
        )
    if raw.ndim != 2:
        raise InvalidInputError(f"a Bayer raw frame must be (H, W), got shape {raw.shape}")
    if raw.dtype not in (np.uint8, np.uint16):
        raise InvalidInputError(f"a Bayer raw frame must be uint8 or uint16, got {raw.dtype}")
    if raw.shape[0] < 4 or raw.shape[1] < 4:
        raise InvalidInputError(f"a Bayer raw frame must be at least 4 x 4, got {raw.shape}")
    # Edge-aware demosaicing interpolates along edges, not across them: across the stripe it is
    # a line-preserving interpolation of the channel's samples, which sit on every other row.
    code = getattr(cv2, f"COLOR_Bayer{p}2BGR_EA")
    return cv2.cvtColor(np.ascontiguousarray(raw), code)


def to_gray(
    image: np.ndarray,
    channel: Union[str, int] = "red",
    *,
    bayer: Optional[str] = None,
) -> Tuple[np.ndarray, float]:
    """The laser's grey image of a frame, and the level at which the frame saturates.

    Parameters
    ----------
    image : ndarray, (H, W) or (H, W, 3|4) (BGR), any numeric dtype
        A grey or colour frame, or with ``bayer`` a raw (H, W) uint8/uint16 mosaic.
    channel : {"red", "green", "blue", "gray"} or int
        The colour channel of the laser (colour and Bayer frames); "gray" averages B, G, R.
    bayer : {"RGGB", "BGGR", "GRBG", "GBRG"}, optional
        The colour filter array of a raw frame (the first 2 x 2 block, row by row).

    Returns
    -------
    gray : ndarray, (H, W) float64
    saturation : float
        The dtype's maximum for integer frames (a pixel there was clipped); ``inf`` for float.
    """
    a = np.asarray(image)
    if a.dtype.kind not in "uif":
        raise InvalidInputError(f"`image` must be a numeric array, got dtype {a.dtype}")
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise InvalidInputError("`image` has NaN or infinite pixels")
    sat = float(np.iinfo(a.dtype).max) if a.dtype.kind in "ui" else float("inf")
    if bayer is not None:
        a = _demosaic(a, bayer)
    if a.ndim == 2:
        return a.astype(np.float64), sat
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise InvalidInputError(f"`image` must be (H, W) or (H, W, 3), got shape {a.shape}")
    if channel == "gray":
        return a[..., :3].astype(np.float64).mean(axis=2), sat
    idx = _CHANNELS.get(channel, channel) if isinstance(channel, str) else channel
    if isinstance(idx, bool) or not isinstance(idx, (int, np.integer)) or not 0 <= idx < a.shape[2]:
        raise InvalidInputError(
            f"`channel` must be red/green/blue/gray or an index, got {channel!r}"
        )
    return a[..., int(idx)].astype(np.float64), sat
