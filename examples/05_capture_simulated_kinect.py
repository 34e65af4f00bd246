"""Record a Kinect v1 through the real driver on a simulated USB device, then replay the recording.

The driver (rangefuse.capture.KinectV1Device) talks to a simulated Kinect that stands behind
pyusb as a custom backend: it answers the camera's command protocol and serves isochronous
packets cut from frames of a simulated terrain scene, with some packets lost on the way. The
frames are recorded into a folder (16-bit depth PNGs in mm, RGB PNGs, device.json with the
device's own depth calibration, an index appended frame by frame), replayed through the same
Sensor interface, and the per-pixel depth noise of the stack is measured.

    python examples/05_capture_simulated_kinect.py [--frames N] [--out DIR]

Writes DIR/recording/ and DIR/report.json.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from rangefuse.capture import KinectV1Device, ReplaySensor, SimulatedKinectBackend, record
from rangefuse.report import Report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--loss", type=float, default=0.0005, help="per-packet loss probability")
    ap.add_argument("--out", default="example-output/05", help="output directory")
    args = ap.parse_args()
    out = Path(args.out)

    backend = SimulatedKinectBackend(seed=0, loss_rate=args.loss)
    with KinectV1Device(backend=backend) as kinect:
        info = record(kinect, out / "recording", args.frames, overwrite=True)
        stats = kinect.stats()
        device = kinect.info()

    # Replay: the same Sensor interface as the live device.
    depth = []
    with ReplaySensor(out / "recording") as replay:
        for frame in replay:
            depth.append(frame.depth_mm.astype(np.float64))
    stack = np.stack(depth)
    valid = (stack > 0).all(axis=0)
    std_mm = stack[:, valid].std(axis=0, ddof=1)
    rep = Report("example-05")
    rep.parameters = vars(args)
    rep.results = {
        "frames_recorded": info["frames"],
        "frames_replayed": len(depth),
        "stream_stats": stats,
        "device": device,
        "pixels_valid_in_every_frame": int(valid.sum()),
        "median_depth_mm": float(np.median(stack[:, valid])),
        "median_per_pixel_std_mm": float(np.median(std_mm)),
    }
    rep.write(out / "report.json")
    print(
        f"recorded {info['frames']} frames in {info['seconds']:.1f} s, replayed {len(depth)}; "
        f"median depth {rep.results['median_depth_mm']:.0f} mm, median per-pixel std "
        f"{rep.results['median_per_pixel_std_mm']:.2f} mm"
    )


if __name__ == "__main__":
    main()
