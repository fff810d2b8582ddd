"""The gyro's yaw-rate bias from the autopilot's heading (companion.ibvs.yaw_bias,
docs/derivation.md section 8): the autopilot's yaw increments against the gyro's, a
time-weighted mean against a zero prior then a low-pass, resets and garbage left out;
in the heading filter it removes a gyro bias the image would learn only slowly."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from companion.config import HeadingConfig
from companion.daemon import lawrun
from companion.ibvs.heading import HeadingFix, HeadingGains, heading_start, heading_update
from companion.ibvs.yaw_bias import JITTER_RAD, PRIOR_S, AutopilotBias
from sim_bridge.scenes import BOUND_120_M, Scene, fly, scenario_dict
from tests.lawrun_loop import session_params

DT = 0.02
MAXB = 0.05
#: the option as docs/derivation.md section 8 gives it
ON = {"heading.autopilot_bias_time_s": 120.0, "heading.fix_noise_exponent": 1.0}


def _flight(n: int, bias: float, seed: int, offset_rad: float = 0.3,
            jump_at: int | None = None) -> tuple[AutopilotBias, list[float], list[float]]:
    """``n`` ticks of a yawing vehicle: the gyro's increments ``(rate + bias) dt`` plus
    white noise, the autopilot's yaw the truth plus ``offset_rad`` (and 10 deg more from
    tick ``jump_at``: a reset); the estimate, the gyro and autopilot increments."""
    rng = np.random.default_rng(seed)
    s = AutopilotBias(yaw_prev_rad=offset_rad)
    yaw, g_inc, a_inc = 0.0, [], []
    for k in range(1, n + 1):
        rate = 0.3 * math.sin(0.01 * k)
        yaw_new = yaw + rate * DT
        gi = (rate + bias) * DT + 2e-3 * DT * rng.standard_normal()
        jump = math.radians(10.0) if jump_at is not None and k >= jump_at else 0.0
        ap = math.remainder(yaw_new + offset_rad + jump, 2 * math.pi)
        g_inc.append(gi)
        a_inc.append(yaw_new - yaw)
        s = s.update(DT, gi, ap, 30.0, MAXB)
        yaw = yaw_new
    return s, g_inc, a_inc


@pytest.mark.parametrize("seed", range(3))
def test_the_start_is_the_time_weighted_mean_against_the_zero_prior(seed: int) -> None:
    """Until ``dt / time_s`` is the larger weight (``sum dt + PRIOR_S = time_s``: 25 s
    here) the estimate is exactly ``sum (gyro - autopilot) / (sum dt + PRIOR_S)``
    (to 1e-12 relative: the recursion's rounding over 1000 steps); the autopilot's
    constant offset (0.3 rad) does not enter."""
    s, g, a = _flight(1000, 0.004, seed)
    want = sum(gi - ai for gi, ai in zip(g, a, strict=True)) / (1000 * DT + PRIOR_S)
    assert s.bias_rad_s == pytest.approx(want, rel=1e-12)
    assert s.time_s == pytest.approx(1000 * DT) and s.left_out == 0
    s2, _, _ = _flight(1000, 0.004, seed, offset_rad=-1.1)
    assert s2.bias_rad_s == pytest.approx(s.bias_rad_s, abs=1e-12)


def test_it_converges_to_the_gyro_bias_and_leaves_resets_out() -> None:
    """Over 200 s a bias of 0.004 rad/s is found within 1.5e-4 rad/s (4 sd: the gyro's
    white noise, 2e-3 rad/s per tick, low-passed at 30 s leaves 2e-3 sqrt(0.02 / 60) =
    3.7e-5 rad/s; the prior's weight has decayed to exp(-170 / 30)). A 10 deg reset of
    the autopilot's yaw at 60 s is one tick left out and counted, and the estimate is
    then the same as without it to 1e-6 rad/s (one tick's sample of 1e4 missing); and
    a bias that stops is forgotten at the low-pass's pace."""
    s, _, _ = _flight(10000, 0.004, 0)
    assert abs(s.bias_rad_s - 0.004) < 1.5e-4 and s.left_out == 0
    r, _, _ = _flight(10000, 0.004, 0, jump_at=3000)
    assert r.left_out == 1 and abs(r.bias_rad_s - s.bias_rad_s) < 1e-6
    # past the start it is a low-pass, not a mean of all time: the bias gone after
    # 100 s is forgotten within 150 s to 0.004 exp(-5) = 3e-5 (+ the noise's 4 sd),
    # where the mean of the whole flight would still hold 0.004 x 100 / 250 = 1.6e-3
    b = _flight(5000, 0.004, 1)[0]
    yaw = b.yaw_prev_rad
    for _ in range(7500):  # 150 s: the gyro now unbiased, the vehicle still
        b = b.update(DT, 0.0, yaw, 30.0, MAXB)
    assert abs(b.bias_rad_s) < 3e-5 + 1.5e-4


def test_a_sample_beyond_the_gate_or_a_bad_yaw_changes_nothing() -> None:
    """The gate is the projection's bias over the tick plus the jitter allowance; a
    difference just inside it is a sample, just outside it is not; a non-finite yaw
    leaves the estimate and its anchor; no interval (dt 0) gives no sample."""
    gate = MAXB * DT + JITTER_RAD
    s0 = AutopilotBias(yaw_prev_rad=0.0)
    inside = s0.update(DT, 0.99 * gate, 0.0, 30.0, MAXB)
    assert inside.left_out == 0 and inside.time_s == DT and inside.bias_rad_s > 0.0
    outside = s0.update(DT, 1.01 * gate, 0.0, 30.0, MAXB)
    assert (outside.left_out, outside.time_s, outside.bias_rad_s) == (1, 0.0, 0.0)
    assert s0.update(DT, 0.0, math.nan, 30.0, MAXB) == s0
    assert s0.update(0.0, 0.0, 0.5, 30.0, MAXB) == AutopilotBias(yaw_prev_rad=0.5)


def _fix(yaw: float, ok: bool) -> HeadingFix:
    return HeadingFix(yaw if ok else math.nan, 0.0 if ok else math.nan, 1,
                      "" if ok else "test: no fix", (0, 1, 2, 3))


def test_the_heading_keeps_its_course_through_a_gyro_bias_without_fixes() -> None:
    """A gyro yaw bias of 0.01 rad/s, the heading fixed once and then 60 s of unusable
    images (prediction only): with the bias from the autopilot's heading the estimate
    ends within 0.05 rad of the truth (what the start's zero prior of PRIOR_S = 1 s
    holds back, ``integral b P / (t + P) dt = P b ln(1 + T / P)`` = 0.041 rad; measured
    0.0406); with it off it has run away by the bias x 60 s = 0.6 rad."""
    off = HeadingGains(0.2, 0.01, 0.1)
    on = HeadingGains(0.2, 0.01, 0.1, autopilot_bias_time_s=30.0)
    om = np.array([0.0, 0.0, 0.01])  # the vehicle holds its heading: the gyro reads bias
    end = {}
    for name, g in (("on", on), ("off", off)):
        h = heading_start(0.0, 0.0, 0.0, om, _fix(0.4, True), g, 0.0, yaw_ap_rad=0.1)
        for k in range(1, 3001):
            h = heading_update(h, k * DT, 0.0, 0.0, om, _fix(0.0, False), g, True, k * DT,
                               yaw_ap_rad=0.1)
        end[name] = h.yaw_rad - 0.4
    assert abs(end["on"]) < 0.05
    assert end["off"] == pytest.approx(0.6, rel=1e-9)


def test_the_key_is_configured_validated_and_off_for_old_logs() -> None:
    """``heading.autopilot_bias_time_s`` is off by default (0: the SITL EKFs' headings
    were not steady enough, docs/derivation.md section 8) and reaches the filter when
    set, and is logged; 0.5, 601 and NaN are refused by name; a log whose heading record
    has no such key replays as it flew before session 30, without it (a default turned
    on would need lawrun.params_from_json to keep old logs off: this fails then)."""
    from sim_bridge.simulate import load_scenario
    from tests.test_tilt import REALISTIC

    sp = session_params(load_scenario(REALISTIC).controller)
    assert sp.heading_gains is not None and sp.heading_gains.autopilot_bias_time_s == 0.0
    on = session_params(load_scenario(REALISTIC, ON).controller)
    assert on.heading_gains is not None and on.heading_gains.autopilot_bias_time_s == 120.0
    for bad in (0.5, 601.0, math.nan):
        with pytest.raises(ValueError, match="autopilot_bias_time_s"):
            HeadingConfig(autopilot_bias_time_s=bad)
    d = json.loads(lawrun.params_json(on, 0.2))
    assert d["controller"]["heading"]["autopilot_bias_time_s"] == 120.0  # logged
    del d["controller"]["heading"]["autopilot_bias_time_s"]
    old = lawrun.params_from_json(json.dumps(d), "x")
    assert old.heading_gains is not None and old.heading_gains.autopilot_bias_time_s == 0.0


def test_in_the_tick_a_noise_yaw_gives_no_sample_and_an_offset_changes_nothing() -> None:
    """With the option on, the daemon's tick (lawrun) on test_lawrun_heading's flight:
    the ATTITUDE yaw as noise of +-180 deg at every tick gives no bias sample (every
    tick left out by the gate, the estimate stays 0); a constant 15 deg offset changes
    the commands by at most 1e-7 (the float32 yaw's rounding of each increment, 3e-8
    rad, through 120 ticks: the offset itself cancels)."""
    from sim_bridge.simulate import load_scenario
    from tests.test_lawrun_heading import REALISTIC, _inputs, flown

    sp = session_params(load_scenario(REALISTIC, {"heading.source": "target", **ON}).controller)
    rng = np.random.default_rng(1)
    noisy = _inputs(sp, lambda k, y: rng.uniform(-math.pi, math.pi))
    _, sess = flown(sp, noisy)
    assert sess.heading is not None
    ap = sess.heading.ap_bias
    assert ap.left_out == len(noisy) - 1 and ap.bias_rad_s == 0.0 and ap.time_s == 0.0
    base, _ = flown(sp, _inputs(sp, lambda k, y: y))
    biased, _ = flown(sp, _inputs(sp, lambda k, y: y + math.radians(15.0)))
    assert np.max(np.abs(base - biased)) < 1e-7


BIASED_5_M = Scene("forward 1 m square at 5 m, yaw gyro bias 0.002 rad/s", distance_m=5.0,
                   sensing={"gyro_bias_rad_s": [0.0, 0.0, 0.002]})


def test_a_gyro_bias_at_5_m_costs_nothing_with_the_autopilot_heading() -> None:
    """The 1 m square at 5 m (fix noise gain 51), the gyro's yaw rate 0.002 rad/s off,
    the simulator's autopilot heading steady (a constant offset), monitors on: with the
    option (the bias from the autopilot's heading, 120 s, and the white-noise gains,
    exponent 1) the vehicle is within 0.03 m already at 60 s (measured 0.016 m) and
    below the issue's bound at 120 s (0.009 m); exponent 1 without the autopilot's bias
    (k_p 0.031 x 2.5, k_i 0.0006) leaves the image's integrator still learning the bias
    at 60 s, more than 0.04 m off (0.063 m): the autopilot's bias is what makes the
    white-noise gains usable. (The shipped square-root rule handles this bias itself:
    0.008 / 0.008 m.)"""
    on = fly(BIASED_5_M.name, scenario_dict(BIASED_5_M), ON)
    off = fly(BIASED_5_M.name, scenario_dict(BIASED_5_M),
              {**ON, "heading.autopilot_bias_time_s": 0.0})
    for r in (on, off):
        assert r.failsafe_monitor is None and r.fault is None, (r.failsafe_monitor, r.fault)
    assert on.error_at_m[60.0] is not None and on.error_at_m[60.0] < 0.03
    assert on.error_at_m[120.0] is not None and on.error_at_m[120.0] < BOUND_120_M
    assert off.error_at_m[60.0] is not None and off.error_at_m[60.0] > 0.04
