"""The model's filters (OpenCV): the local window ``G`` as a symmetric operator, the
edge-weighted regulariser's coupling, the edge indicator."""

from __future__ import annotations

import math
from typing import Optional, Tuple

import numpy as np

from .config import SegmentationConfig

__all__ = ["Coupling", "Window", "edge_indicator"]


class Window:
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


class Coupling:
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


def edge_indicator(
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
