"""PX4 ``.ulg`` logs (edge: reads files with ``pyulog``).

:func:`read_ulog` returns the requested topics as :class:`SeriesColumns` (``t_s`` = the
record's ``timestamp`` in seconds since boot; array fields ``q[0]`` ... ``q[3]`` become 2-D
columns, ``_padding*`` fields are dropped, instance ``k > 0`` of a topic is named
``topic[k]``) and, in ``FlightLog.meta``, a :class:`UlogMeta`: what the rest of the file says
(header and last timestamps, logged text messages, dropouts, parameters and their
defaults and changes, the info messages, pyulog's corruption flag, appended data).

The whole file is parsed (no topic filter), because pyulog's ``last_timestamp`` -- the
clock every pyulog-based tool (``ulog_info``, PX4 Flight Review) measures a log with --
only counts the topics it loaded. Timestamps in the meta stay integer microseconds, as in
the file, so differences with the header timestamp are exact.

A damaged file is read as far as pyulog recovers it: ``file_corrupt`` is pyulog's flag,
``end_cut`` says where the parse stopped inside a message (the parser's last read came up
short: a cut file, or a damaged header claiming more bytes than are left).
pyulog's console output (corruption and missing-subscription warnings) is captured into
``reader_warnings`` instead of being printed. Only a file that is not a ULog at all, or
one pyulog cannot start to read, raises :class:`FlightLogError` (one line: the file and
the problem).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType, SimpleNamespace
from typing import TYPE_CHECKING, Any, BinaryIO

import numpy as np

from companion.logs.columns import SeriesColumns
from companion.logs.timecheck import BAD_TIME_JUMP_S, time_outliers

if TYPE_CHECKING:
    from companion.logs.other_formats import FlightLog

ULOG_DEFAULT_TOPICS = (
    "vehicle_attitude", "vehicle_angular_velocity", "vehicle_rates_setpoint", "vehicle_status",
)
GPS_TOPICS = ("vehicle_gps_position", "sensor_gps")  # time_utc_usec, first one present wins
ULOG_MAGIC = b"ULog\x01\x12\x35"
_HEADER_BYTES = 16
_MAGIC_MIN_MATCH = 5  # of the 7 magic bytes: fewer is another file, more a damaged ULog
_MAX_WARNINGS = 5
_ARRAY_KEY = re.compile(r"^(.*)\[(\d+)\]$")

ParamValue = int | float


@dataclass(frozen=True)
class UlogText:
    """A LOGGING (``tag`` None) or LOGGING_TAGGED message as written: ``level`` is the raw
    log-level byte (PX4 writes ASCII ``'0'`` EMERGENCY ... ``'7'`` DEBUG)."""

    t_us: int
    level: int
    text: str
    tag: int | None = None


@dataclass(frozen=True)
class UlogDropout:
    """A DROPOUT message: ``t_us`` is pyulog's last data timestamp before it."""

    t_us: int
    duration_ms: int


@dataclass(frozen=True)
class UlogParamChange:
    t_us: int  # pyulog's last data timestamp when the PARAMETER message came
    name: str
    value: ParamValue


@dataclass(frozen=True)
class UlogMeta:
    """Everything of a ULog but the topic columns (times in integer microseconds of the
    autopilot's boot clock, as in the file)."""

    start_us: int  # the file header's timestamp (pyulog start_timestamp)
    last_us: int  # the largest data timestamp pyulog accepted (pyulog last_timestamp)
    texts: tuple[UlogText, ...]  # plain and tagged, in time order
    dropouts: tuple[UlogDropout, ...]
    file_corrupt: bool
    end_cut: tuple[int, int] | None  # (offset, claimed bytes) of a message the file ends in
    appended: bool  # DATA_APPENDED flag: data written after logging stopped
    has_defaults: bool  # DEFAULT_PARAMETERS compat flag: the log carries default values
    params: Mapping[str, ParamValue]  # initial values
    defaults_system: Mapping[str, ParamValue]  # only where they differ from the value
    defaults_airframe: Mapping[str, ParamValue]  # likewise ("current setup" defaults)
    param_changes: tuple[UlogParamChange, ...]
    info: Mapping[str, object]  # INFO messages (sys_name, ver_sw, ver_sw_release, ...)
    topic_counts: Mapping[str, int]  # records per topic instance, every topic of the file
    gps_utc_us: tuple[int, int] | None  # (timestamp, time_utc_usec) of the first GPS fix
    file_bytes: int
    reader_warnings: tuple[str, ...]  # pyulog's console messages, deduplicated
    notes: tuple[str, ...] = ()  # what this reader did about damage

    @property
    def start_s(self) -> float:
        return self.start_us * 1e-6

    @property
    def last_s(self) -> float:
        return self.last_us * 1e-6


class _TrackedReader:
    """The file as pyulog reads it, remembering the last read: a file that ends cleanly
    ends on a 3-byte message-header read that gets nothing; otherwise the last read came up
    short inside a message (a cut file, or a damaged header claiming more than is left)."""

    def __init__(self, f: BinaryIO) -> None:
        self._f = f
        self.last_read = (0, 0)  # (asked, got)
        self.short_at = 0  # file offset where the last short read started
        self.seek = f.seek
        self.tell = f.tell

    def read(self, n: int = -1) -> bytes:
        b = self._f.read(n)
        self.last_read = (n, len(b))
        if len(b) < n:
            self.short_at = self._f.tell() - len(b)
        return b

    def close(self) -> None:
        self._f.close()

    def end_cut(self) -> tuple[int, int] | None:
        """(offset, claimed size) of the message the parse stopped in; None: clean end."""
        asked, got = self.last_read
        if (asked, got) == (3, 0):
            return None
        if asked == 3:  # cut inside the 3-byte message header
            return self.short_at, 3
        return self.short_at - 3, asked + 3


def _lenient_ulog() -> type:
    """pyulog's ``ULog`` for a file whose flag bits are damaged: a FLAG_BITS message that
    is not the file's first (a damaged byte that pyulog's byte-by-byte resynchronisation
    took for one; the format allows it only first) changes nothing, and unknown
    incompatible bits of the first are cleared. Uses pyulog's ``_MessageFlagBits`` hook
    (pyulog 1.x); appended data is still read where the first message announces it."""
    from pyulog import ULog

    class _LenientULog(ULog):  # type: ignore[misc]
        def _MessageFlagBits(self, data: bytes, header: Any) -> Any:
            if self._file_handle.tell() != _HEADER_BYTES + 3 + header.msg_size:
                return SimpleNamespace(compat_flags=self._compat_flags,
                                       incompat_flags=self._incompat_flags,
                                       appended_offsets=self._appended_offsets)
            m = ULog._MessageFlagBits(data, header)
            m.incompat_flags = [m.incompat_flags[0] & 1] + [0] * 7
            return m

    return _LenientULog


def _ulog_fields(data: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """pyulog's flat fields with arrays (``q[0]`` ... ``q[3]``) as 2-D columns; an array
    whose indices do not run 0..n-1 (a damaged format definition) stays as its
    ``name[k]`` columns."""
    fields: dict[str, np.ndarray] = {}
    arrays: dict[str, dict[int, np.ndarray]] = {}
    for key, val in data.items():
        m = _ARRAY_KEY.match(key)
        base = m.group(1) if m else key
        if base.startswith("_padding"):
            continue
        if m:
            arrays.setdefault(base, {})[int(m.group(2))] = val
            fields.setdefault(base, val)  # keeps the field order of the log
        else:
            fields[key] = val
    for base, parts in arrays.items():
        if sorted(parts) != list(range(len(parts))):
            del fields[base]
            fields.update({f"{base}[{k}]": v for k, v in sorted(parts.items())})
            continue
        fields[base] = np.stack([parts[k] for k in range(len(parts))], axis=1)
    return fields


def _joined(a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray], what: str
            ) -> dict[str, np.ndarray]:
    from companion.logs.other_formats import FlightLogError

    if list(a) != list(b):
        raise FlightLogError(f"{what}: subscribed twice with different fields")
    return {k: np.concatenate([a[k], b[k]]) for k in a}


def _one_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__


def _gps_utc(data_list: list[Any]) -> tuple[int, int] | None:
    for name in GPS_TOPICS:
        for d in data_list:
            if d.name != name or d.multi_id != 0 or "time_utc_usec" not in d.data:
                continue
            utc = np.asarray(d.data["time_utc_usec"], dtype=np.uint64)
            ts = np.asarray(d.data["timestamp"], dtype=np.uint64)
            ok = np.flatnonzero((utc != 0) & (ts != 0))
            if len(ok):
                return int(ts[ok[0]]), int(utc[ok[0]])
    return None


def _is_number(v: object) -> bool:
    return isinstance(v, int | float | np.number) and not isinstance(v, bool)


def _numeric(params: Mapping[str, object]) -> dict[str, Any]:
    """The parameters whose value is a number: a damaged PARAMETER message gives pyulog
    raw bytes, which are left out."""
    return {str(k): v for k, v in params.items() if _is_number(v)}


def _meta(u: Any, reader: _TrackedReader, file_bytes: int, console: str,
          counts: Mapping[str, int], gps: tuple[int, int] | None) -> UlogMeta:
    texts = [UlogText(int(m.timestamp), int(m.log_level), str(m.message))
             for m in u.logged_messages]
    for tag, msgs in u.logged_messages_tagged.items():
        texts += [UlogText(int(m.timestamp), int(m.log_level), str(m.message), int(tag))
                  for m in msgs]
    texts.sort(key=lambda t: t.t_us)  # stable: file order among equal times
    warnings = tuple(dict.fromkeys(ln.strip() for ln in console.splitlines() if ln.strip()))
    return UlogMeta(
        start_us=int(u.start_timestamp), last_us=int(u.last_timestamp),
        texts=tuple(texts),
        dropouts=tuple(UlogDropout(int(d.timestamp), int(d.duration))
                       for d in u.dropouts),
        file_corrupt=bool(u.file_corruption),
        end_cut=reader.end_cut(),
        appended=bool(u.has_data_appended),
        has_defaults=bool(u.has_default_parameters),
        params=MappingProxyType(_numeric(u.initial_parameters)),
        defaults_system=MappingProxyType(_numeric(u.get_default_parameters(0))),
        defaults_airframe=MappingProxyType(_numeric(u.get_default_parameters(1))),
        param_changes=tuple(UlogParamChange(int(t), str(n), v)
                            for t, n, v in u.changed_parameters if _is_number(v)),
        info=MappingProxyType(dict(u.msg_info_dict)),
        topic_counts=MappingProxyType(dict(counts)),
        gps_utc_us=gps, file_bytes=file_bytes,
        reader_warnings=warnings[:_MAX_WARNINGS],
    )


def _plausible_last_us(data_list: list[Any], start_us: int) -> int | None:
    """The largest timestamp that is no outlier in its own topic's sequence
    (:func:`companion.logs.timecheck.time_outliers`) and not before the header's. Only
    topics ending more than a jump after the median topic's end are checked."""
    series = [np.asarray(d.data["timestamp"], dtype=np.uint64) for d in data_list
              if "timestamp" in d.data and len(d.data["timestamp"])]
    if not series:
        return None
    ends = [int(ts.max()) for ts in series]  # uint64: a damaged one may exceed int64
    consensus = float(np.median(np.array(ends, dtype=np.float64)))
    best: int | None = None
    for ts, end in zip(series, ends, strict=True):
        if end - consensus > BAD_TIME_JUMP_S * 1e6:
            t_s = (ts.astype(np.float64) - float(start_us)) * 1e-6
            ok = ~time_outliers(t_s) & (t_s >= 0)
            if not ok.any():
                continue
            end = int(ts[ok].max())
        best = end if best is None else max(best, end)
    return best


def read_ulog(path: str | os.PathLike[str],
              topics: Iterable[str] = ULOG_DEFAULT_TOPICS) -> FlightLog:
    """PX4 ``.ulg`` log: the requested topics (all instances) and the file's
    :class:`UlogMeta` in ``meta``."""
    from companion.logs.other_formats import FlightLog, FlightLogError

    try:
        from pyulog import ULog
        from pyulog.core import ULogException
    except ImportError as exc:  # the daemon's slim install (tests/test_slim_install.py)
        raise FlightLogError("reading .ulg files needs pyulog: pip install "
                             "'ibvs-companion[analysis]'") from exc

    path_s = os.fspath(path)
    try:
        with open(path_s, "rb") as f:
            head = f.read(_HEADER_BYTES)
        file_bytes = os.path.getsize(path_s)
    except OSError as exc:
        raise FlightLogError(f"{path_s}: {exc.strerror or _one_line(exc)}") from exc
    notes: list[str] = []
    magic_ok = sum(a == b for a, b in zip(head[:7], ULOG_MAGIC, strict=False))
    if magic_ok < _MAGIC_MIN_MATCH:
        raise FlightLogError(f"{path_s}: not a ULog file (starts {head[:7]!r})")
    if len(head) < _HEADER_BYTES:
        raise FlightLogError(f"{path_s}: ULog cut inside its {_HEADER_BYTES}-byte header "
                             f"({len(head)} bytes)")
    if magic_ok < len(ULOG_MAGIC):
        notes.append(f"file magic damaged ({head[:7]!r}): read as ULog")
    wanted = list(dict.fromkeys([topics] if isinstance(topics, str) else topics))
    console = io.StringIO()

    def open_log() -> _TrackedReader:
        if magic_ok == len(ULOG_MAGIC):
            return _TrackedReader(open(path_s, "rb"))
        with open(path_s, "rb") as fh:
            return _TrackedReader(io.BytesIO(ULOG_MAGIC + fh.read()[len(ULOG_MAGIC):]))

    reader = open_log()
    try:
        with contextlib.redirect_stdout(console):
            ulog = ULog(reader)
    except ULogException as exc:
        reader.close()
        # what pyulog refuses outright is a flag-bits message it does not know: on a
        # damaged file read again, leniently (see _lenient_ulog)
        reader = open_log()
        try:
            with contextlib.redirect_stdout(console):
                ulog = _lenient_ulog()(reader)
        except Exception as exc2:
            raise FlightLogError(f"{path_s}: {_one_line(exc)}; read again ignoring unknown "
                                 f"flag bits: {_one_line(exc2)}") from exc2
        notes.append(f"{_one_line(exc)}: read ignoring the unknown flag bits (a damaged "
                     "header, or a ULog version newer than pyulog's)")
    except Exception as exc:  # pyulog raises more than ULogException on damaged files
        raise FlightLogError(f"{path_s}: pyulog failed: {type(exc).__name__}: "
                             f"{_one_line(exc)}") from exc
    finally:
        reader.close()
    cols: dict[str, SeriesColumns] = {}
    counts: dict[str, int] = {}
    want = set(wanted)
    for d in sorted(ulog.data_list, key=lambda d: (d.name, d.multi_id)):  # stable
        key = d.name if d.multi_id == 0 else f"{d.name}[{d.multi_id}]"
        if "timestamp" not in d.data:  # a damaged format definition
            notes.append(f"topic {key} has no timestamp field (damaged format): left out")
            continue
        counts[key] = counts.get(key, 0) + len(d.data["timestamp"])
        if d.name in want:
            fields = _ulog_fields(d.data)
            if key in cols:  # subscribed again in appended data: one series, in file order
                fields = _joined(cols[key].fields, fields, f"{path_s}: ULog topic {key}")
            t_s = fields["timestamp"].astype(np.float64) * 1e-6
            cols[key] = SeriesColumns(name=key, t_s=t_s, fields=MappingProxyType(fields))
    present = {d.name for d in ulog.data_list}
    meta = _meta(ulog, reader, file_bytes, console.getvalue(), counts,
                 _gps_utc(ulog.data_list))
    last = _plausible_last_us(ulog.data_list, meta.start_us)  # pyulog takes any timestamp
    if last is not None and last < meta.last_us:
        notes.append(f"pyulog's last timestamp {(meta.last_us - meta.start_us) / 1e6:.6g} s "
                     "is a damaged one: the log ends at its last plausible timestamp, "
                     f"{(last - meta.start_us) / 1e6:.3f} s")
        meta = dataclasses.replace(meta, last_us=last)
    if notes:
        meta = dataclasses.replace(meta, notes=tuple(notes))
    return FlightLog(path_s, "ulog", MappingProxyType(cols),
                     tuple(t for t in wanted if t not in present), meta)
