"""`rangefuse segment`: the RGB-D segmentation of the terrain paper on image files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Dict

from ._output import emit_summary
from ._settings import Option, add_set_option, add_setting_options, setting_overrides

NAME = "segment"
HELP = "segment an RGB(-D) image: Gaussian mixture with bias field and edge term"
DESCRIPTION = """\
Segment a colour (or grey) image into --n-classes classes with the terrain paper's model
(section 2.2): a local Gaussian mixture with a smooth multiplicative bias field (uneven
lighting) and an edge-weighted regulariser, minimised by alternating exact steps until the
relative energy change is below delta.

With --depth (a depth image registered to the colour image: 16-bit PNG/TIFF scaled by
--depth-scale, or NPY in metres) and --intrinsics (the depth camera), the classes are turned
into the fine-region mask of `rangefuse fuse --mask` (connected regions rising more than
--threshold above the RANSAC ground plane) and the regions the laser scanner should scan.
The depth also enters the mixture as a channel with --depth-channel (inverse_depth, elevation
or given); by default only the colour is segmented, as in the paper.

Outputs in --out: labels.png (the class of each pixel, 0..K-1; 255 = excluded),
memberships.npz (memberships, labels, bias_field, means, covariances, weights, energy),
label_map.png, contours.png, segmentation.png (the paper's Fig. 2(b), (c)), and with a depth
map fine_mask.png (255 = fine, over the depth image); report.json last. Each written
atomically.

Settings: --config FILE (TOML, see `rangefuse dump-config segment`), then the options below.
"""


#: The segmentation settings `segment` takes as options (type, choices, default and help from
#: :class:`rangefuse.segmentation.SegmentationConfig`); any other: ``--set KEY=VALUE``.
SETTING_OPTIONS = (
    Option("--n-classes", "n_classes", "K"),
    Option("--covariance", "covariance"),
    Option("--lambda", "lam", "L"),
    Option("--sigma", "sigma_px", "PX"),
    Option("--init", "init"),
    Option("--seed", "seed", "N"),
    Option("--max-iterations", "max_iterations", "N"),
    Option("--threads", "num_threads", "N"),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--image", required=True, metavar="FILE", help="colour or grey image (PNG, ...)")
    p.add_argument("--depth", metavar="FILE", help="depth image registered to --image")
    from .fuse import add_depth_options

    add_depth_options(p)
    p.add_argument(
        "--intrinsics", metavar="FILE", help="depth camera intrinsics JSON (for the fine mask)"
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    g = p.add_argument_group("segmentation settings (override --config)")
    g.add_argument("--config", metavar="FILE", help="TOML settings (rangefuse dump-config segment)")
    from ..ground import FineConfig
    from ..segmentation.config import SegmentationConfig

    g.add_argument(
        "--depth-channel",
        choices=("none", "inverse_depth", "elevation", "given"),
        default="none",
        help="use the depth as a mixture channel (default none: colour only, as the paper)",
    )
    add_setting_options(g, SegmentationConfig, SETTING_OPTIONS)
    # The fine mask's threshold is the fusion's (fine.threshold_m), not a segmentation setting.
    add_setting_options(g, FineConfig, [Option("--threshold", "threshold_m", "M")], dest_prefix="")
    add_set_option(g, "segment")


def _read_image(path: str):
    import cv2
    import numpy as np

    from ..errors import FileFormatError
    from ..io import _check_readable

    p = _check_readable(path)
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise FileFormatError(f"{p}: not a readable image")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]  # alpha dropped
    if img.ndim == 3:
        img = np.ascontiguousarray(img[..., ::-1])  # OpenCV's BGR -> RGB
    return img


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from .fuse import read_intrinsics
    from ..errors import InvalidInputError
    from ..outputs import OutputFolder, check_output_folder
    from .fuse import read_depth
    from ..segmentation import (
        SegmentationConfig,
        segment,
    )

    out = check_output_folder(args.out)
    if not (np.isfinite(args.threshold_m) and args.threshold_m > 0):
        raise InvalidInputError(
            f"`--threshold` must be a finite elevation > 0 metres, got {args.threshold_m}"
        )
    cfg = SegmentationConfig.load(args.config) if args.config else SegmentationConfig()
    over: Dict[str, Any] = setting_overrides(args)
    if args.depth_channel != "none":
        over["depth_channel"] = args.depth_channel
    cfg = cfg.replace(**over) if over else cfg
    image = _read_image(args.image)
    depth = read_depth(args, args.depth) if args.depth else None
    intr = read_intrinsics(args.intrinsics) if args.intrinsics else None
    channel = depth if args.depth_channel != "none" else None
    result = segment(image, channel, config=cfg, intrinsics=intr)
    with OutputFolder(out) as folder:
        rep = _write(args, folder.stage, result, image, depth, intr, cfg)
    emit_summary(args, rep, lambda: _print_summary(args, rep, result, out), out)
    return 0


def _write(args, out: Path, result, image, depth, intr, cfg):
    """Every output into ``out`` (the staging folder), report.json last."""
    import numpy as np

    from .. import io
    from ..report import Report
    from ..segmentation import fine_regions_from_segmentation, labels_to_depth

    rep = Report("segment", parameters=cfg.to_dict())
    rep.parameters["depth_channel_used"] = args.depth_channel
    rep.parameters["threshold_m"] = args.threshold_m
    rep.add_input("image", args.image)
    if args.depth:
        rep.add_input(
            "depth", args.depth, depth_scale=args.depth_scale, depth_format=args.depth_format
        )
    if args.intrinsics:
        rep.add_input("intrinsics", args.intrinsics)
    rep.timings_s.update(result.timings_s)
    rep.results.update(result.summary())
    if not result.converged:
        rep.warnings.append(f"not converged in {result.iterations} iterations")

    labels_u8 = np.where(result.labels >= 0, result.labels, 255).astype(np.uint8)
    io.write_png(out / "labels.png", labels_u8)
    with io.atomic_path(out / "memberships.npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(
                fh, memberships=result.memberships, labels=result.labels,
                bias_field=result.bias_field, means=result.means,
                covariances=result.covariances, weights=result.weights, energy=result.energy,
            )  # fmt: skip
    figures = result.save_figures(image, out)
    rep.results["figures"] = sorted(figures)

    if depth is not None:
        if intr is None:
            rep.warnings.append("no --intrinsics: no fine-region mask (it needs the ground plane)")
        else:
            lab_d = labels_to_depth(result.labels, np.nan_to_num(depth))
            fine = fine_regions_from_segmentation(
                lab_d, np.nan_to_num(depth), intr, threshold_m=args.threshold_m
            )
            io.write_png(out / "fine_mask.png", np.where(fine.mask, 255, 0).astype(np.uint8))
            rep.results["fine_regions"] = [
                {
                    "id": r.id, "label": r.label, "pixels": r.pixels, "bbox_px": r.bbox_px,
                    "bbox_kinect_m": r.bbox_kinect_m, "bbox_ground_m": r.bbox_ground_m,
                    "median_elevation_m": r.median_elevation_m,
                    "max_elevation_m": r.max_elevation_m,
                }
                for r in fine.regions
            ]  # fmt: skip
            rep.results["fine_pixels"] = int(fine.mask.sum())
    for w in rep.warnings:
        sys.stderr.write(f"rangefuse: warning: {w}\n")
    rep.write(out / "report.json")
    return rep


def _print_summary(args, rep, result, out: Path) -> None:
    counts = result.summary()["class_pixels"]
    lines = [
        (
            f"classes: {result.n_classes} ({', '.join(str(c) for c in counts)} pixels), "
            f"channels {', '.join(result.channels)}"
        ),
        (
            f"iterations: {result.iterations}, converged {result.converged}, energy "
            f"{result.energy[0]:.6g} -> {result.energy[-1]:.6g}"
        ),
    ]
    if "fine_regions" in rep.results:
        lines.append(
            f"fine regions: {len(rep.results['fine_regions'])} "
            f"({rep.results['fine_pixels']} pixels above {args.threshold_m} m)"
        )
    lines.append(f"time: {sum(result.timings_s.values()):.2f} s; outputs: {out}/")
    sys.stdout.write("\n".join(lines) + "\n")
