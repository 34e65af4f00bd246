"""The input image and depth map as the model's feature planes."""

from __future__ import annotations

from typing import Any, Tuple

import numpy as np

from ..errors import InvalidInputError, InvalidTypeError
from .config import SegmentationConfig

__all__ = ["as_features", "depth_channel", "elevation", "masked_moments"]

#: float32's smallest normal number and its largest.
_F32_TINY = float(np.finfo(np.float32).tiny)
_F32_MAX = float(np.finfo(np.float32).max)


def as_features(image: Any) -> Tuple[np.ndarray, Tuple[str, ...]]:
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
        if not np.all(np.isfinite(img)):
            bad = np.argwhere(~np.isfinite(img))[0]
            raise InvalidInputError(
                f"`image` has a non-finite value (NaN or inf) at pixel (row {bad[0]}, col {bad[1]})"
            )
        big = np.abs(img) > _F32_MAX  # the model computes in float32
        if big.any():
            bad = np.argwhere(big)[0]
            raise InvalidInputError(
                f"`image` has a value beyond float32's range ({_F32_MAX:.3g}) at pixel "
                f"(row {bad[0]}, col {bad[1]}): scale it"
            )
        f = img.astype(np.float32)
    names = ("grey",) if f.shape[2] == 1 else ("r", "g", "b")
    return np.ascontiguousarray(f), names


def depth_channel(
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
            chan, valid = elevation(np.where(valid, z, 0.0), intrinsics)
    if not valid.any():
        raise InvalidInputError("`depth` has no valid pixel (all 0, NaN or negative)")
    zs = d[valid] if mode == "given" else z[valid]
    if (np.abs(chan[valid]) > _F32_MAX).any() or (mode != "given" and (zs < _F32_TINY).any()):
        # the model computes in float32: a depth below its normal range inverts beyond it
        raise InvalidInputError(
            f"`depth` (times `depth_scale` = {cfg.depth_scale}) spans {zs.min():.3g} to "
            f"{zs.max():.3g}: outside the float32 range the model computes in; scale it"
        )
    return chan.astype(np.float32), valid


def elevation(z: np.ndarray, intrinsics: Any) -> Tuple[np.ndarray, np.ndarray]:
    """Elevation above the RANSAC ground plane of a depth map in metres, per pixel."""
    from ..camera import as_intrinsics
    from ..depth import depth_to_points
    from ..ground import GroundConfig, fit_ground_plane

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


def masked_moments(planes: np.ndarray, mask: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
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
