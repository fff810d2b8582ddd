"""Protocol handling both personalities share (pure: messages in, messages out).

:class:`Personality` dispatches decoded pymavlink messages, answers the common
microservices (TIMESYNC, PARAM, SET_MESSAGE_INTERVAL / GET_MESSAGE_INTERVAL,
REQUEST_MESSAGE, AUTOPILOT_VERSION), counts bad input, and schedules HEARTBEAT and the
telemetry streams. Subclasses (:mod:`.px4`, :mod:`.ardupilot`) decide modes, arming,
setpoint interpretation and timeouts, and say what the inner loops must do
(:meth:`Personality.demand`). Time is always the caller's simulated ``view.t_s``.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.frames import R_to_quat_wxyz
from sim_bridge.personality.common import (
    IDLE,
    ControlDemand,
    Counters,
    Msg,
    ParamStore,
    StreamTable,
    VehicleView,
    ack,
    addressed_to_us,
    statustext,
)
from sim_bridge.personality.messages import msg_attitude_target, timesync_reply
from sim_bridge.personality.messages_extra import build_any as build

M = mavlink
MAX_TILT_COS_LANDED = 0.98


class Personality:
    """Base class; see the module docstring."""

    flavour: ClassVar[str] = ""
    autopilot_type: ClassVar[int] = 0
    flight_sw_version: ClassVar[int] = 0
    capabilities: ClassVar[int] = 0
    #: messages this autopilot can stream on request (SET_MESSAGE_INTERVAL)
    streamable: ClassVar[frozenset[int]] = frozenset()
    #: COMMAND_ACK result of REQUEST_MESSAGE for a message it cannot send
    request_unknown_result: ClassVar[int] = M.MAV_RESULT_FAILED
    #: ... and of SET_MESSAGE_INTERVAL for a message it has no stream for
    interval_unknown_result: ClassVar[int] = M.MAV_RESULT_FAILED

    def __init__(self, sysid: int, compid: int, params: ParamStore, streams: StreamTable,
                 max_rate_rad_s: float, armed: bool) -> None:
        self.sysid = sysid
        self.compid = compid
        self.params = params
        self.streams = streams
        self.max_rate_rad_s = max_rate_rad_s
        self.armed = armed
        self.counters = Counters()
        self.next_heartbeat_s = 0.0
        self.rates_sp_B_rad_s = np.zeros(3)  # last applied rate setpoint (for echoes)
        self._demand: ControlDemand = IDLE
        self.demand_changed = True
        self.mode_log: list[tuple[float, str]] = []  # (t_s, mode name) transitions
        self.hover_throttle_belief = 0.39
        self.gcs_seen = False
        # the attitude controller's last setpoint (t_s, q_wxyz, thrust) and rate setpoint,
        # as the outer loops report them (:meth:`controlled`)
        self.loop_rates_B_rad_s = np.zeros(3)
        self._att_sp_raw: tuple[float, object, float] | None = None

    # --- to override ----------------------------------------------------------------

    @property
    def mode_name(self) -> str:
        raise NotImplementedError

    def heartbeat(self, view: VehicleView) -> Msg:
        raise NotImplementedError

    def command(self, msg: Msg, view: VehicleView) -> list[Msg] | None:
        """Flavour-specific COMMAND_LONG/INT handling; ``None`` = not handled here."""
        raise NotImplementedError

    def attitude_target(self, msg: Msg, view: VehicleView) -> list[Msg]:
        raise NotImplementedError

    def other(self, msg: Msg, view: VehicleView) -> list[Msg]:
        """Messages the base does not know (SET_MODE, REQUEST_DATA_STREAM, ...)."""
        return []

    def update(self, view: VehicleView) -> list[Msg]:
        """Timeouts and mode logic; called at least at :meth:`next_deadline_s`."""
        return []

    def next_deadline_s(self) -> float:
        return math.inf

    def compute_demand(self, view: VehicleView) -> ControlDemand:
        raise NotImplementedError

    # --- shared -----------------------------------------------------------------------

    def set_demand(self, d: ControlDemand) -> None:
        self._demand = d
        self.demand_changed = True

    def demand(self, view: VehicleView) -> ControlDemand:
        return self.compute_demand(view)

    def disarm_when_landed(self, view: VehicleView, delay_s: float, disarm_text: str,
                           landed_text: str | None = None) -> list[Msg]:
        """Auto-disarm in a landing mode: ``delay_s`` after touch-down (both autopilots
        do it; only the delay and the texts differ)."""
        if not view.landed:
            self.landed_since_s = math.inf
            return []
        if not math.isfinite(self.landed_since_s):
            self.landed_since_s = view.t_s
            return [] if landed_text is None else [self.info(landed_text)]
        if view.t_s - self.landed_since_s >= delay_s:
            self.armed = False
            self.demand_changed = True
            return [self.info(disarm_text)]
        return []

    def controlled(self, t_s: float, demand: ControlDemand, rates_B_rad_s: np.ndarray,
                   throttle: float, att_sp: tuple[float, ...] | np.ndarray | None) -> None:
        """Hook: the outer loops ran ``demand``; ``att_sp`` is the attitude setpoint they
        tracked (wxyz quaternion or rotation matrix; ``None`` for a rate demand: no
        attitude controller ran)."""
        self.loop_rates_B_rad_s = rates_B_rad_s
        if att_sp is not None:
            self._att_sp_raw = (t_s, att_sp, float(throttle))

    @property
    def att_sp(self) -> tuple[float, tuple[float, float, float, float], float] | None:
        """The last attitude setpoint as (t_s, q_wxyz, thrust)."""
        raw = self._att_sp_raw
        if raw is None:
            return None
        t, a, thr = raw
        if isinstance(a, np.ndarray):
            q = R_to_quat_wxyz(a)
            a = (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
        return t, a, thr  # type: ignore[return-value]

    def note_mode(self, t_s: float) -> None:
        self.mode_log.append((t_s, self.mode_name))
        self.next_heartbeat_s = t_s  # the change goes out with the next cycle's HEARTBEAT

    def next_event_s(self) -> float:
        return min(self.next_heartbeat_s, self.streams.next_due_s(), self.next_deadline_s())

    def tick(self, view: VehicleView) -> list[Msg]:
        out = self.update(view)
        t = view.t_s
        if t + 1e-9 >= self.next_heartbeat_s:
            out.append(self.heartbeat(view))
            self.next_heartbeat_s = math.floor(t + 1e-9) + 1.0
        for mid in self.streams.due(t):
            m = self.stream_msg(mid, view)
            if m is not None:
                out.append(m)
        return out

    def stream_msg(self, mid: int, view: VehicleView) -> Msg | None:
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            return msg_attitude_target(view, self._demand, self.rates_sp_B_rad_s)
        return build(mid, view)

    def handle(self, msg: Msg, view: VehicleView) -> list[Msg]:
        c = self.counters
        t = msg.get_type()
        if t == "BAD_DATA":
            c.count_bad_data(str(getattr(msg, "reason", "")))
            return []
        if t.startswith("UNKNOWN_"):  # an id outside the dialect: its CRC was never checked
            c.unknown_messages += 1
            return []
        c.packets_in += 1
        if not addressed_to_us(msg, self.sysid, self.compid, c):
            return []
        if t == "HEARTBEAT":
            self.gcs_seen = True
            return []
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            return self._command(msg, view)
        if t == "SET_ATTITUDE_TARGET":
            return self.attitude_target(msg, view)
        if t in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            out, changed = self.params.handle(msg, c)
            if changed:
                self.param_changed(changed)
            return out
        if t == "TIMESYNC":
            r = timesync_reply(msg, view)
            return [] if r is None else [r]
        return self.other(msg, view)

    def param_changed(self, name: str) -> None:
        """Hook: a PARAM_SET changed ``name``."""

    def _command(self, msg: Msg, view: VehicleView) -> list[Msg]:
        c = self.counters
        c.commands += 1
        p = [getattr(msg, f"param{i}", 0.0) for i in range(1, 8)]
        if msg.get_type() == "COMMAND_INT":
            p[4], p[5] = float(msg.x), float(msg.y)
            p[6] = float(msg.z)
        msg.p = p  # normalised parameters for the handlers
        out = self.command(msg, view)
        if out is None:
            out = self._common_command(msg, view)
        for m in out:
            if m.get_type() == "COMMAND_ACK" and m.result in (M.MAV_RESULT_DENIED,
                                                               M.MAV_RESULT_FAILED,
                                                               M.MAV_RESULT_TEMPORARILY_REJECTED):
                c.denied_commands += 1
        return out

    def _common_command(self, msg: Msg, view: VehicleView) -> list[Msg]:
        cmd, p = msg.command, msg.p
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid not in self.streamable:
                return [ack(msg, self.interval_unknown_result),
                        *self.unknown_interval_text(mid)]
            if not math.isfinite(p[1]):
                return [ack(msg, M.MAV_RESULT_FAILED)]
            self.streams.set_interval(mid, p[1], view.t_s)
            return [ack(msg, M.MAV_RESULT_ACCEPTED)]
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid not in self.streamable:
                return [ack(msg, M.MAV_RESULT_FAILED)]
            return [ack(msg, M.MAV_RESULT_ACCEPTED),
                    M.MAVLink_message_interval_message(mid, self.streams.interval_us(mid))]
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            m = self.requested(int(p[0]) if math.isfinite(p[0]) else -1, view)
            if m is None:
                return [ack(msg, self.request_unknown_result)]
            return [ack(msg, M.MAV_RESULT_ACCEPTED), m]
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return [ack(msg, M.MAV_RESULT_ACCEPTED), self.autopilot_version()]
        if cmd == M.MAV_CMD_GET_HOME_POSITION:
            return [ack(msg, M.MAV_RESULT_ACCEPTED), build(M.MAVLINK_MSG_ID_HOME_POSITION, view)]
        self.counters.unknown_commands += 1
        return [ack(msg, M.MAV_RESULT_UNSUPPORTED)]

    def unknown_interval_text(self, mid: int) -> list[Msg]:
        """STATUSTEXT that comes with a refused SET_MESSAGE_INTERVAL (none by default)."""
        return []

    def requested(self, mid: int, view: VehicleView) -> Msg | None:
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self.autopilot_version()
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat(view)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            return self.stream_msg(mid, view)
        if mid in self.streamable:
            return build(mid, view)
        return None

    def autopilot_version(self) -> Msg:
        return M.MAVLink_autopilot_version_message(
            self.capabilities, self.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
            0, 0, 0x0123456789ABCDEF + self.sysid)

    def reject(self, kind: str | None) -> None:
        if kind == "nan":
            self.counters.nan_setpoints += 1
        else:
            self.counters.rejected_setpoints += 1

    def info(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> Msg:
        return statustext(severity, text)


def is_landed(view: VehicleView, ground_z_W_m: float = 0.0) -> bool:
    return bool(view.p_W_m[2] >= ground_z_W_m - 0.02 and abs(view.v_W_m_s[2]) < 0.3)
