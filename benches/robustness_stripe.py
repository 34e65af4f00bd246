"""How the laser-stripe detector holds up on frames it was not developed on.

Every frame comes from ``_stripe_scenes`` (a generator written for this benchmark; see its
docstring for the camera, the relief, the noise and the Cramer-Rao bound). The cases are fixed
here, by seed, before any setting of the detector was looked at against them:

- ``core``: speckle contrast 5, 10, 20, 30 % x line width (FWHM) 1, 2, 3, 5 px, two frames each,
  with the width changing across the image (x0.7-1.5), peak brightness 70-500 grey levels
  (500: saturated), ambient light 5-50 with a 0-60 gradient, speckle grain 0.5-1 px;
- ``specular``: two highlights per frame, one saturated 40 x 100 px away from the line, one
  anywhere (it may cover the line);
- ``second_line``: a reflection of the line 12-120 px away over 30-60 % of the columns, at
  0.15-1.0 of its brightness; ``blobs``: ambient blobs (sigma 10-40 px, 40-150 grey levels);
- ``occlusion``: two objects in front of the line (30-150 columns each);
- ``bayer``: RGGB raw frames of a red laser (the detector demosaics with OpenCV);
- ``mild_blur``: motion blur of 5 or 7 px along the rows (accepted, and measured);
- ``strong_blur`` (16-30 px) and ``interlaced`` (fields 3.5-4.5 mm of stage apart, as the stripe
  crosses the box's wall):
  must be rejected.

A column is *right* when its reported row is within 1 px of the true one (of the range of rows
the stripe covers in the column), *wrong* when it is farther or reported with no stripe there,
*lost* when a stripe is there and nothing is reported; a column the line crosses only in part
(it ends there) may be reported (and must then be right) or not. The baselines see the same
frames: a plain centre of gravity (column median subtracted, +-7 rows around the maximum, above
15 % of it) and the plain maximum, both reporting columns whose maximum is at least 20 grey
levels.

Run: ``python benches/robustness_stripe.py [--quick] [--groups G ...] [--json out.json]``, or
``--from-json a.json b.json`` to print the tables of saved runs, ``--calibration-only`` for the
laser plane and the end-to-end scan.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _stripe_scenes as S  # noqa: E402

from rangefuse.capture.laser import FrameRejected, detect_stripe  # noqa: E402


def cases(quick: bool = False) -> list:
    out = []
    rng = np.random.default_rng(20261221)
    seed = 1000
    reps = 1 if quick else 2
    peaks = [70.0, 130.0, 200.0, 500.0]
    for sp in (0.05, 0.10, 0.20, 0.30):
        for w in (1.0, 2.0, 3.0, 5.0):
            for r in range(reps):
                seed += 1
                out.append(S.Case(
                    seed, "core", speckle=sp, grain_px=rng.uniform(0.5, 1.0), width_left=w,
                    width_right=float(np.clip(w * rng.uniform(0.7, 1.5), 1.0, 5.0)),
                    peak=peaks[(seed + r) % 4], ambient=rng.uniform(5, 50),
                    gradient=rng.uniform(0, 60), stage_m=rng.uniform(-0.16, -0.04),
                ))  # fmt: skip
    n = 3 if quick else 8

    def base(group):
        nonlocal seed
        seed += 1
        w = rng.uniform(1.2, 4.0)
        return S.Case(seed, group, speckle=0.10, grain_px=rng.uniform(0.5, 1.0), width_left=w,
                      width_right=float(np.clip(w * rng.uniform(0.7, 1.5), 1.0, 5.0)),
                      peak=rng.uniform(90, 300), ambient=rng.uniform(5, 40),
                      gradient=rng.uniform(0, 50), stage_m=rng.uniform(-0.16, -0.04))  # fmt: skip

    for _ in range(n):
        c = base("specular")
        side = rng.choice([-1, 1])
        c.speculars = [(rng.uniform(100, 1180), 350 + side * rng.uniform(60, 250), 100, 40, 400.0),
                       (rng.uniform(100, 1180), rng.uniform(100, 620), rng.uniform(40, 150),
                        rng.uniform(20, 60), rng.uniform(150, 400))]  # fmt: skip
        out.append(c)
    for ratio in np.linspace(0.15, 1.0, n):
        c = base("second_line")
        a = rng.uniform(0, 600)
        c.second = (a, a + rng.uniform(0.3, 0.6) * 1280, rng.choice([-1, 1]) * rng.uniform(12, 120),
                    float(ratio))  # fmt: skip
        out.append(c)
    for _ in range(max(2, n - 2)):
        c = base("blobs")
        c.blobs = [(rng.uniform(0, 1280), rng.uniform(200, 500), rng.uniform(10, 40),
                    rng.uniform(40, 150)) for _ in range(3)]  # fmt: skip
        out.append(c)
    for _ in range(max(2, n - 2)):
        c = base("occlusion")
        a = int(rng.uniform(50, 500))
        b = int(rng.uniform(700, 1100))
        c.occluders = [(a, a + int(rng.uniform(30, 150))), (b, b + int(rng.uniform(30, 150)))]
        out.append(c)
    for _ in range(max(2, n - 2)):
        c = base("bayer")
        c.bayer = True
        out.append(c)
    for _ in range(max(2, n // 2)):
        c = base("mild_blur")
        c.blur_px = 2 * int(rng.integers(2, 4)) + 1  # odd: a box centred on its pixel
        out.append(c)
    for _ in range(max(2, n - 2)):
        c = base("strong_blur")
        c.blur_px = int(rng.integers(16, 31))
        out.append(c)
    for _ in range(max(2, n - 2)):
        c = base("interlaced")
        # Between the two fields the stripe crosses the box's wall (by 20 px over ~180 columns).
        c.stage_m = rng.uniform(-0.1305, -0.1285)
        c.interlace_shift_m = rng.uniform(0.0035, 0.0045)
        out.append(c)
    return out


def baseline_cog(img: np.ndarray, win: int = 7, rel: float = 0.15, min_peak: float = 20.0):
    g = img.astype(np.float64)
    g = g - np.median(g, axis=0, keepdims=True)
    h, w = g.shape
    pk = np.argmax(g, axis=0)
    cols = np.arange(w)
    rows = pk[None, :] + np.arange(-win, win + 1)[:, None]
    ok = (rows >= 0) & (rows < h)
    vals = np.where(ok, g[np.clip(rows, 0, h - 1), cols], 0.0)
    top = g[pk, cols]
    wt = np.maximum(vals - rel * top, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = (wt * rows).sum(0) / wt.sum(0)
    return np.where(top >= min_peak, c, np.nan)


def baseline_max(img: np.ndarray, min_peak: float = 20.0):
    g = img.astype(np.float64)
    g = g - np.median(g, axis=0, keepdims=True)
    pk = np.argmax(g, axis=0)
    return np.where(g[pk, np.arange(g.shape[1])] >= min_peak, pk.astype(float), np.nan)


def score(centres: np.ndarray, f: S.Frame) -> dict:
    known = np.isfinite(f.v_lo)  # the line is in the column, at least in part
    truth = known & ~f.partial
    rep = np.isfinite(centres)
    err = np.where(centres < f.v_lo, f.v_lo - centres,
                   np.where(centres > f.v_hi, centres - f.v_hi, 0.0))  # fmt: skip
    e = np.abs(err[known & rep])
    signed = (centres - f.v_mid)[truth & rep & (np.abs(f.v_hi - f.v_lo) < 0.5)]
    return {
        "truth": int(truth.sum()), "reported": int(rep.sum()),
        "lost": int((truth & ~rep).sum()),
        "wrong": int((e > 1.0).sum() + (rep & ~known).sum()),
        "err": e[e <= 1.0].tolist(), "signed": signed[np.abs(signed) <= 1.0].tolist(),
        "crb": f.crb_px[truth & rep & np.isfinite(f.crb_px)].tolist(),
    }  # fmt: skip


def run(quick: bool, groups: list | None = None) -> list:
    rows = []
    for c in cases(quick):
        if groups and c.group not in groups:
            continue
        t0 = time.perf_counter()
        f = S.render(c)
        t_render = time.perf_counter() - t0
        t0 = time.perf_counter()
        try:
            det = detect_stripe(f.image, bayer="RGGB" if c.bayer else None)
            rejected = None
            mine = score(det.centres, f)
            mine["counts"] = det.counts
        except FrameRejected as exc:
            rejected = exc.reason
            mine = None
        t_det = time.perf_counter() - t0
        gray = f.image if not c.bayer else _bayer_red(f.image)
        rows.append({
            "seed": c.seed, "group": c.group, "speckle": c.speckle, "width": c.width_left,
            "peak": c.peak, "rejected": rejected, "rangefuse": mine,
            "cog": score(baseline_cog(gray), f), "max": score(baseline_max(gray), f),
            "t_render_s": t_render, "t_detect_s": t_det,
        })  # fmt: skip
        r = rows[-1]
        m = r["rangefuse"]
        print(f"{c.group:12s} seed {c.seed} sp {c.speckle:.2f} w {c.width_left:.1f} "
              f"pk {c.peak:5.0f}: " + (f"REJECTED {rejected}" if m is None else
              f"lost {m['lost']:4d} wrong {m['wrong']:3d} med "
              f"{np.median(m['err']) if m['err'] else np.nan:.3f} | cog wrong "
              f"{r['cog']['wrong']:4d} max wrong {r['max']['wrong']:4d} {m['counts']}") +
              f" ({t_det:.1f} s)", flush=True)  # fmt: skip
    return rows


def _bayer_red(raw: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(raw, cv2.COLOR_BayerRGGB2BGR_EA)[..., 2]


def summarise(rows: list) -> str:
    out = []

    def agg(sel, key):
        rs = [r[key] for r in sel if r[key] is not None]
        truth = sum(r["truth"] for r in rs)
        err = np.concatenate([np.asarray(r["err"]) for r in rs]) if rs else np.zeros(0)
        sg = np.concatenate([np.asarray(r["signed"]) for r in rs]) if rs else np.zeros(0)
        crb = np.concatenate([np.asarray(r["crb"]) for r in rs]) if rs else np.zeros(0)
        lost = sum(r["lost"] for r in rs)
        wrong = sum(r["wrong"] for r in rs)
        rms = float(np.sqrt(np.mean(sg**2))) if sg.size else np.nan
        crb_rms = float(np.sqrt(np.mean(crb**2))) if crb.size else np.nan
        med = np.median(err) if err.size else np.nan
        p95 = np.percentile(err, 95) if err.size else np.nan
        return (f"{med:6.3f} {p95:6.3f} "
                f"{100 * lost / max(truth, 1):6.2f} {100 * wrong / max(truth, 1):6.3f} "
                f"{rms:6.3f} {crb_rms:6.3f} {rms / crb_rms:5.2f}")  # fmt: skip

    hdr = "median    p95  lost%  wrong%    RMS   CRB  RMS/CRB"
    out.append("| rows | detector | " + " | ".join(hdr.split()) + " |")
    out.append("|---" * (2 + len(hdr.split())) + "|")
    groups = [("core, speckle %d %%" % round(100 * sp), [r for r in rows if r["group"] == "core"
              and r["speckle"] == sp]) for sp in (0.05, 0.10, 0.20, 0.30)]  # fmt: skip
    for g in ("specular", "second_line", "blobs", "occlusion", "bayer", "mild_blur"):
        groups.append((g, [r for r in rows if r["group"] == g]))
    for name, sel in groups:
        if not sel:
            continue
        for key in ("rangefuse", "cog", "max"):
            out.append(
                f"| {name} ({len(sel)}) | {key} | " + " | ".join(agg(sel, key).split()) + " |"
            )
    for g in ("strong_blur", "interlaced"):
        sel = [r for r in rows if r["group"] == g]
        if sel:
            rej = sum(
                r["rejected"] == g.split("_")[-1].replace("blur", "motion_blur")
                or (g == "strong_blur" and r["rejected"] == "motion_blur")
                for r in sel
            )
            out.append(f"\n{g}: {rej} of {len(sel)} frames rejected")
    acc = [r for r in rows if r["group"] not in ("strong_blur", "interlaced")]
    false_rej = sum(r["rejected"] is not None for r in acc)
    wrong = sum(r["rangefuse"]["wrong"] for r in acc if r["rangefuse"])
    out.append(f"\nframes that should pass: {len(acc)}, rejected: {false_rej}; wrong columns in "
               f"all of them: {wrong}")  # fmt: skip
    t = np.median([r["t_detect_s"] for r in rows])
    out.append(f"median detection time per 1280 x 720 frame: {t:.2f} s")
    return "\n".join(out)


def calibration(seeds: list, n_views: int = 6) -> str:
    """The laser plane from board views rendered by the benchmark's generator, then a scan of
    its relief triangulated through the calibrated plane, against the truth."""
    from rangefuse.camera import Intrinsics
    from rangefuse.capture.laser import LaserPlane, calibrate_laser_plane, triangulate

    rig = S.Rig()
    k = Intrinsics(S.FX, S.FY, S.CX, S.CY, S.W, S.H)
    n_true, d_true = rig.plane
    true = LaserPlane(n_true, d_true)
    lines = ["| seed | views used | angle error (deg) | d error (mm) | fit RMS (mm) |",
             "|---|---|---|---|---|"]  # fmt: skip
    planes = []
    for seed in seeds:
        rng = np.random.default_rng([seed, 0xCA1])
        views = [S.render_board_view(rig, S.board_pose(rng, i), seed * 10 + i)
                 for i in range(n_views)]  # fmt: skip
        cal = calibrate_laser_plane(views, k, pattern_size=S.PATTERN, square_size_m=S.SQUARE_M)
        planes.append(cal.plane)
        ang, dd = cal.plane.angle_deg(true), abs(cal.plane.d - true.d) * 1e3
        lines.append(
            f"| {seed} | {len(cal.views_used)} | {ang:.4f} | {dd:.3f} | {cal.rms_m * 1e3:.3f} |"
        )
        print(lines[-1], flush=True)
    # End to end: a scan of the relief (10 % speckle, 2.5 px line) through each plane.
    errs = {"true plane": [], "calibrated": []}
    per_profile = {"true plane": [], "calibrated": []}
    for j, s in enumerate(np.linspace(-0.16, -0.04, 13)):
        f = S.render(S.Case(5000 + j, "scan", speckle=0.10, width_left=2.5, width_right=2.5,
                            peak=170.0, ambient=20.0, gradient=20.0, stage_m=float(s)))  # fmt: skip
        det = detect_stripe(f.image)
        ok = np.isfinite(det.centres) & np.isfinite(f.v_mid) & (np.abs(f.v_hi - f.v_lo) < 1.0)
        u = np.flatnonzero(ok).astype(float)
        for name, pl in (("true plane", true), ("calibrated", planes[0])):
            x, keep = triangulate(u, det.centres[ok], k, pl)
            e = np.linalg.norm(x - f.points[ok][keep], axis=1)
            errs[name].append(e)
            per_profile[name].append(float(np.sqrt(np.mean(e**2))))
    lines.append("")
    lines.append("| plane | points | RMS (mm) | p99 (mm) | max (mm) | worst profile RMS (mm) |")
    lines.append("|---|---|---|---|---|---|")
    for name, es in errs.items():
        e = np.concatenate(es) * 1e3
        lines.append(f"| {name} | {e.size} | {np.sqrt(np.mean(e**2)):.3f} | "
                     f"{np.percentile(e, 99):.3f} | {e.max():.3f} | "
                     f"{max(per_profile[name]) * 1e3:.3f} |")  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json")
    ap.add_argument("--from-json", nargs="+", help="re-print saved runs (several are joined)")
    ap.add_argument("--groups", nargs="+", help="only these case groups")
    ap.add_argument("--calibration-only", action="store_true")
    a = ap.parse_args()
    if not a.calibration_only:
        if a.from_json:
            rows = [r for f in a.from_json for r in json.loads(Path(f).read_text())]
        else:
            rows = run(a.quick, a.groups)
        if a.json:
            Path(a.json).write_text(json.dumps(rows))
        print(summarise(rows))
    if not a.from_json and not a.groups:
        print(calibration([1, 2, 3] if a.quick else [1, 2, 3, 4, 5]))


if __name__ == "__main__":
    main()
