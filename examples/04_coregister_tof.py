"""Co-register a time-of-flight camera to a terrestrial laser scan, then measure its depth error.

The co-registration paper's experiment, simulated (rangefuse.simulate.coreg_simulation): a room
with rows of chairs scanned on a 0.14 degree grid, and a CamCube-like ToF camera (204x204, 1 cm
noise, a +2 cm systematic shift) at a known pose. rangefuse.coregister matches SIFT keypoints
between the camera's intensity image and the scan's grid intensity image, interpolates their 3D
points on the grid and solves EPnP inside RANSAC with a refinement, then checks the pose (inliers,
chance, the camera's own depth at the control points); rangefuse.evaluate draws the scan's grid
as a z-buffered surface into the camera, masks what the scanner could not see from where it
stood, and compares the rest with the statistics of a stack of frames.

    python examples/04_coregister_tof.py [--seed N] [--frames N] [--out DIR]

Writes DIR/report.json (pose error against the truth, the comparison's numbers), DIR/report.md
and the figures.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import rangefuse
from rangefuse.simulate import coreg_simulation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--out", default="example-output/04", help="output directory")
    args = ap.parse_args()

    sim = coreg_simulation(seed=args.seed, device="tof")
    pose = rangefuse.coregister(
        sim.scan, sim.intensity_image(0), sim.intrinsics, depth=sim.depth_mm(0)
    )
    deg, dist = rangefuse.geometry.transform_error(pose.t_device_scanner, sim.t_device_reference)
    mm = 1000.0 * dist

    frames = (sim.depth_mm(i) for i in range(args.frames))
    ev = rangefuse.evaluate(sim.scan, pose.t_device_scanner, frames, sim.intrinsics)
    rep = ev.report("example-04")
    rep.results["coregistration"] = {
        "reprojection_error_px": pose.reprojection_error_px,
        "control_points_available": pose.control_points_available,
        "control_points_used": pose.control_points_used,
        "trusted": pose.trust.trusted,
    }
    rep.results["truth"] = {"rotation_error_deg": deg, "translation_error_mm": mm}
    ev.write(Path(args.out), report=rep)
    r = ev.results()
    print(
        f"pose {deg:.4f} deg / {mm:.2f} mm from the truth, reprojection "
        f"{pose.reprojection_error_px:.3f} px ({pose.control_points_used} of "
        f"{pose.control_points_available} control points, trusted: {pose.trust.trusted}); "
        f"{100 * r['compared_share_of_device']:.0f}% of the camera's pixels compared, median "
        f"depth difference {1000 * r['median_difference_m']:.1f} mm (the simulated shift: -20 mm)"
    )


if __name__ == "__main__":
    main()
