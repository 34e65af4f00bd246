"""The segmentation's starts under strong lighting fields: one representative image of each
variation (colour, grey, a small class), with ground truth. Images built here, 320 x 240."""

from __future__ import annotations

import numpy as np
import pytest
import rangefuse as rf
from scipy.optimize import linear_sum_assignment

H, W = 240, 320


def dice_per_class(labels: np.ndarray, truth: np.ndarray, k: int) -> np.ndarray:
    conf = np.zeros((k, k))
    inc = labels >= 0
    np.add.at(conf, (labels[inc], truth[inc]), 1)
    rows, cols = linear_sum_assignment(-conf)
    out = np.zeros(k)
    for r, c in zip(rows, cols):
        out[c] = 2 * conf[r, c] / (np.sum(labels == r) + np.sum(truth == c))
    return out


def scene(k: int, small: bool = False) -> np.ndarray:
    """Labels: background 0, an ellipse 1, a rotated rectangle 2, a disc of 5 % of the image 3
    (when ``small``)."""
    rr, cc = np.mgrid[0:H, 0:W].astype(np.float64)
    lab = np.zeros((H, W), dtype=np.int64)
    lab[((rr - 110) / 70) ** 2 + ((cc - 100) / 60) ** 2 <= 1] = 1
    if k > 2:
        u = (cc - 230) * np.cos(0.5) + (rr - 140) * np.sin(0.5)
        v = -(cc - 230) * np.sin(0.5) + (rr - 140) * np.cos(0.5)
        lab[(np.abs(u) < 55) & (np.abs(v) < 40)] = 2
    if small:
        r = np.sqrt(0.05 * H * W / np.pi)
        lab[(rr - 190) ** 2 + (cc - 60) ** 2 <= r**2] = k - 1
    return lab


def linear_bias(amplitude: float, angle: float) -> np.ndarray:
    rr, cc = np.mgrid[0:H, 0:W].astype(np.float64)
    p = cc * np.cos(angle) + rr * np.sin(angle)
    return 1 + amplitude * (2 * (p - p.min()) / (p.max() - p.min()) - 1)


def radial_bias(amplitude: float) -> np.ndarray:
    rr, cc = np.mgrid[0:H, 0:W].astype(np.float64)
    r2 = (rr - 60) ** 2 + (cc - 250) ** 2
    return 1 + amplitude * (1 - 2 * r2 / r2.max())


def render(lab: np.ndarray, colours: np.ndarray, bias: np.ndarray, noise: float, seed: int):
    rng = np.random.default_rng(seed)
    img = bias[..., None] * colours[lab] + rng.normal(0, noise, lab.shape + colours.shape[1:])
    return np.clip(img, 0, 1).astype(np.float32)


@pytest.mark.parametrize("angle", [0.3, 2.4])
def test_colour_under_45_percent_linear_bias(angle):
    """Three distinct colours under a +-45 % lighting ramp (0.55-1.45), noise 0.03."""
    lab = scene(3)
    col = np.array([[0.55, 0.5, 0.4], [0.2, 0.35, 0.55], [0.6, 0.25, 0.2]])
    img = render(lab, col, linear_bias(0.45, angle), 0.03, seed=1)
    s = rf.segment(img, n_classes=3)
    assert dice_per_class(s.labels, lab, 3).min() >= 0.95, [r for r in s.starts]
    assert np.all(np.diff(s.energy) <= 1e-6 * np.abs(s.energy[:-1]) + 1e-3)
    assert "chromaticity" in [r.name for r in s.starts]


def test_grey_three_levels_under_radial_bias():
    lab = scene(3)
    img = render(lab, np.array([[0.3], [0.5], [0.7]]), radial_bias(0.4), 0.03, seed=2)[..., 0]
    s = rf.segment(img, n_classes=3)
    assert dice_per_class(s.labels, lab, 3).min() >= 0.95
    # The bias is recovered up to its gauge.
    est = s.bias_field / s.bias_field.mean()
    tru = radial_bias(0.4)
    assert np.corrcoef(est.ravel(), (tru / tru.mean()).ravel())[0, 1] > 0.95


def test_small_class_of_five_percent():
    lab = scene(4, small=True)
    assert 0.04 < np.mean(lab == 3) < 0.06
    col = np.array([[0.5, 0.5, 0.5], [0.2, 0.4, 0.2], [0.25, 0.25, 0.55], [0.6, 0.4, 0.1]])
    img = render(lab, col, linear_bias(0.35, 1.0), 0.04, seed=3)
    s = rf.segment(img, n_classes=4)
    assert dice_per_class(s.labels, lab, 4).min() >= 0.95


def test_energy_monotone_and_deterministic():
    lab = scene(3)
    col = np.array([[0.55, 0.5, 0.4], [0.2, 0.35, 0.55], [0.6, 0.25, 0.2]])
    img = render(lab, col, linear_bias(0.45, 0.8), 0.05, seed=4)
    a = rf.segment(img, n_classes=3, num_threads=1)
    b = rf.segment(img, n_classes=3, num_threads=2)
    e = a.energy
    assert e.size == a.iterations + 1 and np.all(np.isfinite(e))
    assert np.all(np.diff(e) <= 1e-6 * np.abs(e[:-1]) + 1e-3), np.diff(e).max()
    assert np.array_equal(a.labels, b.labels) and np.array_equal(a.energy, b.energy)
    assert a.starts == b.starts and sum(r.chosen for r in a.starts) == 1
    assert a.summary()["starts"][0]["name"] == "homomorphic"


def test_starts_config_is_checked():
    with pytest.raises(rf.InvalidInputError, match="starts"):
        rf.SegmentationConfig.from_dict({"starts": ["homomorphic", "sunlight"]})
    cfg = rf.SegmentationConfig.from_dict({"starts": ["chromaticity"], "coarse_width_px": 0})
    lab = scene(3)
    col = np.array([[0.55, 0.5, 0.4], [0.2, 0.35, 0.55], [0.6, 0.25, 0.2]])
    img = render(lab, col, linear_bias(0.2, 0.0), 0.03, seed=5)
    s = rf.segment(img, n_classes=3, config=cfg)
    assert s.starts[0].name == "chromaticity" and s.starts[0].chosen
