"""The compass-free heading (companion.ibvs.heading): the image fix against scenes with a
known yaw, its precision against the Cramer-Rao bound, the cases without a fix, and the
gyro fusion's known responses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.frames import euler_to_R_WB, rot_z
from companion.ibvs.heading import (
    DesiredView,
    HeadingGains,
    desired_bearings_W,
    heading_fix,
    heading_start,
    heading_update,
)

FWD_ETA = np.array([1.0, 0.0, 0.0])  # a vertical target on x = 0, seen from x < 0
DOWN_ETA = np.array([0.0, 0.0, 1.0])  # a pad on the ground z = 0, seen from above


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _marks(rng: np.random.Generator, n: int, camera: str, size_m: float) -> np.ndarray:
    """N marks in convex position (on an ellipse, random angles) on the target plane."""
    ang = np.sort(rng.uniform(0.0, 2.0 * np.pi, n))
    while np.min(np.diff(np.r_[ang, ang[0] + 2.0 * np.pi])) < 0.5 / n:
        ang = np.sort(rng.uniform(0.0, 2.0 * np.pi, n))
    u = 0.5 * size_m * np.cos(ang)
    v = 0.5 * size_m * rng.uniform(0.6, 1.0) * np.sin(ang)
    c, s = math.cos(rng.uniform(0, np.pi)), math.sin(rng.uniform(0, np.pi))
    u, v = c * u - s * v, s * u + c * v
    if camera == "forward":
        return np.stack([np.zeros(n), u, -3.0 + v], axis=1)
    return np.stack([u, v, np.zeros(n)], axis=1)


def _pose(rng: np.random.Generator, camera: str, dist_m: float) -> np.ndarray:
    if camera == "forward":
        return np.array([-dist_m, rng.uniform(-0.6, 0.6) * dist_m,
                         -3.0 + rng.uniform(-0.4, 0.4) * dist_m])
    return np.array([rng.uniform(-0.5, 0.5) * dist_m, rng.uniform(-0.5, 0.5) * dist_m,
                     -dist_m])


def _bearings(marks: np.ndarray, xi: np.ndarray, R_WB: np.ndarray) -> np.ndarray:
    d = marks - xi
    return (d / np.linalg.norm(d, axis=1, keepdims=True)) @ R_WB


@pytest.mark.parametrize("camera", ["forward", "downward"])
@pytest.mark.parametrize("n", [3, 4, 5, 8])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fix_gives_the_exact_yaw_of_a_rotated_scene(camera: str, n: int, seed: int) -> None:
    """Any target size, any pose in front of the target, any roll/pitch and yaw, marks in
    any order: the fix is the true yaw (to the solver's rounding, 1e-7 rad) and the only
    cyclic match that fits (these targets have no symmetry)."""
    rng = np.random.default_rng(100 * seed + n)
    eta = FWD_ETA if camera == "forward" else DOWN_ETA
    for _ in range(5):
        size = rng.uniform(0.3, 2.0)
        marks = _marks(rng, n, camera, size)
        xi_star = _pose(rng, camera, rng.uniform(1.5, 8.0) * size)
        view = DesiredView.of(desired_bearings_W(marks, xi_star), eta)
        xi = _pose(rng, camera, rng.uniform(1.0, 8.0) * size)
        roll, pitch, yaw = rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-3.1, 3.1)
        p = _bearings(marks, xi, euler_to_R_WB(roll, pitch, yaw))[rng.permutation(n)]
        fix = heading_fix(p, roll, pitch, view, yaw + rng.uniform(-1.0, 1.0), 0.1)
        assert fix.ok, fix.reason
        assert abs(_wrap(fix.yaw_rad - yaw)) < 1e-7
        assert fix.n_fits == 1 and fix.residual_rad < 1e-6


def test_a_symmetric_pad_is_ambiguous_by_its_symmetry_and_the_prior_resolves_it() -> None:
    """A square pad under a downward camera fits at yaw + k 90 deg: all four are reported
    (n_fits), the one nearest the prior is taken, so a prior within 45 deg is enough."""
    pad = np.array([[0.5, 0.5, 0.0], [-0.5, 0.5, 0.0], [-0.5, -0.5, 0.0], [0.5, -0.5, 0.0]])
    view = DesiredView.of(desired_bearings_W(pad, np.array([0.0, 0.0, -2.0])), DOWN_ETA)
    p = _bearings(pad, np.array([0.4, -0.3, -2.5]), euler_to_R_WB(0.05, -0.04, 0.7))
    for prior_err_deg, expect_deg in ((0.0, 0.0), (40.0, 0.0), (-44.0, 0.0), (50.0, 90.0),
                                      (-140.0, -180.0)):
        fix = heading_fix(p, 0.05, -0.04, view, 0.7 + math.radians(prior_err_deg), 0.1)
        assert fix.n_fits == 4
        assert abs(_wrap(fix.yaw_rad - 0.7 - math.radians(expect_deg))) < 1e-7


def test_the_view_from_behind_the_plane_is_not_a_fit() -> None:
    """A forward square also fits, as an algebraic solution, turned by 180 deg with the
    camera behind the plane: refused (the target's front side must face the camera)."""
    sq = np.array([[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]])
    view = DesiredView.of(desired_bearings_W(sq, np.array([-3.0, 0.0, -3.0])), FWD_ETA)
    p = _bearings(sq, np.array([-4.5, -2.0, -4.0]), euler_to_R_WB(0.05, 0.02, 0.3))
    fix = heading_fix(p, 0.05, 0.02, view, 0.3 + math.pi, 0.1)  # prior at the flipped one
    assert fix.n_fits == 1 and abs(fix.yaw_rad - 0.3) < 1e-7


def _crb_yaw(marks: np.ndarray, eta: np.ndarray, xi: np.ndarray, sigma: float) -> float:
    """Cramer-Rao bound of the yaw from N bearings with isotropic noise ``sigma`` (rad):
    parameters yaw and the homography's translation, numerical Jacobian (independent of
    the estimator's algebra)."""
    b = desired_bearings_W(marks, xi)
    a = b @ eta

    def model(th: np.ndarray) -> np.ndarray:
        v = (b + a[:, None] * th[1:]) @ rot_z(-th[0]).T
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    J = np.stack([(model(np.eye(4)[j] * 1e-6) - model(-np.eye(4)[j] * 1e-6)) / 2e-6
                  for j in range(4)], axis=-1)
    F = np.einsum("nci,ncj->ij", J, J) / sigma**2
    return float(np.sqrt(np.linalg.inv(F)[0, 0]))


@pytest.mark.parametrize("camera", ["forward", "downward"])
def test_fix_under_noise_is_unbiased_and_reaches_the_cramer_rao_bound(camera: str) -> None:
    """1e-3 rad bearing noise on the paper's square (forward, 3 m) and on a 1 m pad (2 m
    below): 400 fixes at the set point have a std within 15 % of the Cramer-Rao bound
    (the std of 400 samples is known to +-3.5 %, 1 sigma) and a mean within 0.15 std of
    the truth (0.05 std is one sigma of the mean: 3 sigma). Figures: 1.07 deg forward
    (the keystone: a yaw and a lateral offset differ only by perspective), 0.086 deg
    downward."""
    rng = np.random.default_rng(7)
    if camera == "forward":
        marks = np.array([[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5],
                          [0.0, 0.5, -2.5]])
        eta, xi = FWD_ETA, np.array([-3.0, 0.0, -3.0])
    else:
        marks = np.array([[0.5, 0.5, 0.0], [-0.5, 0.4, 0.0], [-0.5, -0.5, 0.0],
                          [0.6, -0.5, 0.0]])
        eta, xi = DOWN_ETA, np.array([0.0, 0.0, -2.0])
    view = DesiredView.of(desired_bearings_W(marks, xi), eta)
    p0 = _bearings(marks, xi, np.eye(3))
    errs = []
    for _ in range(400):
        p = p0 + 1e-3 * rng.standard_normal(p0.shape)
        p /= np.linalg.norm(p, axis=1, keepdims=True)
        fix = heading_fix(p, 0.0, 0.0, view, 0.0, 0.1)
        assert fix.ok
        errs.append(fix.yaw_rad)
    crb = _crb_yaw(marks, eta, xi, 1e-3)
    std = float(np.std(errs))
    assert 0.85 * crb < std < 1.15 * crb, (std, crb)
    assert abs(float(np.mean(errs))) < 0.15 * std


def test_no_fix_when_the_image_cannot_give_one() -> None:
    sq = np.array([[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]])
    xi = np.array([-3.0, 0.0, -3.0])
    view = DesiredView.of(desired_bearings_W(sq, xi), FWD_ETA)
    p = _bearings(sq, xi, np.eye(3))
    fix = heading_fix(p[:3], 0.0, 0.0, view, 0.0, 0.1)  # a mark missing
    assert not fix.ok and "3 marks seen, the desired image has 4" in fix.reason
    other = np.array([[0.0, 0.9, -3.5], [0.0, -0.5, -3.1], [0.0, -0.2, -2.5], [0.0, 0.5, -2.2]])
    fix = heading_fix(_bearings(other, xi, np.eye(3)), 0.0, 0.0, view, 0.0, 0.1)
    assert not fix.ok and "does not match the desired one" in fix.reason
    with pytest.raises(ValueError, match="shape"):
        DesiredView.of(desired_bearings_W(sq[:2], xi), FWD_ETA)
    with pytest.raises(ValueError, match="does not point at the target plane"):
        DesiredView.of(desired_bearings_W(sq, xi), -FWD_ETA)


# ------------------------------------------------------------------------------ fusion
G = HeadingGains(correction_gain_1_s=0.2, bias_gain_1_s2=0.01, max_misfit=0.1)


def _run(yaw_true, gyro_r, fix_of, t_end: float, e0: float = 0.0, dt: float = 0.02,
         n0: int = 1):
    """Filter a scene of true yaw ``yaw_true(t)`` and gyro yaw rate ``gyro_r(t)`` with
    image fixes ``fix_of(t, yaw)``, from a first fix ``e0`` off counted as ``n0`` fixes
    (large: a running filter, past its start); returns times, estimate errors and bias
    estimates."""
    from dataclasses import replace

    from companion.ibvs.heading import HeadingFix

    s = heading_start(0.0, 0.0, 0.0, np.array([0.0, 0.0, gyro_r(0.0)]),
                      HeadingFix(yaw_true(0.0) + e0, 0.0, 1))
    s = replace(s, n_fixes=n0)
    out = []
    for k in range(1, round(t_end / dt) + 1):
        t = k * dt
        s = heading_update(s, t, 0.0, 0.0, np.array([0.0, 0.0, gyro_r(t)]),
                           fix_of(t, yaw_true(t)), G)
        out.append((t, _wrap(s.yaw_rad - yaw_true(t)), s.gyro_bias_rad_s))
    return np.array(out)


def test_fusion_error_decays_as_the_critically_damped_filter() -> None:
    """Exact fixes, an initial error e0: psi~(t) = e0 (1 - k t / 2) exp(-k t / 2) for
    k_i = k^2 / 4 (the filter's error dynamics, module docstring); the 50 Hz filter
    follows it to 1 % of e0."""
    from companion.ibvs.heading import HeadingFix

    e0 = 0.1
    r = _run(lambda t: 0.3, lambda t: 0.0, lambda t, y: HeadingFix(y, 0.0, 1), 60.0, e0=e0,
             n0=10**9)
    a = 0.5 * G.correction_gain_1_s
    expect = e0 * (1.0 - a * r[:, 0]) * np.exp(-a * r[:, 0])
    assert np.max(np.abs(r[:, 1] - expect)) < 0.01 * e0


def test_fusion_starts_as_the_running_mean_of_the_fixes() -> None:
    """From its first fix (``e0`` off, the others exact) the estimate is the mean of the
    fixes so far: the error after the n-th fix is ``e0 / n`` while ``1 / n > k_p dt``
    (n < 250 at 0.2 1/s and 50 Hz), to 1 % of e0 (the bias estimate's coupling:
    ``k_i dt sum(e)`` ~ 1e-3 e0 rad/s over 5 s); then the filter's own gain: 1 / (k_p t)
    falls no further than the filter (e0 / 250 at the switch, below 2e-3 e0 at 60 s)."""
    from companion.ibvs.heading import HeadingFix

    e0 = 0.1
    r = _run(lambda t: 0.3, lambda t: 0.0, lambda t, y: HeadingFix(y, 0.0, 1), 60.0, e0=e0)
    n = np.arange(2, 2 + len(r))
    start = n < 250
    assert np.max(np.abs(r[start, 1] - e0 / n[start])) < 0.01 * e0
    assert abs(r[-1, 1]) < 2e-3 * e0


def test_fusion_rejects_a_gyro_bias_and_bridges_missing_fixes() -> None:
    """A vehicle yawing at 0.2 rad/s, the gyro 0.01 rad/s off, fixes with 1 deg noise of
    which 60 % are missing (not usable): the bias estimate converges to the gyro's bias
    (within 5 %) and the heading error stays small (rms < 0.3 deg over the last 60 s:
    1 deg fixes averaged by the 5 s filter), with no steady offset (|mean| < 0.1 deg)."""
    from companion.ibvs.heading import HeadingFix

    rng = np.random.default_rng(3)

    def fix(t: float, y: float) -> HeadingFix:
        if rng.uniform() < 0.6:
            return HeadingFix(math.nan, math.nan, 0, "target not seen")
        return HeadingFix(_wrap(y + math.radians(1.0) * rng.standard_normal()), 1e-3, 1)

    r = _run(lambda t: _wrap(0.2 * t), lambda t: 0.2 + 0.01, fix, 240.0)
    last = r[r[:, 0] > 180.0]
    assert abs(float(np.mean(last[:, 2])) - 0.01) < 0.05 * 0.01
    assert math.degrees(float(np.sqrt(np.mean(last[:, 1] ** 2)))) < 0.3
    assert abs(math.degrees(float(np.mean(last[:, 1])))) < 0.1


# ------------------------------------------------------- the gains follow the fix's noise
def _square_view(camera: str, size_m: float, dist_m: float) -> DesiredView:
    h = 0.5 * size_m
    if camera == "forward":
        marks = np.array([[0.0, u, -3.0 + v] for u, v in ((h, -h), (-h, -h), (-h, h), (h, h))])
        xi, eta = np.array([-dist_m, 0.0, -3.0]), FWD_ETA
    else:
        marks = np.array([[u, v, 0.0] for u, v in ((h, -h), (-h, -h), (-h, h), (h, h))])
        xi, eta = np.array([0.0, 0.0, -dist_m]), DOWN_ETA
    return DesiredView.of(desired_bearings_W(marks, xi), eta)


@pytest.mark.parametrize("camera,size_m,dist_m", [("forward", 1.0, 3.0), ("forward", 1.0, 8.0),
                                                  ("downward", 1.0, 2.0)])
def test_fix_noise_gain_is_the_monte_carlo_spread_of_the_fix(camera, size_m, dist_m) -> None:
    """``fix_noise_gain`` against 4000 fixes of the desired image with 1e-4 rad of
    independent noise on each bearing component (small enough to stay linear): the std of
    the fix / 1e-4 within 5 % (the Monte Carlo std's own error is 1.1 %, 1 sigma)."""
    from companion.ibvs.heading import fix_noise_gain, view_basis

    view = _square_view(camera, size_m, dist_m)
    g = fix_noise_gain(view)
    rng = np.random.default_rng(7)
    sig = 1e-4
    psi = []
    for _ in range(4000):
        p = view.b_W.copy()
        for i in range(view.n_marks):
            e1, e2, _m = view_basis(p[i:i + 1])
            p[i] += sig * (rng.standard_normal() * e1 + rng.standard_normal() * e2)
        psi.append(heading_fix(p, 0.0, 0.0, view, 0.0, 0.5).yaw_rad)
    assert np.std(psi) / sig == pytest.approx(g, rel=0.05)


def test_fix_noise_gain_of_a_pad_below_is_the_rotation_of_its_image() -> None:
    """Closed form for a downward camera above a square pad's centre: the heading is the
    image's rotation, each mark's tangential noise moves it by ``sigma / sin(theta)``, so
    the gain is ``1 / (sin(theta) sqrt(N))`` (1 m pad, 2 m: tan(theta) = 0.354, 1.50; to
    1e-6, the central difference's error). The forward camera's keystone is far weaker
    and falls about as the target's angular size squared: 3 m -> 8 m multiplies the gain
    by 6.87 ((8/3)^2 = 7.1)."""
    from companion.ibvs.heading import fix_noise_gain

    th = math.atan(math.sqrt(0.5) / 2.0)
    want = 1.0 / (math.sin(th) * 2.0)
    got = fix_noise_gain(_square_view("downward", 1.0, 2.0))
    assert got == pytest.approx(want, rel=1e-6)
    r = fix_noise_gain(_square_view("forward", 1.0, 8.0)) / \
        fix_noise_gain(_square_view("forward", 1.0, 3.0))
    assert 6.5 < r < 8.0


def test_the_filter_gains_shrink_as_the_square_root_of_the_fix_noise_beyond_the_ref() -> None:
    """Up to the reference the gains stay; at 4x the reference k_p halves and k_i drops
    by 4 (the damping ratio kept); a non-finite noise gain is refused by name. Through
    the config with fixed gains and the square-root rule (exponent 0.5, the default): a
    1 m square from 3 m (gain 18.7 < 20) keeps 0.2 / 0.01;
    from 8 m (128.7) gets 0.0788 / 0.00155. With the gains following the estimated fix
    noise, its prior (the view's gain x 1e-3 rad) gives the same at 8 m, 0.2 (20 /
    18.7)^0.5 at 3 m, and a fix 100 times sharper the cap, 1.0 / 0.25. Exponent 1 (the
    white-noise optimum, for use with the gyro's bias from the autopilot's heading):
    0.2 x 20 / 128.75 = 0.0311 at 8 m."""
    from companion.config import HeadingConfig

    g = HeadingGains(0.2, 0.01, 0.1)
    assert g.for_fix_noise(15.0, 20.0, 0.5) == g
    h = g.for_fix_noise(80.0, 20.0, 0.5)
    assert (h.correction_gain_1_s, h.bias_gain_1_s2) == pytest.approx((0.1, 0.0025))
    assert h.max_misfit == 0.1
    with pytest.raises(ValueError, match="fix noise gain nan"):
        g.for_fix_noise(math.nan, 20.0, 0.5)
    cfg = HeadingConfig(fix_noise_adaptive=False, fix_noise_exponent=0.5)
    near = cfg.gains(_square_view("forward", 1.0, 3.0))
    far = cfg.gains(_square_view("forward", 1.0, 8.0))
    assert (near.correction_gain_1_s, near.bias_gain_1_s2) == (0.2, 0.01)
    assert far.correction_gain_1_s == pytest.approx(0.2 * math.sqrt(20.0 / 128.75), rel=1e-3)
    assert far.bias_gain_1_s2 == pytest.approx(far.correction_gain_1_s**2 / 4.0, rel=1e-9)
    from companion.ibvs.fix_noise import FixNoise

    for d_m, k_p in ((8.0, far.correction_gain_1_s), (3.0, 0.2 * math.sqrt(20.0 / 18.75))):
        ga = HeadingConfig(fix_noise_exponent=0.5).gains(_square_view("forward", 1.0, d_m))
        kp, ki = ga.scaled(FixNoise((ga.prior_var_rad2,)))
        assert kp == pytest.approx(k_p, rel=1e-3) and ki == pytest.approx(kp**2 / 4.0)
    sharp = ga.scaled(FixNoise((ga.prior_var_rad2 * 1e-4,)))
    assert sharp == pytest.approx((1.0, 0.25))
    assert HeadingConfig().fix_noise_exponent == 0.5
    gd = HeadingConfig(fix_noise_exponent=1.0).gains(_square_view("forward", 1.0, 8.0))
    kp, ki = gd.scaled(FixNoise((gd.prior_var_rad2,)))
    assert kp == pytest.approx(0.2 * 20.0 / 128.75, rel=1e-3) and ki == pytest.approx(kp**2 / 4)
    with pytest.raises(ValueError, match="fix_noise_gain_ref"):
        HeadingConfig(fix_noise_gain_ref=0.0)
