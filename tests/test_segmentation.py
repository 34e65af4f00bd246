"""rangefuse.segment: the local GMM with bias field and edge term.

Synthetic images follow the recipes of docs/segmentation_model.rst, "Synthetic test images" (Li
et al. 2008's kind of experiment: a strong smooth multiplicative bias and Gaussian noise, with
ground-truth labels); terrain scenes come from rangefuse.simulate.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest
import rangefuse as rf
from rangefuse import segmentation as seg_mod
from rangefuse import simulate as sim
from rangefuse.errors import InvalidInputError, InvalidTypeError
from rangefuse.segmentation.filters import Window
from rangefuse.segmentation.steps import Params, class_terms
from scipy.cluster.vq import kmeans2
from scipy.optimize import linear_sum_assignment

DATA = Path(__file__).parent / "data"


# ------------------------------------------------------------------------------------------
# synthetic images with ground truth


def shapes_image(
    n: int = 192, amplitude: float = 0.5, noise: float = 0.06, seed: int = 0, colour: bool = False
):
    """Three classes (background, a large disc, a small disc and a rectangle), times the bias
    1 + A (0.7 sin(pi (x - 0.5)) + 0.3 cos(2 pi y)), plus noise (the recipe of
    docs/segmentation_model.rst, scaled to n x n). Returns (image, labels, bias)."""
    s = n / 256.0
    rr, cc = np.mgrid[0:n, 0:n]
    y, x = rr / n, cc / n
    lab = np.zeros((n, n), dtype=np.int64)
    lab[(rr - 128 * s) ** 2 + (cc - 128 * s) ** 2 <= (90 * s) ** 2] = 1
    small = (rr - 100 * s) ** 2 + (cc - 95 * s) ** 2 <= (30 * s) ** 2
    rect = (rr >= 140 * s) & (rr < 200 * s) & (cc >= 130 * s) & (cc < 180 * s)
    lab[small | rect] = 2
    bias = 1 + amplitude * (0.7 * np.sin(np.pi * (x - 0.5)) + 0.3 * np.cos(2 * np.pi * y))
    rng = np.random.default_rng(seed)
    if colour:
        levels = np.array([[0.25, 0.3, 0.2], [0.5, 0.35, 0.3], [0.6, 0.6, 0.45]])
        img = bias[..., None] * levels[lab] + rng.normal(0, noise, (n, n, 3))
    else:
        img = bias * np.array([0.25, 0.5, 0.75])[lab] + rng.normal(0, noise, (n, n))
    return img.astype(np.float32), lab, bias


def dice_per_class(labels: np.ndarray, truth: np.ndarray, k: int) -> np.ndarray:
    """Dice of each true class against its matched label (Hungarian on the overlaps)."""
    inc = labels >= 0
    conf = np.zeros((k, k))
    np.add.at(conf, (labels[inc], truth[inc]), 1)
    rows, cols = linear_sum_assignment(-conf)
    out = np.zeros(k)
    for r, c in zip(rows, cols):
        out[c] = 2 * conf[r, c] / (np.sum(labels == r) + np.sum(truth == c))
    return out


def agreement(a: np.ndarray, b: np.ndarray, k: int) -> float:
    """Share of pixels with the same label after matching the labels."""
    inc = (a >= 0) & (b >= 0)
    conf = np.zeros((k, k))
    np.add.at(conf, (a[inc], b[inc]), 1)
    rows, cols = linear_sum_assignment(-conf)
    return float(conf[rows, cols].sum() / inc.sum())


@pytest.fixture(scope="module")
def grey_case():
    img, truth, bias = shapes_image()
    return img, truth, bias, rf.segment(img, n_classes=3)


def test_strong_bias_grey_dice_and_the_baselines_fall_below(grey_case):
    img, truth, bias, s = grey_case
    assert bias.max() / bias.min() > 2.5  # 0.5..1.5: a strong inhomogeneity
    d = dice_per_class(s.labels, truth, 3)
    assert d.min() >= 0.95, d
    # Plain k-means on the pixel values falls well below (the baseline to beat).
    _, km = kmeans2(img.reshape(-1, 1).astype(np.float64), 3, seed=1, minit="++")
    assert dice_per_class(km.reshape(truth.shape), truth, 3).min() < 0.8
    # The bias field is recovered up to its gauge (the mean).
    est = s.bias_field / s.bias_field.mean()
    tru = bias / bias.mean()
    assert np.corrcoef(est.ravel(), tru.ravel())[0, 1] > 0.97
    assert s.converged and s.iterations < s.config.max_iterations


def test_energy_never_rises(grey_case):
    s = grey_case[3]
    e = s.energy
    assert e.size == s.iterations + 1 and np.all(np.isfinite(e))
    assert np.all(np.diff(e) <= 1e-6 * np.abs(e[:-1]) + 1e-3), np.diff(e).max()
    assert e[-1] < e[0]


@pytest.mark.parametrize("covariance", ["diagonal", "full"])
def test_colour_under_bias(covariance):
    img, truth, _ = shapes_image(n=160, colour=True, seed=3)
    s = rf.segment(img, n_classes=3, config=rf.SegmentationConfig(covariance=covariance))
    assert dice_per_class(s.labels, truth, 3).min() >= 0.95
    assert np.all(np.diff(s.energy) <= 1e-6 * np.abs(s.energy[:-1]) + 1e-3)
    assert s.covariances.shape == (3, 3, 3)
    if covariance == "diagonal":
        off = s.covariances - np.einsum("kii->ki", s.covariances)[..., None] * np.eye(3)
        assert np.all(off == 0)


def test_colour_and_elevation_channel():
    """RGB under the bias plus an elevation channel (0 / 0.4 / 0.5 m per class on a ground
    tilted by 0.2 m across the image, 1 cm noise: the RGB-D recipe of the docs with its depths as
    heights), passed as given; it enters unbiased and standardised."""
    img, truth, _ = shapes_image(n=160, colour=True, seed=4)
    n = truth.shape[0]
    tilt = 0.2 * np.mgrid[0:n, 0:n][0] / n
    rng = np.random.default_rng(5)
    elev = np.array([0.0, 0.4, 0.5])[truth] + tilt + rng.normal(0, 0.01, truth.shape)
    cfg = rf.SegmentationConfig(depth_channel="given")
    s = rf.segment(img, elev, n_classes=3, config=cfg)
    assert s.channels == ("r", "g", "b", "given")
    assert dice_per_class(s.labels, truth, 3).min() >= 0.95
    assert np.all(np.diff(s.energy) <= 1e-6 * np.abs(s.energy[:-1]) + 1e-3)
    # The elevation channel's class means come back in metres (the tilt's mean is 0.1 m).
    assert np.allclose(np.sort(s.means[:, 3]), [0.1, 0.5, 0.6], atol=0.03)


def test_inverse_depth_channel():
    """Depth in metres becomes 1/z (a disparity-like channel, never raw depth)."""
    img, truth, _ = shapes_image(n=128, colour=True, seed=10)
    rng = np.random.default_rng(6)
    depth = np.array([2.0, 1.6, 1.4])[truth] + rng.normal(0, 0.005, truth.shape)
    s = rf.segment(img, depth, n_classes=3)
    assert s.channels == ("r", "g", "b", "inverse_depth")
    assert dice_per_class(s.labels, truth, 3).min() >= 0.95
    assert np.allclose(np.sort(s.means[:, 3]), 1 / np.array([2.0, 1.6, 1.4]), atol=0.01)


def test_starts_recorded_and_the_lowest_energy_chosen():
    """Under a strong bias the plain k-means start alone fails; the default tries several
    starts, records them and refines the one of lowest energy."""
    img, truth, _ = shapes_image(n=256, seed=2)
    multi = rf.segment(img, n_classes=3)
    one = rf.SegmentationConfig(init="kmeans", split_merge_rounds=0)
    plain = rf.segment(img, n_classes=3, config=one)
    assert rf.SegmentationConfig().init == "multi"
    assert dice_per_class(multi.labels, truth, 3).min() >= 0.95
    assert dice_per_class(plain.labels, truth, 3).min() < 0.9
    names = [r.name for r in multi.starts]
    assert names[:3] == ["homomorphic", "log_highpass", "kmeans"]  # grey: no chromaticity
    chosen = [r for r in multi.starts if r.chosen]
    assert len(chosen) == 1
    first = [r for r in multi.starts if not r.name.startswith("split-merge")]
    assert chosen[0].energy <= min(r.energy for r in first) + 1e-9
    assert [r.name for r in plain.starts] == ["kmeans"]


def test_box_regulariser_of_eq_12():
    img, truth, _ = shapes_image(n=128, seed=6)
    s = rf.segment(img, n_classes=3, config=rf.SegmentationConfig(regularizer="box"))
    assert dice_per_class(s.labels, truth, 3).min() >= 0.95


def test_deterministic_and_thread_count_independent():
    img, _, _ = shapes_image(n=128, seed=7)
    a = rf.segment(img, n_classes=3, num_threads=1)
    b = rf.segment(img, n_classes=3, num_threads=2)
    c = rf.segment(img, n_classes=3, num_threads=2)
    for x, y in ((a, b), (b, c)):
        assert np.array_equal(x.labels, y.labels)
        assert np.array_equal(x.memberships, y.memberships)
        assert np.array_equal(x.energy, y.energy)
        assert np.array_equal(x.bias_field, y.bias_field)


def test_outputs_are_consistent(grey_case):
    img, _, _, s = grey_case
    h, w = img.shape
    assert s.labels.shape == (h, w) and s.labels.dtype == np.int32
    assert s.memberships.shape == (h, w, 3) and s.memberships.dtype == np.float32
    assert np.allclose(s.memberships.sum(axis=2), 1.0, atol=1e-5)
    assert np.array_equal(s.labels, np.argmax(s.memberships, axis=2))
    # Labels are ordered by brightness of the bias-free class means.
    assert np.all(np.diff(s.means[:, 0]) > 0)
    assert math.isclose(float(s.weights.sum()), 1.0, rel_tol=1e-9)
    assert abs(float(s.bias_field.mean()) - 1.0) < 1e-3
    lab_img = s.label_image()
    con = s.contour_image(img)
    assert lab_img.shape == (h, w, 3) and con.dtype == np.uint8
    # Contours lie on label changes only.
    red = np.all(con == (255, 0, 0), axis=2)
    change = np.zeros_like(red)
    change[:, 1:] |= s.labels[:, 1:] != s.labels[:, :-1]
    change[1:, :] |= s.labels[1:, :] != s.labels[:-1, :]
    assert red.any() and np.array_equal(red, change)


def test_figures_written(grey_case, tmp_path):
    img, _, _, s = grey_case
    paths = s.save_figures(img, tmp_path)
    for name in ("label_map.png", "contours.png", "segmentation.png"):
        assert paths[name].stat().st_size > 1000
    assert not list(tmp_path.glob("*.tmp*"))


def test_window_operator_is_symmetric_with_unit_rows():
    """The downsampled window U G D must be symmetric (so the bias step is the exact
    minimiser) and preserve constants."""
    win = Window((48, 64), 8.0, 4)
    assert win.factor == 4
    rng = np.random.default_rng(0)
    u = rng.random((48, 64)).astype(np.float32)
    v = rng.random((48, 64)).astype(np.float32)
    lhs = float(np.sum(win(u).astype(np.float64) * v))
    rhs = float(np.sum(u * win(v).astype(np.float64)))
    assert abs(lhs - rhs) < 1e-4 * abs(lhs)
    assert np.allclose(win(np.ones((48, 64), np.float32)), 1.0, atol=1e-6)
    assert Window((50, 64), 8.0, 4).factor == 2  # lowered to a divisor


def test_mask_excludes_pixels():
    img, truth, _ = shapes_image(n=128, seed=8)
    mask = np.ones(truth.shape, dtype=bool)
    mask[:, :20] = False
    s = rf.segment(img, n_classes=3, mask=mask)
    assert np.all(s.labels[:, :20] == -1) and np.all(s.memberships[:, :20] == 0)
    assert np.all(s.labels[mask] >= 0)


# ------------------------------------------------------------------------------------------
# bad input


def test_bad_input_names_the_problem():
    img = np.random.default_rng(0).random((32, 40)).astype(np.float32)
    with pytest.raises(InvalidInputError, match="depth.*shape.*image"):
        rf.segment(img, np.ones((32, 41)), n_classes=2)
    with pytest.raises(InvalidTypeError, match="dtype int64"):
        rf.segment(img.astype(np.int64), n_classes=2)
    with pytest.raises(InvalidTypeError, match="dtype bool"):
        rf.segment(img > 0.5, n_classes=2)
    with pytest.raises(InvalidTypeError, match="numpy array"):
        rf.segment(img.tolist(), n_classes=2)
    with pytest.raises(InvalidInputError, match="alpha"):
        rf.segment(np.zeros((32, 40, 4), np.uint8), n_classes=2)
    with pytest.raises(InvalidInputError, match=r"\(H, W\) grey"):
        rf.segment(np.zeros((32, 40, 2), np.uint8), n_classes=2)
    bad = img.copy()
    bad[3, 4] = np.nan
    with pytest.raises(InvalidInputError, match=r"row 3, col 4"):
        rf.segment(bad, n_classes=2)
    with pytest.raises(InvalidInputError, match="inf"):
        rf.segment(img, np.full((32, 40), np.inf), n_classes=2)
    with pytest.raises(InvalidInputError, match="no valid pixel"):
        rf.segment(img, np.zeros((32, 40)), n_classes=2)
    with pytest.raises(InvalidInputError, match="mask"):
        rf.segment(img, n_classes=2, mask=np.ones((3, 3), bool))
    with pytest.raises(InvalidInputError, match="n_classes"):
        rf.segment(img, n_classes=0)
    with pytest.raises(InvalidTypeError, match="n_classes"):
        rf.segment(img, n_classes=2.5)
    with pytest.raises(InvalidInputError, match="elevation.*intrinsics"):
        rf.segment(img, np.ones((32, 40)), config=rf.SegmentationConfig(depth_channel="elevation"))
    with pytest.raises(InvalidInputError, match="num_threads"):
        rf.segment(img, n_classes=2, num_threads=0)


def test_core_kernels_reject_mismatched_planes():
    """The binding contract of the kernels behind segment: wrong shapes are InvalidInputError
    (a ValueError) naming the argument, never a panic; the planes layout is (C, N) / (K, N)."""
    from rangefuse import _core

    h, w, c, k = 8, 12, 2, 3
    n = h * w
    rng = np.random.default_rng(0)
    f = rng.random((c, n)).astype(np.float32)
    m = np.ones(n, np.uint8)
    frame = _core.SegmentFrame(f, m, w, None)
    terms = class_terms(
        Params(rng.random((k, c)), np.repeat(np.eye(c)[None] * 0.01, k, axis=0),
               np.full(k, 1 / k)), True)  # fmt: skip
    gb = np.ones(n, np.float32)
    v = np.full((k, n), 1 / k, np.float32)
    out = frame.sweep(gb, gb, v, np.zeros_like(v), terms, [True, False], 0.3, 1)
    assert out[0].shape == (k, n) and np.allclose(out[0].sum(axis=0), 1.0, atol=1e-5)
    # The statistics of the new memberships, recomputed from them, are the sweep's.
    assert np.array_equal(frame.stats(gb, gb, out[0], [True, False], True, 2), out[4])
    num, den = frame.bias_terms(v, terms, [True, False], 4, 1)
    assert num.shape == den.shape == (2, 3)
    with pytest.raises(InvalidInputError, match="memberships"):
        frame.sweep(gb, gb, v[:, :-1], np.zeros_like(v), terms, [True, False], 0.3)
    with pytest.raises(InvalidInputError, match="gb2"):
        frame.sweep(gb, gb[:-1], v, np.zeros_like(v), terms, [True, False], 0.3)
    with pytest.raises(InvalidInputError, match="biased"):
        frame.sweep(gb, gb, v, np.zeros_like(v), terms, [True], 0.3)
    with pytest.raises(InvalidInputError, match="factor"):
        frame.bias_terms(v, terms, [True, False], 5)
    with pytest.raises(InvalidInputError, match="mask"):
        _core.SegmentFrame(f, m, 7, None).bias_terms(v, terms, [True, False], 1)
    lab = _core.segment_nearest(f, m, np.array([[0.2, 0.2], [0.8, 0.8]]), 2)
    assert lab.dtype == np.int32 and set(np.unique(lab)) <= {0, 1}
    with pytest.raises(InvalidInputError, match="centres"):
        _core.segment_nearest(f, m, np.zeros((2, 3)))
    with pytest.raises(InvalidInputError, match="points"):
        _core.segment_nearest(f, m[:-1], np.zeros((2, 2)))


def test_more_classes_than_distinct_values():
    # (A black region, exact zeros, is degenerate for a multiplicative bias: levels 60 / 200.)
    img = np.full((40, 40), 60, np.uint8)
    img[:, 20:] = 200
    with pytest.raises(InvalidInputError, match=r"n_classes` = 3 .* only 2 distinct"):
        rf.segment(img, n_classes=3)
    s = rf.segment(img, n_classes=2)
    assert set(np.unique(s.labels)) == {0, 1}
    assert np.all(s.labels[:, :20] == 0) and np.all(s.labels[:, 20:] == 1)


def test_constant_image_gives_one_class():
    img = np.full((30, 30, 3), 77, np.uint8)
    with pytest.warns(seg_mod.SegmentationWarning, match="constant"):
        s = rf.segment(img, n_classes=4)
    assert np.all(s.labels == 0)
    assert np.all(s.memberships[..., 0] == 1) and np.all(s.memberships[..., 1:] == 0)
    assert s.weights.tolist() == [1.0, 0.0, 0.0, 0.0]
    assert np.allclose(s.means[0], 77 / 255)
    one = rf.segment(img, n_classes=1)  # one class asked: no warning
    assert np.all(one.labels == 0)


def test_nan_depth_is_no_reading():
    """NaN (like 0) in the depth means no reading: such pixels are excluded (label -1)."""
    img, truth, _ = shapes_image(n=96, colour=True, seed=9)
    depth = np.where(truth == 0, 2.0, 1.5) + np.random.default_rng(1).normal(0, 0.005, truth.shape)
    depth[10:20, 10:30] = np.nan
    depth[40, :] = 0
    s = rf.segment(img, depth, n_classes=3)
    assert np.all(s.labels[10:20, 10:30] == -1) and np.all(s.labels[40] == -1)
    assert np.all(s.labels[~np.isnan(depth) & (depth > 0)] >= 0)


def test_config_round_trip_and_dump(tmp_path):
    cfg = rf.SegmentationConfig(n_classes=5, lam=0.5)
    assert rf.SegmentationConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(InvalidInputError, match="unknown config key `lamda`"):
        rf.SegmentationConfig.from_dict({"lamda": 1.0})
    with pytest.raises(InvalidInputError, match="sigma_px"):
        rf.SegmentationConfig.from_dict({"sigma_px": -1.0})
    from rangefuse import config

    text = config.dump_toml(rf.SegmentationConfig())
    p = tmp_path / "seg.toml"
    p.write_text(text)
    assert rf.SegmentationConfig.load(p) == rf.SegmentationConfig()
    assert "segment" in config.registered()


# ------------------------------------------------------------------------------------------
# terrain scenes: into the pipeline


def _iou(a: np.ndarray, b: np.ndarray, where: np.ndarray) -> float:
    a, b = a & where, b & where
    return float((a & b).sum() / max((a | b).sum(), 1))


@functools.cache
def terrain(seed: int):
    """(scene, frame, fine regions from an RGB segmentation with 7 classes: six boxes and the
    sand, elevation mask)."""
    scene = sim.terrain_scene(seed)
    frame = sim.KinectV1().capture(scene, seed=seed)
    s = rf.segment(frame.rgb, n_classes=7)
    lab = seg_mod.labels_to_depth(s.labels, frame.depth)
    fine = seg_mod.fine_regions_from_segmentation(lab, frame.depth, frame.intrinsics)
    base = seg_mod.elevation_threshold_mask(frame.depth, frame.intrinsics)
    return scene, frame, fine, base


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_terrain_fine_regions_from_segmentation(seed):
    scene, frame, fine, base = terrain(seed)
    truth = frame.truth_elevation() > sim.FINE_THRESHOLD_M
    defined = np.isfinite(frame.truth_elevation())
    # At least as good as the elevation threshold alone (IoU with the true fine mask measured
    # 0.946 / 0.939, 0.965 / 0.954, 0.964 / 0.931 on seeds 0-2; with 5 or 6 classes seed 0 merged
    # a box into the sand: 0.694).
    assert _iou(fine.mask, truth, defined) >= _iou(base, truth, defined)
    assert _iou(fine.mask, truth, defined) > 0.9
    # Every fine object is found: most of its visible top lies in one region.
    for obj in scene.fine_objects():
        top = (frame.labels == obj.id) & truth
        assert top.any()
        assert np.mean(fine.mask[top]) > 0.9, obj.name
    # The scanner regions cover every fine object, and scanning only them sees the objects.
    regions = fine.laser_regions(frame.t_world_kinect)
    for obj in scene.fine_objects():
        x0, y0, x1, y1 = obj.bounding_box
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        assert any(r[0] <= cx <= r[2] and r[1] <= cy <= r[3] for r in regions), obj.name
    for r in fine.regions:
        assert r.median_elevation_m > sim.FINE_THRESHOLD_M
        assert len(r.bbox_kinect_m) == 6 and r.bbox_ground_m[0] <= r.bbox_ground_m[2]


def test_laser_scans_the_segmented_regions():
    scene, frame, fine, _ = terrain(0)
    scan = sim.LaserLineScanner().scan(scene, regions=fine.laser_regions(frame.t_world_kinect))
    seen = set(np.unique(scan.labels).tolist())
    assert {o.id for o in scene.fine_objects()} <= seen
    full = sim.LaserLineScanner().scan(scene)
    assert scan.points.shape[0] < 0.5 * full.points.shape[0]  # the point of the regions


def test_labels_to_depth_general_mapping():
    """A colour camera with other intrinsics, 2.5 cm beside the depth camera: the general
    mapping (back-project, move, project) agrees with projecting the truth."""
    k_d = rf.Intrinsics(500.0, 500.0, 63.5, 47.5, 128, 96)
    k_c = rf.Intrinsics(400.0, 410.0, 80.0, 60.0, 160, 120)
    t_cd = np.eye(4)
    t_cd[0, 3] = -0.025
    depth = np.full((96, 128), 1.2)
    depth[:, :10] = 0
    # Labels in the colour image: the column index band (40 px wide stripes).
    _, uu = np.mgrid[0:120, 0:160]
    lab_c = (uu // 40).astype(np.int32)
    out = seg_mod.labels_to_depth(
        lab_c, depth, depth_intrinsics=k_d, rgb_intrinsics=k_c, t_rgb_depth=t_cd
    )
    assert out.shape == (96, 128) and np.all(out[:, :10] == -1)
    u_d = np.arange(10, 128)
    x = (u_d - k_d.cx) / k_d.fx * 1.2 - 0.025
    u_c = np.rint(k_c.fx * x / 1.2 + k_c.cx).astype(int)
    assert np.array_equal(out[50, 10:], u_c // 40)
    # Registered: the identity.
    assert np.array_equal(seg_mod.labels_to_depth(lab_c), lab_c)
    with pytest.raises(InvalidInputError, match="together"):
        seg_mod.labels_to_depth(lab_c, depth, depth_intrinsics=k_d)
    with pytest.raises(InvalidInputError, match="shape"):
        seg_mod.labels_to_depth(lab_c, depth)


def test_fine_mask_feeds_fuse_mask_input():
    """The mask has the Kinect depth image's shape and bool dtype, as fuse(mask=...) reads."""
    _, frame, fine, _ = terrain(1)
    assert fine.mask.shape == frame.depth.shape and fine.mask.dtype == bool
    assert np.array_equal(fine.mask, fine.region_ids > 0)
    assert fine.region_ids.max() == len(fine.regions)


# ------------------------------------------------------------------------------------------
# a real frame (TUM RGB-D, CC BY 4.0; see tests/data/SOURCE.md)


@pytest.mark.skipif(not (DATA / "tum_rgbd_320x240_color.png").exists(), reason="no TUM frame")
def test_real_frame_is_stable_under_a_change_of_seed():
    import cv2
    from rangefuse import io

    rgb = cv2.imread(str(DATA / "tum_rgbd_320x240_color.png"))[..., ::-1].copy()
    depth = io.read_depth_image(DATA / "tum_rgbd_320x240_depth.png", scale=1 / 5000)
    runs = [rf.segment(rgb, depth, n_classes=5, config=rf.SegmentationConfig(seed=s))
            for s in (0, 1)]  # fmt: skip
    for r in runs:
        assert np.all(np.diff(r.energy) <= 1e-6 * np.abs(r.energy[:-1]) + 1e-3)
        assert np.array_equal(r.labels == -1, np.isnan(depth))
    assert agreement(runs[0].labels, runs[1].labels, 5) > 0.95
