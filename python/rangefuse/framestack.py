"""Frame stacks of a still range camera: per-pixel counts of valid readings, mean and standard
deviation, folded one frame at a time (Welford, in Rust), and the depth frames of a folder."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import List, Optional

import numpy as np

from . import _core
from ._validate import check_count, check_num_threads, check_positive
from .errors import FileFormatError, InvalidInputError, InvalidTypeError
from .io import PathLike

__all__ = ["FrameStats", "depth_frame_paths", "read_depth_frames", "stack_statistics"]


@dataclasses.dataclass(frozen=True)
class FrameStats:
    """Per-pixel statistics of a stack of depth frames.

    Attributes
    ----------
    count : ndarray, (H, W) uint32
        Valid readings per pixel.
    mean, std : ndarray, (H, W) float64
        Mean depth and its sample standard deviation, metres; NaN where masked.
    frames : int
        Frames in the stack.
    min_count : int
        Pixels with fewer valid readings are masked.
    """

    count: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    frames: int
    min_count: int

    @property
    def valid(self) -> np.ndarray:
        """Unmasked pixels, (H, W) bool."""
        return np.isfinite(self.mean)


def stack_statistics(
    frames: Iterable[np.ndarray],
    *,
    depth_scale: Optional[float] = None,
    min_count: Optional[int] = None,
    min_count_share: float = 1.0,
    num_threads: Optional[int] = None,
) -> FrameStats:
    """Fold depth frames, one at a time, into per-pixel counts, means and standard deviations.

    Parameters
    ----------
    frames : iterable of ndarray, (H, W) uint16, float32 or float64
        The frames, read lazily (a generator keeps one frame in memory). 0, NaN and inf are no
        reading.
    depth_scale : float, optional
        Metres per stored unit; default 0.001 for uint16 (millimetres), 1 for floats (metres).
    min_count : int, optional
        Pixels with fewer valid readings are masked; default ``ceil(min_count_share x
        frames)``.
    min_count_share : float
        In (0, 1]; default 1, every frame (the paper's rule, which with a few dropouts per
        frame keeps almost no pixel: :func:`~rangefuse.evaluate` asks for 0.9).
    num_threads : int, optional

    Returns
    -------
    FrameStats

    Raises
    ------
    InvalidInputError
        No frames, a frame that is not 2-D, frames of different sizes (the frame's index and
        both shapes named), ``min_count`` < 1 or above the number of frames,
        ``min_count_share`` outside (0, 1].
    """
    threads = check_num_threads(num_threads)
    scale = None if depth_scale is None else check_positive(depth_scale, "depth_scale")
    share = check_positive(min_count_share, "min_count_share")
    if share > 1:
        raise InvalidInputError(f"`min_count_share` must be in (0, 1], got {min_count_share}")
    stack = None
    first = None
    n = 0
    for i, f in enumerate(frames):
        if not isinstance(f, np.ndarray):
            raise InvalidTypeError(f"frame {i} must be a numpy array, got {type(f).__name__}")
        if f.ndim != 2 or f.size == 0:
            raise InvalidInputError(f"frame {i} must be an (H, W) depth image, got shape {f.shape}")
        push = {np.uint16: "push_u16", np.float32: "push_f32", np.float64: "push_f64"}.get(
            f.dtype.type
        )
        if push is None:
            raise InvalidTypeError(
                f"frame {i} must be uint16 (mm), float32 or float64 (m), got dtype {f.dtype}"
            )
        if stack is None:
            first = f
            stack = _core.FrameStack(f.shape[1], f.shape[0], threads)
        elif f.shape != first.shape:
            raise InvalidInputError(
                f"frames of different sizes in one stack: frame {i} is {f.shape}, the first "
                f"was {first.shape}"
            )
        elif f.dtype != first.dtype:  # the dtype sets the default units: mm or m
            raise InvalidInputError(
                f"frames of different dtypes in one stack: frame {i} is {f.dtype}, the first "
                f"was {first.dtype} (uint16 is read as millimetres, floats as metres)"
            )
        default = 0.001 if f.dtype == np.uint16 else 1.0
        getattr(stack, push)(f, default if scale is None else scale)
        n += 1
    if stack is None:
        raise InvalidInputError("`frames` is empty: no depth frame to fold")
    m = (
        max(1, math.ceil(share * n - 1e-9))
        if min_count is None
        else check_count(min_count, "min_count")
    )
    if m > n:
        raise InvalidInputError(
            f"`min_count` = {m} is more than the {n} frames: no pixel could have that many "
            f"valid readings"
        )
    count, mean, std = stack.statistics(m)
    return FrameStats(count, mean, std, n, m)


def depth_frame_paths(folder: PathLike) -> List[Path]:
    """The depth images of a folder (``*.png``, ``*.tif``, ``*.tiff``, ``*.pgm``), sorted by
    name."""
    d = Path(folder)
    if not d.is_dir():
        raise FileFormatError(f"{d}: not a folder of depth frames")
    paths = sorted(p for p in d.iterdir() if p.suffix.lower() in (".png", ".tif", ".tiff", ".pgm"))
    if not paths:
        raise FileFormatError(f"{d}: no depth images (PNG/TIFF/PGM) in the folder")
    return paths


def read_depth_frames(paths: Sequence[PathLike]) -> Iterable[np.ndarray]:
    """Yield the 16-bit depth frames of ``paths`` one at a time ((H, W) uint16, millimetres)."""
    import cv2

    first = None
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise FileFormatError(f"{p}: not a readable image")
        if img.ndim != 2 or img.dtype != np.uint16:
            raise FileFormatError(
                f"{p}: a depth frame must be a 16-bit one-channel image (millimetres), got "
                f"{img.dtype} of shape {img.shape}"
            )
        if first is None:
            first = (p, img.shape)
        elif img.shape != first[1]:
            raise InvalidInputError(
                f"frames of different sizes in one stack: {p} is {img.shape}, {first[0]} was "
                f"{first[1]}"
            )
        yield img
