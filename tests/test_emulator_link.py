"""A pymavlink client sees the PX4 and ArduPilot rules of the real autopilots, and bad
input is survived and counted: real `sim-bridge serve` processes, real sockets."""

from __future__ import annotations

import csv
import math
import os
import random
import socket
import time
from pathlib import Path

import yaml

from sim_bridge.emulator_config import default_scenario
from tests.emulator_helpers import (
    client,
    command,
    served,
    sleep_draining,
    time_boot_s,
)
from tests.lockstep_client import Lockstep

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

M = mavutil.mavlink
OFFBOARD = 6 << 16
HOLD = (4 << 16) | (3 << 24)
POSCTL = 3 << 16


def _sp(c, rates=(0.0, 0.0, 0.0), thrust=0.365, mask=128, target=1, q=(1.0, 0.0, 0.0, 0.0)):
    c.mav.set_attitude_target_send(0, target, 1, mask, list(q), *rates, thrust)


def _stream(c, duration_sim_s: float, speed: float, hz: float = 20.0, **kw) -> None:
    n = max(1, round(duration_sim_s * hz))
    t0 = time.monotonic()
    for i in range(n):
        _sp(c, **kw)
        sleep_draining(c, t0 + (i + 1) / hz / speed - time.monotonic())


def _ls_stream(ls: Lockstep, duration_sim_s: float, hz: float = 20.0, **kw) -> None:
    """Setpoints every 1/hz simulated seconds (the client drives time: exact rates)."""
    for _ in range(max(1, round(duration_sim_s * hz))):
        _sp(ls.c, **kw)
        ls.advance(1.0 / hz)


def _lockstep_client(s) -> Lockstep:
    ls = Lockstep(client(s))
    ls.start()
    return ls


def test_px4_offboard_needs_a_recent_setpoint_and_lands_on_loss(tmp_path: Path) -> None:
    """As PX4 1.15 (issue 10): OFFBOARD wants one setpoint at most COM_OF_LOSS_T old, is
    refused without text otherwise; on offboard loss COM_OBL_RC_ACT 0: POSCTL, status 5
    (without RC it descends and lands: test_emulator_parity). In lockstep: the script
    drives simulated time, so the ages and the loss time are exact on a loaded machine."""
    with served(tmp_path, "--lockstep", flavour="px4", speed=0.0) as s:
        ls = _lockstep_client(s)
        c = ls.c
        hb = ls.wait("HEARTBEAT", 3.0, lambda m: m.get_srcSystem() == 1)
        assert (hb.autopilot, hb.type) == (M.MAV_AUTOPILOT_PX4, M.MAV_TYPE_QUADROTOR)
        assert hb.custom_mode == HOLD and hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        # refused without a setpoint, and with one 1.2 s old (sim)
        a = ls.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        assert a.result == M.MAV_RESULT_TEMPORARILY_REJECTED
        _sp(c)
        ls.advance(1.25)
        assert ls.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == \
            M.MAV_RESULT_TEMPORARILY_REJECTED
        # one fresh setpoint: granted at once
        _sp(c)
        a = ls.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        assert a.result == M.MAV_RESULT_ACCEPTED
        assert ls.wait("HEARTBEAT", 3.0, lambda m: m.custom_mode == OFFBOARD)
        _ls_stream(ls, 1.0)
        _sp(c)  # the last setpoint, handled at the held marker's time
        t_last = ls.t_s
        log0 = len(ls.log)
        fs = ls.wait("HEARTBEAT", 5.0, lambda m: m.get_srcSystem() == 1 and
                     m.custom_mode == POSCTL)
        assert fs is not None, "no failsafe POSCTL"
        texts = [m.text for _, m in ls.log[log0:] if m.get_type() == "STATUSTEXT"]
        fs_seen = (ls.t_s, fs.system_status)  # the sync point it was sent by
        st = s.stop()
    # client's view: POSCTL within 1.0 +- 0.15 s of the last setpoint (COM_OF_LOSS_T = 1 s)
    print(f"offboard loss -> POSCTL after {fs_seen[0] - t_last:.3f} s (sim)")
    assert abs(fs_seen[0] - t_last - 1.0) <= 0.15, (t_last, fs_seen)
    assert fs_seen[1] == M.MAV_STATE_CRITICAL and texts == []
    modes = st["mode_log"]
    assert [m for _, m in modes][-2:] == ["OFFBOARD", "POSCTL"]
    assert abs(modes[-1][0] - t_last - 1.0) <= 0.15


def test_ardupilot_rules(tmp_path: Path) -> None:
    """ArduCopter's GUIDED rules; in lockstep, the script's streams and durations are
    exact in simulated time whatever the machine's load."""
    with served(tmp_path, "--lockstep", flavour="ardupilot", speed=0.0) as s:
        ls = _lockstep_client(s)
        c = ls.c
        hb = ls.wait("HEARTBEAT", 3.0, lambda m: m.get_srcSystem() == 1)
        assert (hb.autopilot, hb.type) == (M.MAV_AUTOPILOT_ARDUPILOTMEGA, M.MAV_TYPE_QUADROTOR)
        assert hb.custom_mode == 5 and hb.base_mode == 81 + 8 + 128 and hb.system_status == 4
        # no telemetry until asked
        seen = {m.get_type() for m in ls.advance(2.0)}
        assert seen <= {"HEARTBEAT", "STATUSTEXT", "PARAM_VALUE"}, seen
        c.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTRA1, 50, 1)
        assert ls.wait("ATTITUDE", 3.0) is not None
        a = ls.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 2e4)
        assert a.result == M.MAV_RESULT_ACCEPTED
        a = ls.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE_TARGET, 5e4)
        assert a.result == M.MAV_RESULT_ACCEPTED
        # unknown mode: FAILED + STATUSTEXT
        log0 = len(ls.log)
        a = ls.command(M.MAV_CMD_DO_SET_MODE, 1, 99)
        assert a.result == M.MAV_RESULT_FAILED
        ls.advance(0.5)
        texts = [m.text for _, m in ls.log[log0:] if m.get_type() == "STATUSTEXT"]
        assert any("No such mode 99" in t for t in texts), texts
        # outside guided, setpoints are silently ignored
        _ls_stream(ls, 0.5, rates=(0.5, 0.0, 0.0), thrust=0.5)
        assert ls.command(M.MAV_CMD_DO_SET_MODE, 1, 20).result == M.MAV_RESULT_ACCEPTED
        # disarm in flight without the force code: FAILED
        assert ls.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_FAILED

        def climb_rate(thrust: float, secs: float = 3.0) -> tuple[float, float]:
            z0 = ls.wait("LOCAL_POSITION_NED", 2.0)
            _ls_stream(ls, secs, thrust=thrust)
            z1 = ls.wait("LOCAL_POSITION_NED", 2.0)
            dt = (z1.time_boot_ms - z0.time_boot_ms) / 1000.0
            return -(z1.z - z0.z) / dt, -z1.vz

        # GUID_OPTIONS = 0: thrust is a climb-rate demand; 0.5 holds, 0.6 climbs
        hold_rate, _ = climb_rate(0.5)
        avg_06, vz_06 = climb_rate(0.6)
        tgt = ls.wait("ATTITUDE_TARGET", 2.0)
        assert tgt.type_mask == 0
        # a mixed ignore mask (yaw rate ignored, roll rate given) is ignored
        _ls_stream(ls, 1.0, rates=(1.0, 0.0, 0.0), thrust=0.5, mask=128 | 4)
        att = ls.wait("ATTITUDE", 2.0)
        _ls_stream(ls, 2.0, thrust=0.5)  # stop climbing
        # GUID_OPTIONS = 8: thrust is a collective throttle; true hover 0.369
        c.mav.param_set_send(1, 1, b"GUID_OPTIONS", 8, M.MAV_PARAM_TYPE_INT32)
        pv = ls.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "GUID_OPTIONS")
        assert pv.param_value == 8
        c.mav.param_request_read_send(1, 1, b"MOT_THST_HOVER", -1)
        hov = ls.wait("PARAM_VALUE", 2.0, lambda m: m.param_id == "MOT_THST_HOVER")
        thr_hover_rate, _ = climb_rate(0.369)
        thr_reported_rate, _ = climb_rate(hov.param_value, 2.0)
        st = s.stop()
    assert abs(hold_rate) < 0.05, hold_rate
    assert 0.35 < avg_06 < 0.5 and abs(vz_06 - 0.5) < 0.05, (avg_06, vz_06)  # SITL: 0.44
    assert abs(att.rollspeed) < 0.02 and abs(att.roll) < math.radians(1.0)
    assert abs(hov.param_value - 0.39) < 1e-6
    assert abs(thr_hover_rate) < 0.1, thr_hover_rate
    assert thr_reported_rate > 0.2, thr_reported_rate  # the reported hover (0.39) climbs
    assert st["counters"]["rejected_setpoints"] >= 15  # the mixed-mask ones
    assert st["counters"]["setpoints_ignored_mode"] >= 5


def test_bad_input_is_survived_counted_and_moves_nothing(tmp_path: Path) -> None:
    """With ``strict_setpoints`` (out-of-range values rejected; PX4 itself applies them
    clipped: test_emulator_parity) nothing invalid moves the vehicle."""
    cfg = tmp_path / "strict.yaml"
    doc = default_scenario("px4")
    doc["autopilot"]["strict_setpoints"] = True
    cfg.write_text(yaml.safe_dump(doc))
    with served(tmp_path, flavour="px4", speed=1.0, config=str(cfg)) as s:
        c = client(s)
        _stream(c, 1.3, 1.0)
        assert command(c, M.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == M.MAV_RESULT_ACCEPTED
        rng = random.Random(1)
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        dest = next(iter(c.clients))  # the emulator's address
        good = M.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.365)
        packer = M.MAVLink(None, srcSystem=255, srcComponent=190)
        packer.robust_parsing = True
        t_end = time.monotonic() + 3.0
        i = 0
        while time.monotonic() < t_end:
            i += 1
            _sp(c)  # the valid stream keeps OFFBOARD
            raw.sendto(bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300))), dest)
            raw.sendto(good.pack(packer)[: rng.randint(1, 40)], dest)  # truncated
            _sp(c, rates=(2.0, 0.0, 0.0), target=7)  # wrong target system
            _sp(c, rates=(math.nan, 0.0, 0.0))
            _sp(c, rates=(0.0, 1e6, 0.0))
            _sp(c, thrust=5.0)
            _sp(c, thrust=math.inf)
            c.mav.command_long_send(7, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0,
                                    0, 0)  # disarm, to another system
            time.sleep(0.05)
        a = command(c, 31999)  # unknown command
        alive = command(c, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        st = s.stop()
    assert a is not None and a.result == M.MAV_RESULT_UNSUPPORTED
    assert alive is not None and alive.result == M.MAV_RESULT_ACCEPTED
    cnt = st["counters"]
    assert st["armed"] and st["mode"] == "OFFBOARD"
    assert cnt["bad_packets"] + cnt["crc_errors"] + cnt["unknown_messages"] >= i
    # (a packet right after garbage can be swallowed by the stream parser, as on PX4)
    assert cnt["wrong_target_system"] >= i
    assert cnt["nan_setpoints"] >= i
    assert cnt["rejected_setpoints"] >= i
    assert cnt["unknown_commands"] == 1
    # no motion from invalid data: the true rates stayed ~0 and the vehicle level
    rows = [r for r in csv.DictReader(s.truth_path.open()) if r["mode"] == "OFFBOARD"]
    assert len(rows) > 200
    for r in rows:
        assert max(abs(float(r[k])) for k in ("p_rad_s", "q_rad_s", "r_rad_s")) < 0.01
        assert abs(float(r["roll_rad"])) < 0.01 and abs(float(r["pitch_rad"])) < 0.01
    assert st["mode_log"][-1][1] == "OFFBOARD"


def test_link_outage_fault_triggers_the_offboard_failsafe(tmp_path: Path) -> None:
    cfg = tmp_path / "outage.yaml"
    cfg.write_text("""
vehicle: {mass_kg: 5.0, inertia_kg_m2: [0.1, 0.1, 0.18], drag_1_s: 0.245, rate_loop: pid,
          motor_tau_s: 0.02, max_thrust_per_motor_N: 33.5959}
target:
  marks_W_m: [[0.0, 0.5, -3.5], [0.0, -0.5, -3.5], [0.0, -0.5, -2.5], [0.0, 0.5, -2.5]]
  normal_W: [1.0, 0.0, 0.0]
initial: {p_W_m: [-4.5, -2.0, -4.0]}
faults:
  - {kind: link_latency, start_s: 0, end_s: 6, latency_s: 0.1}
  - {kind: link_outage, start_s: 6, end_s: 8, direction: up}
""")
    speed = 2.0
    with served(tmp_path, flavour="px4", speed=speed, config=str(cfg)) as s:
        c = client(s)
        _stream(c, 1.5, speed)
        t_cmd = time_boot_s(c)
        a = command(c, M.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        assert a.result == M.MAV_RESULT_ACCEPTED
        t_ack = time_boot_s(c)
        while time_boot_s(c) < 9.0:
            _stream(c, 0.2, speed)
        st = s.stop()
    assert t_ack - t_cmd >= 0.19  # 0.1 s each way
    modes = st["mode_log"]
    assert [m for _, m in modes][-2:] == ["OFFBOARD", "POSCTL"]  # COM_OBL_RC_ACT 0
    assert abs(modes[-1][0] - 7.0) < 0.1  # outage at 6 s (+ latency) + COM_OF_LOSS_T
    assert st["counters"]["link_dropped_in"] > 20
