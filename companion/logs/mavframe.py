"""Framing of MAVLink telemetry logs (``.tlog``): pure, streamed, damage-tolerant.

A tlog is a sequence of records ``[8-byte big-endian µs UNIX timestamp][MAVLink packet]``
where the packet is MAVLink 1 (magic 0xFE, 6-byte header) or MAVLink 2 (magic 0xFD,
10-byte header, optional 13-byte signature when ``incompat_flags & 0x01``).

:class:`TlogFramer` consumes bytes in chunks of any size and returns, per chunk, the
records it could decide on; a partial record at the end of a chunk is carried over.
Per-candidate work (magic search, header fields, timestamps, CRCs of the packets that
matter) is vectorised with numpy; a short Python walk follows the record chain.

Rules (what :class:`~companion.logs.mavwalk.Walk` accepts, skips and counts):

* On the chain (a record starts exactly where the previous one ended) a packet whose
  CRC verifies (or whose type was not asked for: "trusted", ``UNVERIFIED``) is a record.
  Its timestamp must be within ``[-max_backstep_s, +confirm_gap_s]`` of the last
  accepted one. Otherwise it starts a new time base (clock set by NTP/GPS, link lost,
  appended session) if the next ``confirm_records - 1`` records (within 64 KiB) agree
  with it, else it is counted as ``BAD_TIMESTAMP`` and skipped; the chain goes on (the
  CRC covers its length). See :class:`TimestampPolicy`.
* A chained packet with a CRC error or an unknown message id and a plausible timestamp
  is counted (``CRC_ERROR`` / ``UNKNOWN_MSGID``). Its length byte is not trusted: if a
  strictly valid record starts inside its claimed extent, the walk goes there.
* Anywhere else (at the start, after garbage, after a chain break) the walk
  resynchronises on the next magic byte whose packet is *strictly valid*: known id,
  valid CRC, and a timestamp inside ``[min_us, max_us]`` (or a CRC-valid successor: then
  it is a record with a bad timestamp). Bytes skipped are garbage -- including records
  of unknown types right after garbage, which cannot be told from it.
* A record cut by the end of the file is ``n_truncated``.

The result does not depend on how the bytes are split into chunks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.logs.mavcand import (
    PAD,
    Candidates,
    FramerCounters,
    PacketStatus,
    TimestampPolicy,
    WalkState,
    find_candidates,
)
from companion.logs.mavschema import Dialect
from companion.logs.mavwalk import Walk

__all__ = ["PAD", "FramedChunk", "FramerCounters", "PacketStatus", "TimestampPolicy",
           "TlogFramer"]
_PAD_BYTES = bytes(PAD)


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
        self._state = WalkState()
        self._finished = False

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
        walk = Walk(self.dialect, self.policy, self.counters, self._state, arr, n, cands, final)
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
