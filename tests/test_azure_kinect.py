"""Azure Kinect recordings replayed through PyAV, and open_recording's choice of Sensor."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SHARED_DATA, needs_shared_data
from rangefuse.capture import (
    AzureKinectReplay,
    FakenectReplay,
    ReplaySensor,
    TumReplay,
    open_recording,
    read_azure_kinect_calibration,
)
from rangefuse.errors import FileFormatError

AZURE = SHARED_DATA / "azure-kinect-recording-pyk4a"


@needs_shared_data("azure-kinect-recording-pyk4a")
def test_azure_kinect_mkv_frames_and_intrinsics():
    pytest.importorskip("av")
    sensor = open_recording(AZURE / "recording.mkv")
    assert isinstance(sensor, AzureKinectReplay) and sensor.kind == "tof"
    with sensor:
        frames = list(sensor)
    # The recording holds one capture (ffprobe: one packet per video track). Its depth as the
    # data set's notes measured it with ffmpeg: 76 % valid, median 1491 mm, maximum 3690 mm.
    assert len(frames) == 1
    f = frames[0]
    assert f.depth_mm.shape == (576, 640) and f.depth_mm.dtype == np.uint16
    valid = f.depth_mm > 0
    assert abs(valid.mean() - 0.76) < 0.01
    assert np.median(f.depth_mm[valid]) == 1491 and f.depth_mm.max() == 3690
    assert f.ir.shape == (576, 640) and f.rgb.shape == (720, 1280, 3)
    assert f.timestamp_ns == 463_945_000  # the packets' time, microseconds in the file
    # The embedded calibration (NFOV_UNBINNED, 720P) equals the factory calibration file's.
    ref = read_azure_kinect_calibration(AZURE / "calibration.json")
    assert f.intrinsics == ref.depth
    assert sensor.info()["serial"] == "001514394512"


def test_open_recording_picks_the_sensor_of_each_kind(tmp_path):
    for marker, cls in (("index.jsonl", ReplaySensor), ("INDEX.txt", FakenectReplay),
                        ("depth.txt", TumReplay)):  # fmt: skip
        folder = tmp_path / cls.__name__
        folder.mkdir()
        (folder / marker).write_text("")
        assert type(open_recording(folder)) is cls
    with pytest.raises(FileFormatError, match="not a recording"):
        open_recording(tmp_path)
    with pytest.raises(FileFormatError, match="no such recording"):
        open_recording(tmp_path / "absent.mkv")


def test_a_file_that_is_not_an_azure_recording(tmp_path):
    pytest.importorskip("av")
    bad = tmp_path / "x.mkv"
    bad.write_bytes(b"not matroska at all")
    with pytest.raises(FileFormatError, match="x.mkv"):
        AzureKinectReplay(bad)
