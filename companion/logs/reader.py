"""Fast MAVLink telemetry-log (``.tlog``) reader: columns per message type, and raw packets.

Edge module (reads files). What it drives is pure:

* :mod:`~companion.logs.mavframe` -- streamed framing and its rules (damage handling);
  :mod:`~companion.logs.mavcand` vectorised candidate analysis, :mod:`~companion.logs.mavwalk`
  the record walk, :mod:`~companion.logs.mavcrc` CRC-16/MCRF4XX;
* :mod:`~companion.logs.mavschema` -- layouts from pymavlink's dialect;
  :mod:`~companion.logs.mavdecode` -- batched decoding into columns.

Files are read in chunks of ``chunk_bytes``, so memory is bounded by the chunk size plus
the decoded columns of the requested types, whatever the size of the log.

Layouts come from pymavlink's generated dialect (``pymavlink.dialects.v20.<dialect>``)
and the decoded values equal pymavlink's ``mavutil.mavlink_connection(path).recv_match()``
ones field by field (floats bit-exact, ``char`` arrays as ``str``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal

from companion.logs.columns import MessageColumns, SeriesColumns
from companion.logs.mavdecode import Accumulator
from companion.logs.mavframe import (
    FramedChunk,
    PacketStatus,
    TimestampPolicy,
    TlogFramer,
)
from companion.logs.mavschema import Dialect, load_dialect

__all__ = ["MessageColumns", "PacketStatus", "RawPacket", "SeriesColumns", "TimestampPolicy",
           "TlogData", "TlogFormatError", "TlogStats", "iter_tlog_packets", "read_tlog"]

ProgressFn = Callable[[int, int], None]  # (bytes_read, bytes_total)


class TlogFormatError(ValueError):
    """The file holds bytes but not a single MAVLink tlog record."""


@dataclass(frozen=True)
class TlogStats:
    """What was in the file, what was accepted and what damage was skipped."""

    n_bytes: int
    n_records: int  # framed records of every status
    n_packets_ok: int  # CRC verified, timestamp plausible
    n_unverified: int  # known type, CRC not checked (type not requested), timestamp plausible
    n_crc_errors: int
    n_bad_timestamps: int
    n_unknown_msgid: int
    n_garbage_bytes: int
    n_truncated: int  # incomplete record at the end of the file (0 or 1)
    n_truncated_bytes: int
    n_resyncs: int
    n_v1: int  # among accepted packets
    n_v2: int
    n_signed: int
    t_first_s: float | None
    t_last_s: float | None
    counts_by_type: Mapping[str, int]  # accepted packets per type (all types, not just requested)
    crc_errors_by_msgid: Mapping[int, int]
    unknown_by_msgid: Mapping[int, int]

    @property
    def duration_s(self) -> float:
        if self.t_first_s is None or self.t_last_s is None:
            return 0.0
        return self.t_last_s - self.t_first_s


@dataclass(frozen=True)
class TlogData:
    """Result of :func:`read_tlog`."""

    path: str
    dialect: str
    stats: TlogStats
    columns: Mapping[str, MessageColumns]

    def __getitem__(self, name: str) -> MessageColumns:
        try:
            return self.columns[name]
        except KeyError:
            raise KeyError(f"{name!r} not read from {self.path} (have {sorted(self.columns)})") \
                from None


@dataclass(frozen=True, slots=True)
class RawPacket:
    """One framed record, for link-quality analysis. ``packet`` is the wire packet."""

    offset: int  # file offset of the record (its timestamp)
    timestamp_us: int
    status: PacketStatus
    version: int  # 1 or 2
    msgid: int
    name: str | None  # message name in the dialect, None if unknown
    sysid: int
    compid: int
    seq: int
    incompat_flags: int
    compat_flags: int
    payload: bytes  # as on the wire (MAVLink 2 may be truncated)
    crc: int  # as stored in the packet
    signature: bytes | None  # 13-byte MAVLink 2 signature block
    packet: bytes

    @property
    def t_s(self) -> float:
        return self.timestamp_us * 1e-6


def _chunks(path: str, chunk_bytes: int, progress: ProgressFn | None) -> Iterator[bytes]:
    if chunk_bytes < 1:
        raise ValueError(f"chunk_bytes must be >= 1, got {chunk_bytes}")
    total = os.path.getsize(path)
    done = 0
    with open(path, "rb") as f:
        while True:
            data = f.read(chunk_bytes)
            if not data:
                break
            done += len(data)
            yield data
            if progress is not None:
                progress(done, total)


def _resolve_types(dialect: Dialect, types: Iterable[str] | None) -> list[int] | None:
    if types is None:
        return None
    if isinstance(types, str):
        types = [types]
    names = list(dict.fromkeys(types))
    unknown = [t for t in names if t not in dialect.by_name]
    if unknown:
        raise ValueError(f"unknown MAVLink message type(s) {unknown} in dialect {dialect.name!r}")
    return [dialect.by_name[t].msgid for t in names]


def read_tlog(
    path: str | os.PathLike[str],
    types: Iterable[str] | None = None,
    *,
    chunk_bytes: int = 8 << 20,
    progress: ProgressFn | None = None,
    dialect: str = "ardupilotmega",
    verify_crc: Literal["all", "requested"] = "all",
    timestamps: TimestampPolicy | None = None,
) -> TlogData:
    """Read a tlog into columns per message type.

    ``types``: message names to decode (``None``: every known type in the file).
    ``verify_crc="requested"`` checks CRCs only of the requested types (faster); other
    packets are framed by their length byte and counted as ``n_unverified``.
    Damage (CRC errors, garbage, bad timestamps, a truncated end) is skipped and counted
    in :class:`TlogStats`; it is never fatal. Raises :class:`TlogFormatError` if the file
    is not empty but holds no tlog record at all.
    """
    path_s = os.fspath(path)
    if verify_crc not in ("all", "requested"):
        raise ValueError(f"verify_crc must be 'all' or 'requested', got {verify_crc!r}")
    dia = load_dialect(dialect)
    wanted = _resolve_types(dia, types)
    crc_ids = None if (wanted is None or verify_crc == "all") else set(wanted)
    framer = TlogFramer(dia, timestamps, crc_ids)
    acc = Accumulator(dia, wanted)
    n_bytes = 0
    for data in _chunks(path_s, chunk_bytes, progress):
        n_bytes += len(data)
        fc = framer.feed(data)
        if fc is not None:
            acc.add(fc)
    fc = framer.finish()
    if fc is not None:
        acc.add(fc)
    cnt = framer.counters
    if n_bytes and cnt.n_records == 0:
        raise TlogFormatError(f"{path_s}: no MAVLink tlog record in {n_bytes} bytes "
                              "(expected 8-byte big-endian µs timestamps + MAVLink packets)")
    names = {mid: dia.by_id[mid].name for mid in acc.counts}
    stats = TlogStats(
        n_bytes=n_bytes, n_records=cnt.n_records, n_packets_ok=cnt.n_ok,
        n_unverified=cnt.n_unverified, n_crc_errors=cnt.n_crc_errors,
        n_bad_timestamps=cnt.n_bad_timestamps, n_unknown_msgid=cnt.n_unknown_msgid,
        n_garbage_bytes=cnt.n_garbage_bytes, n_truncated=cnt.n_truncated,
        n_truncated_bytes=cnt.n_truncated_bytes, n_resyncs=cnt.n_resyncs,
        n_v1=acc.n_v1, n_v2=acc.n_v2, n_signed=acc.n_signed,
        t_first_s=None if acc.t_first is None else acc.t_first * 1e-6,
        t_last_s=None if acc.t_last is None else acc.t_last * 1e-6,
        counts_by_type=MappingProxyType({names[m]: k for m, k in sorted(acc.counts.items())}),
        crc_errors_by_msgid=MappingProxyType(dict(sorted(cnt.crc_errors_by_msgid.items()))),
        unknown_by_msgid=MappingProxyType(dict(sorted(cnt.unknown_by_msgid.items()))),
    )
    return TlogData(path_s, dialect, stats, MappingProxyType(acc.columns()))


def _raw_packets(fc: FramedChunk, dia: Dialect) -> Iterator[RawPacket]:
    c = fc.cands
    status = dict(zip(fc.ok_idx.tolist(), fc.ok_status().tolist(), strict=True))
    status.update(fc.other)
    buf = fc.arr[: fc.n].tobytes()
    for i in sorted(status):
        r, end = int(c.r[i]), int(c.end[i])
        pkt = buf[r + 8 : end]
        v2 = bool(c.v2[i])
        hdr = 10 if v2 else 6
        plen = pkt[1]
        mid = int(c.msgid[i])
        signed = v2 and bool(pkt[2] & 1)
        lay = dia.by_id.get(mid)
        yield RawPacket(
            offset=fc.file_offset + r,
            timestamp_us=int.from_bytes(buf[r : r + 8], "big"),
            status=PacketStatus(status[i]),
            version=2 if v2 else 1,
            msgid=mid,
            name=None if lay is None else lay.name,
            sysid=pkt[5] if v2 else pkt[3],
            compid=pkt[6] if v2 else pkt[4],
            seq=pkt[4] if v2 else pkt[2],
            incompat_flags=pkt[2] if v2 else 0,
            compat_flags=pkt[3] if v2 else 0,
            payload=pkt[hdr : hdr + plen],
            crc=int.from_bytes(pkt[hdr + plen : hdr + plen + 2], "little"),
            signature=pkt[hdr + plen + 2 :] if signed else None,
            packet=pkt,
        )


def iter_tlog_packets(
    path: str | os.PathLike[str],
    *,
    chunk_bytes: int = 1 << 20,
    dialect: str = "ardupilotmega",
    timestamps: TimestampPolicy | None = None,
) -> Iterator[RawPacket]:
    """Stream every framed record (any status) in file order, CRCs all verified."""
    dia = load_dialect(dialect)
    framer = TlogFramer(dia, timestamps, None)
    for data in _chunks(os.fspath(path), chunk_bytes, None):
        fc = framer.feed(data)
        if fc is not None:
            yield from _raw_packets(fc, dia)
    fc = framer.finish()
    if fc is not None:
        yield from _raw_packets(fc, dia)
