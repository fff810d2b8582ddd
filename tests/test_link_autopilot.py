"""PX4 / ArduPilot profiles (pure): modes, heartbeat decoding, thrust normalisation,
streams, parameters; and the local -> autopilot clock map."""

from __future__ import annotations

import math
import struct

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
    assert APM.safe_mode_name == "BRAKE" and APM.safe_request().param2 == 17.0
    assert AutopilotProfile(Flavour.ARDUPILOT, "LOITER").safe_request().param2 == 5.0
    assert AutopilotProfile(Flavour.ARDUPILOT, "ALT_HOLD").safe_request().param2 == 2.0
    assert APM.heartbeat(81 + 128, 20).kind is ModeKind.CONTROL
    # GUIDED (with GPS) is another controller's: the vehicle is held, an engage starts
    assert APM.heartbeat(81, 4).kind is ModeKind.HOLD
    assert APM.heartbeat(81, 5).kind is ModeKind.HOLD  # LOITER, not the safe mode
    assert APM.heartbeat(81, 0).kind is ModeKind.OTHER  # STABILIZE: a pilot flies it
    # GUID_TIMEOUT 0.5 s: a dead daemon's vehicle levels and holds altitude within 1 s
    assert APM.required_params() == (("GUID_OPTIONS", 8.0), ("GUID_TIMEOUT", 0.5))
    assert APM.param_ok("GUID_TIMEOUT", 0.5, 0.5) and not APM.param_ok("GUID_TIMEOUT", 0.5, 3.0)
    assert APM.param_ok("GUID_OPTIONS", 8.0, 8.0)
    assert APM.param_ok("GUID_OPTIONS", 8.0, 9.0)  # other bits may stay set
    assert not APM.param_ok("GUID_OPTIONS", 8.0, 0.0)
    # COM_OBL_RC_ACT 5: a dead daemon's vehicle goes to Hold, not Position (which without
    # RC descends); PX4 takes its integers bytewise in the float's bytes
    assert PX4.required_params() == (("COM_OBL_RC_ACT", 5.0),)
    v, typ = PX4.param_wire("COM_OBL_RC_ACT", 5.0)
    assert typ == 6 and struct.pack("<f", v) == struct.pack("<i", 5)
    assert APM.param_wire("GUID_OPTIONS", 8.0) == (8.0, 6)
    assert APM.param_wire("GUID_TIMEOUT", 0.5) == (0.5, 9)
    assert APM.hover_param == "MOT_THST_HOVER" and PX4.hover_param == "MPC_THR_HOVER"
    assert APM.needs_data_stream_request and not PX4.needs_data_stream_request
    st = {s.message: s for s in APM.streams(100.0)}
    assert st["ATTITUDE"].rate_hz == 100.0 and st["ATTITUDE"].message_id == 30
    assert interval_us(100.0) == 10000 and interval_us(0.0) == -1


def test_bad_safe_mode_is_refused_with_the_choices() -> None:
    with pytest.raises(ValueError, match="BRAKE"):
        AutopilotProfile(Flavour.ARDUPILOT, "HOLD")


@pytest.mark.parametrize("main,sub,name", [
    (1, 0, "MANUAL"), (2, 0, "ALTCTL"), (3, 0, "POSCTL"), (4, 1, "READY"), (4, 2, "TAKEOFF"),
    (4, 3, "HOLD"), (4, 4, "MISSION"), (4, 5, "RTL"), (4, 6, "LAND"), (4, 9, "PRECLAND"),
    (5, 0, "ACRO"), (6, 0, "OFFBOARD"), (7, 0, "STABILIZED"), (8, 0, "RATTITUDE"),
    (9, 0, "PX4_9_0")])
def test_px4_main_modes_as_px4_custom_mode_h(main: int, sub: int, name: str) -> None:
    """PX4's STABILIZED is main mode 7 (it was labelled on 8, RATTITUDE)."""
    assert PX4.mode_name(main << 16 | sub << 24) == name
    kind = {"OFFBOARD": ModeKind.CONTROL, "HOLD": ModeKind.SAFE,
            "POSCTL": ModeKind.HOLD}.get(name, ModeKind.OTHER)
    assert PX4.heartbeat(129, main << 16 | sub << 24).kind is kind


def test_safe_mode_never_one_that_descends_on_the_stick() -> None:
    from companion.link.safemode import Sensors, choose

    A, X = Flavour.ARDUPILOT, Flavour.PX4
    # ArduPilot with a position estimate: BRAKE, whatever the stick
    c = choose(A, "", Sensors(True, 1000))
    assert (c.mode, c.safe) == ("BRAKE", True)
    # none, stick low (SITL's RC3 1000 us) or no RC: ALT_HOLD would descend -> no safe mode
    for rc in (1000, None):
        c = choose(A, "", Sensors(False, rc))
        assert c.mode == "BRAKE" and not c.safe and "descend" in c.reason, c.line()
        assert c.line().startswith("NO SAFE MODE")
    # none, stick centred (dead band THR_DZ 100 us around mid): ALT_HOLD with a warning
    c = choose(A, "", Sensors(False, 1550))
    assert (c.mode, c.safe) == ("ALT_HOLD", True) and "follows the throttle" in c.warnings[0]
    assert not choose(A, "", Sensors(False, 1650)).safe  # above the band: it would climb
    # a configured LOITER with RC3 low (LOITER descended at 2.4 m/s): BRAKE instead, said
    c = choose(A, "LOITER", Sensors(True, 1000))
    assert c.mode == "BRAKE" and c.safe and "LOITER is not used" in c.reason
    # without a position estimate nothing holds: LOITER named as unsafe
    c = choose(A, "LOITER", Sensors(False, 1000))
    assert c.mode == "LOITER" and not c.safe and "descend" in c.reason
    assert choose(A, "LOITER", Sensors(True, 1500)).mode == "LOITER"  # stick centred
    # PX4: Hold; without a position estimate no mode is safe
    assert choose(X, "", Sensors(True, None)) .mode == "HOLD"
    assert not choose(X, "", Sensors(False, None)).safe
    # COM_OBL_RC_ACT 0 (Position, PX4's default) descends and lands without RC: a warning
    c = choose(X, "", Sensors(True, None, {"COM_OBL_RC_ACT": 0.0}))
    assert c.safe and "COM_OBL_RC_ACT = 0 (Position)" in c.warnings[0]
    assert choose(X, "", Sensors(True, None, {"COM_OBL_RC_ACT": 5.0})).warnings == ()


def test_mode_changes_confirmed_by_command_ack() -> None:
    from companion.link.modeack import ModeRequests

    m = ModeRequests().sent("OFFBOARD", 10.0, "HOLD")
    assert not m.may_send("OFFBOARD", 10.5, 1.0)  # no duplicate while the ACK is awaited
    assert m.may_send("HOLD", 10.5, 1.0) and m.may_send("OFFBOARD", 11.0, 1.0)
    m2, ok, why = m.on_ack(1, 10.05)
    assert ok is None and why == "autopilot refused OFFBOARD: TEMPORARILY_REJECTED"
    assert m2.may_send("OFFBOARD", 10.06, 1.0)  # refused: may retry
    for res, name in ((2, "DENIED"), (4, "FAILED")):
        assert m.on_ack(res, 10.1)[2] == f"autopilot refused OFFBOARD: {name}"
    m3, ok, why = m.on_ack(0, 10.05)
    assert ok == "OFFBOARD" and why is None
    # a heartbeat still showing HOLD 0.3 s after the ACK was sent before the switch
    m4, use = m3.heartbeat("HOLD", 10.35)
    assert not use
    m5, use = m4.heartbeat("OFFBOARD", 11.0)
    assert use and m5.acked is None
    assert m5.heartbeat("HOLD", 11.1)[1]  # later: a real switch back (the pilot)
    assert m3.heartbeat("HOLD", 11.6)[1]  # past the grace: believed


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
