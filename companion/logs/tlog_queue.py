"""The daemon's tlog behind a queue and a thread (edge: file, thread): the control thread
only appends to a deque, so it never waits on the disk and never sees a disk error.

- The file is opened by the thread, so a slow or failing open does not hold up the
  start. If it cannot be opened (read-only file system, missing directory, ...) the
  records are dropped and counted and the open is retried every ``retry_open_s``.
- A write error (disk full, read-only or failing file system) drops the records of the
  failed flush (counted by :class:`~companion.logs.tlog.TlogWriter`); later writes try
  again, so logging resumes by itself when the disk does.
- A stalled disk grows the queue, bounded by ``max_queued`` records; beyond that
  records are dropped and counted.
- Problems become one-line texts naming the file and the cause, handed to
  ``on_problem`` *on the caller's thread*, from inside :meth:`AsyncTlog.write`, so the
  daemon can print them and send them as STATUSTEXT from its control thread: the first
  failure, a reminder every ``report_every_s`` while it lasts, and the recovery.
  ``on_problem`` returns False to keep a text for later (e.g. until the link is up).
- :meth:`AsyncTlog.close` waits at most ``close_timeout_s`` for the thread to hand the
  last records to the kernel and close the file, and returns the texts not delivered.

Bounded loss on SIGKILL: the thread drains the queue every 20 ms (at once when 64
records wait) and the writer hands its buffer to the kernel within its
``flush_interval_s``.

A size cap (``max_bytes``, issue 14): when the file reaches it, the thread closes it,
calls ``rollover`` (which moves it aside: ``companion.tlog`` -> ``companion.1.tlog``,
companion.logs.tlog_rotate), opens a new file at the same path and writes the
**header** records into it first (:meth:`AsyncTlog.write_header`: the session's config
record), so every part of a long session replays on its own. No record is lost or
split; a part ends at the first record that reaches the cap.
"""

from __future__ import annotations

import errno
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from companion.logs.tlog import TlogWriteError, TlogWriter

ProblemHook = Callable[[str], bool]


def describe_os_error(exc: BaseException) -> str:
    """``No space left on device (ENOSPC)`` for an OSError (or a TlogWriteError's cause)."""
    cause = getattr(exc, "cause", None) or exc
    if isinstance(cause, OSError) and cause.errno is not None:
        name = errno.errorcode.get(cause.errno, str(cause.errno))
        return f"{cause.strerror or os.strerror(cause.errno)} ({name})"
    return str(cause)


class AsyncTlog:
    """A :class:`TlogWriter` behind a queue and a thread (see the module doc).

    Give either an open ``writer`` or an ``opener`` (called on the thread; see
    :meth:`open`)."""

    def __init__(self, writer: TlogWriter | None = None, max_queued: int = 200_000, *,
                 opener: Callable[[], TlogWriter] | None = None, path: str = "",
                 on_problem: ProblemHook | None = None, retry_open_s: float = 5.0,
                 report_every_s: float = 10.0, close_timeout_s: float = 5.0,
                 clock_s: Callable[[], float] = time.monotonic, max_bytes: int = 0,
                 rollover: Callable[[], list[str]] | None = None) -> None:
        if writer is None and opener is None:
            raise ValueError("AsyncTlog needs a writer or an opener")
        self.writer = writer
        self.path = writer.path if writer is not None else path
        self.on_problem = on_problem
        self.max_queued = max_queued
        self.retry_open_s = retry_open_s
        self.report_every_s = report_every_s
        self.close_timeout_s = close_timeout_s
        self.dropped = 0  # queue full (the disk does not keep up)
        self.dropped_unopened = 0  # no file (it could not be opened)
        self.bad_packets = 0
        self.n_errors = 0  # write / open errors seen
        self._opener = opener
        self._clock_s = clock_s
        if max_bytes < 0 or (max_bytes and (opener is None or rollover is None)):
            raise ValueError("max_bytes needs an opener and a rollover (and >= 0)")
        self.max_bytes = max_bytes
        self._rollover = rollover
        self._header: list[tuple[bytes, int]] = []
        self.rollovers = 0
        self._q: deque[tuple[bytes, int]] = deque()
        self._problems: deque[str] = deque()
        self._delivering = False
        self._queue_full_said = -1.0e9
        self._failing: str | None = None  # the current write failure
        self._fail_ok = 0  # writer.n_records when it began
        self._last_error_s = 0.0
        self._next_report_s = 0.0
        self._next_open_s = 0.0
        self._open_failed = False
        self._wake = threading.Event()
        self._stop = False
        self._th = threading.Thread(target=self._run, name="tlog-queue", daemon=True)
        self._th.start()

    @classmethod
    def open(cls, path: str | os.PathLike[str], *, on_problem: ProblemHook | None = None,
             max_queued: int = 200_000, max_bytes: int = 0,
             rollover: Callable[[], list[str]] | None = None,
             **writer_kw: Any) -> AsyncTlog:
        """Open ``TlogWriter(path, **writer_kw)`` on the thread; never raises for the file.
        With ``max_bytes``, a full file is moved aside by ``rollover`` and a new one begun
        (``append`` is then off for the new parts: each starts empty)."""
        p = os.fspath(path)
        return cls(opener=lambda: TlogWriter(p, **writer_kw), path=p, on_problem=on_problem,
                   max_queued=max_queued, max_bytes=max_bytes, rollover=rollover)

    @property
    def records_lost(self) -> int:
        w = self.writer
        return self.dropped + self.dropped_unopened + (w.n_records_lost if w else 0)

    # ------------------------------------------------------- the caller's thread
    def write(self, packet: bytes, timestamp_us: int) -> None:
        if len(self._q) >= self.max_queued:
            self.dropped += 1
            now = self._clock_s()
            if now - self._queue_full_said >= self.report_every_s:
                self._queue_full_said = now
                self._problems.append(
                    f"tlog {self.path}: the disk does not keep up ({self.max_queued} records "
                    f"queued): {self.dropped} records dropped so far, control continues")
        else:
            self._q.append((packet, timestamp_us))
            if len(self._q) >= 64:
                self._wake.set()
        if self._problems and self.on_problem is not None and not self._delivering:
            self._deliver()

    def write_header(self, packet: bytes, timestamp_us: int) -> None:
        """:meth:`write` ``packet`` now, and again first in every later part of a capped
        log (the session's config record)."""
        self._header.append((packet, timestamp_us))
        self._q.append((packet, timestamp_us))
        self._wake.set()

    def _deliver(self) -> None:
        assert self.on_problem is not None
        self._delivering = True  # the hook may write (a STATUSTEXT): no recursion
        try:
            while self._problems:
                try:
                    ok = self.on_problem(self._problems[0])
                except Exception:  # a failing report must never stop the caller
                    ok = True
                if not ok:
                    return
                self._problems.popleft()
        finally:
            self._delivering = False

    def close(self) -> list[str]:
        """Stop the thread (it drains, flushes and closes the file) within
        ``close_timeout_s``; returns the problem texts not delivered."""
        self._stop = True
        self._wake.set()
        self._th.join(self.close_timeout_s)
        out = list(self._problems)
        self._problems.clear()
        if self._th.is_alive():
            out.append(f"tlog {self.path}: the disk did not take the last records within "
                       f"{self.close_timeout_s:g} s; left behind")
        return out

    # ------------------------------------------------------------- the thread
    def _post(self, text: str) -> None:
        self._problems.append(text)

    def _run(self) -> None:
        while True:
            stop = self._stop
            if self.writer is None and self._clock_s() >= self._next_open_s:
                self._try_open()
            self._drain()
            if stop:
                break
            self._wake.wait(0.02)
            self._wake.clear()
        self._finish()

    def _try_open(self) -> None:
        assert self._opener is not None
        try:
            w = self._opener()
        except OSError as exc:  # TlogWriteError included
            self.n_errors += 1
            self._next_open_s = self._clock_s() + self.retry_open_s
            if not self._open_failed:
                self._open_failed = True
                self._post(f"tlog {self.path} cannot be opened: {describe_os_error(exc)}; "
                           f"flying without a flight log (retrying every "
                           f"{self.retry_open_s:g} s), control continues")
            return
        self.writer = w
        if self._open_failed:
            self._post(f"tlog {self.path} opened at last; {self.dropped_unopened} records "
                       "before it were lost")

    def _drain(self) -> None:
        w = self.writer
        while self._q:
            pkt, ts = self._q.popleft()
            if w is None:
                self.dropped_unopened += 1
                continue
            try:
                w.write(pkt, ts)
            except OSError as exc:  # TlogWriteError: the records of a flush are lost
                self._failed(exc)
            except ValueError:  # a malformed packet, or the writer closed
                self.bad_packets += 1
            if self.max_bytes and w is not None and w.size_bytes >= self.max_bytes:
                w = self._roll(w)
        if w is not None and self._failing is not None and w.n_records > self._fail_ok \
                and self._clock_s() - self._last_error_s >= 1.0:
            self._post(f"tlog {self.path} writing again; {self.records_lost} records "
                       f"lost while it failed ({self._failing})")
            self._failing = None

    def _roll(self, w: TlogWriter) -> TlogWriter | None:
        """The file reached ``max_bytes``: move it aside (still open: what it buffers
        lands in the moved file), close it, begin the next part with the header records.
        Returns the writer to go on with (None: the new part could not be opened, retried
        as at the start). If it cannot be moved, it grows on (said once)."""
        assert self._rollover is not None
        try:
            notes = self._rollover()
        except OSError as exc:
            self.n_errors += 1
            self._post(f"tlog {self.path} reached {self.max_bytes / 1e6:g} MB but cannot be "
                       f"moved aside ({describe_os_error(exc)}): it grows on, uncapped")
            self.max_bytes = 0
            return w
        try:
            w.close()
        except TlogWriteError as exc:
            self._failed(exc)
        self.writer = None
        self.rollovers += 1
        self._post(f"tlog {self.path} reached {self.max_bytes / 1e6:g} MB: continued in a new "
                   f"file (part {self.rollovers + 1}; the earlier parts are numbered)")
        for n in notes:
            self._post(f"tlog: {n}")
        self._try_open()
        if self.writer is not None:
            for pkt, ts in self._header:
                try:
                    self.writer.write(pkt, ts)
                except OSError as exc:
                    self._failed(exc)
        return self.writer

    def _failed(self, exc: OSError) -> None:
        now = self._clock_s()
        self.n_errors += 1
        self._last_error_s = now
        why = describe_os_error(exc)
        if self._failing is None:
            self._failing = why
            self._fail_ok = self.writer.n_records if self.writer is not None else 0
            self._next_report_s = now + self.report_every_s
            self._post(f"tlog {self.path}: {why}: flight-log records are being dropped, "
                       "control continues")
        elif now >= self._next_report_s:
            self._next_report_s = now + self.report_every_s
            self._post(f"tlog {self.path} still failing ({why}): {self.records_lost} "
                       "records lost so far")

    def _finish(self) -> None:
        w = self.writer
        if w is not None:
            try:
                w.close()
            except TlogWriteError as exc:
                self._failed(exc)
        if self.n_errors and self.records_lost:
            self._post(f"tlog {self.path}: {self.records_lost} records lost in all "
                       f"({self.n_errors} errors)")
