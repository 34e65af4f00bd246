"""Reading an ASCII range-grid PLY (a Stanford bunny scan): rangefuse.io.read_points, which
takes rangefuse.rangegrid's one-pass reader for such a file, beside the same call through
plyfile (the generic path), on the same file in one run; both must give the same points.

    python benches/bench_readers.py [--repeats N]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
from rangefuse import io as rio

FILE = Path(__file__).resolve().parents[1] / "tests" / "data" / "bun000.ply"


def _time(repeats: int) -> tuple:
    times, cloud = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        cloud = rio.read_points(FILE)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), cloud


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    fast_s, fast = _time(args.repeats)
    grid_reader = rio._read_range_grid_ply
    rio._read_range_grid_ply = lambda path, head: None  # the plyfile path
    try:
        slow_s, slow = _time(args.repeats)
    finally:
        rio._read_range_grid_ply = grid_reader
    same = np.array_equal(fast.points, slow.points) and np.array_equal(
        fast.pixel_index, slow.pixel_index
    )
    print(f"{FILE.name}: {len(fast)} points, grid {fast.grid_shape}")
    print(f"rangefuse (range-grid reader): median {fast_s:.3f} s")
    print(f"rangefuse through plyfile:     median {slow_s:.3f} s")
    print(f"ratio {slow_s / fast_s:.1f}x; identical points and grid: {same}")


if __name__ == "__main__":
    main()
