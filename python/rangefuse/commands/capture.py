"""`rangefuse capture`: record a Kinect v1 or a laser line scanner into a folder."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, Dict, Optional

NAME = "capture"
HELP = "record a Kinect v1 or a laser line scanner into a folder (or try it --simulated)"
DESCRIPTION = """\
Record frames into a recording folder: depth as 16-bit PNG (mm), raw disparity, colour PNG,
device.json (model, serial, bcdDevice, the zero-plane block and constant shift in fakenect's
layout), index.jsonl (one line per frame, appended after its files are written), report.json.
Every frame is written atomically: a recording cut by a crash or an unplugged cable stays
readable up to its last whole frame (rangefuse.capture.ReplaySensor).

  rangefuse capture kinect --frames 30 --out rec/ [--simulated]
  rangefuse capture laser --source video.mp4 --calibration laser.json --step 0.002 --out scan/
  rangefuse capture laser --simulated --out scan/

--simulated runs the same driver code against a simulated device: for the Kinect a pyusb
backend that answers the camera's USB protocol with frames of a simulated scene; for the laser
scanner, stripe images of a known relief written to OUT/frames/ and read back through OpenCV.
A real Kinect on Linux needs the udev rule (rangefuse capture kinect --udev-rule prints it).
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ._output import common_options

    sub = p.add_subparsers(dest="device", metavar="DEVICE")
    sub.required = True
    k = sub.add_parser(
        "kinect",
        parents=[common_options()],
        conflict_handler="resolve",
        help="a Kinect v1 over USB",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    k.add_argument("--frames", type=int, default=30, metavar="N", help="frames to record (30)")
    k.add_argument("--out", metavar="DIR", help="recording folder (required unless --udev-rule)")
    k.add_argument("--simulated", action="store_true", help="a simulated Kinect (no hardware)")
    k.add_argument("--seed", type=int, default=0, help="scene and noise seed of --simulated")
    k.add_argument(
        "--loss-rate",
        type=float,
        default=0.0,
        metavar="P",
        help="--simulated: per-packet loss probability (default 0)",
    )
    k.add_argument("--depth-bits", type=int, choices=(11, 10), default=11)
    k.add_argument("--no-video", action="store_true", help="depth only")
    k.add_argument(
        "--ir",
        action="store_true",
        help="stream the IR camera (640x488) instead of RGB, e.g. for calibration",
    )
    k.add_argument(
        "--transport",
        choices=("auto", "usb1", "pyusb"),
        default="auto",
        help="stream transport (default: python-libusb1 for a real device)",
    )
    k.add_argument(
        "--timeout",
        type=float,
        default=2.0,
        metavar="S",
        help="give up when no frame arrives for S seconds (default 2)",
    )
    k.add_argument("--index", type=int, default=0, help="which Kinect, if several (0)")
    k.add_argument("--tilt", type=float, metavar="DEG", help="tilt the motor first (model 1414)")
    k.add_argument(
        "--calibration",
        metavar="FILE",
        help="a Kinect calibration JSON (RGB/IR intrinsics, t_rgb_depth) to store",
    )
    k.add_argument("--overwrite", action="store_true", help="replace a recording in --out")
    k.add_argument("--udev-rule", action="store_true", help="print the Linux udev rule and exit")
    k.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no summary")
    k.set_defaults(_capture=run_kinect)

    las = sub.add_parser(
        "laser",
        parents=[common_options()],
        conflict_handler="resolve",
        help="a camera-plus-laser-line scanner",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    las.add_argument("--out", required=True, metavar="DIR", help="recording folder")
    las.add_argument("--source", metavar="SRC", help="camera index, video file or folder of images")
    las.add_argument(
        "--calibration",
        metavar="FILE",
        help="JSON with `intrinsics` and `laser_plane` (camera frame)",
    )
    g = las.add_mutually_exclusive_group()
    g.add_argument("--step", type=float, metavar="M", help="stage step per frame, metres")
    g.add_argument("--positions", metavar="FILE", help="stage position per frame (metres)")
    las.add_argument(
        "--direction",
        type=float,
        nargs=3,
        default=(0.0, 1.0, 0.0),
        metavar=("X", "Y", "Z"),
        help="stage direction, camera frame (0 1 0)",
    )
    las.add_argument("--moving", choices=("sensor", "object"), default="sensor")
    las.add_argument("--frames", type=int, metavar="N", help="at most N frames (default all)")
    las.add_argument("--method", choices=("gaussian", "cog"), default="gaussian")
    las.add_argument("--min-peak", type=float, default=20.0, help="least stripe peak (20)")
    las.add_argument(
        "--bayer",
        choices=("RGGB", "BGGR", "GRBG", "GBRG"),
        help="the frames are a colour camera's raw Bayer mosaics of this pattern",
    )
    las.add_argument(
        "--max-width",
        type=float,
        default=10.0,
        metavar="PX",
        help="widest line, px at half its peak (10); wider candidates are reflections or blobs",
    )
    las.add_argument("--simulated", action="store_true", help="simulated stripe images")
    las.add_argument("--seed", type=int, default=0)
    las.add_argument("--overwrite", action="store_true")
    las.add_argument("-q", "--quiet", action="store_true")
    las.set_defaults(_capture=run_laser)


def _bar(total: Optional[int], quiet: bool, desc: str) -> Any:
    if quiet:
        return None
    from tqdm import tqdm

    # As rangefuse.progress: on stderr, off when stderr is not a terminal.
    return tqdm(
        total=total,
        desc=desc,
        unit="frame",
        file=sys.stderr,
        disable=None,
        bar_format="{desc}: {n_fmt}/{total_fmt} |{bar:20}| {elapsed} {rate_fmt} {postfix}",
    )


def _record(
    sensor: Any,
    out: Path,
    frames: Optional[int],
    overwrite: bool,
    quiet: bool,
    calibration: Optional[Dict[str, Any]],
    desc: str,
) -> Dict[str, Any]:
    """Record, with the bar; a SensorError mid-stream is returned, not raised, and so is
    Ctrl-C (``interrupted``): the frames recorded until then are whole and get a report."""
    from ..capture.recording import RecordingWriter
    from ..errors import EndOfStream, SensorError

    bar = _bar(frames, quiet, desc)
    t0 = time.perf_counter()
    error = None
    interrupted = False
    kind = "laser_line" if sensor.kind == "laser_line" else "rgbd"
    with RecordingWriter(
        out, kind=kind, device=sensor.info(), calibration=calibration, overwrite=overwrite
    ) as w:
        try:
            while frames is None or w.frames < frames:
                try:
                    f = sensor.read()
                except EndOfStream:
                    break
                except SensorError as exc:
                    error = exc
                    break
                w.write(f)
                if bar is not None:
                    bar.update(1)
                    dt = time.perf_counter() - t0
                    bar.set_postfix_str(f"{w.frames / dt:.1f} fps" if dt > 0 else "")
        except KeyboardInterrupt:
            interrupted = True
        n = w.frames
    if bar is not None:
        bar.close()
    secs = time.perf_counter() - t0
    return {
        "frames": n,
        "seconds": secs,
        "fps": n / secs if secs > 0 else None,
        "interrupted": interrupted,
        "error": error,
    }


def _finish(args: argparse.Namespace, rep: Any, res: Dict[str, Any], out: Path) -> int:
    from ._output import emit_summary

    err = res.pop("error")
    rep.results.update({k: v for k, v in res.items()})
    if err is not None:
        rep.warnings.append(f"stopped early after {res['frames']} frames: {err}")
    if res["interrupted"]:
        rep.warnings.append(f"interrupted (Ctrl-C) after {res['frames']} frames")
    rep.write(out / "report.json")
    if res["interrupted"]:
        raise KeyboardInterrupt
    fps = f"{res['fps']:.1f}" if res.get("fps") else "-"
    emit_summary(args, rep, lambda: print(
        f"rangefuse capture: {res['frames']} frames in {res['seconds']:.1f} s ({fps} fps) -> {out}"
    ), out)  # fmt: skip
    if err is not None:
        raise err
    return 0


def run_kinect(args: argparse.Namespace) -> int:
    from ..capture.kinect import UDEV_RULE, KinectV1Device
    from ..errors import InvalidInputError
    from ..io import read_json
    from ..report import Report

    if args.udev_rule:
        sys.stdout.write(UDEV_RULE)
        return 0
    if not args.out:
        raise InvalidInputError("`--out` is required")
    if args.frames < 1:
        raise InvalidInputError(f"`--frames` must be >= 1, got {args.frames}")
    from ..outputs import check_output_folder

    check_output_folder(args.out)
    backend = None
    if args.simulated:
        from ..capture.simdevice import SimulatedKinectBackend

        backend = SimulatedKinectBackend(seed=args.seed, loss_rate=args.loss_rate)
    cal = read_json(args.calibration) if args.calibration else None
    dev = KinectV1Device(
        backend=backend,
        index=args.index,
        depth_bits=args.depth_bits,
        video=None if args.no_video else ("ir" if args.ir else "bayer"),
        transport=args.transport,
        timeout_s=args.timeout,
    )
    out = Path(args.out)
    rep = Report("capture")
    rep.parameters = {k: v for k, v in vars(args).items() if not k.startswith("_")}
    t0 = time.perf_counter()
    with dev:
        rep.timings_s["open"] = time.perf_counter() - t0
        if args.tilt is not None:
            dev.motor().set_tilt(args.tilt)
        res = _record(dev, out, args.frames, args.overwrite, args.quiet, cal, "kinect")
        rep.timings_s["record"] = res["seconds"]
        rep.results["stream_stats"] = dev.stats()
        rep.results["device"] = dev.info()
    return _finish(args, rep, res, out)


def _simulated_laser(out: Path, seed: int, n_frames: Optional[int] = None) -> tuple:
    """Stripe images of the demo relief into OUT/frames/, and the rig's calibration."""
    import cv2
    import numpy as np

    from ..capture.laser import StageMotion
    from ..io import write_png
    from ..simulate.stripe import StripeRig, demo_heights, heightfield_surface

    rig = StripeRig()
    rng = np.random.default_rng([seed, 0x57])
    step = 0.002
    frames = out / "frames"
    if frames.is_dir():  # an earlier run's images: the source must hold this run's only
        for old in frames.glob("[0-9][0-9][0-9][0-9].png"):
            old.unlink()
    positions = np.arange(0.0, 0.2 + 1e-9, step)
    for k, s in enumerate(positions[:n_frames] if n_frames else positions):
        img = rig.render(heightfield_surface(demo_heights, 0.5, float(s)), rng).image
        write_png(frames / f"{k:04d}.png", cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    return str(frames), rig.intrinsics, rig.plane, StageMotion(step_m=step)


def run_laser(args: argparse.Namespace) -> int:
    from ..camera import Intrinsics
    from ..capture.laser import LaserLineCapture, LaserPlane, StageMotion
    from ..errors import InvalidInputError
    from ..io import read_json, write_points
    from ..report import Report

    from ..capture.recording import INDEX
    from ..outputs import check_output_folder

    out = check_output_folder(args.out)
    if args.frames is not None and args.frames < 1:
        raise InvalidInputError(f"`--frames` must be >= 1, got {args.frames}")
    if (out / "recording" / INDEX).exists() and not args.overwrite:
        raise InvalidInputError(
            f"`--out` {out} already holds a recording; choose another folder or --overwrite"
        )
    if out.is_dir():  # what killed runs left (the recording's own: its writer's job)
        from ..io import remove_stale_temporaries

        remove_stale_temporaries(out, depth=1)
    if args.simulated:
        (out / "report.json").unlink(missing_ok=True)
        source, intr, plane, stage = _simulated_laser(out, args.seed, args.frames)
    else:
        if args.source is None or args.calibration is None:
            raise InvalidInputError("`--source` and `--calibration` are required (or --simulated)")
        cal = read_json(args.calibration)
        try:
            intr = Intrinsics.from_dict(cal["intrinsics"])
            plane = LaserPlane.from_dict(cal["laser_plane"])
        except (KeyError, TypeError, ValueError) as exc:  # InvalidInputError is a ValueError
            raise InvalidInputError(
                f"`--calibration` {args.calibration}: needs valid `intrinsics` and "
                f"`laser_plane`: {exc}"
            ) from exc
        direction = tuple(args.direction)
        if args.positions:
            stage = StageMotion.from_file(args.positions, direction=direction, moving=args.moving)
        elif args.step is not None:
            stage = StageMotion(direction=direction, step_m=args.step, moving=args.moving)
        else:
            raise InvalidInputError("give the stage motion: `--step M` or `--positions FILE`")
        source = int(args.source) if str(args.source).isdigit() else args.source
    from ..capture.laser import StripeSettings

    stripe = StripeSettings(bayer=args.bayer, max_width_px=args.max_width)
    sensor = LaserLineCapture(
        source, intr, plane, stage, method=args.method, min_peak=args.min_peak, stripe=stripe
    )
    (out / "report.json").unlink(missing_ok=True)  # the old report no longer describes --out
    rep = Report("capture")
    rep.parameters = {k: v for k, v in vars(args).items() if not k.startswith("_")}
    with sensor:
        res = _record(
            sensor, out / "recording", args.frames, args.overwrite, args.quiet, None, "laser"
        )
        rep.results["empty_frames"] = sensor.empty_frames
        rep.results["rejected_frames"] = dict(sensor.rejected_frames)
    rep.timings_s["record"] = res["seconds"]
    from ..capture.recording import Recording

    rec = Recording(out / "recording")
    import numpy as np

    pts = [rec.load(i).points for i in range(len(rec))]
    cloud = np.vstack(pts) if pts else np.zeros((0, 3))
    if cloud.shape[0] == 0:
        from ..errors import DegenerateInputError

        raise DegenerateInputError(f"`--source` {source!r}: no laser stripe found in any frame")
    write_points(out / "scan.ply", cloud)
    rep.results["points"] = int(cloud.shape[0])
    return _finish(args, rep, res, out)


def run(args: argparse.Namespace) -> int:
    return int(args._capture(args))
