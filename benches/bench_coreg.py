"""Co-registration and evaluation kernels side by side with numpy, and the pose with
and without its refinement.

- **Synthetic depth image**: 2.7 million reference points (seeded, 1-10 m in front of a Kinect
  VGA camera, rotated and shifted by a known pose) made into the mean-depth image of the
  co-registration paper's equation 1: rangefuse's Rust kernel (float64 points read in place,
  and float32 points) against the same in numpy (transform, project, ``np.bincount`` per
  pixel); the outputs are compared. Wall and CPU time (``time.process_time``, all threads) and
  the load average are printed.
- **Frame-stack statistics**: 100 VGA uint16 frames (seeded noise, 5% dropouts), per-pixel count,
  mean and standard deviation: rangefuse (Welford in Rust, one frame at a time) against numpy
  Welford (the same update, vectorised per frame) and numpy two-pass with every frame in memory.
- **Pose**: SIFT + ``cv2.solvePnPRansac`` (EPnP) alone against rangefuse's refined pose, on the
  simulated room (Kinect and ToF, several seeds): error against the truth and time.

Each timing row is the median of ``--repeats`` runs taken in alternation.

    python benches/bench_coreg.py                  # everything, 2 threads, 5 repeats
    python benches/bench_coreg.py --only render stack --threads 1
    python benches/bench_coreg.py --seeds 0 1 2 3 --json coreg.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C

N_POINTS = 2_700_000
N_FRAMES = 100
SEED = 20261214


def fmt_ms(s: float) -> str:
    return "—" if not math.isfinite(s) else f"{s * 1e3:.1f} ms"


# ---- synthetic depth image -------------------------------------------------------------------


def render_inputs(n: int):
    from rangefuse.camera import KINECT_V1_DEPTH_INTRINSICS
    from dataclasses import replace

    k = replace(KINECT_V1_DEPTH_INTRINSICS, distortion=())
    rng = np.random.default_rng(SEED)
    z = rng.uniform(1.0, 10.0, n)
    u = rng.uniform(-20, k.width + 20, n)
    v = rng.uniform(-20, k.height + 20, n)
    cam = np.column_stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z])
    t = C.rigid(
        C.rotation_about(np.array([0.2, 1.0, -0.1]), math.radians(12.0)), np.array([0.3, -0.1, 1.2])
    )
    ref = C.transform_points(np.linalg.inv(t), cam)  # points in the reference frame
    return np.ascontiguousarray(ref), t, k


def numpy_synthetic(points, t, k):
    q = points @ t[:3, :3].T + t[:3, 3]
    z = q[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.floor(k.fx * q[:, 0] / z + k.cx + 0.5)
        v = np.floor(k.fy * q[:, 1] / z + k.cy + 0.5)
    ok = (z > 0) & (u >= 0) & (u < k.width) & (v >= 0) & (v < k.height)
    pix = (v[ok] * k.width + u[ok]).astype(np.int64)
    n = np.bincount(pix, minlength=k.width * k.height)
    s = np.bincount(pix, weights=z[ok], minlength=k.width * k.height)
    with np.errstate(invalid="ignore", divide="ignore"):
        depth = s / n
    depth[n == 0] = np.nan
    return depth.reshape(k.shape), n.reshape(k.shape)


def with_cpu(fn):
    """``fn`` as an entry's run: its result under "img" and its CPU time (all threads) as a
    stage, so that the table can give CPU beside wall time."""

    def run() -> dict[str, Any]:
        c0 = time.process_time()
        img = fn()
        return {"img": img, "stages": {"cpu_s": time.process_time() - c0}}

    return run


def bench_render(threads: int, repeats: int, n: int) -> dict[str, Any]:
    from rangefuse.evaluation import synthetic_depth

    pts, t, k = render_inputs(n)
    pts32 = pts.astype(np.float32)
    rf = C.Entry("rangefuse (Rust, mean)",
                 with_cpu(lambda: synthetic_depth(pts, t, k, num_threads=threads)))  # fmt: skip
    rfn = C.Entry("rangefuse (Rust, nearest)",
                  with_cpu(lambda: synthetic_depth(pts, t, k, nearest=True, num_threads=threads)))  # fmt: skip
    rff = C.Entry("rangefuse (Rust, front mean 5 cm)",
                  with_cpu(lambda: synthetic_depth(pts, t, k, front_tolerance_m=0.05, num_threads=threads)))  # fmt: skip
    rf32 = C.Entry("rangefuse (Rust, mean, float32 points)",
                   with_cpu(lambda: synthetic_depth(pts32, t, k, num_threads=threads)))  # fmt: skip
    npy = C.Entry("numpy (bincount)", with_cpu(lambda: numpy_synthetic(pts, t, k)))
    entries = [rf, rfn, rff, rf32, npy]
    load_before = os.getloadavg()
    C.run_alternated(entries, repeats)
    load_after = os.getloadavg()
    a = rf.outcome["img"]
    d_np, n_np = npy.outcome["img"]
    same = bool(np.array_equal(a.count, n_np)) and bool(
        np.allclose(a.depth, d_np, rtol=1e-12, equal_nan=True)
    )
    cpu = {e.library: statistics.median(s["cpu_s"] for s in e.stages) for e in entries if e.stages}
    rows = [(e.library, e.median_s, cpu.get(e.library, math.nan), e.times_s) for e in entries]
    print(f"\n## synthetic depth image: {n:,} points -> 640x480 (threads={threads})")
    print(f"load average (1, 5, 15 min) before {load_before[0]:.2f} {load_before[1]:.2f} "
          f"{load_before[2]:.2f}, after {load_after[0]:.2f} {load_after[1]:.2f} {load_after[2]:.2f}")  # fmt: skip
    print("| implementation | median wall | median CPU | speed-up vs numpy (wall) |")
    print("| --- | --- | --- | --- |")
    for name, med, c, _ in rows:
        print(f"| {name} | {fmt_ms(med)} | {fmt_ms(c)} | {npy.median_s / med:.1f}x |")
    print(f"Rust and numpy images identical (counts equal, depths within 1e-12): {same}")
    return {"points": n, "load_before": load_before, "load_after": load_after,
            "rows": [{"name": r[0], "median_s": r[1], "median_cpu_s": r[2], "times_s": r[3]}
                     for r in rows],
            "identical": same}  # fmt: skip


# ---- frame-stack statistics --------------------------------------------------------------------


def numpy_welford(frames):
    n = np.zeros(frames[0].shape)
    mean = np.zeros(frames[0].shape)
    m2 = np.zeros(frames[0].shape)
    for f in frames:
        x = f * 0.001
        ok = f > 0
        n += ok
        delta = np.where(ok, x - mean, 0.0)
        mean += np.where(ok, delta / np.maximum(n, 1), 0.0)
        m2 += np.where(ok, delta * (x - mean), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        std = np.sqrt(m2 / (n - 1))
    return n, mean, std


def numpy_two_pass(frames):
    a = np.stack(frames).astype(np.float64) * 0.001
    ok = a > 0
    n = ok.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(ok, a, 0).sum(axis=0) / n
        std = np.sqrt(np.where(ok, (a - mean) ** 2, 0).sum(axis=0) / (n - 1))
    return n, mean, std


def bench_stack(threads: int, repeats: int, n_frames: int) -> dict[str, Any]:
    from rangefuse.evaluation import stack_statistics

    rng = np.random.default_rng(SEED)
    base = rng.uniform(800, 4500, (480, 640))
    frames = []
    for _ in range(n_frames):
        f = np.rint(base + rng.normal(0, 10, base.shape)).astype(np.uint16)
        f[rng.random(base.shape) < 0.05] = 0
        frames.append(f)
    rf = C.Entry("rangefuse (Rust Welford, one frame at a time)",
                 lambda: {"s": stack_statistics(frames, min_count=1, num_threads=threads)})  # fmt: skip
    nw = C.Entry("numpy Welford (one frame at a time)", lambda: {"s": numpy_welford(frames)})
    n2 = C.Entry("numpy two-pass (all frames in memory)", lambda: {"s": numpy_two_pass(frames)})
    C.run_alternated([rf, nw, n2], repeats)
    s = rf.outcome["s"]
    n, mean, std = n2.outcome["s"]
    same = (
        bool(np.array_equal(s.count, n))
        and bool(np.allclose(s.mean, mean, rtol=1e-12))
        and bool(np.allclose(s.std, std, rtol=1e-8))
    )
    print(f"\n## frame-stack statistics: {n_frames} VGA uint16 frames (threads={threads})")
    print("| implementation | median | speed-up of rangefuse |")
    print("| --- | --- | --- |")
    rows = [(e.library, e.median_s, e.times_s) for e in (rf, nw, n2)]
    for name, med, _ in rows:
        print(f"| {name} | {fmt_ms(med)} | {med / rf.median_s:.1f}x |")
    print(f"rangefuse equals numpy two-pass (counts, mean 1e-12, std 1e-8): {same}")
    return {"frames": n_frames, "rows": [{"name": r[0], "median_s": r[1], "times_s": r[2]} for r in rows],
            "identical": same}  # fmt: skip


# ---- pose: RANSAC alone vs refined ------------------------------------------------------------


def bench_pose(seeds: list[int], repeats: int) -> dict[str, Any]:
    from rangefuse.coregistration import coregister
    from rangefuse.simulate import coreg_simulation

    out: dict[str, Any] = {}
    print("\n## pose: SIFT + solvePnPRansac (EPnP) alone vs refined (rangefuse.coregister)")
    print("| device | seed | control points used / available | RANSAC alone: deg, mm, px | "
          "refined: deg, mm, px | coregister time |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- |")
    for device in ("kinect", "tof"):
        errs = []
        for seed in seeds:
            sim = coreg_simulation(seed, device)
            img = sim.intensity_image(0)
            times = []
            for _ in range(max(1, repeats // 2)):
                t0 = time.perf_counter()
                r = coregister(sim.scan, img, sim.intrinsics, seed=seed)
                times.append(time.perf_counter() - t0)
            e0 = C.transform_error(r.t_device_reference_ransac, sim.t_device_reference)
            e1 = C.transform_error(r.t_device_reference, sim.t_device_reference)
            errs.append((e0, e1, r.ransac_reprojection_error_px, r.reprojection_error_px))
            print(f"| {device} | {seed} | {r.control_points_used} / {r.control_points_available} | "
                  f"{e0[0]:.4f}, {1e3 * e0[1]:.2f}, {r.ransac_reprojection_error_px:.3f} | "
                  f"{e1[0]:.4f}, {1e3 * e1[1]:.2f}, {r.reprojection_error_px:.3f} | "
                  f"{fmt_ms(statistics.median(times))} |")  # fmt: skip
        med = lambda i, j: statistics.median(e[i][j] for e in errs)  # noqa: E731
        print(f"| {device} | median | | {med(0, 0):.4f}, {1e3 * med(0, 1):.2f} | "
              f"{med(1, 0):.4f}, {1e3 * med(1, 1):.2f} | |")  # fmt: skip
        out[device] = [{"ransac_deg": e[0][0], "ransac_m": e[0][1], "refined_deg": e[1][0],
                        "refined_m": e[1][1], "ransac_px": e[2], "refined_px": e[3]} for e in errs]  # fmt: skip
    return out


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--points", type=int, default=N_POINTS)
    ap.add_argument("--frames", type=int, default=N_FRAMES)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--only", nargs="+", choices=("render", "stack", "pose"))
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    print(C.machine_line(args.threads))
    only = set(args.only or ("render", "stack", "pose"))
    doc: dict[str, Any] = {"machine": C.machine_line(args.threads)}
    if "render" in only:
        doc["render"] = bench_render(args.threads, args.repeats, args.points)
    if "stack" in only:
        doc["stack"] = bench_stack(args.threads, args.repeats, args.frames)
    if "pose" in only:
        doc["pose"] = bench_pose(args.seeds, args.repeats)
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
