"""The record walk of tlog framing: which candidates are records, and what is damage.

Pure. Works on the :class:`~companion.logs.mavcand.Candidates` of one buffer and the
:class:`~companion.logs.mavcand.WalkState` carried between buffers; see
:mod:`companion.logs.mavframe` for the rules it implements.
"""

from __future__ import annotations

import bisect

import numpy as np
from numpy.typing import NDArray

from companion.logs.mavcand import (
    BREAK,
    CHAIN,
    CONFIRM_WINDOW,
    CRC_BAD,
    CRC_OK,
    INCOMPLETE,
    LAZY,
    NEED_MORE,
    RESYNC,
    TRUSTED,
    UNKNOWN,
    Candidates,
    FramerCounters,
    PacketStatus,
    TimestampPolicy,
    WalkState,
)
from companion.logs.mavcrc import crc_with_extra
from companion.logs.mavschema import Dialect


def _doubling(nxt: NDArray[np.int64], lo: int, hi: int) -> NDArray[np.int64]:
    """Chain from ``lo`` inside the window ``[lo, hi)``, by pointer doubling (O(W log W))."""
    sub = nxt[lo:hi]
    w = hi - lo
    jump = np.append(np.where((sub >= lo) & (sub < hi), sub - lo, w), w)  # w is a sink
    path = np.zeros(1, dtype=np.int64)
    while True:
        more = jump[path]
        stop = np.flatnonzero(more == w)
        if len(stop):
            return np.concatenate([path, more[: stop[0]]]) + lo
        path = np.concatenate([path, more])
        jump = jump[jump]


def chain_from(nxt: NDArray[np.int64], s: int, nxt_list: list[int] | None = None,
               short: int = 64) -> NDArray[np.int64]:
    """``[s, nxt[s], nxt[nxt[s]], ...]`` up to the first negative link.

    The first ``short`` steps are walked in Python (damaged logs have many short
    chains); longer chains by pointer doubling over growing windows of candidates, so a
    chain of L records costs O(L log L) however many candidates the buffer holds.
    """
    if nxt_list is not None:
        path = [s]
        j = nxt_list[s]
        while j >= 0 and len(path) < short:
            path.append(j)
            j = nxt_list[j]
        if j < 0:
            return np.asarray(path, dtype=np.int64)
        parts = [np.asarray(path, dtype=np.int64)]
        s = j
    else:
        parts = []
    width = 4096
    while True:
        hi = min(len(nxt), s + width)
        part = _doubling(nxt, s, hi)
        parts.append(part)
        j = int(nxt[part[-1]])
        if j < hi:  # a real end (negative link); links always point forward
            return np.concatenate(parts)
        s, width = j, width * 2


class Walk:
    """One pass over one buffer: follows the chain, resynchronises, counts.

    Clean stretches are accepted in bulk: the chain through a record is computed once by
    pointer doubling and its "problems" (records that are not CRC-valid/trusted, or whose
    timestamp step from the previous one is outside the policy) found vectorised; only
    problems go through the record-by-record rules.
    """

    def __init__(self, dialect: Dialect, policy: TimestampPolicy, counters: FramerCounters,
                 state: WalkState, arr: NDArray[np.uint8], n: int, c: Candidates,
                 final: bool) -> None:
        self.dialect, self.policy, self.counters, self.state = dialect, policy, counters, state
        self.arr, self.n, self.final = arr, n, final
        self._back = int(policy.max_backstep_s * 1e6)
        self._fwd = int(policy.max_gap_s * 1e6)
        self._jump = int(policy.confirm_gap_s * 1e6)
        self.c = c
        self.st = c.state  # updated in place by lazy CRC checks
        self.ok: list[NDArray[np.int64]] = []
        self.other: list[tuple[int, PacketStatus]] = []
        self.min_us, self.max_us = policy.min_us, policy.max_us
        self._path_id = np.full(len(c.r), -1, dtype=np.int64)
        self._path_pos = np.full(len(c.r), -1, dtype=np.int64)
        self._paths: list[NDArray[np.int64]] = []
        self._problems: list[list[int]] = []
        self._lists: tuple[list[int], list[int]] | None = None
        self._nxt_list: list[int] | None = None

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
        extra = int(self.dialect.crc_extra_table[int(c.msgid[i])])
        ok = crc_with_extra(raw[:length], extra) == (raw[length] | (raw[length + 1] << 8))
        s = CRC_OK if ok else CRC_BAD
        self._set_state(i, s)
        return s

    def _ts(self, i: int) -> int:
        return int(self.c.ts_us[i])

    def _aok(self, i: int) -> bool:
        return self.min_us <= int(self.c.ts_us[i]) <= self.max_us

    def _near(self, t: int, ref: int | None) -> bool:
        if ref is None:
            return self.min_us <= t <= self.max_us
        return ref - self._back <= t <= ref + self._fwd

    def _path_of(self, i: int) -> tuple[NDArray[np.int64], list[int], int]:
        """The chain through candidate ``i``, its problem positions, and i's position."""
        pid = int(self._path_id[i])
        if pid < 0:
            if self._nxt_list is None:
                self._nxt_list = self.c.nxt.tolist()
            path = chain_from(self.c.nxt, i, self._nxt_list)
            seen = np.flatnonzero(self._path_id[path] >= 0)
            if len(seen):  # merges into a chain walked before: stop there
                path = path[: seen[0]]
            pid = len(self._paths)
            self._path_id[path] = pid
            self._path_pos[path] = np.arange(len(path))
            st = self.st[path]
            bad = (st != CRC_OK) & (st != TRUSTED)
            d = np.diff(self.c.ts_us[path])
            bad[1:] |= (d < -self._back) | (d > self._jump)
            self._paths.append(path)
            self._problems.append(np.flatnonzero(bad).tolist())
        return self._paths[pid], self._problems[pid], int(self._path_pos[i])

    def _confirm(self, i: int, t_last: int | None) -> int:
        """1: start a new time base at record i; 0: bad timestamp; -1: need more bytes.

        The evidence is the timestamps of the next ``confirm_records - 1`` records within
        ``CONFIRM_WINDOW`` bytes: chained ones whatever their CRC (a record chained to a
        CRC-valid one is where the writer put a record), or after a break the next
        strictly valid ones. They must follow record i, and the first of them must not
        fit the old time base (else i alone is off: a spike). With fewer before the end of
        the file, the first time base of the file is accepted, a later one is not.
        """
        if not self._aok(i):
            return 0
        c, st = self.c, self.st
        limit = int(c.r[i]) + CONFIRM_WINDOW
        prev, j, found = self._ts(i), i, 0
        need = self.policy.confirm_records - 1
        exhausted = False  # ran out of bytes (end of buffer) before the window ended
        while found < need:
            j2 = int(c.nxt[j])
            if j2 == NEED_MORE or (j2 >= 0 and st[j2] == INCOMPLETE):
                exhausted = True
                break
            if j2 == BREAK:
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
            if found == 0 and t_last is not None and t_last - self._back <= t2 <= \
                    t_last + self._jump:
                return 0  # the next record is on the old time base: i is an outlier
            if not (self._aok(j2) and prev - self._back <= t2 <= prev + self._fwd):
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
            if s == INCOMPLETE:
                if not self.final:
                    return -2, k
            else:
                if s in (LAZY, TRUSTED):
                    s = self._crc(k)
                if s == CRC_OK:
                    if self._aok(k):
                        return k, k
                    j = int(nxt[k])
                    if j == NEED_MORE or (j >= 0 and st_l[j] == INCOMPLETE):
                        if not self.final:
                            return -2, k
                    elif j >= 0:
                        sj = st_l[j]
                        if sj in (LAZY, TRUSTED):
                            sj = self._crc(j)
                        if sj == CRC_OK:
                            return k, k
            k += 1
        return -1, k

    def run(self) -> int:
        cnt, c, state = self.counters, self.c, self.state
        r, end, ts, nxt, st = c.r, c.end, c.ts_us, c.nxt, self.st
        ok, other = self.ok, self.other
        back, jump = self._back, self._jump
        n, final = self.n, self.final
        t_last = state.t_last
        mode = state.mode
        garbage_from = state.garbage_from
        pos = 0
        i = k = 0
        if mode == CHAIN and not (len(r) and r[0] == 0):  # no record where the last ended
            if n <= 8:
                return self._stop_chain(0, t_last)
            mode, garbage_from, k = RESYNC, 0, 0
        while True:
            if mode == CHAIN:
                s = int(st[i])
                if s in (CRC_OK, TRUSTED):
                    t = int(ts[i])
                    if t_last is not None and t_last - back <= t <= t_last + jump:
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
                    if j == NEED_MORE:
                        return self._stop_chain(pos, t_last)
                    mode, garbage_from = RESYNC, pos
                    k = int(np.searchsorted(r, pos))
                    continue
                if s == INCOMPLETE:
                    return self._stop_chain(int(r[i]), t_last)
                if s == LAZY:
                    self._crc(i)
                    continue
                # CRC error or unknown message id
                pos = int(r[i])
                if not self._near(int(ts[i]), t_last):
                    mode, garbage_from, k = RESYNC, pos, i + 1
                    continue
                j = int(nxt[i])
                if not final and (j == NEED_MORE or (j >= 0 and st[j] == INCOMPLETE)):
                    return self._stop_chain(pos, t_last)
                soft = j >= 0 and st[j] != INCOMPLETE and self._near(int(ts[j]), t_last)
                if soft:
                    q, _ = self._scan(i + 1, int(r[j]))
                    if q == -2:
                        return self._stop_chain(pos, t_last)
                self._count_bad(i, s)
                if soft:
                    i = q if q >= 0 else j
                    continue
                mode, garbage_from, k = RESYNC, int(end[i]), i + 1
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
                state.mode, state.t_last = RESYNC, t_last
                state.garbage_from = max(0, garbage_from - resume)
                return resume
            cnt.n_garbage_bytes += max(0, int(r[q]) - garbage_from)
            cnt.n_resyncs += 1
            mode, i = CHAIN, q

    def _count_bad(self, i: int, s: int) -> None:
        cnt = self.counters
        mid = int(self.c.msgid[i])
        if s == UNKNOWN:
            self.other.append((i, PacketStatus.UNKNOWN_MSGID))
            cnt.n_unknown_msgid += 1
            cnt.unknown_by_msgid[mid] = cnt.unknown_by_msgid.get(mid, 0) + 1
        else:
            self.other.append((i, PacketStatus.CRC_ERROR))
            cnt.n_crc_errors += 1
            cnt.crc_errors_by_msgid[mid] = cnt.crc_errors_by_msgid.get(mid, 0) + 1

    def _stop_chain(self, pos: int, t_last: int | None) -> int:
        state = self.state
        state.t_last = t_last
        if self.final:
            left = self.n - pos
            if left > 0:
                self.counters.n_truncated += 1
                self.counters.n_truncated_bytes += left
            state.mode = RESYNC
            return self.n
        state.mode, state.garbage_from = CHAIN, 0
        return pos
