"""The one interface every sensor offers: live devices, simulated ones and replayed recordings.

A sensor is opened, read frame by frame, and closed; it describes itself with :meth:`info`.
It is a context manager, so ``with sensor: frame = sensor.read()`` opens and closes it.

What a frame is depends on the kind of sensor (an RGB-D frame, a laser profile, a
time-of-flight frame, a scanner grid); every frame carries ``index`` (0, 1, ... in the order
read) and ``timestamp_ns`` (the device's clock, or the frame number at the nominal rate for
simulated sensors).

:class:`SensorBase` gives the context manager and the open/closed bookkeeping; drivers
subclass it and fill :meth:`SensorBase._open`, :meth:`SensorBase._read`,
:meth:`SensorBase._close`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Iterator, Literal, Protocol, runtime_checkable

from ..errors import EndOfStream, SensorError

if TYPE_CHECKING:  # typing_extensions is not a runtime dependency
    from typing_extensions import Self

__all__ = ["EndOfStream", "Frame", "Sensor", "SensorBase", "SensorError", "SensorKind"]

#: The kinds of sensor rangefuse handles.
SensorKind = Literal["rgbd", "laser_line", "tof", "tls"]


@runtime_checkable
class Frame(Protocol):
    """What every frame has."""

    index: int
    timestamp_ns: int


@runtime_checkable
class Sensor(Protocol):
    """A source of frames.

    Attributes
    ----------
    name : str
        A short identifier, e.g. ``"kinect-v1"`` or ``"simulated-kinect-v1"``.
    kind : {"rgbd", "laser_line", "tof", "tls"}
    """

    name: str
    kind: SensorKind

    def open(self) -> None:
        """Connect and start streaming; raise :class:`SensorError` if the device is absent."""

    def close(self) -> None:
        """Stop and release the device; closing a closed sensor does nothing."""

    def read(self) -> Any:
        """The next frame; :class:`SensorError` if closed, :class:`EndOfStream` at the end."""

    def info(self) -> dict[str, Any]:
        """Plain data: ``model``, ``serial``, ``calibration`` and any device parameters."""

    def __enter__(self) -> Self: ...

    def __exit__(self, *exc: object) -> None: ...


class SensorBase:
    """Open/closed bookkeeping and the context manager, for drivers to subclass."""

    name: str = "sensor"
    kind: SensorKind = "rgbd"

    def __init__(self) -> None:
        self._is_open = False

    @property
    def is_open(self) -> bool:
        """Whether :meth:`open` has been called and :meth:`close` not yet."""
        return self._is_open

    def open(self) -> None:
        """Open the sensor (again: nothing happens)."""
        if not self._is_open:
            self._open()
            self._is_open = True

    def close(self) -> None:
        """Close the sensor (a closed one: nothing happens)."""
        if self._is_open:
            self._is_open = False
            self._close()

    def read(self) -> Any:
        """The next frame."""
        if not self._is_open:
            raise SensorError(f"sensor `{self.name}` is not open: call open() or use `with`")
        return self._read()

    def info(self) -> dict[str, Any]:
        """Plain data describing the sensor."""
        return {"model": self.name, "serial": None, "calibration": None}

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[Any]:
        """The frames of an open sensor, one :meth:`read` each, until :class:`EndOfStream`
        (a live device never ends: break out of the loop)."""
        while True:
            try:
                frame = self.read()
            except EndOfStream:
                return
            yield frame

    # Hooks for subclasses.
    def _open(self) -> None:
        pass

    def _close(self) -> None:
        pass

    def _read(self) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError
