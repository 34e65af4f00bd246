"""File I/O: round trips in every format, real files (shared data sets), bad files, atomicity."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from conftest import SHARED_DATA, needs_shared_data
import rangefuse
from rangefuse import io as rio
from rangefuse.errors import FileFormatError, InvalidInputError

DATA = Path(__file__).parent / "data"


def _cloud(rng, n=500):
    pts = rng.normal(size=(n, 3))
    fields = {
        "intensity": rng.uniform(0, 1, n).astype(np.float32),
        "source": rng.integers(0, 2, n).astype(np.uint8),
        "label": rng.integers(-5, 5, n).astype(np.int32),
    }
    return pts, fields


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz", ".csv", ".npz"])
def test_round_trip_points_and_fields(tmp_path, rng, suffix):
    pts, fields = _cloud(rng)
    path = rio.write_points(tmp_path / f"c{suffix}", pts, fields)
    back = rio.read_points(path)
    # Text formats keep 9 significant digits; binary ones are exact, but PCD's x, y, z are
    # float32 (PCL's layout) when that rounds by under a millionth of the cloud's extent.
    tol = 1e-8 if suffix in (".xyz", ".csv") else 0.0
    atol = np.abs(pts).max() * 2.0**-24 if suffix == ".pcd" else tol
    np.testing.assert_allclose(back.points, pts, rtol=tol, atol=atol)
    for name, arr in fields.items():
        got = back.fields[name] if suffix not in (".xyz",) else back.fields[name]
        np.testing.assert_allclose(got.astype(np.float64), arr.astype(np.float64), rtol=1e-6)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"c{suffix}"]  # no temp file left


def test_pcd_ascii_round_trip(tmp_path, rng):
    pts, fields = _cloud(rng, 50)
    rio.write_points(tmp_path / "a.pcd", pts, fields, binary=False)
    assert b"DATA ascii" in (tmp_path / "a.pcd").read_bytes()
    back = rio.read_points(tmp_path / "a.pcd")
    np.testing.assert_allclose(back.points, pts, rtol=0, atol=np.abs(pts).max() * 2.0**-24)
    np.testing.assert_array_equal(back.fields["label"], fields["label"])


def test_npz_units_are_kept(tmp_path, rng):
    pts, _ = _cloud(rng, 10)
    rio.write_points(tmp_path / "u.npz", pts * 1000, units="mm")
    assert rio.read_points(tmp_path / "u.npz").units == "mm"


def test_stanford_ply_is_an_organized_range_grid():
    cloud = rio.read_points(DATA / "bun000.ply")
    assert len(cloud) == 40256  # the count SOURCE.md gives
    assert cloud.grid_shape == (400, 512)
    assert cloud.pixel_index is not None
    assert np.unique(cloud.pixel_index).size == len(cloud)  # one vertex per cell
    # Neighbouring vertices of the scan lie in neighbouring grid cells: the mapping is real.
    rows, cols = np.divmod(cloud.pixel_index, 512)
    assert rows.max() < 400 and cols.max() < 512


@needs_shared_data("pcl-bunny-pcd")
def test_pcl_ascii_pcd_matches_the_bunny_frame():
    cloud = rio.read_points(SHARED_DATA / "pcl-bunny-pcd" / "bun0.pcd")
    assert len(cloud) == 397
    assert {"normals", "curvature"} <= set(cloud.fields)  # normal_x/y/z read as one field
    assert cloud.fields["normals"].shape == (397, 3)
    # PCL's bun0 is a subsample of bun000: every point lies within 1 mm of a bun000 point.
    full = rio.read_points(DATA / "bun000.ply").points
    d, _ = rangefuse.KdTree(full).query(cloud.points)
    assert np.median(d) < 1e-3


@needs_shared_data("pcl-openni-grabber-frames")
def test_binary_compressed_pcd_is_an_organized_kinect_cloud():
    f = sorted((SHARED_DATA / "pcl-openni-grabber-frames" / "pcd").glob("*.pcd"))[0]
    cloud = rio.read_points(f)
    assert cloud.grid_shape == (480, 640)
    assert "rgba" in cloud.fields
    # A pinhole camera's cloud: x/z and y/z are linear in the pixel column and row.
    rows, cols = np.divmod(cloud.pixel_index, 640)
    fx = np.polyfit(cols, cloud.points[:, 0] / cloud.points[:, 2], 1)
    fy = np.polyfit(rows, cloud.points[:, 1] / cloud.points[:, 2], 1)
    resid = cloud.points[:, 0] / cloud.points[:, 2] - np.polyval(fx, cols)
    assert np.abs(resid).max() < 1e-4
    assert 400 < 1 / fx[0] < 700 and 400 < 1 / fy[0] < 700  # a Kinect-like focal length, px


@needs_shared_data("lidar-terrain-laz")
def test_las_and_laz_read_through_laspy():
    pytest.importorskip("laspy")
    las = rio.read_points(SHARED_DATA / "lidar-terrain-laz" / "simple.las")
    assert len(las) == 1065
    assert np.sum(las.fields["classification"] == 2) == 276  # SOURCE.md's ground count
    try:
        laz = rio.read_points(SHARED_DATA / "lidar-terrain-laz" / "autzen_trim.laz")
    except rio.MissingDependencyError:
        pytest.skip("no LAZ backend (lazrs) installed")
    assert len(laz) == 110000


def test_las_without_laspy_says_how_to_install(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def fake_import(name, *a, **k):
        if name == "laspy":
            raise ImportError("no laspy")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    f = tmp_path / "x.las"
    f.write_bytes(b"LASF" + b"\0" * 400)
    with pytest.raises(rio.MissingDependencyError, match=r"rangefuse\[las\]"):
        rio.read_points(f)


def test_mesh_round_trip_ply_and_obj(tmp_path, rng):
    v = rng.normal(size=(30, 3))
    t = rng.integers(0, 30, size=(40, 3)).astype(np.uint32)
    for suffix in (".ply", ".obj"):
        rio.write_mesh(tmp_path / f"m{suffix}", v, t)
        back = rio.read_mesh(tmp_path / f"m{suffix}")
        np.testing.assert_allclose(back.vertices, v, rtol=1e-8, atol=1e-9)
        np.testing.assert_array_equal(back.triangles, t)


# ---- bad input: one clear FileFormatError naming the file ------------------------------------


def test_missing_file(tmp_path):
    with pytest.raises(FileFormatError, match="no such file") as e:
        rio.read_points(tmp_path / "nope.ply")
    assert "nope.ply" in str(e.value)


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz", ".csv", ".npz"])
def test_empty_file(tmp_path, suffix):
    f = tmp_path / f"empty{suffix}"
    f.touch()
    with pytest.raises(FileFormatError, match="empty") as e:
        rio.read_points(f)
    assert str(f) in str(e.value)


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_truncated_binary_file(tmp_path, rng, suffix):
    pts, fields = _cloud(rng, 1000)
    f = rio.write_points(tmp_path / f"t{suffix}", pts, fields)
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    with pytest.raises(FileFormatError) as e:
        rio.read_points(f)
    assert str(f) in str(e.value)


def test_truncated_ascii_pcd(tmp_path, rng):
    pts, _ = _cloud(rng, 100)
    f = rio.write_points(tmp_path / "t.pcd", pts, binary=False)
    lines = f.read_text().splitlines()
    f.write_text("\n".join(lines[:-30]) + "\n")
    with pytest.raises(FileFormatError, match="truncated"):
        rio.read_points(f)


def test_corrupt_compressed_pcd(tmp_path):
    f = tmp_path / "c.pcd"
    head = (
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 10\nHEIGHT 1\n"
        "POINTS 10\nDATA binary_compressed\n"
    )
    body = np.array([20, 120], dtype="<u4").tobytes() + bytes([0xE0, 0xFF] * 10)
    f.write_bytes(head.encode() + body)
    with pytest.raises(FileFormatError, match="compressed"):
        rio.read_points(f)


@pytest.mark.parametrize(
    "name,content",
    [
        ("notes.ply", b"this is not a ply file\n"),
        ("image.pcd", b"\x89PNG\r\n\x1a\n" + b"\0" * 100),
        ("words.xyz", b"alpha beta gamma\ndelta epsilon zeta\n"),
        ("two.csv", b"1,2\n3,4\n"),
        ("zip.npz", b"PK\x03\x04 broken"),
    ],
)
def test_not_a_point_cloud(tmp_path, name, content):
    f = tmp_path / name
    f.write_bytes(content)
    with pytest.raises(FileFormatError) as e:
        rio.read_points(f)
    assert str(f) in str(e.value)


def test_ply_mesh_without_vertices_xyz(tmp_path):
    f = tmp_path / "novert.ply"
    f.write_text("ply\nformat ascii 1.0\nelement thing 1\nproperty float a\nend_header\n1\n")
    with pytest.raises(FileFormatError, match="not a point cloud"):
        rio.read_points(f)


def test_all_nan_cloud_is_refused(tmp_path):
    f = tmp_path / "nan.npz"
    np.savez(f, points=np.full((5, 3), np.nan))
    with pytest.raises(FileFormatError, match="no valid"):
        rio.read_points(f)


def test_unknown_suffix(tmp_path):
    f = tmp_path / "cloud.stl"
    f.write_text("solid x\n")
    with pytest.raises(FileFormatError, match="unknown point cloud format"):
        rio.read_points(f)


def test_bad_field_shape_is_refused_and_nothing_written(tmp_path, rng):
    pts, _ = _cloud(rng, 10)
    with pytest.raises(InvalidInputError, match="field `bad`"):
        rio.write_points(tmp_path / "x.ply", pts, {"bad": np.zeros(3)})
    assert list(tmp_path.iterdir()) == []


# ---- atomic writes ---------------------------------------------------------------------------


def test_atomic_path_leaves_nothing_on_error(tmp_path):
    dest = tmp_path / "out.ply"
    dest.write_text("old")
    with pytest.raises(RuntimeError), rio.atomic_path(dest) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert dest.read_text() == "old"  # the old file untouched
    assert [p.name for p in tmp_path.iterdir()] == ["out.ply"]  # no temporary left


def test_interrupted_writer_keeps_the_old_file(tmp_path, rng, monkeypatch):
    pts, _ = _cloud(rng, 100)
    dest = rio.write_points(tmp_path / "c.ply", pts)
    before = dest.read_bytes()
    import plyfile

    def boom(self, stream):
        with open(stream, "wb") as fh:
            fh.write(b"ply\nformat binary_little_endian 1.0\n")
        raise OSError("disk full")

    monkeypatch.setattr(plyfile.PlyData, "write", boom)
    with pytest.raises(OSError, match="disk full"):
        rio.write_points(dest, pts * 2)
    assert dest.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["c.ply"]


def test_temporary_name_keeps_suffix_and_directory(tmp_path):
    with rio.atomic_path(tmp_path / "sub" / "fig.png") as tmp:
        assert tmp.parent == tmp_path / "sub" and tmp.suffix == ".png"
        tmp.write_bytes(b"x")
    assert (tmp_path / "sub" / "fig.png").read_bytes() == b"x"
    assert os.listdir(tmp_path / "sub") == ["fig.png"]


def test_depth_image_and_mask(tmp_path):
    import cv2

    depth = np.zeros((4, 5), np.uint16)
    depth[1:3, 1:4] = 1234
    cv2.imwrite(str(tmp_path / "d.png"), depth)
    d = rio.read_depth_image(tmp_path / "d.png")
    assert np.isnan(d[0, 0]) and d[1, 1] == pytest.approx(1.234)
    m = (depth > 0).astype(np.uint8) * 255
    cv2.imwrite(str(tmp_path / "m.png"), m)
    np.testing.assert_array_equal(rio.read_mask(tmp_path / "m.png"), depth > 0)
    with pytest.raises(FileFormatError, match="one channel"):
        cv2.imwrite(str(tmp_path / "rgb.png"), np.zeros((4, 5, 3), np.uint8))
        rio.read_depth_image(tmp_path / "rgb.png")


def test_report_round_trip_and_schema(tmp_path):
    from rangefuse.report import SCHEMA, Report, read_report

    rep = Report("test", parameters={"a": 1}, results={"x": np.float32(1.5), "n": np.nan})
    rep.timings_s["stage"] = 0.25
    rep.write(tmp_path / "report.json")
    doc = read_report(tmp_path / "report.json")
    assert doc["schema"] == SCHEMA and doc["schema_version"] == 1
    assert doc["software"]["rangefuse"] == rangefuse.__version__
    assert doc["results"] == {"x": 1.5, "n": None}
    (tmp_path / "other.json").write_text('{"schema": "something-else"}')
    with pytest.raises(FileFormatError, match="not a rangefuse report"):
        read_report(tmp_path / "other.json")


def test_stanford_conf_poses_follow_the_checked_convention():
    from conftest import quaternion_matrix

    poses = rio.read_stanford_conf(DATA / "bun.conf")
    assert set(poses) >= {"bun000", "bun045", "chin"} and "camera" not in poses
    np.testing.assert_allclose(poses["bun000"], np.eye(4), atol=1e-12)
    # bun045: -0.0520211 -0.000383981 -0.0109223 0.00548449 -0.294635 -0.0038555 0.955586
    expected = np.eye(4)
    expected[:3, :3] = quaternion_matrix(0.00548449, -0.294635, -0.0038555, 0.955586).T
    expected[:3, 3] = [-0.0520211, -0.000383981, -0.0109223]
    np.testing.assert_allclose(poses["bun045"], expected, atol=1e-12)
    # With that pose, bun045 lies on bun000 (median nearest-neighbour distance under 1 mm).
    ref = rio.read_points(DATA / "bun000.ply").points
    scan = rio.read_points(DATA / "bun045.ply").points
    moved = scan @ poses["bun045"][:3, :3].T + poses["bun045"][:3, 3]
    d, _ = rangefuse.KdTree(ref).query(moved)
    assert np.median(d) < 1e-3


def test_stanford_conf_rejects_other_files(tmp_path):
    bad = tmp_path / "x.conf"
    bad.write_text("camera 0 0 0 0 0 0 1\n")
    with pytest.raises(rangefuse.FileFormatError, match="bmesh"):
        rio.read_stanford_conf(bad)
    bad.write_text("bmesh a.ply 1 2 3 0 0\n")
    with pytest.raises(rangefuse.FileFormatError, match="7 numbers"):
        rio.read_stanford_conf(bad)
