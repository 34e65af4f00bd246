"""Reference scans on their scan grid: Leica PTX read and write, E57 read, the grid intensity
image.

A terrestrial laser scanner records range on a regular angular grid; its exports keep the grid
(rows x columns of x, y, z and intensity). :class:`ReferenceScan` holds one such scan as images:
``xyz[row, col]``, ``intensity[row, col]``, with row 0 at the top and columns left to right as
the scanner turned.

**PTX** (Leica Cyclone's ASCII interchange format, the HDS6000's export; layout as documented by
Leica's Cyclone help and reproduced by P. Bourke, paulbourke.net/dataformats/ptx, and the
Spatial Analyzer manual): per scan a header of 10 lines::

    number of columns
    number of rows
    st1 st2 st3          scanner registered position
    sx1 sx2 sx3          scanner registered axis X
    sy1 sy2 sy3          scanner registered axis Y
    sz1 sz2 sz3          scanner registered axis Z
    r11 r12 r13 0        4x4 transformation matrix, transposed:
    r21 r22 r23 0        its last line holds the translation
    r31 r32 r33 0
    tr1 tr2 tr3 1

then ``columns x rows`` point lines ``x y z intensity [r g b]``, column after column (a column
is one vertical sweep of the scanner). Points are in the scanner's own frame; the matrix ``M``
maps them into the registered frame for row vectors, ``p_reg = p @ M[:3, :3] + M[3, :3]``, i.e.
``t_registered_scanner = [[M[:3, :3].T, M[3, :3]], [0, 1]]``. A point with ``x = y = z = 0`` is a
missing return (conventionally written ``0 0 0 0.5``). Within a column, this module takes the
points to run from the bottom of the sweep to its top (``rows_bottom_up=True``), the order the
HDS6000's vertical mirror records them: an assumption (not stated in the sources above); pass
``rows_bottom_up=False`` for files written top-down. Only the first scan of a file is read.

**E57** (ASTM E2807) is read through ``pye57`` (the optional ``e57`` extra), its grid from the
``rowIndex`` / ``columnIndex`` fields.
"""

from __future__ import annotations

import io as _io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from .errors import FileFormatError, InvalidInputError, MissingDependencyError
from .io import PathLike, atomic_path

__all__ = ["ReferenceScan", "as_reference_scan", "grid_intensity_image", "read_e57", "read_ptx",
           "read_reference", "write_ptx"]  # fmt: skip


@dataclass(frozen=True)
class ReferenceScan:
    """One scan on its grid.

    Attributes
    ----------
    xyz : ndarray, (rows, cols, 3) float64
        Points in the scanner's frame, metres; 0 where there was no return.
    intensity : ndarray, (rows, cols) float32
        Return intensity, in [0, 1] for PTX; 0 where there was no return.
    t_registered_scanner : ndarray, (4, 4) float64
        Maps scanner-frame points into the registered frame (the PTX header's matrix).
    path : Path or None
        The file read.
    """

    xyz: np.ndarray
    intensity: np.ndarray
    t_registered_scanner: np.ndarray = field(default_factory=lambda: np.eye(4))
    path: Optional[Path] = None

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, cols)``."""
        return self.intensity.shape

    @property
    def valid(self) -> np.ndarray:
        """Cells with a return (a point other than the origin), (rows, cols) bool."""
        return np.any(self.xyz != 0, axis=2) & np.all(np.isfinite(self.xyz), axis=2)

    def points(self) -> np.ndarray:
        """The valid cells' points in row-major order, (N, 3) float64, scanner frame."""
        return self.xyz[self.valid]

    def intensity_image(self) -> np.ndarray:
        """:func:`grid_intensity_image` of this scan, (rows, cols) uint8."""
        return grid_intensity_image(self.intensity, self.valid)


def as_reference_scan(value: Any, name: str = "reference") -> ReferenceScan:
    """A :class:`ReferenceScan` from itself, a path (PTX or E57) or anything with ``xyz`` and
    ``intensity`` grids (e.g. a simulated :class:`~rangefuse.simulate.ScanGrid`)."""
    if isinstance(value, ReferenceScan):
        return value
    if isinstance(value, (str, Path)):
        return read_reference(value)
    xyz = getattr(value, "xyz", None)
    inten = getattr(value, "intensity", None)
    if xyz is None or inten is None:
        raise InvalidInputError(
            f"`{name}` must be a ReferenceScan, a PTX/E57 path or a scan grid with `xyz` and "
            f"`intensity`; got {type(value).__name__}"
        )
    xyz = np.asarray(xyz, dtype=np.float64)
    inten = np.asarray(inten, dtype=np.float32)
    if xyz.ndim != 3 or xyz.shape[2] != 3 or inten.shape != xyz.shape[:2]:
        raise InvalidInputError(
            f"`{name}`: `xyz` must be (rows, cols, 3) and `intensity` (rows, cols); got "
            f"{xyz.shape} and {inten.shape}"
        )
    return ReferenceScan(xyz, inten)


def grid_intensity_image(
    intensity: np.ndarray, valid: Optional[np.ndarray] = None, *, percentiles=(0.5, 99.5)
) -> np.ndarray:
    """The scan grid's intensity as an 8-bit image for keypoint matching.

    The valid cells' intensities are stretched linearly between the given percentiles to 0-255
    (the scanner's intensity scale is arbitrary); cells without a return are 0.

    Parameters
    ----------
    intensity : ndarray, (rows, cols) float
    valid : ndarray, (rows, cols) bool, optional
        Default: ``intensity > 0``.

    Returns
    -------
    ndarray, (rows, cols) uint8
    """
    inten = np.asarray(intensity, dtype=np.float64)
    if inten.ndim != 2:
        raise InvalidInputError(f"`intensity` must be (rows, cols), got shape {inten.shape}")
    ok = (inten > 0) if valid is None else np.asarray(valid, dtype=bool)
    ok = ok & np.isfinite(inten)
    out = np.zeros(inten.shape, dtype=np.uint8)
    if not ok.any():
        return out
    lo, hi = np.percentile(inten[ok], percentiles)
    scale = 255.0 / max(hi - lo, 1e-12)
    out[ok] = np.clip(np.rint((inten[ok] - lo) * scale), 0, 255).astype(np.uint8)
    return out


# --------------------------------------------------------------------------------------------
# PTX


def _header_numbers(lines: list[bytes], start: int, count: int, width: int, path: Path):
    rows = []
    for k in range(count):
        i = start + k
        if i >= len(lines):
            raise FileFormatError(f"{path}: the PTX header ends at line {i + 1}, expected 10 lines")
        try:
            vals = [float(v) for v in lines[i].split()]
        except ValueError:
            raise FileFormatError(
                f"{path}:{i + 1}: PTX header line {i + 1} must hold {width} numbers, got "
                f"{lines[i][:60]!r}"
            ) from None
        if len(vals) != width:
            raise FileFormatError(
                f"{path}:{i + 1}: PTX header line {i + 1} must hold {width} numbers, got "
                f"{len(vals)}"
            )
        rows.append(vals)
    return np.array(rows)


def read_ptx(path: PathLike, *, rows_bottom_up: bool = True) -> ReferenceScan:
    """Read the first scan of a Leica PTX file (see the module docstring).

    Parameters
    ----------
    path : str or Path
    rows_bottom_up : bool
        Whether each column's points run from the bottom row up (default) or from the top.

    Returns
    -------
    ReferenceScan
        ``xyz`` in the scanner's own frame (metres, as the file gives them), the header's matrix
        as ``t_registered_scanner``.

    Raises
    ------
    FileFormatError
        A missing or empty file, a header that is not two positive integers and 8 lines of 3
        or 4 numbers, a point line without 4 numbers, fewer point lines than columns x rows.
    """
    p = Path(path)
    if not p.is_file():
        raise FileFormatError(f"{p}: no such file")
    data = p.read_bytes()
    if not data.strip():
        raise FileFormatError(f"{p}: the file is empty")
    lines = data.split(b"\n", 10)
    dims = []
    for i in range(2):
        tok = lines[i].split() if i < len(lines) else []
        if len(tok) != 1 or not tok[0].isdigit() or int(tok[0]) < 1:
            raise FileFormatError(
                f"{p}:{i + 1}: a PTX file starts with the number of columns and of rows (one "
                f"positive integer a line); line {i + 1} is "
                f"{(lines[i][:60] if i < len(lines) else b'')!r}"
            )
        dims.append(int(tok[0]))
    cols, rows = dims
    _header_numbers(lines, 2, 4, 3, p)
    m = _header_numbers(lines, 6, 4, 4, p)
    if np.abs(m[:, 3] - [0, 0, 0, 1]).max() > 1e-6:
        raise FileFormatError(f"{p}:7-10: the PTX matrix's last column must be 0 0 0 1")
    t_reg = np.eye(4)
    t_reg[:3, :3] = m[:3, :3].T
    t_reg[:3, 3] = m[3, :3]
    body = lines[10] if len(lines) > 10 else b""
    n = rows * cols
    body_lines = body.splitlines()
    body_lines = [ln for ln in body_lines[: n + 1] if ln.strip()]
    if len(body_lines) < n:
        raise FileFormatError(
            f"{p}: truncated PTX: {cols} columns x {rows} rows need {n} point lines, the file "
            f"has {len(body_lines)}"
        )
    body_lines = body_lines[:n]
    width = len(body_lines[0].split())
    if width not in (4, 7):
        raise FileFormatError(
            f"{p}:11: a PTX point line holds x y z intensity [r g b], got {width} values"
        )
    try:
        arr = np.loadtxt(_io.BytesIO(b"\n".join(body_lines)), dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise FileFormatError(f"{p}: a PTX point line is not {width} numbers ({exc})") from exc
    if arr.shape != (n, width):
        raise FileFormatError(f"{p}: PTX point lines of different lengths (expected {width})")
    grid = arr.reshape(cols, rows, width)  # column after column
    if rows_bottom_up:
        grid = grid[:, ::-1]
    grid = np.transpose(grid, (1, 0, 2))  # (rows, cols, width), row 0 at the top
    xyz = np.ascontiguousarray(grid[..., :3])
    missing = ~np.any(xyz != 0, axis=2)
    inten = np.where(missing, 0.0, grid[..., 3]).astype(np.float32)
    return ReferenceScan(xyz, inten, t_reg, p)


def write_ptx(
    path: PathLike,
    scan: Any,
    *,
    t_registered_scanner: Optional[np.ndarray] = None,
    rows_bottom_up: bool = True,
) -> Path:
    """Write a scan grid as a one-scan PTX file, atomically.

    Parameters
    ----------
    path : str or Path
    scan : ReferenceScan or ScanGrid (anything with ``xyz`` and ``intensity`` grids)
        Cells without a return are written ``0 0 0 0.5``.
    t_registered_scanner : ndarray (4, 4), optional
        The header's matrix; default the scan's own (identity for a simulated grid).
    rows_bottom_up : bool
        The order of the points within a column (see :func:`read_ptx`).

    Returns
    -------
    Path
    """
    s = as_reference_scan(scan, "scan")
    t = (
        np.asarray(t_registered_scanner, dtype=np.float64)
        if t_registered_scanner is not None
        else s.t_registered_scanner
    )
    if t.shape != (4, 4):
        raise InvalidInputError(f"`t_registered_scanner` must be (4, 4), got {t.shape}")
    rows, cols = s.shape
    valid = s.valid
    vals = np.concatenate([s.xyz, s.intensity[..., None].astype(np.float64)], axis=2)
    vals[~valid] = (0.0, 0.0, 0.0, 0.5)
    grid = np.transpose(vals, (1, 0, 2))  # (cols, rows, 4)
    if rows_bottom_up:
        grid = grid[:, ::-1]
    r, tr = t[:3, :3], t[:3, 3]
    header = [str(cols), str(rows)]
    header.append(" ".join(f"{v:.6f}" for v in tr))
    header += [" ".join(f"{v:.9f}" for v in r[:, k]) for k in range(3)]
    header += [" ".join(f"{v:.9f}" for v in r[:, k]) + " 0" for k in range(3)]
    header.append(" ".join(f"{v:.6f}" for v in tr) + " 1")
    with atomic_path(path) as tmp, open(tmp, "w", encoding="ascii") as fh:
        fh.write("\n".join(header) + "\n")
        np.savetxt(fh, grid.reshape(-1, 4), fmt=["%.5f", "%.5f", "%.5f", "%.4f"])
    return Path(path)


# --------------------------------------------------------------------------------------------
# E57


def read_e57(path: PathLike, scan_index: int = 0) -> ReferenceScan:
    """Read one scan of an E57 file on its grid, through ``pye57`` (``pip install
    'rangefuse[e57]'``).

    The scan must carry ``rowIndex`` and ``columnIndex`` (a structured scan); points are in the
    scan's own frame, ``t_registered_scanner`` is the scan's pose from the file.

    Raises
    ------
    MissingDependencyError
        pye57 is not installed.
    FileFormatError
        Not a readable E57 file, no such scan, no grid indices.
    """
    try:
        import pye57
    except ImportError as exc:
        raise MissingDependencyError(
            "reading E57 needs pye57: pip install 'rangefuse[e57]'"
        ) from exc
    p = Path(path)
    if not p.is_file():
        raise FileFormatError(f"{p}: no such file")
    try:
        e57 = pye57.E57(str(p))
        if not (0 <= scan_index < e57.scan_count):
            raise FileFormatError(f"{p}: no scan {scan_index} (the file has {e57.scan_count})")
        raw = e57.read_scan_raw(scan_index)
        header = e57.get_header(scan_index)
    except FileFormatError:
        raise
    except Exception as exc:  # pye57 raises its own and libE57's exceptions
        raise FileFormatError(f"{p}: not a readable E57 file ({exc})") from exc
    if "rowIndex" not in raw or "columnIndex" not in raw:
        raise FileFormatError(f"{p}: scan {scan_index} has no rowIndex/columnIndex (no grid)")
    if "cartesianX" not in raw:
        raise FileFormatError(f"{p}: scan {scan_index} has no cartesian coordinates")
    r = np.asarray(raw["rowIndex"], dtype=np.int64)
    c = np.asarray(raw["columnIndex"], dtype=np.int64)
    rows, cols = int(r.max()) + 1, int(c.max()) + 1
    xyz = np.zeros((rows, cols, 3))
    xyz[r, c, 0] = raw["cartesianX"]
    xyz[r, c, 1] = raw["cartesianY"]
    xyz[r, c, 2] = raw["cartesianZ"]
    inten = np.zeros((rows, cols), dtype=np.float32)
    if "intensity" in raw:
        inten[r, c] = raw["intensity"]
    if "cartesianInvalidState" in raw:
        bad = np.asarray(raw["cartesianInvalidState"]) != 0
        xyz[r[bad], c[bad]] = 0.0
        inten[r[bad], c[bad]] = 0.0
    t = np.eye(4)
    try:
        t[:3, :3] = np.asarray(header.rotation_matrix)
        t[:3, 3] = np.asarray(header.translation)
    except Exception:  # noqa: BLE001 - a scan without a pose: identity
        pass
    return ReferenceScan(xyz, inten, t, p)


def read_reference(path: PathLike) -> ReferenceScan:
    """Read a reference scan by its suffix: ``.ptx`` or ``.e57``."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".ptx":
        return read_ptx(p)
    if suffix == ".e57":
        return read_e57(p)
    raise FileFormatError(f"{p}: a reference scan must be .ptx or .e57, got {suffix!r}")


Reference = Union[ReferenceScan, PathLike]
