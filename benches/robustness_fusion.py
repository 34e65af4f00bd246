"""The fusion on data it was not tuned to: cases from ``terrain_family`` (an independent scene
family, see its docstring), through ``rangefuse.fuse`` and through Open3D's global pipeline
(FPFH + RANSAC, then point-to-plane ICP), side by side on the same inputs.

Per case: the recovered ``t_kinect_laser`` against the truth (rotation error in degrees,
translation error in mm). It reports

- the share within 0.05 deg / 0.5 mm (the fusion's accuracy target);
- the share *trusted but wrong*: the fusion vouched for (trusted) a transform off by more than
  the target; and, of those, the gross ones (over 0.5 deg or 5 mm: a wrong basin);
- the median time per case;
- the fine regions' accuracy: RMS distance to the true surface (``mesh_distance``) of the fused
  points and of the Kinect's alone, over the laser's rectangle, where the fusion was trusted.

    python benches/robustness_fusion.py                 # the 120 fixed cases (seeds 0-119)
    python benches/robustness_fusion.py --quick         # 10 of them
    python benches/robustness_fusion.py --seeds 3 7 --no-open3d -v
    python benches/robustness_fusion.py --json out.jsonl   # one line per case

Run it with ``nice`` on a shared machine: about 10 s per case with Open3D.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
import traceback
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import rangefuse as rf
import terrain_family as tf

ROT_DEG, TRANS_MM = 0.05, 0.5
GROSS_DEG, GROSS_MM = 0.5, 5.0
N_CASES = 120
QUICK = (0, 4, 8, 13, 17, 22, 26, 31, 35, 40)


def transform_error(t_est: np.ndarray, t_true: np.ndarray) -> tuple:
    d = np.linalg.inv(t_true) @ np.asarray(t_est, dtype=float)
    c = np.clip((np.trace(d[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(c))), 1000.0 * float(np.linalg.norm(d[:3, 3]))


def kinect_points_m(case: tf.Case) -> np.ndarray:
    from rangefuse.fusion import as_sensor_data

    return as_sensor_data(case.kinect, "kinect", case.kinect_units).points


def laser_points_m(case: tf.Case) -> np.ndarray:
    from rangefuse.fusion import as_sensor_data

    return as_sensor_data(case.laser, "laser", case.laser_units).points


def in_box(case: tf.Case, p: np.ndarray, margin: float = 0.01) -> np.ndarray:
    w = tf.apply(case.t_world_input, p)
    x0, y0, x1, y1 = case.laser_box
    return (
        (w[:, 0] > x0 + margin) & (w[:, 0] < x1 - margin)
        & (w[:, 1] > y0 + margin) & (w[:, 1] < y1 - margin)
    )  # fmt: skip


def surface_rms(case: tf.Case, p: np.ndarray) -> float:
    from rangefuse.geometry import mesh_distance

    sel = p[in_box(case, p)]
    if len(sel) < 50:
        return float("nan")
    d = np.asarray(mesh_distance(case.truth_mesh, sel).distances)
    return float(np.sqrt(np.mean(d**2)))


def run_ours(case: tf.Case, extra: dict) -> dict:
    cfg = rf.FusionConfig().replace(
        **{
            "inputs.kinect_units": case.kinect_units,
            "inputs.laser_units": case.laser_units,
            "align.on_untrusted": "warn",
            **extra,
        }
    )
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = rf.fuse(case.kinect, case.laser, cfg)
    except Exception as e:  # a clear refusal is a (safe) failure
        return dict(ok=False, trusted=False, error=f"{type(e).__name__}: {e}"[:300],
                    time_s=time.perf_counter() - t0)  # fmt: skip
    dt = time.perf_counter() - t0
    rot, tr = transform_error(res.t_kinect_laser, case.t_kinect_laser)
    out = dict(ok=True, trusted=bool(res.trust.trusted), rot_deg=rot, trans_mm=tr, time_s=dt,
               reasons=res.trust.reasons)  # fmt: skip
    if res.trust.trusted:
        fine = res.region > 0
        kin = kinect_points_m(case)
        kin_fine = res.grid.lookup(res.labels, res.kinect_ground[:, :2]) > 0
        out["fused_rms_mm"] = 1000 * surface_rms(case, res.points[fine])
        out["kinect_rms_mm"] = 1000 * surface_rms(case, kin[kin_fine])
    return out


def run_open3d(case: tf.Case) -> dict:
    """FPFH + RANSAC (Open3D's registration_ransac_based_on_feature_matching), then
    point-to-plane ICP; the clouds in metres, laser onto Kinect."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    t0 = time.perf_counter()

    def prep(p: np.ndarray, voxel: float):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        pc = pc.voxel_down_sample(voxel)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel, max_nn=30))
        return pc

    voxel = 0.01
    src_p, tgt_p = laser_points_m(case), kinect_points_m(case)
    src, tgt = prep(src_p, voxel), prep(tgt_p, voxel)
    feat = [
        reg.compute_fpfh_feature(c, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel,
                                                                          max_nn=100))
        for c in (src, tgt)
    ]  # fmt: skip
    ransac = reg.registration_ransac_based_on_feature_matching(
        src, tgt, feat[0], feat[1], True, 1.5 * voxel,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
         reg.CorrespondenceCheckerBasedOnDistance(1.5 * voxel)],
        reg.RANSACConvergenceCriteria(100000, 0.999),
    )  # fmt: skip
    fine_s, fine_t = prep(src_p, 0.003), prep(tgt_p, 0.003)
    icp = reg.registration_icp(
        fine_s,
        fine_t,
        0.01,
        ransac.transformation,
        reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(max_iteration=60),
    )
    dt = time.perf_counter() - t0
    rot, tr = transform_error(icp.transformation, case.t_kinect_laser)
    return dict(rot_deg=rot, trans_mm=tr, time_s=dt, fitness=float(icp.fitness))


def within(r: dict) -> bool:
    return (
        bool(r.get("ok", True))
        and "rot_deg" in r
        and (r["rot_deg"] <= ROT_DEG and r["trans_mm"] <= TRANS_MM)
    )


def gross(r: dict) -> bool:
    return "rot_deg" in r and (r["rot_deg"] > GROSS_DEG or r["trans_mm"] > GROSS_MM)


def summarise(rows: list, label: str) -> None:
    def share(sel: list, f) -> str:
        return f"{sum(f(r) for r in sel)}/{len(sel)}" if sel else "-"

    groups = {
        "all": rows,
        "spacing <= 2 mm": [r for r in rows if max(r["p"]["step_x_mm"], r["p"]["step_y_mm"]) <= 2],
        "spacing > 2 mm": [r for r in rows if max(r["p"]["step_x_mm"], r["p"]["step_y_mm"]) > 2],
    }
    for key, vals in (
        ("frame", ("depth", "camera", "world")),
        ("ground", ("flat", "sloped", "rippled")),
    ):
        for v in vals:
            groups[f"{key} {v}"] = [r for r in rows if r["p"][key] == v]
    groups["coverage < 30 %"] = [r for r in rows if r["p"]["coverage"] < 0.3]
    groups["coverage >= 30 %"] = [r for r in rows if r["p"]["coverage"] >= 0.3]
    groups["tilt >= 10 deg"] = [r for r in rows if r["p"]["tilt_deg"] >= 10]
    groups["units mm (Kinect)"] = [r for r in rows if r["p"]["kinect_units"] == "mm"]
    has_o3d = any("o3d" in r for r in rows)
    print(f"\n{label}: {len(rows)} cases")
    head = "| cases | rangefuse within target | trusted | trusted but off target | gross+trusted"
    head += " | Open3D within target |" if has_o3d else " |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for name, sel in groups.items():
        line = (
            f"| {name} ({len(sel)}) | {share(sel, lambda r: within(r['ours']))} "
            f"| {share(sel, lambda r: r['ours']['trusted'])} "
            f"| {share(sel, lambda r: r['ours']['trusted'] and not within(r['ours']))} "
            f"| {share(sel, lambda r: r['ours']['trusted'] and gross(r['ours']))} |"
        )
        if has_o3d:
            line += f" {share(sel, lambda r: 'o3d' in r and within(r['o3d']))} |"
        print(line)
    t = [r["ours"]["time_s"] for r in rows]
    print(f"\nrangefuse time per case: median {statistics.median(t):.2f} s, max {max(t):.2f} s")
    if has_o3d:
        t3 = [r["o3d"]["time_s"] for r in rows if "o3d" in r]
        print(f"Open3D time per case: median {statistics.median(t3):.2f} s")
    acc = [r["ours"] for r in rows if r["ours"].get("fused_rms_mm") == r["ours"].get("fused_rms_mm")
           and "fused_rms_mm" in r["ours"] and within(r["ours"])]  # fmt: skip
    if acc:
        ratio = [a["kinect_rms_mm"] / a["fused_rms_mm"] for a in acc if a["fused_rms_mm"] > 0]
        print(
            f"fine regions, trusted and within target ({len(acc)}): fused RMS to the truth "
            f"median {statistics.median(a['fused_rms_mm'] for a in acc):.2f} mm, Kinect alone "
            f"{statistics.median(a['kinect_rms_mm'] for a in acc):.2f} mm; Kinect/fused ratio "
            f"median {statistics.median(ratio):.1f}x, min {min(ratio):.1f}x"
        )
    errs: dict = {}
    for r in rows:
        e = r["ours"].get("error") or ("; ".join(r["ours"].get("reasons", [])) or None)
        if e and not r["ours"]["trusted"]:
            k = e.split(":")[0][:60]
            errs[k] = errs.get(k, 0) + 1
    if errs:
        print("untrusted / refused, by first words:", json.dumps(errs, indent=1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="*", default=None)
    ap.add_argument("--quick", action="store_true", help="10 fixed cases")
    ap.add_argument("--no-open3d", action="store_true")
    ap.add_argument("--json", type=Path, default=None, help="write one JSON line per case")
    ap.add_argument("--label", default="rangefuse")
    ap.add_argument("--set", nargs="*", default=[], help="config overrides key=value (JSON)")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    seeds = a.seeds if a.seeds else (list(QUICK) if a.quick else list(range(N_CASES)))
    extra = {}
    for kv in a.set:
        k, v = kv.split("=", 1)
        extra[k] = json.loads(v)
    rows = []
    out = a.json.open("w") if a.json else None
    for s in seeds:
        t0 = time.perf_counter()
        case = tf.make_case(s)
        gen = time.perf_counter() - t0
        try:
            ours = run_ours(case, extra)
        except Exception:
            traceback.print_exc()
            ours = dict(ok=False, trusted=False, error="crash", time_s=0.0)
        row = dict(seed=s, p=case.params, ours=ours, gen_s=gen)
        if not a.no_open3d:
            try:
                row["o3d"] = run_open3d(case)
            except Exception as e:
                row["o3d"] = dict(error=str(e)[:200], time_s=0.0)
        rows.append(row)
        if out:
            out.write(json.dumps(row, default=float) + "\n")
            out.flush()
        if a.verbose:
            o = row["ours"]
            o3 = row.get("o3d", {})
            print(
                f"seed {s:3d} {case.params['frame']:6s} {case.params['ground']:7s} "
                f"cov {case.params['coverage']:.2f} step {case.params['step_x_mm']:.1f}x"
                f"{case.params['step_y_mm']:.1f} tilt {case.params['tilt_deg']:4.1f} | ours "
                f"{o.get('rot_deg', float('nan')):.3f} deg {o.get('trans_mm', float('nan')):.2f} "
                f"mm trusted={o['trusted']} {o['time_s']:.1f}s {o.get('error', '')[:80]}"
                f"{'; '.join(o.get('reasons', []))[:80]} | o3d "
                f"{o3.get('rot_deg', float('nan')):.3f} deg "
                f"{o3.get('trans_mm', float('nan')):.2f} mm",
                flush=True,
            )
    if out:
        out.close()
    summarise(rows, a.label)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
