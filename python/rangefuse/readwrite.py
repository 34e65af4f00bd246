"""One reader and one writer for every format: :func:`read` and :func:`write`
(``rangefuse.io.read`` / ``rangefuse.io.write``).

The suffix picks the format (``fmt`` overrides it), the data picks what is written:

=============================  ===============================  ==================================
suffix                         ``read`` returns                 ``write`` takes
=============================  ===============================  ==================================
.ply                           MeshData if it has faces, else   a mesh, or points
                               PointCloud (range grids fast)
.obj                           MeshData                         a mesh
.pcd .xyz .txt .csv .npz       PointCloud                       points
.las .laz                      PointCloud (units, CRS, RGB)     points (units, CRS, RGB)
.ptx .e57                      PointCloud (the scan's grid)     (read only: scanner formats)
.png .tif .tiff .pgm .npy      depth image (H, W) metres        (H, W) uint8/uint16 (PNG, TIFF,
                                                                PGM) or any array (NPY)
=============================  ===============================  ==================================

"Points" are a :class:`rangefuse.io.PointCloud` (its fields, units and CRS go along), an
``(N, 3)`` array, or any object :mod:`rangefuse.interop` accepts (Open3D, trimesh); "a mesh"
is a :class:`rangefuse.Mesh`, a :class:`rangefuse.io.MeshData`, an Open3D ``TriangleMesh`` or
a trimesh ``Trimesh``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import numpy as np

_IMAGES = {"png", "tif", "tiff", "pgm", "npy"}
_SUFFIX_FORMAT = {"txt": "xyz"}


def _kind(path: Path, fmt: Optional[str]) -> str:
    kind = (fmt or path.suffix.lstrip(".")).lower()
    return _SUFFIX_FORMAT.get(kind, kind)


def _ply_has_faces(path: Path) -> bool:
    """Whether a PLY header declares a non-empty ``face`` element (read from its first 64 kB)."""
    import re

    with open(path, "rb") as fh:
        head = fh.read(65536).split(b"end_header")[0]
    m = re.search(rb"element\s+face\s+(\d+)", head)
    return bool(m and int(m.group(1)) > 0)


def read(path: Any, *, fmt: Optional[str] = None, **options: Any) -> Any:
    """Read a point cloud, a mesh or a depth image, from the format the suffix (or ``fmt``)
    names.

    Parameters
    ----------
    path : str or PathLike
        The file.
    fmt : str, optional
        The format, overriding the suffix (``"ply"``, ``"pcd"``, ``"las"``, ``"png"``, ...).
    **options
        Passed to the reader: ``scale``/``depth_format`` for a depth image
        (:func:`rangefuse.io.read_depth_image`).

    Returns
    -------
    PointCloud, MeshData or ndarray
        A :class:`~rangefuse.io.PointCloud` (coordinates in the file's units), a
        :class:`~rangefuse.io.MeshData` (a PLY with faces, an OBJ), or a depth image,
        ``(H, W)`` float64 metres with NaN where there is no depth.

    Raises
    ------
    FileFormatError
        An unknown suffix, or a file that is not what its format says (naming the file).
    """
    from . import io
    from .errors import FileFormatError

    p = io._check_readable(path)
    kind = _kind(p, fmt)
    if kind == "obj" or (kind == "ply" and _ply_has_faces(p)):
        return io.read_mesh(p, fmt=kind)
    if kind in _IMAGES:
        return io.read_depth_image(p, **options)
    if kind in io.POINT_FORMATS:
        return io.read_points(p, fmt=kind)
    known = sorted({*io.POINT_FORMATS, *io.MESH_FORMATS, *_IMAGES, "txt"})
    raise FileFormatError(f"{p}: unknown format {kind!r} (known: {', '.join(known)})")


def _mesh_of(data: Any) -> Optional[tuple]:
    """(vertices, triangles) of a rangefuse Mesh or of any mesh :mod:`rangefuse.interop` knows."""
    from .geometry import Mesh
    from .interop import mesh_arrays

    if isinstance(data, Mesh):
        return data.vertices, data.triangles
    return mesh_arrays(data)


def _open3d_fields(data: Any) -> dict:
    """The colours (``rgb`` uint8) and normals of an Open3D point cloud, when it has them."""
    if type(data).__module__.split(".")[0] != "open3d" or type(data).__name__ != "PointCloud":
        return {}
    fields = {}
    if data.has_colors():
        fields["rgb"] = np.round(np.asarray(data.colors) * 255).clip(0, 255).astype(np.uint8)
    if data.has_normals():
        fields["normals"] = np.asarray(data.normals)
    return fields


def write(path: Any, data: Any, *, fmt: Optional[str] = None, **options: Any) -> Path:
    """Write points, a mesh or a depth image atomically, in the format the suffix (or ``fmt``)
    names.

    Parameters
    ----------
    path : str or PathLike
        The destination (its folder is created).
    data : PointCloud, Mesh, MeshData, (N, 3) array, (H, W) array or an Open3D/trimesh object
        What to write. A :class:`~rangefuse.io.PointCloud` brings its fields, its ``units``
        and its CRS (``metadata["crs_wkt"]``, LAS/LAZ) unless ``options`` give others.
    fmt : str, optional
        The format, overriding the suffix.
    **options
        Passed to :func:`rangefuse.io.write_points` (``fields``, ``units``, ``crs_wkt``,
        ``binary``, ``comments``) or :func:`rangefuse.io.write_mesh` (``vertex_fields``,
        ``comments``).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InvalidInputError
        A format that cannot hold the data (a mesh as PCD, points as OBJ, PTX/E57, which only
        scanners write), or data that is neither points, a mesh nor an image.
    """
    from . import io
    from .errors import InvalidInputError

    p = Path(path)
    kind = _kind(p, fmt)
    mesh = _mesh_of(data) if not isinstance(data, (np.ndarray, io.PointCloud)) else None
    if mesh is not None:
        if kind not in io.MESH_FORMATS:
            raise InvalidInputError(
                f"{p}: a mesh is written as {' or '.join(io.MESH_FORMATS).upper()}, not {kind!r}"
            )
        return io.write_mesh(p, mesh[0], mesh[1], fmt=kind, **options)
    if kind in _IMAGES:
        return _write_image(p, data, kind)
    if kind in ("ptx", "e57"):
        raise InvalidInputError(f"{p}: {kind.upper()} is read only (a scanner's format)")
    if kind == "obj":
        raise InvalidInputError(f"{p}: OBJ holds a mesh; points go to PLY, PCD, LAS, ...")
    if isinstance(data, io.PointCloud):
        options.setdefault("fields", data.fields)
        options.setdefault("units", data.units)
        if kind in ("las", "laz") and "crs_wkt" in data.metadata:
            options.setdefault("crs_wkt", data.metadata["crs_wkt"])
        data = data.points
    else:
        options.setdefault("fields", _open3d_fields(data))
    return io.write_points(p, data, fmt=kind, **options)


def _write_image(p: Path, data: Any, kind: str) -> Path:
    from . import io
    from .errors import InvalidInputError

    img = np.asarray(data)
    if img.ndim != 2:
        raise InvalidInputError(f"{p}: an image is (H, W), got shape {img.shape}")
    if kind == "npy":
        with io.atomic_path(p) as tmp, open(tmp, "wb") as fh:
            np.save(fh, img)
        return p
    if img.dtype not in (np.uint8, np.uint16):
        raise InvalidInputError(
            f"{p}: a {kind.upper()} depth image is uint8 or uint16 (millimetres, say), got "
            f"{img.dtype}; metres go to .npy"
        )
    return io.write_png(p, img)  # OpenCV encodes by the suffix: PNG, TIFF, PGM


__all__ = ["read", "write"]
