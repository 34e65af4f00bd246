"""Readers of Kinect v2 (iai_kinect2), Azure Kinect, ROS camera_info and OpenNI calibrations."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from rangefuse.capture.calibration_formats import (
    read_azure_kinect_calibration,
    read_kinect2_calibration,
    read_openni_intrinsics,
    read_ros_camera_info,
)
from rangefuse.errors import FileFormatError

DATA = Path(__file__).resolve().parent / "data"


def test_kinect2_iai_directory() -> None:
    cal = read_kinect2_calibration(DATA / "kinect2_iai")
    ir, rgb = cal.depth, cal.rgb
    # the numbers of calib_ir.yaml / calib_color.yaml
    assert (ir.width, ir.height, rgb.width, rgb.height) == (512, 424, 1920, 1080)
    expected_ir = [366.9475727, 364.7911717, 242.9855168, 207.6985358]
    np.testing.assert_allclose([ir.fx, ir.fy, ir.cx, ir.cy], expected_ir, atol=1e-6)
    np.testing.assert_allclose([rgb.fx, rgb.cx], [1059.9465578, 954.8832668], atol=1e-6)
    assert len(ir.distortion) == 5 and ir.distortion[0] == pytest.approx(0.0965581104)
    # the IR -> colour transform: a rotation, |t| = 5.2 cm along -x (the colour camera's offset)
    t = cal.t_rgb_depth
    np.testing.assert_allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3), atol=1e-6)
    assert np.linalg.norm(t[:3, 3]) == pytest.approx(0.05206, abs=1e-4)
    assert t[0, 3] < 0
    assert cal.device == {"depth_shift_mm": pytest.approx(-13.354238655)}


def test_ros_camera_info_agrees_with_the_same_camera_in_iai_form() -> None:
    ros = read_ros_camera_info(DATA / "ros_camera_info.yaml")
    iai = read_kinect2_calibration(DATA / "kinect2_iai").depth
    assert (ros.width, ros.height) == (512, 424)
    np.testing.assert_allclose([ros.fx, ros.fy, ros.cx, ros.cy], [iai.fx, iai.fy, iai.cx, iai.cy])
    np.testing.assert_allclose(ros.distortion, iai.distortion)


def test_azure_kinect_modes() -> None:
    path = DATA / "azure_kinect" / "calibration.json"
    cal = read_azure_kinect_calibration(path)  # NFOV_UNBINNED, 720P: the shared recording's modes
    d, c = cal.depth, cal.rgb
    assert (d.width, d.height, c.width, c.height) == (640, 576, 1280, 720)
    # raw cx, cy, fx, fy of the depth camera: 0.51297, 0.51692, 0.49278, 0.49290 of 1024 px;
    # NFOV_UNBINNED crops (192, 180) px off the 1024 x 1024 sensor
    assert d.fx == pytest.approx(0.4927808940 * 1024, rel=1e-9)
    assert d.cx == pytest.approx(0.5129697919 * 1024 - 192 - 0.5, rel=1e-9)
    assert d.cy == pytest.approx(0.5169235468 * 1024 - 180 - 0.5, rel=1e-9)
    # WFOV sees the whole sensor: its principal point is near the image centre
    for mode in ("WFOV_2X2BINNED", "WFOV_UNBINNED"):
        m = read_azure_kinect_calibration(path, depth_mode=mode).depth
        assert abs(m.cx - m.width / 2) < 0.05 * m.width
        assert abs(m.cy - m.height / 2) < 0.05 * m.height
    # 2x2 binning halves the focal length and maps pixel centres by (u + 0.5) / 2 - 0.5
    b = read_azure_kinect_calibration(path, depth_mode="NFOV_2X2BINNED").depth
    assert (b.width, b.height) == (320, 288)
    assert b.fx == pytest.approx(d.fx / 2, rel=1e-12)
    assert b.cx == pytest.approx((d.cx + 0.5) / 2 - 0.5, rel=1e-12)
    assert b.cy == pytest.approx((d.cy + 0.5) / 2 - 0.5, rel=1e-12)
    # 720P is the 1280 x 960 binning of the 4:3 sensor with 120 rows cropped top and bottom
    assert c.fy == pytest.approx(0.6374239326 * 960, rel=1e-9)
    assert c.cy == pytest.approx(0.5066176057 * 960 - 120 - 0.5, rel=1e-9)
    assert len(d.distortion) == 8  # OpenCV's rational model: k1 k2 p1 p2 k3 k4 k5 k6
    assert d.distortion[2] == pytest.approx(2.0557534e-5) and d.distortion[3] == pytest.approx(
        -7.2104158e-5
    )
    assert np.linalg.norm(cal.t_rgb_depth[:3, 3]) == pytest.approx(0.0323, abs=1e-3)
    with pytest.raises(ValueError, match="depth_mode"):
        read_azure_kinect_calibration(path, depth_mode="NFOV")


def test_openni_xml_with_two_roots() -> None:
    cams = read_openni_intrinsics(DATA / "openni" / "intrinsics.xml", width=640, height=480)
    for cam in (cams.rgb, cams.depth):
        assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (
            525,
            525,
            320,
            240,
            640,
            480,
        )
    assert cams.depth_scale_m == 0.001


def test_malformed_files_name_the_file(tmp_path: Path) -> None:
    # iai: a directory whose calib_ir.yaml lacks the camera matrix
    bad = tmp_path / "iai"
    shutil.copytree(DATA / "kinect2_iai", bad)
    (bad / "calib_ir.yaml").write_text("%YAML:1.0\ndistortionCoefficients: [0, 0, 0, 0, 0]\n")
    with pytest.raises(FileFormatError, match=r"calib_ir\.yaml: no `cameraMatrix`"):
        read_kinect2_calibration(bad)
    (bad / "calib_pose.yaml").unlink()
    (bad / "calib_ir.yaml").write_bytes((DATA / "kinect2_iai" / "calib_ir.yaml").read_bytes())
    with pytest.raises(FileFormatError, match=r"calib_pose\.yaml: no such file"):
        read_kinect2_calibration(bad)
    # Azure: valid JSON without a colour camera; and not JSON
    az = tmp_path / "azure.json"
    az.write_text('{"CalibrationInformation": {"Cameras": []}}')
    with pytest.raises(FileFormatError, match=r"azure\.json: no camera with Location"):
        read_azure_kinect_calibration(az)
    az.write_text("{ not json")
    with pytest.raises(FileFormatError, match=r"azure\.json: not valid JSON"):
        read_azure_kinect_calibration(az)
    # ROS: a truncated camera matrix; a fisheye model
    ros = tmp_path / "camera_info.yaml"
    text = (DATA / "ros_camera_info.yaml").read_text()
    ros.write_text(text.replace("0, 0, 1]\ndistortion_model", "0]\ndistortion_model"))
    with pytest.raises(FileFormatError, match=r"camera_info\.yaml: `camera_matrix` has 7 values"):
        read_ros_camera_info(ros)
    ros.write_text(text.replace("plumb_bob", "equidistant"))
    with pytest.raises(FileFormatError, match=r"camera_info\.yaml: unsupported distortion_model"):
        read_ros_camera_info(ros)
    ros.write_text("image_width: [unclosed\n")
    with pytest.raises(FileFormatError, match=r"camera_info\.yaml: not an OpenCV YAML"):
        read_ros_camera_info(ros)
    # OpenNI: not XML; a value that is not a number
    xml = tmp_path / "intrinsics.xml"
    xml.write_text("<rgb><focal_length_x>525</rgb>")
    with pytest.raises(FileFormatError, match=r"intrinsics\.xml: not an OpenNI intrinsics XML"):
        read_openni_intrinsics(xml, width=640, height=480)
    text = (DATA / "openni" / "intrinsics.xml").read_text()
    xml.write_text(text.replace("<principal_point_y>240", "<principal_point_y>abc", 1))
    with pytest.raises(FileFormatError, match=r"<rgb><principal_point_y> is not a number"):
        read_openni_intrinsics(xml, width=640, height=480)


def test_rgbdemo_reader_names_a_file_opencv_cannot_parse() -> None:
    from rangefuse.capture import KinectCalibration

    path = DATA / "openni" / "intrinsics.xml"  # two XML roots: OpenCV's parser fails on it
    with pytest.raises(FileFormatError, match=r"intrinsics\.xml: not an OpenCV YAML/XML file"):
        KinectCalibration.from_rgbdemo_yaml(path)
