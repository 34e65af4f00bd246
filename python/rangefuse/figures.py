"""PNG figures (matplotlib, Agg backend): height-coloured views as in the terrain paper's Fig. 3.

The fusion's own figures are drawn from these in :mod:`rangefuse.fusion.figures`.

Views are drawn from above in the ground frame (x-y on the ground plane), each point cloud
rasterised as the mean elevation per cell, all with one colour scale. Every PNG is written
atomically.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence, Tuple, Union

import numpy as np

from .io import atomic_path


def pyplot():
    """matplotlib's ``pyplot`` on the Agg backend (figures are rendered to files only)."""
    import matplotlib

    matplotlib.use("Agg", force=True)  # no display: render to files only
    import matplotlib.pyplot as plt

    return plt


def height_raster(
    points_ground: np.ndarray,
    extent: Tuple[float, float, float, float],
    cell_m: float,
) -> np.ndarray:
    """Mean elevation per cell of ``points_ground`` (``(N, 3)``, ground frame, metres).

    Returns a ``(rows, cols)`` float64 image (row 0 at ``ymin``), NaN where no point fell.
    """
    x0, x1, y0, y1 = extent
    cols = max(1, int(np.ceil((x1 - x0) / cell_m)))
    rows = max(1, int(np.ceil((y1 - y0) / cell_m)))
    c = np.floor((points_ground[:, 0] - x0) / cell_m).astype(np.int64)
    r = np.floor((points_ground[:, 1] - y0) / cell_m).astype(np.int64)
    ok = (c >= 0) & (c < cols) & (r >= 0) & (r < rows)
    flat = r[ok] * cols + c[ok]
    s = np.bincount(flat, weights=points_ground[ok, 2], minlength=rows * cols)
    n = np.bincount(flat, minlength=rows * cols)
    with np.errstate(invalid="ignore", divide="ignore"):
        img = s / n
    img[n == 0] = np.nan
    return img.reshape(rows, cols)


def save_figure(fig, path: Union[str, Path], dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG atomically and close it."""
    plt = pyplot()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format="png", bbox_inches="tight")
    finally:
        plt.close(fig)
    return Path(path)


def height_views(
    panels: Sequence[Tuple[str, np.ndarray]],
    extent: Tuple[float, float, float, float],
    *,
    cell_m: float,
    vmin: Optional[float] = None,
    vmax: Optional[float] = None,
    cmap: str = "terrain",
    ncols: int = 2,
):
    """A figure of height-coloured top views, one panel per ``(title, points_ground)``.

    A panel's array may also be a ``(rows, cols)`` image already (drawn with ``extent``).
    Returns the matplotlib figure.
    """
    plt = pyplot()
    images = []
    for title, data in panels:
        is_image = data.dtype.kind in "bu" or data.shape[1] != 3
        img = data if is_image else height_raster(data, extent, cell_m)
        images.append((title, img))
    finite = [im[np.isfinite(im)] for _, im in images if im.dtype.kind == "f"]
    allv = np.concatenate(finite) if finite else np.zeros(1)
    lo = vmin if vmin is not None else float(np.percentile(allv, 0.5)) if allv.size else 0.0
    hi = vmax if vmax is not None else float(np.percentile(allv, 99.8)) if allv.size else 1.0
    n = len(images)
    ncols = min(ncols, n)
    nrows = int(np.ceil(n / ncols))
    w = extent[1] - extent[0]
    h = extent[3] - extent[2]
    aspect = h / w if w > 0 else 1.0
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(5.2 * ncols, 5.2 * aspect * nrows + 0.6), squeeze=False
    )
    mappable = None
    for i, (ax, (title, img)) in enumerate(zip(axes.ravel(), images)):
        if img.dtype.kind in "bu":  # a label image: grey levels, not heights
            ax.imshow(img, origin="lower", extent=extent, cmap="Greys", vmin=0,
                      vmax=max(1, int(img.max())), interpolation="nearest")  # fmt: skip
        else:
            mappable = ax.imshow(
                img * 1000.0, origin="lower", extent=extent, cmap=cmap,
                vmin=lo * 1000.0, vmax=hi * 1000.0, interpolation="nearest",
            )  # fmt: skip
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x on the ground (m)")
        if i % ncols == 0:
            ax.set_ylabel("y on the ground (m)")
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    if mappable is not None:
        fig.colorbar(mappable, ax=axes.ravel().tolist(), shrink=0.8, label="elevation (mm)")
    return fig


__all__ = ["height_raster", "height_views", "pyplot", "save_figure"]
