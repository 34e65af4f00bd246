"""Formats both ways: standard attribute names that Open3D and laspy read, PCD's packed
colours, LAS units/CRS/RGB, PTX and E57 through read_points."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SHARED_DATA, needs_shared_data
from rangefuse import io as rio
from rangefuse.errors import InvalidInputError
from rangefuse.pointfields import pack_rgb, unpack_rgb
from rangefuse.ptx import ReferenceScan, read_e57, read_ptx, write_ptx

LAZ = SHARED_DATA / "lidar-terrain-laz"


def _cloud(n: int = 200, seed: int = 1):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 3))
    rgb = rng.integers(0, 256, (n, 3)).astype(np.uint8)
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    intensity = rng.uniform(0, 1, n).astype(np.float32)
    return pts, {"rgb": rgb, "normals": normals, "intensity": intensity}


@pytest.mark.parametrize("suffix,binary", [(".ply", True), (".pcd", True), (".pcd", False)])
def test_open3d_reads_colours_and_normals_rangefuse_wrote(tmp_path, suffix, binary):
    o3d = pytest.importorskip("open3d")
    pts, fields = _cloud()
    path = rio.write_points(tmp_path / f"c{suffix}", pts, fields, binary=binary)
    pc = o3d.io.read_point_cloud(str(path))
    f32 = np.abs(pts).max() * 2.0**-24  # PCD's float32 x, y, z
    np.testing.assert_allclose(np.asarray(pc.points), pts, atol=f32 if suffix == ".pcd" else 0)
    assert pc.has_colors() and pc.has_normals()
    np.testing.assert_allclose(np.asarray(pc.colors) * 255, fields["rgb"], atol=1e-9)
    np.testing.assert_allclose(np.asarray(pc.normals), fields["normals"], atol=1e-7)
    tpc = o3d.t.io.read_point_cloud(str(path))  # the tensor reader also keeps the intensity
    np.testing.assert_allclose(tpc.point.intensity.numpy().ravel(), fields["intensity"])
    # and rangefuse reads its own file back under its own names
    back = rio.read_points(path)
    assert set(back.fields) == {"rgb", "normals", "intensity"}
    np.testing.assert_array_equal(back.fields["rgb"], fields["rgb"])
    np.testing.assert_allclose(back.fields["normals"], fields["normals"], atol=1e-7)


def test_ply_header_has_the_standard_names(tmp_path):
    pts, fields = _cloud(5)
    head = rio.write_points(tmp_path / "c.ply", pts, fields).read_bytes()[:400].decode("latin1")
    for line in (
        "property uchar red",
        "property uchar green",
        "property uchar blue",
        "property double nx",
        "property double nz",
        "property float intensity",
    ):
        assert line in head


def test_pcd_packed_rgb_and_rgba(tmp_path):
    # PCL's PointXYZRGB: 0x00RRGGBB in the bytes of a float; PointXYZRGBA: 0xAARRGGBB as U 4
    rgb = np.array([[255, 128, 64], [1, 2, 3]], dtype=np.uint8)
    packed = pack_rgb(rgb)
    assert packed[0] == 0x00FF8040
    text = (
        "VERSION 0.7\nFIELDS x y z rgb rgba\nSIZE 4 4 4 4 4\nTYPE F F F F U\nCOUNT 1 1 1 1 1\n"
        "WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA binary\n"
    ).encode()
    rec = np.zeros(2, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4"),
                             ("rgba", "<u4")])  # fmt: skip
    rec["x"] = [1, 2]
    rec["rgb"] = packed
    rec["rgba"] = packed | np.uint32(0x7F000000)
    (tmp_path / "c.pcd").write_bytes(text + rec.tobytes())
    cloud = rio.read_points(tmp_path / "c.pcd")
    np.testing.assert_array_equal(cloud.fields["rgb"], rgb)
    np.testing.assert_array_equal(cloud.fields["rgba"], np.column_stack([rgb, [127, 127]]))
    # written packed again, as F 4 (rgb) and U 4 (rgba)
    out = rio.write_points(tmp_path / "d.pcd", cloud.points, cloud.fields)
    assert b"FIELDS x y z rgb rgba\nSIZE 4 4 4 4 4\nTYPE F F F F U" in out.read_bytes()
    again = rio.read_points(out)
    np.testing.assert_array_equal(again.fields["rgba"], cloud.fields["rgba"])
    np.testing.assert_array_equal(unpack_rgb(packed.view(np.float32)), rgb)


@needs_shared_data("pcl-openni-grabber-frames")
def test_pcl_xyzrgba_frame_colours_match_its_rgb_image():
    import cv2

    base = SHARED_DATA / "pcl-openni-grabber-frames"
    pcd = sorted((base / "pcd").glob("*.pcd"))[0]
    stamp = pcd.stem.split("_", 1)[1] if "_" in pcd.stem else pcd.stem
    tiff = next(p for p in (base / "tiff").glob("*_rgb.tiff") if stamp in p.name)
    cloud = rio.read_points(pcd)  # binary_compressed, packed rgba
    image = cv2.cvtColor(cv2.imread(str(tiff), cv2.IMREAD_UNCHANGED), cv2.COLOR_BGR2RGB)
    rows, cols = np.divmod(cloud.pixel_index, cloud.grid_shape[1])
    colours = cloud.fields.get("rgba", cloud.fields.get("rgb"))[:, :3]
    np.testing.assert_array_equal(colours, image[rows, cols])


def test_pcd_keeps_georeferenced_coordinates_in_float64(tmp_path):
    pts = np.array([[500000.123456, 5000000.654321, 100.0], [500001.5, 5000002.25, 101.0]])
    path = rio.write_points(tmp_path / "g.pcd", pts)
    assert b"SIZE 8 8 8" in path.read_bytes()
    np.testing.assert_array_equal(rio.read_points(path).points, pts)


def test_bad_colours_are_refused(tmp_path):
    pts, fields = _cloud(3)
    with pytest.raises(InvalidInputError, match="`rgb` must hold integer colours 0-255"):
        rio.write_points(tmp_path / "c.ply", pts, {"rgb": fields["rgb"] * 1.0 / 255})
    with pytest.raises(InvalidInputError, match="`rgb` must have shape"):
        rio.write_points(tmp_path / "c.ply", pts, {"rgb": np.zeros((3, 2), np.uint8)})
    assert not list(tmp_path.iterdir())


def test_las_round_trip_through_laspy(tmp_path):
    laspy = pytest.importorskip("laspy")
    pts, fields = _cloud(300)
    pts = pts * 10 + [1000.0, 2000.0, 50.0]
    las_fields = {"rgb": fields["rgb"], "intensity": np.arange(300, dtype=np.uint16),
                  "classification": np.full(300, 2, np.uint8)}  # fmt: skip
    path = rio.write_points(tmp_path / "c.laz", pts, las_fields, units="ft")
    las = laspy.read(str(path))
    np.testing.assert_allclose(np.column_stack([las.x, las.y, las.z]), pts, atol=0.5e-4 + 1e-9)
    np.testing.assert_array_equal(np.asarray(las.red) // 257, fields["rgb"][:, 0])
    np.testing.assert_array_equal(np.asarray(las.intensity), las_fields["intensity"])
    back = rio.read_points(path)
    assert back.units == "ft" and rio.unit_scale(back.units) == 0.3048
    np.testing.assert_array_equal(back.fields["rgb"], fields["rgb"])
    np.testing.assert_array_equal(back.fields["classification"], 2)
    with pytest.raises(InvalidInputError, match="LAS holds only"):
        rio.write_points(tmp_path / "d.las", pts, {"normals": fields["normals"]})
    assert not (tmp_path / "d.las").exists()


@needs_shared_data("lidar-terrain-laz")
def test_las_units_and_crs_of_real_files(tmp_path):
    pytest.importorskip("laspy")
    autzen = rio.read_points(LAZ / "autzen_trim.laz")  # GeoKey 3076 = 9002, international foot
    assert autzen.units == "ft"
    assert autzen.metadata["crs_wkt"].startswith('PROJCS["NAD_1983_HARN_Lambert_Conformal_Conic"')
    assert autzen.fields["rgb"].dtype == np.uint8 and autzen.fields["rgb"].max() > 128
    megaplot = rio.read_points(LAZ / "Megaplot.laz")  # EPSG:26917, metres
    assert megaplot.units == "m" and megaplot.metadata["epsg"] == 26917
    # written again with its CRS, it keeps units, CRS and colours
    out = rio.write_points(tmp_path / "a.las", autzen.points, {"rgb": autzen.fields["rgb"]},
                           crs_wkt=autzen.metadata["crs_wkt"])  # fmt: skip
    back = rio.read_points(out)
    assert back.units == "ft" and back.metadata["crs_wkt"] == autzen.metadata["crs_wkt"]
    np.testing.assert_array_equal(back.fields["rgb"], autzen.fields["rgb"])


def test_ptx_and_e57_through_read_points(tmp_path):
    rows, cols = 3, 4
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    xyz = np.stack([c * 0.1 + 0.1, r * 0.2, np.full((rows, cols), 3.0)], axis=2)
    xyz[1, 2] = 0.0  # no return
    scan = ReferenceScan(xyz, np.full((rows, cols), 0.5, np.float32))
    path = write_ptx(tmp_path / "s.ptx", scan)
    cloud = rio.read_points(path)
    ref = read_ptx(path)  # read_points gives the scan's grid as rangefuse.ptx reads it
    assert cloud.grid_shape == ref.shape and len(cloud) == rows * cols - 1
    np.testing.assert_array_equal(cloud.points, ref.xyz.reshape(-1, 3)[cloud.pixel_index])
    np.testing.assert_array_equal(np.flatnonzero(ref.valid.ravel()), cloud.pixel_index)
    np.testing.assert_allclose(np.sort(cloud.points, axis=0), np.sort(xyz[xyz[..., 2] > 0], axis=0),
                               atol=6e-6)  # fmt: skip
    np.testing.assert_allclose(cloud.fields["intensity"], 0.5, atol=6e-5)
    pye57 = pytest.importorskip("pye57")
    data = {
        "cartesianX": xyz[..., 0].ravel(),
        "cartesianY": xyz[..., 1].ravel(),
        "cartesianZ": xyz[..., 2].ravel(),
        "intensity": np.full(rows * cols, 0.25),
        "rowIndex": r.ravel().astype(np.int32),
        "columnIndex": c.ravel().astype(np.int32),
    }
    e57 = pye57.E57(str(tmp_path / "s.e57"), mode="w")
    e57.write_scan_raw(data)
    e57.close()
    cloud = rio.read_points(tmp_path / "s.e57")
    ref = read_e57(tmp_path / "s.e57")
    assert cloud.grid_shape == ref.shape and len(cloud) == rows * cols - 1
    np.testing.assert_array_equal(cloud.points, ref.xyz.reshape(-1, 3)[cloud.pixel_index])
