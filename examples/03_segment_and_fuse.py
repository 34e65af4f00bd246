"""Segment a simulated Kinect RGB-D frame, take its fine regions as the fusion's mask, and fuse.

The terrain paper's section 2.2 feeding section 2.3: rangefuse.segment (a Gaussian mixture with a
bias field and an edge term) labels the Kinect's colour image under uneven lighting; the labels
are carried into the depth image and the regions that rise more than 4 cm above the ground become
the fine-region mask (and the boxes the laser scanner should scan); rangefuse.fuse then keeps the
laser inside the mask and the Kinect outside it.

    python examples/03_segment_and_fuse.py [--seed N] [--out DIR]

Writes DIR/contours.png and DIR/label_map.png (the paper's Figure 2), DIR/fused/ (mesh, cloud,
report) and DIR/report.json (the mask's agreement with the true fine regions, the transform's
error).
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
import rangefuse as rf
from rangefuse import segmentation, simulate
from rangefuse.report import Report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--classes", type=int, default=7, help="six box colours and the sand")
    ap.add_argument("--out", default="example-output/03", help="output directory")
    args = ap.parse_args()
    out = Path(args.out)

    pair = simulate.kinect_laser_pair(args.seed)
    frame = pair.kinect
    seg = rf.segment(frame.rgb, n_classes=args.classes)
    seg.save_figures(frame.rgb, out)
    labels = segmentation.labels_to_depth(seg.labels, frame.depth)
    fine = segmentation.fine_regions_from_segmentation(labels, frame.depth, frame.intrinsics)

    # The mask against the truth: the true fine regions seen through the Kinect's pixels.
    pts, pix = rf.depth_to_points(frame.depth, frame.intrinsics)  # pix: (row, column)
    world = rf.transform_points(frame.t_world_kinect, pts)
    truth = pair.scene.fine_mask(world[:, 0], world[:, 1])
    mask = fine.mask[pix[:, 0], pix[:, 1]]
    iou = float((mask & truth).sum() / max((mask | truth).sum(), 1))

    cfg = rf.FusionConfig().replace(**{"inputs.laser_units": pair.laser.units})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        result = rf.fuse(frame, pair.laser, cfg, mask=fine.mask)
    result.write(out / "fused")
    deg, dist = rf.geometry.transform_error(result.t_kinect_laser, pair.t_kinect_laser)
    rep = Report("example-03")
    rep.parameters = vars(args)
    rep.results = {
        "energy_never_rises": bool(np.all(np.diff(seg.energy) <= 1e-6 * abs(seg.energy[0]))),
        "fine_mask_iou": iou,
        "fine_regions": len(fine.regions),
        "laser_regions": len(fine.laser_regions(frame.t_world_kinect)),
        "truth": {"rotation_error_deg": deg, "translation_error_mm": 1000.0 * dist},
    }
    rep.write(out / "report.json")
    print(
        f"{len(fine.regions)} fine regions, mask IoU against the truth {iou:.3f}; fused with "
        f"the mask: {rep.results['truth']['rotation_error_deg']:.4f} deg / "
        f"{rep.results['truth']['translation_error_mm']:.3f} mm"
    )


if __name__ == "__main__":
    main()
