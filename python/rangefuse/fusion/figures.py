"""The fusion's figures: the terrain paper's Figure 3 views of a run, as PNGs."""

from __future__ import annotations

from pathlib import Path
import contextlib
from typing import TYPE_CHECKING, Any, Dict, Optional, Union

import numpy as np

from ..figures import height_views, legend_patches, pyplot, save_figure
from .merge import LASER

if TYPE_CHECKING:  # pragma: no cover
    from .result import FusionResult


#: The fine-region panel's legend: the value of each kind of ground cell.
MASK_LABELS = (("ground (Kinect)", 0), ("fine region", 1), ("laser used", 2))


def fusion_figures(
    result: FusionResult, out_dir: Union[str, Path], *, stages: Optional[Any] = None
) -> Dict[str, Path]:
    """The terrain paper's Figure 3 views of a fusion run, as PNGs in ``out_dir``.

    Writes ``kinect.png`` (the Kinect surface), ``laser.png`` (the aligned laser surface),
    ``fine_mask.png`` (the fine regions and where the laser was used), ``fused.png`` (the
    fused surface) and ``overview.png`` (all four). Returns the paths by name.

    Parameters
    ----------
    result : FusionResult
    out_dir : str or Path
    stages : rangefuse.progress.Stages, optional
        Times each figure as a stage named for its file (and advances its progress bar).
    """

    def stage(name: str) -> Any:
        return stages.stage(name) if stages is not None else contextlib.nullcontext()

    out = Path(out_dir)
    grid = result.grid
    extent = grid.extent
    # Display cells: no finer than the grid, and at most ~700 across.
    cell = max(0.6 * grid.cell_m, (extent[1] - extent[0]) / 700)
    kin = result.kinect_ground
    las = result.laser_ground
    fused = result.points_ground
    mask = np.zeros(result.labels.shape, dtype=np.uint8)
    mask[result.labels > 0] = 1
    mask[result.laser_cells] = 2
    panels = {
        "kinect.png": ("(a) Kinect surface", kin),
        "laser.png": ("(b) laser surface, aligned", las),
        "fused.png": ("(d) fused surface", fused),
    }
    lo = float(np.nanpercentile(kin[:, 2], 0.5))
    hi = float(np.nanpercentile(np.concatenate([kin[:, 2], las[:, 2]]), 99.8))
    paths: Dict[str, Path] = {}
    for name, (title, pts) in panels.items():
        with stage(name):
            fig = height_views([(title, pts)], extent, cell_m=cell, vmin=lo, vmax=hi, ncols=1)
            paths[name] = save_figure(fig, out / name)
    with stage("fine_mask.png"):
        plt = pyplot()
        fig, ax = plt.subplots(
            figsize=(5.2, 5.2 * (extent[3] - extent[2]) / (extent[1] - extent[0]))
        )
        grey = plt.get_cmap("Greys")
        ax.imshow(mask, origin="lower", extent=extent, cmap=grey, vmin=0, vmax=2,
                  interpolation="nearest")  # fmt: skip
        legend_patches(ax, [(name, grey(v / 2)) for name, v in MASK_LABELS])
        ax.set_title("(c) fine regions and where the laser was used", fontsize=10)
        ax.set_xlabel("x on the ground (m)")
        ax.set_ylabel("y on the ground (m)")
        paths["fine_mask.png"] = save_figure(fig, out / "fine_mask.png")
    n_laser = int(np.sum(result.source == LASER))
    views = [
        ("(a) Kinect", kin),
        ("(b) laser, aligned", las),
        ("(c) fine regions", mask),
        (f"(d) fused ({n_laser} laser points)", fused),
    ]
    with stage("overview.png"):
        fig = height_views(views, extent, cell_m=cell, vmin=lo, vmax=hi, labels=MASK_LABELS)
        paths["overview.png"] = save_figure(fig, out / "overview.png")
    return paths


__all__ = ["fusion_figures"]
