"""The daemon's inbound side of the hand-over, in-process on real MAVLink packets (packed
as the autopilot sends them, parsed by pymavlink): the hover measured in another
controller's mode, a frozen ATTITUDE_TARGET named, COMMAND_ACK for our mode requests
only, PX4's bytewise integer parameters, the RC throttle."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: N812

from companion.daemon.states import MachineState, Phase
from companion.link.autopilot import ModeKind
from tests.fuzz_daemon import DaemonTarget
from tests.test_fuzz_regressions import attitude, wire


def _thrust(t_s: float, thr: float) -> Any:
    return wire(M.MAVLink_attitude_target_message(int(t_s * 1000), 0, [1, 0, 0, 0], 0, 0, 0,
                                                  thr))


@pytest.fixture()
def apm(tmp_path: Path) -> Any:
    t = DaemonTarget(tmp_path, "ardupilot", hover="measure")
    t.d._handle(attitude(10.0), 1000.0)  # the clock
    t.d.armed = True
    yield t
    t.close()


def test_hover_measured_in_guided_nogps_under_another_controller(apm: Any) -> None:
    """Found on ArduCopter SITL: the hover was measured only in LOITER / BRAKE, so a
    hand-over in GUIDED_NOGPS waited for ever ("hover throttle not measured yet")."""
    d = apm.d
    d.mode, d.mode_name = ModeKind.CONTROL, "GUIDED_NOGPS"
    for k in range(43):  # 2.1 s at 20 Hz
        d._handle(_thrust(10.0 + 0.05 * k, 0.369), 1000.0 + 0.05 * k)
    assert d.hover_throttle == pytest.approx(0.369, abs=1e-6)


def test_hover_not_measured_while_we_command_or_a_pilot_flies(apm: Any) -> None:
    d = apm.d
    d.mode, d.mode_name = ModeKind.CONTROL, "GUIDED_NOGPS"
    d.ms = MachineState(Phase.PRESTREAM)  # our own hover setpoints: not a measurement
    for k in range(60):
        d._handle(_thrust(10.0 + 0.05 * k, 0.369), 1000.0 + 0.05 * k)
    assert d.hover_throttle is None and d.hover.n == 0
    d.ms = MachineState(Phase.WAIT_TARGET)
    d.mode, d.mode_name = ModeKind.OTHER, "STABILIZE"
    for k in range(60):
        d._handle(_thrust(13.0 + 0.05 * k, 0.369), 1003.0 + 0.05 * k)
    assert d.hover_throttle is None
    ok, why = d._prereq(None, False)
    assert not ok and "in STABILIZE, not a steady hover" in why


def test_frozen_attitude_target_is_named(apm: Any) -> None:
    """Real PX4 freezes ATTITUDE_TARGET (time, q, thrust) under rate setpoints in
    OFFBOARD: the window never fills; the daemon says why and what to do."""
    d = apm.d
    d.mode, d.mode_name = ModeKind.CONTROL, "OFFBOARD"
    for k in range(30):  # the same time_boot_ms for 1.5 s
        d._handle(_thrust(10.0, 0.49), 1000.0 + 0.05 * k)
    assert d.hover_throttle is None and d.att_tgt_frozen
    ok, why = d._prereq(None, False)
    assert not ok and "does not advance" in why and "link.hover_throttle: param" in why


def test_mode_ack_for_us_confirms_and_refusals_are_named(apm: Any, capsys: Any) -> None:
    d = apm.d
    d.mode, d.mode_name = ModeKind.HOLD, "LOITER"
    d._request_mode("control", 10.0)
    assert apm.sent.count("COMMAND_LONG") == 1
    d._request_mode("control", 10.3)  # the ACK is awaited: no duplicate DO_SET_MODE
    assert apm.sent.count("COMMAND_LONG") == 1
    # another controller's ACK (addressed to component 196) is not ours
    d._handle(wire(M.MAVLink_command_ack_message(176, 0, 0, 0, 1, 196)), 1000.35)
    assert d.mode is ModeKind.HOLD
    d._handle(wire(M.MAVLink_command_ack_message(176, 4, 0, 0, 1, 191)), 1000.4)  # FAILED
    assert "autopilot refused GUIDED_NOGPS: FAILED" in capsys.readouterr().out
    d._request_mode("control", 10.5)  # refused: retried
    d._handle(wire(M.MAVLink_command_ack_message(176, 0, 0, 0, 1, 191)), 1000.55)
    assert (d.mode, d.mode_name, d.mode_by_ack) == (ModeKind.CONTROL, "GUIDED_NOGPS", True)
    # a heartbeat sent before the switch (still LOITER) does not undo it
    d._handle(wire(M.MAVLink_heartbeat_message(2, 3, 81 | 128, 5, 4, 3)), 1000.6)
    assert d.mode is ModeKind.CONTROL


def test_px4_integer_parameters_are_bytewise(tmp_path: Path) -> None:
    """PX4 sends INT32 parameters in the float's bytes: COM_OBL_RC_ACT 5 read 7e-45."""
    import struct

    t = DaemonTarget(tmp_path, "px4", hover="param")
    try:
        for v in (0, 5):
            raw = struct.unpack("<f", struct.pack("<i", v))[0]
            t.d._handle(wire(M.MAVLink_param_value_message(b"COM_OBL_RC_ACT", raw, 6, 10,
                                                           3)), 1.0)
            assert t.d.params["COM_OBL_RC_ACT"] == v
    finally:
        t.close()


def test_safe_mode_from_the_rc_throttle_and_the_position(apm: Any, capsys: Any) -> None:
    d = apm.d
    ch = [1500] * 18
    ch[2] = 1000  # RC3 low, as SITL
    d._handle(wire(M.MAVLink_rc_channels_message(10000, 8, *ch, 255)), 1000.1)
    assert d.rc_throttle_us == 1000
    d.first_t = 7.0  # telemetry settled (3 s) without any position estimate
    d._update_safe(10.1)
    assert d.safe_choice is not None and not d.safe_choice.safe
    out = capsys.readouterr().out
    assert "NO SAFE MODE: no position estimate for BRAKE, and ALT_HOLD follows the " \
        "throttle stick, and the stick is low (1000 us): it would descend" in out
    _, why = d._prereq(None, False)
    assert "hover" in why  # engage still possible: the warning is loud, not a block
    d._handle(wire(M.MAVLink_local_position_ned_message(10150, 0, 0, -4, 0, 0, 0)), 1000.15)
    d._update_safe(10.2)
    assert d.safe_choice.safe and d.prof.safe_mode_name == "BRAKE"
    assert "safe mode BRAKE: holds position and altitude" in capsys.readouterr().out


def test_guid_options_not_changed_under_another_controller_until_an_engage(apm: Any,
                                                                          capsys: Any
                                                                          ) -> None:
    """GUID_OPTIONS bit 3 turns SET_ATTITUDE_TARGET's thrust from a climb rate into a
    throttle: set while another controller flies GUIDED_NOGPS, its 0.5 (hold altitude)
    would become a 0.5 throttle (a climb)."""
    d = apm.d
    d.mode, d.mode_name = ModeKind.CONTROL, "GUIDED_NOGPS"
    d._ensure_params(10.0)
    assert "PARAM_SET" not in apm.sent
    assert "GUID_OPTIONS = None is not set while another controller flies GUIDED_NOGPS" \
        in capsys.readouterr().out
    d.engage_event = True
    d._ensure_params(10.1)  # GUID_OPTIONS and GUID_TIMEOUT
    assert apm.sent.count("PARAM_SET") == 2
    d._ensure_params(10.2)  # at most every 0.5 s
    assert apm.sent.count("PARAM_SET") == 2
    d.mode, d.mode_name, d.engage_event = ModeKind.HOLD, "LOITER", False
    d._ensure_params(10.7)  # in LOITER nobody's thrust changes meaning
    assert apm.sent.count("PARAM_SET") == 4
