"""The emulator's ground-truth stream (in-process, simulated time): HIL_STATE_QUATERNION
(PX4 flavour) and SIM_STATE (ArduPilot) only on SET_MESSAGE_INTERVAL, at its rate, with
the real firmwares' quantisation, and decoded by the SITL camera bridge back to the truth."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from companion.frames import R_to_quat_wxyz
from sim_bridge.emulator import Emulator
from sim_bridge.emulator_config import load_emulator
from sim_bridge.sitl_truth import EARTH_RADIUS_M, Scene, sample_from_message
from sim_bridge.world_config import load_world

M = mav


def _emu(flavour: str) -> Emulator:
    cfg, doc = load_emulator(None, flavour)
    return Emulator(load_world(doc, source=cfg.source), cfg)


def _interval(e: Emulator, msg_id: int, us: float) -> list:
    tx, rx = M.MAVLink(None, 255, 190), M.MAVLink(None)
    cmd = rx.parse_buffer(M.MAVLink_command_long_message(
        1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, us, 0, 0, 0, 0, 0).pack(tx))[0]
    return e.handle(cmd)


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_truth_stream_on_request_at_its_rate_and_quantised(flavour: str) -> None:
    e = _emu(flavour)
    name = {"px4": "HIL_STATE_QUATERNION", "ardupilot": "SIM_STATE"}[flavour]
    msg_id = getattr(M, f"MAVLINK_MSG_ID_{name}")

    def run(seconds: float) -> list:
        got = []
        for _ in range(round(seconds / e.dt_s)):
            got += [m for m in e.step() if m.get_type() == name]
        return got

    assert run(0.5) == []  # not streamed until asked, as on the real SITLs
    acks = _interval(e, msg_id, 20_000)  # 50 Hz
    assert [(a.command, a.result) for a in acks] == [(M.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                       M.MAV_RESULT_ACCEPTED)]
    t0 = e.t_s
    got = run(1.0)
    assert len(got) == 50
    s = e.state
    m = got[-1]
    home = e.home
    scene = Scene(*home, (0.0, 0.0, 0.0), EARTH_RADIUS_M[flavour])
    smp = sample_from_message(m, e.t_s)
    p = scene.world_of(smp.lat_deg, smp.lon_deg, smp.alt_m)
    # quantised: 1e-7 deg (1.1 cm) horizontally; 1 cm (ArduPilot) / 1 mm (PX4) vertically
    # (the last message is up to one physics step older than the state: 1 ms x 0 m/s)
    assert np.abs(p[:2] - s.p_W_m[:2]).max() < 0.0112 * 1.01
    assert abs(p[2] - s.p_W_m[2]) < (0.01 if flavour == "ardupilot" else 0.001) + 1e-6
    assert np.allclose(smp.q_wxyz, R_to_quat_wxyz(s.R_WB), atol=1e-5)  # one step later
    if flavour == "px4":
        assert m.time_usec == 0  # PX4's stream leaves it unset
        assert isinstance(m.vx, int)
    else:  # lat/lon floats hold degE7, the *_int fields the truncated ints
        assert abs(m.lat - m.lat_int) <= 1.0 and abs(m.lat) > 1e8
    assert _interval(e, msg_id, -1)[0].result == M.MAV_RESULT_ACCEPTED
    assert run(0.2) == [] and e.t_s > t0


def test_ardupilot_location_truncates_as_offset_latlng() -> None:
    from sim_bridge.truth_stream import ardupilot_location

    home = (-35.363262, 149.165237, 584.0)
    lat, lon, alt = ardupilot_location(np.array([0.0111, -0.0111, -3.009]), home)
    # north 0.0111 m < one 1e-7 deg step (0.01113 m): truncated to none; east 0.0111 m
    # is 1.22 steps of longitude at cos(35.4 deg): -1; 3.009 m up -> 300 cm
    assert (lat, lon, alt) == (-353632620, 1491652369, 58700)
    lat, lon, _ = ardupilot_location(np.array([0.0112, 0.0, 0.0]), home)
    assert lat == -353632620 + 1
