"""The survey: :func:`survey` fuses every pair as one task, places the pairs, builds the site
surface tile by tile and writes it all-or-nothing.

Stages (each a set of tasks on the runner; the driver holds only the tasks' small records):

1. ``fuse``: one task per pair (:func:`~rangefuse.surveys.tasks.fuse_pair`); its fused points
   go to a scratch file under the staging folder;
2. ``place``: the given poses, or the registration chain and the pose graph
   (:mod:`~rangefuse.surveys.chain`);
3. ``tiles``: one task per x-y tile (:func:`~rangefuse.surveys.tiles.build_tile`), reading the
   pairs that meet its box one at a time and writing the tile's PLY;
4. ``stitch``: the tiles welded into ``mesh.ply`` when the site is small enough, and the union
   checked (no edge of more than two triangles, no triangle twice);
5. ``index.json`` and ``report.json``, then the commit into ``out``
   (:class:`rangefuse.outputs.OutputFolder`).

On a remote cluster, the inputs and the output folder's parent must be on a file system every
worker sees under the same paths (the tasks read and write files there, not through the
scheduler).
"""

from __future__ import annotations

import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Union

import numpy as np

from ..errors import InvalidTypeError
from ..io import PathLike, write_mesh
from ..outputs import OutputFolder, check_output_folder
from ..report import Report, write_json
from .chain import Placement, footprint, place_pairs
from .config import SurveyConfig
from .pairs import PairSpec, read_pairs
from .runner import SerialRunner, open_runner
from .stitch import edge_report, read_tile, weld
from .tasks import TRUSTED, PairOutcome, fuse_pair
from .tiles import TileOutcome, TileSpec, build_tile, tile_keys

INDEX = "index.json"
MERGED = "mesh.ply"


@dataclass
class SurveyResult:
    """What :func:`survey` did (the files are in ``out``).

    Attributes
    ----------
    out : Path
    report : dict
        The ``report.json`` written.
    pairs : list of PairOutcome
    placement : Placement
    tiles : list of TileOutcome
        Paths point into ``out`` after the commit.
    """

    out: Path
    report: Dict[str, Any]
    pairs: List[PairOutcome]
    placement: Placement
    tiles: List[TileOutcome]


def _tile_name(key) -> str:
    return f"tiles/tile_{key[0]:+05d}_{key[1]:+05d}.ply"


def _tile_specs(
    outcomes: Sequence[PairOutcome], placement: Placement, cfg: SurveyConfig, stage: Path
) -> List[TileSpec]:
    """The tiles meeting any placed pair's footprint, each with the pairs meeting its box."""
    placed = [o for o in outcomes if o.status == TRUSTED and o.index in placement.t_site_ground]
    feet = {o.index: footprint(o.bounds, placement.t_site_ground[o.index]) for o in placed}
    specs = []
    mel = cfg.fusion.surface.max_edge_length_m
    for key in tile_keys(list(feet.values()), cfg.tile_m):
        probe = TileSpec(key, cfg.tile_m, cfg.halo_m, cfg.cell_m, [], mel, "")
        bx0, by0, bx1, by1 = probe.box
        sources = [
            (o.index, o.path, placement.t_site_ground[o.index].tolist())
            for o in placed
            if feet[o.index][0] < bx1 and feet[o.index][2] >= bx0
            and feet[o.index][1] < by1 and feet[o.index][3] >= by0
        ]  # fmt: skip
        if sources:
            specs.append(TileSpec(key, cfg.tile_m, cfg.halo_m, cfg.cell_m, sources, mel,
                                  str(stage / _tile_name(key))))  # fmt: skip
    return specs


def _stitch(tiles: Sequence[TileOutcome], cfg: SurveyConfig, stage: Path) -> Dict[str, Any]:
    """Write the merged mesh when it fits (``max_merged_triangles``) and check the union."""
    total = sum(t.triangles for t in tiles)
    if total == 0 or total > cfg.max_merged_triangles:
        why = "no triangles" if total == 0 else (
            f"{total} triangles, more than max_merged_triangles = {cfg.max_merged_triangles}"
        )  # fmt: skip
        return {"written": False, "why": why, "triangles": total}
    v, t, pair, src = weld([read_tile(Path(x.path)) for x in tiles if x.triangles])
    write_mesh(stage / MERGED, v, t, vertex_fields={"pair": pair, "source": src},
               comments=["units: m", "frame: site"])  # fmt: skip
    return {"written": True, "file": MERGED, "vertices": int(len(v)), "triangles": int(len(t)),
            **edge_report(t)}  # fmt: skip


def _as_specs(pairs: Union[PathLike, Sequence[PairSpec]]) -> List[PairSpec]:
    if isinstance(pairs, (str, Path)):
        return read_pairs(pairs)
    specs = list(pairs)
    if not specs or not all(isinstance(s, PairSpec) for s in specs):
        raise InvalidTypeError("`pairs` must be a pairs file or a non-empty list of PairSpec")
    return specs


def survey(
    pairs: Union[PathLike, Sequence[PairSpec]],
    out: PathLike,
    config: Optional[SurveyConfig] = None,
    *,
    workers: Optional[int] = None,
    scheduler: Optional[str] = None,
    client: Any = None,
    progress: bool = False,
    truth: Any = None,
) -> SurveyResult:
    """Fuse a site of Kinect + laser pairs on Dask and build its surface by tiles.

    Parameters
    ----------
    pairs : path or list of PairSpec
        The pairs file (see :mod:`rangefuse.surveys.pairs`) or its rows.
    out : path
        The output folder: ``tiles/tile_<ix>_<iy>.ply`` (site frame, metres, per-vertex
        ``pair`` and ``source``), ``index.json`` (each tile's bounds, origin, counts, pairs),
        ``mesh.ply`` (the tiles welded, when at most ``config.max_merged_triangles``), and
        ``report.json``; all or nothing.
    config : SurveyConfig, optional
    workers : int, optional
        Worker processes of a ``LocalCluster`` (default: the CPUs); 0 runs serially in this
        process without Dask.
    scheduler : str, optional
        A running Dask scheduler's address (``tcp://host:8786``) instead of a LocalCluster.
    client : distributed.Client, optional
        A client to use as it is (neither opened nor closed here).
    progress : bool
        Print the dashboard's address and show a progress bar per stage (stderr).
    truth : SimulatedSite, optional
        A simulated site's truth: the report then gives the pose and surface errors.

    Returns
    -------
    SurveyResult

    Raises
    ------
    InvalidInputError, FileFormatError
        A bad pairs file, a missing input, a bad option.
    MissingDependencyError
        dask.distributed is not installed (``pip install 'rangefuse[dask]'``).
    RangefuseError
        No pair could be fused and trusted (nothing would be written).
    """
    specs = _as_specs(pairs)
    cfg = config if config is not None else SurveyConfig()
    if not isinstance(cfg, SurveyConfig):
        raise InvalidTypeError(f"`config` must be a SurveyConfig, got {type(cfg).__name__}")
    out_p = check_output_folder(out)
    with open_runner(workers, scheduler, client, progress) as runner:
        if progress and runner.dashboard:
            sys.stderr.write(f"rangefuse survey: Dask dashboard at {runner.dashboard}\n")
        fusion_cfg = cfg.fusion
        if fusion_cfg.num_threads is None and not isinstance(runner, SerialRunner):
            fusion_cfg = fusion_cfg.replace(num_threads=1)  # one thread per worker process
        with OutputFolder(out_p) as folder:
            scratch = folder.stage / ".scratch"
            try:
                result = _run(specs, cfg, fusion_cfg, runner, folder, scratch, truth)
            finally:
                shutil.rmtree(scratch, ignore_errors=True)
    for t in result.tiles:
        t.path = str(folder.final(t.path))
    return result


def _run(specs, cfg, fusion_cfg, runner, folder, scratch, truth) -> SurveyResult:
    from ..errors import RangefuseError

    timings: Dict[str, float] = {}
    t0 = time.perf_counter()
    outcomes = runner.map(fuse_pair, [(s, fusion_cfg, str(scratch)) for s in specs], "fuse")
    timings["fuse"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    placement = place_pairs(
        specs, outcomes, runner, voxel_m=cfg.register_voxel_m, min_overlap=cfg.min_overlap,
        max_loop_disagreement_m=cfg.max_loop_disagreement_m,
    )  # fmt: skip
    timings["place"] = time.perf_counter() - t1
    if not placement.t_site_ground:
        lines = [f"{o.name}: {o.status}: {'; '.join(o.reasons)}" for o in outcomes]
        raise RangefuseError("no pair was fused and trusted; nothing written:\n" + "\n".join(lines))
    t2 = time.perf_counter()
    specs_t = _tile_specs(outcomes, placement, cfg, folder.stage)
    tiles = runner.map(build_tile, [(t,) for t in specs_t], "tiles")
    timings["tiles"] = time.perf_counter() - t2
    t3 = time.perf_counter()
    merged = _stitch(tiles, cfg, folder.stage)
    timings["stitch"] = time.perf_counter() - t3
    for t in tiles:
        t.path = str(Path(t.path).relative_to(folder.stage).as_posix())
    write_json(folder.stage / INDEX, _index(tiles, cfg))
    for t in tiles:
        t.path = str(folder.stage / t.path)
    rep = _report(specs, outcomes, placement, tiles, merged, cfg, runner, timings, truth)
    rep.write(folder.stage / "report.json")
    return SurveyResult(folder.out, rep.to_dict(), list(outcomes), placement, list(tiles))


def _index(tiles: Sequence[TileOutcome], cfg: SurveyConfig) -> Dict[str, Any]:
    return {
        "frame": "site", "units": "m", "tile_m": cfg.tile_m, "halo_m": cfg.halo_m,
        "cell_m": cfg.cell_m,
        "tiles": [{
            "key": list(t.key), "file": t.path, "origin": list(t.core[:2]), "bounds": list(t.core),
            "box": list(t.box), "vertices": t.vertices, "triangles": t.triangles,
            "points": t.points, "uncertified_triangles": t.uncertified, "pairs": t.pairs,
        } for t in tiles],
    }  # fmt: skip


def _pair_entry(s: PairSpec, o: PairOutcome, placement: Placement) -> Dict[str, Any]:
    t = placement.t_site_ground.get(o.index)
    status = o.status
    if status == TRUSTED and t is None:
        status = "unplaced"
    entry = asdict(o)
    entry.pop("path")
    entry.update(status=status, used=t is not None, kinect=str(s.kinect), laser=str(s.laser))
    if t is not None:
        entry["t_site_kinect"] = (t @ np.asarray(o.t_ground_kinect)).tolist()
    return entry


def _report(specs, outcomes, placement, tiles, merged, cfg, runner, timings, truth) -> Report:
    rep = Report("survey", parameters=cfg.to_dict())
    pairs = [_pair_entry(specs[o.index], o, placement) for o in outcomes]
    left = [p["name"] for p in pairs if not p["used"]]
    rep.results = {
        "pairs": pairs,
        "placement": {"method": placement.method, "edges": placement.edges,
                      "adjustment": placement.adjustment, "unplaced": placement.unplaced},
        "tiles": [{"key": list(t.key), "origin": list(t.core[:2]), "file": str(Path(t.path).name),
                   "triangles": t.triangles, "uncertified_triangles": t.uncertified,
                   "seconds": t.seconds, "peak_rss_mb": t.peak_rss_mb} for t in tiles],
        "mesh": merged,
        "site": {"pairs": len(specs), "pairs_used": len(specs) - len(left), "tiles": len(tiles),
                 "triangles": sum(t.triangles for t in tiles),
                 "uncertified_triangles": sum(t.uncertified for t in tiles)},
        "cluster": {"runner": runner.description, "workers": runner.workers,
                    "dashboard": runner.dashboard},
        "peak_rss_mb": {"fuse_max": max((o.peak_rss_mb for o in outcomes), default=0.0),
                        "tiles_max": max((t.peak_rss_mb for t in tiles), default=0.0)},
    }  # fmt: skip
    rep.timings_s = dict(timings)
    rep.trust = {"trusted": not left, "left_out": left,
                 "reasons": [f"{p['name']}: {p['status']}: {'; '.join(p['reasons'])}"
                             for p in pairs if not p["used"]]}  # fmt: skip
    if truth is not None:
        rep.results["truth"] = _truth(truth, placement, outcomes, tiles)
    return rep


def _truth(truth, placement, outcomes, tiles) -> Dict[str, Any]:
    from .truth import pose_errors, surface_error

    by = {o.index: o for o in outcomes}
    t_site_kinect = {i: t @ np.asarray(by[i].t_ground_kinect)
                     for i, t in placement.t_site_ground.items()}  # fmt: skip
    root = min(t_site_kinect)
    poses = pose_errors(t_site_kinect, truth.t_world_kinect, root)
    surf = surface_error(tiles, truth.scene, poses["t_world_site"])
    poses["t_world_site"] = poses["t_world_site"].tolist()
    return {"poses": poses, "surface": surf, "bad_pairs": list(truth.bad)}


__all__ = ["INDEX", "MERGED", "SurveyResult", "survey"]
