"""LAS / LAZ through laspy: points with units, CRS and RGB in, and out.

Read: the coordinates (scaled, in the file's units), ``intensity``, ``classification``,
``return_number``, ``gps_time``, colours as ``rgb`` ``(N, 3)`` uint8, the CRS and its linear
unit. The unit comes from the GeoTIFF keys (``ProjLinearUnitsGeoKey`` 3076, EPSG unit codes
9001 metre, 9002 foot, 9003 US survey foot) or else from the WKT's last ``UNIT``; a file whose
vertical unit (``VerticalUnitsGeoKey`` 4099) differs from its horizontal one has no single unit
and reads as ``units=None`` with both in the metadata.

Written: LAS 1.4 (LAZ by the suffix, through lazrs), point format 6 or, with colours, 7; the
CRS as a WKT record (the metadata's ``crs_wkt``, or a local system naming the unit when only
``units`` is known), so that a cloud in feet reads back in feet.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Dict, Optional, Tuple

import numpy as np

from .errors import FileFormatError, InvalidInputError, MissingDependencyError

__all__ = ["read_las", "write_las"]

#: EPSG unit-of-measure codes of the GeoTIFF keys -> rangefuse unit names.
EPSG_UNITS = {9001: "m", 9002: "ft", 9003: "us_ft"}
_UNIT_WKT = {
    "m": ("metre", 1.0),
    "ft": ("foot", 0.3048),
    "us_ft": ("US survey foot", 1200 / 3937),
    "cm": ("centimetre", 0.01),
    "mm": ("millimetre", 0.001),
    "um": ("micrometre", 1e-6),
}
#: WKT UNIT factors (metres per unit) -> rangefuse unit names: every unit the writer names, so
#: that a cloud written in millimetres reads back in millimetres.
_WKT_FACTORS = {factor: name for name, (_, factor) in _UNIT_WKT.items()}
_FIELDS = ("intensity", "classification", "return_number", "gps_time")


def _laspy(path: Path) -> Any:
    try:
        import laspy
    except ImportError:
        raise MissingDependencyError(
            f"{path}: LAS/LAZ needs laspy: pip install 'rangefuse[las]'"
        ) from None
    return laspy


def _wkt_unit(wkt: str) -> Optional[str]:
    """The linear unit of a WKT1 coordinate system: its last ``UNIT["name", factor]`` (a
    PROJCS's own unit follows its GEOGCS's angular one)."""
    units = re.findall(r'UNIT\s*\[\s*"[^"]*"\s*,\s*([0-9.eE+-]+)', wkt)
    if not units:
        return None
    factor = float(units[-1])
    for f, name in _WKT_FACTORS.items():
        if abs(factor - f) <= 1e-9 * f:
            return name
    return None


def _crs(header: Any) -> Tuple[Optional[str], Dict[str, Any]]:
    """(units, metadata) of a LAS header's CRS records."""
    meta: Dict[str, Any] = {}
    keys: Dict[int, int] = {}
    for vlr in header.vlrs:
        kind = type(vlr).__name__
        if kind == "GeoKeyDirectoryVlr":
            keys = {int(k.id): int(k.value_offset) for k in vlr.geo_keys}
        elif kind == "WktCoordinateSystemVlr":
            meta["crs_wkt"] = str(vlr.string).rstrip("\x00")
    if keys.get(3072, 32767) != 32767:
        meta["epsg"] = keys[3072]  # ProjectedCSTypeGeoKey
    horizontal = EPSG_UNITS.get(keys[3076]) if 3076 in keys else None
    if horizontal is None and "crs_wkt" in meta:
        horizontal = _wkt_unit(meta["crs_wkt"])
    vertical = EPSG_UNITS.get(keys[4099]) if 4099 in keys else None
    if horizontal is not None:
        meta["horizontal_units"] = horizontal
    if vertical is not None:
        meta["vertical_units"] = vertical
    if vertical is not None and horizontal is not None and vertical != horizontal:
        return None, meta  # no single unit: the caller must say
    return horizontal or vertical, meta


def read_las(path: Path) -> Tuple[np.ndarray, Dict[str, np.ndarray], Optional[str], Dict[str, Any]]:
    """Read a LAS/LAZ file: ``(xyz (N, 3) float64, fields, units, metadata)``.

    Raises
    ------
    FileFormatError
        Not a readable LAS/LAZ file.
    MissingDependencyError
        laspy, or for LAZ lazrs, is not installed (the ``las`` extra).
    """
    laspy = _laspy(path)
    try:
        las = laspy.read(str(path))
    except Exception as exc:  # laspy.errors.LaspyException and friends
        msg = str(exc)
        if "lazrs" in msg.lower() or "laszip" in msg.lower() or "backend" in msg.lower():
            raise MissingDependencyError(
                f"{path}: LAZ decompression needs lazrs: pip install 'rangefuse[las]' ({msg})"
            ) from exc
        raise FileFormatError(f"{path}: not a readable LAS/LAZ file ({msg})") from exc
    xyz = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)])
    dims = set(las.point_format.dimension_names)
    fields = {name: np.asarray(las[name]) for name in _FIELDS if name in dims}
    if {"red", "green", "blue"} <= dims:
        rgb = np.column_stack([np.asarray(las[c]) for c in ("red", "green", "blue")])
        # LAS colours are 16-bit; writers of 8-bit colours store 0-255 unscaled
        fields["rgb"] = (rgb if rgb.max(initial=0) <= 255 else np.round(rgb / 257.0)).astype(
            np.uint8
        )
    units, meta = _crs(las.header)
    return xyz, fields, units, meta


def write_las(
    path: Path,
    points: np.ndarray,
    fields: Dict[str, np.ndarray],
    *,
    units: Optional[str] = None,
    crs_wkt: Optional[str] = None,
    laz: bool = False,
) -> None:
    """Write LAS 1.4 (``laz``: compressed) to ``path`` (not atomically: the caller's temporary
    path).

    Coordinates are stored as integers of 0.1 mm in data units (coarser only when the extent
    needs more than 2e9 steps), offset by the minimum. ``intensity`` (0-65535),
    ``classification`` (0-255), ``return_number`` (1-15), ``gps_time`` and ``rgb`` ((N, 3)
    integers 0-255, stored as 16-bit ``value * 257``) are kept; other fields are refused.

    Raises
    ------
    InvalidInputError
        A field LAS cannot hold, or values out of its range.
    MissingDependencyError
        laspy (or lazrs for LAZ) is not installed.
    """
    laspy = _laspy(path)
    extra = sorted(set(fields) - set(_FIELDS) - {"rgb"})
    if extra:
        raise InvalidInputError(
            f"LAS holds only {', '.join(_FIELDS)} and rgb, not the fields {', '.join(extra)}"
        )
    header = laspy.LasHeader(point_format=7 if "rgb" in fields else 6, version="1.4")
    lo = points.min(axis=0) if len(points) else np.zeros(3)
    extent = float(np.ptp(points, axis=0).max()) if len(points) else 0.0
    header.offsets = lo
    header.scales = np.full(3, max(1e-4, extent / 2e9))
    if units is not None and crs_wkt is None:
        name, factor = _UNIT_WKT[units]
        crs_wkt = f'LOCAL_CS["rangefuse",UNIT["{name}",{factor!r}]]'
    if crs_wkt is not None:
        header.global_encoding.wkt = True
        header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(crs_wkt))
    las = laspy.LasData(header)
    las.x, las.y, las.z = points[:, 0], points[:, 1], points[:, 2]
    limits = {"intensity": (0, 65535), "classification": (0, 255), "return_number": (1, 15)}
    for name in _FIELDS:
        if name in fields:
            v = np.asarray(fields[name])
            if (
                name in limits
                and v.size
                and (v.min() < limits[name][0] or v.max() > limits[name][1])
            ):
                raise InvalidInputError(f"field `{name}` must lie in {limits[name]} for LAS")
            las[name] = v
    if "rgb" in fields:
        from .pointfields import to_file_fields

        cols = to_file_fields({"rgb": fields["rgb"]}, len(points), "ply")  # validates 0-255
        for c in ("red", "green", "blue"):
            las[c] = cols[c].astype(np.uint16) * 257
    try:
        las.write(str(path), do_compress=laz)
    except Exception as exc:  # laspy's LazBackend errors when lazrs is missing
        if laz and "backend" in str(exc).lower():
            raise MissingDependencyError(
                f"{path}: LAZ compression needs lazrs: pip install 'rangefuse[las]'"
            ) from exc
        raise
