"""Vectorised candidate analysis for tlog framing (pure numpy).

Every magic byte (0xFD / 0xFE) of a buffer could start a packet whose record starts
8 bytes earlier. For all of them at once: timestamp, header fields, record end, link to
the candidate where the next record would start, and the CRC of those that matter (the
wanted types that are part of a chain), grouped by length so that each group is one
vectorised CRC. Also the small types the framer and the walk share.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view as swv
from numpy.typing import NDArray

from companion.logs.mavcrc import crc_rows
from companion.logs.mavschema import Dialect

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
MAX_RECORD_LEN = 8 + 10 + 255 + 2 + 13
PAD = 32  # zero bytes appended to every buffer so header gathers never go out of range

# candidate states
INCOMPLETE, UNKNOWN, CRC_OK, CRC_BAD, LAZY, TRUSTED = 3, 2, 1, 0, -1, 4
NEED_MORE, BREAK = -2, -1
CHAIN, RESYNC = 0, 1
SMALL_GROUP = 8  # CRC groups smaller than this are checked one packet at a time
CONFIRM_WINDOW = 1 << 16  # bytes after a record searched for timestamps that confirm it


class PacketStatus(IntEnum):
    """What the framer decided about one record."""

    OK = 0  # CRC verified, timestamp plausible
    UNVERIFIED = 1  # known type whose CRC was not checked (not requested), timestamp plausible
    CRC_ERROR = 2
    UNKNOWN_MSGID = 3
    BAD_TIMESTAMP = 4


@dataclass(frozen=True)
class TimestampPolicy:
    """Which tlog timestamps are believed.

    A record's timestamp is accepted directly if it is within ``[-max_backstep_s,
    +confirm_gap_s]`` of the last accepted one. Otherwise (a jump, or the first record)
    the next ``confirm_records - 1`` records must agree with it, each within
    ``[-max_backstep_s, +max_gap_s]`` of its predecessor: then the log's clock really
    jumped (NTP/GPS set the clock, an appended session) and the new time base is kept;
    if not, the record alone is wrong and counted as a bad timestamp. Outside
    ``[min_us, max_us]`` is always bad.
    """

    min_us: int = 946_684_800_000_000  # 2000-01-01
    max_us: int = 4_102_444_800_000_000  # 2100-01-01
    max_backstep_s: float = 5.0
    confirm_gap_s: float = 1.0
    max_gap_s: float = 300.0
    confirm_records: int = 3

    def __post_init__(self) -> None:
        if not 0 <= self.min_us < self.max_us < 2**64:
            raise ValueError(f"TimestampPolicy: need 0 <= min_us < max_us < 2**64, got {self}")
        if self.max_backstep_s < 0 or not 0 < self.confirm_gap_s <= self.max_gap_s:
            raise ValueError("TimestampPolicy: need max_backstep_s >= 0 and "
                             "0 < confirm_gap_s <= max_gap_s")
        if self.confirm_records < 1:
            raise ValueError("TimestampPolicy: confirm_records must be >= 1")


@dataclass
class FramerCounters:
    """Running damage counters (mutable, owned by one framer)."""

    n_records: int = 0
    n_ok: int = 0
    n_unverified: int = 0
    n_crc_errors: int = 0
    n_unknown_msgid: int = 0
    n_bad_timestamps: int = 0
    n_garbage_bytes: int = 0
    n_truncated: int = 0
    n_truncated_bytes: int = 0
    n_resyncs: int = 0
    crc_errors_by_msgid: dict[int, int] = field(default_factory=dict)
    unknown_by_msgid: dict[int, int] = field(default_factory=dict)


@dataclass
class WalkState:
    """What the walk carries from one buffer to the next."""

    mode: int = RESYNC
    garbage_from: int = 0  # relative to the next buffer's start (RESYNC only)
    t_last: int | None = None  # timestamp of the last accepted record


@dataclass(frozen=True)
class Candidates:
    """Every magic byte of a buffer that could start a record (record start = magic - 8)."""

    r: NDArray[np.int64]  # record start (timestamp offset) in the buffer
    end: NDArray[np.int64]  # record end (exclusive)
    ts_us: NDArray[np.int64]  # big-endian timestamp, int64 (garbage may be negative)
    v2: NDArray[np.bool_]
    plen: NDArray[np.int64]  # payload length byte
    hdr: NDArray[np.int64]  # header length incl. magic (6 or 10)
    msgid: NDArray[np.int64]
    state: NDArray[np.int8]
    nxt: NDArray[np.int64]  # index of the candidate at ``end``, or BREAK / NEED_MORE


def find_candidates(
    arr: NDArray[np.uint8], n: int, dialect: Dialect, crc_all: bool, crc_ids: NDArray[np.bool_]
) -> Candidates:
    """Vectorised candidate analysis of ``arr[:n]`` (``arr`` must have ``PAD`` extra bytes)."""
    p = np.flatnonzero(arr[8:n] >= MAGIC_V2).astype(np.int64) + 8
    p = p[arr[p] != 0xFF]
    r = p - 8
    head = swv(arr, 18)[r]  # timestamp + the 10 bytes a MAVLink 2 header can have
    ts = head[:, :8].copy().view(">i8").reshape(-1).astype(np.int64)
    v2 = head[:, 8] == MAGIC_V2
    plen = head[:, 9].astype(np.int64)
    hdr = np.where(v2, 10, 6)
    end = p + hdr + plen + np.where(v2 & ((head[:, 10] & 1) == 1), 15, 2)
    msgid = np.where(
        v2,
        head[:, 15].astype(np.int64) | (head[:, 16].astype(np.int64) << 8)
        | (head[:, 17].astype(np.int64) << 16),
        head[:, 13].astype(np.int64),
    )
    complete = (p + hdr <= n) & (end <= n)
    table = dialect.crc_extra_table
    in_table = msgid < len(table)
    extra = np.where(in_table, table[np.minimum(msgid, len(table) - 1)], -1)
    known = complete & (extra >= 0)
    state = np.full(len(r), INCOMPLETE, dtype=np.int8)
    state[complete & ~known] = UNKNOWN
    want = known & (crc_all | crc_ids[np.minimum(msgid, len(crc_ids) - 1)] & in_table)
    state[known & ~want] = TRUSTED
    state[want] = LAZY
    # successor links
    if len(r):
        k = np.searchsorted(r, end)
        match = (k < len(r)) & (r[np.minimum(k, len(r) - 1)] == end)
    else:
        k = match = np.zeros(0, dtype=np.int64)
    nxt = np.where(match, k, np.where(end + 8 >= n, NEED_MORE, BREAK))
    nxt[~complete] = NEED_MORE
    # vectorised CRC of the wanted candidates that are part of a chain
    has_prev = np.zeros(len(r), dtype=bool)
    has_prev[nxt[nxt >= 0]] = True
    todo = np.flatnonzero(want & ((nxt >= 0) | has_prev))
    if len(todo):
        m = (hdr[todo] - 1 + plen[todo]).astype(np.uint16)
        order = np.argsort(m, kind="stable")
        todo, m = todo[order], m[order]
        bounds = np.flatnonzero(np.diff(m)) + 1
        for idx in np.split(todo, bounds):
            length = int(hdr[idx[0]] - 1 + plen[idx[0]])
            if len(idx) < SMALL_GROUP:
                continue  # left LAZY: checked one by one if the walk needs them
            rows = swv(arr, length + 2)[p[idx] + 1]
            crc = crc_rows(rows[:, :length], extra[idx])
            lo, hi = rows[:, length].astype(np.uint16), rows[:, length + 1].astype(np.uint16)
            stored = lo | (hi << 8)
            state[idx] = np.where(crc == stored, CRC_OK, CRC_BAD)
    return Candidates(r, end, ts, v2, plen, hdr, msgid, state, nxt)
