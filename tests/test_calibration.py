"""CameraCalibration: validation, OpenCV FileStorage and ROS camera_info files."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.vision.calibration import (
    CalibrationError,
    CameraCalibration,
    load_calibration,
    load_opencv,
    load_ros_camera_info,
    save_opencv_yaml,
)

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "cameras"
K500 = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])

# What OpenCV's samples/cpp/calibration.cpp writes (OpenCV 4 header, extra keys).
OPENCV_SAMPLE = """%YAML:1.0
---
calibration_time: "Mon 01 Jan 2024 10:00:00 CET"
nframes: 25
image_width: 1280
image_height: 720
board_width: 9
board_height: 6
square_size: 2.5e-02
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 9.1556e+02, 0., 6.4012e+02, 0., 9.1423e+02, 3.6155e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 1.03e-01, -2.21e-01, 1.2e-03, -4.0e-04, 9.7e-02 ]
avg_reprojection_error: 2.81e-01
"""

ROS_TEMPLATE = """image_width: 640
image_height: 480
camera_name: test
camera_matrix:
  rows: 3
  cols: 3
  data: [500, 0, 320, 0, 500, 240, 0, 0, 1]
distortion_model: {model}
distortion_coefficients:
  rows: 1
  cols: {n}
  data: {dist}
"""


def test_shipped_configs_load_with_the_documented_values() -> None:
    ideal = load_calibration(CONFIGS / "sim_640x480.yaml")
    assert (ideal.width_px, ideal.height_px) == (640, 480)
    assert np.array_equal(ideal.K, K500)
    assert not ideal.has_distortion and ideal.max_valid_radius == np.inf
    lens = load_calibration(CONFIGS / "sim_640x480_distorted_ros.yaml")
    assert np.array_equal(lens.K, K500)
    assert np.allclose(lens.dist, [-0.28, 0.07, 1e-4, -1e-4, 0.0], rtol=0, atol=1e-15)
    assert lens.has_distortion
    # the explicit loaders agree with the auto-detecting one
    assert load_opencv(CONFIGS / "sim_640x480.yaml") == ideal
    assert load_ros_camera_info(CONFIGS / "sim_640x480_distorted_ros.yaml") == lens


def test_opencv_calibration_sample_file(tmp_path: Path) -> None:
    p = tmp_path / "out_camera_data.yml"
    p.write_text(OPENCV_SAMPLE)
    c = load_calibration(p)
    assert (c.width_px, c.height_px) == (1280, 720)
    assert c.fx == pytest.approx(915.56) and c.cy == pytest.approx(361.55)
    assert c.dist.tolist() == pytest.approx([0.103, -0.221, 0.0012, -0.0004, 0.097])


@pytest.mark.parametrize("suffix", [".yaml", ".xml"])
def test_save_load_round_trip(tmp_path: Path, suffix: str) -> None:
    c = CameraCalibration(800, 600, [[610.5, 0.0, 401.25], [0.0, 612.0, 299.5], [0, 0, 1]],
                          [-0.1, 0.02, 0.001, -0.002, 0.003, 0.0, 0.0, 0.0])
    p = tmp_path / f"cam{suffix}"
    if suffix == ".yaml":
        save_opencv_yaml(c, p)
    else:  # an XML written by cv2.FileStorage directly
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", 800)
        fs.write("image_height", 600)
        fs.write("camera_matrix", np.array(c.K))
        fs.write("distortion_coefficients", np.array(c.dist).reshape(1, -1))
        fs.release()
    back = load_calibration(p)
    assert back == c and hash(back) == hash(c)
    assert np.array_equal(back.K, c.K) and np.array_equal(back.dist, c.dist)


def test_ros_rational_polynomial_and_defaults(tmp_path: Path) -> None:
    p = tmp_path / "ros.yaml"
    p.write_text(ROS_TEMPLATE.format(model="rational_polynomial", n=8,
                                     dist=[0.1, 0.01, 0, 0, 0.001, 0.2, 0.02, 0.002]))
    assert load_calibration(p).dist.size == 8


def test_arrays_are_frozen_and_validated() -> None:
    c = CameraCalibration(640, 480, K500, np.zeros(5))
    with pytest.raises(ValueError):
        c.K[0, 0] = 1.0
    bad = [
        (dict(K=np.diag([-500.0, 500.0, 1.0])), "fx and fy"),
        (dict(K=np.full((3, 3), np.nan)), "non-finite"),
        (dict(K=np.eye(2)), "3x3"),
        (dict(dist=np.zeros(3)), "coefficients"),
        (dict(dist=[np.inf, 0, 0, 0]), "non-finite"),
        (dict(width_px=0), "width_px"),
        (dict(width_px=300, height_px=200), "outside"),  # calibration of another size
    ]
    for kw, msg in bad:
        args = dict(width_px=640, height_px=480, K=K500, dist=np.zeros(5)) | kw
        with pytest.raises(CalibrationError, match=msg):
            CameraCalibration(**args)


def test_max_valid_radius_finds_the_fold_of_the_radial_polynomial() -> None:
    # r_d = r (1 + k1 r^2) folds at r = 1 / sqrt(-3 k1)
    c = CameraCalibration(640, 480, K500, [-0.5, 0.0, 0.0, 0.0])
    assert c.max_valid_radius == pytest.approx(1.0 / np.sqrt(1.5), abs=1e-3)


def test_scaled_to_half_resolution() -> None:
    c = CameraCalibration(640, 480, K500, [-0.28, 0.07, 0, 0, 0])
    h = c.scaled_to(320, 240)
    assert (h.fx, h.fy) == (250.0, 250.0)
    assert (h.cx, h.cy) == (159.75, 119.75)  # pixel-centre convention
    assert np.array_equal(h.dist, c.dist)
    with pytest.raises(CalibrationError, match="aspect"):
        c.scaled_to(640, 360)


def _write(tmp_path: Path, text: str, name: str = "c.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_errors_name_file_key_and_reason(tmp_path: Path) -> None:
    cases = [
        (OPENCV_SAMPLE.replace("camera_matrix", "cam_matrix"), "camera_matrix", "missing"),
        (OPENCV_SAMPLE.replace("image_width: 1280", "image_width: -3"), "image_width",
         "positive"),
        (OPENCV_SAMPLE.replace("9.1556e+02", "-9.1556e+02"), "camera_matrix", "fx"),
        (OPENCV_SAMPLE.replace("rows: 5", "rows: 3").replace(
            "1.03e-01, -2.21e-01, ", ""), "distortion_coefficients", "coefficients"),
        (ROS_TEMPLATE.format(model="equidistant", n=4, dist=[0, 0, 0, 0]),
         "distortion_model", "not supported"),
        (ROS_TEMPLATE.format(model="plumb_bob", n=3, dist=[0, 0, 0]),
         "distortion_coefficients", "plumb_bob needs"),
        (ROS_TEMPLATE.format(model="plumb_bob", n=5, dist=[0, 0, 0, 0, 0]).replace(
            "data: [500, 0, 320, 0, 500, 240, 0, 0, 1]", "data: [500, 0, 320]"),
         "camera_matrix", "rows\\*cols"),
        (ROS_TEMPLATE.format(model="plumb_bob", n=5, dist=[0, 0, 0, 0, 0]).replace(
            "image_height: 480\n", ""), "image_height", "missing"),
        ("just: [unbalanced", "-", "not valid YAML"),
    ]
    for i, (text, key, reason) in enumerate(cases):
        p = _write(tmp_path, text, f"c{i}.yaml")
        with pytest.raises(CalibrationError) as e:
            load_calibration(p)
        msg = str(e.value)
        assert str(p) in msg and f"key '{key}'" in msg, msg
        assert re.search(reason, msg), msg
    with pytest.raises(CalibrationError, match="does not exist"):
        load_calibration(tmp_path / "nope.yaml")
