"""How accurate the fused fine regions are: RMS distance to the true surface (``mesh_distance``)
of the fused points against the Kinect's own points there, on both scene generators.

Scenes:

- ``sim``: ``rangefuse.simulate.kinect_laser_pair(seed)`` (the scenes the fusion's rules were
  first chosen on), fused with the default settings, the transform estimated;
- ``family``: ``benches/terrain_family.py`` (an independent family: other scenes, other Kinect
  and laser models, any frame, spacing 0.5-5 mm, noise 1-2 mm), fused from the true transform
  as ICP's start (``align.initial = "given"``), so that the fusion's accuracy is measured apart
  from the global registration (``benches/robustness_fusion.py`` measures that).

Parts of each scene, both against the same region's Kinect points:

- ``laser cells``: the ground cells where the fused points are the laser's (where the fusion
  replaced the Kinect);
- ``fine``: every fused point of the fine regions (within the laser's footprint for the
  family), the Kinect's points kept in the laser's occlusion shadows included;
- ``surface``: the fused mesh (its triangles' centroids) in the laser cells, against the Kinect's
  own mesh there.

``--compare`` also fuses each scene with ``merge.laser_fit_neighbors = 0`` (the laser's voxel
means as they are, the pipeline before the surface fit) and prints both; ``--no-fit`` only that.

    python benches/accuracy_fine.py --sim 0 1 2 3 4 5 6 7 --family 0 1 2 3 4 5 6 7 --compare
    python benches/accuracy_fine.py --family $(seq 0 19)
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import rangefuse as rf
import terrain_family as tf
from rangefuse import simulate
from rangefuse.fusion import as_sensor_data
from rangefuse.geometry import apply_transform, mesh_distance, transform_error


def _rms_mm(mesh, p: np.ndarray) -> float:
    if len(p) < 50:
        return float("nan")
    d = np.asarray(mesh_distance(mesh, p).distances)
    return 1000.0 * float(np.sqrt(np.mean(d**2)))


def _centroids_in(res, cells: np.ndarray, keep) -> np.ndarray:
    v, t = np.asarray(res.mesh.vertices), np.asarray(res.mesh.triangles).astype(np.int64)
    c = v[t].mean(axis=1)
    sel = res.grid.lookup(cells, apply_transform(res.t_ground_kinect, c)[:, :2]) & keep(c)
    return c[sel]


def _kinect_mesh_centroids(res, kin: np.ndarray, cells: np.ndarray, keep) -> np.ndarray:
    mel = res.config.surface.max_edge_length_m
    m = rf.delaunay_2_5d(res.kinect_ground, max_edge_length=mel if mel > 0 else None)
    t = np.asarray(m.triangles).astype(np.int64)
    cg = np.asarray(m.vertices)[t].mean(axis=1)
    ck = apply_transform(np.linalg.inv(res.t_ground_kinect), cg)
    sel = res.grid.lookup(cells, cg[:, :2]) & keep(ck)
    return ck[sel]


def measure(res, kin: np.ndarray, mesh, keep) -> dict:
    """The parts' RMS distances (mm) of a fused result ``res``; ``kin`` the Kinect's points in
    metres, ``mesh`` the truth in the Kinect frame, ``keep(points)`` the footprint."""
    fine_pts = (res.region > 0) & keep(res.points)
    cells = res.laser_cells
    in_cells = res.grid.lookup(cells, res.points_ground[:, :2]) & keep(res.points)
    k_fine = (res.grid.lookup(res.labels, res.kinect_ground[:, :2]) > 0) & keep(kin)
    k_cells = res.grid.lookup(cells, res.kinect_ground[:, :2]) & keep(kin)
    out = {
        "cells_fused": _rms_mm(mesh, res.points[in_cells]),
        "cells_kinect": _rms_mm(mesh, kin[k_cells]),
        "fine_fused": _rms_mm(mesh, res.points[fine_pts]),
        "fine_kinect": _rms_mm(mesh, kin[k_fine]),
        "surface_fused": _rms_mm(mesh, _centroids_in(res, cells, keep)),
        "surface_kinect": _rms_mm(mesh, _kinect_mesh_centroids(res, kin, cells, keep)),
        "kinect_kept_in_fine": int(np.sum(fine_pts & (res.source == rf.fusion.KINECT))),
    }
    return out


def fuse_quiet(kinect, laser, cfg):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return rf.fuse(kinect, laser, cfg)


def sim_case(seed: int, extra: dict) -> dict:
    pair = simulate.kinect_laser_pair(seed)
    cfg = rf.FusionConfig().replace(
        **{"inputs.laser_units": pair.laser.units, "align.on_untrusted": "warn", **extra}
    )
    t0 = time.perf_counter()
    res = fuse_quiet(pair.kinect, pair.laser, cfg)
    dt = time.perf_counter() - t0
    tw = pair.kinect.t_world_kinect
    m = pair.scene.surface_mesh()
    mesh = (apply_transform(np.linalg.inv(tw), np.asarray(m.vertices)), np.asarray(m.triangles))
    kin = as_sensor_data(pair.kinect, "kinect", "m").points
    out = measure(res, kin, mesh, lambda p: np.ones(len(p), dtype=bool))
    deg, dist = transform_error(res.t_kinect_laser, pair.t_kinect_laser)
    out.update(rot_deg=deg, trans_mm=1000 * dist, trusted=bool(res.trust.trusted), time_s=dt)
    return out


def family_case(seed: int, extra: dict) -> dict:
    case = tf.make_case(seed)
    cfg = rf.FusionConfig().replace(
        **{
            "inputs.kinect_units": case.kinect_units,
            "inputs.laser_units": case.laser_units,
            "align.on_untrusted": "warn",
            "align.initial": "given",
            "align.init": case.t_kinect_laser.tolist(),
            **extra,
        }
    )
    t0 = time.perf_counter()
    res = fuse_quiet(case.kinect, case.laser, cfg)
    dt = time.perf_counter() - t0
    kin = as_sensor_data(case.kinect, "kinect", case.kinect_units).points
    x0, y0, x1, y1 = case.laser_box

    def keep(p: np.ndarray, margin: float = 0.01) -> np.ndarray:
        w = tf.apply(case.t_world_input, p)
        return (
            (w[:, 0] > x0 + margin) & (w[:, 0] < x1 - margin)
            & (w[:, 1] > y0 + margin) & (w[:, 1] < y1 - margin)
        )  # fmt: skip

    out = measure(res, kin, case.truth_mesh, keep)
    deg, dist = transform_error(res.t_kinect_laser, case.t_kinect_laser)
    p = case.params
    desc = f"{p['frame']}, {p['ground']}, {p['step_x_mm']:.1f} x {p['step_y_mm']:.1f} mm"
    out.update(rot_deg=deg, trans_mm=1000 * dist, trusted=bool(res.trust.trusted), time_s=dt,
               desc=desc)  # fmt: skip
    return out


PARTS = (("cells", "laser cells"), ("fine", "fine"), ("surface", "surface"))


def row(kind: str, seed: int, r: dict, label: str) -> str:
    cols = []
    for key, _ in PARTS:
        f, k = r[f"{key}_fused"], r[f"{key}_kinect"]
        cols.append(f"{f:.2f} / {k:.2f} = **{k / f:.1f}x**")
    return (
        f"| {kind} {seed} | {r.get('desc', '')} | {label} | " + " | ".join(cols)
        + f" | {r['kinect_kept_in_fine']} | {r['rot_deg']:.3f} / {r['trans_mm']:.2f} | "
        f"{r['time_s']:.1f} s |"
    )  # fmt: skip


def summary(rows: list, label: str) -> None:
    for kind in ("sim", "family"):
        sel = [r for (k, _, lab, r) in rows if k == kind and lab == label]
        if not sel:
            continue
        parts = []
        for key, name in PARTS:
            ratio = [r[f"{key}_kinect"] / r[f"{key}_fused"] for r in sel]
            med_f = statistics.median(r[f"{key}_fused"] for r in sel)
            med_k = statistics.median(r[f"{key}_kinect"] for r in sel)
            parts.append(
                f"{name}: fused {med_f:.2f} mm, Kinect {med_k:.2f} mm, ratio median "
                f"{statistics.median(ratio):.1f}x (min {min(ratio):.1f}x, "
                f"{sum(x >= 3 for x in ratio)} of {len(ratio)} at 3x or more)"
            )
        print(f"- {kind}, {label} ({len(sel)} scenes): " + "; ".join(parts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sim", type=int, nargs="*", default=[])
    ap.add_argument("--family", type=int, nargs="*", default=[])
    ap.add_argument("--compare", action="store_true", help="also without the surface fit")
    ap.add_argument("--no-fit", action="store_true", help="only without the surface fit")
    a = ap.parse_args()
    labels = {"fit": {}}
    if a.compare or a.no_fit:
        labels["no fit"] = {"merge.laser_fit_neighbors": 0}
    if a.no_fit:
        del labels["fit"]
    print(
        "| scene | case | merge | laser cells: fused / Kinect (mm) | fine: fused / Kinect | "
        "surface: fused / Kinect | Kinect points kept in fine | transform error (deg / mm) "
        "| time |"
    )
    print("|---|---|---|---|---|---|---:|---|---:|")
    rows = []
    for kind, seeds, fn in (("sim", a.sim, sim_case), ("family", a.family, family_case)):
        for s in seeds:
            for label, extra in labels.items():
                r = fn(s, extra)
                rows.append((kind, s, label, r))
                print(row(kind, s, r, label), flush=True)
    print()
    for label in labels:
        summary(rows, label)


if __name__ == "__main__":
    main()
