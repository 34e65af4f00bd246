"""rangefuse's core kernels side by side with Open3D, small_gicp, scipy, scikit-learn and numpy.

One run, the same inputs, the same iteration caps, thresholds and thread counts for every
library. Each row is the median of ``--repeats`` runs taken in alternation (A B C A B C ...),
with its error against ground truth, so that a fast wrong answer shows as wrong.

    python benches/bench_core.py                 # full: terrain 100k and 1M, bunny; 2 threads
    python benches/bench_core.py --quick         # terrain 20k and the bunny
    python benches/bench_core.py --threads 1 --json out.json

See benches/README.md for the measured table and how to read it.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C

# ---- the shared settings every library gets -------------------------------------------------
MAX_ITERATIONS = 50
NORMAL_NEIGHBORS = 20
# Tight termination, so every library runs to its own optimum (or to MAX_ITERATIONS) rather
# than stopping where its default happens to (small_gicp's
# defaults of 0.1 deg / 1 mm leave degrees of error on smooth terrain).
#   small_gicp: stop when the update is below EPS_ROTATION_RAD and EPS_TRANSLATION_M;
#   Open3D:     stop when fitness and inlier RMSE change by less than EPS_RELATIVE;
#   rangefuse:  whichever of these its signature offers (see rangefuse_icp_kwargs).
EPS_ROTATION_RAD = 1e-6
EPS_TRANSLATION_M = 1e-6
EPS_RELATIVE = 1e-9
VOXEL_SIZE_M = 0.02
KNN_K = 10

# An answer this far from the truth did not converge to the right pose.
WRONG_ROTATION_DEG = 0.5
WRONG_TRANSLATION_M = 0.005


def fmt_time(s: float) -> str:
    if not math.isfinite(s):
        return "—"
    if s >= 10:
        return f"{s:.1f} s"
    if s >= 1:
        return f"{s:.2f} s"
    return f"{s * 1e3:.3g} ms"


def fmt_ratio(peer_s: float, rf_s: float) -> str:
    if not (math.isfinite(peer_s) and math.isfinite(rf_s)) or rf_s <= 0:
        return "—"
    return f"{peer_s / rf_s:.2f}x"


# =============================================================================================
# ICP
# =============================================================================================


def rangefuse_icp_kwargs(rf: Any, method: str, pair: C.RegistrationPair, threads: int) -> dict:
    """The keyword arguments of rangefuse.icp that carry the shared settings."""
    params = inspect.signature(rf.icp).parameters
    kw: dict[str, Any] = {
        "method": method,
        "max_correspondence_distance": pair.max_correspondence_distance,
        "max_iterations": MAX_ITERATIONS,
        "num_threads": threads,
    }
    tolerances = {
        "relative_rmse": EPS_RELATIVE,
        "relative_rmse_tolerance": EPS_RELATIVE,
        "rmse_tolerance": EPS_RELATIVE,
        "relative_fitness": EPS_RELATIVE,
        "relative_rotation": EPS_ROTATION_RAD,
        "relative_translation": EPS_TRANSLATION_M,
        "rotation_tolerance_rad": EPS_ROTATION_RAD,
        "rotation_epsilon": EPS_ROTATION_RAD,
        "translation_tolerance_m": EPS_TRANSLATION_M,
        "translation_tolerance": EPS_TRANSLATION_M,
        "translation_epsilon": EPS_TRANSLATION_M,
        "normal_neighbors": NORMAL_NEIGHBORS,
        "normals_k": NORMAL_NEIGHBORS,
        "normal_k": NORMAL_NEIGHBORS,
        "k_normals": NORMAL_NEIGHBORS,
    }
    kw.update({k: v for k, v in tolerances.items() if k in params})
    return {k: v for k, v in kw.items() if k in params or k in ("method",)}


def icp_entries(
    pair: C.RegistrationPair, method: str, threads: int, defaults: bool
) -> list[C.Entry]:
    src, tgt, mcd = pair.source, pair.target, pair.max_correspondence_distance
    plane = method == "point_to_plane"
    eye = np.eye(4)
    entries: list[C.Entry] = []

    rf, why = C.optional_import("rangefuse")
    if rf is None:
        entries.append(C.Entry("rangefuse", None, why))
    else:
        kw = rangefuse_icp_kwargs(rf, method, pair, threads)

        def run_rf() -> dict[str, Any]:
            r = rf.icp(src, tgt, **kw)
            return {
                "t": np.asarray(r.t_target_source),
                "iterations": int(r.iterations),
                "converged": bool(r.converged),
            }

        entries.append(C.Entry("rangefuse", run_rf))

    o3d, why = C.optional_import("open3d")
    if o3d is None:
        entries.append(C.Entry("Open3D", None, why))
    else:
        reg = o3d.pipelines.registration

        def make_o3d(criteria: Any, label: str) -> C.Entry:
            state = {"first": True}

            def run_o3d() -> dict[str, Any]:
                # Conversion from numpy and the target normals are part of the call's cost;
                # registration_icp builds the target k-d tree itself ("align" below).
                t0 = time.perf_counter()
                s = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
                t = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt))
                if plane:
                    t.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(NORMAL_NEIGHBORS))
                    est = reg.TransformationEstimationPointToPlane()
                else:
                    est = reg.TransformationEstimationPointToPoint()
                t1 = time.perf_counter()
                out: dict[str, Any] = {}
                if not state["first"]:
                    r = reg.registration_icp(s, t, mcd, eye, est, criteria)
                else:
                    # Open3D's result has no iteration count: read it off its debug log, once.
                    state["first"] = False
                    V = o3d.utility.VerbosityLevel
                    with C.capture_fd_stdout() as log:
                        o3d.utility.set_verbosity_level(V.Debug)
                        try:
                            r = reg.registration_icp(s, t, mcd, eye, est, criteria)
                        finally:
                            o3d.utility.set_verbosity_level(V.Warning)
                    out["iterations"] = log[0].count("ICP Iteration #")
                t2 = time.perf_counter()
                out["t"] = np.asarray(r.transformation)
                out["stages"] = {"prep": t1 - t0, "align": t2 - t1}
                return out

            return C.Entry(label, run_o3d)

        tight = reg.ICPConvergenceCriteria(
            relative_fitness=EPS_RELATIVE, relative_rmse=EPS_RELATIVE, max_iteration=MAX_ITERATIONS
        )
        entries.append(make_o3d(tight, "Open3D"))
        if defaults:
            entries.append(make_o3d(reg.ICPConvergenceCriteria(), "Open3D (default criteria)"))

    sg, why = C.optional_import("small_gicp")
    if sg is None:
        entries.append(C.Entry("small_gicp", None, why))
    else:
        reg_type = "PLANE_ICP" if plane else "ICP"

        def make_sg(eps_rot: float, eps_t: float, max_it: int, label: str) -> C.Entry:
            def run_sg() -> dict[str, Any]:
                # The explicit API (small_gicp's README): align() on raw arrays
                # downsamples, and with a resolution of 0 it returned ~identity here.
                t0 = time.perf_counter()
                t = sg.PointCloud(tgt)
                s = sg.PointCloud(src)
                tree = sg.KdTree(t, num_threads=threads)
                if plane:
                    sg.estimate_normals(
                        t, tree, num_neighbors=NORMAL_NEIGHBORS, num_threads=threads
                    )
                t1 = time.perf_counter()
                r = sg.align(
                    t,
                    s,
                    tree,
                    init_T_target_source=eye,
                    registration_type=reg_type,
                    max_correspondence_distance=mcd,
                    num_threads=threads,
                    max_iterations=max_it,
                    rotation_epsilon=eps_rot,
                    translation_epsilon=eps_t,
                )
                t2 = time.perf_counter()
                return {
                    "t": np.asarray(r.T_target_source),
                    # `iterations` is the index of the last outer iteration (optimizer.hpp:
                    # `result.iterations = i`), so the count is one more.
                    "iterations": int(r.iterations) + 1,
                    "converged": bool(r.converged),
                    "stages": {"prep": t1 - t0, "align": t2 - t1},
                }

            return C.Entry(label, run_sg)

        entries.append(make_sg(EPS_ROTATION_RAD, EPS_TRANSLATION_M, MAX_ITERATIONS, "small_gicp"))
        if plane:
            # For reference: small_gicp's strongest method, a different objective (covariances
            # of both clouds from 20 neighbours, timed), not the point-to-plane of the target.
            def run_gicp() -> dict[str, Any]:
                t0 = time.perf_counter()
                t = sg.PointCloud(tgt)
                s = sg.PointCloud(src)
                tree = sg.KdTree(t, num_threads=threads)
                sg.estimate_covariances(
                    t, tree, num_neighbors=NORMAL_NEIGHBORS, num_threads=threads
                )
                s_tree = sg.KdTree(s, num_threads=threads)
                sg.estimate_covariances(
                    s, s_tree, num_neighbors=NORMAL_NEIGHBORS, num_threads=threads
                )
                t1 = time.perf_counter()
                r = sg.align(
                    t,
                    s,
                    tree,
                    init_T_target_source=eye,
                    registration_type="GICP",
                    max_correspondence_distance=mcd,
                    num_threads=threads,
                    max_iterations=MAX_ITERATIONS,
                    rotation_epsilon=EPS_ROTATION_RAD,
                    translation_epsilon=EPS_TRANSLATION_M,
                )
                t2 = time.perf_counter()
                return {
                    "t": np.asarray(r.T_target_source),
                    "iterations": int(r.iterations) + 1,
                    "converged": bool(r.converged),
                    "stages": {"prep": t1 - t0, "align": t2 - t1},
                }

            entries.append(C.Entry("small_gicp GICP (reference)", run_gicp))
        if defaults:
            entries.append(make_sg(np.radians(0.1), 1e-3, 20, "small_gicp (default criteria)"))
    return entries


def rangefuse_prep_proxy(
    pair: C.RegistrationPair, plane: bool, threads: int, repeats: int
) -> dict[str, float] | None:
    """The median time of what rangefuse.icp does before iterating, timed as separate calls.

    A proxy (the call may share its k-d tree with the normals): a k-d tree over the target and,
    for point-to-plane, the target normals from NORMAL_NEIGHBORS neighbours.
    """
    rf, _ = C.optional_import("rangefuse")
    if rf is None:
        return None
    kw: dict[str, Any] = {}
    if plane:
        params = inspect.signature(rf.estimate_normals).parameters
        for name in ("k", "num_neighbors", "normal_neighbors", "neighbors"):
            if name in params:
                kw[name] = NORMAL_NEIGHBORS
        if "num_threads" in params:
            kw["num_threads"] = threads
    times: list[dict[str, float]] = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        rf.KdTree(pair.target)
        t1 = time.perf_counter()
        if plane:
            rf.estimate_normals(pair.target, **kw)
        t2 = time.perf_counter()
        times.append({"tree": t1 - t0, "normals": t2 - t1})
    return {k: float(np.median([t[k] for t in times])) for k in times[0]}


def icp_rows(
    pair: C.RegistrationPair, method: str, entries: list[C.Entry], repeats: int
) -> list[dict[str, Any]]:
    rows = []
    for e in entries:
        row: dict[str, Any] = {
            "group": "icp",
            "case": f"{pair.name} {method}",
            "library": e.library,
            "time_s": e.median_s,
            "runs": len(e.times_s),
            "times_s": e.times_s,
        }
        if e.run is None or e.failure:
            row["note"] = e.skip_reason or e.failure
        else:
            rot, trans = C.transform_error(e.outcome["t"], pair.t_target_source)
            row.update(
                rot_err_deg=rot,
                trans_err_mm=trans * 1e3,
                iterations=e.outcome.get("iterations"),
                converged=e.outcome.get("converged"),
            )
            if e.stages:
                row["stages_s"] = {
                    k: float(np.median([st[k] for st in e.stages])) for k in e.stages[0]
                }
        rows.append(row)
    ok = [r for r in rows if "rot_err_deg" in r]
    same_objective = [r for r in ok if "(reference)" not in r["library"]] or ok
    if ok:
        best_rot = min(r["rot_err_deg"] for r in same_objective)
        best_t = min(r["trans_err_mm"] for r in same_objective)
        for r in ok:
            notes = []
            if (
                r["rot_err_deg"] > WRONG_ROTATION_DEG
                or r["trans_err_mm"] > WRONG_TRANSLATION_M * 1e3
            ):
                notes.append(
                    f"WRONG: > {WRONG_ROTATION_DEG} deg or > "
                    f"{WRONG_TRANSLATION_M * 1e3:g} mm from the true pose"
                )
            elif r["rot_err_deg"] > 3 * best_rot + 0.005 or r["trans_err_mm"] > 3 * best_t + 0.05:
                notes.append("less accurate than the best row")
            if r.get("iterations") == MAX_ITERATIONS:
                notes.append("hit the iteration cap")
            if r.get("converged") is False and r.get("iterations") != MAX_ITERATIONS:
                notes.append("stopped with converged=False")
            r["note"] = "; ".join(notes)
    return rows


# =============================================================================================
# Delaunay, k-NN, PCA, voxel grid
# =============================================================================================


def canonical_triangles(tri: np.ndarray) -> np.ndarray:
    """Triangles as sorted index triples, rows sorted: comparable across libraries."""
    t = np.sort(np.asarray(tri, dtype=np.int64), axis=1)
    return t[np.lexsort((t[:, 2], t[:, 1], t[:, 0]))]


def delaunay_entries(points: np.ndarray, threads: int) -> list[C.Entry]:
    entries = []
    rf, why = C.optional_import("rangefuse")
    if rf is None:
        entries.append(C.Entry("rangefuse", None, why))
    else:
        params = inspect.signature(rf.delaunay_2_5d).parameters
        kw = {"num_threads": threads} if "num_threads" in params else {}

        def run_rf() -> dict[str, Any]:
            m = rf.delaunay_2_5d(points, **kw)
            return {"triangles": np.asarray(m.triangles), "vertices": np.asarray(m.vertices)}

        entries.append(C.Entry("rangefuse", run_rf))
    spatial, why = C.optional_import("scipy.spatial")
    if spatial is None:
        entries.append(C.Entry("scipy Delaunay", None, why))
    else:
        xy = np.ascontiguousarray(points[:, :2])

        def run_sp() -> dict[str, Any]:
            return {"triangles": spatial.Delaunay(xy).simplices, "vertices": points}

        entries.append(C.Entry("scipy Delaunay", run_sp))
    return entries


def delaunay_rows(name: str, points: np.ndarray, entries: list[C.Entry]) -> list[dict[str, Any]]:
    rows = []
    ref = next((e for e in entries if e.library.startswith("scipy") and e.outcome), None)
    ref_tri = canonical_triangles(ref.outcome["triangles"]) if ref else None
    for e in entries:
        row = {
            "group": "delaunay",
            "case": name,
            "library": e.library,
            "time_s": e.median_s,
            "runs": len(e.times_s),
            "times_s": e.times_s,
        }
        if not e.outcome:
            row["note"] = e.skip_reason or e.failure
            rows.append(row)
            continue
        tri, verts = e.outcome["triangles"], e.outcome["vertices"]
        row["triangles"] = len(tri)
        if ref_tri is not None and e is not ref:
            if len(verts) == len(points) and np.array_equal(verts, points):
                mapped = tri
            else:  # vertices renumbered (e.g. duplicates merged): map back by position
                from scipy.spatial import cKDTree

                d, idx = cKDTree(points).query(verts, k=1)
                mapped = idx[np.asarray(tri, dtype=np.int64)] if d.max() == 0 else None
            if mapped is None:
                row["note"] = "vertices moved: cannot compare with scipy"
            else:
                mine = canonical_triangles(mapped)
                same = len(mine) == len(ref_tri) and np.array_equal(mine, ref_tri)
                if same:
                    row["note"] = "same triangles as scipy"
                else:
                    a = {tuple(t) for t in mine.tolist()}
                    b = {tuple(t) for t in ref_tri.tolist()}
                    row["note"] = (
                        f"differs from scipy: {len(a - b)} triangles not in scipy's, "
                        f"{len(b - a)} of scipy's missing"
                    )
        rows.append(row)
    for e in entries:  # free the triangle arrays (1M points: ~50 MB each)
        e.outcome.pop("triangles", None)
    return rows


def knn_entries(points: np.ndarray, threads: int, with_o3d_loop: bool) -> list[C.Entry]:
    """Build a tree over all points, then the 1-NN and the 10-NN of every point."""
    entries = []

    def staged(build: Callable[[], Any], q1: Callable[[Any], Any], qk: Callable[[Any], Any]):
        def run() -> dict[str, Any]:
            t0 = time.perf_counter()
            tree = build()
            t1 = time.perf_counter()
            d1, _i1 = q1(tree)
            t2 = time.perf_counter()
            dk, _ik = qk(tree)
            t3 = time.perf_counter()
            return {
                "stages": {"build": t1 - t0, "1-NN": t2 - t1, f"{KNN_K}-NN": t3 - t2},
                "d1": np.asarray(d1, dtype=float).reshape(-1),
                "dk": np.asarray(dk, dtype=float).reshape(len(points), KNN_K),
            }

        return run

    rf, why = C.optional_import("rangefuse")
    if rf is None:
        entries.append(C.Entry("rangefuse KdTree", None, why))
    else:
        entries.append(
            C.Entry(
                "rangefuse KdTree",
                staged(
                    lambda: rf.KdTree(points),
                    lambda t: t.query(points, k=1, num_threads=threads),
                    lambda t: t.query(points, k=KNN_K, num_threads=threads),
                ),
            )
        )
    spatial, why = C.optional_import("scipy.spatial")
    if spatial is None:
        entries.append(C.Entry("scipy cKDTree", None, why))
    else:
        entries.append(
            C.Entry(
                "scipy cKDTree",
                staged(
                    lambda: spatial.cKDTree(points),
                    lambda t: t.query(points, k=1, workers=threads),
                    lambda t: t.query(points, k=KNN_K, workers=threads),
                ),
            )
        )
    sg, why = C.optional_import("small_gicp")
    if sg is None:
        entries.append(C.Entry("small_gicp KdTree", None, why))
    else:

        def sg_q(t: Any, k: int):
            idx, sq = t.batch_knn_search(points, k, num_threads=threads)
            return np.sqrt(sq), idx

        entries.append(
            C.Entry(
                "small_gicp KdTree",
                staged(
                    lambda: sg.KdTree(points, num_threads=threads),
                    lambda t: sg_q(t, 1),
                    lambda t: sg_q(t, KNN_K),
                ),
            )
        )
    skn, why = C.optional_import("sklearn.neighbors")
    if skn is None:
        entries.append(C.Entry("scikit-learn KDTree", None, why))
    else:
        entries.append(
            C.Entry(
                "scikit-learn KDTree",
                staged(
                    lambda: skn.NearestNeighbors(algorithm="kd_tree", n_jobs=threads).fit(points),
                    lambda t: t.kneighbors(points, 1),
                    lambda t: t.kneighbors(points, KNN_K),
                ),
            )
        )
    if with_o3d_loop:
        o3d, why = C.optional_import("open3d")
        if o3d is None:
            entries.append(C.Entry("Open3D KDTreeFlann", None, why))
        else:

            def o3d_q(t: Any, k: int):
                d = np.empty((len(points), k))
                i = np.empty((len(points), k), dtype=np.int64)
                for j, p in enumerate(points):  # no batch API: one Python call per point
                    _, ii, dd = t.search_knn_vector_3d(p, k)
                    i[j], d[j] = ii, dd
                return np.sqrt(d), i

            entries.append(
                C.Entry(
                    "Open3D KDTreeFlann (Python loop)",
                    staged(
                        lambda: o3d.geometry.KDTreeFlann(
                            o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
                        ),
                        lambda t: o3d_q(t, 1),
                        lambda t: o3d_q(t, KNN_K),
                    ),
                )
            )
    return entries


def knn_rows(name: str, entries: list[C.Entry]) -> list[dict[str, Any]]:
    ref = next((e for e in entries if e.library == "scipy cKDTree" and e.outcome), None)
    rows = []
    for e in entries:
        row = {
            "group": "knn",
            "case": name,
            "library": e.library,
            "time_s": e.median_s,
            "runs": len(e.times_s),
            "times_s": e.times_s,
        }
        if not e.outcome:
            row["note"] = e.skip_reason or e.failure
        else:
            row["stages_s"] = (
                {k: float(np.median([s[k] for s in e.stages])) for k in e.stages[0]}
                if e.stages
                else {}
            )
            if ref is not None and e is not ref:
                dev = max(
                    float(np.max(np.abs(e.outcome["d1"] - ref.outcome["d1"]))),
                    float(np.max(np.abs(e.outcome["dk"] - ref.outcome["dk"]))),
                )
                row["max_distance_diff_vs_scipy"] = dev
                row["note"] = (
                    "same distances as cKDTree"
                    if dev < 1e-9
                    else f"distances differ from cKDTree by up to {dev:.2e}"
                )
        rows.append(row)
    for e in entries:
        e.outcome.pop("d1", None)
        e.outcome.pop("dk", None)
    return rows


def numpy_frame(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroid, axes and variances via numpy, with rangefuse.PrincipalFrame's conventions.

    Axes as columns by decreasing variance; the first two signed so that the third moment of
    the projections is positive, the third their cross product (right-handed); variances are
    the covariance eigenvalues divided by N.
    """
    c = points.mean(axis=0)
    cov = np.cov(points, rowvar=False, bias=True)
    w, v = np.linalg.eigh(cov)
    order = np.argsort(w)[::-1]
    axes = np.ascontiguousarray(v[:, order])
    proj = np.einsum("ni,ij->nj", points - c, axes[:, :2])
    signs = np.where(np.einsum("nj,nj,nj->j", proj, proj, proj) < 0, -1.0, 1.0)
    axes[:, :2] *= signs
    axes[:, 2] = np.cross(axes[:, 0], axes[:, 1])
    return c, axes, w[order]


def pca_entries(points: np.ndarray, threads: int) -> list[C.Entry]:
    entries = []
    rf, why = C.optional_import("rangefuse")
    if rf is None:
        entries.append(C.Entry("rangefuse", None, why))
    else:
        params = inspect.signature(rf.principal_frame).parameters
        kw = {"num_threads": threads} if "num_threads" in params else {}

        def run_rf() -> dict[str, Any]:
            f = rf.principal_frame(points, **kw)
            return {
                "centroid": np.asarray(f.centroid),
                "axes": np.asarray(f.axes),
                "variances": np.asarray(f.variances),
            }

        entries.append(C.Entry("rangefuse", run_rf))

    def run_np() -> dict[str, Any]:
        c, a, w = numpy_frame(points)
        return {"centroid": c, "axes": a, "variances": w}

    entries.append(C.Entry("numpy (mean, cov, eigh, sign fix)", run_np))
    return entries


def pca_rows(name: str, entries: list[C.Entry]) -> list[dict[str, Any]]:
    ref = next((e for e in entries if e.library.startswith("numpy") and e.outcome), None)
    rows = []
    for e in entries:
        row = {
            "group": "pca",
            "case": name,
            "library": e.library,
            "time_s": e.median_s,
            "runs": len(e.times_s),
            "times_s": e.times_s,
        }
        if not e.outcome:
            row["note"] = e.skip_reason or e.failure
        elif ref is not None and e is not ref:
            a, b = e.outcome["axes"], ref.outcome["axes"]
            # Axes as columns; a sign convention that differs shows as a 180 degree angle.
            ang = np.degrees(np.arccos(np.clip(np.sum(a * b, axis=0), -1, 1)))
            dv = np.max(
                np.abs(e.outcome["variances"] - ref.outcome["variances"]) / ref.outcome["variances"]
            )
            dc = np.max(np.abs(e.outcome["centroid"] - ref.outcome["centroid"]))
            row["note"] = (
                f"vs numpy: axes within {ang.max():.1e} deg, variances "
                f"{dv:.1e} relative, centroid {dc:.1e} m"
            )
        rows.append(row)
    return rows


def voxel_entries(points: np.ndarray, threads: int) -> list[C.Entry]:
    entries = []
    rf, why = C.optional_import("rangefuse")
    if rf is None:
        entries.append(C.Entry("rangefuse", None, why))
    else:
        params = inspect.signature(rf.voxel_downsample).parameters
        kw = {"num_threads": threads} if "num_threads" in params else {}

        def run_rf() -> dict[str, Any]:
            out = rf.voxel_downsample(points, VOXEL_SIZE_M, **kw)
            pts = out if isinstance(out, np.ndarray) else getattr(out, "points", out)
            return {"count": len(pts)}

        entries.append(C.Entry("rangefuse", run_rf))
    o3d, why = C.optional_import("open3d")
    if o3d is None:
        entries.append(C.Entry("Open3D voxel_down_sample", None, why))
    else:

        def run_o3d() -> dict[str, Any]:
            pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
            return {"count": len(np.asarray(pc.voxel_down_sample(VOXEL_SIZE_M).points))}

        entries.append(C.Entry("Open3D voxel_down_sample", run_o3d))
    sg, why = C.optional_import("small_gicp")
    if sg is None:
        entries.append(C.Entry("small_gicp voxelgrid_sampling", None, why))
    else:

        def run_sg() -> dict[str, Any]:
            out = sg.voxelgrid_sampling(points, VOXEL_SIZE_M, num_threads=threads)
            return {"count": int(out.size())}

        entries.append(C.Entry("small_gicp voxelgrid_sampling", run_sg))
    return entries


def voxel_rows(name: str, entries: list[C.Entry]) -> list[dict[str, Any]]:
    rows = []
    for e in entries:
        row = {
            "group": "voxel",
            "case": name,
            "library": e.library,
            "time_s": e.median_s,
            "runs": len(e.times_s),
            "times_s": e.times_s,
        }
        if not e.outcome:
            row["note"] = e.skip_reason or e.failure
        else:
            row["note"] = f"{e.outcome['count']} voxels out (grid origins differ by library)"
        rows.append(row)
    return rows


# =============================================================================================
# Tables
# =============================================================================================


def add_speedups(rows: list[dict[str, Any]]) -> None:
    """``speedup`` = peer time / rangefuse time, against the rangefuse row of the same case."""
    by_case: dict[tuple[str, str], float] = {}
    for r in rows:
        if r["library"].startswith("rangefuse"):
            by_case[(r["group"], r["case"])] = r["time_s"]
    for r in rows:
        rf_s = by_case.get((r["group"], r["case"]), float("nan"))
        if not r["library"].startswith("rangefuse"):
            r["rangefuse_speedup"] = (
                (r["time_s"] / rf_s)
                if rf_s and math.isfinite(rf_s) and math.isfinite(r["time_s"])
                else None
            )


def markdown(rows: list[dict[str, Any]], repeats: int) -> str:
    out = []
    icp = [r for r in rows if r["group"] == "icp"]
    if icp:
        out += [
            (
                f"### ICP (max {MAX_ITERATIONS} iterations, tight tolerances; time = whole call "
                f"incl. conversion, k-d tree and {NORMAL_NEIGHBORS}-NN normals; "
                f"median of {repeats})"
            ),
            "",
            (
                "| case | library | time | rangefuse speed-up | iterations | rot err (deg) "
                "| trans err (mm) | prep / align (per iteration) | note |"
            ),
            "|---|---|---:|---:|---:|---:|---:|---|---|",
        ]
        for r in icp:
            it = r.get("iterations")
            out.append(
                f"| {r['case']} | {r['library']} | {fmt_time(r['time_s'])} | {_sp(r)} | "
                f"{it if it is not None else '—'} | {_num(r.get('rot_err_deg'), 4)} | "
                f"{_num(r.get('trans_err_mm'), 3)} | {_stages(r)} | {r.get('note', '')} |"
            )
        out.append("")
    for group, title in [
        ("delaunay", "2.5D Delaunay (x-y triangulation of the terrain target cloud)"),
        ("knn", f"k-NN: build + 1-NN + {KNN_K}-NN of every indexed point"),
        ("pca", "PCA principal frame"),
        ("voxel", f"Voxel-grid downsampling (mean per voxel, {VOXEL_SIZE_M * 100:g} cm)"),
    ]:
        g = [r for r in rows if r["group"] == group]
        if not g:
            continue
        extra = "| stages (build / 1-NN / 10-NN) " if group == "knn" else ""
        extra_sep = "|---" if group == "knn" else ""
        out += [
            f"### {title}; median of {repeats}",
            "",
            f"| case | library | time | rangefuse speed-up {extra}| note |",
            f"|---|---|---:|---:{extra_sep}|---|",
        ]
        for r in g:
            st = ""
            if group == "knn":
                s = r.get("stages_s") or {}
                st = "| " + (" / ".join(fmt_time(v) for v in s.values()) if s else "—") + " "
            tri = f"{r['triangles']} triangles; " if "triangles" in r else ""
            out.append(
                f"| {r['case']} | {r['library']} | {fmt_time(r['time_s'])} | {_sp(r)} {st}| "
                f"{tri}{r.get('note', '')} |"
            )
        out.append("")
    return "\n".join(out)


def _stages(r: dict[str, Any]) -> str:
    st = r.get("stages_s")
    if not st:
        return "—"
    it = r.get("iterations")
    per = f" ({fmt_time(st['align'] / it)})" if it else ""
    star = "*" if "prep_proxy_s" in r else ""
    return f"{fmt_time(st['prep'])}{star} / {fmt_time(st['align'])}{per}"


def _sp(r: dict[str, Any]) -> str:
    if r["library"].startswith("rangefuse"):
        return "1 (ref)"
    v = r.get("rangefuse_speedup")
    return f"{v:.2f}x" if v else "—"


def _num(v: float | None, nd: int) -> str:
    if v is None:
        return "—"
    return f"{v:.{nd}f}" if v >= 10**-nd else f"{v:.1e}"


def verdicts(rows: list[dict[str, Any]]) -> str:
    """The core kernels' speed and accuracy targets, checked against this run's rows."""
    lines = ["### Targets (this run)", ""]

    def find(group: str, case: str, prefix: str) -> dict[str, Any] | None:
        return next(
            (
                r
                for r in rows
                if r["group"] == group
                and r["case"] == case
                and r["library"].startswith(prefix)
                and math.isfinite(r["time_s"])
            ),
            None,
        )

    def accuracy(a: dict[str, Any], b: dict[str, Any]) -> str:
        """'equal or better', 'worse' or 'mixed' for rangefuse row ``a`` against peer ``b``.

        A component counts as equal when within 25% of the peer's or below a floor
        (0.002 deg, 0.02 mm) that is under the noise of these problems.
        """
        rot = a["rot_err_deg"] <= 1.25 * b["rot_err_deg"] + 0.002
        trans = a["trans_err_mm"] <= 1.25 * b["trans_err_mm"] + 0.02
        if rot and trans:
            return "equal or better"
        if not rot and not trans:
            return "worse"
        return "mixed: " + (
            "better rotation, worse translation" if rot else "worse rotation, better translation"
        )

    for case in dict.fromkeys(r["case"] for r in rows if r["group"] == "icp"):
        rf = find("icp", case, "rangefuse")
        if rf is None or "rot_err_deg" not in rf:
            lines.append(f"- ICP {case}: rangefuse result missing")
            continue
        for peer, need in (("Open3D", 2.0), ("small_gicp", 1.0)):
            p = next(
                (
                    r
                    for r in rows
                    if r["group"] == "icp" and r["case"] == case and r["library"] == peer
                ),
                None,
            )
            if p is None or "rot_err_deg" not in p:
                lines.append(f"- ICP {case} vs {peer}: peer missing")
                continue
            sp = p["time_s"] / rf["time_s"]
            acc = accuracy(rf, p)
            if sp >= need and acc == "equal or better":
                verdict = "MET"
            elif sp >= need:
                verdict = f"speed met, accuracy {acc}"
            else:
                verdict = f"NOT MET (speed), accuracy {acc}"
            lines.append(
                f"- ICP {case} vs {peer} (need >= {need:g}x, equal or better accuracy): "
                f"{sp:.2f}x, rangefuse {rf['rot_err_deg']:.4f} deg / {rf['trans_err_mm']:.3f} mm "
                f"vs {p['rot_err_deg']:.4f} deg / {p['trans_err_mm']:.3f} mm -> {verdict}"
            )
    for r in rows:
        if r["group"] == "delaunay" and r["library"].startswith("scipy"):
            rf = find(r["group"], r["case"], "rangefuse")
            need = 10.0 if r["case"].endswith("1M") else None
            if rf is None:
                lines.append(f"- Delaunay {r['case']}: rangefuse result missing")
            else:
                sp = r["time_s"] / rf["time_s"]
                tgt = (
                    f"need >= {need:g}x: {'MET' if sp >= need else 'NOT MET'}"
                    if need
                    else "(target is stated for 1M)"
                )
                lines.append(f"- Delaunay {r['case']} vs scipy: {sp:.2f}x {tgt}")
        if r["group"] == "knn" and r["library"] == "scipy cKDTree":
            rf = find(r["group"], r["case"], "rangefuse")
            if rf is None:
                lines.append(f"- k-NN {r['case']}: rangefuse result missing")
            else:
                sp = r["time_s"] / rf["time_s"]
                lines.append(
                    f"- k-NN {r['case']} vs cKDTree (need >= 1x): {sp:.2f}x "
                    f"{'MET' if sp >= 1 else 'NOT MET'}"
                )
    return "\n".join(lines)


# =============================================================================================


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="terrain 20k + bunny only")
    ap.add_argument("--sizes", type=int, nargs="+", help="terrain sizes (default 100000 1000000)")
    ap.add_argument("--threads", type=int, default=2, help="threads for every library (default 2)")
    ap.add_argument("--repeats", type=int, default=3, help="alternated runs per row (default 3)")
    ap.add_argument(
        "--only",
        nargs="+",
        choices=["icp", "delaunay", "knn", "pca", "voxel"],
        help="run only these kernels",
    )
    ap.add_argument("--no-bunny", action="store_true", help="skip the bunny ICP pair")
    ap.add_argument(
        "--with-defaults",
        action="store_true",
        help="also run Open3D and small_gicp ICP with their default termination",
    )
    ap.add_argument("--json", type=Path, help="write every row (with all run times) here")
    ap.add_argument(
        "--from-json",
        type=Path,
        nargs="+",
        help="print the tables of saved --json runs, run nothing; a row of a later file\n"
        "replaces the same kernel, case and library of an earlier one",
    )
    args = ap.parse_args(argv)
    if args.from_json:
        merged: dict[tuple[str, str, str], dict[str, Any]] = {}
        for path in args.from_json:
            saved = json.loads(path.read_text())
            print(saved["header"])
            for r in saved["rows"]:
                merged[(r["group"], r["case"], r["library"])] = r
        rows = list(merged.values())
        add_speedups(rows)
        print()
        print(markdown(rows, saved.get("repeats", args.repeats)))
        print(verdicts(rows))
        return 0
    if args.threads < 1 or args.repeats < 1:
        ap.error("--threads and --repeats must be >= 1")

    sizes = args.sizes or ([20_000] if args.quick else [100_000, 1_000_000])
    kernels = set(args.only or ["icp", "delaunay", "knn", "pca", "voxel"])
    threads, repeats = args.threads, args.repeats

    o3d, _ = C.optional_import("open3d")
    if o3d is not None:
        o3d.utility.set_max_threads(threads)  # Open3D runs on TBB: no OMP_NUM_THREADS
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Warning)
    try:
        from threadpoolctl import threadpool_limits

        limits = threadpool_limits(limits=threads)  # numpy's BLAS and any OpenMP runtime
    except ImportError:
        limits = None

    header = C.machine_line(threads)
    print(header, flush=True)
    rows: list[dict[str, Any]] = []

    def progress(msg: str) -> None:
        print(f"  [{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)

    def save(rows: list[dict[str, Any]]) -> None:
        # Written after every case, so that a long run that dies keeps what it measured.
        if args.json:
            args.json.write_text(
                json.dumps({"header": header, "rows": rows}, indent=1, default=float)
            )

    pairs = [] if args.no_bunny else [C.bunny_pair()]
    if "icp" in kernels:
        for n in sizes:
            pairs.append(C.terrain_pair(n))
        for pair in pairs:
            print(
                f"# {pair.name}: {pair.description}; max correspondence "
                f"{pair.max_correspondence_distance} m",
                flush=True,
            )
            for method in ("point_to_point", "point_to_plane"):
                progress(f"ICP {pair.name} {method}")
                entries = icp_entries(pair, method, threads, args.with_defaults)
                C.run_alternated(entries, repeats)
                new_rows = icp_rows(pair, method, entries, repeats)
                rf_row = next((r for r in new_rows if r["library"] == "rangefuse"), None)
                if rf_row is not None and "rot_err_deg" in rf_row:
                    plane = method == "point_to_plane"
                    proxy = rangefuse_prep_proxy(pair, plane, threads, repeats)
                    if proxy:
                        prep = sum(proxy.values())
                        rf_row["stages_s"] = {"prep": prep, "align": rf_row["time_s"] - prep}
                        rf_row["prep_proxy_s"] = proxy
                rows += new_rows
                save(rows)
    for n in sizes:
        pts = C.terrain_pair(n).target
        name = f"terrain-{C._size_label(n)}"
        if "delaunay" in kernels:
            progress(f"Delaunay {name}")
            entries = delaunay_entries(pts, threads)
            C.run_alternated(entries, repeats)
            rows += delaunay_rows(name, pts, entries)
            save(rows)
        if "knn" in kernels:
            progress(f"k-NN {name}")
            entries = knn_entries(pts, threads, with_o3d_loop=n <= 100_000)
            C.run_alternated(entries, repeats)
            rows += knn_rows(name, entries)
            save(rows)
        if "pca" in kernels:
            progress(f"PCA {name}")
            entries = pca_entries(pts, threads)
            C.run_alternated(entries, max(repeats, 5))
            rows += pca_rows(name, entries)
            save(rows)
        if "voxel" in kernels:
            progress(f"voxel {name}")
            entries = voxel_entries(pts, threads)
            C.run_alternated(entries, max(repeats, 5))
            rows += voxel_rows(name, entries)
            save(rows)
    if limits is not None:
        limits.restore_original_limits()

    add_speedups(rows)
    print()
    print(markdown(rows, repeats))
    print(verdicts(rows))
    save(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
