"""A pair's two clouds read with bounded memory: LAS/LAZ streamed in chunks through laspy.

``laspy.read`` holds the whole record array and its scaled copies at once (about 3x the final
coordinates for point format 6); reading chunk by chunk into one preallocated ``(N, 3)`` float64
array holds the coordinates plus one chunk. Other formats go through
:func:`rangefuse.io.read_points`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from ..errors import FileFormatError, MissingDependencyError
from ..io import read_points

#: Points per LAS/LAZ chunk (about 30 MB of records at most; a LAZ chunk table's usual size).
CHUNK_POINTS = 1_000_000


def read_las_chunked(path: Path, chunk_points: int = CHUNK_POINTS) -> np.ndarray:
    """The coordinates of a LAS/LAZ file, ``(N, 3)`` float64 in the file's units, read in chunks.

    Raises
    ------
    FileFormatError
        Not a readable LAS/LAZ file, or fewer points than its header says.
    MissingDependencyError
        laspy (or lazrs, for LAZ) is not installed: the ``las`` extra.
    """
    try:
        import laspy
    except ImportError:
        raise MissingDependencyError(
            f"{path}: LAS/LAZ needs laspy: pip install 'rangefuse[las]'"
        ) from None
    try:
        with laspy.open(str(path)) as reader:
            n = int(reader.header.point_count)
            out = np.empty((n, 3), dtype=np.float64)
            at = 0
            for chunk in reader.chunk_iterator(chunk_points):
                k = len(chunk)
                if at + k > n:
                    raise FileFormatError(f"{path}: more points than the header's {n}")
                out[at : at + k, 0] = chunk.x
                out[at : at + k, 1] = chunk.y
                out[at : at + k, 2] = chunk.z
                at += k
    except (FileFormatError, MissingDependencyError):
        raise
    except Exception as exc:  # laspy's errors, a truncated LAZ chunk
        msg = str(exc)
        if "lazrs" in msg.lower() or "laszip" in msg.lower() or "backend" in msg.lower():
            raise MissingDependencyError(
                f"{path}: LAZ decompression needs lazrs: pip install 'rangefuse[las]' ({msg})"
            ) from exc
        raise FileFormatError(f"{path}: not a readable LAS/LAZ file ({msg})") from exc
    if at != n:
        raise FileFormatError(f"{path}: {at} points, the header says {n} (truncated?)")
    return out


def read_cloud(path: Path, chunk_points: Optional[int] = None) -> np.ndarray:
    """A pair input's points, ``(N, 3)`` float64 in the file's units (LAS/LAZ in chunks)."""
    p = Path(path)
    if p.suffix.lower() in (".las", ".laz"):
        return read_las_chunked(p, chunk_points or CHUNK_POINTS)
    return np.asarray(read_points(p).points, dtype=np.float64)


__all__ = ["CHUNK_POINTS", "read_cloud", "read_las_chunked"]
