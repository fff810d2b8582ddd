"""Image features (paper sec. 1, Lemma 3; ERRATA sec. 1): closed-form values, finite
differences of the feature dynamics, and the bad-input contract."""

from __future__ import annotations

import numpy as np
import pytest

from companion.frames import exp_so3, sk
from companion.ibvs.features import (
    M1,
    FeatureError,
    bearings_from_points,
    compute_features,
    image_length_scale,
)
from tests.ibvs_fixtures import (
    PAPER_ETA_W,
    PAPER_MARKS_W_M,
    PAPER_MASS_KG,
    PAPER_XI_STAR_W_M,
    central_diff,
    random_pose,
)

# Finite-difference tolerance: 4th-order central differences with h = 1e-3 have a
# truncation error ~h^4 |f^(5)| ~ 1e-12 and rounding ~1e-16 / 1e-3 = 1e-13, so 1e-6
# relative (the requirement) has a margin of several decades.
FD_REL = 1e-6
H = 1e-3


def feats(xi, R, marks=PAPER_MARKS_W_M, eta=PAPER_ETA_W):
    return compute_features(bearings_from_points(marks, xi, R), R.T @ eta)


def test_image_length_and_a_closed_form():
    # L d = l: at 3 m from a 1 m square, L = 1/3; a = 1/(m l) = 0.2 (paper sec. 4)
    f = feats(PAPER_XI_STAR_W_M, np.eye(3))
    assert pytest.approx(1.0 / 3.0, rel=1e-12) == f.L
    l = image_length_scale(PAPER_MARKS_W_M)
    assert l == pytest.approx(1.0, rel=1e-12)
    assert 1.0 / (PAPER_MASS_KG * l) == pytest.approx(0.2, rel=1e-12)


def test_Q_at_set_point_matches_errata():
    # ERRATA sec. 1: Q(xi*) ~ diag(0.40, 1.26, 1.26); consistent with sigma = 0.3
    f = feats(PAPER_XI_STAR_W_M, np.eye(3))
    np.testing.assert_allclose(np.diag(f.Q), [0.40, 1.26, 1.26], atol=0.006)
    assert np.max(np.abs(f.Q - np.diag(np.diag(f.Q)))) < 1e-12  # symmetric target
    assert f.lambda_min_Q > 0.3


@pytest.mark.parametrize("seed", range(8))
def test_Q0_symmetric_positive_definite(seed):
    xi, R = random_pose(np.random.default_rng(seed))
    f = feats(xi, R)
    np.testing.assert_allclose(f.Q0, f.Q0.T, atol=1e-14)
    assert np.linalg.eigvalsh(f.Q0)[0] > 0.0


@pytest.mark.parametrize("seed", range(10))
def test_dq_dt_finite_difference(seed):
    """dq/dt = -sk(Omega) q - Q W with W = V_B / l (eq. 7a, ERRATA sec. 1)."""
    rng = np.random.default_rng(100 + seed)
    xi, R = random_pose(rng)
    V_W = rng.normal(size=3)
    om = rng.normal(size=3) * 0.5
    l = image_length_scale(PAPER_MARKS_W_M)

    def q_at(s):
        return feats(xi + s * V_W, R @ exp_so3(s * om)).q

    fd = central_diff(q_at, H)
    f = feats(xi, R)
    W = R.T @ V_W / l
    model = -sk(om) @ f.q - f.Q @ W
    assert np.linalg.norm(fd - model) <= FD_REL * np.linalg.norm(model)


@pytest.mark.parametrize("seed", range(10))
def test_lemma3_d_Qx_dt_finite_difference(seed):
    """d(Qx)/dt = -sk(Omega) Q x + Q y + M1(x) W for dx/dt = -sk(Omega) x + y (eq. 53)."""
    rng = np.random.default_rng(200 + seed)
    xi, R = random_pose(rng)
    V_W = rng.normal(size=3)
    om = rng.normal(size=3) * 0.5
    x0 = rng.normal(size=3)
    y = rng.normal(size=3)
    l = image_length_scale(PAPER_MARKS_W_M)

    def Qx_at(s):
        f = feats(xi + s * V_W, R @ exp_so3(s * om))
        x = x0 + s * (-np.cross(om, x0) + y)
        return f.Q @ x

    fd = central_diff(Qx_at, H)
    f = feats(xi, R)
    W = R.T @ V_W / l
    model = -sk(om) @ f.Q @ x0 + f.Q @ y + M1(f, x0) @ W
    assert np.linalg.norm(fd - model) <= FD_REL * np.linalg.norm(model)


@pytest.mark.parametrize("n_marks", [3, 5, 8])
def test_any_number_of_coplanar_marks(n_marks):
    """N >= 3 marks on a circle of radius 0.5 m: L d = sqrt(area) and FD of dq/dt."""
    ang = np.linspace(0, 2 * np.pi, n_marks, endpoint=False) + 0.3
    marks = np.stack([np.zeros(n_marks), 0.5 * np.cos(ang), -3 + 0.5 * np.sin(ang)], axis=1)
    l = image_length_scale(marks)
    area = 0.5 * n_marks * 0.25 * np.sin(2 * np.pi / n_marks)
    assert l == pytest.approx(np.sqrt(area), rel=1e-12)
    rng = np.random.default_rng(n_marks)
    xi, R = random_pose(rng)
    f = feats(xi, R, marks)
    assert f.L * (-xi[0]) == pytest.approx(l, rel=1e-12)  # d = -xi_x for the plane x = 0
    V_W = rng.normal(size=3)
    fd = central_diff(lambda s: feats(xi + s * V_W, R, marks).q, H)
    model = -f.Q @ (R.T @ V_W / l)
    assert np.linalg.norm(fd - model) <= FD_REL * np.linalg.norm(model)


def test_mark_order_does_not_change_features():
    xi, R = random_pose(np.random.default_rng(7))
    p = bearings_from_points(PAPER_MARKS_W_M, xi, R)
    f1 = compute_features(p, R.T @ PAPER_ETA_W)
    f2 = compute_features(p[[2, 0, 3, 1]], R.T @ PAPER_ETA_W)
    np.testing.assert_allclose(f1.q, f2.q, atol=1e-14)
    assert pytest.approx(f2.L, rel=1e-14) == f1.L


def test_bad_input_is_refused_with_a_reason():
    xi, R = PAPER_XI_STAR_W_M, np.eye(3)
    p = bearings_from_points(PAPER_MARKS_W_M, xi, R)
    n = PAPER_ETA_W
    with pytest.raises(FeatureError, match="at least 3"):
        compute_features(p[:2], n)
    bad = p.copy()
    bad[1, 0] = np.nan
    with pytest.raises(FeatureError, match="NaN"):
        compute_features(bad, n)
    bad = p.copy()
    bad[1, 2] = np.inf
    with pytest.raises(FeatureError, match="NaN or inf"):
        compute_features(bad, n)
    # a mark behind the camera: flip one bearing
    bad = p.copy()
    bad[0] = -bad[0]
    with pytest.raises(FeatureError, match="behind the camera"):
        compute_features(bad, n)
    with pytest.raises(FeatureError, match="unit"):
        compute_features(2 * p, n)
    # collinear marks: zero image area
    line = np.array([[0.0, y, -3.0] for y in (-0.5, 0.0, 0.5)])
    with pytest.raises(FeatureError, match="degenerate"):
        compute_features(bearings_from_points(line, xi, R), n)
