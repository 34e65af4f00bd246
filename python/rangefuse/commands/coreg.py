"""`rangefuse coreg`: co-register a range camera to a reference scan from intensity images."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._reference_args import add_reference_arguments, reference_options

NAME = "coreg"
HELP = "co-register a range camera to a reference scan (PTX/E57) from intensity images"
DESCRIPTION = """\
Co-register a range camera (Kinect, time-of-flight) to a terrestrial laser scan, as in the
co-registration paper: control points matched between the device's intensity image and the
scan's grid intensity image (SIFT with a ratio test, or --points CSV), 3D points interpolated on
the scan grid (rejected at depth edges), EPnP inside RANSAC, then a refinement on the inliers.

The scan grid's orientation is read from its points (--rows / --columns override it); a file of
several scans needs --scan N.

Writes in --out: report.json (results: t_device_scanner, the 4x4 that maps the scan's own frame
into the device's camera frame; t_device_registered, the same from the scan's registered frame
(its header's); reprojection_error_px; pose_std, the pose's standard deviations from the
control points' scatter; control_points_available; control_points_used; ...; trust),
control_points.csv (every control point, its 3D point and residual), matches.png and
residuals.png.

The pose is checked (inliers' share and spread, against RANSAC on shuffled pairs, against the
device's depth with --depth): an untrusted pose exits with code 3 and writes nothing, unless
--allow-untrusted.

--simulated kinect|tof writes a simulated experiment (scan.ptx, intensity.png,
intrinsics.json, depth/, truth.json) into --out/inputs and co-registers it.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ._settings import add_set_option

    p.add_argument("--reference", metavar="SCAN", help="the reference scan (.ptx or .e57)")
    p.add_argument("--intensity", metavar="PNG", help="the device's intensity image")
    p.add_argument("--intrinsics", metavar="JSON", help="the device's INTRINSICS.json")
    p.add_argument(
        "--points",
        metavar="CSV",
        help="hand-measured control points: u_device, v_device, u_reference, v_reference",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--simulated",
        choices=("kinect", "tof"),
        help="simulate the inputs (a room with rows of chairs) into DIR/inputs and use them",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of --simulated and of RANSAC")
    p.add_argument(
        "--frames", type=int, default=100, metavar="N", help="depth frames --simulated writes"
    )
    p.add_argument(
        "--depth",
        metavar="DIR",
        help="the device's depth frames (16-bit PNGs, mm) for the trust check: the control "
        "points must lie at the device's depth (--simulated uses its own)",
    )
    p.add_argument(
        "--allow-untrusted",
        action="store_true",
        help="keep a pose that fails the trust check (warns; the report says trusted: false)",
    )
    add_reference_arguments(p)
    p.add_argument("--config", metavar="FILE", help="TOML settings (rangefuse dump-config coreg)")
    add_set_option(p, "coreg")


def run(args: argparse.Namespace) -> int:
    from ..outputs import OutputFolder, check_output_folder
    from ._output import emit_summary

    out = check_output_folder(args.out)
    if args.frames < 1:
        from ..errors import InvalidInputError

        raise InvalidInputError(f"`--frames` must be >= 1, got {args.frames}")
    # Everything, the simulated inputs too, is staged beside --out and moved in at the end.
    with OutputFolder(out) as folder:
        rep, result = _coregister(args, folder)
    emit_summary(args, rep, lambda: _print_summary(args, rep, result, out), out)
    return 0


def _coregister(args: argparse.Namespace, folder):
    import numpy as np

    from .. import config as rconfig
    from .. import io
    from .fuse import read_intrinsics
    from ..coregistration import CoregConfig, coregister
    from ..errors import InvalidInputError

    out = folder.stage
    if args.simulated:
        from ..simulate.room import write_coreg_inputs

        paths = write_coreg_inputs(
            out / "inputs", device=args.simulated, seed=args.seed, frames=args.frames
        )
        reference, intensity, intr_path = (
            paths["reference"],
            paths["intensity"],
            paths["intrinsics"],
        )
        depth_dir = args.depth or paths["frames"]
    else:
        missing = [n for n in ("reference", "intensity", "intrinsics") if not getattr(args, n)]
        if missing:
            raise InvalidInputError(
                "coreg needs " + ", ".join(f"--{m}" for m in missing) + " (or --simulated)"
            )
        reference, intensity, intr_path = args.reference, args.intensity, args.intrinsics
        depth_dir = args.depth
    from ._settings import setting_overrides

    cfg = rconfig.load(CoregConfig, args.config) if args.config else CoregConfig()
    if args.allow_untrusted:
        cfg = cfg.replace(on_untrusted="warn")
    over = setting_overrides(args)
    cfg = cfg.replace(**over) if over else cfg
    from ..ptx import read_reference

    scan = read_reference(reference, **reference_options(args))
    intr = read_intrinsics(intr_path)
    import cv2

    img = cv2.imread(str(intensity), cv2.IMREAD_GRAYSCALE)
    if img is None:
        from ..errors import FileFormatError

        raise FileFormatError(f"{intensity}: not a readable image")
    depth = None
    if depth_dir:
        from ..evaluation import depth_frame_paths, read_depth_frames, stack_statistics

        st = stack_statistics(read_depth_frames(depth_frame_paths(depth_dir)), min_count=1)
        depth = st.mean
    result = coregister(
        scan, img, intr, control_points=args.points, config=cfg, seed=args.seed, depth=depth
    )
    rep = result.report("coreg")

    def final(path):
        return folder.final(path) if args.simulated else path

    rep.add_input("reference", reference)
    rep.add_input("intensity", intensity)
    rep.add_input("intrinsics", intr_path)
    for role in ("reference", "intensity", "intrinsics"):
        rep.inputs[role]["path"] = str(final(rep.inputs[role]["path"]))
    if args.points:
        rep.add_input("points", args.points)
    if depth_dir:
        rep.add_input("depth", depth_dir, units="mm")
    if args.simulated:
        truth = io.read_json(out / "inputs" / "truth.json")
        t_true = np.asarray(truth["t_device_reference"])
        d = np.linalg.inv(t_true) @ result.t_device_scanner
        ang = float(np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1))))
        rep.results["simulation_error"] = {
            "rotation_deg": ang,
            "translation_mm": float(1000 * np.linalg.norm(d[:3, 3])),
        }
    result.write(out, report=rep)
    return rep, result


def _print_summary(args: argparse.Namespace, rep, result, out: Path) -> None:
    t = result.t_device_scanner
    tr = result.trust
    lines = [
        "trust: "
        + ("trusted" if tr.trusted else "NOT TRUSTED: " + "; ".join(tr.reasons))
        + f" (inliers {100 * tr.inlier_share:.0f}% covering {100 * tr.image_coverage:.0f}% "
        f"of the image; chance: {tr.shuffled_inliers} inliers"
        + (
            f"; {100 * tr.depth_agreeing_share:.0f}% at the device's depth"
            if tr.depth_agreeing_share is not None
            else ""
        )
        + ")",
        f"control points: {result.control_points_matched} matched, "
        f"{result.control_points_available} available, {result.control_points_used} used",
        f"reprojection error: {result.reprojection_error_px:.3f} px RMS "
        f"(RANSAC alone {result.ransac_reprojection_error_px:.3f} px)",
        "t_device_scanner: translation [" + ", ".join(f"{v:.4f}" for v in t[:3, 3]) + "] m",
        f"pose standard deviation (from the control points' scatter): "
        f"{result.std_rotation_deg:.4f} deg, {1000 * result.std_translation_m:.2f} mm",
    ]
    if args.simulated:
        e = rep.results["simulation_error"]
        lines.append(
            f"against the simulation's truth: {e['rotation_deg']:.4f} deg, "
            f"{e['translation_mm']:.2f} mm"
        )
    lines.append(f"outputs: {out}/")
    sys.stdout.write("\n".join(lines) + "\n")
