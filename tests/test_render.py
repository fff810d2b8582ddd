"""Synthetic camera: geometry, antialiasing, noise, motion blur, visibility."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.frames import R_BC_DOWNWARD, R_BC_FORWARD, euler_to_R_WB
from companion.vision.calibration import load_calibration
from sim_bridge.render import (
    Appearance,
    ArucoTarget,
    DotTarget,
    Motion,
    project_marks,
    render,
    render_aruco,
    render_dots,
)

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "cameras"
IDEAL = load_calibration(CONFIGS / "sim_640x480.yaml")
LENS = load_calibration(CONFIGS / "sim_640x480_distorted_ros.yaml")
# a 0.5 m square of 4 cm disks on a wall 3 m north of the camera, facing it
WALL = DotTarget.square([3.0, 0.0, 0.0], 0.5, 0.04, [-1.0, 0, 0], [0, 0, -1.0])
LEVEL = np.eye(3)
ORIGIN = np.zeros(3)


def _centroid(img: np.ndarray, uv: np.ndarray, half: int, bg: float) -> np.ndarray:
    u0, v0 = np.round(uv).astype(int)
    win = img[v0 - half: v0 + half + 1, u0 - half: u0 + half + 1].astype(np.float64) - bg
    vv, uu = np.mgrid[v0 - half: v0 + half + 1, u0 - half: u0 + half + 1]
    return np.array([(win * uu).sum(), (win * vv).sum()]) / win.sum()


def _moments(img: np.ndarray, uv: np.ndarray, half: int, bg: float) -> tuple[float, float]:
    u0, v0 = np.round(uv).astype(int)
    win = img[v0 - half: v0 + half + 1, u0 - half: u0 + half + 1].astype(np.float64) - bg
    vv, uu = np.mgrid[v0 - half: v0 + half + 1, u0 - half: u0 + half + 1]
    m = win.sum()
    cu, cv = (win * uu).sum() / m, (win * vv).sum() / m
    return float((win * (uu - cu) ** 2).sum() / m), float((win * (vv - cv) ** 2).sum() / m)


def test_project_marks_is_the_pinhole_model() -> None:
    t = project_marks(WALL, IDEAL, R_BC_FORWARD, ORIGIN, LEVEL)
    d = 500.0 * 0.25 / 3.0
    expect = [[320 - d, 240 - d], [320 + d, 240 - d], [320 + d, 240 + d], [320 - d, 240 + d]]
    assert t.visible_mask.all()
    assert np.abs(t.pixels_px - expect).max() < 1e-9
    # yawing right by 0.1 rad moves the target left by f tan(0.1) at the centre
    c = np.mean(project_marks(WALL, IDEAL, R_BC_FORWARD, ORIGIN,
                              euler_to_R_WB(0, 0, 0.1)).pixels_px, axis=0)
    assert c[0] == pytest.approx(320 - 500 * np.tan(0.1), abs=0.5)  # mean != centre


def test_downward_camera_sees_the_ground_target_upright() -> None:
    ground = DotTarget.square([0.0, 0.0, 0.0], 0.6, 0.05, [0, 0, -1.0], [1.0, 0, 0])
    f = render_dots(ground, IDEAL, R_BC_DOWNWARD, [0.0, 0.0, -3.0], LEVEL)
    d = 500.0 * 0.3 / 3.0
    assert f.visible_mask.all()
    assert np.abs(f.pixels_px - [[320 - d, 240 - d], [320 + d, 240 - d], [320 + d, 240 + d],
                                 [320 - d, 240 + d]]).max() < 1e-9
    assert f.image[240, 320] == 20 and f.image[round(240 - d), round(320 - d)] == 235


@pytest.mark.parametrize("shift_m", [0.0, 0.013, -0.271])
def test_static_disks_are_antialiased_with_exact_centroids(shift_m: float) -> None:
    """Fronto-parallel disks project to circles centred on the projected centre; the
    rendered intensity centroid must match to 0.03 px and the area to 4 %."""
    f = render_dots(WALL, IDEAL, R_BC_FORWARD, [0.0, shift_m, 0.4 * shift_m], LEVEL)
    r_px = 500 * 0.04 / 3.0
    for uv in f.pixels_px:
        assert np.abs(_centroid(f.image, uv, 12, 20.0) - uv).max() < 0.03
        u0, v0 = np.round(uv).astype(int)
        area = (f.image[v0 - 12: v0 + 13, u0 - 12: u0 + 13].astype(float) - 20).sum() / 215
        assert area == pytest.approx(np.pi * r_px**2, rel=0.04)
    assert len(np.unique(f.image)) >= 12  # antialiased edge grey levels (4x4 supersampling)


def test_noise_is_seeded_gaussian() -> None:
    a = render_dots(WALL, IDEAL, R_BC_FORWARD, ORIGIN, LEVEL, noise_sigma=3.0, rng=7)
    b = render_dots(WALL, IDEAL, R_BC_FORWARD, ORIGIN, LEVEL, noise_sigma=3.0,
                    rng=np.random.default_rng(7))
    c = render_dots(WALL, IDEAL, R_BC_FORWARD, ORIGIN, LEVEL, noise_sigma=3.0, rng=8)
    assert np.array_equal(a.image, b.image) and not np.array_equal(a.image, c.image)
    bg = a.image[300:, 400:].astype(np.float64)
    assert bg.mean() == pytest.approx(20.0, abs=0.05)
    assert bg.std() == pytest.approx(3.0, rel=0.03)
    # Gaussian tails of the rounded values: P(|n| > 6.5) = 2 (1 - Phi(6.5 / 3)) = 0.0303
    assert np.mean(np.abs(bg - 20.0) >= 7) == pytest.approx(0.0303, abs=0.004)
    with pytest.raises(ValueError, match="seeded rng"):
        render_dots(WALL, IDEAL, R_BC_FORWARD, ORIGIN, LEVEL, noise_sigma=1.0)


def test_motion_blur_smears_along_the_motion_about_the_mid_exposure_pose() -> None:
    sharp = render_dots(WALL, IDEAL, R_BC_FORWARD, ORIGIN, LEVEL)
    # 2 m/s east for 20 ms: 4 cm at 3 m = 6.67 px of smear to the left in the image
    m = Motion(v_W_m_s=np.array([0.0, 2.0, 0.0]), exposure_s=0.02)
    blur = render_dots(WALL, IDEAL, R_BC_FORWARD, ORIGIN, LEVEL, motion=m)
    assert np.array_equal(blur.pixels_px, sharp.pixels_px)  # truth = mid-exposure
    L = 500 * 0.04 / 3.0
    for uv in sharp.pixels_px:
        assert np.abs(_centroid(blur.image, uv, 14, 20.0) - uv).max() < 0.05
        su, sv = _moments(sharp.image, uv, 14, 20.0)
        bu, bv = _moments(blur.image, uv, 14, 20.0)
        assert bu - su == pytest.approx(L**2 / 12.0, rel=0.1)  # box smear adds L^2/12
        assert bv == pytest.approx(sv, rel=0.02)
    # yaw rate 1 rad/s for 20 ms: 0.02 rad = 10 px of smear, horizontal
    spin = render_dots(WALL, IDEAL, R_BC_FORWARD, ORIGIN, LEVEL,
                       motion=Motion(omega_B_rad_s=np.array([0, 0, 1.0]), exposure_s=0.02))
    bu, _ = _moments(spin.image, sharp.pixels_px[0], 16, 20.0)
    su, _ = _moments(sharp.image, sharp.pixels_px[0], 16, 20.0)
    assert bu - su == pytest.approx((500 * 0.02) ** 2 / 12.0, rel=0.1)


def test_hidden_targets_are_not_drawn() -> None:
    behind = render_dots(WALL, IDEAL, R_BC_FORWARD, ORIGIN, euler_to_R_WB(0, 0, np.pi))
    assert not behind.visible_mask.any() and np.isnan(behind.pixels_px).all()
    assert behind.image.max() == 20
    back_side = render_dots(WALL, IDEAL, R_BC_FORWARD, [6.0, 0, 0], euler_to_R_WB(0, 0, np.pi))
    assert not back_side.visible_mask.any() and back_side.image.max() == 20
    # camera 1.9 m east: the left disks are off the image, the right ones in view
    cut = render_dots(WALL, IDEAL, R_BC_FORWARD, [0.0, 1.9, 0.0], LEVEL)
    assert cut.visible_mask.tolist() == [False, True, True, False]
    # a disk cut by the image border is drawn but not counted as visible
    edge = render_dots(WALL, IDEAL, R_BC_FORWARD, [0.0, 1.652, 0.0], LEVEL)
    assert not edge.visible_mask[0] and np.isfinite(edge.pixels_px[0]).all()


def test_aruco_render_uses_opencv_markers() -> None:
    tgt = ArucoTarget.square([3.0, 0.0, 0.0], 0.6, [-1.0, 0, 0], [0, 0, -1.0],
                             "DICT_5X5_100", 42)
    for calib in (IDEAL, LENS):
        f = render_aruco(tgt, calib, R_BC_FORWARD, ORIGIN, LEVEL, noise_sigma=2.0, rng=1)
        det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100))
        corners, ids, _ = det.detectMarkers(f.image)
        assert ids is not None and ids.ravel().tolist() == [42]
        assert np.abs(corners[0].reshape(4, 2) - f.pixels_px).max() < 1.5
    g = render(tgt, IDEAL, R_BC_FORWARD, ORIGIN, LEVEL, appearance=Appearance(ink=5.0))
    tl = g.pixels_px[0]
    assert g.image[round(tl[1]) + 3, round(tl[0]) + 3] == 5  # inside the black border
    assert g.image[round(tl[1]) - 5, round(tl[0]) - 5] == 235  # the white quiet zone
    assert g.image[5, 5] == 20  # the scene around the panel


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="R_WB"):
        render_dots(WALL, IDEAL, R_BC_FORWARD, ORIGIN, 2 * LEVEL)
    with pytest.raises(ValueError, match="radius_m"):
        DotTarget(np.zeros((4, 3)), 0.0, [1.0, 0, 0])
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        DotTarget(np.zeros((4, 2)), 0.1, [1.0, 0, 0])
    with pytest.raises(ValueError, match="parallel"):
        DotTarget.square(ORIGIN, 1.0, 0.1, [1.0, 0, 0], [2.0, 0, 0])
    with pytest.raises(ValueError, match="parallelogram"):
        ArucoTarget(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 2, 0]], float))
    with pytest.raises(ValueError, match="dictionary"):
        ArucoTarget.square(ORIGIN, 1.0, [1.0, 0, 0], [0, 0, -1.0], "DICT_NOPE")
    with pytest.raises(ValueError, match="marker_id"):
        ArucoTarget.square(ORIGIN, 1.0, [1.0, 0, 0], [0, 0, -1.0], "DICT_4X4_50", 50)
    with pytest.raises(ValueError, match="exposure_s"):
        Motion(exposure_s=-1.0)
    with pytest.raises(TypeError, match="CameraCalibration"):
        render_dots(WALL, "cam.yaml", R_BC_FORWARD, ORIGIN, LEVEL)  # type: ignore[arg-type]
