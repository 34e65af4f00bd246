"""Figures of a co-registration (control points, residuals) and of an evaluation (the
co-registration paper's Figures 4-12), as PNGs."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict

import numpy as np

from .io import PathLike

__all__ = ["coreg_figures", "evaluation_figures"]


def _image_panel(fig, ax, img, title, label, cmap="viridis", vmin=None, vmax=None):
    m = ax.imshow(img, cmap=cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("column (px)")
    ax.set_ylabel("row (px)")
    fig.colorbar(m, ax=ax, shrink=0.8, label=label)


def evaluation_figures(result: Any, out_dir: PathLike) -> Dict[str, Path]:
    """The paper's Figures 4-12 for one device, as PNGs in ``out_dir``."""
    from .figures import pyplot, save_figure

    plt = pyplot()
    out = Path(out_dir)
    st, cmp_, syn = result.stats, result.comparison, result.synthetic
    paths: Dict[str, Path] = {}
    fig, ax = plt.subplots(figsize=(6, 4.6))
    _image_panel(fig, ax, syn.depth, "synthetic depth image of the reference (eq. 1)", "depth (m)")
    paths["synthetic_depth"] = save_figure(fig, out / "synthetic_depth.png")
    fig, ax = plt.subplots(figsize=(6, 4.6))
    _image_panel(fig, ax, st.count, f"valid readings per pixel ({st.frames} frames)", "frames",
                 cmap="gray", vmin=0, vmax=st.frames)  # fmt: skip
    paths["valid_count"] = save_figure(fig, out / "valid_count.png")
    for name, img, title, label in (
        ("mean_depth", st.mean, "mean depth", "depth (m)"),
        ("std_depth", st.std, "standard deviation of the depth", "std (m)"),
    ):
        fig, (a, b) = plt.subplots(1, 2, figsize=(11.5, 4.2))
        fig.subplots_adjust(wspace=0.45)
        fin = img[np.isfinite(img)]
        hi = float(np.percentile(fin, 99)) if fin.size else 1.0
        _image_panel(fig, a, img, title, label, vmin=0 if name == "std_depth" else None,
                     vmax=hi if name == "std_depth" else None)  # fmt: skip
        b.hist(fin, bins=80, range=(0, hi) if name == "std_depth" else None, color="0.3")
        b.set_xlabel(label)
        b.set_ylabel("pixels")
        b.set_title(f"histogram of the {title}", fontsize=10)
        paths[name] = save_figure(fig, out / f"{name}.png")
    d = cmp_.difference
    fin = d[np.isfinite(d)]
    # Colours clipped at the median plus 6 robust standard deviations, so that the noise shows;
    # the histogram spans the central 99% of the differences, tails included.
    med = float(np.median(fin)) if fin.size else 0.0
    mad = 1.4826 * float(np.median(np.abs(fin - med))) if fin.size else 0.01
    lim = max(0.01, abs(med) + 6.0 * mad)
    lo, hi = np.percentile(fin, [0.5, 99.5]) if fin.size else (-lim, lim)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11.5, 4.2))
    fig.subplots_adjust(wspace=0.45)
    _image_panel(fig, a, d, f"depth difference (reference - device), colours +-{100 * lim:.1f} cm",
                 "dz (m)", cmap="RdBu", vmin=-lim, vmax=lim)  # fmt: skip
    b.hist(fin, bins=100, range=(float(lo), float(hi) + 1e-9), color="0.3", log=True)
    b.set_xlabel("depth difference (m)")
    b.set_ylabel("pixels (log)")
    b.set_title("histogram of the depth difference", fontsize=10)
    paths["depth_difference"] = save_figure(fig, out / "depth_difference.png")
    z = st.mean[cmp_.valid]
    for name, y, key, ylabel in (
        ("density_difference", d[cmp_.valid], "difference_by_depth", "depth difference (m)"),
        ("density_std", st.std[cmp_.valid], "std_by_depth", "standard deviation (m)"),
    ):
        fig, ax = plt.subplots(figsize=(6.4, 4.4))
        ok = np.isfinite(y)
        if ok.sum() > 1:
            from matplotlib.colors import LogNorm

            # The central 96% of the values, padded: a few edge pixels metres off would
            # otherwise squeeze the bulk into one row of bins.
            ylo, yhi = np.percentile(y[ok], [2, 98])
            pad = 0.5 * max(yhi - ylo, 1e-3)
            ax.hist2d(z[ok], y[ok], bins=(80, 80), range=[[z.min(), z.max() + 1e-9],
                      [ylo - pad, yhi + pad]], cmap="Blues", cmin=1, norm=LogNorm())  # fmt: skip
            curve = cmp_.numbers.get(key, {})
            ax.plot(curve.get("depth_m", []), curve.get("mean_m", []), "r-", lw=2, label="mean")
            ax.plot(curve.get("depth_m", []), curve.get("median_m", []), "--", color="orange",
                    lw=1.5, label="median")  # fmt: skip
            ax.set_ylim(ylo - pad, yhi + pad)
            ax.legend(loc="upper left")
        ax.set_xlabel("depth z (m)")
        ax.set_ylabel(ylabel)
        ax.set_title(f"density of depth vs {ylabel.split(' (')[0]}", fontsize=10)
        paths[name] = save_figure(fig, out / f"{name}.png")
    return paths


def coreg_figures(result: Any, out_dir: PathLike) -> Dict[str, Path]:
    """The control points of a co-registration: ``matches.png`` (both images side by side,
    used matches green, rejected red) and ``residuals.png`` (reprojection residuals of the used
    control points, scaled)."""
    from .figures import pyplot, save_figure

    plt = pyplot()
    out = Path(out_dir)
    cp = result.control_points
    dev, ref = result.device_image, result.reference_image
    h = max(dev.shape[0], ref.shape[0])
    canvas = np.zeros((h, dev.shape[1] + ref.shape[1]), dtype=np.uint8)
    canvas[: dev.shape[0], : dev.shape[1]] = dev
    canvas[: ref.shape[0], dev.shape[1] :] = ref
    fig, ax = plt.subplots(figsize=(12, 12 * h / canvas.shape[1] + 0.6))
    ax.imshow(canvas, cmap="gray", interpolation="nearest")
    off = dev.shape[1]
    for mask, colour, lw in ((~cp.inliers, "red", 0.3), (cp.inliers, "lime", 0.4)):
        idx = np.flatnonzero(mask)
        if idx.size > 400:
            idx = idx[np.linspace(0, idx.size - 1, 400).astype(int)]
        for i in idx:
            ax.plot([cp.uv_device[i, 0], cp.uv_reference[i, 0] + off],
                    [cp.uv_device[i, 1], cp.uv_reference[i, 1]],
                    "-", color=colour, lw=lw)  # fmt: skip
    ax.set_title(
        f"control points: {result.control_points_matched} matched, "
        f"{result.control_points_available} with a 3D point, {result.control_points_used} used "
        f"(green); device left, reference grid right", fontsize=10,
    )  # fmt: skip
    ax.axis("off")
    paths = {"matches": save_figure(fig, out / "matches.png")}
    from .coregistration import reprojection_residuals

    used = cp.inliers
    pts = cp.points_reference[used]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    a.imshow(dev, cmap="gray", interpolation="nearest")
    if pts.shape[0]:
        import cv2

        t = result.t_device_reference
        k = result.intrinsics
        proj, _ = cv2.projectPoints(pts, cv2.Rodrigues(t[:3, :3])[0], t[:3, 3], k.matrix,
                                    np.asarray(k.distortion or []))  # fmt: skip
        proj = proj.reshape(-1, 2)
        r = cp.uv_device[used] - proj
        a.quiver(proj[:, 0], proj[:, 1], r[:, 0], r[:, 1], color="yellow", scale=0.05,
                 scale_units="xy", angles="xy", width=0.002)  # fmt: skip
        res = reprojection_residuals(pts, cp.uv_device[used], t, k)
        b.hist(res, bins=40, color="0.3")
    a.set_title("reprojection residuals (x20)", fontsize=10)
    a.axis("off")
    b.set_xlabel("reprojection error (px)")
    b.set_ylabel("control points")
    b.set_title(f"RMS {result.reprojection_error_px:.3f} px", fontsize=10)
    paths["residuals"] = save_figure(fig, out / "residuals.png")
    return paths
