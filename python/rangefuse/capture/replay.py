"""One entry to every recording: :func:`open_recording` gives the :class:`Sensor` that replays
a recording of any kind rangefuse reads.

========================================  ===========================================
recording                                 Sensor
========================================  ===========================================
a rangefuse folder (``index.jsonl``)      :class:`~rangefuse.capture.ReplaySensor`
                                          (RGB-D frames or laser profiles)
a libfreenect fakenect folder             :class:`~rangefuse.capture.FakenectReplay`
(``INDEX.txt``)
a TUM RGB-D sequence (``depth.txt``)      :class:`~rangefuse.capture.TumReplay`
an Azure Kinect ``.mkv`` (k4arecorder)    :class:`~rangefuse.capture.AzureKinectReplay`
========================================  ===========================================
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import FileFormatError
from ..io import PathLike

__all__ = ["open_recording"]


def open_recording(path: PathLike, **options: Any) -> Any:
    """The Sensor that replays the recording at ``path`` (not yet opened: use ``with``).

    Parameters
    ----------
    path : str or PathLike
        A recording folder or an Azure Kinect ``.mkv``.
    **options
        Passed to the replay class (``on_missing``, ``loop``; ``intrinsics`` for TUM).

    Returns
    -------
    Sensor
        A :class:`~rangefuse.capture.SensorBase` subclass for the recording's kind.

    Raises
    ------
    FileFormatError
        ``path`` is none of the kinds above (naming what it looked for).
    """
    from .recording import INDEX, FakenectReplay, ReplaySensor, TumReplay

    p = Path(path)
    if p.is_file() and p.suffix.lower() == ".mkv":
        from .azure_kinect import AzureKinectReplay

        if options:
            from ..errors import InvalidInputError

            raise InvalidInputError(
                f"{p}: an Azure Kinect recording takes no options, got {', '.join(options)}"
            )
        return AzureKinectReplay(p)
    if p.is_dir():
        for marker, cls in ((INDEX, ReplaySensor), ("INDEX.txt", FakenectReplay),
                            ("depth.txt", TumReplay)):  # fmt: skip
            if (p / marker).exists():
                return cls(p, **options)
    if not p.exists():
        raise FileFormatError(f"{p}: no such recording (file or folder)")
    raise FileFormatError(
        f"{p}: not a recording rangefuse replays (a folder with {INDEX}, INDEX.txt (fakenect) "
        "or depth.txt (TUM RGB-D), or an Azure Kinect .mkv)"
    )
