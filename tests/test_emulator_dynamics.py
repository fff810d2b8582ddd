"""The emulated vehicle in process (real plant, real personality, real MAVLink messages,
no sockets): rate tracking, hover, fallback, and the realism that misleads a companion."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M  # noqa: N812

from companion.frames import R_WB_to_euler
from sim_bridge import plant
from sim_bridge.emulator import Emulator
from sim_bridge.emulator_config import default_scenario, load_emulator
from sim_bridge.world_config import load_world

_tx = M.MAVLink(None, srcSystem=255, srcComponent=190)
_rx = M.MAVLink(None)


def wire(msg):
    return _rx.parse_buffer(msg.pack(_tx))[0]


def make(flavour: str = "px4", params: dict | None = None, **world_overrides) -> Emulator:
    doc = default_scenario(flavour)
    doc["autopilot"]["params"] = params or {}
    for sec, kv in world_overrides.items():
        doc.setdefault(sec, {}).update(kv)
    cfg, doc = load_emulator(doc)
    return Emulator(load_world(doc), cfg)


def sp(rates=(0.0, 0.0, 0.0), thrust=0.365, mask=128):
    return wire(M.MAVLink_set_attitude_target_message(0, 1, 1, mask, [1, 0, 0, 0], *rates,
                                                      thrust))


def run(e: Emulator, secs: float, msg=None, hz: float = 50.0, log=None) -> None:
    n = round(secs / e.dt_s)
    every = max(1, round(1.0 / hz / e.dt_s))
    for k in range(n):
        if msg is not None and k % every == 0:
            e.handle(msg)
        e.step()
        if log is not None:
            log.append((e.t_s, e.state.p_W_m.copy(), e.state.omega_B_rad_s.copy()))


def offboard(e: Emulator, thrust: float) -> None:
    run(e, 1.2, sp(thrust=thrust))
    out = e.handle(wire(M.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)))
    assert out[0].result == M.MAV_RESULT_ACCEPTED


def hover_throttle(e: Emulator) -> float:
    return plant.thrust_to_throttle(plant.hover_thrust_N(e.vparams), e.vparams)


def test_true_and_reported_hover_throttle_differ() -> None:
    px4, ap = make("px4"), make("ardupilot")
    assert hover_throttle(px4) == pytest.approx(0.365, abs=1e-6)
    assert hover_throttle(ap) == pytest.approx(0.369, abs=1e-6)
    assert ap.vparams.thrust_expo == 0.65
    assert px4.personality.params["MPC_THR_HOVER"] == pytest.approx(0.39)
    assert ap.personality.params["MOT_THST_HOVER"] == pytest.approx(0.39)
    assert px4.vparams.drag_1_s == 0.245


def test_reported_attitude_differs_from_truth() -> None:
    e = make("px4")
    run(e, 0.5)
    att = e.personality.stream_msg(M.MAVLINK_MSG_ID_ATTITUDE, e.view())
    r, p, y = R_WB_to_euler(e.state.R_WB)
    assert math.degrees(att.roll - r) == pytest.approx(0.1, abs=0.02)
    assert math.degrees(att.pitch - p) == pytest.approx(-0.1, abs=0.02)
    assert math.degrees(att.yaw - y) == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_rate_step_tracked_within_10pct_in_300ms(axis: int) -> None:
    e = make("px4")
    offboard(e, 0.365)
    rates = [0.0, 0.0, 0.0]
    rates[axis] = 0.5
    log: list = []
    t0 = e.t_s
    run(e, 0.6, sp(rates=tuple(rates)), hz=100.0, log=log)
    w = np.array([o[axis] for _, _, o in log])
    t = np.array([ts for ts, _, _ in log]) - t0
    inside = np.abs(w - 0.5) <= 0.05
    # first time after which the rate stays within 10 % of the step
    bad = np.flatnonzero(~inside)
    t_settle = t[bad[-1] + 1] if len(bad) else 0.0
    assert bad[-1] + 1 < len(t), "never settled"
    assert t_settle <= 0.3, t_settle
    others = [k for k in range(3) if k != axis]
    assert np.max(np.abs(np.array([o[others] for _, _, o in log]))) < 0.05


def test_constant_hover_thrust_holds_altitude() -> None:
    e = make("px4")
    thr = hover_throttle(e)
    offboard(e, thr)
    log: list = []
    z0 = e.state.p_W_m[2]
    run(e, 10.0, sp(thrust=float(np.float32(thr))), log=log)
    dz = max(abs(p[2] - z0) for _, p, _ in log)
    assert dz < 0.05, dz


def test_px4_fallback_levels_and_holds_altitude() -> None:
    """COM_OBL_RC_ACT = 5 (Hold; the default 0 lands without RC: test_emulator_parity)."""
    e = make("px4", params={"COM_OBL_RC_ACT": 5})
    offboard(e, 0.365)
    run(e, 0.4, sp(rates=(0.5, 0.0, 0.0)), hz=50)  # roll ~11 deg
    z_loss = e.state.p_W_m[2]
    run(e, 1.0)  # setpoints stop: 1 s later, Hold
    assert e.personality.mode_name == "AUTO_LOITER"
    run(e, 8.0)
    r, p, _ = R_WB_to_euler(e.state.R_WB)
    assert abs(math.degrees(r)) < 1.0 and abs(math.degrees(p)) < 1.0
    assert abs(e.state.p_W_m[2] - z_loss) < 0.5
    assert np.linalg.norm(e.state.v_W_m_s) < 0.2


def test_ardupilot_guid_timeout_levels_and_holds() -> None:
    e = make("ardupilot")
    e.handle(wire(M.MAVLink_command_long_message(1, 1, 176, 0, 1, 20, 0, 0, 0, 0, 0)))
    run(e, 0.3, sp(rates=(0.4, 0.0, 0.0), thrust=0.5), hz=50)
    z = e.state.p_W_m[2]
    run(e, 2.9)  # the last roll rate is held until GUID_TIMEOUT
    r_before, _, _ = R_WB_to_euler(e.state.R_WB)
    assert abs(math.degrees(r_before)) > 60.0  # still rolling: the setpoint is held
    run(e, 6.0)
    r, p, _ = R_WB_to_euler(e.state.R_WB)
    assert e.personality.mode_name == "GUIDED_NOGPS" and e.personality.armed
    assert abs(math.degrees(r)) < 1.5 and abs(math.degrees(p)) < 1.5
    assert abs(e.state.v_W_m_s[2]) < 0.3
    del z
