"""Flight summary of a PX4 ULog (pure: the reader's columns and :class:`UlogMeta` in).

The clock is pyulog's, so figures match ``ulog_info`` and PX4 Flight Review on the same
file: duration ``(last_timestamp - start_timestamp) / 1e6`` and every ``t_s`` measured
from the header's ``start_timestamp`` (integer microseconds subtracted first, so exact).
Modes are the value changes of ``vehicle_status.nav_state`` (records with timestamp 0
ignored, as pyulog's ``list_value_changes`` does), named per the firmware version's
``NAVIGATION_STATE_*`` enum (:func:`nav_state_name`); PX4's commander publishes its first
``vehicle_status`` before the logger writes the header, so a span starting before the
log is clamped to 0. Arming from ``vehicle_status.arming_state`` (:func:`is_armed`).

Logged text messages (LOGGING "logged", LOGGING_TAGGED "tagged") become ``statustexts``
with ``severity`` = the ULog log level (``'0'`` EMERGENCY ... ``'7'`` DEBUG, the
MAV_SEVERITY numbers). Parameters: initial values with the airframe ("current setup")
default where the log carries defaults (Flight Review's "default" column), changes with
their times. ``start_utc`` from the first GPS fix's ``time_utc_usec`` carried back to the
header timestamp. ``damage``: dropouts, pyulog's corruption flag, a cut last message
(``truncated``), or the bytes left unread after a header claiming more than pyulog's
10000-byte plausibility limit (``garbage_bytes``: pyulog stops there).
"""

from __future__ import annotations

from collections.abc import Mapping
from datetime import UTC, datetime

import numpy as np
from numpy.typing import NDArray

from companion.link.autopilot import sw_version, sw_version_text
from companion.logs.analyze import (
    ArmSpan,
    Damage,
    FlightSummary,
    ModeSpan,
    Param,
    ParamChange,
    StatusText,
    Vehicle,
    enum_name,
    message_rates,
    runs,
)
from companion.logs.columns import SeriesColumns
from companion.logs.other_formats import FlightLog
from companion.logs.ulog import UlogMeta

ULOG_TOPICS = ("vehicle_attitude", "vehicle_angular_velocity", "vehicle_rates_setpoint",
               "vehicle_status", "vehicle_attitude_setpoint", "vehicle_local_position",
               "actuator_motors", "sensor_combined")
Version = tuple[int, int]  # (major, minor) of ver_sw_release

# vehicle_status.nav_state, PX4 msg/vehicle_status.msg (VehicleStatus.msg from 1.14):
# values whose meaning never changed from 1.6 to 1.15
_NAV_STABLE = {0: "MANUAL", 1: "ALTCTL", 2: "POSCTL", 3: "AUTO_MISSION", 4: "AUTO_LOITER",
               5: "AUTO_RTL", 10: "ACRO", 12: "DESCEND", 13: "TERMINATION", 14: "OFFBOARD",
               15: "STABILIZED", 17: "AUTO_TAKEOFF", 18: "AUTO_LAND",
               19: "AUTO_FOLLOW_TARGET"}
# (value, name, first version, last version or None): 6/7 dropped in 1.11, 9 in 1.13, 8 in
# 1.14, 16 in 1.12; 6 reused in 1.15, 8 in 1.16 (Flight Review's table)
_NAV_VERSIONED: tuple[tuple[int, str, Version, Version | None], ...] = (
    (6, "AUTO_RCRECOVER", (0, 0), (1, 10)),
    (7, "AUTO_RTGS", (0, 0), (1, 10)),
    (8, "AUTO_LANDENGFAIL", (0, 0), (1, 13)),
    (9, "AUTO_LANDGPSFAIL", (0, 0), (1, 12)),
    (16, "RATTITUDE", (0, 0), (1, 11)),
    (20, "AUTO_PRECLAND", (1, 7), None),
    (21, "ORBIT", (1, 9), None),
    (22, "AUTO_VTOL_TAKEOFF", (1, 13), None),
    (6, "POSITION_SLOW", (1, 15), None),
    (8, "ALTITUDE_CRUISE", (1, 16), None),
    *((22 + k, f"EXTERNAL{k}", (1, 15), None) for k in range(1, 9)),
)
# assumed when the log has no ver_sw_release (PX4 writes it since about 1.6)
OLDEST_VERSION: Version = (1, 6)
ARMING_STATE_ARMED = 2  # every version
ARMING_STATE_ARMED_ERROR = 3  # armed too, up to 1.7 (1.8 on: 3 = STANDBY_ERROR)
PX4_VEHICLE_TYPES = {0: "UNKNOWN", 1: "ROTARY_WING", 2: "FIXED_WING", 3: "ROVER", 4: "AIRSHIP"}
MAX_PLAUSIBLE_MSG_BYTES = 10_000  # pyulog's own limit: a longer message is corruption
_PLAUSIBLE_UTC_US = 946_684_800_000_000  # 2000-01-01: earlier GPS times are not a fix


def nav_table(version: Version | None) -> dict[int, str]:
    """``nav_state`` value -> name (``NAVIGATION_STATE_`` dropped) for a PX4 version."""
    v = version or OLDEST_VERSION
    table = dict(_NAV_STABLE)
    for value, name, first, last in _NAV_VERSIONED:
        if first <= v and (last is None or v <= last):
            table[value] = name
    return table


def nav_state_name(value: int, version: Version | None) -> str:
    return nav_table(version).get(int(value), f"NAV_STATE({int(value)})")


def is_armed(arming_state: NDArray[np.integer], version: Version | None) -> NDArray[np.bool_]:
    s = np.asarray(arming_state).astype(np.int64)
    armed = s == ARMING_STATE_ARMED
    if (version or OLDEST_VERSION) < (1, 8):
        armed |= s == ARMING_STATE_ARMED_ERROR
    return armed


def px4_version(info: Mapping[str, object]) -> tuple[int, int, int, int] | None:
    """(major, minor, patch, type) of ``ver_sw_release``; None if absent or 0.0."""
    v = info.get("ver_sw_release")
    if not isinstance(v, int | np.integer):
        return None
    out = sw_version(int(v))
    return None if out[:2] == (0, 0) else out


def firmware_string(info: Mapping[str, object]) -> str:
    """E.g. ``"PX4 v1.15.2 dev, git 4817c061, PX4_SITL"`` (type: dev < 64 <= alpha < 128
    <= beta < 192 <= rc < 255 = release, as pyulog's ``get_version_info``)."""
    parts = [str(info.get("sys_name") or "PX4")]
    ver = px4_version(info)
    if ver is not None:
        parts[0] += f" {sw_version_text(ver)}"
    sw, hw = info.get("ver_sw"), info.get("ver_hw")
    if sw:
        parts.append(f"git {str(sw)[:8]}")
    if hw:
        parts.append(str(hw))
    return ", ".join(parts)


def severity(level: int) -> int:
    """ULog log level -> MAV_SEVERITY: ASCII ``'0'..'7'`` as PX4 writes it, or 0..7."""
    if ord("0") <= level <= ord("7"):
        return level - ord("0")
    return level if 0 <= level <= 7 else 6


def _rel_s(t_us: NDArray[np.uint64] | int, start_us: int) -> NDArray[np.float64] | float:
    """Seconds since the header, integer microseconds subtracted first (exact); a damaged
    timestamp beyond int64 in float."""
    if isinstance(t_us, int | np.integer):
        return (int(t_us) - int(start_us)) / 1e6
    a = np.asarray(t_us)
    if a.dtype == np.uint64 and len(a) and int(a.max()) >= 2**63:
        return (a.astype(np.float64) - float(start_us)) / 1e6
    return (a.astype(np.int64) - np.int64(start_us)) / 1e6


def _vehicle(meta: UlogMeta, vs: SeriesColumns | None) -> Vehicle:
    p = meta.params
    if "MAV_TYPE" in p:
        mav_type = int(p["MAV_TYPE"])
        vtype = enum_name("MAV_TYPE", mav_type, "MAV_TYPE_")
    elif vs is not None and len(vs) and "system_type" in vs.fields:  # up to ~1.9
        mav_type = int(vs.fields["system_type"][-1])
        vtype = enum_name("MAV_TYPE", mav_type, "MAV_TYPE_")
    elif vs is not None and len(vs) and "vehicle_type" in vs.fields:
        mav_type, vtype = -1, PX4_VEHICLE_TYPES.get(int(vs.fields["vehicle_type"][-1]),
                                                    "UNKNOWN")
    else:
        mav_type, vtype = -1, "UNKNOWN"
    return Vehicle(int(p.get("MAV_SYS_ID", 0)), int(p.get("MAV_COMP_ID", 0)), "PX4", vtype, 12,
                   mav_type)


def _timelines(vs: SeriesColumns, meta: UlogMeta, version: Version | None, dur: float
               ) -> tuple[tuple[ModeSpan, ...], tuple[ArmSpan, ...]]:
    ts = np.asarray(vs.fields["timestamp"])
    keep = ts != 0
    t = np.maximum(np.asarray(_rel_s(ts[keep], meta.start_us)), 0.0)
    table = nav_table(version)
    modes: tuple[ModeSpan, ...] = ()
    arms: tuple[ArmSpan, ...] = ()
    if "nav_state" in vs.fields:  # a damaged format definition can lack either field
        navs = [table.get(v, f"NAV_STATE({v})")
                for v in np.asarray(vs.fields["nav_state"])[keep].astype(int).tolist()]
        modes = tuple(ModeSpan(str(a), b, c) for a, b, c in runs(navs, t, dur))
    if "arming_state" in vs.fields:
        armed = is_armed(np.asarray(vs.fields["arming_state"])[keep], version).tolist()
        arms = tuple(ArmSpan(bool(a), b, c) for a, b, c in runs(list(armed), t, dur))
    return modes, arms


def _start_utc(meta: UlogMeta) -> str | None:
    if meta.gps_utc_us is None:
        return None
    ts, utc = meta.gps_utc_us
    if utc < _PLAUSIBLE_UTC_US:
        return None
    start = utc - (ts - meta.start_us)
    dt = datetime.fromtimestamp(start // 1_000_000, tz=UTC).replace(
        microsecond=start % 1_000_000)
    return dt.isoformat().replace("+00:00", "Z")


def _params(meta: UlogMeta) -> tuple[Param, ...]:
    out = []
    for name in sorted(meta.params):
        value = meta.params[name]
        default = meta.defaults_airframe.get(name, value) if meta.has_defaults else None
        if not isinstance(value, int | float | np.number) or not (
                default is None or isinstance(default, int | float | np.number)):
            continue  # a damaged parameter record (pyulog gives its raw bytes)
        out.append(Param(name, float(value), None if default is None else float(default)))
    return tuple(out)


def _end_damage(meta: UlogMeta) -> tuple[int, int]:
    """(truncated, unread bytes): a cut last message, or the bytes pyulog left unread
    after a damaged header claiming an implausible size."""
    if meta.end_cut is None:
        return 0, 0
    at, claimed = meta.end_cut
    if claimed <= MAX_PLAUSIBLE_MSG_BYTES:
        return 1, 0
    return 0, meta.file_bytes - at


def _notes(meta: UlogMeta, dur_raw: float, has_status: bool) -> tuple[str, ...]:
    notes = []
    if meta.appended:
        notes.append("data appended after logging stopped (ULog DATA_APPENDED flag); read "
                     "with the rest")
    if meta.file_corrupt:
        notes.append("corrupt data in the file: read as far as pyulog recovered it")
    if meta.end_cut is not None:
        at, claimed = meta.end_cut
        left = meta.file_bytes - at
        notes.append(f"the file ends inside a message (cut short): the last {left} bytes"
                     if claimed <= MAX_PLAUSIBLE_MSG_BYTES else
                     f"a damaged message header at byte {at} claims {claimed} bytes: pyulog "
                     f"stopped there, the last {left} bytes are not read")
    if meta.dropouts:
        total = sum(d.duration_ms for d in meta.dropouts) / 1000
        notes.append(f"{len(meta.dropouts)} logger dropouts, {total:.3f} s of data lost")
    if dur_raw < 0:
        notes.append(f"last timestamp {-dur_raw:.3f} s before the header's: duration 0")
    offset = meta.info.get("time_ref_utc")
    if isinstance(offset, int | np.integer) and int(offset) != 0:
        notes.append(f"time_ref_utc {int(offset)} s: the logger's time-zone offset "
                     "(SDLOG_UTC_OFFSET), not a time")
    if not has_status:
        notes.append("no vehicle_status topic: no mode or arming timeline")
    notes += list(meta.notes)
    notes += [f"pyulog: {w}" for w in meta.reader_warnings]
    return tuple(notes)


def summarize_ulog(log: FlightLog) -> FlightSummary:
    meta = log.meta
    if not isinstance(meta, UlogMeta):  # every ULog FlightLog comes from read_ulog
        raise TypeError(f"{log.path}: summarize_ulog needs read_ulog's FlightLog (UlogMeta)")
    dur_raw = (meta.last_us - meta.start_us) / 1e6
    dur = max(dur_raw, 0.0)
    cols = log.columns
    ver = px4_version(meta.info)
    version = None if ver is None else ver[:2]
    vs = cols.get("vehicle_status")
    vehicle = _vehicle(meta, vs)
    modes: tuple[ModeSpan, ...] = ()
    arms: tuple[ArmSpan, ...] = ()
    has_status = vs is not None and len(vs) > 0 and "nav_state" in vs.fields
    if has_status:
        modes, arms = _timelines(vs, meta, version, dur)
    texts = tuple(StatusText(float(_rel_s(t.t_us, meta.start_us)), vehicle.sysid,
                             vehicle.compid, severity(t.level), t.text.rstrip(),
                             "logged" if t.tag is None else "tagged") for t in meta.texts)
    cut, unread = _end_damage(meta)
    damage = Damage(crc_errors=0, garbage_bytes=unread, truncated=cut,
                    bad_timestamps=0, unknown_msgid=0, resyncs=0,
                    dropouts=len(meta.dropouts),
                    dropout_s=sum(d.duration_ms for d in meta.dropouts) / 1000,
                    file_corrupt=meta.file_corrupt, file_bytes=meta.file_bytes)
    return FlightSummary(
        path=log.path, format="ulog", t0_unix_s=None, duration_s=dur,
        n_messages=sum(meta.topic_counts.values()), vehicle=vehicle, modes=modes,
        arming=arms, rates=message_rates(cols, dur, meta.topic_counts), links=(),
        damage=damage, setpoints=None, statustexts=texts, ibvs=None,
        firmware=firmware_string(meta.info) if meta.info else None,
        start_utc=_start_utc(meta), params=_params(meta),
        param_changes=tuple(ParamChange(float(_rel_s(c.t_us, meta.start_us)), c.name,
                                        float(c.value)) for c in meta.param_changes),
        notes=_notes(meta, dur_raw, has_status))
