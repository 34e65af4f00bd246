"""The terrain fusion pipeline: rangefuse.fuse side by side with the same fusion done with Open3D.

The input is the simulated terrain scene (``rangefuse.simulate.kinect_laser_pair``): one VGA
Kinect frame (about 300k valid pixels) and a laser scan of about 290k points (the default
2 mm stage step) or about 1M points (``--laser-step-mm 0.55``, the speed target's case).

The peer does the same steps with Open3D and scipy, the tools a user would reach for today:

1. the depth image to points (numpy, the same pinhole model);
2. the ground plane: Open3D ``segment_plane`` (RANSAC, 1 cm, 1000 iterations);
3. the common frame: each cloud's principal axes (numpy), the four proper sign flips tried, the
   one with the lowest median nearest-neighbour distance kept (Open3D
   ``compute_point_cloud_distance`` on a 20k subsample);
4. ICP coarse to fine, the Kinect onto the laser as rangefuse does: ``voxel_down_sample`` and
   20-NN ``estimate_normals`` of the target at each of rangefuse's voxel sizes (2 cm, 8 mm,
   3 mm) and ``registration_icp`` point-to-plane with rangefuse's correspondence distances
   (scaled per level as rangefuse scales them) and 50 iterations;
5. fine regions: Kinect points higher than 4 cm above the plane, on a 5 mm ground grid,
   dilated by the 3 cm buffer (OpenCV); the laser's points inside them, the Kinect's outside;
6. the surface: ``scipy.spatial.Delaunay`` of the fused points' ground x-y.

Both are scored the same way against the simulation's truth: the recovered ``t_kinect_laser``
(rotation, translation) and the vertical RMS error of the fused points in the true fine
regions (points within 5 mm of a wall left out: a 2.5D surface cannot represent walls), next
to the Kinect alone there.

    python benches/bench_fusion.py                       # 290k laser points, seeds 0 1 2
    python benches/bench_fusion.py --laser-step-mm 0.55  # about 1M laser points
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C

THRESHOLD_M = 0.04
BUFFER_M = 0.03
CELL_M = 0.005
VOXELS_M = (0.02, 0.008, 0.003)
MAX_DIST_M = 0.01
MAX_ITERATIONS = 50
NORMAL_NEIGHBORS = 20


def transform(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ t[:3, :3].T + t[:3, 3]


# --------------------------------------------------------------------------------------------
# The peer pipeline
# --------------------------------------------------------------------------------------------


def depth_points(depth: np.ndarray, k: Any) -> np.ndarray:
    """The valid pixels of a depth image (metres) as camera-frame points."""
    v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
    z = depth[v, u]
    return np.column_stack([(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z])


def pca_frame(p: np.ndarray) -> np.ndarray:
    """The 4x4 transform into the principal frame (axes by decreasing variance, right-handed)."""
    c = p.mean(axis=0)
    w, v = np.linalg.eigh(np.cov((p - c).T))
    axes = v[:, ::-1].T
    if np.linalg.det(axes) < 0:
        axes[2] = -axes[2]
    t = np.eye(4)
    t[:3, :3] = axes
    t[:3, 3] = -axes @ c
    return t


def o3d_pipeline(o3d: Any, kinect_depth: np.ndarray, k: Any, laser: np.ndarray) -> dict:
    from scipy.spatial import Delaunay
    import cv2

    stages: dict[str, float] = {}
    t0 = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal t0
        now = time.perf_counter()
        stages[name] = now - t0
        t0 = now

    kin = depth_points(kinect_depth, k)
    lap("inputs")
    pc_k = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(kin))
    plane, _ = pc_k.segment_plane(distance_threshold=0.01, ransac_n=3, num_iterations=1000)
    a, b, c, d = plane
    n = np.array([a, b, c]) / np.linalg.norm([a, b, c])
    if n @ -kin.mean(axis=0) < 0:  # the normal towards the camera: elevation positive up
        n, d = -n, -d
    d = d / np.linalg.norm([a, b, c])
    elev = kin @ n + d
    lap("ground")
    # the common frame: principal frames and the best of the four proper flips
    f_k, f_l = pca_frame(kin), pca_frame(laser)
    pc_l = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(laser))
    rng = np.random.default_rng(0)
    sub = laser[rng.choice(len(laser), min(20000, len(laser)), replace=False)]
    best = None
    for flip in ([1, 1, 1], [-1, -1, 1], [-1, 1, -1], [1, -1, -1]):
        f = np.diag([*flip, 1.0])
        t = np.linalg.inv(f_k) @ f @ f_l
        sub_pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(transform(t, sub)))
        r = float(np.median(np.asarray(sub_pc.compute_point_cloud_distance(pc_k))))
        if best is None or r < best[0]:
            best = (r, t)
    t_kl = best[1]
    lap("pca")
    # ICP coarse to fine, the Kinect (source) onto the laser (target) in the Kinect frame
    t_lk = np.linalg.inv(t_kl)  # Kinect points into the laser frame
    result = None
    for v in VOXELS_M:
        src = pc_k.voxel_down_sample(v)
        tgt = pc_l.voxel_down_sample(v)
        tgt.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(NORMAL_NEIGHBORS))
        dist = MAX_DIST_M * v / VOXELS_M[-1]
        result = o3d.pipelines.registration.registration_icp(
            src, tgt, dist, t_lk,
            o3d.pipelines.registration.TransformationEstimationPointToPlane(),
            o3d.pipelines.registration.ICPConvergenceCriteria(
                relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=MAX_ITERATIONS
            ),
        )  # fmt: skip
        t_lk = np.asarray(result.transformation)
    t_kl = np.linalg.inv(t_lk)
    lap("icp")
    # fine regions on a ground grid, the laser inside them, the Kinect outside
    e1 = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    las_k = transform(t_kl, laser)
    xy_k = np.column_stack([kin @ e1, kin @ e2])
    xy_l = np.column_stack([las_k @ e1, las_k @ e2])
    lo = xy_k.min(axis=0) - BUFFER_M
    shape = tuple((np.ceil((xy_k.max(axis=0) + BUFFER_M - lo) / CELL_M)).astype(int) + 1)
    ij_k = ((xy_k - lo) / CELL_M).astype(int)
    grid = np.zeros(shape[::-1], dtype=np.uint8)
    hi = elev > THRESHOLD_M
    grid[ij_k[hi, 1], ij_k[hi, 0]] = 1
    r = int(round(BUFFER_M / CELL_M))
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    grid = cv2.dilate(grid, disk).astype(bool)
    ij_l = np.clip(((xy_l - lo) / CELL_M).astype(int), 0, np.array(shape) - 1)
    fine_k = grid[ij_k[:, 1], ij_k[:, 0]]
    fine_l = grid[ij_l[:, 1], ij_l[:, 0]]
    fused = np.vstack([kin[~fine_k], las_k[fine_l]])
    source = np.concatenate([np.zeros((~fine_k).sum(), np.uint8), np.ones(fine_l.sum(), np.uint8)])
    lap("fusion")
    fxy = np.column_stack([fused @ e1, fused @ e2])
    tri = Delaunay(fxy)
    lap("surface")
    return {
        "t_kinect_laser": t_kl,
        "points": fused,
        "source": source,
        "triangles": len(tri.simplices),
        "rmse_mm": 1000.0 * float(result.inlier_rmse),
        "stages": stages,
    }


def rangefuse_pipeline(rf: Any, frame: Any, laser: Any, threads: int) -> dict:
    cfg = rf.FusionConfig().replace(
        **{"inputs.laser_units": getattr(laser, "units", "m"), "num_threads": threads}
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = rf.fuse(frame, laser, cfg)
    rep = res.report("bench")
    return {
        "t_kinect_laser": np.asarray(res.t_kinect_laser),
        "points": np.asarray(res.points),
        "source": np.asarray(res.source),
        "triangles": len(res.mesh.triangles),
        "rmse_mm": 1000.0 * float(res.alignment_rmse_m),
        "stages": dict(rep.timings_s),
    }


# --------------------------------------------------------------------------------------------
# Scoring against the truth
# --------------------------------------------------------------------------------------------


def near_wall(scene: Any, x: np.ndarray, y: np.ndarray, margin: float = 0.005) -> np.ndarray:
    h = scene.height(x, y)
    out = np.zeros(x.shape, dtype=bool)
    for dx, dy in ((margin, 0), (-margin, 0), (0, margin), (0, -margin)):
        out |= np.abs(scene.height(x + dx, y + dy) - h) > 0.005
    return out


def fine_vrms_mm(scene: Any, t_world_kinect: np.ndarray, points: np.ndarray) -> float:
    """Vertical RMS error (mm) of Kinect-frame points in the true fine regions, off the walls."""
    w = transform(t_world_kinect, points)
    x, y = w[:, 0], w[:, 1]
    sel = scene.fine_mask(x, y) & ~near_wall(scene, x, y)
    err = w[sel, 2] - scene.height(x[sel], y[sel])
    return 1000.0 * float(np.sqrt(np.mean(err**2))) if err.size else float("nan")


# --------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--laser-step-mm", type=float, default=None, help="stage step (default 2 mm)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)

    import rangefuse as rf
    from rangefuse import simulate

    o3d, why = C.optional_import("open3d")
    print(C.machine_line(args.threads))
    if o3d is not None:
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    rows = []
    for seed in args.seeds:
        step = None if args.laser_step_mm is None else args.laser_step_mm / 1000.0
        pair = simulate.kinect_laser_pair(seed, stage_step_m=step)
        frame, scan = pair.kinect, pair.laser
        laser_m = np.asarray(scan.points) * (0.001 if scan.units == "mm" else 1.0)
        t_true = getattr(pair, "t_kinect_laser_m", pair.t_kinect_laser)
        n_k = int(np.count_nonzero(np.isfinite(frame.depth) & (frame.depth > 0)))
        print(f"seed {seed}: Kinect {n_k} valid pixels, laser {len(laser_m)} points", flush=True)
        entries: list[tuple[str, Callable[[], dict]]] = [
            ("rangefuse", lambda: rangefuse_pipeline(rf, frame, scan, args.threads))
        ]
        if o3d is not None:
            entries.append(
                (
                    "Open3D + scipy",
                    lambda: o3d_pipeline(o3d, frame.depth, frame.intrinsics, laser_m),
                )
            )
        times: dict[str, list[float]] = {name: [] for name, _ in entries}
        outs: dict[str, dict] = {}
        # One library's repeats after the other's, each block after a pause: Open3D's OpenMP
        # threads keep spinning for a while after a call and slowed the run that followed
        # (rangefuse 2.20 s interleaved against 1.6-1.8 s alone on seed 0 at 1M points).
        for name, run in entries:
            time.sleep(1.0)
            for _ in range(args.repeats):
                t = time.perf_counter()
                out = run()
                times[name].append(time.perf_counter() - t)
                outs.setdefault(name, out)
        kin_only = depth_points(frame.depth, frame.intrinsics)
        base = fine_vrms_mm(pair.scene, frame.t_world_kinect, kin_only)
        for name, _ in entries:
            o = outs[name]
            deg, dist = C.transform_error(o["t_kinect_laser"], t_true)
            rows.append({
                "seed": seed, "library": name, "time_s": statistics.median(times[name]),
                "deg": deg, "mm": 1000.0 * dist, "rmse_mm": o["rmse_mm"],
                "fine_vrms_mm": fine_vrms_mm(pair.scene, frame.t_world_kinect, o["points"]),
                "kinect_fine_vrms_mm": base, "stages": o["stages"], "n": len(laser_m),
            })  # fmt: skip
    if o3d is None:
        print(f"Open3D rows skipped: {why}")
    print(
        "\n| seed | laser pts | library | time (median) | speed-up | rot err (deg) | trans err "
        "(mm) | align RMS (mm) | fine vRMS fused / Kinect alone (mm) | stages (s) |"
    )
    print("|---|---:|---|---:|---:|---:|---:|---:|---|---|")
    for r in rows:
        ref = next(x for x in rows if x["seed"] == r["seed"] and x["library"] == "rangefuse")
        sp = "1 (ref)" if r is ref else f"{r['time_s'] / ref['time_s']:.2f}x"
        st = ", ".join(f"{k} {v:.2f}" for k, v in r["stages"].items())
        print(f"| {r['seed']} | {r['n']} | {r['library']} | {r['time_s']:.2f} s | {sp} | "
              f"{r['deg']:.4f} | {r['mm']:.3f} | {r['rmse_mm']:.2f} | "
              f"{r['fine_vrms_mm']:.2f} / {r['kinect_fine_vrms_mm']:.2f} | {st} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
