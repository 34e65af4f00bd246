"""Reading and writing point clouds, meshes, depth images and masks; every write is atomic.

Formats read: PLY (through plyfile), PCD (ascii, binary and binary_compressed), XYZ / TXT / CSV,
NPZ, LAS / LAZ (through laspy, the optional ``las`` extra: units, CRS, RGB;
:mod:`rangefuse.lasformat`), and the scanner grids PTX and E57 (:mod:`rangefuse.ptx`). Formats
written: PLY (binary), PCD (ascii or binary), XYZ / CSV, NPZ, LAS / LAZ, and for meshes PLY and
OBJ. Colours, normals and
intensities are written under the names Open3D, PCL and CloudCompare read (``red green blue``,
``nx ny nz``, PCD's packed ``rgb``; :mod:`rangefuse.pointfields`) and read back as ``rgb`` and
``normals``.

Every writer goes through :func:`atomic_path`: the data is written to a temporary file in the
destination's directory and renamed over the destination (``os.replace``, atomic on POSIX and
Windows) only once complete, so an interrupted or failed write never leaves a half-written file.

Every reader raises :class:`~rangefuse.FileFormatError` naming the file when it is missing,
empty, truncated, or holds no point cloud.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
import signal
import threading
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from .errors import FileFormatError, InvalidInputError, MissingDependencyError, RangefuseError
from .pointfields import from_file_fields, to_file_fields

PathLike = Union[str, "os.PathLike[str]"]

#: Scale factors from a unit name to metres.
UNITS_TO_M: Dict[str, float] = {
    "m": 1.0, "cm": 0.01, "mm": 0.001, "um": 1e-6, "ft": 0.3048, "us_ft": 1200.0 / 3937.0,
}  # fmt: skip

POINT_FORMATS = ("ply", "pcd", "xyz", "csv", "npz", "las", "laz", "ptx", "e57")
MESH_FORMATS = ("ply", "obj")


def unit_scale(units: str, name: str = "units") -> float:
    """The factor that converts lengths in ``units`` to metres ("m", "cm", "mm", "um", "ft",
    "us_ft" for the US survey foot)."""
    try:
        return UNITS_TO_M[str(units)]
    except KeyError:
        raise InvalidInputError(
            f"`{name}` must be one of {', '.join(UNITS_TO_M)}, got {units!r}"
        ) from None


# --------------------------------------------------------------------------------------------
# atomic writes


@contextlib.contextmanager
def atomic_path(path: PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success rename it over ``path``.

    The temporary file keeps ``path``'s suffix (writers that pick the format from the suffix,
    such as OpenCV's, still work). On any exception the temporary file is removed and ``path``
    is left as it was. The directory is created if needed.
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.stem}.{os.getpid()}-{secrets.token_hex(4)}.tmp{dest.suffix}")
    try:
        yield tmp
        if not tmp.exists():
            raise RangefuseError(f"{dest}: the writer produced no file")
        os.replace(tmp, dest)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


# The temporary names of atomic_path: `.<stem>.<pid>-<8 hex>.tmp<suffix>` (older versions:
# `.<stem>.<8 hex>.tmp<suffix>`, no process id).
_TEMPORARY = re.compile(r"^\..*\.(?:(?P<pid>\d+)-)?[0-9a-f]{8}\.tmp(?:\.[^./]*)?$")


def _process_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (OSError, OverflowError):  # another user's process, or no signal 0 here: keep
        return True
    return True


def remove_stale_temporaries(folder: PathLike, *, depth: int = 1) -> list:
    """Remove the temporary files of :func:`atomic_path` that killed processes left behind.

    Looks in ``folder`` and its subfolders down to ``depth`` levels; a temporary file of a
    process still running is kept. Returns the paths removed.
    """
    root = Path(folder)
    removed = []
    dirs = [(root, 0)]
    while dirs:
        d, level = dirs.pop()
        try:
            entries = list(d.iterdir())
        except OSError:
            continue
        for e in entries:
            if e.is_dir() and not e.is_symlink():
                if level < depth:
                    dirs.append((e, level + 1))
                continue
            m = _TEMPORARY.match(e.name)
            if m is None or (m.group("pid") and _process_alive(int(m.group("pid")))):
                continue
            with contextlib.suppress(OSError):
                e.unlink()
                removed.append(e)
    return removed


@contextlib.contextmanager
def deferred_interrupt() -> Iterator[None]:
    """Hold Ctrl-C (SIGINT) back until the block ends, then raise it.

    For the few steps that must finish together (moving a finished set of outputs into place,
    appending a frame's index line and renaming its files): an interrupt in the middle would
    leave them half done. Outside the main thread (where signals cannot be handled) the block
    runs as is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if caught:
            if callable(previous):
                previous(signal.SIGINT, None)
            elif previous == signal.SIG_DFL:
                signal.raise_signal(signal.SIGINT)


def write_bytes_atomic(path: PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    return Path(path)


def write_text_atomic(path: PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    return write_bytes_atomic(path, text.encode("utf-8"))


# --------------------------------------------------------------------------------------------
# the in-memory point cloud


@dataclass
class PointCloud:
    """Points read from a file, with their per-point fields.

    Attributes
    ----------
    points : (N, 3) float64
        Coordinates in the file's units (non-finite rows already dropped).
    fields : dict of str -> (N,) or (N, k) arrays
        Further per-point attributes (intensity, rgb, normals, source labels, ...), by name.
    path : Path or None
        The file read, if any.
    grid_shape : (height, width) or None
        For an organized cloud (a range image: an organized PCD, a PLY ``range_grid``), the grid.
    pixel_index : (N,) int64 or None
        For an organized cloud, the row-major grid index (``row * width + col``) of each point.
    units : str or None
        The units the file declares, if it declares any (NPZ ``units``, a LAS file's CRS:
        "ft" for a file in feet, which ``unit_scale`` converts to metres); None otherwise.
    metadata : dict
        What else the file says of the cloud: for LAS/LAZ ``crs_wkt``, ``epsg``,
        ``horizontal_units``, ``vertical_units`` when present; for PTX/E57
        ``t_registered_scanner``.
    """

    points: np.ndarray
    fields: Dict[str, np.ndarray] = field(default_factory=dict)
    path: Optional[Path] = None
    grid_shape: Optional[Tuple[int, int]] = None
    pixel_index: Optional[np.ndarray] = None
    units: Optional[str] = None
    metadata: Dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def to_open3d(self) -> Any:
        """These points as an Open3D ``geometry.PointCloud`` (a copy; needs Open3D), with the
        colours of the ``rgb`` field (or ``red``, ``green``, ``blue``) and the normals of the
        ``normals`` field (or ``nx``, ``ny``, ``nz``) when present.

        Raises
        ------
        MissingDependencyError
            Open3D is not installed.
        """
        from .interop import points_to_open3d

        return points_to_open3d(
            self.points,
            colors=_stacked(self.fields, "rgb", ("red", "green", "blue"))
            if "rgba" not in self.fields
            else np.asarray(self.fields["rgba"])[:, :3],
            normals=_stacked(self.fields, "normals", ("nx", "ny", "nz")),
        )


def _stacked(
    fields: Mapping[str, np.ndarray], name: str, parts: Tuple[str, str, str]
) -> Optional[np.ndarray]:
    """The (N, 3) field ``name``, or its three columns ``parts`` stacked, or None."""
    if name in fields and np.ndim(fields[name]) == 2 and np.shape(fields[name])[1] >= 3:
        return np.asarray(fields[name])[:, :3]
    if all(p in fields for p in parts):
        return np.column_stack([fields[p] for p in parts])
    return None


def _format_of(path: Path, fmt: Optional[str], allowed: Tuple[str, ...], what: str) -> str:
    f = (fmt or path.suffix.lstrip(".")).lower()
    if f == "txt":
        f = "xyz"
    if f not in allowed:
        raise FileFormatError(
            f"{path}: unknown {what} format {f!r} (expected one of: {', '.join(allowed)})"
        )
    return f


def _check_readable(path: PathLike) -> Path:
    p = Path(path)
    if not p.exists():
        raise FileFormatError(f"{p}: no such file")
    if p.is_dir():
        raise FileFormatError(f"{p}: is a directory, not a file")
    if p.stat().st_size == 0:
        raise FileFormatError(f"{p}: the file is empty")
    return p


def _finish(
    path: Path,
    xyz: np.ndarray,
    fields: Dict[str, np.ndarray],
    grid_shape: Optional[Tuple[int, int]] = None,
    pixel_index: Optional[np.ndarray] = None,
    units: Optional[str] = None,
) -> PointCloud:
    """Drop non-finite rows (invalid pixels of range images), check that points remain."""
    xyz = np.asarray(xyz, dtype=np.float64)
    ok = np.isfinite(xyz).all(axis=1)
    if pixel_index is None and grid_shape is not None:
        pixel_index = np.arange(xyz.shape[0], dtype=np.int64)
    if not ok.all():
        xyz = xyz[ok]
        fields = {k: v[ok] for k, v in fields.items()}
        if pixel_index is not None:
            pixel_index = pixel_index[ok]
    if xyz.shape[0] == 0:
        raise FileFormatError(f"{path}: the file holds no valid (finite) points")
    return PointCloud(np.ascontiguousarray(xyz), fields, path, grid_shape, pixel_index, units)


# --------------------------------------------------------------------------------------------
# PLY


def _read_ply(path: Path) -> PointCloud:
    from plyfile import PlyData

    try:
        with warnings.catch_warnings():
            # plyfile warns on each empty list row of an ASCII `range_grid` (empty grid cells)
            warnings.filterwarnings("ignore", message="loadtxt: input contained no data")
            with open(path, "rb") as fh:
                head = fh.read(4096).split(b"end_header")[0]
            ascii_ply = b"format ascii" in head
            if ascii_ply and b"element range_grid" in head:
                fast = _read_range_grid_ply(path, head)
                if fast is not None:
                    return fast
            if ascii_ply:  # plyfile wraps a text stream of its own: give it the path
                ply, end = PlyData.read(str(path)), None
            else:  # where plyfile stopped reading tells whether data is left over
                with open(path, "rb") as fh:
                    ply = PlyData.read(fh)
                    end = fh.tell()
    except Exception as exc:  # plyfile raises PlyParseError, ValueError, struct errors, ...
        raise FileFormatError(f"{path}: not a readable PLY file ({_ply_cause(exc)})") from exc
    _check_ply_length(path, ply, end)
    try:
        vertex = ply["vertex"]
    except KeyError:
        raise FileFormatError(f"{path}: not a point cloud (no `vertex` element)") from None
    names = [p.name for p in vertex.properties]
    if not {"x", "y", "z"} <= set(names):
        raise FileFormatError(f"{path}: not a point cloud (vertex has no x, y, z)")
    data = vertex.data
    xyz = np.column_stack([data["x"], data["y"], data["z"]]).astype(np.float64)
    if not ply.text:
        _check_byte_order(path, ply.byte_order, xyz)
    fields = {n: np.asarray(data[n]) for n in names if n not in ("x", "y", "z")}
    fields = {k: v for k, v in fields.items() if v.dtype != object}
    grid_shape = pixel_index = None
    # Organized range images (the Stanford scans): `range_grid` lists, per grid cell, the
    # vertex it holds (0 or 1 index), row-major; `obj_info num_cols/num_rows` give the size.
    names_el = [e.name for e in ply.elements]
    if "range_grid" in names_el:
        info = " ".join(str(c) for c in ply.obj_info)
        cols = re.search(r"num_cols\s+(\d+)", info)
        rows = re.search(r"num_rows\s+(\d+)", info)
        grid = ply["range_grid"].data
        if cols and rows and len(grid) == int(cols.group(1)) * int(rows.group(1)):
            prop = ply["range_grid"].properties[0].name
            pix = np.full(xyz.shape[0], -1, dtype=np.int64)
            for cell, idx in enumerate(grid[prop]):
                if len(idx):
                    pix[int(idx[0])] = cell
            if (pix >= 0).all():
                grid_shape, pixel_index = (int(rows.group(1)), int(cols.group(1))), pix
    return _finish(path, xyz, fields, grid_shape, pixel_index)


def _read_range_grid_ply(path: Path, head: bytes) -> Optional[PointCloud]:
    """An ASCII range-grid PLY through :func:`rangefuse.rangegrid.read_range_grid` (one numpy
    parse instead of plyfile's per-line lists: 0.27 s against 2.1-2.7 s for a bunny scan); None
    when it cannot read the file, which then goes through plyfile and its error messages.
    Vertex properties declared ``float`` are rounded to float32, as the file means them."""
    from .rangegrid import read_range_grid

    try:
        grid = read_range_grid(path)
    except FileFormatError:
        return None
    single = {
        m.group(2).decode() for m in re.finditer(rb"property\s+(float|float32)\s+(\w+)", head)
    }
    points = grid.points.copy()
    for i, c in enumerate("xyz"):
        if c in single:
            points[:, i] = points[:, i].astype(np.float32)
    fields = {k: v.astype(np.float32) if k in single else v for k, v in grid.fields.items()}
    rows, cols = grid.index.shape
    pix = np.full(grid.points.shape[0], -1, dtype=np.int64)
    ok = grid.index.ravel() >= 0
    pix[grid.index.ravel()[ok]] = np.flatnonzero(ok)
    shape, pixel_index = ((rows, cols), pix) if (pix >= 0).all() else (None, None)
    return _finish(path, points, fields, shape, pixel_index)


def _ply_cause(exc: Exception) -> str:
    """plyfile's message, or what a bare numeric error from the data means."""
    msg = str(exc)
    if not msg or re.fullmatch(r"[\w.+-]*(inf|nan)x?[\w.+-]*", msg, re.IGNORECASE):
        return f"malformed data ({type(exc).__name__}: {msg or 'no message'})"
    return msg


def _check_byte_order(path: Path, order: str, xyz: np.ndarray) -> None:
    """Refuse coordinates that are what floats of the other byte order look like.

    Read with the wrong byte order, a float's exponent comes from its mantissa's bytes: most
    values land beyond 1e10 or below 1e-20 in magnitude, or on NaN/inf. A scan in any unit has
    almost none of those, so a majority of them names the header's byte order as the fault.
    """
    v = np.abs(xyz[np.isfinite(xyz).all(axis=1)]).ravel()  # invalid range pixels left out
    absurd = int(np.count_nonzero((v > 1e10) | ((v > 0) & (v < 1e-20))))
    if v.size and absurd > v.size // 2:
        said = "big" if order == ">" else "little"
        raise FileFormatError(
            f"{path}: {absurd} of {v.size} coordinates are beyond 1e10 or below 1e-20 in "
            f"magnitude: the header's byte order ({said}-endian) is probably wrong"
        )


def _check_ply_length(path: Path, ply: Any, end: Optional[int]) -> None:
    """Refuse a PLY holding more data than its header counts (plyfile reads the count only).

    Binary: bytes left after the last element (a newline or two of padding are tolerated).
    ASCII: one line per element instance, so the data lines must add up to the counts.
    """
    declared = sum(int(e.count) for e in ply.elements)
    if end is not None:
        left = path.stat().st_size - end
        if left > 2:
            raise FileFormatError(
                f"{path}: {left} bytes after the {declared} elements the header declares: "
                "the header's element count is smaller than the data (or the file is corrupt)"
            )
        return
    with open(path, "rb") as fh:
        lines = fh.read().split(b"end_header", 1)[-1].splitlines()
    rows = sum(1 for ln in lines if ln.strip() and not ln.lstrip().startswith(b"comment"))
    if rows > declared:
        raise FileFormatError(
            f"{path}: {rows} data lines for the {declared} elements the header declares: the "
            "header's element count is smaller than the data"
        )


def _ply_vertex_array(
    points: np.ndarray, fields: Mapping[str, np.ndarray], fmt: str = "ply", xyz: str = "<f8"
) -> np.ndarray:
    """One record per point: x, y, z (as ``xyz``) and the fields' columns under the standard
    names of ``fmt`` (:func:`rangefuse.pointfields.to_file_fields`)."""
    n = points.shape[0]
    dtype = [("x", xyz), ("y", xyz), ("z", xyz)]
    cols = to_file_fields(fields, n, fmt)
    for name, a in cols.items():
        if a.dtype == np.bool_:
            a = a.astype(np.uint8)
            cols[name] = a
        if a.dtype.kind not in "fiu" or a.dtype.itemsize > 8:
            raise InvalidInputError(f"field `{name}` has dtype {a.dtype}, not a number")
        dtype.append((name, a.dtype.newbyteorder("<").str))
    out = np.empty(n, dtype=dtype)
    out["x"], out["y"], out["z"] = points[:, 0], points[:, 1], points[:, 2]
    for name, a in cols.items():
        out[name] = a
    return out


def _comment_lines(comments: Sequence[str]) -> List[str]:
    """Header comments checked: one line of printable ASCII each (PLY and OBJ headers)."""
    out = [str(c) for c in comments]
    for c in out:
        if "\n" in c or "\r" in c or not c.isascii():
            raise InvalidInputError(f"a header comment must be one line of ASCII, got {c!r}")
    return out


def _write_ply(
    path: Path,
    vertices: np.ndarray,
    faces: Optional[np.ndarray] = None,
    comments: Sequence[str] = (),
) -> None:
    from plyfile import PlyData, PlyElement

    elements = [PlyElement.describe(vertices, "vertex")]
    if faces is not None:
        f = np.empty(faces.shape[0], dtype=[("vertex_indices", "i4", (3,))])
        f["vertex_indices"] = faces.astype(np.int32)
        elements.append(PlyElement.describe(f, "face"))
    with atomic_path(path) as tmp:
        PlyData(elements, text=False, byte_order="<", comments=list(comments)).write(str(tmp))


# --------------------------------------------------------------------------------------------
# PCD
#
# PCL's PCD format (https://pointclouds.org/documentation/tutorials/pcd_file_format.html).
# Read here with a small reader of our own: the maintained PyPI reader (pypcd4) pulls in
# pydantic and an LZF extension as runtime dependencies, for ~100 lines of header parsing.
# Every header field is validated and the data length checked, so a truncated file is an
# error, not a short cloud.

_PCD_TYPES = {
    ("F", 4): "<f4", ("F", 8): "<f8",
    ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
    ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8",
}  # fmt: skip


def _lzf_decompress(data: bytes, out_len: int, path: Path) -> bytes:
    """LZF decompression (liblzf's format, used by PCD binary_compressed), in the Rust core."""
    from . import _core

    try:
        return _core.lzf_decompress(data, out_len)
    except InvalidInputError as exc:
        raise FileFormatError(f"{path}: corrupt compressed PCD data ({exc})") from None


def _read_pcd(path: Path) -> PointCloud:
    raw = path.read_bytes()
    header: Dict[str, list] = {}
    pos = 0
    data_kind = None
    while pos < len(raw):
        end = raw.find(b"\n", pos)
        if end < 0:
            end = len(raw)
        line = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, _, rest = line.partition(" ")
        key = key.upper()
        if key not in {
            "VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT",
            "POINTS", "DATA",
        }:  # fmt: skip
            raise FileFormatError(f"{path}: not a PCD file (unexpected header line {line[:40]!r})")
        header[key] = rest.split()
        if key == "DATA":
            data_kind = rest.strip().lower()
            break
    if data_kind is None:
        raise FileFormatError(f"{path}: not a PCD file (no DATA line in the header)")
    try:
        names = header["FIELDS"]
        sizes = [int(s) for s in header["SIZE"]]
        types = [t.upper() for t in header["TYPE"]]
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(names))]
        width = int(header["WIDTH"][0])
        height = int(header.get("HEIGHT", ["1"])[0])
        n = int(header.get("POINTS", [str(width * height)])[0])
    except (KeyError, ValueError, IndexError) as exc:
        raise FileFormatError(f"{path}: malformed PCD header ({exc!r})") from exc
    if not (len(names) == len(sizes) == len(types) == len(counts)):
        raise FileFormatError(f"{path}: PCD header FIELDS/SIZE/TYPE/COUNT lengths differ")
    if min(width, height, n) < 0 or min(counts, default=1) < 1 or min(sizes, default=1) < 1:
        raise FileFormatError(f"{path}: negative or zero sizes in the PCD header")
    if n != width * height:
        raise FileFormatError(f"{path}: PCD POINTS {n} != WIDTH {width} x HEIGHT {height}")
    if not {"x", "y", "z"} <= set(names):
        raise FileFormatError(f"{path}: not a point cloud (PCD FIELDS has no x, y, z)")
    try:
        dtypes = [np.dtype(_PCD_TYPES[(t, s)]) for t, s in zip(types, sizes)]
    except KeyError as exc:
        raise FileFormatError(f"{path}: unsupported PCD TYPE/SIZE {exc.args[0]}") from None
    body = raw[pos:]
    columns: Dict[str, np.ndarray] = {}
    if data_kind == "ascii":
        ncol = sum(counts)
        text = body.decode("ascii", errors="replace").split()
        if len(text) < n * ncol:
            raise FileFormatError(
                f"{path}: truncated PCD: {len(text)} values for {n} points x {ncol} columns"
            )
        try:
            table = np.array(text[: n * ncol], dtype=np.float64).reshape(n, ncol)
        except ValueError as exc:
            raise FileFormatError(f"{path}: non-numeric value in PCD data ({exc})") from exc
        j = 0
        for name, c, dt in zip(names, counts, dtypes):
            col = table[:, j : j + c].astype(dt)  # float32 exactly: packed rgb keeps its bits
            columns[name] = col[:, 0] if c == 1 else col
            j += c
    elif data_kind == "binary":
        rec = np.dtype([(f"f{i}", dt, (c,)) for i, (dt, c) in enumerate(zip(dtypes, counts))])
        if len(body) < n * rec.itemsize:
            raise FileFormatError(
                f"{path}: truncated PCD: {len(body)} data bytes for {n} points of "
                f"{rec.itemsize} bytes"
            )
        arr = np.frombuffer(body, dtype=rec, count=n)
        for i, (name, c) in enumerate(zip(names, counts)):
            col = arr[f"f{i}"]
            columns[name] = col[:, 0] if c == 1 else col
    elif data_kind == "binary_compressed":
        if len(body) < 8:
            raise FileFormatError(f"{path}: truncated PCD (no compressed-size header)")
        csize, usize = np.frombuffer(body[:8], dtype="<u4")
        if len(body) < 8 + int(csize):
            raise FileFormatError(
                f"{path}: truncated PCD: {len(body) - 8} compressed bytes, header says {csize}"
            )
        expected = n * sum(dt.itemsize * c for dt, c in zip(dtypes, counts))
        # LZF expands at most 264 bytes from a 3-byte back-reference: a larger claim is corrupt
        # (and would allocate gigabytes before the data could say so).
        if int(usize) > 88 * int(csize) + 32:
            raise FileFormatError(
                f"{path}: corrupt PCD: {csize} compressed bytes cannot hold {usize} bytes"
            )
        if int(usize) != expected:
            raise FileFormatError(f"{path}: PCD uncompressed size {usize} != {expected}")
        buf = _lzf_decompress(body[8 : 8 + int(csize)], int(usize), path)
        off = 0  # binary_compressed stores the fields one after the other (column-major)
        for name, c, dt in zip(names, counts, dtypes):
            nbytes = n * c * dt.itemsize
            col = np.frombuffer(buf, dtype=dt, count=n * c, offset=off).reshape(n, c)
            columns[name] = col[:, 0] if c == 1 else col
            off += nbytes
    else:
        raise FileFormatError(f"{path}: unknown PCD DATA kind {data_kind!r}")
    xyz = np.column_stack([columns.pop("x"), columns.pop("y"), columns.pop("z")])
    fields = {k: np.ascontiguousarray(v) for k, v in columns.items() if k != "_"}
    grid = (height, width) if height > 1 else None
    return _finish(path, xyz, fields, grid)


def _pcd_xyz_type(points: np.ndarray) -> str:
    """float32 (PCL's and Open3D's point layout; Open3D's legacy reader reads a binary ``F 8``
    as zeros) when its rounding, at most ``max|c| * 2**-24``, stays under a millionth of the
    cloud's extent, which no range sensor resolves; float64 otherwise (georeferenced
    coordinates, where float32 would move points by up to ``max|c| * 6e-8``: 0.3 m at 5e6)."""
    if points.size == 0:
        return "<f4"
    extent = float(np.ptp(points, axis=0).max())
    return "<f4" if float(np.abs(points).max()) * 2.0**-24 <= 1e-6 * extent else "<f8"


def _write_pcd(
    path: Path, points: np.ndarray, fields: Mapping[str, np.ndarray], binary: bool
) -> None:
    vert = _ply_vertex_array(points, fields, "pcd", _pcd_xyz_type(points))
    names = list(vert.dtype.names or ())
    sizes, types = [], []
    for name in names:
        dt = vert.dtype[name]
        sizes.append(str(dt.itemsize))
        types.append({"f": "F", "i": "I", "u": "U"}[dt.kind])
    n = points.shape[0]
    head = (
        "# .PCD v0.7 - Point Cloud Data file format (written by rangefuse)\nVERSION 0.7\n"
        f"FIELDS {' '.join(names)}\nSIZE {' '.join(sizes)}\nTYPE {' '.join(types)}\n"
        f"COUNT {' '.join('1' for _ in names)}\nWIDTH {n}\nHEIGHT 1\n"
        f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {'binary' if binary else 'ascii'}\n"
    )
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(head.encode("ascii"))
        if binary:
            fh.write(vert.tobytes())
        else:
            fmt = " ".join("%.9g" if vert.dtype[k].kind == "f" else "%d" for k in names)
            cols = np.column_stack([vert[k].astype(np.float64) for k in names])
            np.savetxt(fh, cols, fmt=fmt)


# --------------------------------------------------------------------------------------------
# XYZ / CSV, NPZ, LAS


def _read_text(path: Path) -> PointCloud:
    with open(path, "rb") as fh:
        head = fh.read(4096).decode("utf-8", errors="replace")
    all_lines = [ln for ln in head.splitlines() if ln.strip()]
    lines = [ln for ln in all_lines if not ln.lstrip().startswith("#")]
    if not lines:
        raise FileFormatError(f"{path}: no data lines")
    delim = "," if ("," in lines[0] or path.suffix.lower() == ".csv") else None
    first = [t.strip() for t in (lines[0].split(",") if delim else lines[0].split())]
    try:
        [float(t) for t in first]
        names = None
        skip = 0
        # A commented header naming the columns ("# x y z intensity", as write_points writes)
        if all_lines[0].lstrip().startswith("#"):
            toks = all_lines[0].lstrip("# ").replace(",", " ").split()
            if {"x", "y", "z"} <= {t.lower() for t in toks} and len(toks) == len(first):
                names = [t.lower() for t in toks]
    except ValueError:
        names = [t.lower() for t in first]
        skip = 1
    try:
        with warnings.catch_warnings():  # no data lines: the error below says so
            warnings.filterwarnings("ignore", message="loadtxt: input contained no data")
            table = np.loadtxt(path, delimiter=delim, comments="#", skiprows=skip, ndmin=2)
    except ValueError as exc:
        raise FileFormatError(f"{path}: not a table of numbers ({exc})") from exc
    if table.shape[0] == 0:
        raise FileFormatError(f"{path}: no data lines")
    if names is not None:
        if not {"x", "y", "z"} <= set(names) or len(names) != table.shape[1]:
            raise FileFormatError(f"{path}: the header {first} does not name x, y, z columns")
        col = {n: table[:, i] for i, n in enumerate(names)}
        xyz = np.column_stack([col.pop("x"), col.pop("y"), col.pop("z")])
        return _finish(path, xyz, col)
    if table.shape[1] < 3:
        raise FileFormatError(f"{path}: not a point cloud ({table.shape[1]} columns, need >= 3)")
    extra = {f"col{i}": table[:, i] for i in range(3, table.shape[1])}
    return _finish(path, table[:, :3], extra)


def _write_text(
    path: Path, points: np.ndarray, fields: Mapping[str, np.ndarray], csv: bool
) -> None:
    vert = _ply_vertex_array(points, fields)
    names = list(vert.dtype.names or ())
    cols = np.column_stack([vert[k].astype(np.float64) for k in names])
    fmt = ["%.9g" if vert.dtype[k].kind == "f" else "%d" for k in names]
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        np.savetxt(
            fh, cols, fmt=fmt, delimiter="," if csv else " ",
            header=(",".join(names) if csv else " ".join(names)), comments="" if csv else "# ",
        )  # fmt: skip


def _read_npz(path: Path) -> PointCloud:
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as exc:  # zipfile.BadZipFile, ValueError, EOFError, ...
        raise FileFormatError(f"{path}: not a readable NPZ file ({exc})") from exc
    units = str(data.pop("units")) if "units" in data else None
    if "points" in data:
        xyz = data.pop("points")
        if xyz.ndim != 2 or xyz.shape[1] != 3:
            raise FileFormatError(f"{path}: `points` has shape {xyz.shape}, expected (N, 3)")
    elif {"x", "y", "z"} <= set(data):
        xyz = np.column_stack([data.pop("x"), data.pop("y"), data.pop("z")])
    else:
        raise FileFormatError(f"{path}: not a point cloud (no `points` or x, y, z arrays)")
    if xyz.dtype.kind not in "fiu":
        raise FileFormatError(f"{path}: `points` has dtype {xyz.dtype}, not a number")
    n = xyz.shape[0]
    fields = {k: v for k, v in data.items() if v.shape[:1] == (n,)}
    return _finish(path, xyz, fields, units=units)


def _read_las(path: Path) -> PointCloud:
    from .lasformat import read_las

    xyz, fields, units, metadata = read_las(path)
    cloud = _finish(path, xyz, fields, units=units)
    cloud.metadata.update(metadata)
    return cloud


def _read_scan(path: Path) -> PointCloud:
    """A PTX / E57 scan (:mod:`rangefuse.ptx`) as an organized cloud in the scanner's frame."""
    from .ptx import read_e57, read_ptx

    scan = read_ptx(path) if path.suffix.lower() == ".ptx" else read_e57(path)
    rows, cols = scan.shape
    valid = scan.valid.ravel()
    index = np.flatnonzero(valid).astype(np.int64)
    xyz = scan.xyz.reshape(-1, 3)[valid]
    fields = {"intensity": scan.intensity.ravel()[valid]}
    cloud = _finish(path, xyz, fields, (rows, cols), index, units="m")
    cloud.metadata["t_registered_scanner"] = scan.t_registered_scanner
    return cloud


# --------------------------------------------------------------------------------------------
# public readers and writers


def read_points(path: PathLike, *, fmt: Optional[str] = None) -> PointCloud:
    """Read a point cloud file.

    Parameters
    ----------
    path : str or PathLike
        A ``.ply``, ``.pcd``, ``.xyz`` / ``.txt`` (whitespace), ``.csv``, ``.npz``, ``.las`` or
        ``.laz`` file. XYZ/CSV: the first three columns are x, y, z unless a header line names
        them. NPZ: an ``(N, 3)`` array ``points`` (or arrays ``x``, ``y``, ``z``), optionally a
        string ``units`` and further ``(N, ...)`` arrays as fields.
    fmt : str, optional
        The format, overriding the suffix.

    Returns
    -------
    PointCloud
        Coordinates in the file's units, non-finite rows (invalid range-image pixels) dropped.

    Raises
    ------
    FileFormatError
        The file is missing, empty, truncated, not in the format, or holds no valid point.
    MissingDependencyError
        LAS/LAZ without laspy (the ``las`` extra).
    """
    p = _check_readable(path)
    kind = _format_of(p, fmt, POINT_FORMATS, "point cloud")
    reader = {
        "ply": _read_ply, "pcd": _read_pcd, "xyz": _read_text, "csv": _read_text,
        "npz": _read_npz, "las": _read_las, "laz": _read_las, "ptx": _read_scan,
        "e57": _read_scan,
    }[kind]  # fmt: skip
    try:
        cloud = reader(p)
        cloud.fields = from_file_fields(cloud.fields)
        return cloud
    except (FileFormatError, MissingDependencyError):
        raise
    except (OSError, ValueError, EOFError) as exc:
        raise FileFormatError(f"{p}: cannot be read as {kind.upper()} ({exc})") from exc


def write_points(
    path: PathLike,
    points: np.ndarray,
    fields: Optional[Mapping[str, np.ndarray]] = None,
    *,
    fmt: Optional[str] = None,
    binary: bool = True,
    units: Optional[str] = None,
    crs_wkt: Optional[str] = None,
    comments: Sequence[str] = (),
) -> Path:
    """Write a point cloud atomically (PLY binary, PCD, XYZ, CSV, NPZ, LAS or LAZ, from the
    suffix).

    Fields take the names other tools read (:mod:`rangefuse.pointfields`): ``rgb`` (N, 3)
    uint8 becomes ``red green blue`` (PLY, XYZ/CSV) or PCL's packed ``rgb`` (PCD);
    ``normals`` (N, 3) becomes ``nx ny nz`` (PLY) or ``normal_x normal_y normal_z`` (PCD).
    PCD stores x, y, z as float32 (PCL's layout) unless that would round them by more than a
    millionth of the cloud's extent (georeferenced coordinates), then as float64.

    Parameters
    ----------
    path : str or PathLike
        The destination; its directory is created if needed.
    points : (N, 3) float
        Coordinates, written as float64.
    fields : dict of str -> (N,) or (N, k) numeric arrays, optional
        Per-point attributes written beside x, y, z (another (N, k) field becomes ``name_0``
        ...). LAS takes only ``intensity``, ``classification``, ``return_number``,
        ``gps_time`` and ``rgb``.
    fmt : str, optional
        The format, overriding the suffix.
    binary : bool
        PCD only: binary (default) or ascii data.
    units : str, optional
        NPZ: stored as the ``units`` entry; PLY: a ``units: <units>`` header comment; LAS/LAZ
        without ``crs_wkt``: a local coordinate system naming the unit (so that a cloud in feet
        reads back in feet).
    comments : sequence of str
        PLY only: header comments (one line each).
    crs_wkt : str, optional
        LAS/LAZ: the coordinate system, as WKT (e.g. a read cloud's ``metadata["crs_wkt"]``).

    Returns
    -------
    Path
        ``path``.
    """
    from ._validate import as_points

    p = Path(path)
    kind = _format_of(p, fmt, ("ply", "pcd", "xyz", "csv", "npz", "las", "laz"), "point cloud")
    pts = as_points(points, "points", min_count=0)
    fields = dict(fields or {})
    if units is not None:
        unit_scale(units)
    if kind in ("las", "laz"):
        from .lasformat import write_las

        _ply_vertex_array(pts, fields)  # validates the field shapes
        with atomic_path(p) as tmp:
            write_las(tmp, pts, fields, units=units, crs_wkt=crs_wkt, laz=kind == "laz")
    elif kind == "ply":
        notes = [*([f"units: {units}"] if units is not None else []), *comments]
        _write_ply(p, _ply_vertex_array(pts, fields), comments=_comment_lines(notes))
    elif kind == "pcd":
        _write_pcd(p, pts, fields, binary)
    elif kind in ("xyz", "csv"):
        _write_text(p, pts, fields, kind == "csv")
    else:
        _ply_vertex_array(pts, fields)  # validates the field shapes
        extra: Dict[str, Any] = {k: np.asarray(v) for k, v in fields.items()}
        if units is not None:
            extra["units"] = np.array(units)
        with atomic_path(p) as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(fh, points=pts, **extra)
    return p


def write_mesh(
    path: PathLike,
    vertices: np.ndarray,
    triangles: np.ndarray,
    *,
    vertex_fields: Optional[Mapping[str, np.ndarray]] = None,
    fmt: Optional[str] = None,
    comments: Sequence[str] = (),
) -> Path:
    """Write a triangle mesh atomically: binary PLY or OBJ (from the suffix).

    Parameters
    ----------
    vertices : (V, 3) float
        Vertex coordinates.
    triangles : (T, 3) integer
        Vertex indices of each triangle (0-based; OBJ gets them 1-based).
    vertex_fields : dict, optional
        Per-vertex attributes (PLY only).
    comments : sequence of str
        Header comments, one line each (PLY ``comment`` lines, OBJ ``#`` lines), e.g.
        ``["units: mm"]``.
    """
    from ._validate import as_points

    p = Path(path)
    kind = _format_of(p, fmt, MESH_FORMATS, "mesh")
    v = as_points(vertices, "vertices", min_count=0)
    t = np.asarray(triangles)
    if t.ndim != 2 or t.shape[1] != 3 or t.dtype.kind not in "iu":
        raise InvalidInputError(f"`triangles` must be (T, 3) integers, got {t.shape} {t.dtype}")
    if t.size and (t.min() < 0 or t.max() >= v.shape[0]):
        raise InvalidInputError(f"`triangles` index outside the {v.shape[0]} vertices")
    notes = _comment_lines(comments)
    if kind == "ply":
        _write_ply(p, _ply_vertex_array(v, dict(vertex_fields or {})), t, notes)
    else:
        with atomic_path(p) as tmp, open(tmp, "w", encoding="ascii") as fh:
            fh.write("# written by rangefuse\n")
            fh.writelines(f"# {c}\n" for c in notes)
            np.savetxt(fh, v, fmt="v %.9g %.9g %.9g")
            np.savetxt(fh, t.astype(np.int64) + 1, fmt="f %d %d %d")
    return p


@dataclass
class MeshData:
    """A mesh read from a file: ``vertices`` (V, 3) float64, ``triangles`` (T, 3) uint32."""

    vertices: np.ndarray
    triangles: np.ndarray
    path: Optional[Path] = None


def read_mesh(path: PathLike, *, fmt: Optional[str] = None) -> MeshData:
    """Read a triangle mesh from PLY (``vertex`` + ``face``) or OBJ (``v`` and ``f`` lines)."""
    p = _check_readable(path)
    kind = _format_of(p, fmt, MESH_FORMATS, "mesh")
    if kind == "ply":
        from plyfile import PlyData

        try:
            ply = PlyData.read(str(p))
            vd = ply["vertex"].data
            fd = ply["face"].data
        except KeyError as exc:
            raise FileFormatError(f"{p}: not a mesh (no {exc.args[0]} element)") from None
        except Exception as exc:
            raise FileFormatError(f"{p}: not a readable PLY file ({exc})") from exc
        verts = np.column_stack([vd["x"], vd["y"], vd["z"]]).astype(np.float64)
        faces = fd[fd.dtype.names[0]]
        if len(faces) and not all(len(f) == 3 for f in faces[: min(len(faces), 1000)]):
            raise FileFormatError(f"{p}: only triangle faces are supported")
        tris = np.array([list(f) for f in faces], dtype=np.int64).reshape(-1, 3)
    else:
        vs, fs = [], []
        with open(p, encoding="utf-8", errors="replace") as fh:
            for ln, line in enumerate(fh, 1):
                parts = line.split()
                try:
                    if parts[:1] == ["v"]:
                        vs.append([float(x) for x in parts[1:4]])
                    elif parts[:1] == ["f"]:
                        idx = [int(tok.split("/")[0]) for tok in parts[1:]]
                        for k in range(1, len(idx) - 1):  # fan-triangulate polygons
                            fs.append([idx[0], idx[k], idx[k + 1]])
                except ValueError as exc:
                    raise FileFormatError(f"{p}:{ln}: malformed OBJ line ({exc})") from exc
        verts = np.array(vs, dtype=np.float64).reshape(-1, 3)
        tris = np.array(fs, dtype=np.int64).reshape(-1, 3)
        tris = np.where(tris < 0, tris + len(verts), tris - 1)  # negative = relative indices
    if verts.shape[0] == 0 or tris.shape[0] == 0:
        raise FileFormatError(f"{p}: the mesh has no vertices or no triangles")
    if tris.min() < 0 or tris.max() >= verts.shape[0]:
        raise FileFormatError(f"{p}: a face refers to a vertex that does not exist")
    return MeshData(verts, tris.astype(np.uint32), p)


# --------------------------------------------------------------------------------------------
# images: depth maps, masks


def _read_image_array(p: Path, cv2_flag: str) -> np.ndarray:
    """The array of an NPY file, or of an image read by OpenCV with ``cv2.<cv2_flag>``."""
    if p.suffix.lower() == ".npy":
        try:
            with open(p, "rb") as fh:
                return np.load(fh, allow_pickle=False)
        except Exception as exc:
            raise FileFormatError(f"{p}: not a readable NPY file ({exc})") from exc
    import cv2

    img = cv2.imread(str(p), getattr(cv2, cv2_flag))
    if img is None:
        raise FileFormatError(f"{p}: not a readable image")
    return img


def read_stanford_conf(path: PathLike) -> Dict[str, np.ndarray]:
    """Read the poses of a Stanford 3D Scanning Repository ``.conf`` file.

    Each ``bmesh <file> tx ty tz qx qy qz qw`` line gives the pose of one range scan. The
    result maps the scan's file stem (e.g. ``"bun045"``) to ``t_ref_scan``, ``(4, 4)`` float64,
    mapping the scan's points into the reference frame as ``p_ref = R(q)^T p + t`` (the
    convention checked in tests/data/SOURCE.md; R(q) is the rotation of the unit quaternion
    (x, y, z, w)). ``camera`` lines (a viewpoint only) are ignored.
    """
    p = _check_readable(path)
    poses: Dict[str, np.ndarray] = {}
    for lineno, line in enumerate(p.read_text().splitlines(), 1):
        parts = line.split()
        if not parts or parts[0] != "bmesh":
            continue
        try:
            tx, ty, tz, qx, qy, qz, qw = map(float, parts[2:9])
        except ValueError as exc:
            raise FileFormatError(f"{p}:{lineno}: a bmesh line needs 7 numbers ({exc})") from exc
        q = np.array([qx, qy, qz, qw])
        norm = np.linalg.norm(q)
        if not np.isfinite(norm) or norm == 0:
            raise FileFormatError(f"{p}:{lineno}: the quaternion is not a rotation")
        x, y, z, w = q / norm
        r = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        t = np.eye(4)
        t[:3, :3] = r.T
        t[:3, 3] = [tx, ty, tz]
        poses[Path(parts[1]).stem] = t
    if not poses:
        raise FileFormatError(f"{p}: no `bmesh` line: not a Stanford .conf file")
    return poses


def read_depth_image(
    path: PathLike, *, scale: Optional[float] = None, depth_format: Optional[str] = None
) -> np.ndarray:
    """Read a depth image (16-bit PNG/TIFF/PGM, or NPY) as ``(H, W)`` float64 metres; 0 -> NaN.

    Parameters
    ----------
    path : path
    scale : float, optional
        Metres per stored unit of an integer image (0.001: millimetres). NPY files of floats
        hold metres already (scale ignored).
    depth_format : {"kinect-mm", "tum", "sun", "nyu-raw"}, optional
        A data set's encoding (:mod:`rangefuse.depth_formats`), instead of ``scale``.

    With neither, the image is read as millimetres after checks that refuse, naming the file
    and the preset that reads it, an 8-bit image, a byte-swapped raw disparity (NYU raw), a
    bit-rotated image (SUN RGB-D) and a median beyond 10 m (TUM's 5000 per metre).

    Raises
    ------
    FileFormatError
        Not a one-channel image, or (without ``scale``/``depth_format``) one of the above.
    InvalidInputError
        ``scale`` not a finite number > 0, an unknown ``depth_format``, or both given.
    """
    from . import depth_formats as dfm

    dfm.check_depth_format(depth_format)
    if scale is not None:
        if isinstance(scale, bool) or not isinstance(scale, (int, float, np.floating)):
            raise InvalidInputError(f"`scale` must be a number (metres per unit), got {scale!r}")
        if not (np.isfinite(scale) and scale > 0):
            raise InvalidInputError(
                f"`scale` (--depth-scale) must be a finite number > 0 metres per unit, got {scale}"
            )
        if depth_format is not None:
            raise InvalidInputError("give `scale` (--depth-scale) or `depth_format`, not both")
    p = _check_readable(path)
    if depth_format == "nyu-raw":
        img = dfm.read_pgm16_little_endian(p)
    else:
        img = _read_image_array(p, "IMREAD_UNCHANGED")
    if img.ndim != 2:
        raise FileFormatError(f"{p}: a depth image must have one channel, got shape {img.shape}")
    if img.dtype.kind in "iu":
        if img.dtype.kind == "i" and img.size and img.min() < 0:
            raise FileFormatError(f"{p}: negative values in an integer depth image")
        if depth_format is not None:
            depth = dfm.decode(p, img, depth_format)
        else:
            if scale is None:
                dfm.check_unlabelled(p, img)
            elif img.dtype.itemsize == 1:
                dfm.check_unlabelled(p, img)  # 8-bit: refused whatever the scale
            depth = img.astype(np.float64) * (0.001 if scale is None else float(scale))
    elif img.dtype.kind == "f":
        depth = img.astype(np.float64)
    else:
        raise FileFormatError(f"{p}: a depth image must hold numbers, got dtype {img.dtype}")
    depth[~(depth > 0)] = np.nan
    return depth


def read_mask(path: PathLike) -> np.ndarray:
    """Read a mask image (PNG/...: non-zero = selected; or a boolean/integer NPY) as (H, W) bool."""
    p = _check_readable(path)
    m = _read_image_array(p, "IMREAD_GRAYSCALE")
    if m.ndim != 2:
        raise FileFormatError(f"{p}: a mask must be a 2-D image, got shape {m.shape}")
    return np.asarray(m) != 0


def write_png(path: PathLike, image: np.ndarray) -> Path:
    """Write an image (uint8/uint16, grey or BGR) as PNG atomically."""
    import cv2

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise RangefuseError(f"{path}: OpenCV could not write the PNG")
    return Path(path)


def read_json(path: PathLike) -> Any:
    """Read a JSON file, raising FileFormatError naming the file on any problem."""
    p = _check_readable(path)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"{p}: not valid JSON ({exc})") from exc


def read(path: PathLike, *, fmt: Optional[str] = None, **options: Any) -> Any:
    """Read any format rangefuse knows: see :func:`rangefuse.readwrite.read`."""
    from .readwrite import read as _read

    return _read(path, fmt=fmt, **options)


def write(path: PathLike, data: Any, *, fmt: Optional[str] = None, **options: Any) -> Path:
    """Write points, a mesh or an image in the suffix's format: see
    :func:`rangefuse.readwrite.write`."""
    from .readwrite import write as _write

    return _write(path, data, fmt=fmt, **options)


__all__ = [
    "MeshData",
    "MissingDependencyError",
    "PointCloud",
    "UNITS_TO_M",
    "atomic_path",
    "deferred_interrupt",
    "read",
    "read_depth_image",
    "read_json",
    "read_mask",
    "read_mesh",
    "read_points",
    "read_stanford_conf",
    "remove_stale_temporaries",
    "unit_scale",
    "write_bytes_atomic",
    "write_mesh",
    "write",
    "write_png",
    "write_points",
    "write_text_atomic",
]
