"""The pure autopilot personalities: messages in (real packed/parsed MAVLink 2), messages
out, with explicit simulated time. No sockets."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: N812

from sim_bridge.personality.ardupilot import ArduCopterPersonality
from sim_bridge.personality.common import VehicleView
from sim_bridge.personality.px4 import Px4Personality

_tx = M.MAVLink(None, srcSystem=255, srcComponent=190)
_rx = M.MAVLink(None)
_rx.robust_parsing = True


def wire(msg):
    """Pack as a client would and parse as the emulator does."""
    out = _rx.parse_buffer(msg.pack(_tx))
    assert out and len(out) == 1
    return out[0]


def view(t: float, z: float = -4.0, landed: bool = False, armed: bool = True,
         rc: float | None = None) -> VehicleView:
    return VehicleView(t, np.array([0.0, 0.0, z]), np.zeros(3), np.eye(3), np.zeros(3),
                       np.array([0.0, 0.0, -9.81]), armed, landed, 0.365, rc_throttle_us=rc)


def sp(mask=128, rates=(0.0, 0.0, 0.0), thrust=0.5, target=1, q=(1.0, 0.0, 0.0, 0.0)):
    return wire(M.MAVLink_set_attitude_target_message(0, target, 1, mask, list(q), *rates,
                                                      thrust))


def cmd(command, *p, target=1):
    p = [*p, *([0.0] * (7 - len(p)))]
    return wire(M.MAVLink_command_long_message(target, 1, command, 0, *p))


def acks(out):
    return [m for m in out if m.get_type() == "COMMAND_ACK"]


def stream(ap, t0: float, t1: float, hz: float, rc: float | None = None, **kw) -> float:
    t = t0
    while t < t1 - 1e-9:
        ap.handle(sp(**kw), view(t, rc=rc))
        ap.tick(view(t, rc=rc))
        t += 1.0 / hz
    return t


# --- PX4 --------------------------------------------------------------------------


def test_px4_heartbeat_and_mode_encoding() -> None:
    ap = Px4Personality(view0=view(0.0))
    hb = ap.tick(view(0.0))[0]
    assert (hb.type, hb.autopilot) == (2, 12)
    assert hb.custom_mode == (4 << 16) | (3 << 24)  # AUTO_LOITER (Hold)
    assert hb.base_mode & 1 and hb.base_mode & 128


def test_px4_strict_offboard_entry_option_needs_more_than_2hz_for_1s() -> None:
    """``strict_offboard_entry`` (off by default: PX4 wants one setpoint, see
    test_emulator_parity): a > 2 Hz stream during >= 1 s."""
    ap = Px4Personality(view0=view(0.0), strict_offboard_entry=True)
    set_off = cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    a = acks(ap.handle(set_off, view(0.1)))[0]
    assert a.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    t = 0.2
    t = stream(ap, t, t + 3.0, 1.5)  # 1.5 Hz: not enough
    assert acks(ap.handle(set_off, view(t)))[0].result != M.MAV_RESULT_ACCEPTED
    t = stream(ap, t, t + 0.9, 20.0)  # 0.9 s at 20 Hz: not yet
    assert acks(ap.handle(set_off, view(t)))[0].result != M.MAV_RESULT_ACCEPTED
    t = stream(ap, t, t + 0.2, 20.0)
    assert acks(ap.handle(set_off, view(t)))[0].result == M.MAV_RESULT_ACCEPTED
    assert ap.mode_name == "OFFBOARD"


@pytest.mark.parametrize("act,rc,mode", [
    (5, None, "AUTO_LOITER"), (4, None, "AUTO_LAND"), (1, 1500.0, "ALTCTL"),
    (1, None, "ALTCTL"), (0, 1500.0, "POSCTL"), (0, None, "POSCTL")])
def test_px4_offboard_loss_after_com_of_loss_t(act: int, rc: float | None, mode: str) -> None:
    """COM_OBL_RC_ACT's mode, shown in the heartbeat with or without RC (without RC the
    manual modes descend: test_emulator_parity)."""
    ap = Px4Personality(params={"COM_OBL_RC_ACT": act}, view0=view(0.0))
    t = stream(ap, 0.0, 1.5, 50.0, rc=rc)
    ap.handle(cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0), view(t, rc=rc))
    t_last = t - 0.02  # last setpoint
    assert ap.next_deadline_s() == pytest.approx(t_last + 1.0)
    tt = t
    while ap.mode_name == "OFFBOARD":
        ap.tick(view(tt, rc=rc))
        tt += 0.001
    assert tt - 0.001 - t_last == pytest.approx(1.0, abs=0.0015)
    assert ap.mode_name == mode


def test_px4_setpoint_interpretation_strict_option() -> None:
    """With ``strict_setpoints`` unusable values are rejected (the default applies them
    as PX4 does: test_emulator_parity)."""
    ap = Px4Personality(view0=view(0.0), strict_setpoints=True)
    t = stream(ap, 0.0, 1.2, 50.0)
    ap.handle(cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0), view(t))
    ap.handle(sp(rates=(0.1, 0.2, 0.3), thrust=0.4), view(t))
    d = ap.demand(view(t))
    assert d.kind == "rates" and d.omega_B_rad_s == pytest.approx((0.1, 0.2, 0.3))
    assert d.throttle == pytest.approx(0.4)
    ap.handle(sp(mask=128 | 4, rates=(0.1, 0.2, 0.3)), view(t))  # yaw ignored -> 0
    assert ap.demand(view(t)).omega_B_rad_s == pytest.approx((0.1, 0.2, 0.0))
    n = ap.counters.rejected_setpoints
    ap.handle(sp(mask=128 | 1, rates=(0.1, 0.2, 0.3)), view(t))  # roll ignored: not rates
    assert ap.counters.rejected_setpoints == n + 1
    ap.handle(sp(rates=(math.nan, 0.0, 0.0)), view(t))
    ap.handle(sp(thrust=1.5), view(t))
    ap.handle(sp(rates=(0.0, 50.0, 0.0)), view(t))
    assert ap.counters.nan_setpoints == 1 and ap.counters.rejected_setpoints == n + 3
    assert ap.demand(view(t)).omega_B_rad_s == pytest.approx((0.1, 0.2, 0.0))  # unchanged
    ap.handle(sp(mask=7, q=(math.cos(0.1), math.sin(0.1), 0.0, 0.0), thrust=0.4), view(t))
    assert ap.demand(view(t)).kind == "attitude"


def test_px4_commands_params_streams() -> None:
    ap = Px4Personality(view0=view(0.0))
    assert acks(ap.handle(cmd(31999), view(0.0)))[0].result == M.MAV_RESULT_UNSUPPORTED
    assert ap.counters.unknown_commands == 1
    assert ap.handle(cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, target=9), view(0.0)) == []
    assert ap.counters.wrong_target_system == 1 and ap.armed
    out = ap.handle(cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 0), view(0.0))
    assert acks(out)[0].result == M.MAV_RESULT_TEMPORARILY_REJECTED and ap.armed  # flying
    assert acks(ap.handle(cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1), view(0.0)))[0].result == 0
    out = ap.handle(cmd(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION), view(0))
    assert [m.get_type() for m in out] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    # PARAM: float and bytewise int32
    out = ap.handle(wire(M.MAVLink_param_request_read_message(1, 1, b"MPC_THR_HOVER", -1)),
                    view(0))
    assert out[0].param_value == pytest.approx(0.39)
    out = ap.handle(wire(M.MAVLink_param_request_read_message(1, 1, b"COM_OBL_RC_ACT", -1)),
                    view(0))
    assert struct.unpack("<i", struct.pack("<f", out[0].param_value))[0] == 0  # Position
    out = ap.handle(wire(M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 0.5, 9)), view(0))
    assert out[0].param_value == pytest.approx(0.5) and ap.params["COM_OF_LOSS_T"] == 0.5
    n = len(ap.handle(wire(M.MAVLink_param_request_list_message(1, 1)), view(0)))
    assert n >= 8
    # default stream rates, then SET_MESSAGE_INTERVAL
    counts: dict[str, int] = {}
    for k in range(1000):
        for m in ap.tick(view(1.0 + k * 0.001)):
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    assert counts["ATTITUDE"] == 100 and counts["ATTITUDE_QUATERNION"] == 50
    assert counts["HIGHRES_IMU"] == 50 and counts["ODOMETRY"] == 30
    assert counts["LOCAL_POSITION_NED"] == 30 and counts["SYS_STATUS"] == 5
    assert counts["ATTITUDE_TARGET"] == 10 and counts["HEARTBEAT"] == 1
    ap.handle(cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 5000), view(2.0))
    n_att = sum(m.get_type() == "ATTITUDE" for k in range(1000)
                for m in ap.tick(view(2.0 + k * 0.001)))
    assert n_att == 200


# --- ArduPilot -----------------------------------------------------------------------


def test_ardupilot_quiet_until_asked_and_heartbeat() -> None:
    ap = ArduCopterPersonality(view0=view(0.0))
    types = {m.get_type() for k in range(3000) for m in ap.tick(view(k * 0.001))}
    assert types == {"HEARTBEAT"}
    hb = ap.heartbeat(view(0.0))
    assert (hb.autopilot, hb.type, hb.custom_mode) == (3, 2, 5)
    assert hb.base_mode == 81 + 8 + 128 and hb.system_status == 4
    ap.handle(cmd(M.MAV_CMD_DO_SET_MODE, 1, 20), view(3.0))
    assert ap.heartbeat(view(3.0)).base_mode == 89 + 128  # GUIDED_NOGPS: guided flag (SITL)
    ap.handle(cmd(M.MAV_CMD_DO_SET_MODE, 1, 2), view(3.0))
    assert ap.heartbeat(view(3.0)).base_mode == 81 + 128  # ALT_HOLD: none (SITL)
    ap.handle(cmd(M.MAV_CMD_DO_SET_MODE, 1, 20), view(3.0))
    assert ap.heartbeat(view(3.0, z=0.0, landed=True)).system_status == 3
    ap.handle(wire(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_EXTRA1, 10,
                                                         1)), view(3.0))
    n = sum(m.get_type() == "ATTITUDE" for k in range(1000)
            for m in ap.tick(view(3.0 + k * 0.001)))
    assert n == 10
    a = acks(ap.handle(cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, 83, 1e5), view(4.0)))[0]
    assert a.result == M.MAV_RESULT_ACCEPTED
    tgt = [m for k in range(200) for m in ap.tick(view(4.0 + k * 0.001))
           if m.get_type() == "ATTITUDE_TARGET"]
    assert tgt and tgt[0].type_mask == 0
    out = ap.handle(cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5), view(4.0))
    assert acks(out)[0].result == M.MAV_RESULT_DENIED  # SITL (NOTES.md, ap_boot)
    assert [m.text for m in out if m.get_type() == "STATUSTEXT"] == [
        "No ap_message for mavlink id (9999)"]


def test_ardupilot_setpoint_rules_and_thrust_interpretation() -> None:
    ap = ArduCopterPersonality(view0=view(0.0))
    assert ap.handle(sp(rates=(0.5, 0, 0)), view(0.1)) == []  # never acked
    assert ap.counters.setpoints_ignored_mode == 1 and ap.demand(view(0.1)).kind != "rates"
    out = ap.handle(cmd(M.MAV_CMD_DO_SET_MODE, 1, 99), view(0.2))
    assert acks(out)[0].result == M.MAV_RESULT_FAILED
    assert any(m.get_type() == "STATUSTEXT" and "No such mode 99" in m.text for m in out)
    assert acks(ap.handle(cmd(M.MAV_CMD_DO_SET_MODE, 1, 4), view(0.3)))[0].result == 0
    ap.handle(sp(rates=(0.5, 0.0, 0.0), thrust=0.6), view(0.4))
    d = ap.demand(view(0.4))
    assert d.kind == "rates" and d.climb_rate_m_s == pytest.approx(0.5)  # 250 cm/s * 0.2
    ap.handle(sp(thrust=0.3), view(0.45))
    assert ap.demand(view(0.45)).climb_rate_m_s == pytest.approx(-0.6)  # 150 cm/s * 0.4
    ap.handle(sp(thrust=0.5), view(0.5))
    assert ap.demand(view(0.5)).climb_rate_m_s == 0.0
    # a partial rate mask is silently ignored; the last setpoint is kept
    ap.handle(sp(mask=128 | 4, rates=(1.0, 0.0, 0.0)), view(0.6))
    assert ap.demand(view(0.6)).omega_B_rad_s == (0.0, 0.0, 0.0)
    assert ap.counters.rejected_setpoints == 1
    # GUID_OPTIONS bit 3: thrust is thrust
    ap.handle(wire(M.MAVLink_param_set_message(1, 1, b"GUID_OPTIONS", 8, 6)), view(0.7))
    ap.handle(sp(thrust=0.369), view(0.8))
    d = ap.demand(view(0.8))
    assert d.throttle == pytest.approx(0.369) and d.climb_rate_m_s is None
    # bit 64 (throttle ignore): rejects and holds
    ap.handle(sp(mask=128 | 64, rates=(1.0, 0.0, 0.0)), view(0.9))
    assert ap.demand(view(0.9)).kind == "level"
    # GUID_TIMEOUT: 3 s after the last setpoint, level + hold, same mode, armed
    ap.handle(sp(rates=(0.2, 0.0, 0.0), thrust=0.4), view(1.0))
    t = 1.0
    while ap.demand(view(t)).kind == "rates":
        ap.tick(view(t))
        t += 0.001
    assert t - 0.001 - 1.0 == pytest.approx(3.0, abs=0.0015)
    d = ap.demand(view(t))
    assert d.kind == "level" and d.hold_z_W_m == -4.0 and ap.mode_name == "GUIDED" and ap.armed


def test_ardupilot_arming() -> None:
    ap = ArduCopterPersonality(armed=False, view0=view(0.0, z=0.0, landed=True, armed=False))
    out = ap.handle(cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1), view(0.0, z=0.0, landed=True))
    assert acks(out)[0].result == 0 and any(
        m.get_type() == "STATUSTEXT" and m.text == "Arming motors" for m in out)
    out = ap.handle(cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 0), view(1.0, z=-3.0))
    assert acks(out)[0].result == M.MAV_RESULT_FAILED and ap.armed  # in flight, no force
    out = ap.handle(cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196), view(1.0, z=-3.0))
    assert acks(out)[0].result == 0 and not ap.armed


def test_bad_data_is_classified() -> None:
    ap = Px4Personality(view0=view(0.0))
    buf = sp().pack(_tx)
    rx = M.MAVLink(None)
    rx.robust_parsing = True
    bad = bytearray(buf)
    bad[-1] ^= 0xFF  # CRC
    for m in rx.parse_buffer(bytes(bad)) or []:
        ap.handle(m, view(0.0))
    assert ap.counters.crc_errors == 1
    for m in rx.parse_buffer(b"\x01\x02\x03garbage") or []:
        ap.handle(m, view(0.0))
    assert ap.counters.bad_packets >= 1
