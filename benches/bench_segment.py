"""rangefuse.segment side by side with scikit-learn's GaussianMixture and KMeans and
scikit-image's chan_vese, on the same 640x480 RGB-D frame with ground truth.

The frame: four classes (ground, a large disc, a small disc with a rectangle, an ellipse) in
distinct colours under a strong smooth multiplicative lighting field (0.5-1.5, as in Li et al.
2008's experiments; the synthetic shapes of docs/segmentation_model.rst at 640x480 with a
fourth class), RGB noise 0.06, and an elevation channel (0 / 4 / 6 / 9 cm on a ground
tilted by 3 cm, 3 mm noise: the quantity the fine-region threshold is about). Dice per class
after matching labels (Hungarian). Each row is the median of --repeats runs taken in
alternation (A B C A B C ...).

chan_vese is two-phase and grey-only: its row is scored on the two-phase task (ground against
the rest), and rangefuse's labels merged the same way are shown beside it.

    python benches/bench_segment.py                 # the table (about a minute)
    python benches/bench_segment.py --repeats 3 --threads 2 --json out.json
    python benches/bench_segment.py --figures       # also the README pictures of real frames
                                                    # (the shared real frames; skipped if absent)
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C

SHARED = C.ROOT.parent / "shared" / "data"
FIGURES = C.ROOT / "docs" / "images" / "segmentation"


def frame(seed: int = 0, noise: float = 0.06) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb (480, 640, 3) float32, elevation (480, 640) float64 m, labels (480, 640) int)."""
    h, w = 480, 640
    rr, cc = np.mgrid[0:h, 0:w]
    y, x = rr / h, cc / w
    lab = np.zeros((h, w), dtype=np.int64)
    lab[(rr - 240) ** 2 + (cc - 250) ** 2 <= 170**2] = 1
    small = (rr - 190) ** 2 + (cc - 190) ** 2 <= 55**2
    rect = (rr >= 270) & (rr < 380) & (cc >= 260) & (cc < 350)
    lab[small | rect] = 2
    lab[((rr - 150) / 70.0) ** 2 + ((cc - 520) / 90.0) ** 2 <= 1] = 3
    bias = 1 + 0.5 * (0.7 * np.sin(np.pi * (x - 0.5)) + 0.3 * np.cos(2 * np.pi * y))
    colours = np.array([[0.25, 0.3, 0.2], [0.5, 0.35, 0.3], [0.6, 0.6, 0.45], [0.3, 0.45, 0.6]])
    rng = np.random.default_rng(seed)
    rgb = bias[..., None] * colours[lab] + rng.normal(0, noise, (h, w, 3))
    elev = np.array([0.0, 0.04, 0.06, 0.09])[lab] + 0.03 * x + rng.normal(0, 0.003, (h, w))
    return rgb.astype(np.float32), elev, lab


def dice(labels: np.ndarray, truth: np.ndarray, k: int) -> np.ndarray:
    from scipy.optimize import linear_sum_assignment

    inc = labels >= 0
    conf = np.zeros((max(k, labels.max() + 1), k))
    np.add.at(conf, (labels[inc], truth[inc]), 1)
    rows, cols = linear_sum_assignment(-conf)
    out = np.zeros(k)
    for r, c in zip(rows, cols):
        out[c] = 2 * conf[r, c] / (np.sum(labels == r) + np.sum(truth == c))
    return out


def features(rgb: np.ndarray, elev: np.ndarray | None) -> np.ndarray:
    x = rgb.reshape(-1, 3).astype(np.float64)
    if elev is not None:
        x = np.column_stack([x, elev.ravel()])
    return (x - x.mean(axis=0)) / x.std(axis=0)


def entries(rgb, elev, truth, threads: int) -> list[C.Entry]:
    import rangefuse as rf

    k = 4
    cfg = rf.SegmentationConfig(depth_channel="given", num_threads=threads)
    out: list[C.Entry] = []

    def rangefuse_rgbd():
        s = rf.segment(rgb, elev, n_classes=k, config=cfg)
        d = dice(s.labels, truth, k)
        return {"dice": d, "iterations": s.iterations, "converged": s.converged,
                "labels": s.labels, "stages": dict(s.timings_s)}  # fmt: skip

    def rangefuse_rgb():
        s = rf.segment(rgb, n_classes=k, config=cfg)
        return {"dice": dice(s.labels, truth, k), "iterations": s.iterations,
                "converged": s.converged, "labels": s.labels}  # fmt: skip

    out.append(C.Entry("rangefuse.segment RGB-D (elevation channel)", rangefuse_rgbd))
    out.append(C.Entry("rangefuse.segment RGB only", rangefuse_rgb))
    sk, why = C.optional_import("sklearn.mixture")
    if sk is None:
        out.append(C.Entry("sklearn GaussianMixture (full, RGB-D)", None, why))
    else:

        def gmm():
            g = sk.GaussianMixture(k, covariance_type="full", random_state=0, max_iter=200)
            lab = g.fit_predict(features(rgb, elev)).reshape(truth.shape)
            return {"dice": dice(lab, truth, k), "iterations": g.n_iter_,
                    "converged": bool(g.converged_)}  # fmt: skip

        out.append(C.Entry("sklearn GaussianMixture (full, RGB-D)", gmm))
    skc, why = C.optional_import("sklearn.cluster")
    if skc is None:
        out.append(C.Entry("sklearn KMeans (RGB-D)", None, why))
    else:

        def km():
            m = skc.KMeans(k, n_init=3, random_state=0)
            lab = m.fit_predict(features(rgb, elev)).reshape(truth.shape)
            return {"dice": dice(lab, truth, k), "iterations": int(m.n_iter_), "converged": True}

        out.append(C.Entry("sklearn KMeans (RGB-D)", km))
    sks, why = C.optional_import("skimage.segmentation")
    if sks is None:
        out.append(C.Entry("skimage chan_vese (grey, 2 phases)", None, why))
    else:

        def cv():
            grey = rgb.mean(axis=2).astype(np.float64)
            grey = (grey - grey.min()) / (grey.max() - grey.min())
            seg = sks.chan_vese(grey, mu=0.25, max_num_iter=200)
            lab = seg.astype(np.int64)
            return {"dice2": dice(lab, (truth > 0).astype(np.int64), 2), "iterations": 200,
                    "converged": True}  # fmt: skip

        out.append(C.Entry("skimage chan_vese (grey, 2 phases)", cv))
    return out


def fmt(s: float) -> str:
    return "—" if not np.isfinite(s) else (f"{s:.2f} s" if s >= 1 else f"{s * 1e3:.0f} ms")


def table(es: list[C.Entry], truth: np.ndarray) -> str:
    lines = [
        (
            "| method | median time | iterations | Dice per class (ground, disc, small+rect, "
            "ellipse) | min Dice | two-phase Dice (ground / rest) |"
        ),
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for e in es:
        if e.run is None or e.failure:
            lines.append(f"| {e.library} | skipped: {e.skip_reason or e.failure} | | | | |")
            continue
        o = e.outcome
        if "dice" in o:
            d = o["dice"]
            two = ""
            if "labels" in o:
                lab = o["labels"]
                # Merge: the label that best matches the ground is phase 0.
                g = np.bincount(lab[truth == 0], minlength=4).argmax()
                d2 = dice((lab != g).astype(np.int64), (truth > 0).astype(np.int64), 2)
                two = f"{d2.min():.4f}"
            lines.append(
                f"| {e.library} | {fmt(e.median_s)} | {o['iterations']} | "
                f"{', '.join(f'{x:.4f}' for x in d)} | **{d.min():.4f}** | {two} |"
            )
        else:
            d2 = o["dice2"]
            lines.append(
                f"| {e.library} | {fmt(e.median_s)} | {o['iterations']} | (two-phase only) | "
                f"| {d2.min():.4f} |"
            )
    return "\n".join(lines)


def real_frames(repeats: int, write: bool) -> list[str]:
    """Segment the shared real RGB-D frames with two seeds; optionally write the pictures."""
    import cv2
    import rangefuse as rf
    from rangefuse import io

    base = SHARED / "open3d-rgbd-tum-nyu-sun"
    if not base.exists():
        return [f"(real frames skipped: {base} not found)"]
    sys.path.insert(0, str(C.ROOT / "tests"))
    from test_segmentation import agreement

    frames = {}
    frames["TUM"] = (cv2.imread(str(base / "TUM_color.png"))[..., ::-1].copy(),
                     io.read_depth_image(base / "TUM_depth.png", scale=1 / 5000))  # fmt: skip
    data = (base / "NYU_depth.pgm").read_bytes()
    raw = np.frombuffer(data[data.index(b"65535") + 6 :], dtype="<u2")[: 640 * 480]
    raw = raw.reshape(480, 640).astype(np.float64)
    frames["NYU"] = (cv2.imread(str(base / "NYU_color.ppm"))[..., ::-1].copy(),
                     np.where(raw < 2047, 351.3 / (1092.5 - raw), np.nan))  # fmt: skip
    v = cv2.imread(str(base / "SUN_depth.png"), cv2.IMREAD_UNCHANGED).astype(np.uint32)
    sun = (((v >> 3) | (v << 13)) & 0xFFFF).astype(np.float64) / 1000.0
    frames["SUN"] = (cv2.imread(str(base / "SUN_color.jpg"))[..., ::-1].copy(),
                     np.where(sun > 0, sun, np.nan))  # fmt: skip
    pcl = SHARED / "pcl-organized-rgbd-clouds" / "milk_cartoon_all_small_clorox.pcd"
    if pcl.exists():
        cloud = io.read_points(pcl)
        packed = cloud.fields.get("rgba", cloud.fields.get("rgb"))
        if packed is not None and cloud.grid_shape is not None:
            h, w = cloud.grid_shape
            # PCL packs colour as 0x00RRGGBB in a 32-bit field.
            p = np.asarray(packed).view(np.uint32).astype(np.uint32)
            cols = np.stack([(p >> 16) & 255, (p >> 8) & 255, p & 255], axis=1).astype(np.uint8)
            rgbp = np.zeros((h * w, 3), np.uint8)
            zp = np.full(h * w, np.nan)
            rgbp[cloud.pixel_index] = cols
            zp[cloud.pixel_index] = cloud.points[:, 2]
            frames["PCL milk"] = (rgbp.reshape(h, w, 3), zp.reshape(h, w))
    lines = [
        (
            "| frame | classes | channels | iterations (seed 0 / 1) | time (seed 0) | agreement "
            "seed 0 vs 1 |"
        ),
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, (rgb, depth) in frames.items():
        for use_depth in (False, True):
            runs = []
            for seed in (0, 1):
                cfg = rf.SegmentationConfig(seed=seed)
                t0 = time.perf_counter()
                s = rf.segment(rgb, depth if use_depth else None, n_classes=5, config=cfg)
                runs.append((s, time.perf_counter() - t0))
            a = agreement(runs[0][0].labels, runs[1][0].labels, 5)
            chans = ", ".join(runs[0][0].channels)
            lines.append(f"| {name} | 5 | {chans} | {runs[0][0].iterations} / "
                         f"{runs[1][0].iterations} | {fmt(runs[0][1])} | {a:.4f} |")  # fmt: skip
            if write:
                FIGURES.mkdir(parents=True, exist_ok=True)
                tag = name.lower().replace(" ", "_") + ("_rgbd" if use_depth else "_rgb")
                paths = runs[0][0].save_figures(rgb, FIGURES / "tmp")
                paths["segmentation.png"].replace(FIGURES / f"{tag}.png")
    tmp = FIGURES / "tmp"
    if tmp.exists():
        for p in tmp.iterdir():
            p.unlink()
        tmp.rmdir()
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--figures", action="store_true", help="write docs/images/segmentation/")
    ap.add_argument("--no-real", action="store_true", help="skip the real frames")
    args = ap.parse_args(argv)
    rgb, elev, truth = frame()
    print(C.machine_line(args.threads))
    print(f"frame: 640x480 RGB + elevation, 4 classes, bias 0.5-1.5, noise 0.06; repeats "
          f"{args.repeats} (median)\n")  # fmt: skip
    es = entries(rgb, elev, truth, args.threads)
    C.run_alternated(es, args.repeats)
    print(table(es, truth))
    rf_entry = es[0]
    if rf_entry.stages:
        st = {k: float(np.median([s[k] for s in rf_entry.stages])) for k in rf_entry.stages[0]}
        print("\nrangefuse RGB-D stages (median): "
              + ", ".join(f"{k} {fmt(v)}" for k, v in st.items()))  # fmt: skip
    real = [] if args.no_real else real_frames(args.repeats, args.figures)
    if real:
        print("\nreal frames (no ground truth; stability under a change of seed):\n")
        print("\n".join(real))
    if args.json:
        doc: dict[str, Any] = {
            "machine": C.machine_line(args.threads),
            "rows": [
                {"library": e.library, "times_s": e.times_s, "failure": e.failure,
                 **{k: v for k, v in e.outcome.items() if k != "labels"}}
                for e in es
            ],
        }  # fmt: skip
        from rangefuse.report import write_json

        write_json(args.json, doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
