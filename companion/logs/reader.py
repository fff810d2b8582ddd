"""Fast MAVLink telemetry-log (``.tlog``) reader: columns per message type, and raw packets.

Edge module (reads files); the framing and decoding it drives are pure
(:mod:`companion.logs.mavframe`, :mod:`companion.logs.mavschema`). Files are read in
chunks of ``chunk_bytes`` so memory is bounded by the chunk size plus the decoded
columns of the requested types, whatever the size of the log.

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

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view as swv
from numpy.typing import NDArray

from companion.logs.mavframe import (
    FramedChunk,
    PacketStatus,
    TimestampPolicy,
    TlogFramer,
)
from companion.logs.mavschema import Dialect, decode_payload_rows, empty_columns, load_dialect

ProgressFn = Callable[[int, int], None]  # (bytes_read, bytes_total)


class TlogFormatError(ValueError):
    """The file holds bytes but not a single MAVLink tlog record."""


@dataclass(frozen=True)
class SeriesColumns:
    """Time series of one message type: ``t_s`` plus named field columns (same length)."""

    name: str
    t_s: NDArray[np.float64]
    fields: Mapping[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass(frozen=True)
class MessageColumns(SeriesColumns):
    """One MAVLink message type from a tlog. ``t_s``: UNIX seconds from the tlog record."""

    msgid: int
    sysid: NDArray[np.uint8]
    compid: NDArray[np.uint8]
    seq: NDArray[np.uint8]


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


@dataclass(frozen=True)
class _OkRecords:
    """Accepted records of wanted types, detached from their chunk's candidate arrays."""

    arr: NDArray[np.uint8]
    r: NDArray[np.int64]
    v2: NDArray[np.bool_]
    hdr: NDArray[np.int64]
    plen: NDArray[np.int64]
    msgid: NDArray[np.int64]
    ts: NDArray[np.int64]

    @staticmethod
    def merge(parts: list[_OkRecords]) -> _OkRecords:
        if len(parts) == 1:
            return parts[0]
        base = np.cumsum([0] + [len(pt.arr) for pt in parts[:-1]])
        return _OkRecords(
            np.concatenate([pt.arr for pt in parts]),
            np.concatenate([pt.r + b for pt, b in zip(parts, base.tolist(), strict=True)]),
            *(np.concatenate([getattr(pt, k) for pt in parts])
              for k in ("v2", "hdr", "plen", "msgid", "ts")),
        )


class _Accumulator:
    """Collects accepted records chunk by chunk; decodes them per type in batches."""

    BATCH_BYTES = 4 << 20

    def __init__(self, dialect: Dialect, wanted: list[int] | None) -> None:
        self.dialect = dialect
        self.wanted = wanted
        self.want_mask: NDArray[np.bool_] | None = None
        if wanted is not None:
            self.want_mask = np.zeros(len(dialect.crc_extra_table), dtype=bool)
            self.want_mask[wanted] = True
        self.pieces: dict[int, list[dict[str, np.ndarray]]] = {}
        self.counts: dict[int, int] = {}
        self.n_v1 = self.n_v2 = self.n_signed = 0
        self.t_first: int | None = None
        self.t_last: int | None = None
        self._staged: list[_OkRecords] = []
        self._staged_bytes = 0

    def add(self, fc: FramedChunk) -> None:
        c, arr = fc.cands, fc.arr
        ok = fc.ok_idx
        if len(ok) == 0:
            return
        mid = c.msgid[ok]
        v2 = c.v2[ok]
        nv2 = int(np.count_nonzero(v2))
        self.n_v2 += nv2
        self.n_v1 += len(ok) - nv2
        self.n_signed += int(np.count_nonzero(v2 & ((arr[c.r[ok] + 10] & 1) == 1)))
        ts = c.ts_us[ok]
        if self.t_first is None:
            self.t_first = int(ts[0])
        self.t_last = int(ts[-1])
        uniq, cnt = np.unique(mid, return_counts=True)
        for u, k in zip(uniq.tolist(), cnt.tolist(), strict=True):
            self.counts[u] = self.counts.get(u, 0) + k
        if self.want_mask is not None:
            keep = self.want_mask[mid]
            ok, mid, v2, ts = ok[keep], mid[keep], v2[keep], ts[keep]
            if len(ok) == 0:
                return
        self._staged.append(_OkRecords(arr, c.r[ok], v2, c.hdr[ok], c.plen[ok], mid, ts))
        self._staged_bytes += len(arr)
        if self._staged_bytes >= self.BATCH_BYTES:
            self._flush()

    def _flush(self) -> None:
        if not self._staged:
            return
        rec = _OkRecords.merge(self._staged)
        self._staged, self._staged_bytes = [], 0
        order = np.argsort(rec.msgid.astype(np.uint16), kind="stable")  # radix sort
        uniq, cnt = np.unique(rec.msgid, return_counts=True)
        for u, grp in zip(uniq.tolist(), np.split(order, np.cumsum(cnt)[:-1]), strict=True):
            self.pieces.setdefault(u, []).append(self._decode(rec, grp, u))

    def _decode(self, rec: _OkRecords, idx: NDArray[np.int64], msgid: int) -> dict[str, np.ndarray]:
        arr = rec.arr
        layout = self.dialect.by_id[msgid]
        p = rec.r[idx] + 8
        v2 = rec.v2[idx]
        p0 = p + rec.hdr[idx]
        plen = rec.plen[idx]
        size = layout.size
        short = np.flatnonzero(plen < size)
        if size + int(p0.max()) <= len(arr):
            rows = swv(arr, size)[p0]
        else:  # a short payload at the very end of the buffer: gather with clipping
            rows = arr[np.minimum(p0[:, None] + np.arange(size), len(arr) - 1)]
        if len(short):  # zero what follows a truncated (MAVLink 2) or base-only payload
            sub = rows[short]
            sub[np.arange(size)[None, :] >= plen[short, None]] = 0
            rows[short] = sub
        out = decode_payload_rows(layout, rows)
        out["\0ts"] = rec.ts[idx]
        out["\0seq"] = np.where(v2, arr[p + 4], arr[p + 2])
        out["\0sysid"] = np.where(v2, arr[p + 5], arr[p + 3])
        out["\0compid"] = np.where(v2, arr[p + 6], arr[p + 4])
        return out

    def columns(self) -> dict[str, MessageColumns]:
        self._flush()
        ids = list(self.wanted) if self.wanted is not None else sorted(self.pieces)
        result: dict[str, MessageColumns] = {}
        for mid in ids:
            layout = self.dialect.by_id[mid]
            pieces = self.pieces.pop(mid, [])
            if pieces:
                keys = list(pieces[0])
                cat: dict[str, np.ndarray] = {}
                for key in keys:
                    cat[key] = np.concatenate([pc.pop(key) for pc in pieces])
            else:
                cat = empty_columns(layout)
                cat["\0ts"] = np.zeros(0, dtype=np.int64)
                for key in ("\0seq", "\0sysid", "\0compid"):
                    cat[key] = np.zeros(0, dtype=np.uint8)
            t_s = cat.pop("\0ts").astype(np.float64) * 1e-6
            seq, sysid, compid = cat.pop("\0seq"), cat.pop("\0sysid"), cat.pop("\0compid")
            result[layout.name] = MessageColumns(
                name=layout.name, t_s=t_s, fields=MappingProxyType(cat), msgid=mid,
                sysid=sysid, compid=compid, seq=seq,
            )
        return result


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
    acc = _Accumulator(dia, wanted)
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
