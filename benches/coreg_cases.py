"""Cases for the co-registration robustness benchmark, drawn apart from the scenes and seeds the
rules were chosen on (rangefuse.simulate's default room, seeds 0-4).

Each case varies what a user's data varies: the room (its size, the rows of chairs and their
count, the texture, through ``room_scene``'s arguments and a seed from 5000 up), the device
(Kinect or ToF) and its pose, the scanner's grid step and range noise, the order the PTX file
stores the grid in (each column bottom up or top down, the columns either way, or the grid
transposed), and the share of pixels each depth frame drops. The draw is seeded by the case
number, so a case is the same in every run.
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

    def describe(self) -> str:
        order = (
            ("bottom-up" if self.rows_bottom_up else "top-down")
            + (", right-to-left" if self.columns_right_to_left else ", left-to-right")
            + (", transposed" if self.transposed else "")
        )
        w, d, h = self.size_m
        return (f"{self.device} seed {self.seed}: room {w:.1f}x{d:.1f}x{h:.1f} m, {self.rows}x"
                f"{self.chairs_per_row} chairs, step {self.step_deg:.3f} deg, PTX {order}, "
                f"dropouts {100 * self.dropout_share:.0f}%")  # fmt: skip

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
    )
