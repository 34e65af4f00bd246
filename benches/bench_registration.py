"""Registration side by side with its peers, every row checked against ground truth.

* ``register``: rangefuse.register against Open3D's FPFH + RANSAC + ICP pipeline (its global
  registration tutorial, at the same voxel size, distances and ICP gate) on adjacent Stanford
  bunny scans, from the identity and under random rotations of the source (drawn by a
  generator of this script's own, seed ``--seed``); success = within 0.5 deg / 1 mm of
  bun.conf's truth.
* ``gicp``: rangefuse.icp(method="gicp") against small_gicp's GICP and Open3D's
  registration_generalized_icp on small_gicp's lidar pair (0.25 m voxels) and on a 100k-point
  terrain pair (full resolution).
* ``kernels``: point-to-plane ICP against Open3D (20 fixed iterations each) and 1-NN against
  scipy's cKDTree (build + one query per source point), at 100k and 1M points.

Each library's repeats run in one block (Open3D's worker threads keep spinning after a call
and would slow whatever ran next); the times are medians over the block.

    python benches/bench_registration.py --bunny-dir DIR --lidar-dir DIR
        [--only register gicp kernels]

``--bunny-dir``: the ten Stanford scans and bun.conf (default: tests/data, one pair);
``--lidar-dir``: small_gicp's data/ (source.ply, target.ply, T_target_source.txt).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

ADJACENT = [
    ("bun045", "bun000"),
    ("bun090", "bun045"),
    ("bun180", "bun090"),
    ("bun270", "bun180"),
    ("bun315", "bun270"),
    ("bun000", "bun315"),
]
SUCCESS_DEG, SUCCESS_M = 0.5, 1e-3


# The clock of `block`: wall time (default), or this process' CPU time (`--clock cpu`), which a
# loaded machine inflates far less; with one thread it counts each library's work alone (with
# more, OpenMP's spinning workers would count too).
CLOCK: Callable[[], float] = time.perf_counter


def block(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    """(median seconds, first result) of ``repeats`` back-to-back calls."""
    times, first = [], None
    for i in range(repeats):
        t0 = CLOCK()
        out = fn()
        times.append(CLOCK() - t0)
        if i == 0:
            first = out
    return statistics.median(times), first


def pose_error(t_est: np.ndarray, t_true: np.ndarray, source: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error at the source's centroid): a moved
    scan's frame origin lies far from its points, and the error of the origin would add the
    rotation error times that distance."""
    c = source.mean(axis=0)
    rot, _ = C.transform_error(t_est, t_true)
    moved = lambda t: t[:3, :3] @ c + t[:3, 3]  # noqa: E731
    return rot, float(np.linalg.norm(moved(np.asarray(t_est)) - moved(t_true)))


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


# --- register vs Open3D ------------------------------------------------------------------


def bunny_cases(bunny_dir: Path, rotations: int, seed: int) -> list[dict[str, Any]]:
    from rangefuse import io as rio

    poses = rio.read_stanford_conf(bunny_dir / "bun.conf")
    rng = np.random.default_rng(seed)
    cases = []
    for s_name, t_name in ADJACENT:
        if not ((bunny_dir / f"{s_name}.ply").exists() and (bunny_dir / f"{t_name}.ply").exists()):
            continue
        src = rio.read_points(bunny_dir / f"{s_name}.ply").points
        tgt = rio.read_points(bunny_dir / f"{t_name}.ply").points
        truth = np.linalg.inv(poses[t_name]) @ poses[s_name]
        for k in range(rotations + 1):
            move = np.eye(4)
            if k:
                move[:3, :3] = random_rotation(rng)
                move[:3, 3] = rng.uniform(-0.5, 0.5, 3)
            cases.append(
                {
                    "name": f"{s_name}->{t_name} {'identity' if k == 0 else f'rot {k}'}",
                    "source": src @ move[:3, :3].T + move[:3, 3],
                    "target": tgt,
                    "truth": truth @ np.linalg.inv(move),
                }
            )
    return cases


def open3d_pipeline(o3d: Any, src: np.ndarray, tgt: np.ndarray, voxel: float) -> np.ndarray:
    """Open3D's global registration tutorial at ``voxel``, then point-to-plane ICP at full
    resolution with rangefuse's gate (2 voxels)."""
    reg = o3d.pipelines.registration

    def prep(p: np.ndarray) -> tuple[Any, Any, Any]:
        full = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        down = full.voxel_down_sample(voxel)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        f = reg.compute_fpfh_feature(
            down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
        )
        return full, down, f

    sf, sd, sfe = prep(src)
    tf, td, tfe = prep(tgt)
    d = 1.5 * voxel
    ransac = reg.registration_ransac_based_on_feature_matching(
        sd,
        td,
        sfe,
        tfe,
        True,
        d,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [
            reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
            reg.CorrespondenceCheckerBasedOnDistance(d),
        ],
        reg.RANSACConvergenceCriteria(100000, 0.999),
    )
    tf.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
    icp = reg.registration_icp(
        sf,
        tf,
        2 * voxel,
        ransac.transformation,
        reg.TransformationEstimationPointToPlane(),
        reg.ICPConvergenceCriteria(max_iteration=50),
    )
    return np.asarray(icp.transformation)


def alternated(fns: list[Callable[[], Any]], repeats: int) -> list[tuple[float, Any]]:
    """(median seconds, first result) of each of ``fns``, called in turn (A B A B ...), so that
    a change of the machine's load falls on every library alike."""
    times: list[list[float]] = [[] for _ in fns]
    first: list[Any] = [None] * len(fns)
    for i in range(repeats):
        for j, fn in enumerate(fns):
            t0 = CLOCK()
            out = fn()
            times[j].append(CLOCK() - t0)
            if i == 0:
                first[j] = out
    return [(statistics.median(t), f) for t, f in zip(times, first)]


def run_register(args: argparse.Namespace, rf: Any, o3d: Any) -> list[str]:
    cases = bunny_cases(Path(args.bunny_dir), args.rotations, args.seed)
    rows: dict[str, dict[str, Any]] = {c["name"]: {} for c in cases}
    if args.alternate and o3d is not None:
        o3d.utility.set_max_threads(args.threads)
        for c in cases:
            r = rf.register(c["source"], c["target"], num_threads=args.threads)
            (t, r), (t3, m) = alternated(
                [
                    lambda c=c: rf.register(c["source"], c["target"], num_threads=args.threads),
                    lambda c=c, v=r.voxel_size: open3d_pipeline(o3d, c["source"], c["target"], v),
                ],
                args.repeats,
            )
            err = pose_error(r.t_target_source, c["truth"], c["source"])
            rows[c["name"]]["rangefuse"] = (t, err, "", r)
            err3 = pose_error(m, c["truth"], c["source"])
            rows[c["name"]]["Open3D"] = (t3, err3, "", None)
        return register_table(rows)
    for c in cases:  # rangefuse's block

        def call(c: dict = c) -> Any:
            try:
                return rf.register(c["source"], c["target"], num_threads=args.threads)
            except rf.RangefuseError as exc:
                return exc

        t, r = block(call, args.repeats)
        ok = not isinstance(r, Exception)
        err = pose_error(r.t_target_source, c["truth"], c["source"]) if ok else (float("nan"),) * 2
        c["voxel"] = r.voxel_size if ok else 0.004
        rows[c["name"]]["rangefuse"] = (t, err, "" if ok else str(r)[:80], r)
    if o3d is not None:
        o3d.utility.set_max_threads(args.threads)
        for c in cases:  # Open3D's block, at rangefuse's voxel size
            t, m = block(
                lambda c=c: open3d_pipeline(o3d, c["source"], c["target"], c["voxel"]), args.repeats
            )
            rows[c["name"]]["Open3D"] = (t, pose_error(m, c["truth"], c["source"]), "", None)
    return register_table(rows)


def register_table(rows: dict[str, dict[str, Any]]) -> list[str]:
    out = [
        "| pair | library | time | success | rot err (deg) | trans err (mm) | note |",
        "|---|---|---:|:---:|---:|---:|---|",
    ]
    tally: dict[str, list] = {}
    for name, libs in rows.items():
        for lib, (t, (rot, tr), note, r) in libs.items():
            ok = rot < SUCCESS_DEG and tr < SUCCESS_M
            tally.setdefault(lib, []).append((ok, t))
            if r is not None and not isinstance(r, Exception):
                note = (
                    f"{r.hypotheses} hyp, {r.inliers}/{r.matches} inliers, {r.candidates} cand, "
                    f"coarse fit {r.coarse_fitness:.2f} vs {r.runner_up_fitness:.2f}, "
                    f"cond {r.conditioning:.3f}, voxel {r.voxel_size * 1e3:.2f} mm"
                )
            out.append(
                f"| {name} | {lib} | {t * 1e3:.0f} ms | {'yes' if ok else 'NO'} "
                f"| {rot:.3f} | {tr * 1e3:.3f} | {note} |"
            )
    out.append("")
    for lib, v in tally.items():
        wins = sum(ok for ok, _ in v)
        out.append(
            f"- {lib}: {wins} of {len(v)} within {SUCCESS_DEG} deg / {SUCCESS_M * 1e3:g} mm; "
            f"median time {statistics.median(t for _, t in v) * 1e3:.0f} ms"
        )
    if "Open3D" in tally:
        ratios = [o[1] / r[1] for r, o in zip(tally["rangefuse"], tally["Open3D"])]
        out.append(
            f"- Open3D time / rangefuse time: median {statistics.median(ratios):.2f}x, "
            f"min {min(ratios):.2f}x, max {max(ratios):.2f}x"
        )
    return out


# --- GICP ----------------------------------------------------------------------------------


def lidar_pair(lidar_dir: Path) -> C.RegistrationPair:
    from rangefuse import io as rio

    src = rio.read_points(lidar_dir / "source.ply").points
    tgt = rio.read_points(lidar_dir / "target.ply").points
    truth = np.loadtxt(lidar_dir / "T_target_source.txt")
    return C.RegistrationPair("lidar", src, tgt, truth, 1.0, "small_gicp's lidar pair")


def gicp_entries(pair: C.RegistrationPair, voxel: float, threads: int, sg: Any, o3d: Any, rf: Any):
    d = pair.max_correspondence_distance
    vox = [voxel] if voxel > 0 else None
    small_eps = {"relative_rotation": np.radians(0.1), "relative_translation": 1e-3}
    entries: list[tuple[str, Callable[[], np.ndarray]]] = [
        (
            "rangefuse GICP",
            lambda: (
                rf.icp(
                    pair.source,
                    pair.target,
                    method="gicp",
                    max_correspondence_distance=d,
                    voxel_sizes=vox,
                    num_threads=threads,
                ).t_target_source
            ),
        ),
        (
            "rangefuse GICP, 10-neighbour covariances (small_gicp's align)",
            lambda: (
                rf.icp(
                    pair.source,
                    pair.target,
                    method="gicp",
                    max_correspondence_distance=d,
                    voxel_sizes=vox,
                    normal_neighbors=10,
                    num_threads=threads,
                ).t_target_source
            ),
        ),
        (
            "rangefuse GICP, small_gicp's stop (0.1 deg, 1 mm)",
            lambda: (
                rf.icp(
                    pair.source,
                    pair.target,
                    method="gicp",
                    max_correspondence_distance=d,
                    voxel_sizes=vox,
                    num_threads=threads,
                    **small_eps,
                ).t_target_source
            ),
        ),
        (
            "rangefuse point-to-plane",
            lambda: (
                rf.icp(
                    pair.source,
                    pair.target,
                    max_correspondence_distance=d,
                    voxel_sizes=vox,
                    num_threads=threads,
                ).t_target_source
            ),
        ),
    ]
    if sg is not None:

        def small() -> np.ndarray:
            res = voxel if voxel > 0 else 0.0
            if res > 0:
                r = sg.align(
                    pair.target,
                    pair.source,
                    registration_type="GICP",
                    downsampling_resolution=res,
                    max_correspondence_distance=d,
                    num_threads=threads,
                )
            else:
                t, tt = sg.preprocess_points(
                    pair.target, downsampling_resolution=1e-4, num_neighbors=20, num_threads=threads
                )
                s, _ = sg.preprocess_points(
                    pair.source, downsampling_resolution=1e-4, num_neighbors=20, num_threads=threads
                )
                r = sg.align(
                    t,
                    s,
                    tt,
                    registration_type="GICP",
                    max_correspondence_distance=d,
                    num_threads=threads,
                )
            return np.asarray(r.T_target_source)

        entries.append(("small_gicp GICP", small))
    if o3d is not None:

        def open3d() -> np.ndarray:
            reg = o3d.pipelines.registration
            s = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pair.source))
            t = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pair.target))
            if voxel > 0:
                s, t = s.voxel_down_sample(voxel), t.voxel_down_sample(voxel)
            for c in (s, t):
                c.estimate_covariances(o3d.geometry.KDTreeSearchParamKNN(20))
            r = reg.registration_generalized_icp(
                s,
                t,
                d,
                np.eye(4),
                reg.TransformationEstimationForGeneralizedICP(),
                reg.ICPConvergenceCriteria(1e-6, 1e-6, 50),
            )
            return np.asarray(r.transformation)

        entries.append(("Open3D registration_generalized_icp", open3d))
    return entries


def run_gicp(args: argparse.Namespace, rf: Any, sg: Any, o3d: Any) -> list[str]:
    pairs = []
    lidar_dir = Path(args.lidar_dir) if args.lidar_dir else None
    if "lidar" in args.gicp_pairs and lidar_dir and (lidar_dir / "source.ply").exists():
        pairs.append((lidar_pair(lidar_dir), 0.25))
    if "terrain" in args.gicp_pairs:
        pairs.append((C.terrain_pair(100_000), 0.0))
    out = ["| case | library | time | rot err (deg) | trans err (mm) |", "|---|---|---:|---:|---:|"]
    if o3d is not None:
        o3d.utility.set_max_threads(args.threads)
    for pair, voxel in pairs:
        label = f"{pair.name} ({'0.25 m voxels' if voxel else 'full resolution'})"
        for lib, fn in gicp_entries(pair, voxel, args.threads, sg, o3d, rf):
            t, m = block(fn, args.repeats)
            rot, tr = C.transform_error(m, pair.t_target_source)
            out.append(f"| {label} | {lib} | {t * 1e3:.1f} ms | {rot:.4f} | {tr * 1e3:.2f} |")
    return out


# --- point-to-plane and 1-NN at 100k-1M ----------------------------------------------------


def run_kernels(args: argparse.Namespace, rf: Any, o3d: Any) -> list[str]:
    from scipy.spatial import cKDTree

    out = [
        "| case | library | time | speed-up | rot err (deg) | trans err (mm) |",
        "|---|---|---:|---:|---:|---:|",
    ]
    if o3d is not None:
        o3d.utility.set_max_threads(args.threads)
    for n in args.sizes:
        pair = C.terrain_pair(n)
        d = pair.max_correspondence_distance

        def ours() -> np.ndarray:
            return rf.icp(
                pair.source,
                pair.target,
                max_correspondence_distance=d,
                max_iterations=20,
                relative_rmse=0.0,
                relative_rotation=0.0,
                relative_translation=0.0,
                num_threads=args.threads,
            ).t_target_source

        res = {"rangefuse": block(ours, args.repeats)}
        if o3d is not None:

            def theirs() -> np.ndarray:
                reg = o3d.pipelines.registration
                s = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pair.source))
                t = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pair.target))
                t.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
                r = reg.registration_icp(
                    s,
                    t,
                    d,
                    np.eye(4),
                    reg.TransformationEstimationPointToPlane(),
                    reg.ICPConvergenceCriteria(0.0, 0.0, 20),
                )
                return np.asarray(r.transformation)

            res["Open3D"] = block(theirs, args.repeats)
        base = res["rangefuse"][0]
        for lib, (t, m) in res.items():
            rot, tr = C.transform_error(m, pair.t_target_source)
            out.append(
                f"| point-to-plane, 20 iterations, {pair.name} | {lib} | {t * 1e3:.0f} ms "
                f"| {t / base:.2f}x | {rot:.4f} | {tr * 1e3:.3f} |"
            )
        q = pair.source

        def rf_nn() -> np.ndarray:
            return rf.KdTree(pair.target).query(q, 1, num_threads=args.threads)[0]

        def sp_nn() -> np.ndarray:
            return cKDTree(pair.target).query(q, k=1, workers=args.threads)[0]

        a = block(rf_nn, args.repeats)
        b = block(sp_nn, args.repeats)
        same = np.allclose(np.ravel(a[1]), np.ravel(b[1]))
        out.append(
            f"| 1-NN (build + {len(q)} queries), {pair.name} | rangefuse KdTree "
            f"| {a[0] * 1e3:.0f} ms | 1x | same distances: {same} | |"
        )
        out.append(
            f"| 1-NN (build + {len(q)} queries), {pair.name} | scipy cKDTree "
            f"| {b[0] * 1e3:.0f} ms | {b[0] / a[0]:.2f}x | | |"
        )
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", nargs="+", default=["register", "gicp", "kernels"])
    p.add_argument("--bunny-dir", default=str(C.DATA))
    p.add_argument("--lidar-dir", default="")
    p.add_argument("--rotations", type=int, default=3, help="random rotations per bunny pair")
    p.add_argument("--seed", type=int, default=20261221)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    p.add_argument(
        "--gicp-pairs", nargs="+", choices=["lidar", "terrain"], default=["lidar", "terrain"]
    )
    p.add_argument("--clock", choices=["wall", "cpu"], default="wall")
    p.add_argument(
        "--alternate",
        action="store_true",
        help="register: call rangefuse and Open3D in turn instead of in blocks",
    )
    args = p.parse_args(argv)
    global CLOCK
    CLOCK = time.process_time if args.clock == "cpu" else time.perf_counter
    import rangefuse as rf

    o3d, why_o3d = C.optional_import("open3d")
    sg, why_sg = C.optional_import("small_gicp")
    print(C.machine_line(args.threads) + f"; clock={args.clock}")
    for why in (why_o3d, why_sg):
        if why:
            print(f"note: {why}")
    if "register" in args.only:
        print("\n### register vs Open3D FPFH + RANSAC + ICP (bunny)\n")
        print("\n".join(run_register(args, rf, o3d)), flush=True)
    if "gicp" in args.only:
        print("\n### GICP\n")
        print("\n".join(run_gicp(args, rf, sg, o3d)), flush=True)
    if "kernels" in args.only:
        print("\n### point-to-plane ICP and 1-NN\n")
        print("\n".join(run_kernels(args, rf, o3d)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
