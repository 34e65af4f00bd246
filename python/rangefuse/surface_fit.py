"""A scanned surface denoised by robust local plane fits (a moving-least-squares projection).

Each sample of a range scanner carries its noise; the surface is smooth over a few sample
spacings. :func:`fit_surface` projects each point onto a weighted least-squares plane of its
``k`` nearest neighbours (Alexa et al., "Computing and rendering point set surfaces", 2003),
reweighted by Tukey's biweight of each neighbour's residual in units of its own noise so that
the samples across a step or an edge get no weight (as in Fleishman, Cohen-Or and Silva, "Robust
moving least-squares fitting with sharp features", 2005). A point that is an outlier of its own
plane (a wall sample beside a top) stays where it is. The Rust core does the work
(``rust/rangefuse-core/src/surface_fit.rs``, whose docstring has the details).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from . import _core
from ._validate import as_points, check_count, check_num_threads
from .errors import InvalidInputError


@dataclass(frozen=True)
class SurfaceFit:
    """What :func:`fit_surface` returns, one row per input point, in input order.

    Attributes
    ----------
    points : (N, 3) float64
        Each point projected onto its plane (unmoved where ``moved`` is False), data units.
    normals : (N, 3) float64
        The unit normal of each point's plane (zeros where none was fitted).
    sigma : (N,) float64
        The standard uncertainty of each output point along its normal, data units: the noise
        propagated through its plane's fit (the point's own noise where unmoved).
    moved : (N,) bool
        Whether the point was projected.
    noise_sigma : float
        The noise of one sample used (given, or estimated from the data), data units.
    """

    points: np.ndarray
    normals: np.ndarray
    sigma: np.ndarray
    moved: np.ndarray
    noise_sigma: float


def fit_surface(
    points: np.ndarray,
    weights: Optional[np.ndarray] = None,
    *,
    k: int = 24,
    noise_sigma: Optional[float] = None,
    iterations: int = 3,
    num_threads: Optional[int] = None,
) -> SurfaceFit:
    """Project each point onto a robust weighted plane of its ``k`` nearest neighbours.

    Parameters
    ----------
    points : (N, 3) float64
        N >= 8 finite samples of a surface.
    weights : (N,) float64, optional
        The number of samples each point stands for (a voxel mean of n samples: n), > 0;
        default 1 each. A point's noise is ``noise_sigma / sqrt(weight)``.
    k : int
        Neighbours of each fit, the point itself included, 8 <= k <= N.
    noise_sigma : float, optional
        The noise of one sample along the surface normal, data units, > 0; default: estimated
        from the data (1.4826 times the median residual of the samples to their first planes).
    iterations : int
        Tukey reweighting rounds, 1-100.
    num_threads : int, optional
        Threads for this call (default: rayon's pool).

    Returns
    -------
    SurfaceFit
    """
    p = as_points(points, "points", min_count=8)
    if weights is None:
        w = np.ones(len(p))
    else:
        w = np.ascontiguousarray(weights, dtype=np.float64)
        if w.shape != (len(p),):
            raise InvalidInputError(f"`weights` must have shape ({len(p)},), got {w.shape}")
    k = check_count(k, "k")
    it = check_count(iterations, "iterations")
    sig = None if noise_sigma is None else float(noise_sigma)
    out, normals, sigma, moved, used = _core.fit_surface(
        p, w, k, sig, it, check_num_threads(num_threads)
    )
    return SurfaceFit(out, normals, sigma, moved, float(used))


__all__ = ["SurfaceFit", "fit_surface"]
