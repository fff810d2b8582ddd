"""ArduCopter 4.x personality (pure), matched to a real ArduCopter SITL and its source.

- HEARTBEAT autopilot 3 (ArduPilotMega), type 2. base_mode = custom-mode (1) |
  stabilize (16) | manual-input (64) = 81, plus guided (8) in the modes
  ``GCS_MAVLINK_Copter::base_mode()`` flags (GUIDED, LOITER, BRAKE, POSHOLD, ...; not
  GUIDED_NOGPS), plus 128 when armed. system_status 3 when landed, 4 airborne.
- No telemetry until asked: REQUEST_DATA_STREAM (groups as the SRx_ parameters) or
  SET_MESSAGE_INTERVAL (ACCEPTED per message it can send, DENIED + "No ap_message for
  mavlink id (N)" otherwise, as measured on SITL). Until then
  only HEARTBEAT, STATUSTEXT and PARAM_VALUE go out. ATTITUDE_TARGET (type_mask 0, the
  commanded rates and the throttle actually applied) only on request.
- Modes (custom_mode): GUIDED 4, GUIDED_NOGPS 20, LOITER 5, BRAKE 17, LAND 9, ALT_HOLD 2,
  POSHOLD 16. An unknown number: FAILED + "No such mode N"; a real mode not emulated:
  FAILED + "Mode change to X failed: not emulated".
- SET_ATTITUDE_TARGET is never acked and is silently ignored outside GUIDED/GUIDED_NOGPS.
  Bit 6 (throttle ignore) rejects the setpoint and holds (``mode_guided.init``); the rate
  ignore bits are all-or-nothing (a partial mask such as 132 is ignored). Thrust is a
  collective throttle 0..1 when GUID_OPTIONS bit 3 (8) is set, else a climb-rate demand:
  ``(thrust - 0.5) * 2 * WPNAV_SPEED_UP`` up, ``(0.5 - thrust) * 2 * WPNAV_SPEED_DN``
  down (cm/s), 0.5 holding altitude.
- GUID_TIMEOUT (3 s) after the last setpoint: level, zero rates, hold altitude; armed and
  in the same mode.
- Arm: ACCEPTED + "Arming motors". Disarm while flying without 21196: FAILED.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from companion.frames import R_WB_to_euler
from sim_bridge.personality.base import M, Personality
from sim_bridge.personality.common import (
    IDLE,
    ControlDemand,
    Msg,
    Param,
    ParamStore,
    StreamTable,
    VehicleView,
    ack,
    setpoint_problem,
)

MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER",
         6: "RTL", 7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP",
         15: "AUTOTUNE", 16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB",
         20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG",
         25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE"}
GUIDED, LOITER, BRAKE, LAND, ALT_HOLD, POSHOLD, GUIDED_NOGPS = 4, 5, 17, 9, 2, 16, 20
EMULATED = {GUIDED, GUIDED_NOGPS, LOITER, BRAKE, LAND, ALT_HOLD, POSHOLD}
#: modes whose heartbeat has MAV_MODE_FLAG_GUIDED_ENABLED: measured on SITL (NOTES.md,
#: ap_boot: 89 = 81 + 8 in STABILIZE, GUIDED, GUIDED_NOGPS, LOITER, BRAKE; 81 in ALT_HOLD)
GUIDED_FLAG_MODES = {0, 3, 4, 5, 6, 7, 16, 17, 19, 20, 21, 23}
GUIDED_MODES = {GUIDED, GUIDED_NOGPS}
START_MODES = {MODES[m].lower(): m for m in EMULATED}

_ID = {n: getattr(M, f"MAVLINK_MSG_ID_{n}") for n in (
    "RAW_IMU", "SCALED_IMU", "SYS_STATUS", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED",
    "ATTITUDE", "VFR_HUD", "SYSTEM_TIME", "ATTITUDE_QUATERNION", "HIGHRES_IMU",
    "EXTENDED_SYS_STATE", "HOME_POSITION", "ATTITUDE_TARGET", "CAMERA_TRIGGER", "SIMSTATE",
    "SIM_STATE", "AHRS2", "ESC_TELEMETRY_1_TO_4", "GPS_RAW_INT", "RC_CHANNELS",
    "SERVO_OUTPUT_RAW", "BATTERY_STATUS")}
#: REQUEST_DATA_STREAM groups: ArduCopter's STREAM_*_msgs (GCS_Mavlink.cpp), the messages
#: of each that the emulated vehicle has (EXTRA1 brings SIMSTATE, AHRS2 and ESC telemetry
#: at the ATTITUDE rate, as measured on SITL)
STREAM_GROUPS = {
    M.MAV_DATA_STREAM_RAW_SENSORS: ("RAW_IMU", "SCALED_IMU"),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT"),
    M.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    M.MAV_DATA_STREAM_RC_CHANNELS: ("SERVO_OUTPUT_RAW", "RC_CHANNELS"),
    M.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "SIMSTATE", "AHRS2", "ESC_TELEMETRY_1_TO_4"),
    M.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    M.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "BATTERY_STATUS"),
}
PILOT_MODES = {LOITER, ALT_HOLD, POSHOLD}  # the throttle stick sets the climb rate
GUID_THRUST_IS_THRUST = 8


def ardupilot_params(hover_reported: float) -> list[Param]:
    I32, I16, I8, F = (M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_INT16, M.MAV_PARAM_TYPE_INT8,
                       M.MAV_PARAM_TYPE_REAL32)
    return [
        Param("GUID_OPTIONS", 0, I32, 0, 2**16 - 1),
        Param("GUID_TIMEOUT", 3.0, F, 0.1, 5.0),
        Param("MOT_THST_HOVER", hover_reported, F, 0.125, 0.6875),
        Param("MOT_THST_EXPO", 0.65, F, -1.0, 1.0),
        Param("WPNAV_SPEED_UP", 250.0, F, 10.0, 1000.0),
        Param("WPNAV_SPEED_DN", 150.0, F, 10.0, 500.0),
        Param("LAND_SPEED", 50, I16, 30, 200),
        Param("ANGLE_MAX", 3000, I16, 1000, 8000),
        Param("SYSID_THISMAV", 1, I16, 1, 255),
        Param("FRAME_CLASS", 1, I8, 0, 20),
        Param("FRAME_TYPE", 1, I8, 0, 20),
        Param("DISARM_DELAY", 10, I8, 0, 127),
        Param("PILOT_SPEED_UP", 250, I16, 50, 500),
        Param("PILOT_SPEED_DN", 0, I16, 0, 500),  # 0 = PILOT_SPEED_UP
        Param("THR_DZ", 100, I16, 0, 300),
    ]


class ArduCopterPersonality(Personality):
    flavour = "ardupilot"
    autopilot_type = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    flight_sw_version = (4 << 24) | (5 << 16) | (7 << 8) | 255  # 4.5.7 official
    capabilities = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
    streamable = frozenset(_ID.values())
    interval_unknown_result = M.MAV_RESULT_DENIED  # SITL: + 'No ap_message for mavlink id'

    def __init__(self, sysid: int = 1, compid: int = 1, *, start_mode: str = "loiter",
                 armed: bool = True, hover_reported: float = 0.39,
                 params: Mapping[str, float] | None = None,
                 stream_rates_hz: Mapping[str, float] | None = None,
                 max_rate_rad_s: float = 20.0, view0: VehicleView | None = None,
                 strict_params: bool = False) -> None:
        store = ParamStore(ardupilot_params(hover_reported), bytewise=False,
                           strict=strict_params)
        for k, v in (params or {}).items():
            if k not in store:
                raise ValueError(f"autopilot.params.{k}: not a parameter the ArduPilot "
                                 "emulation models")
            store.set_value(k, v)
        initial = {}
        for name, hz in (stream_rates_hz or {}).items():
            if name not in _ID:
                raise ValueError(f"stream_rates_hz: {name!r} is not a message the ArduPilot "
                                 f"emulation streams ({sorted(_ID)})")
            initial[_ID[name]] = float(hz)
        super().__init__(sysid, compid, store, StreamTable(initial), max_rate_rad_s, armed)
        if start_mode not in START_MODES:
            raise ValueError(f"autopilot.start_mode {start_mode!r}: ArduPilot start modes are "
                             f"{sorted(START_MODES)}")
        self.mode = START_MODES[start_mode]
        self.hover_throttle_belief = float(store["MOT_THST_HOVER"])
        self.last_sp_s = -math.inf
        self.sp: ControlDemand | None = None
        self.timed_out = True
        self.hold_p = (0.0, 0.0, 0.0)
        self.hold_yaw = 0.0
        self.landed_since_s = math.inf
        if view0 is not None:
            self._capture(view0)
            self.mode_log.append((view0.t_s, self.mode_name))

    @property
    def mode_name(self) -> str:
        return MODES.get(self.mode, str(self.mode))

    @property
    def custom_mode(self) -> int:
        return self.mode

    def heartbeat(self, view: VehicleView) -> Msg:
        base = 81 | (8 if self.mode in GUIDED_FLAG_MODES else 0) | (128 if self.armed else 0)
        state = M.MAV_STATE_STANDBY if view.landed else M.MAV_STATE_ACTIVE
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                           base, self.mode, state, 3)

    def _capture(self, view: VehicleView) -> None:
        self.hold_p = (float(view.p_W_m[0]), float(view.p_W_m[1]), float(view.p_W_m[2]))
        self.hold_yaw = R_WB_to_euler(view.R_WB_est)[2]

    def _guided_init(self, view: VehicleView) -> None:
        """``ModeGuided::init``: forget the setpoint, level and hold where we are."""
        self.sp = None
        self.timed_out = True
        self._capture(view)
        self.demand_changed = True

    def pilot_switch(self, mode_name: str, view: VehicleView) -> None:
        """The pilot's flight-mode switch (RC), e.g. ``LOITER``."""
        by_name = {v: k for k, v in MODES.items() if k in EMULATED}
        if mode_name not in by_name:
            raise ValueError(f"ArduCopter mode {mode_name!r} is not one of {sorted(by_name)}")
        self.set_mode(by_name[mode_name], view)

    def set_mode(self, mode: int, view: VehicleView) -> list[Msg] | None:
        """None when accepted, else the STATUSTEXT explaining the refusal."""
        if mode not in MODES:
            return [self.info(f"No such mode {mode}", M.MAV_SEVERITY_WARNING)]
        if mode not in EMULATED:
            return [self.info(f"Mode change to {MODES[mode]} failed: not emulated",
                              M.MAV_SEVERITY_WARNING)]
        if mode != self.mode:
            self.mode = mode
            self._guided_init(view)
            self.landed_since_s = math.inf
            self.note_mode(view.t_s)
        return None

    # --- commands ----------------------------------------------------------------------

    def command(self, msg: Msg, view: VehicleView) -> list[Msg] | None:
        cmd, p = msg.command, msg.p
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm(msg, view)
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(x) for x in p[:2]):
                return [ack(msg, M.MAV_RESULT_FAILED)]
            if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return [ack(msg, M.MAV_RESULT_UNSUPPORTED)]
            err = self.set_mode(int(p[1]), view)
            return [ack(msg, M.MAV_RESULT_FAILED), *err] if err else \
                [ack(msg, M.MAV_RESULT_ACCEPTED)]
        if cmd == M.MAV_CMD_NAV_LAND:
            err = self.set_mode(LAND, view)
            return [ack(msg, M.MAV_RESULT_FAILED if err else M.MAV_RESULT_ACCEPTED)]
        return None

    def _arm(self, msg: Msg, view: VehicleView) -> list[Msg]:
        p = msg.p
        if p[0] not in (0.0, 1.0):
            return [ack(msg, M.MAV_RESULT_FAILED)]
        force = math.isfinite(p[1]) and int(p[1]) == 21196
        if p[0] == 1.0:
            if self.armed:
                return [ack(msg, M.MAV_RESULT_ACCEPTED)]
            self.armed = True
            self._guided_init(view)
            return [ack(msg, M.MAV_RESULT_ACCEPTED), self.info("Arming motors")]
        if not self.armed:
            return [ack(msg, M.MAV_RESULT_ACCEPTED)]
        if not view.landed and not force:
            return [ack(msg, M.MAV_RESULT_FAILED)]
        self.armed = False
        self.demand_changed = True
        return [ack(msg, M.MAV_RESULT_ACCEPTED), self.info("Disarming motors")]

    def unknown_interval_text(self, mid: int) -> list[Msg]:
        return [self.info(f"No ap_message for mavlink id ({mid})")]

    def other(self, msg: Msg, view: VehicleView) -> list[Msg]:
        t = msg.get_type()
        if t == "REQUEST_DATA_STREAM":
            ids = (STREAM_GROUPS.get(msg.req_stream_id, ())
                   if msg.req_stream_id != M.MAV_DATA_STREAM_ALL
                   else tuple(n for g in STREAM_GROUPS.values() for n in g))
            hz = float(msg.req_message_rate) if msg.start_stop else 0.0
            for name in ids:
                self.streams.set_rate_hz(_ID[name], hz, view.t_s)
            return []
        if t == "SET_MODE":
            if msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return self.set_mode(int(msg.custom_mode), view) or []
            return []
        return []

    # --- setpoints ---------------------------------------------------------------------

    def attitude_target(self, msg: Msg, view: VehicleView) -> list[Msg]:
        if self.mode not in GUIDED_MODES:
            self.counters.setpoints_ignored_mode += 1
            return []
        tm = msg.type_mask
        if tm & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
            self.counters.rejected_setpoints += 1
            self._guided_init(view)
            return []
        ign = [bool(tm & b) for b in (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
                                      M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
                                      M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)]
        use_att = not tm & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        if any(ign) and not all(ign):
            self.counters.rejected_setpoints += 1  # partial rate mask: silently ignored
            return []
        if not use_att and all(ign):
            self.counters.rejected_setpoints += 1
            return []
        rates = (0.0, 0.0, 0.0) if all(ign) else \
            (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        q = tuple(msg.q) if use_att else None
        problem = setpoint_problem(rates, msg.thrust, q, self.max_rate_rad_s)
        if problem:
            self.reject(problem)
            return []
        if int(self.params["GUID_OPTIONS"]) & GUID_THRUST_IS_THRUST:
            vert: dict[str, float] = {"throttle": float(msg.thrust)}
        else:
            th = float(msg.thrust)
            if th >= 0.5:
                climb = (th - 0.5) * 2.0 * float(self.params["WPNAV_SPEED_UP"]) / 100.0
            else:
                climb = -(0.5 - th) * 2.0 * float(self.params["WPNAV_SPEED_DN"]) / 100.0
            vert = {"climb_rate_m_s": climb}
        kind = "attitude" if use_att else "rates"
        self.sp = ControlDemand(kind, omega_B_rad_s=rates, q_sp_wxyz=q, **vert)  # type: ignore[arg-type]
        self.last_sp_s = view.t_s
        self.timed_out = False
        self.counters.setpoints_accepted += 1
        self.demand_changed = True
        return []

    # --- time ----------------------------------------------------------------------

    def next_deadline_s(self) -> float:
        if self.mode in GUIDED_MODES and not self.timed_out:
            return self.last_sp_s + float(self.params["GUID_TIMEOUT"])
        if self.mode == LAND and self.armed:
            return 0.0 if not math.isfinite(self.landed_since_s) else self.landed_since_s + 1.0
        return math.inf

    def update(self, view: VehicleView) -> list[Msg]:
        t = view.t_s
        if self.mode in GUIDED_MODES and not self.timed_out and \
                t - self.last_sp_s >= float(self.params["GUID_TIMEOUT"]) - 1e-9:
            self.timed_out = True  # level, zero rates, hold altitude; same mode
            self.sp = None
            self._capture(view)
            self.demand_changed = True
        out: list[Msg] = []
        if self.mode == LAND and self.armed:
            out += self.disarm_when_landed(view, 1.0, "Disarming motors")
        return out

    def pilot_climb_m_s(self, view: VehicleView) -> float:
        """``Copter::get_pilot_desired_climb_rate``: the throttle stick (RC3, 1000..2000
        us; no RC = stick at the bottom) outside the THR_DZ dead band around mid."""
        us = 1000.0 if view.rc_throttle_us is None else view.rc_throttle_us
        c = min(max((us - 1000.0) / 1000.0 * 1000.0, 0.0), 1000.0)
        dz = float(self.params["THR_DZ"])
        up = float(self.params["PILOT_SPEED_UP"]) / 100.0
        dn = float(self.params["PILOT_SPEED_DN"]) / 100.0 or up
        lo, hi = 500.0 - dz, 500.0 + dz
        if c < lo:
            return dn * (c - lo) / lo
        if c > hi:
            return up * (c - hi) / (1000.0 - hi)
        return 0.0

    def _pilot_demand(self, view: VehicleView) -> ControlDemand:
        """LOITER / POSHOLD hold position, ALT_HOLD only levels; all three follow the
        throttle stick's climb rate and hold the altitude where it returns to mid."""
        climb = self.pilot_climb_m_s(view)
        kind = "level" if self.mode == ALT_HOLD else "hold_position"
        hold_p = None if kind == "level" else self.hold_p
        if climb != 0.0 and not (climb < 0.0 and view.landed):
            z = float(view.p_W_m[2])
            self.hold_p = (self.hold_p[0], self.hold_p[1], z)
            return ControlDemand(kind, yaw_rad=self.hold_yaw, hold_p_W_m=hold_p,
                                 climb_rate_m_s=climb)
        return ControlDemand(kind, yaw_rad=self.hold_yaw, hold_p_W_m=hold_p,
                             hold_z_W_m=self.hold_p[2])

    def param_changed(self, name: str) -> None:
        if name == "MOT_THST_HOVER":
            self.hover_throttle_belief = float(self.params[name])

    def compute_demand(self, view: VehicleView) -> ControlDemand:
        if not self.armed:
            return IDLE
        if self.mode in GUIDED_MODES and self.sp is not None:
            self.rates_sp_B_rad_s = np.asarray(self.sp.omega_B_rad_s, dtype=float)
            return self.sp
        self.rates_sp_B_rad_s = np.zeros(3)
        if self.mode in PILOT_MODES:
            return self._pilot_demand(view)
        if self.mode in GUIDED_MODES:
            return ControlDemand("level", yaw_rad=self.hold_yaw, hold_z_W_m=self.hold_p[2])
        if self.mode == LAND:
            if view.landed:
                return ControlDemand("level", yaw_rad=self.hold_yaw, throttle=0.0)
            return ControlDemand("hold_position", yaw_rad=self.hold_yaw, hold_p_W_m=self.hold_p,
                                 climb_rate_m_s=-float(self.params["LAND_SPEED"]) / 100.0)
        return ControlDemand("hold_position", yaw_rad=self.hold_yaw, hold_p_W_m=self.hold_p,
                             hold_z_W_m=self.hold_p[2])
