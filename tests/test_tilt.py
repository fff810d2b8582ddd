"""The features' roll and pitch from the target (companion.ibvs.tilt; docs/derivation.md
section 8): the image's attitude fix is exact for coplanar marks at any pose, its noise
per axis is the view's (a forward camera's roll is the image's rotation), and in the
daemon's tick the frame's tilt follows the image, not a biased autopilot."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.daemon import lawrun
from companion.frames import R_WB_to_euler, euler_to_R_WB
from companion.ibvs.fix_noise import PRIOR_DIFFS
from companion.ibvs.heading import DesiredView, desired_bearings_W
from companion.ibvs.tilt import (
    AttitudeFix,
    TiltParams,
    TiltState,
    attitude_fix,
    fix_noise_gains,
    tilt_update,
)
from sim_bridge.simulate import load_scenario
from tests.lawrun_loop import session_params

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
REALISTIC = ROOT / "configs" / "realistic.yaml"


def _square(l_m: float, downward: bool) -> tuple[np.ndarray, np.ndarray]:
    h = l_m / 2.0
    c = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
    if downward:
        return np.c_[c, np.zeros(4)], np.array([0.0, 0.0, 1.0])
    return np.c_[np.zeros(4), c], np.array([1.0, 0.0, 0.0])


def _view(l_m: float, d_m: float, downward: bool) -> DesiredView:
    marks, eta = _square(l_m, downward)
    return DesiredView.of(desired_bearings_W(marks, -d_m * eta), eta)


@pytest.mark.parametrize("seed", range(4))
def test_the_fix_gives_the_exact_attitude_at_any_pose(seed: int) -> None:
    """Forward and downward, 4-8 marks on a convex polygon of random size, the vehicle
    anywhere in front (0.6 m std off the set point), any roll, pitch and yaw, the start
    up to 3 deg off on every axis (the daemon starts from the frame's tilt, which follows
    the truth to tenths of a degree, and this image's heading fix): the homography is
    exact and the Gauss-Newton steps converge quadratically, so the fix is to rounding
    (1e-9 rad: the weak axis of a far view loses digits to its conditioning). From 8 deg
    off, 2 of these 200 cases (a 1.8 m target 6.9 m away, a 0.37 m pad 7.8 m below: the
    weakest views) end in another solution."""
    rng = np.random.default_rng(seed)
    for k in range(50):
        n = int(rng.integers(4, 9))
        ang = np.sort(rng.uniform(0.0, 2 * np.pi, n))
        rad = rng.uniform(0.15, 1.0)
        if k % 2:
            marks = np.c_[rad * np.cos(ang), rad * np.sin(ang), np.zeros(n)]
            eta, xs = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -rng.uniform(1.5, 8)])
        else:
            marks = np.c_[np.zeros(n), rad * np.cos(ang), rad * np.sin(ang)]
            eta, xs = np.array([1.0, 0.0, 0.0]), np.array([-rng.uniform(1.5, 8), 0.0, 0.0])
        b = desired_bearings_W(marks, xs)
        xi = xs + rng.normal(0.0, 0.6, 3)
        r, p, y = rng.uniform(-0.4, 0.4, 3)
        pb = (marks - xi) @ euler_to_R_WB(r, p, y)
        pb /= np.linalg.norm(pb, axis=1, keepdims=True)
        start = tuple(np.array([r, p, y]) + rng.uniform(-0.0524, 0.0524, 3))
        f = attitude_fix(pb, b, eta, start)
        assert f.ok
        assert max(abs(f.roll_rad - r), abs(f.pitch_rad - p), abs(f.yaw_rad - y)) < 1e-9


def test_too_few_or_collinear_marks_give_no_fix() -> None:
    marks, eta = _square(1.0, False)
    b = desired_bearings_W(marks, -3.0 * eta)
    assert "needs 4" in attitude_fix(b[:3], b[:3], eta, (0.0, 0.0, 0.0)).reason
    line = np.c_[np.zeros(5), np.linspace(-0.5, 0.5, 5), np.zeros(5)]
    bl = desired_bearings_W(line, -3.0 * eta)
    assert "degenerate" in attitude_fix(bl, bl, eta, (0.0, 0.0, 0.0)).reason


def test_noise_gains_are_the_views_known_answers() -> None:
    """Roll of a forward camera and yaw of a downward one are the image's rotation about
    its axis: ``1 / (sin(theta) sqrt(N))`` for N marks at angle theta off the axis (2.18
    for the 1 m square at 3 m: the fit reaches the bound, to 1 %). A forward camera's
    pitch is seen through perspective only, as its yaw is (18.7, heading.fix_noise_gain's
    figure, to 1 %); a downward camera's roll and pitch are equal by symmetry."""
    g_r, g_p = fix_noise_gains(_view(1.0, 3.0, False))
    sin_t = math.sqrt(0.5) / math.sqrt(0.5 + 9.0)
    assert g_r == pytest.approx(1.0 / (sin_t * 2.0), rel=0.01)
    assert g_p == pytest.approx(18.7, rel=0.01)
    g8 = fix_noise_gains(_view(1.0, 8.0, False))
    assert g8[0] > 2.0 * g_r and g8[1] > 5.0 * g_p  # farther: weaker, pitch as (d / l)^2
    d_r, d_p = fix_noise_gains(_view(1.0, 2.0, True))
    assert d_r == pytest.approx(d_p, rel=1e-6)


P = TiltParams(1.0, math.radians(0.15), 5.0, math.radians(10.0), (1e-5, 4e-4))


def test_gains_follow_the_noise_and_the_filter_is_first_order() -> None:
    """``k = k_max min(1, ref^2 / var)`` per axis, ``var`` starting at the prior's (roll
    3.2e-3 rad per fix, pitch 0.02 rad) and averaging half the squared differences of
    consecutive fixes with the prior worth PRIOR_DIFFS of them (the n-th weighs
    ``1 / (n + PRIOR_DIFFS)``); fixes scattered by 1e-5 rad take the gains to k_max; the
    offset follows ``o += k dt (e - o)``; the same frame again gives no noise sample; an
    unusable fix or one beyond the limit leaves the offsets and says why."""
    s = TiltState.start(P)
    ref2 = math.radians(0.15) ** 2
    assert s.gains_1_s(P) == pytest.approx((ref2 / 1e-5, ref2 / 4e-4))
    o_r = o_p = 0.0
    var = [1e-5, 4e-4]
    d = 1e-5  # the fixes alternate by 2d: a sample of 2 d^2, far below the reference
    for i in range(30):
        er, ep = 0.01 + d * (-1) ** i, -0.02 - d * (-1) ** i  # image 0.01 / -0.02 rad off
        if i > 0:  # fix i brings difference i
            w = 1.0 / (i + PRIOR_DIFFS)
            var = [v + w * (2 * d * d - v) for v in var]
        k = [min(1.0, ref2 / v) for v in var]
        o_r += min(1.0, k[0] * 0.02) * (er - o_r)
        o_p += min(1.0, k[1] * 0.02) * (ep - o_p)
        s = tilt_update(s, 0.02, AttitudeFix(er + 0.1, ep + 0.2, 0.0), 0.1, 0.2, P)
        assert s.reason == "" and s.noise.n == i
        assert s.noise.var_rad2 == pytest.approx(var, rel=1e-9)
        assert s.offset_rad == pytest.approx((o_r, o_p), rel=1e-9, abs=1e-15)
    assert var[1] == pytest.approx(4e-4 * PRIOR_DIFFS / (29 + PRIOR_DIFFS), rel=0.01)
    assert s.gains_1_s(P)[0] == 1.0
    # the same frame again (the offset unchanged): fused, but no noise sample
    same = tilt_update(s, 0.02, AttitudeFix(er + 0.1, ep + 0.2, 0.0), 0.1, 0.2, P, False)
    assert same.noise.n == s.noise.n and same.noise.var_rad2 == s.noise.var_rad2
    far = AttitudeFix(0.1 + 0.2, 0.2, 0.0)
    s2 = tilt_update(s, 0.02, far, 0.1, 0.2, P)
    assert s2.offset_rad == s.offset_rad and "beyond 10.0 deg" in s2.reason
    bad = AttitudeFix(math.nan, math.nan, math.nan, "3 marks")
    s3 = tilt_update(s, 0.02, bad, 0.1, 0.2, P)
    assert s3.offset_rad == s.offset_rad and s3.reason == "3 marks"


def test_the_noise_estimate_finds_the_fixes_scatter() -> None:
    """Fixes scattered by white noise of 0.01 / 0.001 rad per axis: after 30 s the
    estimated per-fix variance is within 25 % of the true one (an EWMA of about 250
    effective differences of white noise, whose half-square has the noise's variance as
    its mean: about 9 % rms; the prior has long gone), and the gains follow: roll
    ``(ref / 0.01)^2``, pitch k_max."""
    rng = np.random.default_rng(0)
    s = TiltState.start(P)
    for _ in range(1500):
        e = rng.normal(0.0, (0.01, 0.001))
        s = tilt_update(s, 0.02, AttitudeFix(float(e[0]), float(e[1]), 0.0), 0.0, 0.0, P)
    assert s.noise.var_rad2[0] == pytest.approx(1e-4, rel=0.25)
    assert s.noise.var_rad2[1] == pytest.approx(1e-6, rel=0.25)
    k = s.gains_1_s(P)
    assert k[0] == pytest.approx(math.radians(0.15) ** 2 / 1e-4, rel=0.3) and k[1] == 1.0


def _tick(sp: lawrun.SessionParams, sess: lawrun.Session | None, inp: lawrun.TickInput
          ) -> tuple[lawrun.TickFeatures, lawrun.Session]:
    """One daemon tick: features, engage at the first, step, command."""
    f = lawrun.features(inp, sp, sess)
    if sess is None:
        sess = lawrun.start(sp, inp, f)
    out, fault, sess = lawrun.step(sp, sess, inp, f)
    assert out is not None, fault
    sess, _cmd = lawrun.command(sp, sess, inp, out)
    return f, sess


def _params(tilt_gain: float | None) -> lawrun.SessionParams:
    sc = load_scenario(REALISTIC, {} if tilt_gain is None else
                       {"heading.tilt_gain_1_s": tilt_gain})
    return session_params(sc.controller)


def test_the_frames_tilt_follows_the_target_not_a_biased_autopilot() -> None:
    """The realistic scene's view, a still vehicle at the set point whose autopilot
    reports roll 1 deg and pitch 0.5 deg off the truth, the marks out of the view's
    order: the frame's offsets follow each axis' filter from 0, at the shipped defaults
    (the rule's first-order gain, or the information-weighted start's where larger:
    tests/test_tilt_start.py). The gains start at the prior's (roll ``10 (0.05 deg / (2.18 x 1e-3
    rad))^2`` = 1.6 1/s, pitch 0.02 1/s) and rise as the fixes show their scatter (1e-4
    rad of bearing noise: 0.013 / 0.11 deg per fix; the prior's weight falls as
    ``3 / (n + 3)``, so roll is at k_max 10 1/s within a second and pitch passes 1 1/s
    after about 5 s): after 8 s the frame's roll and pitch are within 0.03 deg of the
    truth (the filter's remainder is below 0.01 deg, the rest is margin for the bearing
    noise). With ``tilt_gain_1_s: 0`` they stay the autopilot's."""
    rng = np.random.default_rng(3)
    results = {}
    for gain in (None, 0.0):  # the defaults, and off
        sp = _params(gain)
        c = sp.controller
        g = sp.heading_gains
        assert g is not None and (g.tilt is None) == (gain == 0.0)
        if g.tilt is not None:
            assert g.tilt.gain_max_1_s == 10.0
            assert TiltState.start(g.tilt).gains_1_s(g.tilt) == pytest.approx(
                (10.0 * (math.radians(0.05) / 2.18e-3) ** 2,
                 10.0 * (math.radians(0.05) / 18.7e-3) ** 2), rel=0.02)
        marks = np.asarray(c.desired.marks_W_m, dtype=float)
        xs = np.asarray(c.desired.xi_star_W_m, dtype=float)
        roll, pitch, yaw = 0.01, -0.02, 0.05
        d = (marks - xs)[[2, 0, 3, 1]]  # the marks in another order than the view's
        sess = None
        for i in range(401):
            b = (d / np.linalg.norm(d, axis=1, keepdims=True)) @ euler_to_R_WB(roll, pitch, yaw)
            b = b + rng.normal(0.0, 1e-4, b.shape)
            b = b / np.linalg.norm(b, axis=1, keepdims=True)
            rpy = (roll + math.radians(1.0), pitch + math.radians(0.5), yaw)
            inp = lawrun.TickInput(lawrun.tick_time_s(2.0 + 0.02 * i), rpy, (0.0, 0.0, 0.0),
                                   lawrun.f32(b), 0.36, i == 0)
            f, sess = _tick(sp, sess, inp)
        assert f.heading is not None
        results[gain] = (R_WB_to_euler(f.R_WB), f.heading.tilt_offset_rad)
        # the heading's gain follows its fixes' noise too (0.1 deg per fix here, 10
        # times sharper than the prior's: k_p 0.2 (20 x 1e-3 / 1.9e-3)^0.5 = 0.65)
        hn = f.heading.noise
        assert hn is not None and hn.n > 300
        assert g.scaled(hn)[0] == pytest.approx(0.65, rel=0.15)
    (r1, p1, _), _off = results[None]
    assert abs(math.degrees(r1 - roll)) < 0.03 and abs(math.degrees(p1 - pitch)) < 0.03
    (r0, p0, _), off0 = results[0.0]
    assert off0 == (0.0, 0.0) and math.degrees(r0 - roll) == pytest.approx(1.0, abs=1e-4)
    assert math.degrees(p0 - pitch) == pytest.approx(0.5, abs=1e-4)


def test_tilt_configuration_is_validated() -> None:
    from companion.config import HeadingConfig
    for bad in ({"tilt_gain_1_s": -1.0}, {"tilt_gain_1_s": 11.0},
                {"tilt_noise_ref_deg": 0.0}, {"noise_window_s": 0.0},
                {"prior_bearing_noise_rad": 0.0}, {"max_tilt_offset_deg": 0.0},
                {"correction_gain_max_1_s": 0.1},
                {"max_tilt_offset_deg": 45.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            HeadingConfig(**bad)
    # three marks: the heading from the target, roll and pitch from the autopilot
    v3 = DesiredView.of(desired_bearings_W(np.array([[0, -0.5, 0], [0, 0.5, 0], [0, 0, 0.5]]),
                                           np.array([-3.0, 0, 0])), np.array([1.0, 0, 0]))
    assert HeadingConfig().gains(v3).tilt is None
    assert replace(HeadingConfig(), tilt_gain_1_s=0.0).gains(_view(1.0, 3.0, False)).tilt is None
    p = HeadingConfig().gains(_view(1.0, 3.0, False)).tilt
    assert p is not None and p.prior_var_rad2 == pytest.approx(
        tuple((1e-3 * g) ** 2 for g in fix_noise_gains(_view(1.0, 3.0, False))))


def test_a_log_from_before_the_tilt_replays_with_the_autopilots_tilt() -> None:
    """The config record round-trips the tilt's settings; a record whose heading has no
    ``tilt_gain_1_s`` (written before it) is read with the tilt off, as it flew."""
    import json

    sp = _params(None)
    text = lawrun.params_json(sp, 0.2)
    back = lawrun.params_from_json(text, "x")
    assert back.heading_gains is not None and back.heading_gains.tilt == sp.heading_gains.tilt
    d = json.loads(text)
    for k in [k for k in d["controller"]["heading"] if "tilt" in k]:
        del d["controller"]["heading"][k]
    old = lawrun.params_from_json(json.dumps(d), "x")
    assert old.controller.heading.source == "target"
    assert old.heading_gains is not None and old.heading_gains.tilt is None


def test_a_frame_seen_again_gives_no_noise_sample() -> None:
    """Ticks at 50 Hz over a 25 Hz camera: every other tick sees the last frame again
    (its capture time unchanged: the age grown by the tick). The noise estimates of the
    heading and of the tilt count each new frame once (a repeated frame's offset and
    innovation hardly change, and counted it would halve the estimated noise)."""
    sp = _params(None)
    c = sp.controller
    marks = np.asarray(c.desired.marks_W_m, dtype=float)
    d = marks - np.asarray(c.desired.xi_star_W_m, dtype=float)
    rng = np.random.default_rng(4)
    sess, f = None, None
    b = None
    for i in range(101):
        if i % 2 == 0:  # a new frame, captured at this tick
            b = d / np.linalg.norm(d, axis=1, keepdims=True) + rng.normal(0.0, 1e-3, d.shape)
            b = b / np.linalg.norm(b, axis=1, keepdims=True)
        inp = lawrun.TickInput(lawrun.tick_time_s(2.0 + 0.02 * i), (0.0, 0.0, 0.0),
                               (0.0, 0.0, 0.0), lawrun.f32(b), 0.36, i == 0,
                               0.0 if i % 2 == 0 else 0.02)
        f, sess = _tick(sp, sess, inp)
    assert f is not None and f.heading is not None and f.heading.tilt is not None
    assert f.heading.noise is not None and f.heading.noise.n == 50 - 1  # 51 frames
    assert f.heading.tilt.noise.n == 50


def test_the_compiled_fix_equals_plain_python_bit_for_bit(tmp_path) -> None:
    """The attitude fix's kernel compiled by numba and run as plain Python (COMPANION_JIT=0,
    a subprocess) give the same bits on noisy scenes (2e-3 rad of bearing noise, starts 3
    deg off): a log replays the same on either install."""
    import os
    import subprocess
    import sys

    from companion.ibvs.law_kernels import compile_all
    from companion.jit import jit_enabled

    if not jit_enabled():
        pytest.skip("numba is not installed, or COMPANION_JIT=0: nothing compiled to check")
    assert compile_all()
    rng = np.random.default_rng(7)
    cases = []
    for _ in range(40):
        marks, eta = _square(rng.uniform(0.4, 2.0), bool(rng.integers(2)))
        xs = -rng.uniform(2.0, 6.0) * eta
        b = desired_bearings_W(marks, xs)
        rpy = rng.uniform(-0.3, 0.3, 3)
        pb = (marks - (xs + rng.normal(0.0, 0.3, 3))) @ euler_to_R_WB(*rpy)
        pb = pb / np.linalg.norm(pb, axis=1, keepdims=True) + rng.normal(0.0, 2e-3, pb.shape)
        pb = pb / np.linalg.norm(pb, axis=1, keepdims=True)
        cases.append((pb, b, eta, rpy + rng.uniform(-0.05, 0.05, 3)))
    compiled = np.array([[f.roll_rad, f.pitch_rad, f.yaw_rad] for f in
                         (attitude_fix(p, b, e, tuple(s)) for p, b, e, s in cases)])
    np.savez(tmp_path / "in.npz", p=np.array([c[0] for c in cases]),
             b=np.array([c[1] for c in cases]), eta=np.array([c[2] for c in cases]),
             s=np.array([c[3] for c in cases]))
    code = (
        "import numpy as np, sys\n"
        "from companion.ibvs.law_kernels import compile_all\n"
        "from companion.ibvs.tilt import attitude_fix\n"
        "assert not compile_all()\n"
        "d = np.load(sys.argv[1])\n"
        "out = [[f.roll_rad, f.pitch_rad, f.yaw_rad] for f in (attitude_fix(p, b, e, tuple(s))\n"
        "       for p, b, e, s in zip(d['p'], d['b'], d['eta'], d['s']))]\n"
        "np.save(sys.argv[2], np.array(out))\n")
    root = str(ROOT)
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "in.npz"),
                        str(tmp_path / "out.npy")],
                       env=dict(os.environ, COMPANION_JIT="0", PYTHONPATH=root),
                       capture_output=True, text=True, timeout=120, cwd=root)
    assert r.returncode == 0, r.stderr
    plain = np.load(tmp_path / "out.npy")
    assert np.isfinite(compiled).all()
    assert np.array_equal(compiled, plain)
