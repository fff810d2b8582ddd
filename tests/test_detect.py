"""Dot and ArUco detection on real rendered (and JPEG-compressed) frames."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.frames import R_BC_FORWARD, euler_to_R_WB
from companion.vision.calibration import load_calibration
from companion.vision.detect import DotParams, Rejection, detect_aruco, detect_dots
from sim_bridge.render import (
    ArucoTarget,
    DotTarget,
    Motion,
    project_points,
    render_aruco,
    render_dots,
)

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "cameras"
IDEAL = load_calibration(CONFIGS / "sim_640x480.yaml")
LENS = load_calibration(CONFIGS / "sim_640x480_distorted_ros.yaml")
WALL = DotTarget.square([3.0, 0.0, 0.0], 0.5, 0.04, [-1.0, 0, 0], [0, 0, -1.0])
MARKER = ArucoTarget.square([3.0, 0.0, 0.0], 0.4, [-1.0, 0, 0], [0, 0, -1.0])
LEVEL = np.eye(3)


def _jpeg(img: np.ndarray, quality: int = 90) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)


def _random_views(n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [(rng.uniform([-1.0, -0.8, -0.6], [1.5, 0.8, 0.6]),
             euler_to_R_WB(*rng.uniform(-0.35, 0.35, 3))) for _ in range(n)]


@pytest.mark.parametrize(("calib", "tol_px"), [(IDEAL, 0.5), (LENS, 1.0)], ids=["ideal", "lens"])
def test_dots_found_at_the_projected_centres_in_target_order(calib, tol_px) -> None:
    rng = np.random.default_rng(11)
    errs = []
    for p, R in _random_views(60, 5):
        f = render_dots(WALL, calib, R_BC_FORWARD, p, R, noise_sigma=2.0, rng=rng)
        if not f.visible_mask.all():
            continue
        d = detect_dots(_jpeg(f.image), 4)
        assert d.ok, d.detail
        # order: clockwise from 9 o'clock = TL, TR, BR, BL for rolls within +-45 deg
        errs.append(np.abs(d.points_px - f.pixels_px).max())
    assert len(errs) >= 25
    assert max(errs) < tol_px
    assert np.median(errs) < 0.15


def test_motion_blurred_marks_are_found_at_the_mid_exposure_centres() -> None:
    """Up to 2 rad/s and 1 m/s over a 10 ms exposure: smears of up to ~10 px."""
    rng = np.random.default_rng(12)
    errs = []
    for calib in (IDEAL, LENS):
        for p, R in _random_views(25, 7):
            m = Motion(v_W_m_s=rng.uniform(-1, 1, 3), omega_B_rad_s=rng.uniform(-2, 2, 3),
                       exposure_s=0.01)
            f = render_dots(WALL, calib, R_BC_FORWARD, p, R, motion=m, noise_sigma=2.0,
                            rng=rng)
            if f.visible_mask.all():
                d = detect_dots(_jpeg(f.image), 4)
                assert d.ok, d.detail
                errs.append(np.abs(d.points_px - f.pixels_px).max())
    assert len(errs) >= 25 and max(errs) < 0.5


def _sequence(rolls_deg: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    k = np.linspace(0.0, 1.0, len(rolls_deg))
    return [(np.array([0.8 * s, 0.3 * np.sin(6 * s), -0.2 * s]),
             euler_to_R_WB(np.radians(r), np.radians(5 * np.sin(5 * s)),
                           np.radians(10 * np.sin(3 * s))))
            for s, r in zip(k, rolls_deg, strict=True)]


def test_order_is_stable_while_the_camera_moves_and_rolls_30_deg() -> None:
    rolls = np.concatenate([np.linspace(0, 30, 20), np.linspace(30, -30, 40),
                            np.linspace(-30, 0, 20)])
    rng = np.random.default_rng(2)
    prev = None
    for p, R in _sequence(rolls):
        f = render_dots(WALL, IDEAL, R_BC_FORWARD, p, R, noise_sigma=2.0, rng=rng)
        d = detect_dots(_jpeg(f.image), 4, previous=prev)
        assert d.ok, d.detail
        assert np.abs(d.points_px - f.pixels_px).max() < 0.5  # same mark, same index
        prev = d
    assert prev is not None and prev.ordered_by_previous


def test_previous_detection_keeps_the_order_through_a_roll_past_45_deg() -> None:
    rolls = np.arange(0.0, 82.0, 2.0)
    prev = None
    for p, R in _sequence(rolls):
        f = render_dots(WALL, IDEAL, R_BC_FORWARD, p, R)
        d = detect_dots(f.image, 4, previous=prev)
        assert d.ok and np.abs(d.points_px - f.pixels_px).max() < 0.5
        prev = d
    # without tracking, the 9 o'clock rule starts elsewhere once the roll passes 45 deg
    fresh = detect_dots(f.image, 4)
    assert np.abs(fresh.points_px - np.roll(f.pixels_px, -1, axis=0)).max() < 0.5


def test_ambiguous_order_against_previous_is_rejected() -> None:
    f = render_dots(WALL, IDEAL, R_BC_FORWARD, np.zeros(3), LEVEL)
    d = detect_dots(f.image, 4)
    c = d.points_px.mean(axis=0)
    a = np.radians(45.0)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    prev = (d.points_px - c) @ rot.T + c
    r = detect_dots(f.image, 4, previous=prev)
    assert r.rejection is Rejection.AMBIGUOUS and r.points_px is None


def test_wrong_count_and_outliers() -> None:
    # three marks near the centre, one 2.5 m to the left: out of view
    kite = DotTarget(np.array([[3.0, -0.2, -0.2], [3.0, 0.2, -0.2], [3.0, 0.2, 0.2],
                               [3.0, -2.5, 0.0]]), 0.04, [-1.0, 0, 0])
    f = render_dots(kite, IDEAL, R_BC_FORWARD, np.zeros(3), LEVEL, noise_sigma=2.0, rng=1)
    assert f.visible_mask.sum() == 3
    d = detect_dots(f.image, 4)
    assert d.rejection is Rejection.WRONG_COUNT and d.n_candidates == 3 and d.points_px is None

    base = render_dots(WALL, IDEAL, R_BC_FORWARD, np.zeros(3), LEVEL, noise_sigma=2.0, rng=3)
    ref = detect_dots(base.image, 4)
    assert ref.ok
    for k in range(3):  # consistent across frames
        specular = base.image.copy()
        specular[100 + k: 102 + k, 500:502] = 255  # 4 px glint: below min_area, ignored
        lamp = base.image.copy()
        cv2.circle(lamp, (560, 400 - 10 * k), 30, 255, -1)  # 20x the area of a mark
        for img in (specular, lamp):
            d = detect_dots(img, 4)
            # same marks; the brighter peak moves the automatic threshold, which moves
            # the centroids by ~1e-3 px through the grown blob support
            assert d.ok and np.abs(d.points_px - ref.points_px).max() < 0.01
        extra = base.image.copy()
        cv2.circle(extra, (520, 100 + 10 * k), 7, 235, -1, cv2.LINE_AA)  # a fifth mark
        d = detect_dots(extra, 4)
        assert d.rejection is Rejection.WRONG_COUNT and d.n_candidates == 5


def test_degenerate_geometry_is_rejected() -> None:
    line = DotTarget(np.array([[3.0, y, 0.0] for y in (-0.45, -0.15, 0.15, 0.45)]), 0.04,
                     [-1.0, 0, 0])
    f = render_dots(line, IDEAL, R_BC_FORWARD, np.zeros(3), LEVEL, noise_sigma=2.0, rng=4)
    d = detect_dots(f.image, 4)
    assert d.rejection is Rejection.DEGENERATE_GEOMETRY and "collinear" in d.detail
    img = np.full((200, 200), 20, np.uint8)
    for u, v in ((60, 100), (62, 115), (64, 130)):  # nearly collinear column
        cv2.circle(img, (u, v), 4, 230, -1)
    assert detect_dots(img, 3).rejection is Rejection.DEGENERATE_GEOMETRY


def test_bad_frames() -> None:
    cases = [None, np.zeros((0, 0), np.uint8), np.zeros((480, 640), np.float32),
             np.zeros(100, np.uint8), [[0, 1], [2, 3]], np.zeros((480, 640, 4), np.uint8)]
    for frame in cases:
        d = detect_dots(frame, 4)
        assert d.rejection is Rejection.BAD_FRAME and d.detail and d.points_px is None
        assert detect_aruco(frame, "DICT_4X4_50", 0).rejection is Rejection.BAD_FRAME
    black = np.zeros((480, 640), np.uint8)
    assert detect_dots(black, 4).rejection is Rejection.NOT_FOUND
    snow = np.random.default_rng(0).integers(0, 256, (480, 640), dtype=np.uint8)
    assert detect_dots(snow, 4).rejection in (Rejection.BAD_FRAME, Rejection.NOT_FOUND)
    with pytest.raises(ValueError, match="n_expected"):
        detect_dots(black, 0)
    with pytest.raises(ValueError, match="previous"):
        detect_dots(black, 4, previous=np.zeros((3, 2)))
    f = render_dots(WALL, IDEAL, R_BC_FORWARD, np.zeros(3), LEVEL)  # BGR is accepted
    assert np.array_equal(detect_dots(f.bgr(), 4).points_px, detect_dots(f.image, 4).points_px)


def _panel_margin_px(calib, p, R, q: float = 0.25) -> float:
    C = MARKER.corners_W_m
    panel = np.array([C[0] + (C[1] - C[0]) * a + (C[3] - C[0]) * b
                      for a, b in ((-q, -q), (1 + q, -q), (1 + q, 1 + q), (-q, 1 + q))])
    pr = project_points(panel, None, calib, R_BC_FORWARD, p, R)
    if not pr.visible_mask.all():
        return -1.0
    u, v = pr.pixels_px[:, 0], pr.pixels_px[:, 1]
    return float(min(u.min(), v.min(), calib.width_px - u.max(), calib.height_px - v.max()))


@pytest.mark.parametrize("calib", [IDEAL, LENS], ids=["ideal", "lens"])
def test_aruco_corners_within_1px(calib) -> None:
    """OpenCV's detector misses a marker whose white quiet zone comes within ~8 px of
    the image border (its panel contour interferes), so views keep a 12 px margin."""
    rng = np.random.default_rng(6)
    errs = []
    for p, R in _random_views(40, 9):
        if _panel_margin_px(calib, p, R) < 12.0:
            continue
        f = render_aruco(MARKER, calib, R_BC_FORWARD, p, R, noise_sigma=2.0, rng=rng)
        d = detect_aruco(_jpeg(f.image), "DICT_4X4_50", 0)
        assert d.ok, d.detail
        errs.append(np.abs(d.corners_px - f.pixels_px).max())
    assert len(errs) >= 15
    assert max(errs) < 1.0


def test_aruco_rejections() -> None:
    f = render_aruco(MARKER, IDEAL, R_BC_FORWARD, np.zeros(3), LEVEL, noise_sigma=2.0, rng=0)
    assert detect_aruco(f.image, "DICT_4X4_50", 0).ok
    miss = detect_aruco(f.image, "DICT_4X4_50", 7)
    assert miss.rejection is Rejection.NOT_FOUND and "ids seen: [0]" in miss.detail
    g = render_aruco(MARKER, IDEAL, R_BC_FORWARD, np.array([0.0, 1.0, 0.0]), LEVEL)
    twice = detect_aruco(np.maximum(f.image, g.image), "DICT_4X4_50", 0)
    assert twice.rejection is Rejection.AMBIGUOUS and twice.n_markers_seen == 2
    blank = detect_aruco(np.full((480, 640), 20, np.uint8), "DICT_4X4_50", 0)
    assert blank.rejection is Rejection.NOT_FOUND
    with pytest.raises(ValueError, match="dictionary"):
        detect_aruco(f.image, "DICT_9X9_1", 0)
    with pytest.raises(ValueError, match="marker_id"):
        detect_aruco(f.image, "DICT_4X4_50", 50)


def test_tracking_window_finds_the_same_points_as_the_whole_frame() -> None:
    """With the previous detection, the search runs in a window around it (a fraction
    of the frame) and finds the marks where the whole-frame search does: 0.05 px (the
    window's own background median moves the threshold by a grey level or two)."""
    rng = np.random.default_rng(4)
    prev, worst, windows = None, 0.0, 0
    for p, R in _sequence(np.linspace(0.0, 20.0, 30)):
        f = render_dots(WALL, IDEAL, R_BC_FORWARD, p, R, noise_sigma=2.0, rng=rng)
        img = _jpeg(f.image)
        d = detect_dots(img, 4, previous=prev)
        full = detect_dots(img, 4, previous=prev, params=DotParams(roi_grow=0.0))
        assert d.ok and full.ok and full.roi_px is None
        worst = max(worst, float(np.abs(d.points_px - full.points_px).max()))
        if d.roi_px is not None:
            windows += 1
            x0, y0, x1, y1 = d.roi_px
            assert (x1 - x0) * (y1 - y0) <= 0.7 * 640 * 480  # else the whole frame
            assert np.all((d.points_px >= (x0, y0)) & (d.points_px < (x1, y1)))
        prev = d
    assert windows == 29  # every frame after the first
    assert worst < 0.05


def test_a_target_that_jumped_out_of_the_window_is_found_in_the_whole_frame() -> None:
    f = render_dots(WALL, IDEAL, R_BC_FORWARD, np.zeros(3), LEVEL)
    d = detect_dots(f.image, 4)
    moved = np.roll(f.image, 150, axis=1)  # 150 px to the right: outside the window
    r = detect_dots(moved, 4, previous=d)
    assert r.ok and r.roi_px is None
    assert np.abs(r.points_px - (d.points_px + (150.0, 0.0))).max() < 0.05
