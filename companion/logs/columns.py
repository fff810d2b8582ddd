"""Column containers shared by the log readers (tlog, DataFlash, ULog). Pure."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class SeriesColumns:
    """Time series of one message type: ``t_s`` plus named field columns (same length)."""

    name: str
    t_s: NDArray[np.float64]
    fields: Mapping[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.t_s)

    def where(self, mask: NDArray[np.bool_]) -> SeriesColumns:
        """The rows where ``mask`` is true."""
        return SeriesColumns(self.name, self.t_s[mask], _take(self.fields, mask))


def _take(fields: Mapping[str, np.ndarray], mask: NDArray[np.bool_]) -> Mapping[str, np.ndarray]:
    return MappingProxyType({k: v[mask] for k, v in fields.items()})


@dataclass(frozen=True)
class MessageColumns(SeriesColumns):
    """One MAVLink message type from a tlog. ``t_s``: UNIX seconds from the tlog record.

    Rows from every source are interleaved in file order; use :meth:`from_source`.
    """

    msgid: int
    sysid: NDArray[np.uint8]
    compid: NDArray[np.uint8]
    seq: NDArray[np.uint8]

    def where(self, mask: NDArray[np.bool_]) -> MessageColumns:
        return MessageColumns(self.name, self.t_s[mask], _take(self.fields, mask), self.msgid,
                              self.sysid[mask], self.compid[mask], self.seq[mask])

    def from_source(self, sysid: int, compid: int | None = None) -> MessageColumns:
        """Only the packets sent by ``sysid`` (and ``compid`` if given)."""
        mask = self.sysid == sysid
        if compid is not None:
            mask &= self.compid == compid
        return self.where(mask)
