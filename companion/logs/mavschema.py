"""MAVLink message layouts taken from pymavlink's generated dialects, as numpy dtypes.

Pure: no files, no clocks. The generated classes in ``pymavlink.dialects.v20.<dialect>``
are the single source of truth for the wire layout: ``ordered_fieldnames`` (wire order),
``array_lengths`` (wire order), ``fieldnames`` / ``fieldtypes`` (definition order),
``crc_extra`` and ``unpacker.size`` (full payload length including extension fields).

Decoding matches ``MAVLink.decode`` of pymavlink: the payload is zero-padded (MAVLink 2
truncation, or MAVLink 1 frames without extension fields) or cut to the full length;
``char`` arrays become ``str`` cut at the first NUL and decoded as ASCII with
``errors="replace"``; other arrays become 2-D columns.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from types import MappingProxyType, ModuleType

import numpy as np
from numpy.typing import NDArray

_MAV_TO_NUMPY: dict[str, str] = {
    "uint8_t": "u1",
    "int8_t": "i1",
    "uint16_t": "<u2",
    "int16_t": "<i2",
    "uint32_t": "<u4",
    "int32_t": "<i4",
    "uint64_t": "<u8",
    "int64_t": "<i8",
    "float": "<f4",
    "double": "<f8",
}


@dataclass(frozen=True)
class FieldLayout:
    """One payload field: name, MAVLink type, array length (0 = scalar), byte offset."""

    name: str
    mav_type: str
    array_length: int
    offset: int


@dataclass(frozen=True)
class MessageLayout:
    """Wire layout of one message id of a dialect."""

    msgid: int
    name: str
    crc_extra: int
    size: int  # full payload length in bytes (with extensions)
    dtype: np.dtype  # packed structured dtype in wire order, itemsize == size
    wire_fields: tuple[FieldLayout, ...]  # wire order
    field_order: tuple[str, ...]  # definition order (as pymavlink's fieldnames)


@dataclass(frozen=True)
class Dialect:
    """All message layouts of a pymavlink v2.0 dialect, with fast lookup tables."""

    name: str
    by_id: Mapping[int, MessageLayout]
    by_name: Mapping[str, MessageLayout]
    crc_extra_table: NDArray[np.int16]  # index msgid -> crc_extra, -1 if unknown

    def is_known(self, msgid: int) -> bool:
        return 0 <= msgid < len(self.crc_extra_table) and self.crc_extra_table[msgid] >= 0

    def msgid_of(self, name: str) -> int:
        try:
            return self.by_name[name].msgid
        except KeyError:
            raise ValueError(
                f"unknown MAVLink message type {name!r} in dialect {self.name!r}") from None


def _layout_from_class(cls: type) -> MessageLayout:
    types_by_name = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
    wire: list[FieldLayout] = []
    names: list[str] = []
    formats: list[str] = []
    offsets: list[int] = []
    offset = 0
    for name, alen in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        mav_type = types_by_name[name]
        if mav_type == "char":
            fmt = f"S{max(alen, 1)}"
        else:
            base = _MAV_TO_NUMPY[mav_type]
            fmt = base if alen == 0 else f"({alen},){base}"
        wire.append(FieldLayout(name, mav_type, alen, offset))
        names.append(name)
        formats.append(fmt)
        offsets.append(offset)
        offset += np.dtype(fmt).itemsize
    size = int(cls.unpacker.size)
    if offset != size:
        raise ValueError(f"layout of {cls.msgname} sums to {offset} bytes, pymavlink says {size}")
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": size})
    return MessageLayout(
        msgid=int(cls.id),
        name=str(cls.msgname),
        crc_extra=int(cls.crc_extra),
        size=size,
        dtype=dtype,
        wire_fields=tuple(wire),
        field_order=tuple(cls.fieldnames),
    )


@lru_cache(maxsize=8)
def load_dialect(name: str = "ardupilotmega") -> Dialect:
    """Layouts of ``pymavlink.dialects.v20.<name>`` (cached)."""
    try:
        module: ModuleType = importlib.import_module(f"pymavlink.dialects.v20.{name}")
    except ImportError as exc:
        raise ValueError(f"pymavlink has no MAVLink 2 dialect named {name!r}") from exc
    by_id = {int(mid): _layout_from_class(cls) for mid, cls in module.mavlink_map.items()}
    table = np.full(max(by_id) + 1, -1, dtype=np.int16)
    for mid, lay in by_id.items():
        table[mid] = lay.crc_extra
    table.setflags(write=False)
    by_name = {lay.name: lay for lay in by_id.values()}
    return Dialect(name, MappingProxyType(by_id), MappingProxyType(by_name), table)


def _decode_chars(col: NDArray[np.bytes_]) -> NDArray[np.object_]:
    out = np.empty(len(col), dtype=object)
    # numpy 'S' items already drop trailing NULs; cut at the first NUL like pymavlink
    out[:] = [b.split(b"\x00", 1)[0].decode("ascii", errors="replace") for b in col.tolist()]
    return out


def decode_payload_rows(layout: MessageLayout, rows: NDArray[np.uint8]) -> dict[str, np.ndarray]:
    """Decode an ``(n, layout.size)`` uint8 array of zero-padded payloads into columns.

    Returns field name -> array in definition order: scalars 1-D with the wire dtype,
    arrays 2-D ``(n, array_length)``, char arrays 1-D object arrays of ``str``.
    """
    if rows.ndim != 2 or rows.shape[1] != layout.size:
        raise ValueError(
            f"{layout.name}: payload rows must be (n, {layout.size}), got {rows.shape}")
    rec = np.ascontiguousarray(rows).view(layout.dtype).reshape(-1)
    by_name: dict[str, np.ndarray] = {}
    for f in layout.wire_fields:
        if f.mav_type == "char":
            by_name[f.name] = _decode_chars(rec[f.name])
        else:
            by_name[f.name] = np.ascontiguousarray(rec[f.name])
    return {name: by_name[name] for name in layout.field_order}


def empty_columns(layout: MessageLayout) -> dict[str, np.ndarray]:
    """Zero-length columns with the right dtypes and shapes."""
    return decode_payload_rows(layout, np.zeros((0, layout.size), dtype=np.uint8))
