"""PX4 / ArduPilot profiles (pure): modes, heartbeat decoding, thrust normalisation,
streams, parameters; and the local -> autopilot clock map."""

from __future__ import annotations

import math

import pytest

from companion.link.autopilot import (
    TYPE_MASK_RATES_THRUST,
    AutopilotProfile,
    Flavour,
    ModeKind,
    ThrustMap,
    interval_us,
)
from companion.link.clock import ClockMap

PX4 = AutopilotProfile(Flavour.PX4)
APM = AutopilotProfile(Flavour.ARDUPILOT)


def test_type_mask_ignores_attitude_only() -> None:
    assert TYPE_MASK_RATES_THRUST == 128


def test_px4_modes_and_requests() -> None:
    assert PX4.control_mode == "OFFBOARD" and PX4.safe_mode_name == "HOLD"
    r = PX4.control_request()
    assert (r.param1, r.param2, r.param3) == (1.0, 6.0, 0.0)
    h = PX4.safe_request()
    assert (h.param1, h.param2, h.param3) == (1.0, 4.0, 3.0)
    # custom_mode = main << 16 | sub << 24, as PX4 sends it
    assert PX4.mode_name(6 << 16) == "OFFBOARD"
    assert PX4.mode_name(4 << 16 | 3 << 24) == "HOLD"
    assert PX4.mode_name(3 << 16) == "POSCTL"
    hb = PX4.heartbeat(157, 4 << 16 | 3 << 24)
    assert hb.kind is ModeKind.SAFE and hb.armed
    assert PX4.heartbeat(29, 6 << 16).kind is ModeKind.CONTROL
    assert not PX4.heartbeat(29, 6 << 16).armed
    assert PX4.heartbeat(157, 4 << 16 | 6 << 24).kind is ModeKind.OTHER  # LAND
    assert AutopilotProfile(Flavour.PX4, "POSCTL").safe_request().param2 == 3.0


def test_ardupilot_modes_params_and_streams() -> None:
    assert APM.control_mode == "GUIDED_NOGPS" and APM.control_request().param2 == 20.0
    assert APM.safe_mode_name == "LOITER" and APM.safe_request().param2 == 5.0
    assert AutopilotProfile(Flavour.ARDUPILOT, "BRAKE").safe_request().param2 == 17.0
    assert APM.heartbeat(81 + 128, 20).kind is ModeKind.CONTROL
    assert APM.heartbeat(81, 4).kind is ModeKind.OTHER  # GUIDED (with GPS) is not ours
    assert APM.required_params() == (("GUID_OPTIONS", 8.0),)
    assert APM.param_ok("GUID_OPTIONS", 8.0, 8.0)
    assert APM.param_ok("GUID_OPTIONS", 8.0, 9.0)  # other bits may stay set
    assert not APM.param_ok("GUID_OPTIONS", 8.0, 0.0)
    assert PX4.required_params() == ()
    assert APM.hover_param == "MOT_THST_HOVER" and PX4.hover_param == "MPC_THR_HOVER"
    assert APM.needs_data_stream_request and not PX4.needs_data_stream_request
    st = {s.message: s for s in APM.streams(100.0)}
    assert st["ATTITUDE"].rate_hz == 100.0 and st["ATTITUDE"].message_id == 30
    assert interval_us(100.0) == 10000 and interval_us(0.0) == -1


def test_bad_safe_mode_is_refused_with_the_choices() -> None:
    with pytest.raises(ValueError, match="LOITER"):
        AutopilotProfile(Flavour.ARDUPILOT, "HOLD")


def test_thrust_map_through_the_measured_hover() -> None:
    tm = ThrustMap(hover_throttle=0.365, hover_thrust_N=5.0 * 9.81)
    assert tm.throttle(49.05) == pytest.approx(0.365, abs=1e-12)
    assert tm.throttle(1.1 * 49.05) == pytest.approx(0.4015, abs=1e-12)
    assert tm.throttle(0.0) == 0.05 and tm.throttle(1e6) == 0.95  # clipped
    assert tm.thrust_N(0.365) == pytest.approx(49.05)
    with pytest.raises(ValueError, match="not finite"):
        tm.throttle(math.nan)
    with pytest.raises(ValueError, match="outside"):
        ThrustMap(hover_throttle=0.99, hover_thrust_N=49.05)


def test_clock_map_follows_a_sped_up_autopilot() -> None:
    cm = ClockMap()
    with pytest.raises(ValueError):
        cm.boot_at(0.0)
    for k in range(200):  # autopilot at 3x wall time, offset 100 s
        cm = cm.add(0.01 * k, 100.0 + 0.03 * k)
    assert cm.rate == pytest.approx(3.0, rel=1e-9)
    assert cm.boot_at(2.5) == pytest.approx(100.0 + 7.5, abs=1e-9)
    assert cm.local_at(106.0) == pytest.approx(2.0, abs=1e-9)
    cm2 = cm.add(2.0, 0.5)  # autopilot rebooted: the map restarts
    assert cm2.resets == 1 and cm2.rate == 1.0 and cm2.boot_at(2.0) == 0.5
