"""How often rangefuse.segment gets every class right, on images made for this benchmark alone.

The cases come from the generator below, written for this benchmark and for nothing else (not
``rangefuse.simulate``'s scenes, nor the recipes and seeds the segmentation's defaults were
chosen on). Each image is drawn, from its own seed, with the variations a user brings:

* 2-6 classes; grey, colour, or colour plus a registered depth map (metres);
* a smooth multiplicative lighting field ``b = 1 + A s(x, y)`` with ``s`` in [-1, 1] and
  amplitude ``A`` in 0-60 % (``b`` from ``1 - A`` to ``1 + A``), of one of three shapes: a
  linear ramp in a random direction, a radial fall-off (vignetting / a spot light) about a
  random centre, or a tanh ramp (a soft shadow edge, 8-30 % of the image wide);
* Gaussian noise of standard deviation 0.01-0.08 (of the [0, 1] range);
* shapes (ellipses, rectangles, rotated rectangles, triangles) of each class on a background
  class, one of them shrunk to 5 % of the image in about half of the cases; every class covers
  at least 4 % of the image;
* class colours (grey levels) drawn at least 0.15 (0.1) apart under unit lighting, some of
  them differing only in brightness (the same chromaticity), under 0.95 at the brightest
  light; in half of the cases quantised to uint8; 320 x 240 or 640 x 480 pixels.

The cases are fixed: image ``i`` is drawn from seed ``(20261221, i)``; 120 of them have
``A <= 45 %`` and noise ``<= 0.05`` (the "in range" set the success rate is stated for), 60
more go beyond it (``A`` to 60 % or noise to 0.08). A case succeeds when every class has
Dice >= 0.95 after the labels are matched to the truth (Hungarian assignment on the confusion
matrix, ``scipy.optimize.linear_sum_assignment``). Beside rangefuse, on the same images:
scikit-learn's ``GaussianMixture`` (full covariance) and ``KMeans`` on the per-pixel features
(colour, and the depth channel, each standardised).

A separate timing block runs 640 x 480 colour images of 4 classes (A = 45 %, linear; noise
0.03) with the three methods in alternation, and reports medians.

    python benches/robustness_segment.py               # the whole table (about 10 minutes)
    python benches/robustness_segment.py --quick       # 24 small cases, no peers' sweep
    python benches/robustness_segment.py --only rangefuse --json out.json
    python benches/robustness_segment.py --show 17     # one case's parameters and Dice
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C

SEED = 20261221
N_IN_RANGE = 120
N_BEYOND = 60


# --------------------------------------------------------------------------------------------
# the generator


@dataclass(frozen=True)
class Case:
    """One generated image's recipe (what a table row needs to be rebuilt)."""

    index: int
    height: int
    width: int
    n_classes: int
    modality: str  # grey, colour, colour+depth
    bias_shape: str  # linear, radial, tanh
    bias_amplitude: float  # A: b in [1 - A, 1 + A]
    noise: float
    small_class: bool
    uint8: bool

    @property
    def in_range(self) -> bool:
        return self.bias_amplitude <= 0.45 + 1e-12 and self.noise <= 0.05 + 1e-12


def draw_case(index: int, quick: bool = False) -> Case:
    """The recipe of case ``index`` (a pure function of the index)."""
    rng = np.random.default_rng([SEED, index, 1])
    beyond = index >= N_IN_RANGE
    if beyond and rng.random() < 0.5:
        amp, noise = rng.uniform(0.45, 0.60), rng.uniform(0.01, 0.08)
    elif beyond:
        amp, noise = rng.uniform(0.0, 0.60), rng.uniform(0.05, 0.08)
    else:
        amp, noise = rng.uniform(0.0, 0.45), rng.uniform(0.01, 0.05)
    big = (not quick) and rng.random() < 1 / 3
    return Case(
        index=index,
        height=480 if big else 240,
        width=640 if big else 320,
        n_classes=int(rng.integers(2, 7)),
        modality=("grey", "colour", "colour+depth")[int(rng.integers(3))],
        bias_shape=("linear", "radial", "tanh")[int(rng.integers(3))],
        bias_amplitude=float(amp),
        noise=float(noise),
        small_class=bool(rng.random() < 0.5),
        uint8=bool(rng.random() < 0.5),
    )


def _shape_mask(rng: np.random.Generator, h: int, w: int, area: float) -> np.ndarray:
    """A random shape of about ``area`` pixels, anywhere in the image (cut by its border)."""
    rr, cc = np.mgrid[0:h, 0:w].astype(np.float64)
    kind = int(rng.integers(4))
    cy, cx = rng.uniform(0.15, 0.85) * h, rng.uniform(0.15, 0.85) * w
    aspect = rng.uniform(0.5, 2.0)
    theta = rng.uniform(0, np.pi)
    u = (cc - cx) * np.cos(theta) + (rr - cy) * np.sin(theta)
    v = -(cc - cx) * np.sin(theta) + (rr - cy) * np.cos(theta)
    if kind == 0:  # ellipse: pi a b = area
        a = np.sqrt(area * aspect / np.pi)
        return (u / a) ** 2 + (v * aspect / a) ** 2 <= 1.0
    if kind == 1:  # axis-aligned rectangle
        a = np.sqrt(area * aspect)
        return (np.abs(cc - cx) <= a / 2) & (np.abs(rr - cy) <= a / aspect / 2)
    if kind == 2:  # rotated rectangle
        a = np.sqrt(area * aspect)
        return (np.abs(u) <= a / 2) & (np.abs(v) <= a / aspect / 2)
    # triangle of the given area: circumradius R, area = 3 sqrt(3) / 4 R^2
    r = np.sqrt(4 * area / (3 * np.sqrt(3)))
    inside = np.ones((h, w), dtype=bool)
    for j in range(3):
        ang = theta + 2 * np.pi * j / 3 + np.pi  # the normal of edge j
        inside &= u * np.cos(ang) + v * np.sin(ang) <= r / 2
    return inside


def _labels(rng: np.random.Generator, case: Case) -> np.ndarray:
    """The truth: class 0 the background, each other class 1-2 shapes; one class at 5 % of the
    image when ``case.small_class``; every class at least 4 % (else redrawn)."""
    h, w, k = case.height, case.width, case.n_classes
    n = h * w
    for _ in range(200):
        lab = np.zeros((h, w), dtype=np.int32)
        small = int(rng.integers(1, k)) if (case.small_class and k > 1) else -1
        for cls in range(1, k):
            if cls == small:
                continue
            share = rng.uniform(0.06, min(0.30, 0.8 / max(k - 1, 1)))
            parts = int(rng.integers(1, 3))
            for _p in range(parts):
                lab[_shape_mask(rng, h, w, share * n / parts)] = cls
        if small > 0:  # painted last, so that it keeps its 5 %
            lab[_shape_mask(rng, h, w, 0.05 * n)] = small
        share = np.bincount(lab.ravel(), minlength=k) / n
        if share.min() >= 0.04 and (small < 0 or 0.04 <= share[small] <= 0.06):
            return lab
    raise RuntimeError(f"case {case.index}: no label map with every class >= 4 % in 200 draws")


def _colours(rng: np.random.Generator, k: int, grey: bool, hi: float) -> np.ndarray:
    """k class colours (k, 3) or grey levels (k, 1) in [0.04, hi], pairwise at least 0.15
    (grey: 0.1) apart: at least 2-3 noise deviations under unit lighting, more where it is
    brighter, less where it is darker."""
    for _ in range(20000):
        if grey:
            x = rng.uniform(0.04, hi, (k, 1))
            gap = 0.1
        else:
            x = rng.uniform(0.04, hi, (k, 3))
            # Now and then a class shares another's chromaticity at another brightness.
            if k > 2 and rng.random() < 0.3:
                i, j = rng.choice(k, 2, replace=False)
                x[j] = x[i] * rng.uniform(1.6, 2.4) if x[i].max() < hi / 2 else x[i] / 2.0
            gap = 0.15
        d = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=2))
        d[np.arange(k), np.arange(k)] = np.inf
        if d.min() >= gap and x.max() <= hi:
            return x
    slack = hi - 0.04 - (k - 1) * gap
    if grey and slack >= 0:
        # Many levels in a narrow range: the gaps laid out, the slack spread at random.
        levels = 0.04 + gap * np.arange(k) + np.sort(rng.uniform(0.0, slack, k))
        return rng.permutation(levels)[:, None]
    raise RuntimeError(f"no {k} colours {gap} apart under {hi:.2f}")


def _bias(rng: np.random.Generator, case: Case) -> np.ndarray:
    """``1 + A s`` with ``s`` in [-1, 1] of the case's shape, (H, W)."""
    h, w = case.height, case.width
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    x /= w
    y /= w  # one length unit: the image width
    if case.bias_shape == "radial":
        cx, cy = rng.uniform(0.0, 1.0), rng.uniform(0.0, h / w)
        r2 = (x - cx) ** 2 + (y - cy) ** 2
        s = -r2
    else:
        ang = rng.uniform(0, 2 * np.pi)
        p = x * np.cos(ang) + y * np.sin(ang)
        if case.bias_shape == "tanh":
            p0 = rng.uniform(np.quantile(p, 0.3), np.quantile(p, 0.7))
            s = np.tanh((p - p0) / rng.uniform(0.08, 0.30))
        else:
            s = p
    s = 2 * (s - s.min()) / max(float(s.max() - s.min()), 1e-12) - 1
    return 1.0 + case.bias_amplitude * s


def generate(case: Case) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """(image (H, W) or (H, W, 3), float32 or uint8; depth (H, W) float32 metres or None;
    truth labels (H, W) int32)."""
    rng = np.random.default_rng([SEED, case.index, 2])
    lab = _labels(rng, case)
    k = case.n_classes
    grey = case.modality == "grey"
    # Exposed not to saturate: the brightest class under the brightest light stays under 0.95.
    col = _colours(rng, k, grey, 0.95 / (1.0 + case.bias_amplitude))
    b = _bias(rng, case)
    img = b[..., None] * col[lab]
    img += rng.normal(0.0, case.noise, img.shape)
    img = np.clip(img, 0.0, 1.0)
    if case.uint8:
        out: np.ndarray = np.rint(img * 255).astype(np.uint8)
    else:
        out = img.astype(np.float32)
    if grey:
        out = out[..., 0]
    depth = None
    if case.modality == "colour+depth":
        # A tilted floor 1.2-2.5 m away; each class stands 0-40 cm off it (some at 0: a painted
        # patch), 1/z noise of a structured-light camera (0.3 mm at 1 m, quadratic in range).
        h, w = lab.shape
        rr, cc = np.mgrid[0:h, 0:w].astype(np.float64)
        z0 = rng.uniform(1.2, 2.5)
        floor = z0 + rng.uniform(-0.3, 0.3) * (rr / h - 0.5) + rng.uniform(-0.2, 0.2) * (cc / w)
        lift = np.where(rng.random(k) < 0.25, 0.0, rng.uniform(0.03, 0.4, k))
        lift[0] = 0.0
        z = floor - lift[lab]
        z += rng.normal(0, 1, z.shape) * 0.0015 * z**2
        # A few holes without a reading (0), as a Kinect leaves.
        holes = rng.random(z.shape) < 0.01
        depth = np.where(holes, 0.0, z).astype(np.float32)
    return out, depth, lab


# --------------------------------------------------------------------------------------------
# scoring and the methods


def dice(labels: np.ndarray, truth: np.ndarray, k: int) -> np.ndarray:
    """Per-class Dice after the Hungarian matching of the labels to the truth, (k,) float."""
    from scipy.optimize import linear_sum_assignment

    lab = np.where(labels >= 0, labels, -1)
    m = max(k, int(lab.max()) + 1)
    inc = lab >= 0
    conf = np.zeros((m, k))
    np.add.at(conf, (lab[inc], truth[inc]), 1)
    rows, cols = linear_sum_assignment(-conf)
    sizes_l = np.bincount(lab[inc], minlength=m)
    sizes_t = np.bincount(truth.ravel(), minlength=k)
    out = np.zeros(k)
    for r, c in zip(rows, cols):
        out[c] = 2 * conf[r, c] / (sizes_l[r] + sizes_t[c])
    return out


def _features(img: np.ndarray, depth: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Standardised per-pixel features for the scikit-learn peers, and the included pixels."""
    x = img.reshape(img.shape[0] * img.shape[1], -1).astype(np.float64)
    if img.dtype == np.uint8:
        x /= 255.0
    ok = np.ones(x.shape[0], dtype=bool)
    if depth is not None:
        d = depth.ravel().astype(np.float64)
        ok = d > 0
        x = np.column_stack([x, np.where(ok, 1.0 / np.where(ok, d, 1.0), 0.0)])
    sd = x[ok].std(axis=0)
    return (x - x[ok].mean(axis=0)) / np.where(sd > 0, sd, 1.0), ok


def method_rangefuse(threads: int, settings: dict[str, Any]) -> Callable[..., np.ndarray]:
    import rangefuse as rf

    cfg = rf.SegmentationConfig().replace(**settings)

    def run(img: np.ndarray, depth: np.ndarray | None, k: int) -> np.ndarray:
        return rf.segment(img, depth, n_classes=k, config=cfg, num_threads=threads).labels

    return run


def _peer(make: Callable[[int], Any]) -> Callable[..., np.ndarray]:
    def run(img: np.ndarray, depth: np.ndarray | None, k: int) -> np.ndarray:
        x, ok = _features(img, depth)
        lab = np.full(x.shape[0], -1, dtype=np.int64)
        lab[ok] = make(k).fit_predict(x[ok])
        return lab.reshape(img.shape[:2])

    return run


def methods(only: list[str] | None, threads: int,
            settings: dict[str, Any]) -> dict[str, Callable[..., np.ndarray]]:  # fmt: skip
    out: dict[str, Callable[..., np.ndarray]] = {"rangefuse": method_rangefuse(threads, settings)}
    skm, _why = C.optional_import("sklearn.mixture")
    if skm is not None:
        out["sklearn GaussianMixture"] = _peer(
            lambda k: skm.GaussianMixture(k, covariance_type="full", random_state=0, max_iter=200)
        )
    skc, _why = C.optional_import("sklearn.cluster")
    if skc is not None:
        out["sklearn KMeans"] = _peer(lambda k: skc.KMeans(k, n_init=3, random_state=0))
    if only:
        out = {n: f for n, f in out.items() if any(o.lower() in n.lower() for o in only)}
    return out


# --------------------------------------------------------------------------------------------
# the sweep and the tables


def sweep(cases: list[Case], meths: dict[str, Callable[..., np.ndarray]],
          progress: bool = True) -> list[dict[str, Any]]:  # fmt: skip
    rows = []
    for case in cases:
        img, depth, truth = generate(case)
        row: dict[str, Any] = {"case": asdict(case), "results": {}}
        for name, run in meths.items():
            t0 = time.perf_counter()
            try:
                lab = run(img, depth, case.n_classes)
                d = dice(lab, truth, case.n_classes)
                err = ""
            except Exception as exc:  # noqa: BLE001 - a failure is a result
                d = np.zeros(case.n_classes)
                err = f"{type(exc).__name__}: {exc}"[:160]
            row["results"][name] = {"dice": d.tolist(), "min_dice": float(d.min()),
                                    "time_s": time.perf_counter() - t0, "error": err}  # fmt: skip
        rows.append(row)
        if progress:
            r = row["results"]
            print(f"  case {case.index:3d} {case.width}x{case.height} K={case.n_classes} "
                  f"{case.modality:12s} {case.bias_shape:6s} A={case.bias_amplitude:.2f} "
                  f"noise={case.noise:.3f}{' small' if case.small_class else ''}: "
                  + ", ".join(f"{n.split()[-1]} {v['min_dice']:.3f}" for n, v in r.items()),
                  file=sys.stderr, flush=True)  # fmt: skip
    return rows


def _share(rows: list[dict[str, Any]], name: str) -> str:
    ok = [r["results"][name]["min_dice"] >= 0.95 for r in rows if name in r["results"]]
    if not ok:
        return "—"
    return f"{100 * np.mean(ok):.1f} % ({sum(ok)}/{len(ok)})"


def success_table(rows: list[dict[str, Any]], names: list[str]) -> str:
    groups: list[tuple[str, Callable[[dict[str, Any]], bool]]] = [
        ("**in range: A <= 45 %, noise <= 0.05**", lambda c: Case(**c).in_range),
        ("beyond: A or noise above the range", lambda c: not Case(**c).in_range),
        ("all", lambda c: True),
    ]
    for m in ("grey", "colour", "colour+depth"):
        groups.append((f"in range, {m}", lambda c, m=m: Case(**c).in_range and c["modality"] == m))
    for s in ("linear", "radial", "tanh"):
        groups.append((f"in range, {s} bias",
                       lambda c, s=s: Case(**c).in_range and c["bias_shape"] == s))  # fmt: skip
    groups.append(("in range, A 30-45 %",
                   lambda c: Case(**c).in_range and c["bias_amplitude"] > 0.30))  # fmt: skip
    groups.append(("in range, with a 5 % class",
                   lambda c: Case(**c).in_range and c["small_class"]))  # fmt: skip
    for k in range(2, 7):
        groups.append((f"in range, K = {k}",
                       lambda c, k=k: Case(**c).in_range and c["n_classes"] == k))  # fmt: skip
    head = "| cases | n | " + " | ".join(f"{n}: all classes Dice >= 0.95" for n in names) + " |"
    lines = [head, "| --- | --- |" + " --- |" * len(names)]
    for title, pick in groups:
        sel = [r for r in rows if pick(r["case"])]
        if not sel:
            continue
        lines.append(f"| {title} | {len(sel)} | "
                     + " | ".join(_share(sel, n) for n in names) + " |")  # fmt: skip
    # Medians of the min Dice and the time, per size.
    lines.append("")
    lines.append(
        "| method | median min Dice (in range) | median time 320x240 | median time 640x480 |"
    )
    lines.append("| --- | --- | --- | --- |")
    for n in names:
        md = [r["results"][n]["min_dice"] for r in rows if Case(**r["case"]).in_range]
        t_small = [r["results"][n]["time_s"] for r in rows if r["case"]["width"] == 320]
        t_big = [r["results"][n]["time_s"] for r in rows if r["case"]["width"] == 640]
        lines.append(f"| {n} | {statistics.median(md):.4f} | {_ms(t_small)} | {_ms(t_big)} |")
    return "\n".join(lines)


def _ms(ts: list[float]) -> str:
    return f"{statistics.median(ts) * 1e3:.0f} ms" if ts else "—"


def failures(rows: list[dict[str, Any]], name: str) -> str:
    out = []
    for r in rows:
        res = r["results"].get(name)
        if res is None or res["min_dice"] >= 0.95:
            continue
        c = Case(**r["case"])
        out.append(f"  case {c.index}: {c.width}x{c.height} K={c.n_classes} {c.modality} "
                   f"{c.bias_shape} A={c.bias_amplitude:.2f} noise={c.noise:.3f}"
                   f"{' small' if c.small_class else ''}{' uint8' if c.uint8 else ''}: Dice "
                   + ", ".join(f"{x:.3f}" for x in res["dice"])
                   + (f" ({res['error']})" if res["error"] else ""))  # fmt: skip
    return "\n".join(out) if out else "  (none)"


def timing_block(meths: dict[str, Callable[..., np.ndarray]], images: int,
                 repeats: int) -> str:  # fmt: skip
    """640x480 colour, 4 classes, A = 45 % linear, noise 0.03: medians over images x repeats."""
    times: dict[str, list[float]] = {n: [] for n in meths}
    mins: dict[str, list[float]] = {n: [] for n in meths}
    for j in range(images):
        case = Case(index=1000 + j, height=480, width=640, n_classes=4, modality="colour",
                    bias_shape="linear", bias_amplitude=0.45, noise=0.03, small_class=False,
                    uint8=True)  # fmt: skip
        img, depth, truth = generate(case)
        for rep in range(repeats):
            for n, run in meths.items():
                t0 = time.perf_counter()
                lab = run(img, depth, 4)
                times[n].append(time.perf_counter() - t0)
                if rep == 0:
                    mins[n].append(float(dice(lab, truth, 4).min()))
    lines = ["| method | median time | min | max | runs | images with all Dice >= 0.95 |",
             "| --- | --- | --- | --- | --- | --- |"]  # fmt: skip
    ref = statistics.median(times["rangefuse"]) if "rangefuse" in times else None
    for n in meths:
        t = times[n]
        ratio = (
            f" ({statistics.median(t) / ref:.1f}x rangefuse)" if ref and n != "rangefuse" else ""
        )
        ok = sum(m >= 0.95 for m in mins[n])
        lines.append(f"| {n} | {_ms(t)}{ratio} | {min(t) * 1e3:.0f} ms | {max(t) * 1e3:.0f} ms | "
                     f"{len(t)} | {ok}/{len(mins[n])} |")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="24 cases at 320x240, rangefuse only")
    ap.add_argument("--only", nargs="+", help="methods whose name contains one of these")
    ap.add_argument("--cases", type=int, nargs=2, metavar=("FIRST", "STOP"),
                    help="a range of case indices (default: all 180)")  # fmt: skip
    ap.add_argument("--show", type=int, help="print one case's recipe and results, then stop")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--timing-images", type=int, default=5)
    ap.add_argument("--timing-repeats", type=int, default=3)
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument(
        "--set", nargs="+", default=[], metavar="KEY=VALUE",
        help="rangefuse settings (a TOML value each), e.g. split_merge_rounds=0",
    )  # fmt: skip
    args = ap.parse_args(argv)
    only = args.only if args.only else (["rangefuse"] if args.quick else None)
    import tomllib

    settings = tomllib.loads("\n".join(args.set))
    meths = methods(only, args.threads, settings)
    names = list(meths)
    if args.show is not None:
        case = draw_case(args.show, quick=args.quick)
        print(case)
        rows = sweep([case], meths)
        print(rows[0]["results"])
        return 0
    if args.quick:
        idx = list(range(0, N_IN_RANGE, N_IN_RANGE // 18))[:18] + list(range(N_IN_RANGE, 180, 10))
    elif args.cases:
        idx = list(range(*args.cases))
    else:
        idx = list(range(N_IN_RANGE + N_BEYOND))
    cases = [draw_case(i, quick=args.quick) for i in idx]
    print(C.machine_line(args.threads))
    print(f"load average at start: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"cases: {len(cases)} ({sum(c.in_range for c in cases)} in range), seed {SEED}"
          f"{', quick (320x240 only)' if args.quick else ''}"
          f"{'; rangefuse settings ' + str(settings) if settings else ''}\n")  # fmt: skip
    rows = sweep(cases, meths)
    if rows:
        print(success_table(rows, names))
        for n in names:
            print(f"\n{n}: cases with a class under Dice 0.95\n{failures(rows, n)}")
    timing = ""
    if not args.no_timing and not args.quick:
        timing = timing_block(meths, args.timing_images, args.timing_repeats)
        print(
            "\n640x480 colour, 4 classes, A = 45 % linear, noise 0.03, uint8 "
            f"({args.timing_images} images x {args.timing_repeats} runs, alternated):\n"
        )
        print(timing)
    print(f"\nload average at end: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if args.json:
        from rangefuse.report import write_json

        write_json(args.json, {"machine": C.machine_line(args.threads), "rows": rows,
                               "timing": timing})  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
