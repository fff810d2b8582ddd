"""PX4 multicopter personality (pure): what PX4 v1.14 accepts, refuses and sends.

- HEARTBEAT autopilot 12 (PX4), type 2 (quadrotor); ``custom_mode = main << 16 |
  sub << 24`` (POSCTL 3, ALTCTL 2, OFFBOARD 6, AUTO 4 with LOITER 3 = Hold, LAND 6).
- ``MAV_CMD_DO_SET_MODE``: param1 with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1), param2 main
  mode, param3 sub mode. A refused switch is TEMPORARILY_REJECTED plus the STATUSTEXT
  "Switching to <mode> is currently not available", as PX4's commander does.
- OFFBOARD is granted only when setpoints have streamed at more than 2 Hz (gaps <= 0.5
  s) for at least 1 s. Offboard loss: ``COM_OF_LOSS_T`` (1.0 s) after the last setpoint
  it switches to the ``COM_OBL_RC_ACT`` mode (default 5 = Hold; 0 Position, 1 Altitude,
  4 Land); re-engaging OFFBOARD needs a new DO_SET_MODE.
- SET_ATTITUDE_TARGET: attitude when bit 7 (attitude ignore) is clear; else body rates
  when roll and pitch rates are not ignored (yaw rate 0 when ignored). Thrust 0..1.
  Non-finite values count as ``nan_setpoints``, out-of-range ones as
  ``rejected_setpoints``; neither refreshes the offboard stream.
- Streams as PX4's onboard link: ATTITUDE 100 Hz, ATTITUDE_QUATERNION 50,
  HIGHRES_IMU 50, LOCAL_POSITION_NED 30, ODOMETRY 30, SYS_STATUS 5, EXTENDED_SYS_STATE 5,
  HOME_POSITION 0.5, TIMESYNC 10, ATTITUDE_TARGET 10; SET_MESSAGE_INTERVAL changes them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from companion.frames import R_WB_to_euler
from sim_bridge.personality.base import M, Personality, is_landed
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

MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD = 2, 3, 4, 6
SUB_LOITER, SUB_LAND = 3, 6
MODE_NAMES = {(2, 0): "ALTCTL", (3, 0): "POSCTL", (6, 0): "OFFBOARD", (4, 3): "AUTO_LOITER",
              (4, 6): "AUTO_LAND"}
START_MODES = {"hold": (4, 3), "posctl": (3, 0), "altctl": (2, 0), "land": (4, 6)}
PRETTY = {"OFFBOARD": "Offboard", "AUTO_LOITER": "Hold", "POSCTL": "Position",
          "ALTCTL": "Altitude", "AUTO_LAND": "Land"}
OBL_ACTION = {0: (3, 0), 1: (2, 0), 4: (4, 6), 5: (4, 3)}

DEFAULT_RATES_HZ = {
    "ATTITUDE": 100.0, "ATTITUDE_QUATERNION": 50.0, "HIGHRES_IMU": 50.0,
    "LOCAL_POSITION_NED": 30.0, "ODOMETRY": 30.0, "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0, "HOME_POSITION": 0.5, "TIMESYNC": 10.0,
    "ATTITUDE_TARGET": 10.0, "GLOBAL_POSITION_INT": 0.0,
}
STREAM_GAP_MAX_S = 0.5  # > 2 Hz
STREAM_MIN_S = 1.0


def px4_params(hover_reported: float) -> list[Param]:
    I32, F = M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_REAL32
    return [
        Param("COM_OF_LOSS_T", 1.0, F, 0.0, 60.0),
        Param("COM_OBL_RC_ACT", 5, I32, 0, 7),
        Param("MPC_THR_HOVER", hover_reported, F, 0.1, 0.8),
        Param("MPC_LAND_SPEED", 0.7, F, 0.6, 3.0),
        Param("MC_ROLLRATE_MAX", 220.0, F, 0.0, 1800.0),
        Param("MC_PITCHRATE_MAX", 220.0, F, 0.0, 1800.0),
        Param("MC_YAWRATE_MAX", 200.0, F, 0.0, 1800.0),
        Param("COM_DISARM_LAND", 2.0, F, -1.0, 20.0),
        Param("MAV_SYS_ID", 1, I32, 1, 250),
        Param("MAV_TYPE", 2, I32, 0, 50),
        Param("SYS_AUTOSTART", 4001, I32, 0, 9999999),
    ]


def stream_ids(rates_hz: Mapping[str, float]) -> dict[int, float]:
    out = {}
    for name, hz in rates_hz.items():
        mid = getattr(M, f"MAVLINK_MSG_ID_{name}", None)
        if mid is None:
            raise ValueError(f"stream_rates_hz: unknown MAVLink message {name!r}")
        out[int(mid)] = float(hz)
    return out


class Px4Personality(Personality):
    flavour = "px4"
    autopilot_type = M.MAV_AUTOPILOT_PX4
    flight_sw_version = (1 << 24) | (14 << 16) | (3 << 8) | 255  # v1.14.3 official
    capabilities = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)

    def __init__(self, sysid: int = 1, compid: int = 1, *, start_mode: str = "hold",
                 armed: bool = True, hover_reported: float = 0.39,
                 params: Mapping[str, float] | None = None,
                 stream_rates_hz: Mapping[str, float] | None = None,
                 max_rate_rad_s: float = 20.0, view0: VehicleView | None = None) -> None:
        rates = dict(DEFAULT_RATES_HZ)
        rates.update(stream_rates_hz or {})
        store = ParamStore(px4_params(hover_reported), bytewise=True)
        for k, v in (params or {}).items():
            if k not in store:
                raise ValueError(f"autopilot.params.{k}: not a parameter the PX4 emulation "
                                 "models")
            store.set_value(k, v)
        super().__init__(sysid, compid, store, StreamTable(stream_ids(rates)),
                         max_rate_rad_s, armed)
        self.streamable = frozenset(self.streams.defaults_hz) | {
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_VFR_HUD,
            M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_SCALED_IMU,
            M.MAVLINK_MSG_ID_HOME_POSITION}
        if start_mode not in START_MODES:
            raise ValueError(f"autopilot.start_mode {start_mode!r}: PX4 start modes are "
                             f"{sorted(START_MODES)}")
        self.main, self.sub = START_MODES[start_mode]
        self.hover_throttle_belief = float(store["MPC_THR_HOVER"])
        self.last_sp_s = -math.inf
        self.stream_start_s = -math.inf
        self.sp: ControlDemand | None = None  # last valid offboard setpoint
        self.hold_p: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.hold_yaw = 0.0
        self.landed_since_s = math.inf
        if view0 is not None:
            self._capture_hold(view0)
            self.mode_log.append((view0.t_s, self.mode_name))

    # --- state -----------------------------------------------------------------------

    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get((self.main, self.sub), f"MODE_{self.main}_{self.sub}")

    @property
    def custom_mode(self) -> int:
        return (self.main << 16) | (self.sub << 24)

    def heartbeat(self, view: VehicleView) -> Msg:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.main in (MAIN_AUTO, MAIN_OFFBOARD):
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
        elif self.main == MAIN_POSCTL:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        else:
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        state = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base,
                                           self.custom_mode, state, 3)

    def _capture_hold(self, view: VehicleView) -> None:
        self.hold_p = (float(view.p_W_m[0]), float(view.p_W_m[1]), float(view.p_W_m[2]))
        self.hold_yaw = R_WB_to_euler(view.R_WB_est)[2]

    def _set_mode(self, main: int, sub: int, view: VehicleView) -> None:
        if (main, sub) == (self.main, self.sub):
            return
        self.main, self.sub = main, sub
        if main != MAIN_OFFBOARD:
            self._capture_hold(view)
        self.demand_changed = True
        self.note_mode(view.t_s)

    def pilot_switch(self, mode_name: str, view: VehicleView) -> None:
        """The pilot's flight-mode switch (RC), e.g. ``POSCTL``: always honoured."""
        by_name = {v: k for k, v in MODE_NAMES.items()}
        if mode_name not in by_name:
            raise ValueError(f"PX4 mode {mode_name!r} is not one of {sorted(by_name)}")
        self._set_mode(*by_name[mode_name], view)

    def stream_ok(self, t_s: float) -> bool:
        return (t_s - self.last_sp_s <= STREAM_GAP_MAX_S
                and t_s - self.stream_start_s >= STREAM_MIN_S - 1e-9)

    # --- commands ----------------------------------------------------------------------

    def command(self, msg: Msg, view: VehicleView) -> list[Msg] | None:
        cmd, p = msg.command, msg.p
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm(msg, view)
        if cmd == M.MAV_CMD_DO_SET_MODE:
            return self._do_set_mode(msg, view)
        if cmd == M.MAV_CMD_NAV_LAND:
            return self._switch(msg, MAIN_AUTO, SUB_LAND, view)
        if cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            return self._switch(msg, MAIN_AUTO, SUB_LOITER, view)
        if cmd == M.MAV_CMD_DO_SET_HOME:
            return [ack(msg, M.MAV_RESULT_DENIED)]
        del p
        return None

    def _arm(self, msg: Msg, view: VehicleView) -> list[Msg]:
        arm = msg.p[0] == 1.0
        force = int(msg.p[1]) == 21196 if math.isfinite(msg.p[1]) else False
        if msg.p[0] not in (0.0, 1.0):
            return [ack(msg, M.MAV_RESULT_DENIED)]
        if arm == self.armed:
            return [ack(msg, M.MAV_RESULT_ACCEPTED)]
        if arm:
            if self.main == MAIN_OFFBOARD and not self.stream_ok(view.t_s):
                return [ack(msg, M.MAV_RESULT_TEMPORARILY_REJECTED),
                        self.info("Arming denied: offboard signal lost", M.MAV_SEVERITY_CRITICAL)]
            self.armed = True
            self._capture_hold(view)
            self.demand_changed = True
            return [ack(msg, M.MAV_RESULT_ACCEPTED), self.info("Armed by external command")]
        if not view.landed and not force:
            return [ack(msg, M.MAV_RESULT_TEMPORARILY_REJECTED),
                    self.info("Disarming denied: not landed", M.MAV_SEVERITY_CRITICAL)]
        self.armed = False
        self.demand_changed = True
        return [ack(msg, M.MAV_RESULT_ACCEPTED), self.info("Disarmed by external command")]

    def _do_set_mode(self, msg: Msg, view: VehicleView) -> list[Msg]:
        p = msg.p
        if not all(math.isfinite(x) for x in p[:3]) or not int(p[0]) & 1:
            return [ack(msg, M.MAV_RESULT_UNSUPPORTED)]
        main, sub = int(p[1]), int(p[2])
        if main != MAIN_AUTO:
            sub = 0
        return self._switch(msg, main, sub, view)

    def _switch(self, msg: Msg, main: int, sub: int, view: VehicleView) -> list[Msg]:
        name = MODE_NAMES.get((main, sub))
        if name is None:
            return [ack(msg, M.MAV_RESULT_TEMPORARILY_REJECTED),
                    self.info(f"Switching to mode {main}/{sub} is currently not available",
                              M.MAV_SEVERITY_CRITICAL)]
        if main == MAIN_OFFBOARD and not self.stream_ok(view.t_s):
            return [ack(msg, M.MAV_RESULT_TEMPORARILY_REJECTED),
                    self.info("Switching to Offboard is currently not available",
                              M.MAV_SEVERITY_CRITICAL)]
        self._set_mode(main, sub, view)
        return [ack(msg, M.MAV_RESULT_ACCEPTED)]

    # --- setpoints ---------------------------------------------------------------------

    def attitude_target(self, msg: Msg, view: VehicleView) -> list[Msg]:
        tm = msg.type_mask
        use_att = not tm & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        use_rates = (not tm & M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                     and not tm & M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
        if not use_att and not use_rates:
            self.counters.rejected_setpoints += 1
            return []
        yaw_rate = 0.0 if tm & M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE \
            else msg.body_yaw_rate
        rates = (msg.body_roll_rate, msg.body_pitch_rate, yaw_rate)
        q = tuple(msg.q) if use_att else None
        problem = setpoint_problem(None if use_att else rates, msg.thrust, q,
                                   self.max_rate_rad_s)
        if problem:
            self.reject(problem)
            return []
        t = view.t_s
        if t - self.last_sp_s > STREAM_GAP_MAX_S:
            self.stream_start_s = t
        self.last_sp_s = t
        if use_att:
            d = ControlDemand("attitude", q_sp_wxyz=q, throttle=float(msg.thrust))  # type: ignore[arg-type]
        else:
            d = ControlDemand("rates", omega_B_rad_s=rates, throttle=float(msg.thrust))
        self.sp = d
        if self.main == MAIN_OFFBOARD:
            self.counters.setpoints_accepted += 1
            self.demand_changed = True
        else:
            self.counters.setpoints_ignored_mode += 1
        return []

    # --- time ----------------------------------------------------------------------

    def next_deadline_s(self) -> float:
        if self.main == MAIN_OFFBOARD:
            return self.last_sp_s + float(self.params["COM_OF_LOSS_T"])
        if self.main == MAIN_AUTO and self.sub == SUB_LAND and self.armed:
            return 0.0 if not math.isfinite(self.landed_since_s) else \
                self.landed_since_s + max(0.0, float(self.params["COM_DISARM_LAND"]))
        return math.inf

    def update(self, view: VehicleView) -> list[Msg]:
        t = view.t_s
        out: list[Msg] = []
        if self.main == MAIN_OFFBOARD and t - self.last_sp_s >= \
                float(self.params["COM_OF_LOSS_T"]) - 1e-9:
            act = int(self.params["COM_OBL_RC_ACT"])
            main, sub = OBL_ACTION.get(act, (MAIN_AUTO, SUB_LOITER))
            out.append(self.info("Failsafe activated: offboard signal lost",
                                 M.MAV_SEVERITY_CRITICAL))
            self._set_mode(main, sub, view)
        if self.main == MAIN_AUTO and self.sub == SUB_LAND and self.armed:
            out += self.disarm_when_landed(view, float(self.params["COM_DISARM_LAND"]),
                                           "Disarmed by landing", "Landing detected")
        return out

    def param_changed(self, name: str) -> None:
        if name == "MPC_THR_HOVER":
            self.hover_throttle_belief = float(self.params[name])

    def compute_demand(self, view: VehicleView) -> ControlDemand:
        if not self.armed:
            return IDLE
        if self.main == MAIN_OFFBOARD and self.sp is not None:
            d = self.sp
            self.rates_sp_B_rad_s = np.asarray(d.omega_B_rad_s, dtype=float)
            return d
        self.rates_sp_B_rad_s = np.zeros(3)
        if self.main == MAIN_ALTCTL:
            return ControlDemand("level", yaw_rad=self.hold_yaw, hold_z_W_m=self.hold_p[2])
        if self.main == MAIN_AUTO and self.sub == SUB_LAND:
            if view.landed:
                return ControlDemand("level", yaw_rad=self.hold_yaw, throttle=0.0)
            return ControlDemand("hold_position", yaw_rad=self.hold_yaw, hold_p_W_m=self.hold_p,
                                 climb_rate_m_s=-float(self.params["MPC_LAND_SPEED"]))
        return ControlDemand("hold_position", yaw_rad=self.hold_yaw, hold_p_W_m=self.hold_p,
                             hold_z_W_m=self.hold_p[2])


__all__ = ["Px4Personality", "is_landed"]
