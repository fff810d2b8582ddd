"""Decoding of accepted tlog records into per-type columns (pure numpy).

Records are staged per chunk (detached from the chunk's candidate arrays) and decoded in
batches of at least ``Accumulator.BATCH_BYTES`` per message type: one sliding-window
gather of the payloads, zero padding of truncated ones, one structured-dtype view.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view as swv
from numpy.typing import NDArray

from companion.logs.columns import MessageColumns
from companion.logs.mavframe import FramedChunk
from companion.logs.mavschema import Dialect, decode_payload_rows, empty_columns


@dataclass(frozen=True)
class OkRecords:
    """Accepted records of wanted types, detached from their chunk's candidate arrays."""

    arr: NDArray[np.uint8]
    r: NDArray[np.int64]
    v2: NDArray[np.bool_]
    hdr: NDArray[np.int64]
    plen: NDArray[np.int64]
    msgid: NDArray[np.int64]
    ts: NDArray[np.int64]

    @staticmethod
    def merge(parts: list[OkRecords]) -> OkRecords:
        if len(parts) == 1:
            return parts[0]
        base = np.cumsum([0] + [len(pt.arr) for pt in parts[:-1]])
        return OkRecords(
            np.concatenate([pt.arr for pt in parts]),
            np.concatenate([pt.r + b for pt, b in zip(parts, base.tolist(), strict=True)]),
            *(np.concatenate([getattr(pt, k) for pt in parts])
              for k in ("v2", "hdr", "plen", "msgid", "ts")),
        )


class Accumulator:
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
        self._staged: list[OkRecords] = []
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
        self._staged.append(OkRecords(arr, c.r[ok], v2, c.hdr[ok], c.plen[ok], mid, ts))
        self._staged_bytes += len(arr)
        if self._staged_bytes >= self.BATCH_BYTES:
            self._flush()

    def _flush(self) -> None:
        if not self._staged:
            return
        rec = OkRecords.merge(self._staged)
        self._staged, self._staged_bytes = [], 0
        order = np.argsort(rec.msgid.astype(np.uint16), kind="stable")  # radix sort
        uniq, cnt = np.unique(rec.msgid, return_counts=True)
        for u, grp in zip(uniq.tolist(), np.split(order, np.cumsum(cnt)[:-1]), strict=True):
            self.pieces.setdefault(u, []).append(self._decode(rec, grp, u))

    def _decode(self, rec: OkRecords, idx: NDArray[np.int64], msgid: int) -> dict[str, np.ndarray]:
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
