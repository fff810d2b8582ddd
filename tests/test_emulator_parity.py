"""Parity of the emulated PX4 / ArduCopter with the real firmware (issue 10's table and
the firmware's code; docs/emulator.md "Parity with the real autopilots" cites each row's
source). In process: the real emulator (plant + personality + loops), real packed and
parsed MAVLink 2, time driven by the test."""

from __future__ import annotations

import copy
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: N812

from sim_bridge.emulator import Emulator
from sim_bridge.emulator_config import default_scenario, load_emulator
from sim_bridge.world_config import load_world

REPO = Path(__file__).resolve().parents[1]
_tx = M.MAVLink(None, srcSystem=255, srcComponent=190)
_rx = M.MAVLink(None)
HOVER = 0.365  # true hover throttle of the built-in PX4-flavour vehicle


def wire(msg: Any) -> Any:
    return _rx.parse_buffer(msg.pack(_tx))[0]


def make(flavour: str = "px4", world: dict[str, Any] | None = None, **autopilot: Any) -> Emulator:
    doc = default_scenario(flavour)
    doc["autopilot"].update(autopilot)
    for sec, kv in (world or {}).items():
        doc.setdefault(sec, {}).update(kv)
    cfg, d = load_emulator(copy.deepcopy(doc))
    return Emulator(load_world(d), cfg)


def sp(rates=(0.0, 0.0, 0.0), thrust=HOVER, mask=128, q=(1.0, 0.0, 0.0, 0.0)) -> Any:
    return wire(M.MAVLink_set_attitude_target_message(0, 1, 1, mask, list(q), *rates, thrust))


def cmd(command: int, *p: float) -> Any:
    p = (*p, *([0.0] * (7 - len(p))))
    return wire(M.MAVLink_command_long_message(1, 1, command, 0, *p))


def set_offboard() -> Any:
    return cmd(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)


def ack_of(out: list[Any]) -> Any:
    acks = [m for m in out if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1, out
    return acks[0]


def run(e: Emulator, secs: float, msg: Any = None, hz: float = 50.0) -> list[Any]:
    """Step ``secs`` of simulated time (sending ``msg`` at ``hz``); what was sent."""
    out: list[Any] = []
    every = max(1, round(1.0 / hz / e.dt_s))
    for k in range(round(secs / e.dt_s)):
        if msg is not None and k % every == 0:
            out += e.handle(msg)
        out += e.step()
    return out


def types(out: list[Any]) -> Counter[str]:
    return Counter(m.get_type() for m in out)


def heartbeat(e: Emulator) -> Any:
    return e.personality.heartbeat(e.view())


# --- PX4: OFFBOARD entry --------------------------------------------------------------


@pytest.mark.parametrize("age_s,granted", [(None, False), (0.05, True), (0.8, True),
                                           (1.2, False)])
def test_px4_offboard_entry_one_setpoint_within_com_of_loss_t(age_s: float | None,
                                                               granted: bool) -> None:
    """Armed: one setpoint at most COM_OF_LOSS_T (1 s) old is enough; 1.2 s old or none:
    TEMPORARILY_REJECTED, and no text (issue 10, measured on PX4 1.15.2 SIH)."""
    e = make("px4")
    out: list[Any] = []
    if age_s is not None:
        out += e.handle(sp())
        out += run(e, age_s)
    out += e.handle(set_offboard())
    a = ack_of(out)
    assert a.result == (M.MAV_RESULT_ACCEPTED if granted else M.MAV_RESULT_TEMPORARILY_REJECTED)
    assert e.personality.mode_name == ("OFFBOARD" if granted else "AUTO_LOITER")
    assert types(out)["STATUSTEXT"] == 0


def test_px4_offboard_entry_disarmed_needs_no_setpoint() -> None:
    e = make("px4", start_armed=False, boot_s=0.0, world={"initial": {"p_W_m": [-4.5, -2.0, 0.0]}})
    assert ack_of(e.handle(set_offboard())).result == M.MAV_RESULT_ACCEPTED
    assert e.personality.mode_name == "OFFBOARD" and not e.personality.armed
    # armed in OFFBOARD without a signal: refused; with a fresh setpoint: armed
    arm = cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack_of(e.handle(arm)).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    e.handle(sp(thrust=0.0))
    assert ack_of(e.handle(arm)).result == M.MAV_RESULT_ACCEPTED


def test_px4_thrust_2_and_nan_rate_are_offboard_signal_mask_255_is_not() -> None:
    """Thrust 2.0 and a NaN roll rate count as offboard signal (granted); thrust is
    applied clipped to 1, a NaN rate keeps the last usable rates; mask 255 uses nothing
    and is refused (issue 10)."""
    e = make("px4")
    e.handle(sp(mask=255))
    assert ack_of(e.handle(set_offboard())).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    e.handle(sp(thrust=2.0))
    assert ack_of(e.handle(set_offboard())).result == M.MAV_RESULT_ACCEPTED
    assert e.personality.demand(e.view()).throttle == 1.0
    e.handle(sp(rates=(0.2, 0.0, 0.0)))
    e.handle(sp(rates=(math.nan, 0.0, 0.0)))
    d = e.personality.demand(e.view())
    assert d.omega_B_rad_s == pytest.approx((0.2, 0.0, 0.0))  # the last usable rates
    c = e.personality.counters
    assert (c.clipped_setpoints, c.nan_setpoints, c.rejected_setpoints) == (1, 1, 1)
    e2 = make("px4")
    e2.handle(sp(rates=(math.nan, 0.0, 0.0)))
    assert ack_of(e2.handle(set_offboard())).result == M.MAV_RESULT_ACCEPTED
    assert e2.personality.demand(e2.view()).omega_B_rad_s == (0.0, 0.0, 0.0)


# --- PX4: offboard loss, status, no STATUSTEXT -----------------------------------------


def test_px4_offboard_loss_default_position_without_rc_lands_and_disarms() -> None:
    """COM_OBL_RC_ACT = 0: the heartbeat shows POSCTL, system_status 5, and without
    manual control the vehicle descends (SITL 0.5-0.65 m/s EKF; here MPC_LAND_SPEED 0.7),
    lands and disarms COM_DISARM_LAND (2 s) after touch-down (SITL: 10.3 s after the loss
    from 4.2 m); then it reads OFFBOARD again, base_mode 1, system_status 0; no STATUSTEXT
    (NOTES.md, px4_flight probe)."""
    e = make("px4")
    assert e.personality.params["COM_OBL_RC_ACT"] == 0
    out = run(e, 0.5, sp())
    out += e.handle(set_offboard())
    out += run(e, 0.5, sp())
    t_last = e.t_s
    out += run(e, 1.05)
    ml = e.personality.mode_log
    assert ml[-1][1] == "POSCTL" and ml[-1][0] - t_last == pytest.approx(1.0, abs=0.03)
    hb = heartbeat(e)
    assert (hb.custom_mode, hb.base_mode, hb.system_status) == (3 << 16, 209,
                                                                 M.MAV_STATE_CRITICAL)
    out += run(e, 3.0)
    z0, t0 = e.state.p_W_m[2], e.t_s
    out += run(e, 1.0)
    descent = (e.state.p_W_m[2] - z0) / (e.t_s - t0)
    assert descent == pytest.approx(0.7, abs=0.07)  # MPC_LAND_SPEED, 10 %
    t_touch = None
    while e.personality.armed and e.t_s < 30.0:
        out += run(e, 0.05)
        if t_touch is None and e.view().landed:
            t_touch = e.t_s
    assert t_touch is not None and not e.personality.armed
    assert e.t_s - t_touch == pytest.approx(2.0, abs=0.1)  # COM_DISARM_LAND
    # loss -> disarm: 4 m at 0.7 m/s + the 0.3 s ramp + 2 s (SITL: 10.3 s from 4.2 m at
    # its slower 0.5-0.65 m/s and with its land detector's own delay)
    assert e.t_s - (t_last + 1.0) == pytest.approx(4.0 / 0.7 + 0.3 + 2.0, abs=0.3)
    assert abs(e.state.p_W_m[2]) < 0.03
    hb = heartbeat(e)
    assert (e.personality.mode_name, hb.base_mode, hb.system_status) == ("OFFBOARD", 1, 0)
    assert types(out)["STATUSTEXT"] == 0


def test_px4_offboard_loss_position_with_rc_holds() -> None:
    e = make("px4", rc_connected=True)
    run(e, 0.5, sp())
    e.handle(set_offboard())
    z = e.state.p_W_m[2]
    run(e, 4.0)
    assert e.personality.mode_name == "POSCTL"
    assert abs(e.state.p_W_m[2] - z) < 0.2 and e.personality.armed


def test_px4_posctl_needs_manual_control() -> None:
    """POSCTL / ALTCTL without manual control: TEMPORARILY_REJECTED; with MANUAL_CONTROL
    at 20 Hz: ACCEPTED, base_mode 209 (NOTES.md, px4_flight / px4_modes probes)."""
    e = make("px4")
    for main in (3, 2):
        assert ack_of(e.handle(cmd(M.MAV_CMD_DO_SET_MODE, 1, main, 0))).result == \
            M.MAV_RESULT_TEMPORARILY_REJECTED
    mc = wire(M.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0))
    run(e, 0.5, mc, hz=20.0)
    assert ack_of(e.handle(cmd(M.MAV_CMD_DO_SET_MODE, 1, 3, 0))).result == 0
    assert heartbeat(e).base_mode == 209 and e.personality.mode_name == "POSCTL"


def test_px4_base_mode_and_system_status() -> None:
    """OFFBOARD rates 129, POSCTL 209 (issue 10); Hold 157; system_status 0 before the
    estimator is ready, then 3 / 4."""
    e = make("px4", start_armed=False, boot_s=2.0, world={"initial": {"p_W_m": [-4.5, -2.0, 0.0]}})
    out = run(e, 1.5)
    assert heartbeat(e).system_status == M.MAV_STATE_UNINIT
    assert types(out)["ATTITUDE"] == 0 and types(out)["GLOBAL_POSITION_INT"] == 0
    assert types(out)["HIGHRES_IMU"] > 50  # the sensors stream from the start
    assert ack_of(e.handle(cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1))).result == \
        M.MAV_RESULT_TEMPORARILY_REJECTED
    out = run(e, 1.0)
    assert types(out)["ATTITUDE"] == pytest.approx(50, abs=2)  # from t = 2 s, 100 Hz
    hb = heartbeat(e)
    assert (hb.base_mode, hb.system_status) == (1 + 4 + 8 + 16, M.MAV_STATE_STANDBY)
    e2 = make("px4")
    assert heartbeat(e2).base_mode == 157 and heartbeat(e2).system_status == M.MAV_STATE_ACTIVE
    e2.handle(sp())
    e2.handle(set_offboard())
    assert heartbeat(e2).base_mode == 129
    e2.personality.pilot_switch("POSCTL", e2.view())
    assert heartbeat(e2).base_mode == 209


# --- PX4: streams, message interval, ATTITUDE_TARGET, params, hover ----------------------


def test_px4_default_streams_and_rates() -> None:
    """The onboard-link set measured on SITL (NOTES.md, px4_boot / px4_flight):
    GLOBAL_POSITION_INT 50 Hz and the others (+- 1 message over 2 s); no CAMERA_TRIGGER;
    RC_CHANNELS only with an RC."""
    e = make("px4")
    run(e, 0.5)
    n = types(run(e, 2.0))
    want = {"ATTITUDE": 200, "GLOBAL_POSITION_INT": 100, "ATTITUDE_QUATERNION": 100,
            "HIGHRES_IMU": 100, "LOCAL_POSITION_NED": 60, "ODOMETRY": 60, "ALTITUDE": 20,
            "VFR_HUD": 20, "ATTITUDE_TARGET": 20, "SERVO_OUTPUT_RAW": 20, "GPS_RAW_INT": 16,
            "TIMESYNC": 20, "SYS_STATUS": 10, "EXTENDED_SYS_STATE": 10, "SYSTEM_TIME": 2,
            "ESTIMATOR_STATUS": 2, "HEARTBEAT": 2, "HOME_POSITION": 1, "BATTERY_STATUS": 1,
            "SCALED_PRESSURE": 2, "VIBRATION": 1}
    for k, v in want.items():
        assert abs(n[k] - v) <= 1, (k, n[k])
    assert n["RC_CHANNELS"] == 0 and n["STATUSTEXT"] == 0 and n["CAMERA_TRIGGER"] == 0
    assert not e.sends_camera_trigger()
    e_rc = make("px4", rc_connected=True, rc_throttle_us=1500.0)
    rc = [m for m in run(e_rc, 1.0) if m.get_type() == "RC_CHANNELS"]
    assert len(rc) == 20 and rc[0].chan3_raw == 1500


def test_px4_set_message_interval_and_request_message() -> None:
    """ACCEPTED for any stream PX4 has (HIL_STATE_QUATERNION: ground truth), FAILED /
    DENIED for a message it has no stream for (issue 10; mavlink_receiver)."""
    e = make("px4")
    hil = M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
    assert ack_of(e.handle(cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, hil, 2e4))).result == 0
    got = [m for m in run(e, 1.0) if m.get_type() == "HIL_STATE_QUATERNION"]
    assert len(got) == 50 and got[-1].time_usec == 0  # PX4 leaves it 0 (NOTES.md)
    q = np.array(got[-1].attitude_quaternion)
    assert abs(q[0]) > 0.99 and got[-1].alt == pytest.approx(488.0e3 + 4.0e3, abs=20)
    simstate = M.MAVLINK_MSG_ID_SIMSTATE  # ArduPilot's: PX4 has no stream for it
    assert ack_of(e.handle(cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, simstate, 2e4))).result == \
        M.MAV_RESULT_FAILED
    out = e.handle(cmd(M.MAV_CMD_REQUEST_MESSAGE, hil))
    assert ack_of(out).result == 0 and types(out)["HIL_STATE_QUATERNION"] == 1
    assert ack_of(e.handle(cmd(M.MAV_CMD_REQUEST_MESSAGE, simstate))).result == \
        M.MAV_RESULT_DENIED


def test_px4_attitude_target_frozen_in_offboard_rates() -> None:
    """In OFFBOARD rates: type_mask 0, the commanded rates, and q / thrust /
    time_boot_ms frozen at the last attitude setpoint (issue 10)."""
    e = make("px4")
    run(e, 0.5, sp())
    e.handle(set_offboard())
    t_entry_ms = e.t_s * 1000.0
    out = run(e, 1.0, sp(rates=(0.1, -0.05, 0.2), thrust=0.42))
    at = [m for m in out if m.get_type() == "ATTITUDE_TARGET"][2:]
    assert len(at) >= 7
    assert {m.type_mask for m in at} == {0}
    assert {m.time_boot_ms for m in at} == {at[0].time_boot_ms}
    assert abs(at[0].time_boot_ms - t_entry_ms) <= 5.0  # the Hold setpoint before entry
    assert {tuple(m.q) for m in at} == {tuple(at[0].q)}
    assert {m.thrust for m in at} == {at[0].thrust} and abs(at[0].thrust - 0.42) > 0.02
    for m in at:
        assert (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate) == \
            pytest.approx((0.1, -0.05, 0.2), abs=1e-6)
    # in Hold the attitude controller publishes: time_boot_ms follows the clock
    e2 = make("px4")
    at2 = [m for m in run(e2, 1.0) if m.get_type() == "ATTITUDE_TARGET"]
    assert at2[-1].time_boot_ms - at2[0].time_boot_ms >= 800


@pytest.mark.parametrize("flavour,name,value,clamped", [
    ("px4", "MPC_THR_HOVER", 0.95, 0.8), ("ardupilot", "GUID_TIMEOUT", 9.0, 5.0)])
def test_param_set_out_of_range_is_accepted(flavour: str, name: str, value: float,
                                            clamped: float) -> None:
    """PX4 and ArduPilot store any finite value (their modules constrain it when used);
    ``strict_params`` refuses it."""
    e = make(flavour)
    out = e.handle(wire(M.MAVLink_param_set_message(1, 1, name.encode(), value, 9)))
    assert out[0].param_value == pytest.approx(value)
    assert e.personality.params[name] == pytest.approx(clamped)
    s = make(flavour, strict_params=True)
    out = s.handle(wire(M.MAVLink_param_set_message(1, 1, name.encode(), value, 9)))
    assert out[0].param_value != pytest.approx(value) and s.personality.counters.bad_params == 1


def test_px4_hover_0493_with_mpc_thr_hover_05() -> None:
    """configs/emulator/px4_sih.yaml: SIH's quad hovers at 0.493 with MPC_THR_HOVER 0.5
    (issue 10); the vertical loop converges on the true hover."""
    cfg, doc = load_emulator(REPO / "configs" / "emulator" / "px4_sih.yaml")
    assert cfg.boot_s == 0.0  # starts hovering: booted long ago
    off = copy.deepcopy(doc)
    off["autopilot"]["start_armed"] = False
    off["camera"]["calibration"] = cfg.camera.calibration
    assert load_emulator(off)[0].boot_s == 35.0  # a power-on: PX4 SIH's ~35 s
    e = Emulator(load_world(doc), cfg)
    assert e.personality.params["MPC_THR_HOVER"] == 0.5
    out = run(e, 8.0)
    assert e.throttle == pytest.approx(0.493, abs=0.003)
    # SIH's gyro in Hold (NOTES.md): |omega| median 0.113, p90 0.196 rad/s (+- 10 %)
    w = [math.hypot(m.rollspeed, m.pitchspeed, m.yawspeed) for m in out
         if m.get_type() == "ATTITUDE"][-400:]
    assert np.median(w) == pytest.approx(0.113, rel=0.1)
    assert np.percentile(w, 90) == pytest.approx(0.196, rel=0.1)


# --- ArduCopter -----------------------------------------------------------------------


def test_ardupilot_extra1_brings_simstate_ahrs2_esc_at_the_same_rate() -> None:
    e = make("ardupilot")
    e.handle(wire(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_EXTRA1, 50,
                                                        1)))
    n = types(run(e, 1.0))
    for k in ("ATTITUDE", "SIMSTATE", "AHRS2", "ESC_TELEMETRY_1_TO_4"):
        assert n[k] == 50, (k, n[k])
    unknown = ack_of(e.handle(cmd(M.MAV_CMD_REQUEST_MESSAGE, 9999)))
    assert unknown.result == M.MAV_RESULT_FAILED  # handle_command_request_message


@pytest.mark.parametrize("mode,rc,vz", [("loiter", 1000.0, 2.5), ("alt_hold", 1000.0, 2.5),
                                        ("brake", 1000.0, 0.0), ("loiter", 1500.0, 0.0),
                                        ("loiter", 2000.0, -2.5)])
def test_ardupilot_modes_follow_the_throttle_stick(mode: str, rc: float, vz: float) -> None:
    """LOITER / ALT_HOLD take the climb rate from RC3 (1000 us: PILOT_SPEED_UP 2.5 m/s
    down, SITL measured ~2.4), BRAKE holds (issue 10; get_pilot_desired_climb_rate)."""
    e = make("ardupilot", start_mode=mode, rc_throttle_us=rc)
    run(e, 1.5)
    z0 = e.state.p_W_m[2]
    run(e, 0.5)
    v = (e.state.p_W_m[2] - z0) / 0.5
    assert v == pytest.approx(vz, abs=0.15)


def test_ardupilot_message_interval_acks_and_sim_state() -> None:
    """SITL (NOTES.md, ap_boot): SET_MESSAGE_INTERVAL SIM_STATE / SIMSTATE ACCEPTED,
    HIL_STATE_QUATERNION DENIED + 'No ap_message for mavlink id (115)'; SIM_STATE's float
    lat / lon carry degE7, lat_int / lon_int too, alt in metres AMSL."""
    e = make("ardupilot")
    for mid in (M.MAVLINK_MSG_ID_SIM_STATE, M.MAVLINK_MSG_ID_SIMSTATE):
        assert ack_of(e.handle(cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 2e4))).result == 0
    out = e.handle(cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
                       2e4))
    assert ack_of(out).result == M.MAV_RESULT_DENIED
    assert [m.text for m in out if m.get_type() == "STATUSTEXT"] == [
        "No ap_message for mavlink id (115)"]
    ss = [m for m in run(e, 1.0) if m.get_type() == "SIM_STATE"]
    assert len(ss) == 50
    m = ss[-1]
    assert m.lat == pytest.approx(m.lat_int, abs=64) and abs(m.lat_int + 353632610) < 1000
    assert m.alt == pytest.approx(584.0 + 4.0, abs=0.05)
