"""What limits the fusion's transform accuracy: the same scene and laser scan, the Kinect frame
re-captured with one part of its model changed, and laser scans of the fine regions only.

Each row fuses with the default settings and scores the recovered ``t_kinect_laser`` against the
simulation's truth (rotation error in degrees, translation error in mm, against the target of
0.05 deg / 0.5 mm). The Kinect variants (``rangefuse.simulate.KinectV1``):

- ``default``: noise, disparity steps and the 9x9 correlation window;
- ``truth``: the true depth at the pixels that have a reading (no noise, steps or window);
- ``window1``: ``correlation_window=1``, noise and steps kept;
- ``noiseless``: ``sigma_disparity=0``, window and steps kept.

``--fine-only`` adds laser scans of the fine regions only (``laser_regions="fine"``) with the
default Kinect. ``--window on off`` fuses each pair with the window refinement and with ICP's
refinement alone (``align.window_refine``) and counts, for each, the seeds within target.

    python benches/accuracy_fusion.py --seeds 5                          # 290k laser points
    python benches/accuracy_fusion.py --seeds 1 2 4 --laser-step-mm 0.55 --window off  # 1M, ICP
    python benches/accuracy_fusion.py --seeds 0 1 2 3 4 5 --fine-only --variants
    python benches/accuracy_fusion.py --seeds $(seq 0 19) --variants default --window on off
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import warnings

import numpy as np

import rangefuse as rf
from rangefuse import simulate
from rangefuse.fusion import FusionWarning
from rangefuse.geometry import transform_error

VARIANTS = ("default", "truth", "window1", "noiseless")


def kinect_variant(pair: simulate.SimulatedPair, name: str, seed: int):
    frame = pair.kinect
    if name == "default":
        return frame
    if name == "truth":
        depth = np.where(frame.depth > 0, frame.truth_depth, 0).astype(np.float32)
        return dataclasses.replace(frame, depth=depth)
    model = {"window1": {"correlation_window": 1}, "noiseless": {"sigma_disparity": 0.0}}[name]
    return simulate.KinectV1(**model).capture(pair.scene, seed)


def score(pair: simulate.SimulatedPair, kinect, window: str) -> tuple:
    cfg = rf.FusionConfig().replace(
        **{
            "inputs.laser_units": pair.laser.units,
            "align.on_untrusted": "warn",
            "align.window_refine": window,
        }
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FusionWarning)
        t0 = time.perf_counter()
        res = rf.fuse(kinect, pair.laser, cfg)
        seconds = time.perf_counter() - t0
    deg, dist = transform_error(res.t_kinect_laser, pair.t_kinect_laser)
    return deg, 1000 * dist, res.trust.trusted, seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[5])
    ap.add_argument("--laser-step-mm", type=float, default=None, help="stage step (default 2 mm)")
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=VARIANTS)
    ap.add_argument("--fine-only", action="store_true", help="also scan the fine regions only")
    ap.add_argument(
        "--window", nargs="+", default=["auto"], choices=("auto", "on", "off"),
        help="align.window_refine, one row each (off: ICP refines alone)",
    )  # fmt: skip
    a = ap.parse_args()
    step = None if a.laser_step_mm is None else a.laser_step_mm / 1000
    print(
        "| seed | laser scan | laser pts | Kinect | window_refine | rot err (deg) | "
        "trans err (mm) | target | trusted | time |"
    )
    print("|---|---|---:|---|---|---:|---:|---|---|---:|")
    met_count: dict = {}
    for seed in a.seeds:
        runs = []
        if a.variants:
            runs.append(("whole scene", simulate.kinect_laser_pair(seed, stage_step_m=step)))
        if a.fine_only:
            runs.append(
                (
                    "fine regions",
                    simulate.kinect_laser_pair(seed, stage_step_m=step, laser_regions="fine"),
                )
            )
        for scan, pair in runs:
            for name in a.variants if scan == "whole scene" else ["default"]:
                kinect = kinect_variant(pair, name, seed)
                for window in a.window:
                    deg, mm, trusted, s = score(pair, kinect, window)
                    met = "met" if deg < 0.05 and mm < 0.5 else "missed"
                    key = (scan, name, window)
                    n_met, n = met_count.get(key, (0, 0))
                    met_count[key] = (n_met + (met == "met"), n + 1)
                    print(
                        f"| {seed} | {scan} | {len(pair.laser.points)} | {name} | {window} | "
                        f"{deg:.4f} | {mm:.3f} | {met} | {trusted} | {s:.2f} s |",
                        flush=True,
                    )
    print()
    for (scan, name, window), (n_met, n) in met_count.items():
        print(
            f"- {scan}, Kinect {name}, window_refine {window}: {n_met} of {n} seeds within target"
        )


if __name__ == "__main__":
    main()
