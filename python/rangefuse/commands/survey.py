"""`rangefuse survey`: a site of many pairs fused on Dask and stitched by tiles."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

NAME = "survey"
HELP = "fuse a site of many Kinect + laser pairs on Dask and build its surface by tiles"
DESCRIPTION = """\
Fuse every pair of PAIRS.csv (columns kinect, laser, and optionally name, pose, units) as one
Dask task, place the pairs in the site frame (the given poses, or a registration chain of
consecutive pairs closed by a pose-graph adjustment over the other overlaps), and build the
site surface per x-y tile with a halo, each triangle owned by exactly one tile.

Outputs in --out, all or nothing: tiles/tile_<ix>_<iy>.ply (site frame, metres), index.json
(each tile's bounds, origin, counts, source pairs), mesh.ply (the tiles welded, when it fits:
--max-merged-triangles), report.json (per-pair trust and timings, the placement, each tile).

Runs on a LocalCluster of --workers processes (default: the CPUs), or on a running scheduler
(--scheduler tcp://HOST:8786; inputs and --out on a file system the workers share), or with
--workers 0 serially without Dask. A pair failing its trust check is reported and left out.
--simulated simulates a site with ground truth and surveys it: its report gives the errors.
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--pairs", metavar="PAIRS.csv", help="the pairs file")
    src.add_argument(
        "--simulated",
        action="store_true",
        help="simulate a site of overlapping pairs and survey it",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    run = p.add_mutually_exclusive_group()
    run.add_argument(
        "--workers", type=int, metavar="N", help="LocalCluster worker processes (0: serial)"
    )
    run.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler (tcp://HOST:8786)")
    g = p.add_argument_group("site settings")
    g.add_argument("--tile", type=float, metavar="M", help="tile side, metres (default 1.0)")
    g.add_argument("--halo", type=float, metavar="M", help="tile halo, metres (default 0.05)")
    g.add_argument(
        "--max-merged-triangles", type=int, metavar="N",
        help="write mesh.ply only up to this many triangles (default 20000000; 0: never)",
    )  # fmt: skip
    g.add_argument(
        "--config", metavar="FILE", help="the fusion's TOML settings (rangefuse dump-config fuse)"
    )
    s = p.add_argument_group("--simulated")
    s.add_argument("--n-pairs", type=int, default=6, metavar="N", help="pairs (default 6)")
    s.add_argument("--seed", type=int, default=0, help="the site's seed (default 0)")
    s.add_argument(
        "--with-poses", action="store_true", help="give the true poses instead of chaining"
    )


def _config(args: argparse.Namespace):
    from ..fusion import FusionConfig
    from ..surveys import SurveyConfig

    over = {}
    if args.tile is not None:
        over["tile_m"] = args.tile
    if args.halo is not None:
        over["halo_m"] = args.halo
    if args.max_merged_triangles is not None:
        over["max_merged_triangles"] = args.max_merged_triangles
    fusion = FusionConfig.load(args.config) if args.config else FusionConfig()
    return SurveyConfig(fusion=fusion, **over)


def run(args: argparse.Namespace) -> int:
    from ..errors import InvalidInputError
    from ..outputs import check_output_folder
    from ..surveys import simulated_site, survey, write_site

    check_output_folder(args.out)
    cfg = _config(args)
    if args.simulated and args.n_pairs < 1:
        raise InvalidInputError(f"`--n-pairs` must be >= 1, got {args.n_pairs}")
    with tempfile.TemporaryDirectory(prefix="rangefuse-site-") as tmp:
        truth = None
        pairs = args.pairs
        if args.simulated:
            if not args.quiet:
                sys.stderr.write(f"rangefuse survey: simulating a site of {args.n_pairs} pairs\n")
            truth = simulated_site(args.n_pairs, seed=args.seed)
            pairs = write_site(truth, Path(tmp), poses=args.with_poses)
        result = survey(
            pairs, args.out, cfg, workers=args.workers, scheduler=args.scheduler,
            progress=not args.quiet, truth=truth,
        )  # fmt: skip
    from ._output import emit_summary

    emit_summary(args, result.report, lambda: _summary(result), Path(args.out))
    return 0


def _summary(result) -> None:
    r = result.report["results"]
    site, mesh = r["site"], r["mesh"]
    lines = [
        f"pairs: {site['pairs_used']} of {site['pairs']} used ({r['placement']['method']} poses)",
    ]
    for p in r["pairs"]:
        if not p["used"]:
            lines.append(f"  left out: {p['name']}: {p['status']}: {'; '.join(p['reasons'])}")
    lines.append(f"tiles: {site['tiles']}, {site['triangles']} triangles "
                 f"({site['uncertified_triangles']} uncertified left out)")  # fmt: skip
    if mesh.get("written"):
        lines.append(f"merged mesh: {mesh['vertices']} vertices, {mesh['triangles']} triangles, "
                     f"{mesh['nonmanifold_edges']} edges of more than two triangles")  # fmt: skip
    truth = r.get("truth")
    if truth:
        s = truth["surface"]["all"]
        lines.append(f"vs truth: surface RMS {s.get('rms_mm', float('nan')):.2f} mm, p95 "
                     f"{s.get('p95_abs_mm', float('nan')):.2f} mm; worst pose "
                     f"{truth['poses']['max_translation_mm']:.2f} mm")  # fmt: skip
    t = result.report["timings_s"]
    lines.append("time: " + ", ".join(f"{k} {v:.1f} s" for k, v in t.items()))
    lines.append(f"outputs: {result.out}/")
    sys.stdout.write("\n".join(lines) + "\n")
