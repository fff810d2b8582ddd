"""What both autopilot personalities share (pure: no sockets, no clocks, no threads).

- :class:`VehicleView`: the vehicle as the emulated autopilot sees it at one instant
  (its attitude *estimate*, gyro reading, position, armed/landed) — input to every call.
- :class:`ControlDemand`: what the autopilot asks its inner loops to do now (rates,
  attitude, level, position hold or idle, with a vertical channel that is a throttle,
  a climb rate or an altitude). :mod:`sim_bridge.personality.control` turns it into a
  plant command.
- :class:`Counters`: the bad-input and protocol counters shown in the status output.
- :class:`ParamStore`: the PARAM protocol for the modelled parameters, PX4 (bytewise
  ints) or ArduPilot (C-cast) encoding.
- :class:`StreamTable`: periodic message schedule (SET_MESSAGE_INTERVAL semantics).
- :func:`setpoint_problem`: why a setpoint's values are unusable.

The message builders are in :mod:`sim_bridge.personality.messages`.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

Vec3 = NDArray[np.float64]
Mat3 = NDArray[np.float64]
Msg = Any  # a pymavlink MAVLink_message (typed loosely: pymavlink has no stubs)

GRAVITY_M_S2 = 9.80665
EARTH_RADIUS_M = 6_378_137.0


@dataclass(frozen=True)
class VehicleView:
    """One instant of the vehicle, as the autopilot's estimator reports it."""

    t_s: float
    p_W_m: Vec3
    v_W_m_s: Vec3
    R_WB_est: Mat3  # reported attitude estimate (truth + estimator error)
    gyro_B_rad_s: Vec3  # gyro reading (truth + bias/noise faults)
    accel_B_m_s2: Vec3  # specific force (accelerometer)
    armed: bool
    landed: bool
    throttle: float  # collective throttle actually applied, 0..1
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    R_WB_true: Mat3 | None = None  # true attitude (SIH / SITL ground-truth messages)
    rc_throttle_us: float | None = None  # RC throttle channel; None = no RC receiver

    @property
    def R_WB_truth(self) -> Mat3:
        return self.R_WB_est if self.R_WB_true is None else self.R_WB_true

    @property
    def time_boot_ms(self) -> int:
        return int(self.t_s * 1000.0) & 0xFFFFFFFF

    @property
    def time_usec(self) -> int:
        return int(self.t_s * 1e6)


@dataclass(frozen=True)
class ControlDemand:
    """What the inner loops must do. Vertical channel: exactly one of ``throttle``,
    ``climb_rate_m_s`` (up positive) and ``hold_z_W_m`` (NED z), unless ``idle``."""

    kind: str  # "idle" | "rates" | "attitude" | "level" | "hold_position"
    omega_B_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    q_sp_wxyz: tuple[float, float, float, float] | None = None
    yaw_rad: float | None = None
    hold_p_W_m: tuple[float, float, float] | None = None
    throttle: float | None = None
    climb_rate_m_s: float | None = None
    hold_z_W_m: float | None = None


IDLE = ControlDemand("idle")


@dataclass
class Counters:
    """Bad input and protocol counters (mutable tallies, reported as JSON)."""

    packets_in: int = 0
    bad_packets: int = 0
    crc_errors: int = 0
    unknown_messages: int = 0
    wrong_target_system: int = 0
    wrong_target_component: int = 0
    setpoints_accepted: int = 0
    setpoints_ignored_mode: int = 0
    rejected_setpoints: int = 0
    nan_setpoints: int = 0
    commands: int = 0
    unknown_commands: int = 0
    denied_commands: int = 0
    bad_params: int = 0
    packets_out: int = 0
    link_dropped_in: int = 0
    link_dropped_out: int = 0
    camera_frames: int = 0
    camera_frames_dropped: int = 0
    camera_frames_skipped_overload: int = 0
    clipped_setpoints: int = 0  # out-of-range values applied clipped (the firmware's way)

    def count_bad_data(self, reason: str) -> None:
        """Classify a pymavlink BAD_DATA ``reason``."""
        r = reason.lower()
        if "crc" in r:
            self.crc_errors += 1
        elif "unknown mavlink message id" in r:
            self.unknown_messages += 1
        else:
            self.bad_packets += 1

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


def finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def addressed_to_us(msg: Msg, sysid: int, compid: int, counters: Counters) -> bool:
    """Target check for messages with target fields; counts what is not ours."""
    ts = getattr(msg, "target_system", None)
    if ts is None:
        return True
    if ts not in (0, sysid):
        counters.wrong_target_system += 1
        return False
    tc = getattr(msg, "target_component", 0)
    if tc not in (0, compid):
        counters.wrong_target_component += 1
        return False
    return True


def ack(msg: Msg, result: int) -> Msg:
    return mavlink.MAVLink_command_ack_message(
        msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())


def statustext(severity: int, text: str) -> Msg:
    return mavlink.MAVLink_statustext_message(severity, text.encode()[:50])


# --- parameters -------------------------------------------------------------------


@dataclass
class Param:
    name: str
    value: float
    type: int = mavlink.MAV_PARAM_TYPE_REAL32
    lo: float = -math.inf
    hi: float = math.inf


class ParamStore:
    """The PARAM protocol for a fixed set of parameters.

    PARAM_SET stores any finite value, out of range too, as PX4 and ArduPilot do (neither
    checks the metadata range on a MAVLink set); reading a parameter for use
    (``store[name]``) clamps it into its range, as the modules using them do. With
    ``strict`` (an emulator option) out-of-range values are refused: the old value is
    echoed and ``bad_params`` counted."""

    def __init__(self, params: Iterable[Param], bytewise: bool, strict: bool = False) -> None:
        self._p: dict[str, Param] = {p.name: p for p in params}
        self._names = list(self._p)
        self.bytewise = bytewise
        self.strict = strict

    def __getitem__(self, name: str) -> float:
        p = self._p[name]
        return min(max(p.value, p.lo), p.hi)

    def raw(self, name: str) -> float:
        """The stored value (as PARAM_VALUE reports it), not clamped."""
        return self._p[name].value

    def __contains__(self, name: str) -> bool:
        return name in self._p

    def set_value(self, name: str, value: float) -> None:
        self._p[name].value = float(value)

    def _is_int(self, p: Param) -> bool:
        return p.type not in (mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_REAL64)

    def _encode(self, p: Param) -> float:
        if self.bytewise and self._is_int(p):
            return struct.unpack("<f", struct.pack("<i", int(p.value)))[0]
        return float(p.value)

    def _decode(self, p: Param, wire: float) -> float:
        if self.bytewise and self._is_int(p):
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        return float(wire)

    def value_msg(self, name: str) -> Msg:
        p = self._p[name]
        return mavlink.MAVLink_param_value_message(
            p.name.encode(), self._encode(p), p.type, len(self._names), self._names.index(name))

    def handle(self, msg: Msg, counters: Counters) -> tuple[list[Msg], str | None]:
        """Answer PARAM_REQUEST_LIST / _READ / PARAM_SET; returns (replies, changed)."""
        t = msg.get_type()
        if t == "PARAM_REQUEST_LIST":
            return [self.value_msg(n) for n in self._names], None
        if t == "PARAM_REQUEST_READ":
            name = _param_id(msg.param_id)
            if msg.param_index >= 0:
                if msg.param_index < len(self._names):
                    return [self.value_msg(self._names[msg.param_index])], None
                counters.bad_params += 1
                return [], None
            if name in self._p:
                return [self.value_msg(name)], None
            counters.bad_params += 1
            return [], None
        if t == "PARAM_SET":
            name = _param_id(msg.param_id)
            p = self._p.get(name)
            if p is None:
                counters.bad_params += 1
                return [], None
            v = self._decode(p, msg.param_value)
            if not math.isfinite(v) or (self.strict and not p.lo <= v <= p.hi):
                counters.bad_params += 1
                return [self.value_msg(name)], None  # echo the unchanged value
            p.value = float(round(v)) if self._is_int(p) else v
            return [self.value_msg(name)], name
        return [], None


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


# --- stream schedule --------------------------------------------------------------


@dataclass
class StreamTable:
    """Message id -> interval, with next-due times in simulated seconds."""

    defaults_hz: dict[int, float]
    interval_s: dict[int, float] = field(default_factory=dict)
    next_s: dict[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for mid, hz in self.defaults_hz.items():
            if hz > 0.0:
                self.interval_s[mid] = 1.0 / hz
                self.next_s[mid] = 0.0

    def set_interval(self, msg_id: int, interval_us: float, t_s: float) -> None:
        """SET_MESSAGE_INTERVAL semantics: -1 disables, 0 restores the default."""
        if interval_us < 0:
            self.interval_s.pop(msg_id, None)
            self.next_s.pop(msg_id, None)
            return
        if interval_us == 0:
            hz = self.defaults_hz.get(msg_id, 0.0)
            if hz <= 0.0:
                self.interval_s.pop(msg_id, None)
                self.next_s.pop(msg_id, None)
                return
            iv = 1.0 / hz
        else:
            iv = interval_us * 1e-6
        self.interval_s[msg_id] = iv
        self.next_s[msg_id] = t_s

    def set_rate_hz(self, msg_id: int, hz: float, t_s: float) -> None:
        if hz <= 0.0:
            self.set_interval(msg_id, -1, t_s)
        else:
            self.set_interval(msg_id, 1e6 / hz, t_s)

    def interval_us(self, msg_id: int) -> int:
        iv = self.interval_s.get(msg_id)
        return -1 if iv is None else round(iv * 1e6)

    def due(self, t_s: float) -> list[int]:
        out = []
        for mid, nxt in self.next_s.items():
            if t_s + 1e-9 >= nxt:
                out.append(mid)
                iv = self.interval_s[mid]
                # keep phase; skip missed slots instead of bursting
                n = max(1, math.floor((t_s - nxt) / iv) + 1)
                self.next_s[mid] = nxt + n * iv
        return out

    def next_due_s(self) -> float:
        return min(self.next_s.values(), default=math.inf)


def setpoint_problem(rates: tuple[float, float, float] | None, thrust: float | None,
                     q: tuple[float, ...] | None, max_rate_rad_s: float) -> str | None:
    """Why the used fields of a SET_ATTITUDE_TARGET are unusable (``None`` when fine):
    ``"nan"`` for non-finite values, ``"range"`` for out-of-range ones."""
    vals = [*(rates or ()), *(() if thrust is None else (thrust,)), *(q or ())]
    if not finite(*vals):
        return "nan"
    if thrust is not None and not 0.0 <= thrust <= 1.0:
        return "range"
    if rates is not None and max(abs(r) for r in rates) > max_rate_rad_s:
        return "range"
    if q is not None and not quat_usable(q):
        return "range"
    return None


def quat_usable(q: Iterable[float]) -> bool:
    qa = np.asarray(list(q), dtype=float)
    n = float(np.sqrt(qa @ qa))
    return bool(np.all(np.isfinite(qa)) and abs(n - 1.0) < 0.1)
