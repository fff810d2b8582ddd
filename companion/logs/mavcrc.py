"""MAVLink CRC-16/MCRF4XX ("X.25" in the MAVLink docs), scalar and vectorised.

Pure numpy. The vectorised form processes two bytes per step with a 65536-entry table:
for a 16-bit CRC, consuming 16 bits leaves a state that depends only on
``crc ^ word``, so ``crc = T16[crc ^ word]``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

try:  # fastcrc is a dependency of pymavlink >= 2.4.4x; fall back to Python if absent
    from fastcrc import crc16 as _fastcrc16

    _mcrf4xx = _fastcrc16.mcrf4xx
except ImportError:  # pragma: no cover - exercised only without fastcrc
    _mcrf4xx = None


def _table8() -> NDArray[np.uint16]:
    t = np.zeros(256, dtype=np.uint16)
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x8408 if c & 1 else c >> 1
        t[i] = c
    return t


T8: NDArray[np.uint16] = _table8()
_T8_LIST: list[int] = T8.tolist()


def _table16() -> NDArray[np.uint16]:
    c = np.arange(65536, dtype=np.uint32)
    for _ in range(2):
        c = (c >> 8) ^ T8[c & 0xFF]
    return c.astype(np.uint16)


T16: NDArray[np.uint16] = _table16()
for _t in (T8, T16):
    _t.setflags(write=False)


def crc_accumulate(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX of ``data`` starting from ``crc``."""
    if _mcrf4xx is not None:
        return int(_mcrf4xx(bytes(data), crc))
    t = _T8_LIST
    for b in bytes(data):
        crc = (crc >> 8) ^ t[(crc ^ b) & 0xFF]
    return crc


def crc_with_extra(data: bytes | bytearray | memoryview, crc_extra: int) -> int:
    """MAVLink checksum: CRC over header (without magic) + payload, then ``crc_extra``."""
    crc = crc_accumulate(data)
    return (crc >> 8) ^ _T8_LIST[(crc ^ crc_extra) & 0xFF]


def crc_rows(rows: NDArray[np.uint8], extras: NDArray[np.integer]) -> NDArray[np.uint16]:
    """MAVLink checksums of the equal-length byte rows ``rows`` (k, m), one extra byte each."""
    k, m = rows.shape
    crc = np.full(k, 0xFFFF, dtype=np.uint16)
    m2 = m - (m & 1)
    if m2:
        words = np.ascontiguousarray(rows[:, :m2]).view("<u2")
        for col in np.ascontiguousarray(words.T):
            crc = T16[crc ^ col]
    if m & 1:
        crc = (crc >> 8) ^ T8[(crc ^ rows[:, m - 1]) & 0xFF]
    return (crc >> 8) ^ T8[(crc ^ extras.astype(np.uint16)) & 0xFF]

