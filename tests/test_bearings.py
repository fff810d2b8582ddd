"""pixels <-> body-frame bearings through OpenCV's lens model, forward and downward."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.frames import (
    R_BC_DOWNWARD,
    R_BC_FORWARD,
    camera_mount_R_BC,
    euler_to_R_WB,
    is_rotation,
)
from companion.vision.bearings import bearings_B_to_pixels, pixels_to_bearings_B
from companion.vision.calibration import CameraCalibration, load_calibration

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "cameras"
IDEAL = load_calibration(CONFIGS / "sim_640x480.yaml")
LENS = load_calibration(CONFIGS / "sim_640x480_distorted_ros.yaml")
MOUNTS = {"forward": R_BC_FORWARD, "downward": R_BC_DOWNWARD,
          "tilted": camera_mount_R_BC("forward", 3.0, -20.0, 5.0)}


def _pixel_grid() -> np.ndarray:
    u, v = np.meshgrid(np.linspace(-0.5, 639.5, 33), np.linspace(-0.5, 479.5, 25))
    return np.stack([u.ravel(), v.ravel()], axis=1)


def _plumb_bob(xy: np.ndarray, c: CameraCalibration) -> np.ndarray:
    """Independent numpy implementation of OpenCV's 5-coefficient model."""
    k1, k2, p1, p2, k3 = c.dist
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([c.fx * xd + c.cx, c.fy * yd + c.cy], axis=1)


def test_axes_of_the_two_mounts() -> None:
    centre = np.array([[320.0, 240.0], [420.0, 240.0], [320.0, 140.0]])
    f = pixels_to_bearings_B(centre, IDEAL, R_BC_FORWARD)
    d = pixels_to_bearings_B(centre, IDEAL, R_BC_DOWNWARD)
    assert np.allclose(f[0], [1, 0, 0]) and np.allclose(d[0], [0, 0, 1])
    # 100 px right of centre with f = 500: atan(0.2) to the right (body +y) for both
    for b in (f[1], d[1]):
        assert b[1] == pytest.approx(np.sin(np.arctan(0.2)), abs=1e-12)
    # 100 px up: forward camera looks up (body -z), downward camera looks forward (+x)
    assert f[2][2] == pytest.approx(-np.sin(np.arctan(0.2)), abs=1e-12)
    assert d[2][0] == pytest.approx(np.sin(np.arctan(0.2)), abs=1e-12)


@pytest.mark.parametrize("mount", MOUNTS)
def test_round_trip_undistorted_1e9(mount: str) -> None:
    px = _pixel_grid()
    b = pixels_to_bearings_B(px, IDEAL, MOUNTS[mount])
    assert np.allclose(np.linalg.norm(b, axis=1), 1.0, atol=1e-14)
    back = bearings_B_to_pixels(b, IDEAL, MOUNTS[mount])
    assert back.all_in_image and back.in_front_mask.all()
    assert np.abs(back.pixels_px - px).max() < 1e-9


@pytest.mark.parametrize("mount", MOUNTS)
def test_round_trip_distorted_1e6(mount: str) -> None:
    """The inverse of the lens model is iterative (cv2.undistortPoints, fixed point). We
    run it to convergence (100 iterations / 1e-12), which gives ~1e-12 px here; the
    tolerance 1e-6 px is the stated contract. cv2's default (5 iterations) would leave
    0.33 px at the image corners of this lens."""
    px = _pixel_grid()
    b = pixels_to_bearings_B(px, LENS, MOUNTS[mount])
    back = bearings_B_to_pixels(b, LENS, MOUNTS[mount])
    assert back.all_in_image
    err = np.abs(back.pixels_px - px).max()
    assert err < 1e-6
    default = cv2.undistortPoints(px.reshape(-1, 1, 2), LENS.K, LENS.dist).reshape(-1, 2)
    redo = _plumb_bob(default, LENS)
    assert np.linalg.norm(redo - px, axis=1).max() > 0.3  # why the criteria matter


def test_projection_matches_independent_plumb_bob() -> None:
    rng = np.random.default_rng(3)
    xy = rng.uniform([-0.6, -0.45], [0.6, 0.45], size=(500, 2))
    b_C = np.concatenate([xy, np.ones((500, 1))], axis=1)
    b_B = b_C @ R_BC_FORWARD.T
    proj = bearings_B_to_pixels(b_B, LENS, R_BC_FORWARD)
    assert np.abs(proj.pixels_px - _plumb_bob(xy, LENS)).max() < 1e-9
    # and the inverse recovers the same rays
    back = pixels_to_bearings_B(proj.pixels_px, LENS, R_BC_FORWARD)
    assert np.abs(back - b_B / np.linalg.norm(b_B, axis=1, keepdims=True)).max() < 1e-12


def test_behind_and_outside_are_reported_not_projected() -> None:
    b = np.array([[-1.0, 0.0, 0.0],  # straight behind the forward camera
                  [0.0, 1.0, 0.0],  # 90 deg to the right: not in front
                  [1.0, 1.0, 0.0],  # 45 deg right: in front, outside the 65 deg FOV
                  [1.0, 0.1, 0.05]])  # in view
    r = bearings_B_to_pixels(b, IDEAL, R_BC_FORWARD)
    assert r.in_front_mask.tolist() == [False, False, True, True]
    assert r.in_image_mask.tolist() == [False, False, False, True]
    assert np.isnan(r.pixels_px[:2]).all()
    assert r.pixels_px[2, 0] == pytest.approx(320 + 500.0)  # finite, off the image
    # the downward camera sees the ground below, not the horizon ahead
    d = bearings_B_to_pixels(np.array([[1.0, 0, 0], [0.1, 0, 1.0]]), IDEAL, R_BC_DOWNWARD)
    assert d.in_image_mask.tolist() == [False, True]


def test_fold_over_of_the_lens_polynomial_is_not_visible() -> None:
    lens = CameraCalibration(640, 480, IDEAL.K, [-0.5, 0.0, 0.0, 0.0])  # folds at r=0.816
    b_C = np.array([[1.5, 0.0, 1.0]])  # r = 1.5: far outside the real field of view
    naive, _ = cv2.projectPoints(b_C, np.zeros(3), np.zeros(3), lens.K, lens.dist)
    assert 0 <= naive.ravel()[0] < 640  # OpenCV alone would put it inside the image
    r = bearings_B_to_pixels(b_C @ R_BC_FORWARD.T, lens, R_BC_FORWARD)
    assert r.in_front_mask.all() and not r.in_image_mask.any()
    assert np.isnan(r.pixels_px).all()


def test_bad_inputs_raise_clear_errors() -> None:
    with pytest.raises(ValueError, match=r"pixels \[1\].*outside"):
        pixels_to_bearings_B(np.array([[10.0, 10.0], [640.0, 10.0]]), IDEAL, R_BC_FORWARD)
    with pytest.raises(ValueError, match="non-finite"):
        pixels_to_bearings_B(np.array([[np.nan, 10.0]]), IDEAL, R_BC_FORWARD)
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        pixels_to_bearings_B(np.zeros(4), IDEAL, R_BC_FORWARD)
    with pytest.raises(ValueError, match="R_BC"):
        pixels_to_bearings_B(np.zeros((1, 2)), IDEAL, 2.0 * np.eye(3))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        bearings_B_to_pixels(np.zeros((2, 2)), IDEAL, R_BC_FORWARD)
    assert pixels_to_bearings_B(np.zeros((0, 2)), LENS, R_BC_FORWARD).shape == (0, 3)
    z = bearings_B_to_pixels(np.zeros((1, 3)), IDEAL, R_BC_FORWARD)  # no direction
    assert not z.in_front_mask.any() and np.isnan(z.pixels_px).all()


@pytest.mark.parametrize("R, ok", [
    (euler_to_R_WB(0.1, -0.2, 2.5), True),
    (np.eye(3) + 5e-7 * np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 0]]), True),  # 5e-7 skew
    (1.001 * np.eye(3), False),  # scaled: |R^T R - I| = 2e-3
    (np.diag([1.0, 1.0, -1.0]), False),  # a reflection: det -1
    (np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, np.nan]]), False),
    (np.eye(2), False),
])
def test_a_camera_mount_must_be_a_rotation(R, ok) -> None:
    """Known answers of ``is_rotation`` (orthonormal to 1e-6, right-handed, finite), and
    the bearings refuse a mount that is not one, by name."""
    assert is_rotation(R) is ok
    if not ok and np.shape(R) == (3, 3):
        with pytest.raises(ValueError, match="R_BC is not a rotation"):
            pixels_to_bearings_B(np.array([[320.0, 240.0]]), IDEAL, R)
