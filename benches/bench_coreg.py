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
- **PTX reading** (``--only ptx``): a PTX of ``--ptx-points`` points (default 20 million, a
  5000 x 4000 grid of a room-sized analytic surface) written to a temporary folder and read by
  ``rangefuse.read_ptx`` (the Rust parser) and by ``numpy.loadtxt`` (the reader it replaced),
  each in its own process: wall time and peak memory against the size of the arrays.
- **Robustness** (``--only robust``): ``--cases`` cases drawn by ``benches/coreg_cases.py``
  (rooms, devices, PTX orders and dropouts apart from the tests' seeds), each written as a PTX
  in its order and read back; rangefuse (read_ptx, coregister with the depth check from SIFT,
  from the case's CSV with half its points wrong and from the same CSV with its columns
  swapped, evaluate at the true pose) against OpenCV alone (SIFT with the ratio test on the
  scan's grid image as the file stores it and as the scanner saw it, each pixel's nearest grid
  point, ``solvePnPRansac``); success rates over the cases, and how many trusted poses lie
  beyond 0.1 degree / 5 mm and beyond 3 times their stated standard deviation.

Each timing row is the median of ``--repeats`` runs taken in alternation.

    python benches/bench_coreg.py                  # everything, 2 threads, 5 repeats
    python benches/bench_coreg.py --only render stack --threads 1
    python benches/bench_coreg.py --seeds 0 1 2 3 --json coreg.json
    nice python benches/bench_coreg.py --only ptx          # 20M points (~3 min with the writing)
    nice python benches/bench_coreg.py --only robust --cases 16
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
    from dataclasses import replace

    from rangefuse.camera import KINECT_V1_DEPTH_INTRINSICS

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
                  with_cpu(lambda: synthetic_depth(pts, t, k, nearest=True,
                                                   num_threads=threads)))  # fmt: skip
    rff = C.Entry("rangefuse (Rust, front mean 5 cm)",
                  with_cpu(lambda: synthetic_depth(pts, t, k, front_tolerance_m=0.05,
                                                   num_threads=threads)))  # fmt: skip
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
          f"{load_before[2]:.2f}, after {load_after[0]:.2f} {load_after[1]:.2f} "
          f"{load_after[2]:.2f}")  # fmt: skip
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
                 lambda: {"s": stack_statistics(frames, min_count=1,
                                                num_threads=threads)})  # fmt: skip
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
    return {"frames": n_frames,
            "rows": [{"name": r[0], "median_s": r[1], "times_s": r[2]} for r in rows],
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
                        "refined_m": e[1][1], "ransac_px": e[2], "refined_px": e[3]}
                       for e in errs]  # fmt: skip
    return out


# ---- PTX reading ---------------------------------------------------------------------------


def write_big_ptx(path: Path, n_points: int) -> tuple[int, int]:
    """A PTX of about ``n_points`` (a cols x rows grid of a 4 m-radius ellipsoid room seen from
    its centre, 1% of the cells without a return), written in chunks of columns."""
    cols = int(round(math.sqrt(n_points * 1.25)))
    rows = n_points // cols
    rng = np.random.default_rng(SEED)
    el = np.radians(np.linspace(-60.0, 80.0, rows))  # each column bottom up
    with open(path, "w", encoding="ascii") as fh:
        fh.write(f"{cols}\n{rows}\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 0 0 0\n0 1 0 0\n0 0 1 0\n"
                 "0 0 0 1\n")  # fmt: skip
        step = max(1, 400_000 // rows)
        for c0 in range(0, cols, step):
            az = np.radians(np.linspace(180.0, -180.0, cols, endpoint=False)[c0 : c0 + step])
            a, e = np.meshgrid(az, el, indexing="ij")
            r = 4.0 / np.sqrt((np.cos(e) * np.cos(a) / 1.0) ** 2
                              + (np.cos(e) * np.sin(a) / 0.8) ** 2
                              + (np.sin(e) / 0.4) ** 2)  # fmt: skip
            r = r + rng.normal(0, 0.002, r.shape)
            v = np.stack([r * np.cos(e) * np.cos(a), r * np.cos(e) * np.sin(a), r * np.sin(e),
                          rng.uniform(0.05, 1.0, r.shape)], axis=-1).reshape(-1, 4)  # fmt: skip
            v[rng.random(v.shape[0]) < 0.01] = (0.0, 0.0, 0.0, 0.5)
            np.savetxt(fh, v, fmt="%.4f")
    return cols, rows


_READ_CHILD = """
import resource, sys, time
import numpy as np
path, how = sys.argv[1], sys.argv[2]
t0, c0 = time.perf_counter(), time.process_time()
if how == "rangefuse":
    import rangefuse
    s = rangefuse.read_ptx(path)
    nbytes = s.xyz.nbytes + s.intensity.nbytes
    n = s.valid.size
else:
    a = np.loadtxt(path, skiprows=10, dtype=np.float64)
    nbytes, n = a.nbytes, a.shape[0]
dt, cpu = time.perf_counter() - t0, time.process_time() - c0
print(dt, cpu, n, nbytes, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
"""


def bench_ptx(n_points: int, peers: bool, existing: str | None = None) -> dict[str, Any]:
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(existing) if existing else Path(tmp) / "big.ptx"
        t0 = time.perf_counter()
        if existing:
            with open(path, encoding="ascii") as fh:
                cols, rows = int(fh.readline()), int(fh.readline())
        else:
            cols, rows = write_big_ptx(path, n_points)
        t_write = time.perf_counter() - t0
        size = path.stat().st_size
        print(f"\n## PTX reading: {cols} x {rows} = {cols * rows:,} points, {size / 1e6:.0f} MB "
              f"(written in {t_write:.0f} s)")  # fmt: skip
        print(f"load average before: {os.getloadavg()[0]:.1f}")
        print("| reader | wall | CPU (all threads) | peak memory | arrays | points |")
        print("| --- | --- | --- | --- | --- | --- |")
        rows_out = []
        for how in ("rangefuse", "numpy.loadtxt") if peers else ("rangefuse",):
            out = subprocess.run([sys.executable, "-c", _READ_CHILD, str(path), how.split(".")[0]],
                                 capture_output=True, text=True, check=True)  # fmt: skip
            dt, cpu, n, nbytes, rss = out.stdout.split()
            dt, cpu, n, nbytes, rss = float(dt), float(cpu), int(n), int(nbytes), int(rss)
            print(f"| {how} | {dt:.1f} s | {cpu:.1f} s | {rss / 1e6:.0f} MB "
                  f"| {nbytes / 1e6:.0f} MB | {n:,} |")  # fmt: skip
            rows_out.append({"reader": how, "wall_s": dt, "cpu_s": cpu, "peak_rss_bytes": rss,
                             "array_bytes": nbytes, "points": n})  # fmt: skip
    return {"points": cols * rows, "file_bytes": size, "rows": rows_out}


# ---- robustness over drawn cases ------------------------------------------------------------


def opencv_alone(device_img, grid_img, xyz, valid, k, seed: int):
    """SIFT + ratio test + each keypoint's nearest grid point + solvePnPRansac (EPnP)."""
    import cv2

    sift = cv2.SIFT_create()
    kd, dd = sift.detectAndCompute(device_img, None)
    kr, dr = sift.detectAndCompute(grid_img, (valid * 255).astype(np.uint8))
    if dd is None or dr is None or len(kd) < 6 or len(kr) < 6:
        return None
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(dd, dr, k=2)
    good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < 0.8 * m[1].distance]
    obj, img = [], []
    for m in good:
        u, v = kr[m.trainIdx].pt
        r, c = int(round(v)), int(round(u))
        if 0 <= r < valid.shape[0] and 0 <= c < valid.shape[1] and valid[r, c]:
            obj.append(xyz[r, c])
            img.append(kd[m.queryIdx].pt)
    if len(obj) < 6:
        return None
    cv2.setRNGSeed(seed)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(np.array(obj), np.array(img), k.matrix, None,
                                             flags=cv2.SOLVEPNP_EPNP)  # fmt: skip
    if not ok or inl is None or len(inl) < 6:
        return None
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(rvec)[0]
    t[:3, 3] = tvec.ravel()
    return t


def _coreg_row(truth, *args, **kwargs) -> dict[str, Any]:
    """``rangefuse.coregister(*args, **kwargs)``'s pose error, trust and stated uncertainty (or
    its error)."""
    import warnings

    import rangefuse

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = rangefuse.coregister(*args, **kwargs)
    except (rangefuse.RangefuseError, ValueError) as exc:
        return {"deg": None, "mm": None, "px": None, "trusted": False, "reasons": [str(exc)]}
    e = C.transform_error(r.t_device_scanner, truth)
    return {"deg": e[0], "mm": 1e3 * e[1], "px": r.reprojection_error_px,
            "trusted": r.trust.trusted, "reasons": r.trust.reasons,
            "std_deg": r.std_rotation_deg, "std_mm": 1e3 * r.std_translation_m}  # fmt: skip


def _tof_shift(sim, compared: np.ndarray) -> float:
    """The ToF model's mean z shift over the compared pixels (its radial offset), metres."""
    if sim.device != "tof":
        return 0.0
    k = sim.intrinsics
    v, u = np.mgrid[0 : k.height, 0 : k.width]
    norm = np.sqrt(1 + ((u - k.cx) / k.fx) ** 2 + ((v - k.cy) / k.fy) ** 2)
    return -float(np.mean((sim.model.offset_m / norm)[compared]))


def bench_robust(n_cases: int, frames: int) -> dict[str, Any]:
    import tempfile

    import rangefuse
    from coreg_cases import draw
    from rangefuse.coregistration import CoregConfig
    from rangefuse.grid_order import GridOrder

    print(f"\n## robustness: {n_cases} drawn cases (benches/coreg_cases.py), {frames} frames each")
    print("| case | rangefuse SIFT: deg, mm, px, trusted (1-sigma deg, mm) "
          "| CSV half wrong: deg, mm, trusted (1-sigma) | CSV swapped: trusted "
          "| OpenCV alone, file order | OpenCV alone, view order "
          "| evaluate at the truth: compared, mean - shift, median - shift (mm) |")  # fmt: skip
    print("| --- | --- | --- | --- | --- | --- | --- |")
    keep = CoregConfig(on_untrusted="warn")
    out = []
    for i in range(n_cases):
        case = draw(i)
        sim = case.simulation()
        k, truth = sim.intrinsics, sim.t_device_reference
        frames_mm = list(case.frames(sim, frames))
        depth = np.mean([f.astype(float) for f in frames_mm], axis=0).astype(np.uint16)
        row: dict[str, Any] = {"case": case.describe(), "device": case.device}
        with tempfile.TemporaryDirectory() as tmp:
            p = rangefuse.write_ptx(Path(tmp) / "scan.ptx", sim.scan,
                                    rows_bottom_up=case.rows_bottom_up,
                                    columns_right_to_left=case.columns_right_to_left,
                                    transposed=case.transposed)  # fmt: skip
            scan = rangefuse.read_ptx(p)
        img = sim.intensity_image(0)
        kw = {"seed": case.seed, "depth": depth, "config": keep}
        row["sift"] = _coreg_row(truth, scan, img, k, **kw)
        half, swapped = case.control_points(sim)
        row["csv_points"] = int(swapped.shape[0])
        row["half"] = _coreg_row(truth, scan, img, k, control_points=(half[:, :2], half[:, 2:]),
                                 **kw)  # fmt: skip
        row["swapped"] = _coreg_row(truth, scan, img, k,
                                    control_points=(swapped[:, :2], swapped[:, 2:]),
                                    **kw)  # fmt: skip
        # OpenCV alone, given the grid image as the file stores it and as the scanner saw it.
        stored = GridOrder(0 if case.transposed else 1, case.rows_bottom_up,
                           case.columns_right_to_left, "override")  # fmt: skip
        view_img = rangefuse.ptx.grid_intensity_image(sim.scan.intensity, sim.scan.valid)
        for name, order in (("cv_file", stored), ("cv_view", None)):
            if order is None:
                g_img, g_xyz, g_valid = view_img, sim.scan.xyz, sim.scan.valid
            else:
                # The file read naively: each PTX column an image column.
                g_img, g_xyz, g_valid = (
                    np.ascontiguousarray(_stored(a, order))
                    for a in (view_img, sim.scan.xyz, sim.scan.valid))  # fmt: skip
            t_cv = opencv_alone(img, g_img, g_xyz, g_valid, k, case.seed)
            row[name] = None if t_cv is None else C.transform_error(t_cv, truth)
        try:
            ev = rangefuse.evaluate(scan, truth, frames_mm, k)
            res = ev.results()
            shift = _tof_shift(sim, ev.comparison.valid)
            row.update(compared=res["compared_share_of_device"],
                       mean_mm=1e3 * (res["mean_difference_m"] - shift),
                       median_mm=1e3 * (res["median_difference_m"] - shift))  # fmt: skip
        except rangefuse.RangefuseError as exc:
            row.update(compared=None, mean_mm=None, median_mm=None, eval_error=str(exc))
        out.append(row)
        f = lambda e: "failed" if e is None else f"{e[0]:.3f}, {1e3 * e[1]:.1f}"  # noqa: E731
        sf, hf = row["sift"], row["half"]
        rf = ("failed" if sf["deg"] is None else
              f"{sf['deg']:.4f}, {sf['mm']:.2f}, {sf['px']:.3f}, {sf['trusted']} "
              f"({sf['std_deg']:.4f}, {sf['std_mm']:.2f})")  # fmt: skip
        hs = ("failed" if hf["deg"] is None else
              f"{hf['deg']:.3f}, {hf['mm']:.1f}, {hf['trusted']} "
              f"({hf['std_deg']:.3f}, {hf['std_mm']:.1f})")  # fmt: skip
        ev_s = ("failed" if row.get("compared") is None else
                f"{100 * row['compared']:.1f}%, {row['mean_mm']:+.2f}, "
                f"{row['median_mm']:+.2f}")  # fmt: skip
        print(f"| {case.describe()} | {rf} | {hs} | {row['swapped']['trusted']} | "
              f"{f(row['cv_file'])} | {f(row['cv_view'])} | {ev_s} |", flush=True)  # fmt: skip
    summary = _robust_summary(out)
    for line in summary["lines"]:
        print(line)
    return {"cases": out, **{k: v for k, v in summary.items() if k != "lines"}}


def _within(r: dict[str, Any], deg: float, mm: float, px: float = math.inf) -> bool:
    return r["deg"] is not None and r["deg"] < deg and r["mm"] < mm and r["px"] < px


def _robust_summary(out: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(out)
    sift_ok = sum(_within(r["sift"], 0.05, 2.0, 0.4) for r in out)
    # Wrong: off by more than a CSV's target (0.1 degree, 5 mm): a gross error, not a miss.
    trusted_miss = sum(r["sift"]["trusted"] and not _within(r["sift"], 0.05, 2.0, 0.4)
                       for r in out)  # fmt: skip
    trusted_wrong = sum(r[k]["trusted"] and not _within(r[k], 0.1, 5.0)
                        for r in out for k in ("sift", "half", "swapped"))  # fmt: skip

    def beyond(x: dict[str, Any]) -> bool:  # off by more than 3x its stated 1-sigma
        return x["deg"] is None or x["deg"] > 3 * x["std_deg"] or x["mm"] > 3 * x["std_mm"]

    in_3sigma = sum(not beyond(r["sift"]) for r in out)
    trusted_beyond = sum(r[k]["trusted"] and beyond(r[k]) for r in out for k in ("sift", "half"))
    half_ok = sum(_within(r["half"], 0.1, 5.0) and r["half"]["trusted"] for r in out)
    swapped_ok = sum(not r["swapped"]["trusted"] for r in out)
    cv_ok = {m: sum(1 for r in out if r[m] is not None and r[m][0] < 0.05 and r[m][1] < 0.002)
             for m in ("cv_file", "cv_view")}  # fmt: skip
    ev_share = sum(1 for r in out if (r.get("compared") or 0) >= 0.8)
    ev_mean = sum(1 for r in out if r.get("mean_mm") is not None and abs(r["mean_mm"]) < 5)
    lines = [
        f"rangefuse SIFT within 0.05 deg / 2 mm / 0.4 px: {sift_ok} of {n}; trusted outside that: "
        f"{trusted_miss}; error within 3x its stated 1-sigma (rotation and translation): "
        f"{in_3sigma} of {n}",
        f"CSV with half its points wrong, within 0.1 deg / 5 mm and trusted: {half_ok} of {n}; "
        f"CSV with swapped columns untrusted: {swapped_ok} of {n}",
        f"trusted but off by more than 0.1 deg / 5 mm (SIFT, half-wrong and swapped runs): "
        f"{trusted_wrong} of {3 * n}; trusted but off by more than 3x the stated 1-sigma (SIFT "
        f"and half-wrong runs): {trusted_beyond} of {2 * n}",
        f"OpenCV alone within 0.05 deg / 2 mm: {cv_ok['cv_file']} (file order), "
        f"{cv_ok['cv_view']} (view order) of {n}",
        f"evaluate at the truth: >= 80% compared {ev_share} of {n}; |mean - shift| < 5 mm "
        f"{ev_mean} of {n}",
    ]
    return {"lines": lines, "sift_within_target": sift_ok, "trusted_outside_target": trusted_miss,
            "trusted_wrong": trusted_wrong, "within_3_sigma": in_3sigma,
            "trusted_beyond_3_sigma": trusted_beyond, "half_ok": half_ok,
            "swapped_untrusted": swapped_ok, "opencv_within_target": cv_ok,
            "evaluate_share_ok": ev_share, "evaluate_mean_ok": ev_mean}  # fmt: skip


def _stored(image: np.ndarray, order) -> np.ndarray:
    """The view-ordered ``image`` as a reader that takes each PTX column for an image column
    sees it (rows: the points along a file column; columns: the file's columns)."""
    g = image
    if order.columns_flipped:
        g = g[:, ::-1]
    if order.rows_flipped:
        g = g[::-1]
    return g if order.elevation_axis == 1 else np.swapaxes(g, 0, 1)


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--points", type=int, default=N_POINTS)
    ap.add_argument("--frames", type=int, default=N_FRAMES)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--only", nargs="+", choices=("render", "stack", "pose", "ptx", "robust"))
    ap.add_argument("--ptx-points", type=int, default=20_000_000)
    ap.add_argument("--no-ptx-peer", action="store_true", help="rangefuse only (no loadtxt)")
    ap.add_argument("--ptx-file", metavar="PTX", help="read this PTX instead of writing one")
    ap.add_argument("--cases", type=int, default=16)
    ap.add_argument("--case-frames", type=int, default=20)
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
    if "ptx" in (args.only or ()):
        doc["ptx"] = bench_ptx(args.ptx_points, not args.no_ptx_peer, args.ptx_file)
    if "robust" in (args.only or ()):
        doc["robust"] = bench_robust(args.cases, args.case_frames)
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
