"""The survey's tiles: on a simulated site of six overlapping fused pairs, tiles built on a
Dask cluster are identical to tiles built serially, and the stitched tiles are the site's
untiled triangulation: no triangle twice, none missing along the borders, every edge shared
by at most two triangles."""

from __future__ import annotations

import numpy as np
import pytest
from rangefuse.geometry import apply_transform, invert_transform
from rangefuse.surveys.chain import Placement
from rangefuse.surveys.config import SurveyConfig
from rangefuse.surveys.runner import DaskRunner
from rangefuse.surveys.site import _tile_specs
from rangefuse.surveys.stitch import edge_report, read_tile, weld
from rangefuse.surveys.tasks import TRUSTED, PairOutcome
from rangefuse.surveys.tiles import build_tile


def _height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A sandy ground with two boxes (metres)."""
    z = 0.004 * np.sin(7 * x) * np.cos(5 * y)
    z = np.where((np.abs(x - 1.1) < 0.06) & (np.abs(y - 0.95) < 0.08), 0.07, z)
    return np.where((np.abs(x - 0.65) < 0.05) & (np.abs(y - 1.2) < 0.05), 0.05, z)


def _site(tmp_path, n=6):
    """Six fused pairs (2 x 3 stops, half-overlapping), each in its own ground frame; the site
    lies in x, y > 0, so that one tile of 4 m at the origin holds all of it."""
    rng = np.random.default_rng(7)
    outcomes, poses = [], {}
    for k in range(n):
        r, c = divmod(k, 3)
        cx, cy = 1.0 + (c - 1) * 0.45, 1.0 + (r - 0.5) * 0.35
        g = np.mgrid[-0.4:0.4:0.005, -0.3:0.3:0.005].reshape(2, -1).T
        xy = g + [cx, cy] + rng.uniform(-0.002, 0.002, g.shape)
        site = np.column_stack([xy, _height(xy[:, 0], xy[:, 1]) + rng.normal(0, 0.001, len(xy))])
        yaw = rng.uniform(-0.3, 0.3)
        t = np.eye(4)
        t[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
        t[:3, 3] = [cx + 0.01, cy - 0.02, 0.0]
        ground = apply_transform(invert_transform(t), site)
        sigma = 0.001 + 0.002 * np.hypot(xy[:, 0] - cx, xy[:, 1] - cy)  # worse off-centre
        path = tmp_path / f"pair-{k}.npz"
        np.savez(path, points=ground, sigma_m=sigma, source=np.zeros(len(xy), np.uint8))
        lo, hi = ground[:, :2].min(0), ground[:, :2].max(0)
        outcomes.append(PairOutcome(k, f"p{k}", TRUSTED, [], str(path), np.eye(4).tolist(),
                                    (lo[0], lo[1], hi[0], hi[1]), len(xy)))  # fmt: skip
        poses[k] = t
    return outcomes, Placement(poses, "given")


def _keys(tiled, whole):
    """Each mesh's triangles as integer keys over the vertices of both (welded by exact
    coordinates), so that equal triangles have equal keys."""
    v, t, _, _ = weld([tiled, whole])
    n = len(v)
    split = len(tiled[1])
    s = np.sort(t, axis=1).astype(np.int64)
    k = (s[:, 0] * n + s[:, 1]) * n + s[:, 2]
    return k[:split], k[split:]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("site")
    outcomes, placement = _site(tmp)
    cfg = SurveyConfig(tile_m=0.3, halo_m=0.05, cell_m=0.01)
    serial = [build_tile(s) for s in _tile_specs(outcomes, placement, cfg, tmp / "serial")]
    distributed = pytest.importorskip("distributed")
    specs = _tile_specs(outcomes, placement, cfg, tmp / "dask")
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    )
    with cluster, distributed.Client(cluster) as client:
        dask = DaskRunner(client).map(build_tile, [(s,) for s in specs], "tiles")
    whole_cfg = SurveyConfig(tile_m=4.0, halo_m=0.05, cell_m=0.01)
    (whole_spec,) = [
        s for s in _tile_specs(outcomes, placement, whole_cfg, tmp / "whole") if s.key == (0, 0)
    ] or [None]
    return serial, dask, whole_spec, cfg


def test_distributed_tiles_equal_serial_tiles(built) -> None:
    serial, dask, _, _ = built
    assert len(serial) == len(dask) >= 9
    assert sum(a.triangles > 0 for a in serial) >= 9
    for a, b in zip(serial, dask):
        assert a.key == b.key and a.triangles == b.triangles
        with open(a.path, "rb") as fa, open(b.path, "rb") as fb:
            assert fa.read() == fb.read()


def test_stitched_tiles_are_the_untiled_triangulation(built) -> None:
    serial, _, whole_spec, _ = built
    tiled = weld([read_tile(t.path) for t in serial])
    rep = edge_report(tiled[1])
    assert rep["nonmanifold_edges"] == 0 and rep["max_triangles_per_edge"] == 2
    assert rep["duplicate_triangles"] == 0
    # The whole site as one tile (its box holds every point): the untiled triangulation.
    whole = read_tile(build_tile(whole_spec).path)
    k_tiled, k_whole = _keys(tiled, whole)
    assert len(np.unique(k_tiled)) == len(k_tiled)
    tiled_set, whole_set = set(k_tiled.tolist()), set(k_whole.tolist())
    tw = whole[1]
    uncertified = sum(x.uncertified for x in serial)
    assert not (tiled_set - whole_set), "a tile made a triangle the site's triangulation lacks"
    missing = whole_set - tiled_set
    assert len(missing) == uncertified, "triangles missing beyond those reported uncertified"
    assert uncertified <= 1e-4 * len(whole_set)
    if not missing:  # no gap anywhere: the same outline
        assert edge_report(tw)["boundary_edges"] == rep["boundary_edges"]
