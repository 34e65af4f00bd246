"""Cases for the co-registration robustness benchmark, drawn apart from the scenes and seeds the
rules were chosen on (rangefuse.simulate's default room, seeds 0-4).

Each case varies what a user's data varies: the room (its size, the rows of chairs and their
count, the texture, through ``room_scene``'s arguments and a seed from 5000 up), the device
(Kinect or ToF) and its pose, the scanner's grid step and range noise, the order the PTX file
stores the grid in (each column bottom up or top down, the columns either way, or the grid
transposed), and the share of pixels each depth frame drops. Each case also carries the
hand-measured control points a user may bring instead of SIFT's: a CSV of 20-60 points (grid
positions on surfaces the device sees, measured to 0.2-0.6 px in the device image) with as many
wrong pairs mixed in (random pixels against random grid cells), and the same good points with
the device and reference columns swapped. The draw is seeded by the case number, so a case is
the same in every run.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np


@dataclass(frozen=True)
class CoregCase:
    """One drawn case."""

    number: int
    seed: int
    device: str
    size_m: tuple[float, float, float]
    rows: int
    chairs_per_row: int
    step_deg: float
    sigma_range_m: float
    rows_bottom_up: bool
    columns_right_to_left: bool
    transposed: bool
    dropout_share: float
    hand_points: int
    hand_sigma_px: float

    def describe(self) -> str:
        order = (
            ("bottom-up" if self.rows_bottom_up else "top-down")
            + (", right-to-left" if self.columns_right_to_left else ", left-to-right")
            + (", transposed" if self.transposed else "")
        )
        w, d, h = self.size_m
        return (f"{self.device} seed {self.seed}: room {w:.1f}x{d:.1f}x{h:.1f} m, {self.rows}x"
                f"{self.chairs_per_row} chairs, step {self.step_deg:.3f} deg, PTX {order}, "
                f"dropouts {100 * self.dropout_share:.0f}%, CSV {self.hand_points} points + as "
                f"many wrong, {self.hand_sigma_px:.1f} px")  # fmt: skip

    def simulation(self):
        """The case's :class:`~rangefuse.simulate.room.CoregSimulation`."""
        from rangefuse.simulate import coreg_simulation
        from rangefuse.simulate.room import room_scene

        scene = room_scene(self.seed, size_m=self.size_m, rows=self.rows,
                           chairs_per_row=self.chairs_per_row)  # fmt: skip
        return coreg_simulation(self.seed, self.device, scene=scene, step_deg=self.step_deg,
                                sigma_range_m=self.sigma_range_m)  # fmt: skip

    def frames(self, sim, count: int) -> Iterator[np.ndarray]:
        """``count`` depth frames (mm) with the case's dropouts."""
        rng = np.random.default_rng([self.seed, 0xD0])
        for i in range(count):
            f = sim.depth_mm(i)
            f[rng.random(f.shape) < self.dropout_share] = 0
            yield f

    def control_points(self, sim) -> tuple[np.ndarray, np.ndarray]:
        """``(half_wrong, swapped)``: the case's CSV rows ``u_device, v_device, u_reference,
        v_reference``, (2n, 4) with n right and n wrong pairs shuffled, and the n right ones
        with the device and reference columns swapped, (n, 4)."""
        from rangefuse.coregistration import interpolate_grid_points

        rng = np.random.default_rng([self.seed, 0xC5])
        scan, t, k = sim.scan, sim.t_device_reference, sim.intrinsics
        truth = _truth_depth(sim)
        rows, cols = scan.shape
        good: list[list[float]] = []
        for _ in range(200 * self.hand_points):
            if len(good) == self.hand_points:
                break
            uv_r = np.array([[rng.uniform(3, cols - 4), rng.uniform(3, rows - 4)]])
            p, ok = interpolate_grid_points(scan.xyz, scan.valid, uv_r)
            if not ok[0]:
                continue
            q = p[0] @ t[:3, :3].T + t[:3, 3]
            if q[2] <= 0.3:
                continue
            u, v = k.fx * q[0] / q[2] + k.cx, k.fy * q[1] / q[2] + k.cy
            iu, iv = int(round(u)), int(round(v))
            # A user picks points the device sees: not behind something nearer to it.
            if not (0 <= iu < k.width and 0 <= iv < k.height) or abs(truth[iv, iu] - q[2]) > 0.02:
                continue
            good.append([u + rng.normal(0, self.hand_sigma_px),
                         v + rng.normal(0, self.hand_sigma_px), *uv_r[0]])  # fmt: skip
        g = np.array(good).reshape(-1, 4)
        n = g.shape[0]
        wrong = np.column_stack([rng.uniform(0, k.width, n), rng.uniform(0, k.height, n),
                                 rng.uniform(3, cols - 4, n),
                                 rng.uniform(3, rows - 4, n)])  # fmt: skip
        return rng.permutation(np.vstack([g, wrong])), g[:, [2, 3, 0, 1]]


def _truth_depth(sim) -> np.ndarray:
    """The device's noise-free z-depth per pixel (metres; 0 where its ray meets nothing)."""
    f = sim.frame(0)
    if sim.device == "kinect":
        return f.truth_depth.astype(np.float64)
    k = sim.intrinsics
    v, u = np.mgrid[0 : k.height, 0 : k.width]
    norm = np.sqrt(1 + ((u - k.cx) / k.fx) ** 2 + ((v - k.cy) / k.fy) ** 2)
    return f.truth_distance.astype(np.float64) / norm


def draw(number: int) -> CoregCase:
    """Case ``number`` (0, 1, ...)."""
    rng = np.random.default_rng([number, 0xBE7C])
    return CoregCase(
        number=number,
        seed=5000 + number,
        device=("kinect", "tof")[number % 2],
        size_m=(
            float(rng.uniform(5.0, 9.0)),
            float(rng.uniform(6.0, 11.0)),
            float(rng.uniform(2.5, 3.6)),
        ),  # fmt: skip
        rows=int(rng.integers(2, 7)),
        chairs_per_row=int(rng.integers(4, 12)),
        step_deg=float(rng.uniform(0.12, 0.2)),
        sigma_range_m=float(rng.uniform(0.001, 0.004)),
        rows_bottom_up=bool(rng.integers(2)),
        columns_right_to_left=bool(rng.integers(2)),
        transposed=bool(rng.random() < 0.25),
        dropout_share=float(rng.uniform(0.0, 0.05)),
        hand_points=int(rng.integers(20, 61)),
        hand_sigma_px=float(rng.uniform(0.2, 0.6)),
    )
