"""The in-flight hover estimate (companion.daemon.hover_adapt): known answers on a
vertical point mass that hovers at throttle ``h_true``.

The plant is ``v' = g (1 - u / h_true)`` (NED, down positive) with the throttle the
thrust map sends for the law's hover thrust (``u = h``, the estimate), integrated in
1 ms steps and sampled at VFR_HUD's requested 20 Hz. Near hover the estimate's error
``x = h - h_true`` obeys ``x'' + 2 zeta omega x' + omega^2 x = 0`` (the module's
docstring), so the figures below follow from omega and zeta; tolerances name their
reason."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from companion.configtools import ConfigError, build
from companion.daemon import hover_adapt as ha
from companion.daemon.config import DaemonConfig
from companion.link.autopilot import HOVER_THROTTLE_MAX, SINK_SAMPLE_HZ

G = 9.81
H0 = 0.40  # the hover throttle at the engage
DT = 1.0 / SINK_SAMPLE_HZ


def fly(h_true: float | Callable[[float], float], t_end_s: float, p: ha.HoverAdaptParams,
        bias_m_s: float = 0.0, drift_m_s2: float = 0.0, noise_m_s: float = 0.0,
        seed: int = 0) -> tuple[ha.HoverAdaptState, list[tuple[float, float, float]]]:
    """(final state, [(t, h, v)]) of the point mass flown on the estimate from rest;
    ``h_true`` a constant or a function of time."""
    hover = h_true if callable(h_true) else (lambda t: h_true)
    rng = np.random.default_rng(seed)
    s, v, t, out = ha.start(H0), 0.0, 0.0, []
    n_sub = 50
    while t <= t_end_s + 1e-9:
        meas = v + bias_m_s + drift_m_s2 * t + noise_m_s * rng.standard_normal()
        s = ha.update(s, p, t, meas, s.h, 0.0, 0.0, G)
        out.append((t, s.h, v))
        for _ in range(n_sub):  # the throttle is held between samples (u = h)
            v += G * (1.0 - s.h / hover(t)) * DT / n_sub
        t = round(t + DT, 9)
    return s, out


FIXED = ha.HoverAdaptParams(bandwidth_rad_s=2.0, engage_bandwidth_rad_s=2.0)
# the same omega and zeta as a pure integral (k_p = 2 zeta omega - leak = 0)
PURE_I = ha.HoverAdaptParams(bandwidth_rad_s=2.0, engage_bandwidth_rad_s=2.0, leak_1_s=3.2)


def first_within(tr: list[tuple[float, float, float]], h_true: float, frac: float) -> float:
    return next(t for t, h, _ in tr if abs(h - h_true) < frac * abs(H0 - h_true))


@pytest.mark.parametrize("ratio", [1.25, 0.8])
def test_the_estimate_reaches_the_true_hover_at_its_bandwidth(ratio: float) -> None:
    """A hover throttle 20 % low (the vehicle needs 1.25 x) or 25 % high: with omega 2
    rad/s and zeta 0.8 the prediction error's envelope is exp(-zeta omega t) =
    exp(-1.6 t), so the estimate is within 5 % of the start's error by 3 s
    (exp(-4.8) = 0.8 %; allowance for the 20 Hz sampling and the linearisation's
    h / h_true). The proportional part's zero overshoots the hover: bound 15 % (measured
    8.9 % / 5.7 %), against 0.4-0.6 % for a pure integral of the same omega and zeta."""
    h_true = ratio * H0
    _, tr = fly(h_true, 6.0, FIXED)
    x0 = H0 - h_true
    at3 = next(h for t, h, _ in tr if t >= 3.0)
    assert abs(at3 - h_true) < 0.05 * abs(x0)
    assert max((h - h_true) / -x0 for _, h, _ in tr) < 0.15
    assert tr[-1][1] == pytest.approx(h_true, rel=1e-3)


def test_the_proportional_part_takes_back_the_sink_speed() -> None:
    """This point mass has no position loop: whatever sink speed the hover error built
    up stays unless the thrust map takes it back. A pure integral (k_p = 0) only stops
    the acceleration, and the mass ends sinking at 1.81 m/s (about (g / h_true) |x0|
    2 zeta / omega = 1.57 m/s, linearised); the shipped proportional-integral form ends
    at 0.49 m/s (bound: under a third of it). Both reach the hover (within 10 %) about
    as fast: 0.7 s and 1.7 s."""
    h_true = 1.25 * H0
    _, pi = fly(h_true, 20.0, FIXED)
    _, pure = fly(h_true, 20.0, PURE_I)
    assert pure[-1][2] == pytest.approx(1.57, rel=0.2)  # the linearisation's allowance
    assert pi[-1][2] < pure[-1][2] / 3.0
    assert first_within(pi, h_true, 0.1) < first_within(pure, h_true, 0.1)


def test_slow_bandwidth_is_slower() -> None:
    """Half the bandwidth: the estimate first comes within 10 % of the hover later
    (measured 2.0 s against 0.7 s; bound: at least 2 x later)."""
    h_true = 1.25 * H0
    _, fast = fly(h_true, 5.0, FIXED)
    slow_p = ha.HoverAdaptParams(bandwidth_rad_s=1.0, engage_bandwidth_rad_s=1.0)
    _, slow = fly(h_true, 5.0, slow_p)
    assert first_within(slow, h_true, 0.1) > 2.0 * first_within(fast, h_true, 0.1)


def test_a_constant_speed_bias_does_not_move_the_estimate() -> None:
    """The estimator reads 0.3 m/s too fast a sink throughout: v_hat starts at the first
    sample and takes the bias; h stays at the engage value (exactly: the prediction
    error is 0 at every sample when h = h_true and the bias is constant)."""
    s, _ = fly(H0, 10.0, FIXED, bias_m_s=0.3)
    assert s.h == pytest.approx(H0, abs=1e-12)


def test_a_speed_drift_moves_the_estimate_by_its_share_of_g() -> None:
    """A drift of 0.1 m/s^2 in the measured sink speed reads as a thrust deficit of
    0.1 / g: the estimate settles at h_true (1 + 0.1 / g) (within 2e-4 relative, the
    linearisation's second order in 0.1 / g = 1 %)."""
    s, _ = fly(H0, 20.0, FIXED, drift_m_s2=0.1)
    assert s.h / H0 - 1.0 == pytest.approx(0.1 / G, abs=2e-4)


def test_the_estimate_keeps_within_max_change_and_a_disabled_one_never_moves() -> None:
    """The vehicle needs 2 x the engage value; the estimate stops at +35 %, and
    bound_hover_throttle says so. Disabled: h and the bound are the engage value."""
    p = ha.HoverAdaptParams()
    s, tr = fly(2.0 * H0, 5.0, p)
    assert max(h for _, h, _ in tr) == pytest.approx(1.35 * H0, abs=1e-12)
    assert ha.bound_hover_throttle(s, p) == pytest.approx(1.35 * H0)
    off = ha.HoverAdaptParams(enabled=False)
    s2, tr2 = fly(2.0 * H0, 2.0, off)
    assert {h for _, h, _ in tr2} == {H0} and ha.bound_hover_throttle(s2, off) == H0


def test_the_bound_stays_inside_the_thrust_maps_range() -> None:
    s = ha.start(0.7)
    assert ha.bound_hover_throttle(s, ha.HoverAdaptParams()) == HOVER_THROTTLE_MAX


def test_noise_moves_the_settled_estimate_little() -> None:
    """0.03 m/s of white vertical-speed noise per sample at the shipped 0.5 rad/s (after
    the engage's decay): the estimate's std over 20-60 s is below 0.5 % of h (measured
    0.015 %: the thrust map moves the vehicle's force by that much)."""
    p = ha.HoverAdaptParams()
    rel = []
    for seed in (0, 1, 2):
        _, tr = fly(H0, 60.0, p, noise_m_s=0.03, seed=seed)
        h = np.array([h for t, h, _ in tr if t >= 20.0])
        rel.append(h.std() / H0)
    assert max(rel) < 0.005


def test_the_bandwidth_relaxes_from_the_engage_value() -> None:
    p = ha.HoverAdaptParams()
    assert ha.bandwidth_rad_s(p, 0.0) == p.engage_bandwidth_rad_s
    mid = p.bandwidth_rad_s + (p.engage_bandwidth_rad_s - p.bandwidth_rad_s) / math.e
    assert ha.bandwidth_rad_s(p, p.engage_decay_s) == pytest.approx(mid)
    assert ha.bandwidth_rad_s(p, 100.0 * p.engage_decay_s) == pytest.approx(p.bandwidth_rad_s)


def test_bad_samples_are_skipped_and_a_gap_restarts_the_prediction() -> None:
    p = ha.HoverAdaptParams()
    s = ha.update(ha.start(H0), p, 0.0, 0.0, H0, 0.0, 0.0, G)
    s1 = ha.update(s, p, 0.05, 0.2, H0, 0.0, 0.0, G)
    assert s1.h > H0  # sinking faster than the model: more throttle
    for bad in (math.nan, math.inf):
        assert ha.update(s1, p, 0.10, bad, H0, 0.0, 0.0, G) is s1
        assert ha.update(s1, p, bad, 0.2, H0, 0.0, 0.0, G) is s1
    gap = ha.update(s1, p, 0.05 + p.max_gap_s + 0.01, 3.0, H0, 0.0, 0.0, G)
    assert gap.h == s1.h and gap.v_hat_m_s == 3.0  # a 3 m/s jump after a gap: no step
    back = ha.update(s1, p, 0.01, 3.0, H0, 0.0, 0.0, G)  # time going back
    assert back.h == s1.h and back.v_hat_m_s == 3.0


@pytest.mark.parametrize("key,value", [("max_change", 0.0), ("max_change", 1.5),
                                       ("bandwidth_rad_s", -1.0), ("damping", math.nan),
                                       ("engage_decay_s", 0.0)])
def test_bad_config_values_are_refused_by_name(key: str, value: float) -> None:
    with pytest.raises(ConfigError, match=f"daemon.hover_adapt.*{key}|{key}.*hover_adapt"):
        build(DaemonConfig, {"hover_adapt": {key: value}}, "c.yaml", "daemon")


def test_a_thrust_step_mid_flight_boosts_the_bandwidth_again() -> None:
    """Settled at the slow 0.5 rad/s (30 s after the engage), the vehicle loses 20 % of
    its thrust at once (this point mass has no position loop: only the thrust map
    arrests the sink). The prediction error passes boost_error_m_s within two samples
    and the engage's 6 rad/s schedule restarts: the estimate is within 5 % of the new
    hover (1.25 x) 1.5 s after the step, and the sink speed stays below 0.3 m/s
    (measured 0.22 m/s; the bound, written first, failed at 0.68 m/s with the first,
    pure-integral design, which is why the estimate has its proportional part). Without
    the boost (a threshold nobody reaches) the same step is still more than 8 % off
    after 1.5 s (measured 17 %), and the sink passes the 1 m/s backstop (3.6 m/s)."""
    def step_fly(p: ha.HoverAdaptParams) -> tuple[float, float]:
        _, tr = fly(lambda t: H0 if t < 30.0 else 1.25 * H0, 32.0, p)
        h_at = next(h for t, h, _ in tr if t >= 31.5 - 1e-9)
        return h_at / (1.25 * H0) - 1.0, max(v for t, _, v in tr if t >= 30.0)

    err, vmax = step_fly(ha.HoverAdaptParams())
    assert abs(err) < 0.05 and vmax < 0.3
    err0, vmax0 = step_fly(ha.HoverAdaptParams(boost_error_m_s=10.0))
    assert abs(err0) > 0.08 and vmax0 > 1.0


def _rough_fly(p: ha.HoverAdaptParams, step_at_s: float | None, seed: int = 0
               ) -> tuple[list[float], list[tuple[float, float]]]:
    """The point mass at hover, its measured vertical speed off by an EKF-like error (a
    first-order Gauss-Markov process, 0.1 m/s std, 2 s correlation: the prediction
    error it leaves, 0.06-0.07 m/s rms with 0.17-0.22 m/s peaks, is PX4 SIH's, 0.062 and
    0.197 m/s in docs/sitl.md's flight), 60 s;
    the true hover 1.25 x from ``step_at_s`` on. Returns the times the bandwidth was
    boosted (the schedule restarted after the first sample) and ``(t, h)``."""
    rng = np.random.default_rng(seed)
    s, v, t, err = ha.start(H0), 0.0, 0.0, 0.0
    boosts, tr = [], []
    a = math.exp(-DT / 2.0)
    while t <= 60.0 + 1e-9:
        err = a * err + 0.1 * math.sqrt(1.0 - a * a) * rng.standard_normal()
        prev_t0 = s.t0_s
        s = ha.update(s, p, t, v + err, s.h, 0.0, 0.0, G)
        if prev_t0 is not None and s.t0_s != prev_t0:
            boosts.append(t)
        tr.append((t, s.h))
        hover = 1.25 * H0 if step_at_s is not None and t >= step_at_s else H0
        for _ in range(50):
            v += G * (1.0 - s.h / hover) * DT / 50
        t = round(t + DT, 9)
    return boosts, tr


@pytest.mark.parametrize("seed", range(3))
def test_a_rough_vertical_speed_does_not_boost_the_bandwidth(seed: int) -> None:
    """PX4 SIH's EKF: its vertical speed's errors passed the fixed 0.15 m/s three times
    in a minute of a SITL flight, and each boost dipped the throttle by 4 % (a 0.15 m
    drop; docs/sitl.md). With the threshold at 5 x the error's rms, the same rough
    speed boosts nothing after the first 10 s (the window filling; the bound written
    first: no boost), while the fixed threshold alone boosts on it (the test's check
    that its noise reaches it; 2 or more times a minute here). A real 20 % thrust loss
    on top is still caught: boosted within 0.5 s of the step, and the estimate within
    5 % of the new hover 3 s after it."""
    boosts, _ = _rough_fly(ha.HoverAdaptParams(), None, seed)
    assert [t for t in boosts if t > 10.0] == []
    fixed, _ = _rough_fly(ha.HoverAdaptParams(boost_over_rms=1e-6), None, seed)
    assert len([t for t in fixed if t > 10.0]) >= 1
    boosts, tr = _rough_fly(ha.HoverAdaptParams(), 30.0, seed)
    assert any(30.0 <= t <= 30.5 for t in boosts)
    h_at = next(h for t, h in tr if t >= 33.0)
    assert abs(h_at / (1.25 * H0) - 1.0) < 0.05
