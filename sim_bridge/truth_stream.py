"""The emulator's ground-truth stream, as the real SITLs send theirs (pure: plant state and
messages in, messages out). Called from :class:`sim_bridge.emulator.Emulator` beside the
personality, so that ``sim-bridge sitl-camera`` can be tested against ``sim-bridge serve``
without a SITL (docs/sitl.md).

- PX4 flavour: ``HIL_STATE_QUATERNION`` (#115) once requested with
  ``MAV_CMD_SET_MESSAGE_INTERVAL`` (ACCEPTED; PX4 streams its ground truth only on
  request). As PX4's stream fills it (``src/modules/mavlink/streams/
  HIL_STATE_QUATERNION.hpp`` of v1.15): ``time_usec`` 0, lat / lon ``int(deg * 1e7)``
  from its map projection (sphere of 6 371 000 m), ``alt`` in integer mm, ``vx, vy, vz``
  in integer cm/s, true quaternion and body rates.
- ArduPilot flavour: ``SIM_STATE`` (#108) on SET_MESSAGE_INTERVAL, as
  ``SIM::sim_state_send`` fills it: the position through ``Location`` (``offset_latlng``:
  integer 1e-7 deg offsets truncated, the longitude scaled by the cosine at the
  mid latitude; the altitude ``int32(home_cm - z * 100)``), ``lat`` / ``lon`` floats that
  hold degE7 (sic), ``lat_int`` / ``lon_int`` = ``(int32)(lat_deg * 1e7)`` of the
  quantised double, true quaternion, Euler angles, body rates and exact NED velocity.

``MAV_CMD_SET_MESSAGE_INTERVAL`` with param2 = -1 stops it, 0 restores the default (off).
Only those two commands for these ids are taken here; everything else goes to the
personality.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.frames import (
    EARTH_RADIUS_ARDUPILOT_M,
    EARTH_RADIUS_PX4_M,
    R_to_quat_wxyz,
    R_WB_to_euler,
    geodetic_from_ned,
)

M = mavlink
TRUTH_ID = {"px4": M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, "ardupilot": M.MAVLINK_MSG_ID_SIM_STATE}
_LATLON_TO_M = 0.011131884502145034  # ArduPilot's LATLON_TO_M, m per 1e-7 deg


def _trunc(x: float) -> int:
    return int(x)  # C's float -> int conversion: towards zero


def ardupilot_location(p_W_m: np.ndarray, home: tuple[float, float, float]
                       ) -> tuple[int, int, int]:
    """(lat degE7, lon degE7, alt cm) as ArduPilot's SITL computes its ``Location``."""
    lat0, lon0 = round(home[0] * 1e7), round(home[1] * 1e7)
    n, e, d = (float(x) for x in p_W_m)
    dlat = _trunc(n / _LATLON_TO_M)
    scale = max(math.cos((lat0 + _trunc(dlat / 2)) * 1e-7 * math.pi / 180.0), 0.01)
    dlng = _trunc((e / _LATLON_TO_M) / scale)
    return lat0 + dlat, lon0 + dlng, _trunc(round(home[2] * 100) - d * 100.0)


def msg_sim_state(s: Any, home: tuple[float, float, float]) -> Any:
    lat_e7, lon_e7, alt_cm = ardupilot_location(s.p_W_m, home)
    lat_deg, lon_deg = lat_e7 * 1e-7, lon_e7 * 1e-7  # SITL's fdm.latitude (double)
    q = R_to_quat_wxyz(s.R_WB)
    r, p, y = R_WB_to_euler(s.R_WB)
    w, v = s.omega_B_rad_s, s.v_W_m_s
    return M.MAVLink_sim_state_message(
        float(q[0]), float(q[1]), float(q[2]), float(q[3]), r, p, y, 0.0, 0.0, -9.80665,
        float(w[0]), float(w[1]), float(w[2]), lat_deg * 1e7, lon_deg * 1e7, alt_cm * 1e-2,
        0.0, 0.0, float(v[0]), float(v[1]), float(v[2]),
        _trunc(lat_deg * 1.0e7), _trunc(lon_deg * 1.0e7))


def msg_hil_state_quaternion(s: Any, home: tuple[float, float, float]) -> Any:
    lat, lon, alt = geodetic_from_ned(s.p_W_m, home[0], home[1], home[2], EARTH_RADIUS_PX4_M)
    q = R_to_quat_wxyz(s.R_WB)
    w, v = s.omega_B_rad_s, s.v_W_m_s
    return M.MAVLink_hil_state_quaternion_message(
        0, [float(x) for x in q], float(w[0]), float(w[1]), float(w[2]),
        _trunc(lat * 1e7), _trunc(lon * 1e7), _trunc(alt * 1e3),
        _trunc(v[0] * 1e2), _trunc(v[1] * 1e2), _trunc(v[2] * 1e2), 0, 0, 0, 0, 0)


BUILD = {"px4": msg_hil_state_quaternion, "ardupilot": msg_sim_state}
RADIUS_M = {"px4": EARTH_RADIUS_PX4_M, "ardupilot": EARTH_RADIUS_ARDUPILOT_M}


class TruthStream:
    """The flavour's ground-truth message at the requested interval (simulated time)."""

    def __init__(self, flavour: str, sysid: int, compid: int,
                 home: tuple[float, float, float]) -> None:
        self.flavour = flavour
        self.msg_id = TRUTH_ID[flavour]
        self.sysid, self.compid = sysid, compid
        self.home = home
        self.interval_s: float | None = None
        self.next_s = math.inf
        self.sent = 0

    def handle(self, msg: Any, t_s: float) -> list[Any] | None:
        """The ACK for a SET_MESSAGE_INTERVAL of our message addressed to us; None for
        anything else (the personality's)."""
        if msg.get_type() not in ("COMMAND_LONG", "COMMAND_INT"):
            return None
        if msg.command != M.MAV_CMD_SET_MESSAGE_INTERVAL or not math.isfinite(msg.param1) \
                or round(msg.param1) != self.msg_id:
            return None
        if msg.target_system not in (0, self.sysid) or \
                msg.target_component not in (0, self.compid):
            return None
        us = float(msg.param2)
        if not math.isfinite(us):
            res = M.MAV_RESULT_DENIED
        elif us <= 0.0:  # -1: off; 0: the default, which is off
            self.interval_s, self.next_s, res = None, math.inf, M.MAV_RESULT_ACCEPTED
        else:
            self.interval_s = max(us * 1e-6, 1e-3)
            self.next_s, res = t_s, M.MAV_RESULT_ACCEPTED
        return [M.MAVLink_command_ack_message(msg.command, res, 0, 0, msg.get_srcSystem(),
                                              msg.get_srcComponent())]

    def due(self, state: Any) -> list[Any]:
        """The message when one is due at ``state.t_s`` (the plant state: true pose)."""
        t = float(state.t_s)
        if self.interval_s is None or t + 1e-9 < self.next_s:
            return []
        self.next_s = max(self.next_s + self.interval_s, t)
        self.sent += 1
        return [BUILD[self.flavour](state, self.home)]
