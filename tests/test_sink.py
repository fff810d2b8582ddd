"""The sink monitor (companion.daemon.sink): known answers on exact vertical motions.

Every motion here is piecewise constant acceleration sampled at VFR_HUD's requested rate
(20 Hz), its speed integrated with the monitor's own quadrature (trapezoids between
samples) and sampled without error, so the window's deficit is exact: the tolerances
below are float rounding unless a test states another reason.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.daemon import sink
from companion.daemon.config import DaemonConfig
from companion.link.autopilot import SINK_SAMPLE_HZ

G = 9.81
H = 0.365  # the emulator's hover throttle
P = sink.SinkParams()
DT = 1.0 / SINK_SAMPLE_HZ


def fly(accel_true, accel_model, t_end_s: float, p: sink.SinkParams = P, v0: float = 0.0,
        noise_m_s: float = 0.0, seed: int = 0) -> tuple[sink.SinkState, float | None, list]:
    """Feed the monitor a vertical motion: ``accel_true(t)`` the real downward
    acceleration, ``accel_model(t)`` the thrust model's; returns the final state, the
    trip time and the samples' deficits."""
    rng = np.random.default_rng(seed)
    s, v, t, trip, defs = sink.SinkState(), v0, 0.0, None, []
    while t <= t_end_s + 1e-9:
        meas = v + (noise_m_s * rng.standard_normal() if noise_m_s else 0.0)
        s = sink.update(s, p, t, meas, accel_model(t))
        defs.append(s.deficit_m_s2)
        if s.tripped and trip is None:
            trip = t
        v += 0.5 * (accel_true(t) + accel_true(t + DT)) * DT  # the monitor's quadrature
        t = round(t + DT, 9)
    return s, trip, defs


def test_model_acceleration_closed_form() -> None:
    # hover throttle, level: no acceleration; 80 % of it: 20 % of g down; at 60 deg of
    # bank the hover throttle holds half the weight
    assert sink.model_accel_down_m_s2(H, H, 0.0, 0.0, G) == pytest.approx(0.0, abs=1e-12)
    assert sink.model_accel_down_m_s2(0.8 * H, H, 0.0, 0.0, G) == pytest.approx(0.2 * G)
    assert sink.model_accel_down_m_s2(H, H, math.radians(60.0), 0.0, G) == \
        pytest.approx(0.5 * G)
    assert sink.model_accel_down_m_s2(H, H, 0.0, math.radians(60.0), G) == \
        pytest.approx(0.5 * G)


def test_a_20_percent_thrust_loss_trips_within_the_window_and_names_it() -> None:
    """After 1 s of hover the real thrust drops by 20 % (1.96 m/s^2 down) while the model
    still says 0. At 1.15 s the window (0.95-1.15 s, five samples) holds the step's
    trapezoid and three full intervals: 1.96 x (0.025 + 0.15) / 0.2 = 1.715 m/s^2 > 1.5
    (at 1.10 s: 1.96 x 0.125 / 0.2 = 1.225), and the sink is 0.34 m/s > 0.2: the trip is
    0.15 s after the onset (the requirement's 0.3 s: tests/fault_matrix_rows.py R_SINK)."""
    onset = 1.0
    s, trip, _ = fly(lambda t: 0.2 * G if t >= onset else 0.0, lambda t: 0.0, 3.0)
    assert trip is not None and trip - onset == pytest.approx(0.15)
    assert "thrust below the model" in s.tripped and "daemon.sink.deficit_m_s2" in s.tripped
    assert 1.5 < s.deficit_m_s2 < 0.2 * G  # the window's mean, part of it before the onset


def test_the_measured_deficit_is_exact_for_a_constant_mismatch() -> None:
    """Model 0.5 m/s^2 down, truth 1.2: the window's deficit is 0.7 (below the limit, so
    the run goes on and every full window reports it, until the sink passes 1 m/s at
    0.83 s: the backstop)."""
    _, trip, defs = fly(lambda t: 1.2, lambda t: 0.5, 0.8)
    assert trip is None
    full = [d for d in defs if not math.isnan(d)]
    assert len(full) >= 13 and np.allclose(full, 0.7, rtol=1e-9)
    _, trip, _ = fly(lambda t: 1.2, lambda t: 0.5, 2.0)
    assert trip == pytest.approx(0.9)  # 1.02 and 1.08 m/s at 0.85 and 0.9 s


def test_an_intended_descent_the_thrust_explains_never_trips() -> None:
    """Accelerate down at 1.5 m/s^2 for 0.6 s (0.9 m/s), cruise, brake at 3 m/s^2: the
    model predicts all of it (the deficit is 0), and 0.9 m/s is below max_sink_m_s."""
    def a(t: float) -> float:
        return 1.5 if t < 0.6 else (0.0 if t < 2.0 else (-3.0 if t < 2.3 else 0.0))
    s, trip, defs = fly(a, a, 4.0)
    assert trip is None and s.tripped is None
    assert max(abs(d) for d in defs if not math.isnan(d)) < 1e-9


def test_sinking_past_the_limit_trips_on_the_second_sample_even_if_the_model_agrees() -> None:
    p = sink.SinkParams()
    s = sink.SinkState()
    s = sink.update(s, p, 0.0, 1.05, 0.0)
    assert s.tripped is None  # one sample beyond 1.0 m/s: not yet
    s = sink.update(s, p, DT, 1.05, 0.0)
    assert s.tripped is not None and "max_sink_m_s 1" in s.tripped
    s2 = sink.update(sink.update(sink.SinkState(), p, 0.0, 1.05, 0.0), p, DT, 0.95, 0.0)
    assert s2.tripped is None and s2.over == 0  # not in a row


def test_a_deficit_while_not_sinking_does_not_trip() -> None:
    """Climbing at 1 m/s and slowing 2 m/s^2 faster than the model: the deficit is there
    but the vehicle is not going down (the gate min_sink_m_s): no trip until it does."""
    s, trip, _ = fly(lambda t: 2.0, lambda t: 0.0, 0.55, v0=-1.0)
    assert trip is None and s.deficit_m_s2 == pytest.approx(2.0, rel=1e-9)
    _, trip, _ = fly(lambda t: 2.0, lambda t: 0.0, 1.0, v0=-1.0)
    assert trip is not None and trip == pytest.approx(0.65, abs=DT + 1e-9)  # sink > 0.2


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_estimator_noise_of_a_few_cm_s_does_not_trip_a_hover_or_a_descent(seed: int) -> None:
    """0.03 m/s of white noise on the vertical speed (an EKF's order; the window's
    deficit then has a std of sqrt(2) 0.03 / 0.2 = 0.21 m/s^2, the limit is 7 std):
    60 s of hover and 60 s of a steady 0.5 m/s descent (the scene table's largest
    intended sink, 0.55 m/s, rounded down) never trip."""
    _, trip, _ = fly(lambda t: 0.0, lambda t: 0.0, 60.0, noise_m_s=0.03, seed=seed)
    assert trip is None
    _, trip, _ = fly(lambda t: 0.0, lambda t: 0.0, 60.0, v0=0.5, noise_m_s=0.03, seed=seed)
    assert trip is None


def test_bad_samples_restart_the_window_and_a_trip_is_latched() -> None:
    p = sink.SinkParams()
    s = sink.SinkState()
    for k in range(4):
        s = sink.update(s, p, k * DT, 0.0, 0.0)
    assert len(s.samples) == 4
    assert sink.update(s, p, 4 * DT, math.nan, 0.0) == sink.SinkState()
    assert sink.update(s, p, 4 * DT, 0.0, math.inf) == sink.SinkState()
    assert sink.update(s, p, 2 * DT, 0.0, 0.0) == sink.SinkState()  # time back
    assert sink.update(s, p, 3 * DT, 0.0, 0.0) is s  # a duplicate
    tripped = sink.update(sink.update(s, p, 4 * DT, 2.0, 0.0), p, 5 * DT, 2.0, 0.0)
    assert tripped.tripped is not None
    assert sink.update(tripped, p, 6 * DT, 0.0, 0.0) is tripped


def test_disabled_never_trips() -> None:
    p = sink.SinkParams(enabled=False)
    _, trip, _ = fly(lambda t: 0.5 * G, lambda t: 0.0, 3.0, p=p)
    assert trip is None


@pytest.mark.parametrize("key,value", [("deficit_m_s2", 0.0), ("window_s", -1.0),
                                       ("max_sink_m_s", math.nan), ("consecutive", 0),
                                       ("min_sink_m_s", 2.0)])
def test_bad_parameters_are_refused_by_name(key: str, value: float) -> None:
    from companion.configtools import ConfigError, build

    with pytest.raises(ConfigError) as exc:
        build(DaemonConfig, {"sink": {key: value}}, "x.yaml", "daemon")
    assert key.split("_")[0] in str(exc.value)


def test_an_engage_waits_for_the_vertical_speed_the_monitor_needs() -> None:
    """The daemon's engage check (HandoverMixin._prereq) on a daemon otherwise ready: no
    VFR_HUD yet, or none for longer than stale_s, holds the engage with a message naming
    the stream and the switch; a fresh one, or the monitor off, lets it through."""
    from types import SimpleNamespace

    from companion.daemon.handover import HandoverMixin

    def daemon(climb_t: float | None, sink_p: sink.SinkParams = P) -> SimpleNamespace:
        return SimpleNamespace(
            hover_throttle=H, first_t=0.0, safe_said="HOLD", climb_t=climb_t, last_tick=10.0,
            rc=SimpleNamespace(daemon=SimpleNamespace(sink=sink_p)),
            prof=SimpleNamespace(required_params=lambda: ()), params={})

    for climb_t in (None, 10.0 - P.stale_s - 0.01):
        ok, why = HandoverMixin._prereq(daemon(climb_t), None, False)
        assert not ok and "VFR_HUD" in why and "daemon.sink.enabled" in why
    assert HandoverMixin._prereq(daemon(10.0 - P.stale_s), None, False) == (True, "")
    off = sink.SinkParams(enabled=False)
    assert HandoverMixin._prereq(daemon(None, off), None, False) == (True, "")


def test_with_the_hover_estimate_the_limit_is_its_own_and_the_model_its_bound() -> None:
    """A constant 1.0 m/s^2 deficit while sinking: below ``deficit_m_s2`` (1.5), the
    monitor without the estimate goes on; above ``estimate_deficit_m_s2`` (0.8), the
    limit a caller passes with the estimate on, it trips at the first full window and
    the message names that key."""
    _, trip, _ = fly(lambda t: 1.0, lambda t: 0.0, 0.6, v0=0.3)  # 0.9 m/s: no backstop
    assert trip is None
    lim = P.estimate_deficit_m_s2
    s2, v, t = sink.SinkState(), 0.3, 0.0
    while s2.tripped is None and t < 0.6:
        s2 = sink.update(s2, P, t, v, 0.0, lim)
        v, t = v + 1.0 * DT, round(t + DT, 9)
    assert s2.tripped is not None and "daemon.sink.estimate_deficit_m_s2 0.8" in s2.tripped
    assert t == pytest.approx(0.15)  # samples at 0, 0.05, 0.10: half a window


def test_sample_moves_the_estimate_and_models_at_its_bound() -> None:
    """sample(), as the daemon and the simulator call it: hovering exactly (throttle =
    the engage hover, no acceleration), the model at the bound 1.35 h predicts
    g (1 - 1 / 1.35) = 2.54 m/s^2 down, so the deficit is -2.54 (far from a trip);
    with the estimate off the bound is the engage value and the deficit 0. The
    estimate itself moved (its prediction started)."""
    from companion.daemon import hover_adapt as ha

    on, off = ha.HoverAdaptParams(), ha.HoverAdaptParams(enabled=False)
    for hp, want in ((on, -G * (1.0 - 1.0 / 1.35)), (off, 0.0)):
        sk, est = sink.SinkState(), ha.start(H)
        for k in range(4):
            sk, est = sink.sample(sk, P, est, hp, k * DT, 0.0, H, 0.0, 0.0, G)
        assert sk.deficit_m_s2 == pytest.approx(want, abs=1e-9)
        assert (est.t_s is not None) is hp.enabled
