"""The law's bad-input contract (issue 2): fewer than 3 marks, marks behind the camera,
a singular or non-PD Q, NaN/inf anywhere, time going backwards, a long gap: each gives a
named error, and the caller's defined safe output is zero rates and hover thrust. A
command is never NaN, also under random abuse."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import load_controller
from companion.frames import R_BC_FORWARD
from companion.ibvs.features import (
    FeatureError,
    Features,
    bearings_from_points,
    compute_features,
)
from companion.ibvs.law import LawError, LawInput, init_state, safe_setpoint, step
from companion.vision.bearings import bearings_B_to_pixels
from companion.vision.calibration import CameraCalibration
from tests.ibvs_fixtures import PAPER_ETA_W, PAPER_MARKS_W_M, PAPER_XI0_W_M

CFG = "configs/realistic.yaml"
CAMERA = CameraCalibration(width_px=640, height_px=480,
                           K=np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]]),
                           dist=np.zeros(5))


@pytest.fixture(scope="module")
def setup():
    import os

    cfg = load_controller(os.path.join(os.path.dirname(__file__), "..", CFG))
    lp = cfg.law_params()
    R = np.eye(3)
    f = compute_features(bearings_from_points(PAPER_MARKS_W_M, PAPER_XI0_W_M, R), PAPER_ETA_W)
    rho0, a0 = cfg.initial_estimates()
    s0 = init_state(LawInput(0.0, f, R, np.zeros(3)), lp, cfg.hover_thrust_N, rho0, a0)
    return cfg, lp, s0, f


def test_safe_output_is_zero_rates_hover_thrust(setup):
    cfg, *_ = setup
    sp = safe_setpoint(1.0, cfg.hover_thrust_N)
    assert np.all(sp.omega_B_rad_s == 0.0) and sp.thrust_N == pytest.approx(49.05)


def test_time_backwards_and_gaps(setup):
    _, lp, s0, f = setup
    out = step(s0, LawInput(0.02, f, np.eye(3), np.zeros(3)), lp)
    with pytest.raises(LawError, match="backwards"):
        step(out.state, LawInput(0.01, f, np.eye(3), np.zeros(3)), lp)
    with pytest.raises(LawError, match="gap"):
        step(out.state, LawInput(5.0, f, np.eye(3), np.zeros(3)), lp)
    with pytest.raises(LawError, match="not finite"):
        step(out.state, LawInput(float("nan"), f, np.eye(3), np.zeros(3)), lp)


def test_nan_inputs_are_refused(setup):
    _, lp, s0, f = setup
    R = np.eye(3)
    bad_R = R.copy()
    bad_R[0, 1] = np.nan
    with pytest.raises(LawError, match="attitude"):
        step(s0, LawInput(0.02, f, bad_R, np.zeros(3)), lp)
    with pytest.raises(LawError, match="gyro"):
        step(s0, LawInput(0.02, f, R, np.array([0.0, np.inf, 0.0])), lp)
    bad_f = dataclasses.replace(f, q=np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(LawError, match="features"):
        step(s0, LawInput(0.02, bad_f, R, np.zeros(3)), lp)


@pytest.mark.parametrize("Q", [np.zeros((3, 3)), np.diag([1.0, 1.0, -0.1]),
                               np.diag([1.0, 1.0, 0.0])])
def test_singular_or_indefinite_Q_is_refused(setup, Q):
    _, lp, s0, f = setup
    lam = float(np.linalg.eigvalsh(Q)[0])
    bad = Features(p_B=f.p_B, n_B=f.n_B, a_i=f.a_i, L=f.L, q=f.q, Q0=Q / f.L, Q=Q,
                   lambda_min_Q=lam)
    with pytest.raises(LawError, match="positive definite"):
        step(s0, LawInput(0.02, bad, np.eye(3), np.zeros(3)), lp)


def test_fewer_than_3_marks_and_behind_camera():
    p = bearings_from_points(PAPER_MARKS_W_M, PAPER_XI0_W_M, np.eye(3))
    with pytest.raises(FeatureError, match="at least 3"):
        compute_features(p[:2], PAPER_ETA_W)
    # a bearing pointing away from the target plane (a mark behind the camera)
    bad = p.copy()
    bad[2] = -bad[2]
    with pytest.raises(FeatureError, match="behind the camera"):
        compute_features(bad, PAPER_ETA_W)
    # the vehicle turned around: the forward camera cannot see the marks at all
    Rz = np.diag([-1.0, -1.0, 1.0])
    proj = bearings_B_to_pixels(bearings_from_points(PAPER_MARKS_W_M, PAPER_XI0_W_M, Rz),
                                CAMERA, R_BC_FORWARD)
    assert not np.any(proj.in_front_mask)


finite = st.floats(-1e6, 1e6, allow_nan=False)
anyfloat = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=300, deadline=None)
@given(st.lists(anyfloat, min_size=12, max_size=12), st.lists(anyfloat, min_size=3,
                                                              max_size=3),
       st.floats(0.0, 0.2))
def test_never_a_nan_command(setup, bearing_vals, gyro, dt):
    """Random (possibly NaN/inf/huge) bearings and gyro: either a named error, or a
    finite command within the configured limits."""
    _, lp, s0, _ = setup
    p = np.array(bearing_vals).reshape(4, 3)
    with np.errstate(all="ignore"):
        p = p / np.linalg.norm(p, axis=1, keepdims=True)
    try:
        f = compute_features(p, PAPER_ETA_W)
        out = step(s0, LawInput(dt, f, np.eye(3), np.array(gyro)), lp)
    except (FeatureError, LawError):
        return
    sp = out.setpoint
    assert np.all(np.isfinite(sp.omega_B_rad_s)) and np.isfinite(sp.thrust_N)
    assert np.hypot(*sp.omega_B_rad_s[:2]) <= lp.limits.rate_max_rad_s + 1e-12
    assert lp.limits.thrust_min_N <= sp.thrust_N <= lp.limits.thrust_max_N
