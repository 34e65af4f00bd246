"""Sensor capture: every sensor (live, simulated, replayed) behind one :class:`Sensor` protocol.

Device drivers live in one module each and import their device libraries lazily, so that
``import rangefuse`` works on a machine without them. The simulated sensors are
:class:`rangefuse.simulate.SimulatedKinect` and :class:`rangefuse.simulate.SimulatedLaserScanner`.
"""

from __future__ import annotations

from .base import EndOfStream, Frame, Sensor, SensorBase, SensorError, SensorKind
from .calibration import (
    CameraCalibration,
    KinectCalibration,
    StereoCalibration,
    calibrate_camera,
    find_chessboard,
    load_calibration,
    save_calibration,
    stereo_calibrate,
)
from .calibration_formats import (
    OpenNIIntrinsics,
    read_azure_kinect_calibration,
    read_kinect2_calibration,
    read_openni_intrinsics,
    read_ros_camera_info,
)
from .kinect import (
    UDEV_RULE,
    DeviceCalibration,
    KinectAudioMotor,
    KinectCapture,
    KinectMotor,
    KinectV1Device,
    MotorState,
    depth_mm_table,
    find_kinects,
)
from .laser import (
    FrameRejected,
    LaserLineCapture,
    LaserPlane,
    LaserPlaneCalibration,
    LaserScanResult,
    RangeGrid,
    StageMotion,
    StripeDetection,
    StripeProfile,
    StripeSettings,
    calibrate_laser_plane,
    detect_stripe,
    fit_plane,
    read_range_grid,
    stripe_centres,
    triangulate,
)
from .recording import (
    FakenectReplay,
    RecordedFrame,
    Recording,
    RecordingWriter,
    ReplaySensor,
    TumReplay,
    read_fakenect_depth,
    read_pnm,
    record,
)
from .azure_kinect import AzureKinectReplay
from .replay import open_recording
from .simdevice import SimulatedKinectBackend, ZeroPlane

__all__ = [
    "EndOfStream", "Frame", "Sensor", "SensorBase", "SensorError", "SensorKind",
    # calibration
    "CameraCalibration", "KinectCalibration", "StereoCalibration", "calibrate_camera",
    "find_chessboard", "load_calibration", "save_calibration", "stereo_calibrate",
    # other tools' calibration files
    "OpenNIIntrinsics", "read_azure_kinect_calibration", "read_kinect2_calibration",
    "read_openni_intrinsics", "read_ros_camera_info",
    # Kinect v1 driver
    "UDEV_RULE", "DeviceCalibration", "KinectAudioMotor", "KinectCapture", "KinectMotor",
    "KinectV1Device",
    "MotorState", "depth_mm_table", "find_kinects", "SimulatedKinectBackend", "ZeroPlane",
    # laser line scanner
    "LaserLineCapture", "LaserPlane", "LaserPlaneCalibration", "LaserScanResult",
    "StageMotion", "StripeProfile", "calibrate_laser_plane", "fit_plane", "stripe_centres",
    "triangulate", "RangeGrid", "read_range_grid", "FrameRejected", "StripeDetection",
    "StripeSettings", "detect_stripe",
    # recordings
    "FakenectReplay", "RecordedFrame", "Recording", "RecordingWriter", "ReplaySensor",
    "TumReplay", "read_fakenect_depth", "read_pnm", "record", "AzureKinectReplay",
    "open_recording",
]  # fmt: skip
