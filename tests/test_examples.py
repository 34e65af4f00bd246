"""Every examples/*.py runs in a subprocess into a temporary directory and writes its outputs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted((ROOT / "examples").glob("[0-9][0-9]_*.py"))

#: What each example must leave in its --out directory.
EXPECTED = {
    "01_register_bunny.py": ["bun045_aligned.ply", "report.json"],
    "02_fuse_simulated_terrain.py": [
        "mesh.ply",
        "fused.ply",
        "report.json",
        "overview.png",
    ],  # fmt: skip
    "03_segment_and_fuse.py": [
        "contours.png",
        "label_map.png",
        "fused/mesh.ply",
        "fused/report.json",
        "report.json",
    ],  # fmt: skip
    "04_coregister_tof.py": [
        "report.json",
        "report.md",
        "synthetic_depth.png",
        "depth_difference.png",
    ],  # fmt: skip
    "05_capture_simulated_kinect.py": [
        "recording/index.jsonl",
        "recording/device.json",
        "report.json",
    ],  # fmt: skip
}


def test_every_example_is_listed():
    assert {p.name for p in EXAMPLES} == set(EXPECTED)


@pytest.mark.parametrize("script", EXAMPLES, ids=lambda p: p.name)
def test_example_runs(script, tmp_path):
    out = tmp_path / "out"
    p = subprocess.run(
        [sys.executable, str(script), "--out", str(out)],
        capture_output=True, text=True, cwd=tmp_path, timeout=280,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    for name in EXPECTED[script.name]:
        assert (out / name).stat().st_size > 0, name
    rep = json.loads((out / "report.json").read_text())
    assert rep["schema"] == "rangefuse.report"
    CHECKS.get(script.name, _check_pose)(rep["results"], script.name)


def _check_pose(results: dict, name: str) -> None:
    """The registration examples: the recovered transform against the truth."""
    truth = results.get("truth", results)
    assert truth["rotation_error_deg"] < (0.5 if name.startswith("01") else 0.05)
    assert truth["translation_error_mm"] < (1.0 if name.startswith("01") else 0.5)


def _check_capture(results: dict, name: str) -> None:
    """Every recorded frame replays, and the depth noise is the Kinect model's at 1 m.

    The model's disparity noise gives a depth sigma of about 1.4 mm at 1 m (Khoshelham and
    Elberink, "Accuracy and Resolution of Kinect Depth Data for Indoor Mapping Applications",
    Sensors 12(2), 2012), and the depth resolution there is
    about 2.9 mm, so the per-pixel spread lies between about 1 and 4 mm.
    """
    assert results["frames_replayed"] == results["frames_recorded"] > 0
    assert 900 < results["median_depth_mm"] < 1100
    assert 0.8 < results["median_per_pixel_std_mm"] < 4.0


def _check_coreg(results: dict, name: str) -> None:
    """The pose target (0.05 deg, 2 mm; reprojection under 0.4 px), and the depth
    difference the simulation put in: the ToF model reads 2 cm long along each ray, so the
    reference minus the device is about -2 cm (a little less in z off the optical axis)."""
    truth = results["truth"]
    assert truth["rotation_error_deg"] < 0.05 and truth["translation_error_mm"] < 2.0, truth
    assert results["coregistration"]["reprojection_error_px"] < 0.4
    assert -0.023 < results["median_difference_m"] < -0.017


def _check_segment(results: dict, name: str) -> None:
    """The segmentation's fine-region mask against the true fine regions (the elevation
    threshold alone measured 0.939 on this scene), and the fusion that used it."""
    assert results["energy_never_rises"]
    assert results["fine_mask_iou"] > 0.9
    assert results["fine_regions"] >= 1 and results["laser_regions"] >= 1
    _check_pose(results, name)


CHECKS = {
    "03_segment_and_fuse.py": _check_segment,
    "04_coregister_tof.py": _check_coreg,
    "05_capture_simulated_kinect.py": _check_capture,
}
