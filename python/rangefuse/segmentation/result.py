"""What :func:`rangefuse.segment` returns: the labels, memberships, bias field, parameters,
energies and the starts tried; label maps and figures."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Tuple, Union

import numpy as np

from .config import SegmentationConfig

__all__ = ["Segmentation", "StartRecord"]


@dataclass(frozen=True)
class StartRecord:
    """One start tried on the coarse level.

    Attributes
    ----------
    name : str
        The start (``"homomorphic"``, ``"log_highpass"``, ``"chromaticity"``, ``"kmeans"``, or
        ``"split-merge i+j/l"``: classes ``i`` and ``j`` of the best start merged, ``l`` split).
    energy : float
        The energy ``L`` of eq. (13) after its sweeps on the coarse level, nats (comparable
        between the starts of one call: the same coarse image and the same number of sweeps).
    iterations : int
        Its sweeps on the coarse level.
    chosen : bool
        The start refined at full resolution (the lowest energy).
    """

    name: str
    energy: float
    iterations: int
    chosen: bool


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
    starts : tuple of StartRecord
        The starts tried on the coarse level and their energies (empty when the image was
        too small for a coarse level, or constant).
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
    starts: Tuple[StartRecord, ...] = ()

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
            "starts": [
                {"name": r.name, "energy": r.energy, "iterations": r.iterations,
                 "chosen": r.chosen}
                for r in self.starts
            ],
        }  # fmt: skip

    def save_figures(self, image: np.ndarray, out_dir: Union[str, Path]) -> Dict[str, Path]:
        """Write ``label_map.png`` (the colour label map), ``contours.png`` (the boundaries
        over the image) and ``segmentation.png`` (image, contours, labels, bias field side by
        side), atomically. Returns the paths by name."""
        from ..figures import pyplot, save_figure
        from ..io import write_png

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        paths = {
            "label_map.png": write_png(out / "label_map.png", self.label_image()[..., ::-1].copy()),
            "contours.png": write_png(
                out / "contours.png", self.contour_image(image)[..., ::-1].copy()
            ),
        }
        plt = pyplot()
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
