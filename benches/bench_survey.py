"""Surveys on Dask: the speed-up of 2 workers over 1, and each worker's peak memory as the site
grows.

A simulated site (``rangefuse.surveys.simulated_site``, true poses given, so that every pair is
one fusion task and every tile one tile task) is surveyed on a LocalCluster of 1 and of 2 worker
processes (one thread each); then sites of growing size on 2 workers. Peak memory is each task's
worker process's peak resident size (``ru_maxrss``) at the task's end, the largest over the
tasks: it includes the interpreter and the imported libraries (about 150 MB).

    nice python benches/bench_survey.py                      # sizes 4 8 16, speed-up on 4
    nice python benches/bench_survey.py --sizes 4 8 --speedup-pairs 4
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from rangefuse.surveys import SurveyConfig, simulated_site, survey, write_site


def _run(pairs: Path, out: Path, workers: int) -> dict:
    t0 = time.perf_counter()
    r = survey(pairs, out, SurveyConfig(), workers=workers)
    res = r.report["results"]
    return {
        "seconds": time.perf_counter() - t0,
        "used": res["site"]["pairs_used"],
        "tiles": res["site"]["tiles"],
        "triangles": res["site"]["triangles"],
        "fuse_peak_mb": res["peak_rss_mb"]["fuse_max"],
        "tile_peak_mb": res["peak_rss_mb"]["tiles_max"],
        "stages": r.report["timings_s"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[4, 8, 16])
    ap.add_argument("--speedup-pairs", type=int, default=4)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        sites = {}
        for n in sorted({*args.sizes, args.speedup_pairs}):
            sites[n] = write_site(simulated_site(n, seed=5), root / f"in{n}", poses=True)
        n = args.speedup_pairs
        one = _run(sites[n], root / "w1", 1)
        two = _run(sites[n], root / "w2", 2)
        print(f"speed-up, {n} pairs: 1 worker {one['seconds']:.1f} s, 2 workers "
              f"{two['seconds']:.1f} s: {one['seconds'] / two['seconds']:.2f}x "
              f"(stages 1: {one['stages']}, 2: {two['stages']})")  # fmt: skip
        print(
            "pairs | used | tiles | triangles | seconds (2 workers) | peak MB fuse | peak MB tile"
        )
        for n in args.sizes:
            r = two if n == args.speedup_pairs else _run(sites[n], root / f"s{n}", 2)
            print(f"{n} | {r['used']} | {r['tiles']} | {r['triangles']} | {r['seconds']:.1f} | "
                  f"{r['fuse_peak_mb']:.0f} | {r['tile_peak_mb']:.0f}")  # fmt: skip


if __name__ == "__main__":
    main()
