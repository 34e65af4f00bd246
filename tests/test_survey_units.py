"""The survey's parts that need no fusion: the pairs file's checks, LAS/LAZ read in chunks, the
pose graph, the tiles' ownership rule on a flat grid (co-circular everywhere), the command's
errors."""

from __future__ import annotations

import numpy as np
import pytest
from rangefuse.cli import main
from rangefuse.errors import FileFormatError, InvalidInputError
from rangefuse.io import write_points
from rangefuse.surveys.inputs import read_las_chunked
from rangefuse.surveys.pairs import format_pose, read_pairs
from rangefuse.surveys.posegraph import Edge, adjust, exp6, initial_poses, log6
from rangefuse.surveys.stitch import edge_report, read_tile, weld
from rangefuse.surveys.tiles import TileSpec, build_tile


def _inputs(tmp_path):
    pts = np.random.default_rng(0).normal(size=(200, 3))
    for name in ("k.ply", "l.ply"):
        write_points(tmp_path / name, pts)


@pytest.mark.parametrize(
    ("text", "error", "words"),
    [
        ("kinect\nk.ply\n", FileFormatError, "missing: laser"),
        ("kinect,laser,colour\nk.ply,l.ply,red\n", FileFormatError, "unknown column"),
        ("kinect,laser\nk.ply,nope.ply\n", InvalidInputError, "nope.ply: no such file"),
        ("kinect,laser\n", FileFormatError, "no pairs"),
        ("kinect,laser,pose\nk.ply,l.ply,1 2 3\n", FileFormatError, "16 finite numbers"),
        ("kinect,laser,pose\nk.ply,l.ply,\nk.ply,l.ply,EYE\n", FileFormatError, "some rows only"),
        ("name,kinect,laser\na,k.ply,l.ply\na,k.ply,l.ply\n", FileFormatError, "duplicate"),
        ("kinect,laser,units\nk.ply,l.ply,furlong\n", FileFormatError, "units"),
    ],
)
def test_bad_pairs_files_are_refused_by_name(tmp_path, text, error, words) -> None:
    _inputs(tmp_path)
    p = tmp_path / "pairs.csv"
    p.write_text(text.replace("EYE", format_pose(np.eye(4))))
    with pytest.raises(error, match=words) as info:
        read_pairs(p)
    assert str(p) in str(info.value)


def test_pairs_file_with_poses(tmp_path) -> None:
    _inputs(tmp_path)
    t = np.eye(4)
    t[:3, 3] = [1.0, 2.0, 0.5]
    (tmp_path / "pairs.csv").write_text(f"kinect,laser,pose\nk.ply,l.ply,{format_pose(t)}\n")
    (spec,) = read_pairs(tmp_path / "pairs.csv")
    assert spec.name == "pair-0" and spec.kinect == tmp_path / "k.ply"
    np.testing.assert_array_equal(spec.pose, t)


def test_las_in_chunks_equals_the_whole_read(tmp_path) -> None:
    pytest.importorskip("laspy")
    from rangefuse.io import read_points

    pts = np.random.default_rng(1).uniform(-5, 5, (2500, 3))
    write_points(tmp_path / "c.las", pts)
    chunked = read_las_chunked(tmp_path / "c.las", chunk_points=700)
    np.testing.assert_array_equal(chunked, read_points(tmp_path / "c.las").points)
    np.testing.assert_allclose(chunked, pts, atol=1e-3)


def test_pose_graph_closes_a_loop() -> None:
    """Four poses around a square, measured with a drift on one edge: the adjustment spreads
    it, and a chain alone keeps its exact composition."""
    rng = np.random.default_rng(2)
    truth = {k: exp6(np.array([[0, 0, 0.3 * k, np.cos(k), np.sin(k), 0]]))[0] for k in range(4)}
    edges = []
    for i, j in ((0, 1), (1, 2), (2, 3), (3, 0)):
        z = np.linalg.inv(truth[i]) @ truth[j]
        noise = exp6(rng.normal(0, [1e-3] * 3 + [2e-3] * 3)[None])[0]
        edges.append(Edge(i, j, z @ noise, 1e4, 1e6))
    chain = initial_poses([0, 1, 2, 3], edges[:3])
    assert adjust(chain, edges[:3], 0).cost_after < 1e-20
    adj = adjust(chain, edges, 0)
    assert adj.cost_after < adj.cost_before

    def err(poses):
        return max(np.linalg.norm(log6((np.linalg.inv(truth[k]) @ poses[k])[None])[0, 3:])
                   for k in poses)  # fmt: skip

    assert err(adj.poses) < err(chain)


def test_a_flat_grid_stitches_without_overlaps(tmp_path) -> None:
    """Every square of a regular grid of equal heights is co-circular: two tiles meeting at a
    border must still keep one diagonal of each square, once."""
    g = np.mgrid[0:0.6:0.004, 0:0.3:0.004].reshape(2, -1).T
    pts = np.column_stack([g, np.zeros(len(g))])
    path = tmp_path / "pair.npz"
    np.savez(path, points=pts, sigma_m=np.full(len(g), 1e-3), source=np.zeros(len(g), np.uint8))
    src = [(0, str(path), np.eye(4).tolist())]
    parts = []
    for ix in (0, 1):
        spec = TileSpec((ix, 0), 0.3, 0.03, 0.01, src, 0.006, str(tmp_path / f"t{ix}.ply"))
        parts.append(read_tile(build_tile(spec).path))
    v, t, _, _ = weld(parts)
    rep = edge_report(t)
    assert rep["nonmanifold_edges"] == 0 and rep["duplicate_triangles"] == 0
    rows = 150 * 75  # grid nodes
    assert len(v) == rows and len(t) == 2 * 149 * 74  # every square: two triangles


def test_command_errors_name_the_option(tmp_path, capsys) -> None:
    assert main(["survey", "--pairs", str(tmp_path / "none.csv"), "--out", str(tmp_path)]) == 2
    assert "--pairs" in capsys.readouterr().err
    _inputs(tmp_path)
    (tmp_path / "p.csv").write_text("kinect,laser\nk.ply,l.ply\n")
    code = main(["survey", "--pairs", str(tmp_path / "p.csv"), "--out", str(tmp_path / "o"),
                 "--halo", "0.055"])  # fmt: skip
    assert code == 2 and "halo_m" in capsys.readouterr().err
