"""The tilt filter's information-weighted start (companion.ibvs.tilt, docs/derivation.md
section 8): a constant offset of the autopilot's tilt from the image's (its level error
and the camera mount's) is estimated as a Kalman filter would from the prior
``tilt_offset_prior_deg``, so a weak axis (a far forward camera's pitch, a downward
camera's roll and pitch) is corrected as fast as its fixes allow, not at the noise rule's
rate alone."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.config import HeadingConfig
from companion.daemon import lawrun
from companion.ibvs.fix_noise import FixNoise
from companion.ibvs.tilt import AttitudeFix, TiltParams, TiltState, tilt_update
from sim_bridge.scenes import BOUND_120_M, Scene, fly, scenario_dict
from tests.lawrun_loop import session_params

P0 = math.radians(1.0) ** 2
# a rule gain far below any fix's weight (1e-9 1/s), the noise prior 1e-4 / 4e-4 rad^2
SLOW = TiltParams(1e-9, math.radians(0.05), 5.0, math.radians(10.0), (1e-4, 4e-4),
                  prior_offset_var_rad2=P0)


@pytest.mark.parametrize("seed", range(3))
def test_the_start_is_the_inverse_variance_weighted_mean(seed: int) -> None:
    """With the noise rule's gain negligible, the offsets after n fixes are the
    information form's closed answer: ``o = (sum e_i / r_i) / (1 / P0 + sum 1 / r_i)``
    and ``P = 1 / (1 / P0 + sum 1 / r_i)``, ``r_i`` each fix's noise estimate as the
    filter held it (the recursion ``K = P / (P + r)``, Joseph form, is the same
    arithmetic: to rounding, 1e-12 relative)."""
    rng = np.random.default_rng(seed)
    s = TiltState.start(SLOW)
    assert s.offset_var_rad2 == (P0, P0)
    info = [1.0 / P0, 1.0 / P0]
    num = [0.0, 0.0]
    for _ in range(200):
        e = rng.normal((0.01, -0.02), (0.01, 0.02))
        s = tilt_update(s, 0.02, AttitudeFix(float(e[0]) + 0.1, float(e[1]) - 0.05, 0.0),
                        0.1, -0.05, SLOW)
        for i in (0, 1):
            r = s.noise.var_rad2[i]
            info[i] += 1.0 / r
            num[i] += float(e[i]) / r
    for i in (0, 1):
        assert s.offset_rad[i] == pytest.approx(num[i] / info[i], rel=1e-12)
        assert s.offset_var_rad2[i] == pytest.approx(1.0 / info[i], rel=1e-12)


def test_the_larger_gain_is_taken_and_its_variance_kept_honest() -> None:
    """Per axis the larger of the two gains is taken: here the noise rule's ``k_max dt``
    = 0.2 on a sharp roll whose ``P`` is already small, the prior's weight on a noisy
    pitch; ``P`` follows the gain taken by the Joseph form ``(1 - K)^2 P + K^2 r``. A frame
    seen again moves the offsets by the rule's gain only and leaves ``P`` (no new
    information), as does an unusable fix; with the prior 0 the start is off and the
    update is the rule's alone (session 28's filter)."""
    fast = TiltParams(10.0, math.radians(0.05), 5.0, math.radians(10.0), (1e-8, 1e-2),
                      prior_offset_var_rad2=1e-6)
    s = TiltState(TiltState.start(fast).offset_rad, FixNoise((1e-8, 1e-2), (0.001, 0.002), 5),
                  offset_var_rad2=(1e-12, 1e-6))
    s1 = tilt_update(s, 0.02, AttitudeFix(0.0012, 0.003, 0.0), 0.0, 0.0, fast)
    r = s1.noise.var_rad2
    k = s1.gains_1_s(fast)
    K = (min(1.0, k[0] * 0.02), 1e-6 / (1e-6 + r[1]))
    assert K[0] == 0.2 and 1e-12 / (1e-12 + r[0]) < 0.2  # roll: the rule's
    assert min(1.0, k[1] * 0.02) < K[1]  # pitch: the prior's weight
    assert s1.offset_rad == pytest.approx((K[0] * 0.0012, K[1] * 0.003), rel=1e-12)
    assert s1.offset_var_rad2 == pytest.approx(
        ((1 - K[0]) ** 2 * 1e-12 + K[0] ** 2 * r[0], (1 - K[1]) ** 2 * 1e-6 + K[1] ** 2 * r[1]),
        rel=1e-12)
    again = tilt_update(s1, 0.02, AttitudeFix(0.0012, 0.003, 0.0), 0.0, 0.0, fast, False)
    assert again.offset_var_rad2 == s1.offset_var_rad2
    k = again.gains_1_s(fast)
    assert again.offset_rad == pytest.approx(tuple(
        o + min(1.0, kk * 0.02) * (e - o)
        for o, kk, e in zip(s1.offset_rad, k, (0.0012, 0.003), strict=True)), rel=1e-12)
    bad = tilt_update(s1, 0.02, AttitudeFix(math.nan, math.nan, math.nan, "3 marks"), 0.0,
                      0.0, fast)
    assert bad.offset_var_rad2 == s1.offset_var_rad2 and bad.offset_rad == s1.offset_rad
    off = replace(fast, prior_offset_var_rad2=0.0)
    s0 = tilt_update(replace(s, offset_var_rad2=(0.0, 0.0)), 0.02,
                     AttitudeFix(0.0012, 0.003, 0.0), 0.0, 0.0, off)
    k = s0.gains_1_s(off)
    assert s0.offset_var_rad2 == (0.0, 0.0)
    assert s0.offset_rad == pytest.approx(
        (min(1.0, k[0] * 0.02) * 0.0012, min(1.0, k[1] * 0.02) * 0.003), rel=1e-12)


def test_the_prior_is_configured_validated_and_off_for_old_logs() -> None:
    """``heading.tilt_offset_prior_deg`` (default 1 deg) reaches the filter as a variance
    in rad^2; a value outside [0, 10] is refused by name; a log whose heading record has
    no such key (written before session 29) replays with the start off, as it flew."""
    import json

    from sim_bridge.simulate import load_scenario
    from tests.test_tilt import REALISTIC

    sp = session_params(load_scenario(REALISTIC).controller)
    assert sp.heading_gains is not None and sp.heading_gains.tilt is not None
    assert sp.heading_gains.tilt.prior_offset_var_rad2 == pytest.approx(math.radians(1.0) ** 2)
    for bad in (-0.1, 10.5, math.nan):
        with pytest.raises(ValueError, match="tilt_offset_prior_deg"):
            HeadingConfig(tilt_offset_prior_deg=bad)
    d = json.loads(lawrun.params_json(sp, 0.2))
    del d["controller"]["heading"]["tilt_offset_prior_deg"]
    old = lawrun.params_from_json(json.dumps(d), "x")
    assert old.heading_gains is not None and old.heading_gains.tilt is not None
    assert old.heading_gains.tilt.prior_offset_var_rad2 == 0.0


PAD_5_M = Scene("downward 1 m pad, 5 m above, 1 deg level error", camera="downward",
                distance_m=5.0, sensing={"attitude_bias_deg": [1.0, 1.0, 0.0]})


def test_a_level_error_under_a_downward_camera_at_5_m_is_removed() -> None:
    """The autopilot's roll and pitch 1 deg off (its level, the camera mount), the 1 m pad
    5 m below, monitors on, the shipped defaults: below the issue's 0.03 m at 120 s
    (measured 0.011 m). With the start off (``tilt_offset_prior_deg: 0``, the fixed-gain
    filter of session 28) the noise rule corrects these weak axes at about 0.01 1/s and
    the vehicle is still more than 0.05 m off at 120 s (measured 0.070 m; uncorrected the
    offset is 5 m x 1.4 deg = 0.12 m)."""
    on = fly(PAD_5_M.name, scenario_dict(PAD_5_M))
    off = fly(PAD_5_M.name, scenario_dict(PAD_5_M), {"heading.tilt_offset_prior_deg": 0.0})
    for r in (on, off):
        assert r.failsafe_monitor is None and r.fault is None, (r.failsafe_monitor, r.fault)
    assert on.error_at_m[120.0] is not None and on.error_at_m[120.0] < BOUND_120_M
    assert off.error_at_m[120.0] is not None and off.error_at_m[120.0] > 0.05
