"""The survey's pairs: PAIRS.csv read and checked, one :class:`PairSpec` per row.

A pairs file is CSV with a header row. Columns (by name, any order):

``kinect`` (required)
    The Kinect cloud of the pair (PLY, PCD, XYZ, CSV, NPZ, LAS/LAZ).
``laser`` (required)
    The laser scanner's cloud of the pair.
``name`` (optional)
    A name for the reports (default ``pair-<row>``); names must be unique.
``pose`` (optional)
    ``t_site_kinect``: 16 numbers (a 4x4 rigid transform, row-major, metres, separated by
    spaces) mapping the pair's Kinect frame into the site frame, whose z axis points up. Either
    every row has one or none does: without poses, the pairs are chained by registration.
``units`` (optional)
    The units of both clouds of the row (m, cm, mm, um, ft; default m).

Relative paths are read from the pairs file's folder.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional

import numpy as np

from ..errors import FileFormatError, InvalidInputError
from ..io import PathLike, unit_scale

#: The columns a pairs file may have.
COLUMNS = ("name", "kinect", "laser", "pose", "units")


@dataclass(frozen=True)
class PairSpec:
    """One row of the pairs file.

    Attributes
    ----------
    index : int
        The row's position (0-based, header excluded): the pair's id in every output.
    name : str
    kinect, laser : Path
        The two inputs (absolute).
    pose : (4, 4) float64 or None
        ``t_site_kinect`` in metres, or None (chained by registration).
    units : str
        Units of both inputs.
    """

    index: int
    name: str
    kinect: Path
    laser: Path
    pose: Optional[np.ndarray]
    units: str = "m"


def _pose(text: str, where: str) -> np.ndarray:
    """A row's ``pose`` cell as a checked rigid 4x4 transform."""
    try:
        values = np.array([float(v) for v in text.replace(",", " ").split()], dtype=np.float64)
    except ValueError as exc:
        raise FileFormatError(f"{where}: `pose` is not 16 numbers ({exc})") from None
    if values.size != 16 or not np.isfinite(values).all():
        raise FileFormatError(f"{where}: `pose` must be 16 finite numbers, got {values.size}")
    t = values.reshape(4, 4)
    r = t[:3, :3]
    if np.abs(t[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise FileFormatError(f"{where}: `pose`'s last row must be 0 0 0 1")
    if np.abs(r.T @ r - np.eye(3)).max() > 1e-6 or np.linalg.det(r) < 0:
        raise FileFormatError(
            f"{where}: `pose` is not a rigid transform (rotation not orthonormal)"
        )
    return t


def _row(index: int, row: dict, base: Path, where: str) -> PairSpec:
    """One checked row."""
    paths = {}
    for key in ("kinect", "laser"):
        cell = (row.get(key) or "").strip()
        if not cell:
            raise FileFormatError(f"{where}: the `{key}` cell is empty")
        p = Path(cell)
        p = p if p.is_absolute() else base / p
        if not p.is_file():
            raise InvalidInputError(f"{where}: `{key}` {p}: no such file")
        paths[key] = p
    units = (row.get("units") or "").strip() or "m"
    try:
        unit_scale(units, "units")
    except InvalidInputError as exc:
        raise FileFormatError(f"{where}: {exc}") from None
    pose_text = (row.get("pose") or "").strip()
    pose = _pose(pose_text, where) if pose_text else None
    name = (row.get("name") or "").strip() or f"pair-{index}"
    return PairSpec(index, name, paths["kinect"], paths["laser"], pose, units)


def read_pairs(path: PathLike) -> List[PairSpec]:
    """Read and check a pairs file (see the module docstring for its columns).

    Parameters
    ----------
    path : str or PathLike
        The CSV file.

    Returns
    -------
    list of PairSpec
        In the file's order.

    Raises
    ------
    InvalidInputError
        The file or one of the inputs it names does not exist.
    FileFormatError
        No header, a missing required column, an unknown column, an empty cell, a pose that is
        not a rigid 4x4 transform, poses on some rows only, duplicate names, no rows.
    """
    p = Path(path)
    if not p.is_file():
        raise InvalidInputError(f"`--pairs` {p}: no such file")
    with open(p, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        header = [h.strip() for h in (reader.fieldnames or [])]
        missing = [c for c in ("kinect", "laser") if c not in header]
        if missing:
            raise FileFormatError(
                f"{p}: the header must name the columns kinect and laser (missing: "
                f"{', '.join(missing)}; header: {','.join(header) or 'none'})"
            )
        unknown = [h for h in header if h not in COLUMNS]
        if unknown:
            raise FileFormatError(
                f"{p}: unknown column(s) {', '.join(unknown)} (known: {', '.join(COLUMNS)})"
            )
        reader.fieldnames = header
        specs = [_row(i, row, p.parent, f"{p}:{reader.line_num}") for i, row in enumerate(reader)]
    if not specs:
        raise FileFormatError(f"{p}: no pairs (a header and at least one row are needed)")
    posed = [s.pose is not None for s in specs]
    if any(posed) and not all(posed):
        rows = [str(s.index + 2) for s, has in zip(specs, posed) if not has]
        raise FileFormatError(
            f"{p}: `pose` is given on some rows only (missing on line(s) {', '.join(rows[:10])}): "
            "give every pair's pose, or none (the pairs are then chained by registration)"
        )
    names = [s.name for s in specs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise FileFormatError(f"{p}: duplicate pair name(s) {', '.join(dup[:10])}")
    return specs


def format_pose(t: np.ndarray) -> str:
    """A 4x4 transform as a pairs file's ``pose`` cell (16 numbers, row-major)."""
    return " ".join(f"{v:.17g}" for v in np.asarray(t, dtype=np.float64).ravel())


__all__ = ["COLUMNS", "PairSpec", "format_pose", "read_pairs"]
