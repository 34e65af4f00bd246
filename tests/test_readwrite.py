"""rangefuse.io.read / write: one pair for every format, the format from the suffix and what is
written from the data; and the range-grid PLY path of read_points against plyfile's reading."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rangefuse
from rangefuse import io as rio
from rangefuse.errors import FileFormatError, InvalidInputError

DATA = Path(__file__).resolve().parent / "data"


def _cloud(n: int = 150, seed: int = 3) -> rio.PointCloud:
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    fields = {"rgb": rng.integers(0, 256, (n, 3)).astype(np.uint8), "normals": normals}
    return rio.PointCloud(rng.uniform(-2, 2, (n, 3)), fields, units="mm")


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz", ".csv", ".npz", ".las", ".laz"])
def test_points_round_trip_every_point_format(tmp_path, suffix):
    if suffix in (".las", ".laz"):
        pytest.importorskip("laspy")
    cloud = _cloud()
    if suffix in (".las", ".laz"):  # LAS has no normals: refused, not dropped (tested below)
        cloud.fields.pop("normals")
    path = rio.write(tmp_path / f"c{suffix}", cloud)
    back = rio.read(path)
    assert isinstance(back, rio.PointCloud) and len(back) == len(cloud)
    # LAS keeps coordinates on its integer grid (scale 0.001 of the unit); the others exactly
    atol = 1e-3 if suffix in (".las", ".laz") else 1e-6
    np.testing.assert_allclose(back.points, cloud.points, atol=atol)
    np.testing.assert_array_equal(back.fields["rgb"], cloud.fields["rgb"])
    if suffix not in (".las", ".laz"):
        np.testing.assert_allclose(back.fields["normals"], cloud.fields["normals"], atol=1e-6)
    if suffix in (".npz", ".las", ".laz"):  # the formats that declare units
        assert back.units == "mm"


def test_meshes_round_trip_and_a_ply_with_faces_reads_as_a_mesh(tmp_path):
    pts = np.random.default_rng(0).uniform(0, 1, (60, 3))
    mesh = rangefuse.delaunay_2_5d(pts)
    for suffix in (".ply", ".obj"):
        back = rio.read(rio.write(tmp_path / f"m{suffix}", mesh))
        assert isinstance(back, rio.MeshData)
        np.testing.assert_allclose(back.vertices, mesh.vertices, rtol=1e-8)
        np.testing.assert_array_equal(back.triangles, mesh.triangles)
    trimesh = pytest.importorskip("trimesh")
    tm = trimesh.Trimesh(mesh.vertices, mesh.triangles, process=False)
    back = rio.read(rio.write(tmp_path / "t.ply", tm))
    np.testing.assert_array_equal(back.triangles, mesh.triangles)


def test_depth_images_both_ways(tmp_path):
    mm = np.arange(12, dtype=np.uint16).reshape(3, 4) * 250 + 500
    for suffix in (".png", ".tif"):
        depth = rio.read(rio.write(tmp_path / f"d{suffix}", mm))
        np.testing.assert_allclose(depth, mm / 1000.0)  # millimetres by default, in metres
    metres = mm / 1000.0
    np.testing.assert_allclose(rio.read(rio.write(tmp_path / "d.npy", metres)), metres)
    with pytest.raises(InvalidInputError, match="uint8 or uint16"):
        rio.write(tmp_path / "bad.png", metres)


def test_open3d_cloud_written_with_its_colours_and_normals(tmp_path):
    o3d = pytest.importorskip("open3d")
    cloud = _cloud()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points))
    pc.colors = o3d.utility.Vector3dVector(cloud.fields["rgb"] / 255.0)
    pc.normals = o3d.utility.Vector3dVector(cloud.fields["normals"])
    back = rio.read(rio.write(tmp_path / "o.ply", pc))
    np.testing.assert_array_equal(back.fields["rgb"], cloud.fields["rgb"])
    np.testing.assert_allclose(back.fields["normals"], cloud.fields["normals"], atol=1e-6)


def test_what_a_format_cannot_hold_is_refused(tmp_path):
    cloud, mesh = _cloud(), rangefuse.delaunay_2_5d(np.random.default_rng(1).uniform(0, 1, (30, 3)))
    cases = [("m.pcd", mesh, "mesh"), ("p.obj", cloud, "OBJ"), ("p.ptx", cloud, "read only"),
             ("p.e57", cloud, "read only")]  # fmt: skip
    for name, data, words in cases:
        path = tmp_path / name
        with pytest.raises(InvalidInputError, match=words):
            rio.write(path, data)
        assert not path.exists()
    with pytest.raises(InvalidInputError, match="normals"):
        rio.write(tmp_path / "p.las", cloud)
    (tmp_path / "x.abc").write_text("1 2 3\n")
    with pytest.raises(FileFormatError, match="unknown format"):
        rio.read(tmp_path / "x.abc")


def test_range_grid_ply_reads_as_plyfile_reads_it(monkeypatch):
    fast = rio.read_points(DATA / "bun000.ply")
    monkeypatch.setattr(rio, "_read_range_grid_ply", lambda path, head: None)
    slow = rio.read_points(DATA / "bun000.ply")  # through plyfile
    assert fast.grid_shape == slow.grid_shape == (400, 512)
    np.testing.assert_array_equal(fast.points, slow.points)
    np.testing.assert_array_equal(fast.pixel_index, slow.pixel_index)
    assert sorted(fast.fields) == sorted(slow.fields)
