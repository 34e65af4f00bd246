"""`rangefuse evaluate`: compare a co-registered range camera's frames with the reference."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "evaluate"
HELP = "compare a co-registered range camera's depth frames with the reference scan"
DESCRIPTION = """\
Measure a range camera against the reference scan it was co-registered to (rangefuse coreg):
the synthetic depth image of the reference (mean of the points per pixel), the per-pixel count,
mean and standard deviation of a stack of depth frames (pixels with fewer valid frames than
--min-count are masked; default: all frames), the depth difference reference - device, its
standard deviation and the shares of pixels within intervals.

--frames is a folder of 16-bit depth PNGs in millimetres (0 = invalid). Writes in --out:
report.json, report.md, synthetic_depth.png, valid_count.png, mean_depth.png, std_depth.png,
depth_difference.png, density_difference.png, density_std.png.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--reference", required=True, metavar="SCAN", help="reference scan (.ptx/.e57)")
    p.add_argument(
        "--pose",
        required=True,
        metavar="REPORT",
        help="rangefuse coreg's report.json (its t_device_reference), or a text file of 4 rows "
        "of 4 numbers",
    )
    p.add_argument(
        "--frames", required=True, metavar="DIR", help="folder of 16-bit depth PNGs (mm)"
    )
    p.add_argument("--intrinsics", required=True, metavar="JSON", help="the device's intrinsics")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--min-count", type=int, metavar="N", help="valid frames a pixel needs")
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
        help="leave out reference pixels whose points spread more in depth (default 0.05 m)",
    )
    p.add_argument("--threads", type=int, metavar="N", help="threads of the core's kernels")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary")


def read_pose(path: str):
    """``t_device_reference`` from a coreg report.json or a 4x4 text file."""
    import numpy as np

    from ..errors import FileFormatError
    from ..report import read_report

    p = Path(path)
    if p.suffix.lower() == ".json":
        doc = read_report(p)
        t = (doc.get("results") or {}).get("t_device_reference")
        if t is None:
            raise FileFormatError(f"{p}: the report has no results.t_device_reference")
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
        raise FileFormatError(f"{p}: t_device_reference must be a finite 4x4 matrix")
    return t


def run(args: argparse.Namespace) -> int:
    from .fuse import read_intrinsics
    from ..evaluation import evaluate
    from ..outputs import OutputFolder, check_output_folder

    check_output_folder(args.out)
    intr = read_intrinsics(args.intrinsics)
    t = read_pose(args.pose)
    result = evaluate(
        args.reference,
        t,
        args.frames,
        intr,
        min_count=args.min_count,
        nearest=args.nearest,
        front_tolerance_m=None if args.plain_mean else args.front_tolerance,
        max_spread_m=args.max_spread,
        num_threads=args.threads,
    )
    rep = result.report("evaluate")
    rep.add_input("reference", args.reference)
    rep.add_input("pose", args.pose)
    rep.add_input("frames", args.frames, units="mm")
    rep.add_input("intrinsics", args.intrinsics)
    out = Path(args.out)
    with OutputFolder(out) as folder:
        result.write(folder.stage, report=rep)
    if not args.quiet:
        r = result.results()

        def mm(v):
            return "n/a" if v is None else f"{1000 * v:.1f} mm"

        lines = [
            f"frames: {r['frames']}; pixels compared: {r['valid_pixels']} "
            f"({100 * r['valid_share']:.1f}%)",
            f"depth difference (reference - device): mean {mm(r.get('mean_difference_m'))}, "
            f"median {mm(r.get('median_difference_m'))}, std {mm(r.get('std_difference_m'))}",
            f"device depth std per pixel: median {mm(r.get('median_std_m'))}",
        ]
        for s in r.get("shares_within", []):
            lines.append(f"within [{s['low_m']:g}, {s['high_m']:g}] m: {100 * s['share']:.1f}%")
        lines.append(f"outputs: {out}/")
        sys.stdout.write("\n".join(lines) + "\n")
    return 0
