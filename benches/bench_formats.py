"""Reading a compressed PCD frame: rangefuse (LZF in the Rust core) against Open3D's readers.

The input is a real 640 x 480 organized XYZRGBA frame that PCL's OpenNI grabber wrote as PCD
``binary_compressed`` (LZF; 271,575 valid points of 307,200). Each reader reads the whole file
into points and colours; the rows are checked against each other: the same finite points (to
float32 rounding) and the same colours, so that a fast wrong reader shows as wrong. Median of
--repeats alternated runs.

    python benches/bench_formats.py [--repeats 7] [--pcd FILE]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path
from typing import Callable, Dict, List

import numpy as np

from rangefuse import io as rio

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "pcl-openni-grabber-frames"


def _rangefuse(path: Path):
    c = rio.read_points(path)
    return c.points, c.fields.get("rgba", c.fields.get("rgb"))[:, :3]


def _open3d_legacy(path: Path):
    import open3d as o3d

    pc = o3d.io.read_point_cloud(str(path), remove_nan_points=True)
    return np.asarray(pc.points), np.round(np.asarray(pc.colors) * 255).astype(np.uint8)


def _open3d_tensor(path: Path):
    import open3d as o3d

    pc = o3d.t.io.read_point_cloud(str(path))  # keeps the NaN pixels: dropped here, timed
    pts = pc.point.positions.numpy().astype(np.float64)
    colours = pc.point.colors.numpy()
    if colours.dtype.kind == "f":
        colours = np.round(colours * 255).astype(np.uint8)
    ok = np.isfinite(pts).all(axis=1)
    return pts[ok], colours[ok, :3]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--pcd", type=Path, default=None, help="a binary_compressed PCD")
    args = ap.parse_args()
    path = args.pcd or sorted((SHARED / "pcd").glob("*.pcd"))[0]
    readers: Dict[str, Callable] = {"rangefuse read_points": _rangefuse}
    try:
        import open3d  # noqa: F401

        readers["Open3D io.read_point_cloud"] = _open3d_legacy
        readers["Open3D t.io.read_point_cloud"] = _open3d_tensor
    except ImportError:
        print("Open3D is not installed: its rows are missing")
    times: Dict[str, List[float]] = {k: [] for k in readers}
    results = {}
    for _ in range(args.repeats):
        for name, fn in readers.items():
            t0 = time.perf_counter()
            results[name] = fn(path)
            times[name].append(time.perf_counter() - t0)
    ref_pts, ref_rgb = results["rangefuse read_points"]
    ref_med = statistics.median(times["rangefuse read_points"])
    print(f"{path.name}: {len(ref_pts)} points")
    print("| reader | time | rangefuse speed-up | check |")
    print("|---|---:|---:|---|")
    for name in readers:
        pts, rgb = results[name]
        if name == "rangefuse read_points":
            check = "reference"
        elif len(pts) != len(ref_pts):
            check = f"{len(pts)} points, not {len(ref_pts)}"
        else:
            d = float(np.abs(pts - ref_pts).max())
            same = bool(np.array_equal(rgb, ref_rgb))
            check = f"points within {d:.1e} m, colours {'equal' if same else 'DIFFER'}"
        med = statistics.median(times[name])
        print(f"| {name} | {med * 1e3:.0f} ms | {med / ref_med:.2f}x | {check} |")


if __name__ == "__main__":
    main()
