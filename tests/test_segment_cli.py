"""`rangefuse segment` on files: outputs, report, fine mask, errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from rangefuse import cli, io
from rangefuse.report import read_report


@pytest.fixture()
def scene_files(tmp_path):
    """A 96x128 frame: a raised square (10 cm above a plane 1 m away) of another colour, under
    a lighting gradient; depth in millimetres; pinhole intrinsics."""
    h, w = 96, 128
    rng = np.random.default_rng(0)
    vv, uu = np.mgrid[0:h, 0:w]
    square = (vv >= 30) & (vv < 60) & (uu >= 40) & (uu < 80)
    light = 0.6 + 0.8 * uu / w
    rgb = np.where(square[..., None], [0.6, 0.3, 0.2], [0.3, 0.4, 0.5]) * light[..., None]
    rgb = np.clip(rgb * 255 + rng.normal(0, 3, rgb.shape), 0, 255).astype(np.uint8)
    depth = np.where(square, 900, 1000).astype(np.uint16)
    depth[0:4, :] = 0  # no reading
    img = tmp_path / "rgb.png"
    cv2.imwrite(str(img), rgb[..., ::-1])
    dpth = tmp_path / "depth.png"
    cv2.imwrite(str(dpth), depth)
    intr = tmp_path / "intr.json"
    intr.write_text(json.dumps({"fx": 120.0, "fy": 120.0, "cx": 63.5, "cy": 47.5,
                                "width": w, "height": h}))  # fmt: skip
    return img, dpth, intr, square


def test_segment_writes_everything(scene_files, tmp_path, capsys):
    img, dpth, intr, square = scene_files
    out = tmp_path / "out"
    code = cli.main(["segment", "--image", str(img), "--depth", str(dpth), "--intrinsics",
                     str(intr), "--n-classes", "2", "--out", str(out)])  # fmt: skip
    assert code == 0
    for name in ("labels.png", "memberships.npz", "label_map.png", "contours.png",
                 "segmentation.png", "fine_mask.png", "report.json"):  # fmt: skip
        assert (out / name).stat().st_size > 0, name
    labels = cv2.imread(str(out / "labels.png"), cv2.IMREAD_UNCHANGED)
    assert labels.shape == square.shape and set(np.unique(labels)) == {0, 1}
    with np.load(out / "memberships.npz") as z:
        assert z["memberships"].shape == (96, 128, 2)
        assert np.all(np.diff(z["energy"]) <= 1e-6 * np.abs(z["energy"][:-1]) + 1e-3)
    mask = io.read_mask(out / "fine_mask.png")
    inter = (mask & square).sum() / (mask | square).sum()
    assert inter > 0.95
    rep = read_report(out / "report.json")
    assert rep["command"] == "segment" and rep["parameters"]["n_classes"] == 2
    assert len(rep["results"]["fine_regions"]) == 1
    assert rep["results"]["fine_regions"][0]["median_elevation_m"] == pytest.approx(0.1, abs=0.01)
    assert "fine regions: 1" in capsys.readouterr().out


def test_segment_depth_channel_and_errors(scene_files, tmp_path, capsys):
    img, dpth, _, _ = scene_files
    out = tmp_path / "o2"
    code = cli.main(["segment", "--image", str(img), "--depth", str(dpth), "--depth-channel",
                     "inverse_depth", "--n-classes", "2", "--out", str(out), "-q"])  # fmt: skip
    assert code == 0
    rep = read_report(out / "report.json")
    assert rep["results"]["channels"] == ["r", "g", "b", "inverse_depth"]
    assert any("intrinsics" in w for w in rep["warnings"])  # no fine mask without them
    assert not (out / "fine_mask.png").exists()
    assert cli.main(["segment", "--image", str(tmp_path / "missing.png"), "--out",
                     str(out)]) == 2  # fmt: skip
    assert "missing.png" in capsys.readouterr().err
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.full((10, 10), 1000, np.uint16))  # 16-bit: the shape is wrong
    assert cli.main(["segment", "--image", str(img), "--depth", str(small), "--depth-channel",
                     "inverse_depth", "--out", str(out)]) == 2  # fmt: skip
    assert "shape" in capsys.readouterr().err
