"""Open3D, trimesh, rangefuse.io and __array__ objects as inputs; Mesh/PointCloud as theirs."""

from __future__ import annotations

import numpy as np
import pytest
import rangefuse
from rangefuse import interop
from rangefuse.errors import InvalidTypeError, MissingDependencyError
from rangefuse.io import PointCloud

o3d = pytest.importorskip("open3d", reason="Open3D is not installed")
trimesh = pytest.importorskip("trimesh", reason="trimesh is not installed")


def _surface(n: int = 400, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-1, 1, (n, 2))
    return np.column_stack([xy, 0.2 * np.sin(2 * xy[:, 0]) * np.cos(3 * xy[:, 1])])


def _rot_z(deg: float, t=(0.05, -0.03, 0.02)) -> np.ndarray:
    a = np.radians(deg)
    m = np.eye(4)
    m[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    m[:3, 3] = t
    return m


class _ArrayLike:
    """A foreign array type: only ``__array__``."""

    def __init__(self, a: np.ndarray) -> None:
        self._a = a

    def __array__(self, dtype=None, copy=None):
        return self._a if dtype is None else self._a.astype(dtype)


@pytest.mark.parametrize(
    "wrap",
    [
        lambda p: o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)),
        lambda p: trimesh.PointCloud(p),
        lambda p: PointCloud(p),
        _ArrayLike,
    ],
    ids=["open3d", "trimesh", "rangefuse.io", "__array__"],
)
def test_icp_accepts_foreign_clouds(wrap) -> None:
    target = _surface()
    t_true = _rot_z(4.0)
    source = (target - t_true[:3, 3]) @ t_true[:3, :3]  # target = R source + t
    res = rangefuse.icp(wrap(source), wrap(target), max_correspondence_distance=0.2)
    rot_err, trans_err = rangefuse.geometry.transform_error(res.t_target_source, t_true)
    assert rot_err < 0.05 and trans_err < 1e-3


def test_mesh_distance_accepts_trimesh_and_open3d_meshes() -> None:
    v = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    q = np.array([[0.5, 0.5, 0.3], [2.0, 0.5, 0.0]])  # above the square; 1 beyond its edge
    expected = [0.3, 1.0]
    tm = trimesh.Trimesh(vertices=v, faces=f, process=False)
    om = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f))
    for mesh in (tm, om):
        d = rangefuse.mesh_distance(mesh, q)
        np.testing.assert_allclose(d.distances, expected, atol=1e-12)
    # a trimesh PointCloud as the query points
    d = rangefuse.mesh_distance(tm, trimesh.PointCloud(q))
    np.testing.assert_allclose(d.distances, expected, atol=1e-12)


def test_mesh_round_trips_through_open3d_and_trimesh() -> None:
    m = rangefuse.delaunay_2_5d(_surface(200))
    tm = m.to_trimesh()
    assert isinstance(tm, trimesh.Trimesh)
    np.testing.assert_array_equal(tm.vertices, m.vertices)
    np.testing.assert_array_equal(tm.faces, m.triangles)
    np.testing.assert_allclose(tm.area, m.area(), rtol=1e-12)
    om = m.to_open3d()
    assert isinstance(om, o3d.geometry.TriangleMesh)
    np.testing.assert_allclose(om.get_surface_area(), m.area(), rtol=1e-12)
    back = rangefuse.geometry.as_mesh(om)
    np.testing.assert_array_equal(back.vertices, m.vertices)
    np.testing.assert_array_equal(back.triangles, m.triangles)


def test_point_cloud_to_open3d_carries_colours_and_normals() -> None:
    p = _surface(50)
    rgb = np.random.default_rng(0).integers(0, 256, (50, 3)).astype(np.uint8)
    normals = np.tile([0.0, 0.0, 1.0], (50, 1))
    pc = PointCloud(p, {"rgb": rgb, "normals": normals}).to_open3d()
    np.testing.assert_array_equal(np.asarray(pc.points), p)
    np.testing.assert_allclose(np.asarray(pc.colors) * 255, rgb, atol=1e-9)
    np.testing.assert_array_equal(np.asarray(pc.normals), normals)
    split = PointCloud(p, {"red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2]})
    np.testing.assert_allclose(np.asarray(split.to_open3d().colors) * 255, rgb, atol=1e-9)


def test_unknown_objects_are_still_refused() -> None:
    with pytest.raises(InvalidTypeError, match="`mesh` must be"):
        rangefuse.mesh_distance(object(), np.zeros((1, 3)))
    with pytest.raises(InvalidTypeError, match="`source`.*dtype object"):
        rangefuse.icp([object()] * 3, _surface(3), max_correspondence_distance=1.0)


def test_missing_package_is_named(monkeypatch) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "trimesh", None)  # makes `import trimesh` fail
    with pytest.raises(MissingDependencyError, match="needs the `trimesh` package"):
        interop.mesh_to_trimesh(np.zeros((3, 3)), [[0, 1, 2]])
    monkeypatch.setitem(sys.modules, "open3d", None)
    with pytest.raises(MissingDependencyError, match="needs the `open3d` package"):
        PointCloud(np.zeros((1, 3))).to_open3d()
