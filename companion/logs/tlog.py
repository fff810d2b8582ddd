"""Telemetry-log (``.tlog``) writer: the format MAVProxy, QGroundControl and Mission Planner
write and ``pymavlink.mavutil.mavlink_connection(path)`` / MAVExplorer read.

Each record is an 8-byte big-endian unsigned µs UNIX timestamp followed by one raw
MAVLink 1 (0xFE) or MAVLink 2 (0xFD) packet, exactly as received or sent.

Edge module (file, clock, one optional flusher thread). Durability budget: a record
handed to :meth:`TlogWriter.write` reaches the kernel (so survives a SIGKILL of this
process) within ``flush_interval_s`` (default 0.1 s), or sooner once ``flush_bytes`` are
buffered; ``fsync`` decides when it is forced to the storage medium (power loss).
Write failures (disk full, read-only file system, I/O error) raise :class:`TlogWriteError`;
the records of the failed flush are dropped and counted, the file is cut back to the last
whole record, and later writes try again. A failure of the background flusher is raised
by the next :meth:`TlogWriter.write`, whose record is then dropped and counted too
(``n_records + n_records_lost`` accounts for every record handed in). The daemon uses the
writer through :class:`companion.logs.tlog_queue.AsyncTlog`, which turns these errors
into warnings: control never waits on or fails from the disk.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
import weakref
from collections.abc import Callable
from enum import Enum
from types import TracebackType

_SIGNED = 0x01


class FsyncPolicy(Enum):
    """When the writer calls ``fsync`` (survival of power loss, not just process death)."""

    NEVER = "never"  # never fsync, not even on close: the kernel writes back on its own
    INTERVAL = "interval"  # at most every ``fsync_interval_s``, from the flusher, and on close
    EVERY_FLUSH = "every_flush"  # after every flush (slow on SD cards)


class TlogWriteError(OSError):
    """Writing the tlog failed; ``records_lost`` records were dropped."""

    def __init__(self, path: str, cause: OSError, records_lost: int) -> None:
        super().__init__(cause.errno, f"tlog {path}: {cause.strerror or cause}; "
                         f"{records_lost} record(s) lost")
        self.path = path
        self.cause = cause
        self.records_lost = records_lost


def packet_length(packet: bytes | bytearray | memoryview) -> int:
    """Wire length announced by a MAVLink packet's header (ValueError if not a packet)."""
    if len(packet) < 3:
        raise ValueError(f"not a MAVLink packet: {len(packet)} bytes")
    magic = packet[0]
    if magic == 0xFE:
        return packet[1] + 8
    if magic == 0xFD:
        return packet[1] + 12 + (13 if packet[2] & _SIGNED else 0)
    raise ValueError(f"not a MAVLink packet: first byte 0x{magic:02x} (want 0xFE or 0xFD)")


def _flusher(ref: weakref.ref[TlogWriter], stop: threading.Event, period_s: float) -> None:
    while not stop.wait(period_s):
        w = ref()
        if w is None:
            return
        w._background_tick()
        del w


class TlogWriter:
    """Append ``(timestamp_us, packet)`` records to a tlog file."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        append: bool = True,
        flush_interval_s: float = 0.1,
        flush_bytes: int = 64 << 10,
        fsync: FsyncPolicy | str = FsyncPolicy.INTERVAL,
        fsync_interval_s: float = 1.0,
        background_flush: bool = True,
        clock_s: Callable[[], float] = time.time,
    ) -> None:
        if flush_interval_s <= 0 or flush_bytes < 1 or fsync_interval_s <= 0:
            raise ValueError("flush_interval_s, flush_bytes and fsync_interval_s must be > 0")
        self.path = os.fspath(path)
        self.fsync_policy = FsyncPolicy(fsync)
        self.flush_interval_s = flush_interval_s
        self.flush_bytes = flush_bytes
        self.fsync_interval_s = fsync_interval_s
        self._clock_s = clock_s
        flags = os.O_WRONLY | os.O_CREAT | (os.O_APPEND if append else os.O_TRUNC)
        try:
            self._fd = os.open(self.path, flags, 0o644)
            self._size = os.fstat(self._fd).st_size
        except OSError as exc:
            raise TlogWriteError(self.path, exc, 0) from exc
        self._lock = threading.Lock()
        self._buf = bytearray()
        self._ends: list[int] = []  # end offset in _buf of each buffered record
        self._first_buffered = 0.0  # monotonic time of the oldest buffered record
        self._last_fsync = time.monotonic()
        self._gen_written = 0  # flushes that reached the kernel
        self._gen_synced = 0  # ... of which the last fsync covered
        self._error: TlogWriteError | None = None
        self._closed = False
        self.n_records = 0
        self.n_bytes = 0
        self.n_records_lost = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if background_flush:
            self._thread = threading.Thread(
                target=_flusher, args=(weakref.ref(self), self._stop, flush_interval_s / 2),
                name=f"tlog-flush:{os.path.basename(self.path)}", daemon=True,
            )
            self._thread.start()

    # ------------------------------------------------------------------ API
    @property
    def size_bytes(self) -> int:
        """The file's size once what was written so far reaches it (flushed + buffered)."""
        return self._size + len(self._buf)

    def write(self, packet: bytes | bytearray | memoryview,
              timestamp_us: int | None = None) -> None:
        """Append one record. ``timestamp_us`` defaults to the wall clock (UNIX µs)."""
        n = packet_length(packet)
        if len(packet) != n:
            raise ValueError(f"MAVLink packet is {len(packet)} bytes but its header says {n}")
        if timestamp_us is None:
            timestamp_us = int(self._clock_s() * 1e6)
        if not 0 <= timestamp_us < 1 << 64:
            raise ValueError(f"timestamp_us out of range for a tlog: {timestamp_us}")
        with self._lock:
            if self._error is not None:  # a background flush failed: this record goes too
                self.n_records_lost += 1
                self._raise_pending()
            if self._closed:
                raise ValueError(f"write to closed TlogWriter({self.path!r})")
            now = time.monotonic()
            if not self._buf:
                self._first_buffered = now
            self._buf += timestamp_us.to_bytes(8, "big")
            self._buf += packet
            self._ends.append(len(self._buf))
            if len(self._buf) >= self.flush_bytes or now - self._first_buffered >= \
                    self.flush_interval_s:
                self._flush_locked()
                if self._fsync_due(now) and self._thread is None:  # no flusher: do it here
                    self._fsync_locked()
                self._raise_pending()

    def flush(self, fsync: bool = False) -> None:
        """Hand buffered records to the kernel now (and ``fsync`` if asked)."""
        with self._lock:
            self._raise_pending()
            if self._closed:
                return
            self._flush_locked()
            self._raise_pending()
            if fsync or self.fsync_policy is FsyncPolicy.EVERY_FLUSH:
                self._fsync_locked()
                self._raise_pending()

    def close(self) -> None:
        """Flush, fsync (unless ``NEVER``), close. Idempotent; raises a pending error."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join()
        with self._lock:
            if self._closed:
                self._raise_pending()
                return
            self._flush_locked()
            if self.fsync_policy is not FsyncPolicy.NEVER:
                self._fsync_locked()
            self._closed = True
            try:
                os.close(self._fd)
            except OSError as exc:
                if self._error is None:
                    self._error = TlogWriteError(self.path, exc, 0)
            self._raise_pending()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        if et is None:
            self.close()
        else:  # do not mask the caller's exception with a write error
            with contextlib.suppress(TlogWriteError):
                self.close()

    # ------------------------------------------------------------ internals
    def _raise_pending(self) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def _flush_locked(self) -> None:
        if not self._buf or self._closed:
            return
        data = memoryview(bytes(self._buf))
        ends = self._ends
        self._buf = bytearray()
        self._ends = []
        written = 0
        try:
            while written < len(data):
                written += os.write(self._fd, data[written:])
        except OSError as exc:
            keep = max((e for e in ends if e <= written), default=0)
            lost = sum(1 for e in ends if e > keep)
            if written > keep:  # a partial record reached the file: cut it off, and
                # (without O_APPEND) move the offset back, else the next write leaves a
                # hole of zeros where the partial record was
                with contextlib.suppress(OSError):
                    os.ftruncate(self._fd, self._size + keep)
                    os.lseek(self._fd, self._size + keep, os.SEEK_SET)
            self._size += keep
            self.n_records += len(ends) - lost
            self.n_bytes += keep
            self.n_records_lost += lost
            self._error = TlogWriteError(self.path, exc, lost)
            return
        self._size += written
        self.n_records += len(ends)
        self.n_bytes += written
        self._gen_written += 1

    def _fsync_locked(self) -> None:
        if self._gen_synced == self._gen_written or self._closed:
            return
        try:
            os.fsync(self._fd)
        except OSError as exc:
            self._error = TlogWriteError(self.path, exc, 0)
        self._gen_synced = self._gen_written
        self._last_fsync = time.monotonic()

    def _fsync_due(self, now: float) -> bool:
        return self.fsync_policy is FsyncPolicy.EVERY_FLUSH or (
            self.fsync_policy is FsyncPolicy.INTERVAL
            and now - self._last_fsync >= self.fsync_interval_s)

    def __del__(self) -> None:  # a writer dropped without close(): keep what we can
        if not getattr(self, "_closed", True):
            with contextlib.suppress(Exception):
                self.close()

    def _background_tick(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._flush_locked()
            due = self._fsync_due(time.monotonic())
            fd, gen = self._fd, self._gen_written
            due = due and gen != self._gen_synced
        if due:  # fsync outside the lock: writers never wait for the medium
            try:
                os.fsync(fd)
            except OSError as exc:
                with self._lock:
                    if self._error is None and not self._closed:
                        self._error = TlogWriteError(self.path, exc, 0)
            with self._lock:
                self._gen_synced = max(self._gen_synced, gen)
                self._last_fsync = time.monotonic()
