"""`rangefuse demo`: simulate a terrain scene, fuse it, compare with the truth."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

NAME = "demo"
HELP = "simulate a Kinect + laser scene, run the whole fusion pipeline, compare with the truth"
DESCRIPTION = """\
Simulate a terrain scene (a sandy plane with objects, as in the terrain paper), sample it with
a Kinect v1 model and a laser line scanner model in its own frame, run the whole fusion
pipeline and write every output into --out (default ./rangefuse-demo/): mesh.ply, fused.ply,
report.json and the figures (mesh.obj too with --obj). Prints the recovered transform's error
against the truth, the alignment RMS error, and the surface error against the true surface
(Kinect alone vs fused, in the fine regions and elsewhere).
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    from .fuse import add_pipeline_options

    p.add_argument(
        "--out",
        default="rangefuse-demo",
        metavar="DIR",
        help="output directory (default ./rangefuse-demo)",
    )
    p.add_argument("--seed", type=int, default=0, help="scene and sensor noise seed (default 0)")
    p.add_argument(
        "--kind",
        default="objects",
        choices=("objects", "log", "plywood"),
        help="scene kind (default objects: boxes of several heights)",
    )
    add_pipeline_options(p)


def run(args: argparse.Namespace) -> int:
    from .. import simulate
    from ..fusion import fuse, surface_errors
    from ..geometry import transform_error
    from ..progress import Stages
    from ..outputs import OutputFolder, check_output_folder
    from ._output import emit_summary
    from .fuse import config_from_args, print_summary

    t_start = time.perf_counter()
    check_output_folder(args.out)
    cfg = config_from_args(args)
    with Stages(["simulate"], quiet=args.quiet, desc="simulate") as st, st.stage("simulate"):
        pair = simulate.kinect_laser_pair(args.seed, kind=args.kind)
    t_sim = st.timings_s["simulate"]
    laser_units = getattr(pair.laser, "units", "m")
    cfg = cfg.replace(**{"inputs.laser_units": laser_units})
    result = fuse(pair.kinect, pair.laser, cfg, progress=not args.quiet)
    t_true = pair.t_kinect_laser_m if hasattr(pair, "t_kinect_laser_m") else pair.t_kinect_laser
    with Stages(["evaluate"], quiet=args.quiet, desc="evaluate") as st, st.stage("evaluate"):
        deg, dist = transform_error(result.t_kinect_laser, t_true)
        errors = surface_errors(result, pair.scene.height, pair.kinect.t_world_kinect)
    t_eval = st.timings_s["evaluate"]
    rep = result.report("demo")
    rep.inputs = {"simulated": {"seed": args.seed, "kind": args.kind, "laser_units": laser_units}}
    rep.timings_s = {"simulate": t_sim, **rep.timings_s, "evaluate": t_eval}
    rep.results["truth"] = {
        "t_kinect_laser_m": t_true,
        "rotation_error_deg": deg,
        "translation_error_mm": 1000.0 * dist,
        "surface": errors,
    }
    out = Path(args.out)
    with OutputFolder(out) as folder:
        result.write(folder.stage, report=rep, quiet=args.quiet)
    total = time.perf_counter() - t_start
    emit_summary(
        args,
        rep,
        lambda: print_summary(
            result,
            {
                "transform error vs truth": f"{deg:.4f} deg, {1000 * dist:.3f} mm",
                "surface vertical RMS error, fine regions": f"Kinect "
                f"{errors['fine_kinect_vrms_mm']:.2f} mm -> fused "
                f"{errors['fine_fused_vrms_mm']:.2f} mm "
                f"({errors['vertical_improvement']:.1f}x lower; off the walls)",
                "surface vertical RMS error, elsewhere": f"Kinect "
                f"{errors['coarse_kinect_vrms_mm']:.2f} mm, fused "
                f"{errors['coarse_fused_vrms_mm']:.2f} mm;"
                f" at the seam Kinect {errors['seam_kinect_vrms_mm']:.2f} mm, fused "
                f"{errors['seam_fused_vrms_mm']:.2f} mm",
                "total time (simulation, fusion, evaluation, files)": f"{total:.1f} s",
            },
            out=out,
        ),
        out,
    )
    sys.stdout.flush()
    return 0
