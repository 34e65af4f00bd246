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
is one vertical sweep of the scanner); a file may hold several scans one after another. Points
are in the scanner's own frame; the matrix ``M`` maps them into the registered frame for row
vectors, ``p_reg = p @ M[:3, :3] + M[3, :3]``, i.e.
``t_registered_scanner = [[M[:3, :3].T, M[3, :3]], [0, 1]]``. A point with ``x = y = z = 0`` is a
missing return (conventionally written ``0 0 0 0.5``). The order within a column (bottom up or
top down) and of the columns differs between exporters and is not in the header: it is read
from the points (:mod:`rangefuse.grid_order`), unless given.

**E57** (ASTM E2807) is read through ``pye57`` (the optional ``e57`` extra), its grid from the
``rowIndex`` / ``columnIndex`` fields, oriented the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from .errors import FileFormatError, InvalidInputError, MissingDependencyError
from .grid_order import GridOrder, detect_grid_order, orient_grid, oriented_copy
from .io import PathLike, atomic_path

__all__ = ["ReferenceScan", "ScanInfo", "as_reference_scan", "grid_intensity_image", "list_scans",
           "read_e57", "read_ptx", "read_reference", "write_ptx"]  # fmt: skip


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
    grid_order : GridOrder or None
        How the file's order became the image (None for a grid given as arrays).
    scan_index, scan_count : int
        Which scan of the file this is, of how many.
    rgb : ndarray, (rows, cols, 3) uint8, or None
        The scan's colours, where the file has them.
    """

    xyz: np.ndarray
    intensity: np.ndarray
    t_registered_scanner: np.ndarray = field(default_factory=lambda: np.eye(4))
    path: Optional[Path] = None
    grid_order: Optional[GridOrder] = None
    scan_index: int = 0
    scan_count: int = 1
    rgb: Optional[np.ndarray] = None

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


@dataclass(frozen=True)
class ScanInfo:
    """One scan of a multi-scan file, as listed by :func:`list_scans`.

    Attributes
    ----------
    index : int
        0-based, as ``scan=`` (``--scan``) takes it.
    rows, columns : int
        The grid as stored (PTX: points per column, columns).
    t_registered_scanner : ndarray, (4, 4) float64
    first_line : int or None
        The PTX header's first line (None for E57).
    """

    index: int
    rows: int
    columns: int
    t_registered_scanner: np.ndarray
    first_line: Optional[int] = None

    def describe(self) -> str:
        """``"scan 1: 800 x 1200 points at (x, y, z) m, line 960013"``."""
        x, y, z = self.t_registered_scanner[:3, 3]
        where = f", line {self.first_line}" if self.first_line else ""
        return (
            f"scan {self.index}: {self.rows} x {self.columns} points at ({x:.3f}, {y:.3f}, "
            f"{z:.3f}) m{where}"
        )


def _scan_infos(headers: list) -> list[ScanInfo]:
    return [
        ScanInfo(
            i,
            int(h["rows"]),
            int(h["columns"]),
            np.asarray(h["t_registered_scanner"]),
            int(h["first_line"]),
        )  # fmt: skip
        for i, h in enumerate(headers)
    ]


def _choose_scan(path: Path, scan: Optional[int], infos: list[ScanInfo]) -> int:
    if scan is None:
        if len(infos) > 1:
            raise InvalidInputError(
                f"{path} holds {len(infos)} scans; choose one with scan=N (--scan N):\n  "
                + "\n  ".join(i.describe() for i in infos)
            )
        return 0
    if isinstance(scan, bool) or not isinstance(scan, (int, np.integer)):
        raise InvalidInputError(f"`scan` must be an int, got {type(scan).__name__}")
    if not 0 <= scan < len(infos):
        raise InvalidInputError(
            f"{path}: no scan {scan}; the file holds {len(infos)}:\n  "
            + "\n  ".join(i.describe() for i in infos)
        )
    return int(scan)


def read_ptx(
    path: PathLike,
    *,
    scan: Optional[int] = None,
    rows_bottom_up: Optional[bool] = None,
    columns_right_to_left: Optional[bool] = None,
    num_threads: Optional[int] = None,
) -> ReferenceScan:
    """Read one scan of a Leica PTX file onto its grid, oriented from its points (see the
    module docstring and :mod:`rangefuse.grid_order`).

    The file is parsed in the Rust core (in parallel, into the arrays directly); every scan's
    header is checked against the file, so lines beyond or short of a header's counts are an
    error naming the line.

    Parameters
    ----------
    path : str or Path
    scan : int, optional
        Which scan (0-based); required when the file holds several (the error lists them).
    rows_bottom_up, columns_right_to_left : bool, optional
        Overrides of the orientation the points give: each column's points run from the
        bottom of the sweep up (or from the top down); the columns run right to left as seen
        from the scanner (or left to right). Giving both also keeps each PTX column a sweep.
    num_threads : int, optional
        Threads of the parser (default: all).

    Returns
    -------
    ReferenceScan
        ``xyz`` in the scanner's own frame (metres, as the file gives them), the header's
        matrix as ``t_registered_scanner``, the orientation found as ``grid_order``.

    Raises
    ------
    FileFormatError
        A missing or unreadable file, a bad header, a point line that is not 4 or 7 numbers,
        point lines beyond or short of a header's count (the file and line named).
    InvalidInputError
        ``scan`` missing for a multi-scan file, or not in it.
    """
    from . import _core
    from ._validate import check_num_threads

    p = Path(path)
    if not p.is_file():
        raise FileFormatError(f"{p}: no such file")
    threads = check_num_threads(num_threads)
    if scan is not None and (
        isinstance(scan, bool) or not isinstance(scan, (int, np.integer)) or scan < 0
    ):
        raise InvalidInputError(f"`scan` must be an int >= 0, got {scan!r}")
    index = 0 if scan is None else int(scan)
    try:
        # One pass: the scan's points and every scan's header (checked against the file).
        head, xyz, inten, rgb, headers = _core.read_ptx(str(p), index, threads)
    except FileFormatError:
        raise
    except InvalidInputError:  # no such scan: name the ones there are
        _choose_scan(p, index, _scan_infos(_core.ptx_headers(str(p))))
        raise
    _choose_scan(p, scan, _scan_infos(headers))
    cols, rows = int(head["columns"]), int(head["rows"])
    grid = xyz.reshape(cols, rows, 3)  # column after column
    valid = np.any(grid != 0, axis=2)
    override = None if rows_bottom_up is None or columns_right_to_left is None else 1
    order = detect_grid_order(
        grid, valid, elevation_axis=override, rows_bottom_up=rows_bottom_up,
        columns_right_to_left=columns_right_to_left, default_elevation_axis=1,
    )  # fmt: skip
    img_xyz = oriented_copy(grid, order, threads)
    del grid, xyz
    img_valid = oriented_copy(valid, order, threads)
    img_int = oriented_copy(inten.reshape(cols, rows), order, threads)
    img_int[~img_valid] = 0.0
    img_rgb = None
    if rgb is not None:
        img_rgb = oriented_copy(rgb.reshape(cols, rows, 3), order, threads)
    return ReferenceScan(
        img_xyz, img_int, np.asarray(head["t_registered_scanner"]), p, grid_order=order,
        scan_index=int(index), scan_count=len(headers), rgb=img_rgb,
    )  # fmt: skip


def _ptx_text(s: "ReferenceScan", t: np.ndarray, order: GridOrder) -> tuple[list[str], np.ndarray]:
    """The header lines and the ``(N, 4)`` point values of one scan stored in ``order``."""
    valid = s.valid
    vals = np.concatenate([s.xyz, s.intensity[..., None].astype(np.float64)], axis=2)
    vals[~valid] = (0.0, 0.0, 0.0, 0.5)
    # Undo orient_grid: image -> stored (A, B): the file's columns are the stored axis 0.
    g = vals
    if order.columns_flipped:
        g = g[:, ::-1]
    if order.rows_flipped:
        g = g[::-1]
    stored = g if order.elevation_axis == 0 else np.swapaxes(g, 0, 1)
    a, b = stored.shape[:2]
    r, tr = t[:3, :3], t[:3, 3]
    header = [str(a), str(b)]
    header.append(" ".join(f"{v:.6f}" for v in tr))
    header += [" ".join(f"{v:.9f}" for v in r[:, k]) for k in range(3)]
    header += [" ".join(f"{v:.9f}" for v in r[:, k]) + " 0" for k in range(3)]
    header.append(" ".join(f"{v:.6f}" for v in tr) + " 1")
    return header, stored.reshape(-1, 4)


def write_ptx(
    path: PathLike,
    scan: Any,
    *,
    t_registered_scanner: Optional[np.ndarray] = None,
    rows_bottom_up: bool = True,
    columns_right_to_left: bool = False,
    transposed: bool = False,
) -> Path:
    """Write one scan grid, or several, as a PTX file, atomically.

    Parameters
    ----------
    path : str or Path
    scan : ReferenceScan or ScanGrid (anything with ``xyz`` and ``intensity`` grids), or a list
        of them (a multi-scan file, each with its own ``t_registered_scanner``)
        Cells without a return are written ``0 0 0 0.5``.
    t_registered_scanner : ndarray (4, 4), optional
        The header's matrix of a single scan; default the scan's own (identity for a simulated
        grid).
    rows_bottom_up, columns_right_to_left, transposed : bool
        The order the points are stored in (default: each PTX column a sweep from the bottom
        up, the columns left to right seen from the scanner); ``transposed`` stores each image
        row as a PTX "column". Readers that orient from the points read any of them back.

    Returns
    -------
    Path
    """
    scans = list(scan) if isinstance(scan, (list, tuple)) else [scan]
    if not scans:
        raise InvalidInputError("`scan` is an empty list: nothing to write")
    order = GridOrder(0 if transposed else 1, bool(rows_bottom_up), bool(columns_right_to_left),
                      "override")  # fmt: skip
    with atomic_path(path) as tmp, open(tmp, "w", encoding="ascii") as fh:
        for one in scans:
            s = as_reference_scan(one, "scan")
            t = s.t_registered_scanner
            if t_registered_scanner is not None and len(scans) == 1:
                t = np.asarray(t_registered_scanner, dtype=np.float64)
            if t.shape != (4, 4):
                raise InvalidInputError(f"`t_registered_scanner` must be (4, 4), got {t.shape}")
            header, values = _ptx_text(s, t, order)
            fh.write("\n".join(header) + "\n")
            np.savetxt(fh, values, fmt=["%.5f", "%.5f", "%.5f", "%.4f"])
    return Path(path)


# --------------------------------------------------------------------------------------------
# E57


def _open_e57(p: Path):
    try:
        import pye57
    except ImportError as exc:
        raise MissingDependencyError(
            "reading E57 needs pye57: pip install 'rangefuse[e57]'"
        ) from exc
    if not p.is_file():
        raise FileFormatError(f"{p}: no such file")
    try:
        return pye57.E57(str(p))
    except Exception as exc:  # pye57 raises its own and libE57's exceptions
        raise FileFormatError(f"{p}: not a readable E57 file ({exc})") from exc


def _e57_pose(header: Any) -> np.ndarray:
    t = np.eye(4)
    try:
        t[:3, :3] = np.asarray(header.rotation_matrix)
        t[:3, 3] = np.asarray(header.translation)
    except Exception:  # noqa: BLE001 - a scan without a pose: identity
        pass
    return t


def _e57_infos(p: Path, e57: Any) -> list[ScanInfo]:
    out = []
    for i in range(e57.scan_count):
        try:
            h = e57.get_header(i)
            rows, cols = int(h.row_maximum) + 1, int(h.column_maximum) + 1
        except Exception:  # noqa: BLE001 - an unstructured scan: no grid size in its header
            h, rows, cols = None, 0, 0
        out.append(ScanInfo(i, rows, cols, _e57_pose(h) if h is not None else np.eye(4)))
    return out


def read_e57(
    path: PathLike,
    scan: Optional[int] = None,
    *,
    rows_bottom_up: Optional[bool] = None,
    columns_right_to_left: Optional[bool] = None,
) -> ReferenceScan:
    """Read one scan of an E57 file on its grid, through ``pye57`` (``pip install
    'rangefuse[e57]'``), oriented from its points as :func:`read_ptx` does.

    The scan must carry ``rowIndex`` and ``columnIndex`` (a structured scan); points are in the
    scan's own frame, ``t_registered_scanner`` is the scan's pose from the file.

    Parameters
    ----------
    path : str or Path
    scan : int, optional
        Which scan (0-based); required when the file holds several (the error lists them).
    rows_bottom_up, columns_right_to_left : bool, optional
        Overrides of the orientation (see :func:`read_ptx`); the file's rows are the sweep.

    Raises
    ------
    MissingDependencyError
        pye57 is not installed.
    FileFormatError
        Not a readable E57 file, no grid indices.
    InvalidInputError
        ``scan`` missing for a multi-scan file, or not in it.
    """
    p = Path(path)
    e57 = _open_e57(p)
    index = _choose_scan(p, scan, _e57_infos(p, e57))
    try:
        raw = e57.read_scan_raw(index)
        header = e57.get_header(index)
    except Exception as exc:  # pye57 raises its own and libE57's exceptions
        raise FileFormatError(f"{p}: scan {index} is not readable ({exc})") from exc
    if "rowIndex" not in raw or "columnIndex" not in raw:
        raise FileFormatError(f"{p}: scan {index} has no rowIndex/columnIndex (no grid)")
    if "cartesianX" not in raw:
        raise FileFormatError(f"{p}: scan {index} has no cartesian coordinates")
    r = np.asarray(raw["rowIndex"], dtype=np.int64)
    c = np.asarray(raw["columnIndex"], dtype=np.int64)
    if r.size == 0 or r.min() < 0 or c.min() < 0:
        raise FileFormatError(f"{p}: scan {index} has no points or negative grid indices")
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
    valid = np.any(xyz != 0, axis=2)
    override = None if rows_bottom_up is None or columns_right_to_left is None else 0
    order = detect_grid_order(
        xyz, valid, elevation_axis=override, rows_bottom_up=rows_bottom_up,
        columns_right_to_left=columns_right_to_left, default_elevation_axis=0,
    )  # fmt: skip
    img_xyz = np.ascontiguousarray(orient_grid(xyz, order))
    img_int = np.ascontiguousarray(orient_grid(inten, order))
    return ReferenceScan(img_xyz, img_int, _e57_pose(header), p, grid_order=order,
                         scan_index=index, scan_count=int(e57.scan_count))  # fmt: skip


def list_scans(path: PathLike) -> list[ScanInfo]:
    """The scans of a PTX or E57 file (the PTX's point lines counted, not parsed).

    Raises
    ------
    FileFormatError
        As :func:`read_ptx` / :func:`read_e57`.
    """
    from . import _core

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".ptx":
        if not p.is_file():
            raise FileFormatError(f"{p}: no such file")
        return _scan_infos(_core.ptx_headers(str(p)))
    if suffix == ".e57":
        return _e57_infos(p, _open_e57(p))
    raise FileFormatError(f"{p}: a reference scan must be .ptx or .e57, got {suffix!r}")


def read_reference(
    path: PathLike,
    *,
    scan: Optional[int] = None,
    rows_bottom_up: Optional[bool] = None,
    columns_right_to_left: Optional[bool] = None,
) -> ReferenceScan:
    """Read a reference scan by its suffix: ``.ptx`` (:func:`read_ptx`) or ``.e57``
    (:func:`read_e57`), with the same ``scan`` and orientation overrides."""
    p = Path(path)
    suffix = p.suffix.lower()
    kw = dict(rows_bottom_up=rows_bottom_up, columns_right_to_left=columns_right_to_left)
    if suffix == ".ptx":
        return read_ptx(p, scan=scan, **kw)
    if suffix == ".e57":
        return read_e57(p, scan, **kw)
    raise FileFormatError(f"{p}: a reference scan must be .ptx or .e57, got {suffix!r}")


Reference = Union[ReferenceScan, PathLike]
