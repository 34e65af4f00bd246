"""`rangefuse evaluate`: compare a co-registered range camera's frames with the reference."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._reference_args import add_reference_arguments, reference_options

NAME = "evaluate"
HELP = "compare a co-registered range camera's depth frames with the reference scan"
DESCRIPTION = """\
Measure a range camera against the reference scan it was co-registered to (rangefuse coreg):
the reference's scan grid as a surface drawn into the camera with a z-buffer (--surface mesh,
the default for a grid and a camera without distortion; --surface points: the mean of the
points per pixel), device pixels in the scanner's shadow masked and counted as "not seen by the
reference", the per-pixel count, mean and standard deviation of a stack of depth frames (pixels
with fewer valid frames than --min-count are masked; default: 90% of the frames), the depth
difference reference - device, its standard deviation and the shares of pixels within
intervals. Settings that leave no pixel to compare are an error.

--pose takes t_device_scanner (the scan's own frame) from a coreg report.json, or a 4x4 text
file in the frame --pose-frame names (scanner, or registered: the scan header's frame).
--frames is a folder of 16-bit depth PNGs in millimetres (0 = invalid). Writes in --out:
report.json, curves.npz (binned curves, histogram), images.npz (per-pixel images), report.md,
synthetic_depth.png, valid_count.png, mean_depth.png, std_depth.png, depth_difference.png,
density_difference.png, density_std.png.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--reference", required=True, metavar="SCAN", help="reference scan (.ptx/.e57)")
    p.add_argument(
        "--pose",
        required=True,
        metavar="REPORT",
        help="rangefuse coreg's report.json (its t_device_scanner), or a text file of 4 rows "
        "of 4 numbers (see --pose-frame)",
    )
    p.add_argument(
        "--pose-frame",
        choices=("scanner", "registered"),
        default="scanner",
        help="the frame the pose maps into the device: the scan's own (t_device_scanner, the "
        "default) or its header's registered frame (t_device_registered)",
    )
    p.add_argument(
        "--frames", required=True, metavar="DIR", help="folder of 16-bit depth PNGs (mm)"
    )
    p.add_argument("--intrinsics", required=True, metavar="JSON", help="the device's intrinsics")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--min-count",
        type=int,
        metavar="N",
        help="valid frames a pixel needs (default: 90%% of the frames, see --min-share)",
    )
    p.add_argument(
        "--min-share",
        type=float,
        default=0.9,
        metavar="S",
        help="without --min-count, the share of the frames a pixel needs (default 0.9)",
    )
    p.add_argument(
        "--surface",
        choices=("auto", "mesh", "points"),
        default="auto",
        help="the reference as a z-buffered surface of its grid (mesh) or its points",
    )
    p.add_argument(
        "--max-edge",
        type=float,
        default=0.15,
        metavar="M",
        help="the surface's longest edge; longer ones are depth edges (default 0.15 m)",
    )
    p.add_argument("--shadow-tolerance", type=float, default=0.1, metavar="M",
                   help="a device point this far beyond the scanner's range is in its shadow "
                   "(default 0.1 m)")  # fmt: skip
    add_reference_arguments(p)
    p.add_argument("--nearest", action="store_true", help="nearest reference point per pixel")
    p.add_argument(
        "--front-tolerance",
        type=float,
        default=0.05,
        metavar="M",
        help="average the reference points within this of each pixel's nearest one (default "
        "0.05 m); --plain-mean averages all of them (the paper's equation 1)",
    )
    p.add_argument("--plain-mean", action="store_true", help="the plain mean per pixel")
    p.add_argument(
        "--max-spread",
        type=float,
        default=0.05,
        metavar="M",
        help="leave out mixed reference pixels: points spreading more in depth, or (mesh) a "
        "surface this much behind a depth edge within one scanner step (default 0.05 m)",
    )
    p.add_argument("--threads", type=int, metavar="N", help="threads of the core's kernels")


def read_pose(path: str, frame: str = "scanner", scan=None):
    """``(t_device_X, X, scan index or None)`` from a coreg report.json or a 4x4 text file;
    ``X`` is ``frame`` ("scanner" or "registered")."""
    import numpy as np

    from ..errors import FileFormatError
    from ..report import read_report

    p = Path(path)
    key = f"t_device_{frame}"
    index = None
    if p.suffix.lower() == ".json":
        doc = read_report(p)
        res = doc.get("results") or {}
        t = res.get(key)
        if t is None:
            raise FileFormatError(f"{p}: the report has no results.{key}")
        index = (res.get("scan") or {}).get("index")
    else:
        try:
            t = np.loadtxt(p, ndmin=2)
        except (OSError, ValueError) as exc:
            raise FileFormatError(f"{p}: not a 4x4 matrix ({exc})") from exc
    try:
        t = np.asarray(t, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise FileFormatError(f"{p}: t_device_reference is not a 4x4 matrix of numbers") from exc
    if t.shape != (4, 4) or not np.isfinite(t).all():
        raise FileFormatError(f"{p}: {key} must be a finite 4x4 matrix")
    return t, index


def run(args: argparse.Namespace) -> int:
    from ..errors import InvalidInputError
    from ..evaluation import evaluate
    from ..outputs import OutputFolder, check_output_folder
    from ..ptx import read_reference
    from ._output import emit_summary
    from .fuse import read_intrinsics

    check_output_folder(args.out)
    intr = read_intrinsics(args.intrinsics)
    t, index = read_pose(args.pose, args.pose_frame)
    opts = reference_options(args)
    if opts["scan"] is None and index is not None:
        opts["scan"] = int(index)  # the scan the pose was found on
    elif index is not None and opts["scan"] != index:
        raise InvalidInputError(
            f"--scan {opts['scan']}, but {args.pose} is the pose of scan {index}"
        )
    scan = read_reference(args.reference, **opts)
    if args.pose_frame == "registered":
        t = t @ scan.t_registered_scanner  # t_device_scanner
    result = evaluate(
        scan,
        t,
        args.frames,
        intr,
        min_count=args.min_count,
        min_count_share=args.min_share,
        surface=args.surface,
        surface_max_edge_m=args.max_edge,
        shadow_tolerance_m=args.shadow_tolerance,
        nearest=args.nearest,
        front_tolerance_m=None if args.plain_mean else args.front_tolerance,
        max_spread_m=args.max_spread,
        num_threads=args.threads,
    )
    rep = result.report("evaluate")
    rep.add_input("reference", args.reference)
    rep.add_input("pose", args.pose)
    rep.parameters["pose_frame"] = args.pose_frame
    rep.parameters["scan"] = {"index": scan.scan_index, "count": scan.scan_count,
                              "grid_order": (scan.grid_order.to_dict()
                                             if scan.grid_order else None)}  # fmt: skip
    rep.add_input("frames", args.frames, units="mm")
    rep.add_input("intrinsics", args.intrinsics)
    out = Path(args.out)
    with OutputFolder(out) as folder:
        result.write(folder.stage, report=rep)

    def text() -> None:
        r = result.results()

        def mm(v):
            return "n/a" if v is None else f"{1000 * v:.1f} mm"

        lines = [
            f"compared: {100 * r['compared_share_of_device']:.1f}% of the "
            f"{r['device_valid_pixels']} pixels the device measured ({r['valid_pixels']} "
            f"pixels; {r['not_seen_by_reference_pixels']} not seen by the reference)",
            f"frames: {r['frames']}, min count {r['min_count']}; surface: {r['surface']}",
            f"depth difference (reference - device): mean {mm(r.get('mean_difference_m'))}, "
            f"median {mm(r.get('median_difference_m'))}, std {mm(r.get('std_difference_m'))}",
            f"device depth std per pixel: median {mm(r.get('median_std_m'))}",
        ]
        for s in r.get("shares_within", []):
            lines.append(f"within [{s['low_m']:g}, {s['high_m']:g}] m: {100 * s['share']:.1f}%")
        lines.append(f"outputs: {out}/")
        sys.stdout.write("\n".join(lines) + "\n")

    emit_summary(args, rep, text, out)
    return 0
