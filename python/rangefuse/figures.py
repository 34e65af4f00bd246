"""PNG figures (matplotlib, Agg backend): height-coloured views as in the terrain paper's Fig. 3.

The fusion's own figures are drawn from these in :mod:`rangefuse.fusion.figures`.

Views are drawn from above in the ground frame (x-y on the ground plane), each point cloud
rasterised as the mean elevation per cell, all with one colour scale. Elevations are coloured by
matplotlib's ``terrain`` map cut below its white top (:func:`elevation_cmap`), so that the
highest surfaces stay coloured and white means "no data" alone, which each panel's legend
says. Every PNG is written atomically.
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


#: Colour of a cell no point fell in.
NO_DATA_COLOUR = "white"


def elevation_cmap(name: str = "terrain"):
    """The elevation colormap: ``terrain`` without its top fifth, which fades to white.

    Parameters
    ----------
    name : str
        A matplotlib colormap; only ``terrain`` is cut (its top runs into white, the colour of
        "no data"), any other is returned as it is.

    Returns
    -------
    matplotlib.colors.Colormap
        With its "bad" (NaN) colour set to :data:`NO_DATA_COLOUR`.
    """
    import matplotlib
    from matplotlib.colors import LinearSegmentedColormap

    base = matplotlib.colormaps[name]
    if name == "terrain":  # from 0.8 up, terrain turns from brown to white
        base = LinearSegmentedColormap.from_list(
            "terrain_no_white", base(np.linspace(0.0, 0.8, 256))
        )
    return base.with_extremes(bad=NO_DATA_COLOUR)


def legend_patches(ax, entries: Sequence[Tuple[str, object]], **kwargs: object) -> None:
    """A legend of coloured squares on ``ax``: ``[(label, colour), ...]``."""
    from matplotlib.patches import Patch

    handles = [Patch(facecolor=c, edgecolor="0.3", label=label) for label, c in entries]
    ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.85, **kwargs)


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
    labels: Sequence[Tuple[str, int]] = (),
):
    """A figure of height-coloured top views, one panel per ``(title, points_ground)``.

    A panel's array may also be a ``(rows, cols)`` image already (drawn with ``extent``); a
    label image (integer dtype) is drawn in grey levels and legended with ``labels``
    (``[(name, value), ...]``). Every height panel's legend names the no-data colour; the
    colour bar gives the elevations. Returns the matplotlib figure.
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
    colours = elevation_cmap(cmap)
    for i, (ax, (title, img)) in enumerate(zip(axes.ravel(), images)):
        if img.dtype.kind in "bu":  # a label image: grey levels, not heights
            top = max(1, int(img.max()), *(v for _, v in labels))
            grey = plt.get_cmap("Greys")
            ax.imshow(img, origin="lower", extent=extent, cmap=grey, vmin=0, vmax=top,
                      interpolation="nearest")  # fmt: skip
            if labels:
                legend_patches(ax, [(name, grey(v / top)) for name, v in labels])
        else:
            mappable = ax.imshow(
                img * 1000.0, origin="lower", extent=extent, cmap=colours,
                vmin=lo * 1000.0, vmax=hi * 1000.0, interpolation="nearest",
            )  # fmt: skip
            legend_patches(ax, [("no data", NO_DATA_COLOUR)])
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("x on the ground (m)")
        if i % ncols == 0:
            ax.set_ylabel("y on the ground (m)")
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    if mappable is not None:
        fig.colorbar(mappable, ax=axes.ravel().tolist(), shrink=0.8, label="elevation (mm)")
    return fig


__all__ = ["NO_DATA_COLOUR", "elevation_cmap", "height_raster", "height_views", "legend_patches",
           "pyplot", "save_figure"]  # fmt: skip
