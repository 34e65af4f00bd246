"""`rangefuse fuse`: the terrain fusion pipeline on files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Dict, Optional

from ._output import emit_summary
from ._settings import Option, add_set_option, add_setting_options, setting_overrides

NAME = "fuse"
HELP = "fuse a Kinect cloud (or depth image) and a laser scan into one surface"
DESCRIPTION = """\
Fuse a Kinect cloud and a laser scanner's cloud (the terrain paper's pipeline): ground plane
and fine regions (elevation > 4 cm, or --mask), PCA common frame, ICP (ended, for a depth
image and an organised laser scan under 3 Kinect pixels apart, by the window refinement:
align.window_refine), laser inside the fine regions and Kinect outside, 2.5D Delaunay surface.

Inputs: PLY, PCD (ascii/binary/binary_compressed), XYZ/TXT, CSV, NPZ, LAS/LAZ (pip install
'rangefuse[las]'); the Kinect may also be a 16-bit depth image (PNG/TIFF, or NPY in metres)
with --intrinsics. Outputs in --out: mesh.ply (and mesh.obj with --obj), fused.ply (per-point
source 0 = Kinect, 1 = laser, sigma_<units>, region), report.json, kinect.png, laser.png,
fine_mask.png, fused.png, overview.png; each written atomically, report.json last. The mesh and
the cloud are in the Kinect input's units (--units mm in, mm out; output.units), which their
headers say; report.json gives the transforms in those units and in metres.

Settings: --config FILE (TOML, see `rangefuse dump-config fuse`), then the options below.
"""

_IMAGE_SUFFIXES = {".png", ".tif", ".tiff", ".pgm", ".npy"}


#: The fusion settings `fuse` and `demo` take as options (type, choices, default and help come
#: from :class:`rangefuse.fusion.FusionConfig`); any other setting: ``--set KEY=VALUE``. To add an
#: option for a setting, add its row here.
PIPELINE_OPTIONS = (
    Option("--threshold", "fine.threshold_m", "M"),
    Option("--buffer", "fine.buffer_m", "M"),
    Option("--fine-method", "fine.method", help="how the fine regions are found (--mask: mask)"),
    Option("--max-edge-length", "surface.max_edge_length_m", "M"),
    Option("--laser-voxel", "merge.laser_voxel_m", "M"),
    Option("--initial", "align.initial",
           help="initial alignment (global: elevation images, FPFH + RANSAC and the paper's PCA "
           "frame, the best by the trust measure; pca: that frame only)"),
    Option("--up", "ground.up", "X", nargs=3, type=float,
           help="the up direction in the Kinect cloud's frame, X Y Z (unset: found from the data)"),
    Option("--kinect-origin", "ground.kinect_origin", "X", nargs=3, type=float,
           help="the Kinect's position in its cloud's frame, X Y Z in its units (its side of the "
           "ground is up)"),
    Option("--allow-untrusted", "align.on_untrusted", const="warn",
           help="fuse even when the alignment fails the trust check (warns; the report says "
           "trusted: false)"),
    Option("--output-frame", "output.frame"),
    Option("--no-figures", "output.figures", const=False, help="do not write the PNG figures"),
    Option("--obj", "output.obj", const=True, help="also write mesh.obj (text, for viewers)"),
    Option("--threads", "num_threads", "N"),
)  # fmt: skip


def add_pipeline_options(p: argparse.ArgumentParser) -> None:
    """Options shared by `fuse` and `demo` that override the config."""
    from ..fusion.config import FusionConfig

    g = p.add_argument_group("pipeline settings (override --config)")
    g.add_argument(
        "--config", metavar="FILE", help="TOML settings file (rangefuse dump-config fuse)"
    )
    add_setting_options(g, FusionConfig, PIPELINE_OPTIONS)
    g.add_argument(
        "--init",
        metavar="FILE",
        dest="init_file",
        help="initial t_kinect_laser: a text file of 4 rows of 4 numbers (metres); "
        "implies --initial given",
    )
    add_set_option(g, "fuse")


#: The units settings of `fuse`'s two inputs.
INPUT_OPTIONS = (
    Option("--kinect-units", "inputs.kinect_units"),
    Option("--laser-units", "inputs.laser_units"),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--kinect",
        required=True,
        metavar="FILE",
        help="the Kinect cloud, or its depth image (with --intrinsics)",
    )
    p.add_argument("--laser", required=True, metavar="FILE", help="the laser scanner's cloud")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--mask",
        metavar="FILE",
        help="fine-region mask over the Kinect depth image (PNG/NPY, non-zero = fine)",
    )
    p.add_argument(
        "--intrinsics",
        metavar="FILE",
        help="Kinect depth intrinsics JSON (fx, fy, cx, cy, width, height)",
    )
    add_depth_options(p)
    p.add_argument(
        "--units", choices=("m", "cm", "mm", "um", "ft"), help="units of both clouds (default m)"
    )
    from ..fusion.config import FusionConfig

    add_setting_options(p, FusionConfig, INPUT_OPTIONS)
    add_pipeline_options(p)


def add_depth_options(p: argparse.ArgumentParser) -> None:
    """--depth-scale and --depth-format, shared by `fuse` and `segment`."""
    from ..depth_formats import DEPTH_FORMATS

    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--depth-scale",
        type=float,
        metavar="S",
        help="metres per depth-image unit (default: millimetres, checked: an 8-bit, "
        "bit-rotated, byte-swapped or beyond-10-m image is refused with the preset to use)",
    )
    g.add_argument(
        "--depth-format",
        choices=tuple(DEPTH_FORMATS),
        help="the depth image's encoding: "
        + "; ".join(f"{k}: {v}" for k, v in DEPTH_FORMATS.items()),
    )


def read_depth(args: argparse.Namespace, path) -> Any:
    """The depth image ``path`` in metres, read with --depth-scale / --depth-format."""
    import math

    from .. import io
    from ..errors import InvalidInputError

    scale = args.depth_scale
    if scale is not None and not (math.isfinite(scale) and scale > 0):
        raise InvalidInputError(
            f"`--depth-scale` must be a finite number > 0 (metres per unit), got {scale}"
        )
    return io.read_depth_image(path, scale=scale, depth_format=args.depth_format)


def check_init(init, path) -> None:
    """Refuse an --init that is not a finite rigid transform, naming the file and the fault."""
    import numpy as np

    from ..errors import InvalidInputError

    if not np.isfinite(init).all():
        raise InvalidInputError(f"`--init` {path}: the matrix holds NaN or inf")
    r = init[:3, :3]
    if np.abs(init[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise InvalidInputError(f"`--init` {path}: the last row must be 0 0 0 1")
    gram = r.T @ r
    if np.abs(gram - np.eye(3)).max() > 1e-6 or np.linalg.det(r) < 0:
        scales = np.sqrt(np.clip(np.diag(gram), 0, None))
        raise InvalidInputError(
            f"`--init` {path}: not a rigid transform (rotation columns of lengths "
            f"{', '.join(f'{v:.6g}' for v in scales)}, det {np.linalg.det(r):.6g}; a rigid "
            "rotation has 1, 1, 1 and det 1): scale belongs in --kinect-units/--laser-units"
        )


def read_intrinsics(path, option: str = "--intrinsics"):
    """The Intrinsics of a JSON file; any problem is an error naming the file."""
    from .. import io
    from ..camera import Intrinsics
    from ..errors import FileFormatError, RangefuseError

    data = io.read_json(path)
    try:
        return Intrinsics.from_dict(data)
    except (RangefuseError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise FileFormatError(f"`{option}` {path}: not usable intrinsics: {exc}") from exc


def check_cloud_size(cloud, option: str, path) -> None:
    """Refuse a cloud too small to fuse, naming the option and the file."""
    from ..errors import InvalidInputError
    from ..fusion.inputs import MIN_CLOUD_POINTS

    n = len(cloud)
    if n < MIN_CLOUD_POINTS:
        raise InvalidInputError(
            f"`{option}` {path}: {n} valid points; fusing needs at least {MIN_CLOUD_POINTS}"
        )


def config_from_args(args: argparse.Namespace):
    """The FusionConfig from --config and the override options."""
    import numpy as np

    from ..errors import FileFormatError
    from ..fusion import FusionConfig

    cfg = FusionConfig.load(args.config) if getattr(args, "config", None) else FusionConfig()
    over: Dict[str, Any] = setting_overrides(args)
    units = getattr(args, "units", None)
    if units:
        over.setdefault("inputs.kinect_units", units)
        over.setdefault("inputs.laser_units", units)
    if getattr(args, "init_file", None):
        try:
            init = np.loadtxt(args.init_file, ndmin=2)
        except (OSError, ValueError) as exc:
            raise FileFormatError(f"{args.init_file}: not a 4x4 matrix ({exc})") from exc
        if init.shape != (4, 4):
            raise FileFormatError(
                f"{args.init_file}: expected 4 rows of 4 numbers, got {init.shape}"
            )
        check_init(init, args.init_file)
        over["align.init"] = init.tolist()
        over["align.initial"] = "given"
    return cfg.replace(**over) if over else cfg


def load_kinect(args: argparse.Namespace):
    """The Kinect input: a cloud file, or a depth image with intrinsics."""
    from .. import io
    from ..errors import InvalidInputError

    path = Path(args.kinect)
    intr = None
    if args.intrinsics:
        intr = read_intrinsics(args.intrinsics)
    if path.suffix.lower() in _IMAGE_SUFFIXES:
        if intr is None:
            raise InvalidInputError(f"{path}: a depth image needs --intrinsics")
        from ..fusion import DepthInput

        return DepthInput(read_depth(args, path), intr), intr
    cloud = io.read_points(path)
    check_cloud_size(cloud, "--kinect", path)
    return cloud, intr


def print_summary(
    result, extra: Optional[Dict[str, Any]] = None, out: Optional[Path] = None
) -> None:
    """A few lines on stdout: transform, RMS error, counts, trust, time."""
    import numpy as np

    t = result.t_kinect_laser
    ang = float(np.degrees(np.arccos(np.clip((np.trace(t[:3, :3]) - 1) / 2, -1, 1))))
    c = result.counts
    lines = [
        f"t_kinect_laser: rotation {ang:.3f} deg, translation "
        f"[{', '.join(f'{1000 * v:.1f}' for v in t[:3, 3])}] mm",
        f"alignment: RMS error {1000 * result.alignment_rmse_m:.2f} mm, fitness "
        f"{result.trust.fitness:.3f}, ICP {result.icp.iterations} iterations"
        + (f", window refinement {result.window.iterations} steps" if result.window.applied else "")
        + f", converged {bool(result.trust.converged)}",
        "trust: "
        + (
            "trusted" if result.trust.trusted else "NOT TRUSTED: " + "; ".join(result.trust.reasons)
        ),
        f"points: {c['kinect_used']} Kinect + {c['laser_used']} laser in {c['fine_regions']} fine "
        f"region(s); mesh {len(result.mesh.vertices)} vertices, "
        f"{len(result.mesh.triangles)} triangles",
        "up side: " + ", ".join(f"{k} by {v.get('rule', '?')}" for k, v in result.up_sides.items()),
        f"seam: step {result.seam.get('step_mm', float('nan')):.2f} mm, "
        f"gap (p95) {result.seam.get('gap_p95_mm', float('nan')):.2f} mm",
    ]
    for k, v in (extra or {}).items():
        lines.append(f"{k}: {v}")
    lines.append(
        f"time: {sum(result.timings_s.values()):.2f} s ("
        + ", ".join(f"{k} {v:.2f}" for k, v in result.timings_s.items())
        + ")"
    )
    if out is not None:
        lines.append(f"outputs: {out}/")
    sys.stdout.write("\n".join(lines) + "\n")


def run(args: argparse.Namespace) -> int:
    from .. import io
    from ..fusion import fuse
    from ..outputs import OutputFolder, check_output_folder

    check_output_folder(args.out)
    cfg = config_from_args(args)
    kinect, intr = load_kinect(args)
    laser = io.read_points(args.laser)
    check_cloud_size(laser, "--laser", args.laser)
    mask = io.read_mask(args.mask) if args.mask else None
    result = fuse(kinect, laser, cfg, mask=mask, kinect_intrinsics=intr, progress=not args.quiet)
    rep = result.report("fuse")
    rep.add_input("kinect", args.kinect, units=cfg.inputs.kinect_units)
    rep.add_input("laser", args.laser, units=cfg.inputs.laser_units)
    if args.mask:
        rep.add_input("mask", args.mask)
    if args.intrinsics:
        rep.add_input("intrinsics", args.intrinsics)
    out = Path(args.out)
    with OutputFolder(out) as folder:
        result.write(folder.stage, report=rep, quiet=args.quiet)
    emit_summary(args, rep, lambda: print_summary(result, out=out), out)
    return 0
