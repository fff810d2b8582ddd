"""Framing of MAVLink telemetry logs (``.tlog``): pure, streamed, damage-tolerant.

A tlog is a sequence of records ``[8-byte big-endian µs UNIX timestamp][MAVLink packet]``
where the packet is MAVLink 1 (magic 0xFE, 6-byte header) or MAVLink 2 (magic 0xFD,
10-byte header, optional 13-byte signature when ``incompat_flags & 0x01``).

:class:`TlogFramer` consumes bytes in chunks of any size and returns, per chunk, the
records it could decide on; a partial record at the end of a chunk is carried over.
Per-candidate work (magic search, header fields, timestamps, CRCs of the packets that
matter) is vectorised with numpy; a short Python walk follows the record chain.

Rules (what the walk accepts, skips and counts):

* On the chain (a record starts exactly where the previous one ended) a packet whose
  CRC verifies (or whose type was not asked for, "trusted") is a record. Its timestamp
  must be within ``[-max_backstep_s, +max_gap_s]`` of the last accepted one; otherwise it
  starts a new time base only if the next ``confirm_records - 1`` chained records agree
  with it, else it is counted as ``BAD_TIMESTAMP`` and skipped (the chain goes on, since
  its length byte is covered by the CRC).
* A chained packet with a CRC error or an unknown message id and a plausible timestamp
  is counted (``CRC_ERROR`` / ``UNKNOWN_MSGID``). Its length byte is not trusted: if a
  strictly valid record starts inside its claimed extent, the walk goes there.
* Anywhere else (after garbage, or a chain break) the walk resynchronises on the next
  magic byte whose packet has a known id, a valid CRC and a timestamp inside
  ``[min_us, max_us]``; bytes skipped on the way are counted as garbage.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view as swv
from numpy.typing import NDArray

from companion.logs.mavcrc import crc_rows, crc_with_extra
from companion.logs.mavschema import Dialect

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
MAX_RECORD_LEN = 8 + 10 + 255 + 2 + 13
PAD = 32  # zero bytes appended to every buffer so header gathers never go out of range
_PAD_BYTES = bytes(PAD)

# candidate states
_INCOMPLETE, _UNKNOWN, _CRC_OK, _CRC_BAD, _LAZY, _TRUSTED = 3, 2, 1, 0, -1, 4
_NEED_MORE, _BREAK = -2, -1
_CHAIN, _RESYNC = 0, 1
_SMALL_GROUP = 8  # CRC groups smaller than this are checked one packet at a time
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
    """Which tlog timestamps are believed."""

    min_us: int = 946_684_800_000_000  # 2000-01-01
    max_us: int = 4_102_444_800_000_000  # 2100-01-01
    max_backstep_s: float = 5.0
    max_gap_s: float = 300.0
    confirm_records: int = 3

    def __post_init__(self) -> None:
        if not 0 <= self.min_us < self.max_us < 2**64:
            raise ValueError(f"TimestampPolicy: need 0 <= min_us < max_us < 2**64, got {self}")
        if self.max_backstep_s < 0 or self.max_gap_s <= 0:
            raise ValueError("TimestampPolicy: max_backstep_s must be >= 0 and max_gap_s > 0")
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
    nxt: NDArray[np.int64]  # index of the candidate at ``end``, or _BREAK / _NEED_MORE


@dataclass(frozen=True)
class FramedChunk:
    """Decisions for one buffer. ``arr`` has ``PAD`` zero bytes after ``n`` real bytes."""

    arr: NDArray[np.uint8]
    n: int
    file_offset: int  # file offset of arr[0]
    cands: Candidates
    ok_idx: NDArray[np.int64]  # candidate indices of OK/UNVERIFIED records, file order
    other: tuple[tuple[int, PacketStatus], ...]  # (candidate index, status), file order
    crc_ids: NDArray[np.bool_] | None  # msgids whose CRC is always checked (None: all)

    def ok_status(self) -> NDArray[np.int8]:
        """OK, or UNVERIFIED for types outside ``crc_ids`` (even if checked in passing)."""
        if self.crc_ids is None:
            return np.full(len(self.ok_idx), PacketStatus.OK, dtype=np.int8)
        mid = self.cands.msgid[self.ok_idx]
        return np.where(self.crc_ids[mid], PacketStatus.OK, PacketStatus.UNVERIFIED).astype(np.int8)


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
    state = np.full(len(r), _INCOMPLETE, dtype=np.int8)
    state[complete & ~known] = _UNKNOWN
    want = known & (crc_all | crc_ids[np.minimum(msgid, len(crc_ids) - 1)] & in_table)
    state[known & ~want] = _TRUSTED
    state[want] = _LAZY
    # successor links
    if len(r):
        k = np.searchsorted(r, end)
        match = (k < len(r)) & (r[np.minimum(k, len(r) - 1)] == end)
    else:
        k = match = np.zeros(0, dtype=np.int64)
    nxt = np.where(match, k, np.where(end + 8 >= n, _NEED_MORE, _BREAK))
    nxt[~complete] = _NEED_MORE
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
            if len(idx) < _SMALL_GROUP:
                continue  # left _LAZY: checked one by one if the walk needs them
            rows = swv(arr, length + 2)[p[idx] + 1]
            crc = crc_rows(rows[:, :length], extra[idx])
            stored = rows[:, length].astype(np.uint16) | (rows[:, length + 1].astype(np.uint16) << 8)
            state[idx] = np.where(crc == stored, _CRC_OK, _CRC_BAD)
    return Candidates(r, end, ts, v2, plen, hdr, msgid, state, nxt)


class TlogFramer:
    """Streaming tlog framer: ``feed(bytes)`` repeatedly, then ``finish()``."""

    def __init__(
        self,
        dialect: Dialect,
        policy: TimestampPolicy | None = None,
        crc_msgids: set[int] | None = None,
    ) -> None:
        self.dialect = dialect
        self.policy = policy or TimestampPolicy()
        self.counters = FramerCounters()
        self._crc_all = crc_msgids is None
        self._crc_ids = np.zeros(len(dialect.crc_extra_table), dtype=bool)
        for mid in crc_msgids or ():
            if 0 <= mid < len(self._crc_ids):
                self._crc_ids[mid] = True
        self._carry = b""
        self._carry_offset = 0  # file offset of the carry's first byte
        self._mode = _RESYNC
        self._garbage_from = 0  # relative to the carry start (RESYNC only)
        self._t_last: int | None = None
        self._finished = False
        self._back = int(self.policy.max_backstep_s * 1e6)
        self._fwd = int(self.policy.max_gap_s * 1e6)

    # ---------------------------------------------------------------- public
    def feed(self, data: bytes | bytearray | memoryview) -> FramedChunk | None:
        if self._finished:
            raise ValueError("TlogFramer.feed() after finish()")
        if len(data) == 0:
            return None
        n = len(self._carry) + len(data)
        return self._process(b"".join((self._carry, data, _PAD_BYTES)), n, final=False)

    def finish(self) -> FramedChunk | None:
        if self._finished:
            return None
        self._finished = True
        return self._process(self._carry + _PAD_BYTES, len(self._carry), final=True)

    # --------------------------------------------------------------- helpers
    def _process(self, data: bytes, n: int, final: bool) -> FramedChunk | None:
        arr = np.frombuffer(data, dtype=np.uint8)
        cands = find_candidates(arr, n, self.dialect, self._crc_all, self._crc_ids)
        walk = _Walk(self, arr, n, cands, final)
        resume = walk.run()
        offset = self._carry_offset
        self._carry = data[resume:n]
        self._carry_offset = offset + resume
        c = self.counters
        ok_idx = np.concatenate(walk.ok) if walk.ok else np.zeros(0, dtype=np.int64)
        crc_ids = None if self._crc_all else self._crc_ids
        n_unv = 0
        if crc_ids is not None and len(ok_idx):
            n_unv = int(np.count_nonzero(~crc_ids[cands.msgid[ok_idx]]))
        c.n_unverified += n_unv
        c.n_ok += len(ok_idx) - n_unv
        c.n_records += len(ok_idx) + len(walk.other)
        if not len(ok_idx) and not walk.other:
            return None
        return FramedChunk(arr, n, offset, cands, ok_idx, tuple(walk.other), crc_ids)


def chain_from(nxt: NDArray[np.int64], s: int) -> NDArray[np.int64]:
    """``[s, nxt[s], nxt[nxt[s]], ...]`` up to the first negative link, by pointer doubling."""
    n = len(nxt)
    jump = np.append(np.where(nxt >= 0, nxt, n), n)  # n is a sink
    path = np.array([s], dtype=np.int64)
    while True:
        more = jump[path]
        stop = np.flatnonzero(more == n)
        if len(stop):
            return np.concatenate([path, more[: stop[0]]])
        path = np.concatenate([path, more])
        jump = jump[jump]


class _Walk:
    """One pass over one buffer: follows the chain, resynchronises, counts.

    Clean stretches are accepted in bulk: the chain through a record is computed once by
    pointer doubling and its "problems" (records that are not CRC-valid/trusted, or whose
    timestamp step from the previous one is outside the policy) found vectorised; only
    problems go through the record-by-record rules.
    """

    def __init__(self, fr: TlogFramer, arr: NDArray[np.uint8], n: int, c: Candidates,
                 final: bool) -> None:
        self.fr, self.arr, self.n, self.final = fr, arr, n, final
        self.c = c
        self.st = c.state  # updated in place by lazy CRC checks
        self.ok: list[NDArray[np.int64]] = []
        self.other: list[tuple[int, PacketStatus]] = []
        pol = fr.policy
        self.min_us, self.max_us = pol.min_us, pol.max_us
        self._path_id = np.full(len(c.r), -1, dtype=np.int64)
        self._path_pos = np.full(len(c.r), -1, dtype=np.int64)
        self._paths: list[NDArray[np.int64]] = []
        self._problems: list[list[int]] = []
        self._lists: tuple[list[int], list[int]] | None = None

    def _r_st_lists(self) -> tuple[list[int], list[int]]:
        """Python lists of r and state, made on first use (scanning many candidates)."""
        if self._lists is None:
            self._lists = (self.c.r.tolist(), self.st.tolist())
        return self._lists

    def _set_state(self, i: int, s: int) -> None:
        self.st[i] = s
        if self._lists is not None:
            self._lists[1][i] = s

    def _crc(self, i: int) -> int:
        """Lazy CRC check of one candidate."""
        c = self.c
        start = int(c.r[i]) + 9
        length = int(c.hdr[i]) - 1 + int(c.plen[i])
        raw = self.arr[start : start + length + 2].tobytes()
        extra = int(self.fr.dialect.crc_extra_table[int(c.msgid[i])])
        ok = crc_with_extra(raw[:length], extra) == (raw[length] | (raw[length + 1] << 8))
        s = _CRC_OK if ok else _CRC_BAD
        self._set_state(i, s)
        return s

    def _ts(self, i: int) -> int:
        return int(self.c.ts_us[i])

    def _aok(self, i: int) -> bool:
        return self.min_us <= int(self.c.ts_us[i]) <= self.max_us

    def _near(self, t: int, ref: int | None) -> bool:
        if ref is None:
            return self.min_us <= t <= self.max_us
        return ref - self.fr._back <= t <= ref + self.fr._fwd

    def _path_of(self, i: int) -> tuple[NDArray[np.int64], list[int], int]:
        """The chain through candidate ``i``, its problem positions, and i's position."""
        pid = int(self._path_id[i])
        if pid < 0:
            path = chain_from(self.c.nxt, i)
            seen = np.flatnonzero(self._path_id[path] >= 0)
            if len(seen):  # merges into a chain walked before: stop there
                path = path[: seen[0]]
            pid = len(self._paths)
            self._path_id[path] = pid
            self._path_pos[path] = np.arange(len(path))
            st = self.st[path]
            bad = (st != _CRC_OK) & (st != _TRUSTED)
            d = np.diff(self.c.ts_us[path])
            bad[1:] |= (d < -self.fr._back) | (d > self.fr._fwd)
            self._paths.append(path)
            self._problems.append(np.flatnonzero(bad).tolist())
        return self._paths[pid], self._problems[pid], int(self._path_pos[i])

    def _confirm(self, i: int, t_last: int | None) -> int:
        """1: start a new time base at record i; 0: bad timestamp; -1: need more bytes.

        The evidence is the timestamps of the next ``confirm_records - 1`` records within
        ``CONFIRM_WINDOW`` bytes: chained ones whatever their CRC (a record chained to a
        CRC-valid one is where the writer put a record), or after a break the next
        strictly valid ones. With fewer before the end of the file, the first time base
        of the file is accepted, a later one is not.
        """
        if not self._aok(i):
            return 0
        c, st = self.c, self.st
        limit = int(c.r[i]) + CONFIRM_WINDOW
        prev, j, found = self._ts(i), i, 0
        need = self.fr.policy.confirm_records - 1
        exhausted = False  # ran out of bytes (end of buffer) before the window ended
        while found < need:
            j2 = int(c.nxt[j])
            if j2 == _NEED_MORE or (j2 >= 0 and st[j2] == _INCOMPLETE):
                exhausted = True
                break
            if j2 == _BREAK:
                q, kstop = self._scan(int(np.searchsorted(c.r, c.end[j])), limit)
                if q == -2 or (q == -1 and kstop >= len(c.r) and self.n < limit):
                    exhausted = True
                    break
                if q < 0:
                    break
                j2 = q
            if int(c.r[j2]) >= limit:
                break
            t2 = self._ts(j2)
            if not (self._aok(j2) and prev - self.fr._back <= t2 <= prev + self.fr._fwd):
                return 0
            prev, j, found = t2, j2, found + 1
        if found == need:
            return 1
        if exhausted and not self.final:
            return -1
        return 1 if (t_last is None and exhausted) else 0

    def _scan(self, k: int, stop_r: int | None) -> tuple[int, int]:
        """First strictly valid candidate index >= k (below stop_r): (index, k_stop).

        Strictly valid: known type, CRC verified, and a timestamp in the absolute range or
        a CRC-verified successor (then it is a record with a bad timestamp).
        index is -1 if none, -2 if an incomplete candidate needs more bytes (k_stop).
        """
        r, st_l = self._r_st_lists()
        nxt = self.c.nxt
        n_c = len(r)
        while k < n_c and (stop_r is None or r[k] < stop_r):
            s = st_l[k]
            if s == _INCOMPLETE:
                if not self.final:
                    return -2, k
            else:
                if s in (_LAZY, _TRUSTED):
                    s = self._crc(k)
                if s == _CRC_OK:
                    if self._aok(k):
                        return k, k
                    j = int(nxt[k])
                    if j == _NEED_MORE or (j >= 0 and st_l[j] == _INCOMPLETE):
                        if not self.final:
                            return -2, k
                    elif j >= 0:
                        sj = st_l[j]
                        if sj in (_LAZY, _TRUSTED):
                            sj = self._crc(j)
                        if sj == _CRC_OK:
                            return k, k
            k += 1
        return -1, k

    def run(self) -> int:
        fr, cnt, c = self.fr, self.fr.counters, self.c
        r, end, ts, nxt, st = c.r, c.end, c.ts_us, c.nxt, self.st
        ok, other = self.ok, self.other
        back, fwd = fr._back, fr._fwd
        n, final = self.n, self.final
        t_last = fr._t_last
        mode = fr._mode
        garbage_from = fr._garbage_from
        pos = 0
        i = k = 0
        if mode == _CHAIN:
            if not (len(r) and r[0] == 0):
                if n <= 8:
                    return self._stop_chain(0, t_last)
                mode, garbage_from, k = _RESYNC, 0, 0
        while True:
            if mode == _CHAIN:
                s = int(st[i])
                if s in (_CRC_OK, _TRUSTED):
                    t = int(ts[i])
                    if t_last is not None and t_last - back <= t <= t_last + fwd:
                        # bulk: accept the chain up to its next problem
                        path, probs, a = self._path_of(i)
                        kb = bisect.bisect_right(probs, a)
                        b = probs[kb] if kb < len(probs) else len(path)
                        ok.append(path[a:b])
                        i = int(path[b - 1])
                        t_last = int(ts[i])
                        if b < len(path):
                            i = int(path[b])
                            continue
                    else:
                        conf = self._confirm(i, t_last)
                        if conf < 0:
                            return self._stop_chain(int(r[i]), t_last)
                        if conf:
                            ok.append(np.array([i], dtype=np.int64))
                            t_last = t
                        else:
                            other.append((i, PacketStatus.BAD_TIMESTAMP))
                            cnt.n_bad_timestamps += 1
                    j = int(nxt[i])
                    if j >= 0:
                        i = j
                        continue
                    pos = int(end[i])
                    if j == _NEED_MORE:
                        return self._stop_chain(pos, t_last)
                    mode, garbage_from = _RESYNC, pos
                    k = int(np.searchsorted(r, pos))
                    continue
                if s == _INCOMPLETE:
                    return self._stop_chain(int(r[i]), t_last)
                if s == _LAZY:
                    self._crc(i)
                    continue
                # CRC error or unknown message id
                pos = int(r[i])
                if not self._near(int(ts[i]), t_last):
                    mode, garbage_from, k = _RESYNC, pos, i + 1
                    continue
                j = int(nxt[i])
                if not final and (j == _NEED_MORE or (j >= 0 and st[j] == _INCOMPLETE)):
                    return self._stop_chain(pos, t_last)
                soft = j >= 0 and st[j] != _INCOMPLETE and self._near(int(ts[j]), t_last)
                if soft:
                    q, _ = self._scan(i + 1, int(r[j]))
                    if q == -2:
                        return self._stop_chain(pos, t_last)
                self._count_bad(i, s)
                if soft:
                    i = q if q >= 0 else j
                    continue
                mode, garbage_from, k = _RESYNC, int(end[i]), i + 1
                continue
            # resynchronise
            q, kstop = self._scan(k, None)
            if q < 0:
                if q == -2:
                    resume = int(r[kstop])
                elif final:
                    resume = n
                else:
                    resume = max(n - 8, 0)
                cnt.n_garbage_bytes += max(0, resume - garbage_from)
                fr._mode, fr._t_last = _RESYNC, t_last
                fr._garbage_from = max(0, garbage_from - resume)
                return resume
            cnt.n_garbage_bytes += max(0, int(r[q]) - garbage_from)
            cnt.n_resyncs += 1
            mode, i = _CHAIN, q

    def _count_bad(self, i: int, s: int) -> None:
        cnt = self.fr.counters
        mid = int(self.c.msgid[i])
        if s == _UNKNOWN:
            self.other.append((i, PacketStatus.UNKNOWN_MSGID))
            cnt.n_unknown_msgid += 1
            cnt.unknown_by_msgid[mid] = cnt.unknown_by_msgid.get(mid, 0) + 1
        else:
            self.other.append((i, PacketStatus.CRC_ERROR))
            cnt.n_crc_errors += 1
            cnt.crc_errors_by_msgid[mid] = cnt.crc_errors_by_msgid.get(mid, 0) + 1

    def _stop_chain(self, pos: int, t_last: int | None) -> int:
        fr = self.fr
        fr._t_last = t_last
        if self.final:
            left = self.n - pos
            if left > 0:
                fr.counters.n_truncated += 1
                fr.counters.n_truncated_bytes += left
            fr._mode = _RESYNC
            return self.n
        fr._mode, fr._garbage_from = _CHAIN, 0
        return pos
