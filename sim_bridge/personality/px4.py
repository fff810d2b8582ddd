"""PX4 multicopter personality (pure): what PX4 v1.15 accepts, refuses and sends on its
onboard link. Each rule's source (SITL measurement or firmware function) is in
docs/emulator.md, "Parity with the real autopilots".

- HEARTBEAT autopilot 12, type 2; ``custom_mode = main << 16 | sub << 24`` (POSCTL 3,
  ALTCTL 2, OFFBOARD 6, AUTO 4 with LOITER 3 = Hold, LAND 6). base_mode 1 (custom) + 128
  (armed) + the control flags: POSCTL/ALTCTL 64 + 16 (209 armed), AUTO 4 + 8 + 16 (157),
  OFFBOARD rates nothing (129), OFFBOARD attitude 16 (145). system_status 0 until the
  estimator is ready (``boot_s``), 5 while a failsafe action runs, else 3 / 4.
- OFFBOARD (DO_SET_MODE 1, 6): armed, granted when the last offboard setpoint is at most
  COM_OF_LOSS_T old (one is enough), else TEMPORARILY_REJECTED; disarmed, always granted.
  ``strict_offboard_entry`` (an emulator option) asks for > 2 Hz during >= 1 s instead.
- A SET_ATTITUDE_TARGET using attitude or roll + pitch rates is an offboard signal
  whatever its values: non-finite values keep the last usable ones, thrust and rates out
  of range are clipped. Mask 255 (nothing used) is no signal. ``strict_setpoints``
  rejects unusable values instead (they then refresh nothing).
- Offboard loss (armed, COM_OF_LOSS_T without a signal): COM_OBL_RC_ACT, default 0 =
  Position: heartbeat POSCTL, system_status 5; without manual control (RC or
  MANUAL_CONTROL) it descends at MPC_LAND_SPEED, disarms COM_DISARM_LAND after
  touch-down and reads OFFBOARD again (status 0). POSCTL / ALTCTL by DO_SET_MODE need
  manual control (else TEMPORARILY_REJECTED).
- No STATUSTEXT at all (PX4 sends its texts as events / on the GCS link).
- Streams: the onboard set (:mod:`.px4_tables`); the estimator's outputs start after
  ``boot_s``. ATTITUDE_TARGET: type_mask 0, the rate setpoint, and q / thrust /
  time_boot_ms of the last attitude setpoint (frozen in OFFBOARD rates).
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
    ParamStore,
    StreamTable,
    VehicleView,
    ack,
    quat_usable,
    setpoint_problem,
)
from sim_bridge.personality.px4_tables import (
    ESTIMATOR_STREAMS,
    LAND,
    ONBOARD_RATES_HZ,
    STREAM_IDS,
    offboard_loss_mode,
    px4_params,
    stream_ids,
)

MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_OFFBOARD = 2, 3, 4, 6
SUB_LOITER, SUB_LAND = 3, 6
MODE_NAMES = {(2, 0): "ALTCTL", (3, 0): "POSCTL", (6, 0): "OFFBOARD", (4, 3): "AUTO_LOITER",
              (4, 6): "AUTO_LAND"}
START_MODES = {"hold": (4, 3), "posctl": (3, 0), "altctl": (2, 0), "land": (4, 6)}
STREAM_GAP_MAX_S = 0.5  # strict entry: > 2 Hz
STREAM_MIN_S = 1.0  # strict entry: for >= 1 s
BOOT_S_PX4_SITL = 35.0  # PX4 SITL (SIH): no attitude and no arming before ~35 s
COM_RC_LOSS_T_S = 0.5  # PX4 default


class Px4Personality(Personality):
    flavour = "px4"
    autopilot_type = M.MAV_AUTOPILOT_PX4
    flight_sw_version = (1 << 24) | (15 << 16) | (2 << 8) | 255  # v1.15.2 official
    capabilities = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
    streamable = STREAM_IDS
    request_unknown_result = M.MAV_RESULT_DENIED  # handle_request_message_command

    def __init__(self, sysid: int = 1, compid: int = 1, *, start_mode: str = "hold",
                 armed: bool = True, hover_reported: float = 0.39,
                 params: Mapping[str, float] | None = None,
                 stream_rates_hz: Mapping[str, float] | None = None,
                 max_rate_rad_s: float = 20.0, view0: VehicleView | None = None,
                 boot_s: float = 0.0, strict_offboard_entry: bool = False,
                 strict_setpoints: bool = False, strict_params: bool = False) -> None:
        rates = dict(ONBOARD_RATES_HZ)
        rates.update(stream_rates_hz or {})
        store = ParamStore(px4_params(hover_reported), bytewise=True, strict=strict_params)
        for k, v in (params or {}).items():
            if k not in store:
                raise ValueError(f"autopilot.params.{k}: not a parameter the PX4 emulation "
                                 "models")
            store.set_value(k, v)
        super().__init__(sysid, compid, store, StreamTable(stream_ids(rates)),
                         max_rate_rad_s, armed)
        if start_mode not in START_MODES:
            raise ValueError(f"autopilot.start_mode {start_mode!r}: PX4 start modes are "
                             f"{sorted(START_MODES)}")
        self.main, self.sub = START_MODES[start_mode]
        self.pilot_rc = start_mode in ("posctl", "altctl")  # a pilot flies it (RC)
        self.boot_s = float(boot_s)
        self.strict_entry = strict_offboard_entry
        self.strict_setpoints = strict_setpoints
        self.hover_throttle_belief = float(store["MPC_THR_HOVER"])
        self.last_sp_s = -math.inf
        self.stream_start_s = -math.inf
        self.sp: ControlDemand | None = None  # last offboard setpoint (usable values)
        self.failsafe = False  # a failsafe action is running (system_status 5)
        self.failsafe_from: tuple[int, int] | None = None  # the mode the failsafe left
        self.manual_s = -math.inf  # last MANUAL_CONTROL (PX4 COM_RC_IN_MODE 1: MAVLink)
        # pilot_rc (set above): the pilot has used the RC mode switch
        self.hold_p: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.hold_yaw = 0.0
        self.landed_since_s = math.inf
        self._no_manual = False
        if view0 is not None:
            self._no_manual = not self.manual_control(view0)
            self._capture_hold(view0)
            self.mode_log.append((view0.t_s, self.mode_name))

    # --- state -----------------------------------------------------------------------

    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get((self.main, self.sub), f"MODE_{self.main}_{self.sub}")

    @property
    def custom_mode(self) -> int:
        return (self.main << 16) | (self.sub << 24)

    def booting(self, t_s: float) -> bool:
        return t_s < self.boot_s

    def heartbeat(self, view: VehicleView) -> Msg:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.main in (MAIN_POSCTL, MAIN_ALTCTL):
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        elif self.main == MAIN_AUTO:
            base |= (M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
                     | M.MAV_MODE_FLAG_STABILIZE_ENABLED)
        elif self.sp is not None and self.sp.kind == "attitude":  # OFFBOARD attitude
            base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if self.booting(view.t_s) or (not self.armed and self.main == MAIN_OFFBOARD
                                      and not self.signal_ok(view.t_s)):
            state = M.MAV_STATE_UNINIT  # preflight checks fail: ARMING_STATE_STANDBY_ERROR
        elif self.failsafe and self.armed:
            state = M.MAV_STATE_CRITICAL
        else:
            state = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base,
                                           self.custom_mode, state, 3)

    def stream_msg(self, mid: int, view: VehicleView) -> Msg | None:
        if mid in ESTIMATOR_STREAMS and self.booting(view.t_s):
            return None
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            return self._attitude_target_msg(view)
        return super().stream_msg(mid, view)

    def _attitude_target_msg(self, view: VehicleView) -> Msg:
        """ATTITUDE_TARGET as PX4's stream: the rate setpoint now, the attitude setpoint's
        q, thrust and time as last published (frozen while OFFBOARD flies rates)."""
        w = self.loop_rates_B_rad_s
        t, q, thr = self.att_sp or (view.t_s, (1.0, 0.0, 0.0, 0.0), view.throttle)
        return M.MAVLink_attitude_target_message(int(t * 1000.0) & 0xFFFFFFFF, 0, list(q),
                                                 float(w[0]), float(w[1]), float(w[2]), thr)

    def _capture_hold(self, view: VehicleView) -> None:
        self.hold_p = (float(view.p_W_m[0]), float(view.p_W_m[1]), float(view.p_W_m[2]))
        self.hold_yaw = R_WB_to_euler(view.R_WB_est)[2]

    def _set_mode(self, main: int, sub: int, view: VehicleView) -> None:
        if (main, sub) == (self.main, self.sub):
            return
        self.main, self.sub = main, sub
        if main != MAIN_OFFBOARD:
            self._capture_hold(view)
        self.landed_since_s = math.inf
        self.demand_changed = True
        self.note_mode(view.t_s)

    def pilot_switch(self, mode_name: str, view: VehicleView) -> None:
        """The pilot's flight-mode switch (RC), e.g. ``POSCTL``: always honoured."""
        by_name = {v: k for k, v in MODE_NAMES.items()}
        if mode_name not in by_name:
            raise ValueError(f"PX4 mode {mode_name!r} is not one of {sorted(by_name)}")
        self.failsafe = False
        self.pilot_rc = True
        self._set_mode(*by_name[mode_name], view)

    def manual_control(self, view: VehicleView) -> bool:
        """Manual control present: an RC receiver, the pilot's switch, or MANUAL_CONTROL
        within COM_RC_LOSS_T (0.5 s)."""
        return (view.rc_throttle_us is not None or self.pilot_rc
                or view.t_s - self.manual_s <= COM_RC_LOSS_T_S)

    def other(self, msg: Msg, view: VehicleView) -> list[Msg]:
        if msg.get_type() == "MANUAL_CONTROL":
            self.manual_s = view.t_s
        return []

    def signal_ok(self, t_s: float) -> bool:
        """The offboard signal as commander's offboard check sees it."""
        if self.strict_entry:
            return (t_s - self.last_sp_s <= STREAM_GAP_MAX_S
                    and t_s - self.stream_start_s >= STREAM_MIN_S - 1e-9)
        return t_s - self.last_sp_s <= float(self.params["COM_OF_LOSS_T"]) + 1e-9

    # --- commands ----------------------------------------------------------------------

    def command(self, msg: Msg, view: VehicleView) -> list[Msg] | None:
        cmd = msg.command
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
        return None

    def _arm(self, msg: Msg, view: VehicleView) -> list[Msg]:
        arm = msg.p[0] == 1.0
        force = int(msg.p[1]) == 21196 if math.isfinite(msg.p[1]) else False
        if msg.p[0] not in (0.0, 1.0):
            return [ack(msg, M.MAV_RESULT_DENIED)]
        if arm == self.armed:
            return [ack(msg, M.MAV_RESULT_ACCEPTED)]
        if arm:
            if self.booting(view.t_s) or (self.main == MAIN_OFFBOARD
                                          and not self.signal_ok(view.t_s)):
                return [ack(msg, M.MAV_RESULT_TEMPORARILY_REJECTED)]  # preflight checks
            self.armed = True
            self.failsafe = False
            self._capture_hold(view)
            self.demand_changed = True
            return [ack(msg, M.MAV_RESULT_ACCEPTED)]
        if not view.landed and not force:
            return [ack(msg, M.MAV_RESULT_TEMPORARILY_REJECTED)]
        self._disarm()
        return [ack(msg, M.MAV_RESULT_ACCEPTED)]

    def _disarm(self, view: VehicleView | None = None) -> None:
        """Disarm; a failsafe ends, the mode it left comes back (SITL: OFFBOARD again)."""
        self.armed = False
        self.failsafe = False
        self.demand_changed = True
        if self.failsafe_from is not None and view is not None:
            self._set_mode(*self.failsafe_from, view)
        self.failsafe_from = None

    def _do_set_mode(self, msg: Msg, view: VehicleView) -> list[Msg]:
        p = msg.p
        if not all(math.isfinite(x) for x in p[:3]) or not int(p[0]) & 1:
            return [ack(msg, M.MAV_RESULT_UNSUPPORTED)]
        main, sub = int(p[1]), int(p[2])
        if main != MAIN_AUTO:
            sub = 0
        return self._switch(msg, main, sub, view)

    def _switch(self, msg: Msg, main: int, sub: int, view: VehicleView) -> list[Msg]:
        if (main, sub) not in MODE_NAMES:
            return [ack(msg, M.MAV_RESULT_TEMPORARILY_REJECTED)]
        if main == MAIN_OFFBOARD and self.armed and not self.signal_ok(view.t_s):
            return [ack(msg, M.MAV_RESULT_TEMPORARILY_REJECTED)]
        if main in (MAIN_POSCTL, MAIN_ALTCTL) and not self.manual_control(view):
            return [ack(msg, M.MAV_RESULT_TEMPORARILY_REJECTED)]  # needs manual control
        self.failsafe, self.failsafe_from = False, None  # a commanded mode change ends it
        self._set_mode(main, sub, view)
        return [ack(msg, M.MAV_RESULT_ACCEPTED)]

    # --- setpoints ---------------------------------------------------------------------

    def attitude_target(self, msg: Msg, view: VehicleView) -> list[Msg]:
        tm = msg.type_mask
        use_att = not tm & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        use_rates = (not tm & M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                     and not tm & M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
        if not use_att and not use_rates:
            self.counters.rejected_setpoints += 1  # no offboard_control_mode published
            return []
        yaw_rate = 0.0 if tm & M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE \
            else msg.body_yaw_rate
        rates = (msg.body_roll_rate, msg.body_pitch_rate, yaw_rate)
        q = tuple(msg.q) if use_att else None
        problem = setpoint_problem(None if use_att else rates, msg.thrust, q,
                                   self.max_rate_rad_s)
        if problem and self.strict_setpoints:
            self.reject(problem)
            return []
        if problem == "nan":
            self.counters.nan_setpoints += 1
        elif problem:
            self.counters.clipped_setpoints += 1
        d = self._usable(use_att, rates, q, float(msg.thrust))
        t = view.t_s
        if t - self.last_sp_s > STREAM_GAP_MAX_S:
            self.stream_start_s = t
        self.last_sp_s = t
        self.sp = d
        if self.main == MAIN_OFFBOARD:
            self.counters.setpoints_accepted += 1
            self.demand_changed = True
        else:
            self.counters.setpoints_ignored_mode += 1
        return []

    def _usable(self, use_att: bool, rates: tuple[float, float, float],
                q: tuple[float, ...] | None, thrust: float) -> ControlDemand:
        """The setpoint the vehicle flies: values clipped, non-finite ones replaced by the
        last usable setpoint's (or hover / level when there is none)."""
        prev = self.sp
        if math.isfinite(thrust):
            thr = min(max(thrust, 0.0), 1.0)
        else:
            thr = prev.throttle if prev is not None and prev.throttle is not None \
                else self.hover_throttle_belief
        if use_att:
            if q is not None and quat_usable(q):
                qa = np.asarray(q, dtype=float)
                qn = tuple(float(x) for x in qa / np.linalg.norm(qa))
            else:
                qn = prev.q_sp_wxyz if prev is not None and prev.q_sp_wxyz is not None \
                    else (1.0, 0.0, 0.0, 0.0)
            return ControlDemand("attitude", q_sp_wxyz=qn, throttle=thr)  # type: ignore[arg-type]
        if all(math.isfinite(r) for r in rates):
            lim = self.max_rate_rad_s
            w = tuple(min(max(float(r), -lim), lim) for r in rates)
        else:
            w = prev.omega_B_rad_s if prev is not None and prev.kind == "rates" \
                else (0.0, 0.0, 0.0)
        return ControlDemand("rates", omega_B_rad_s=w, throttle=thr)  # type: ignore[arg-type]

    # --- time ----------------------------------------------------------------------

    def next_deadline_s(self) -> float:
        if self.main == MAIN_OFFBOARD and self.armed:
            return self.last_sp_s + float(self.params["COM_OF_LOSS_T"])
        if self.armed and self._landing_mode():
            return 0.0 if not math.isfinite(self.landed_since_s) else \
                self.landed_since_s + max(0.0, float(self.params["COM_DISARM_LAND"]))
        return math.inf

    def _landing_mode(self) -> bool:
        """Land, or a manual mode flown without manual control (a failsafe fallback):
        the vehicle descends and disarms COM_DISARM_LAND after touch-down."""
        return (self.main, self.sub) == LAND or (self.main in (MAIN_POSCTL, MAIN_ALTCTL)
                                                 and self._no_manual)

    def update(self, view: VehicleView) -> list[Msg]:
        t = view.t_s
        if self.main == MAIN_OFFBOARD and self.armed and t - self.last_sp_s >= \
                float(self.params["COM_OF_LOSS_T"]) - 1e-9:
            mode = offboard_loss_mode(int(self.params["COM_OBL_RC_ACT"]))
            self.failsafe, self.failsafe_from = True, (self.main, self.sub)
            if mode is None:
                self._disarm(view)
            else:
                self._set_mode(*mode, view)
        self._no_manual = not self.manual_control(view)
        if self.armed and self._landing_mode():
            self.disarm_when_landed(view, float(self.params["COM_DISARM_LAND"]), "")
            if not self.armed:
                self._disarm(view)
        return []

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
        if self.main == MAIN_ALTCTL and not self._no_manual:
            return ControlDemand("level", yaw_rad=self.hold_yaw, hold_z_W_m=self.hold_p[2])
        if self._landing_mode():
            if view.landed:
                return ControlDemand("level", yaw_rad=self.hold_yaw, throttle=0.0)
            return ControlDemand("hold_position", yaw_rad=self.hold_yaw, hold_p_W_m=self.hold_p,
                                 climb_rate_m_s=-float(self.params["MPC_LAND_SPEED"]))
        return ControlDemand("hold_position", yaw_rad=self.hold_yaw, hold_p_W_m=self.hold_p,
                             hold_z_W_m=self.hold_p[2])


__all__ = ["BOOT_S_PX4_SITL", "Px4Personality", "is_landed"]
