"""Fuse a simulated Kinect frame and laser scan of a terrain scene, as in the terrain paper.

A sandy plane with boxes (rangefuse.simulate), a Kinect v1 model 1 m above it and a laser line
scanner in its own frame (the paper's R and t); rangefuse.fuse aligns the laser onto the Kinect,
takes the laser inside the fine regions (elevation > 4 cm) and the Kinect elsewhere, and
triangulates. The result is compared with the true transform and the true surface.

    python examples/02_fuse_simulated_terrain.py [--seed N] [--out DIR]

Writes DIR/mesh.ply, fused.ply, report.json and the figures (overview.png: the
paper's Figure 3).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import rangefuse
from rangefuse import simulate
from rangefuse.fusion import FusionConfig, surface_errors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="example-output/02", help="output directory")
    args = ap.parse_args()

    pair = simulate.kinect_laser_pair(args.seed)
    config = FusionConfig().replace(**{"inputs.laser_units": pair.laser.units})
    result = rangefuse.fuse(pair.kinect, pair.laser, config)

    d = np.linalg.inv(pair.t_kinect_laser) @ result.t_kinect_laser
    err_deg = float(np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1, 1))))
    err_mm = 1000.0 * float(np.linalg.norm(d[:3, 3]))
    errors = surface_errors(result, pair.scene.height, pair.kinect.t_world_kinect)

    report = result.report("example-02-fuse-simulated-terrain")
    report.inputs = {"simulated": {"seed": args.seed, "kind": "objects"}}
    report.results["truth"] = {
        "rotation_error_deg": err_deg, "translation_error_mm": err_mm, "surface": errors,
    }  # fmt: skip
    result.write(Path(args.out), report=report)
    print(
        f"t_kinect_laser error {err_deg:.4f} deg, {err_mm:.3f} mm; alignment RMS "
        f"{1000 * result.alignment_rmse_m:.2f} mm; fine regions: vertical RMS Kinect "
        f"{errors['fine_kinect_vrms_mm']:.2f} mm -> fused {errors['fine_fused_vrms_mm']:.2f} mm"
    )
    print(f"wrote {args.out}/")


if __name__ == "__main__":
    main()
