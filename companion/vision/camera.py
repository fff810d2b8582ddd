"""Camera reader (edge: threads, sockets, OpenCV capture).

A reader thread pulls frames as fast as the source gives them and keeps only the newest,
so latency never grows: the consumer's ``process`` callback (e.g. detection + bearings)
runs in the reader thread on the newest frame only, and :meth:`CameraReader.latest`
returns its newest result.

Sources (:func:`open_camera`):

- ``http://...`` MJPEG: :class:`companion.vision.mjpeg_client.MjpegClient`, which keeps
  the per-part ``X-Frame-Seq`` / timestamp headers (``timestamp_headers``) (capture time in the
  autopilot's ``time_boot`` clock); only the newest buffered part is decoded.
- a V4L2 device (``/dev/video0`` or an index), a GStreamer pipeline (``gst:...``), an
  RTSP stream or a video file: :mod:`companion.vision.capture` (OpenCV, with open/read
  time-outs; a V4L2 frame carries the driver's capture time).

A missing camera or a wrong URL is a :class:`CameraError` within ``open_timeout_s``; a
source that stops delivering sets :attr:`CameraReader.error` after ``read_timeout_s``.
One bad MJPEG part (not a JPEG, undecodable, bad headers) is not an error of the
source: it is delivered as a frame with an empty image and a ``problem`` (the
processor's "target not seen" reason), and the reader goes on with the next part. Any
other exception (of the source or of the ``process`` callback) ends the reader with
:attr:`CameraReader.error` set, never a silent thread death.
"""

from __future__ import annotations

import contextlib
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import cv2
import numpy as np
from numpy.typing import NDArray

from companion.vision.capture import CaptureError, CaptureSettings, CvCapture, source_kind
from companion.vision.mjpeg_client import (
    DEFAULT_TIMESTAMP_HEADERS,
    MjpegClient,
    MjpegFrame,
    MjpegPartError,
    MjpegProtocolError,
)

R = TypeVar("R")
MAX_DRAIN_READS = 64  # socket reads (<= 64 KiB each) skimmed per frame for the newest part


class CameraError(RuntimeError):
    """The camera cannot be opened or stopped delivering frames."""


@dataclass(frozen=True, eq=False)
class CameraFrame:
    seq: int  # the source's sequence number, else a local count
    image: NDArray[np.uint8]
    capture_time_boot_us: int | None  # from the stream's headers, if any
    rx_monotonic_s: float  # local receive time
    problem: str = ""  # why this frame is unusable (then ``image`` is empty); "" = fine
    # the driver's capture time on the local monotonic clock (V4L2), if plausible
    capture_monotonic_s: float | None = None


class _Source:
    close_while_reading = True  # close() may run while read() blocks in another thread

    def read(self) -> CameraFrame:  # pragma: no cover - interface
        raise NotImplementedError

    def describe(self) -> str:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - interface
        raise NotImplementedError


class _MjpegSource(_Source):
    """MJPEG over HTTP with headers; drains the socket and decodes only the newest part."""

    def __init__(self, url: str, open_timeout_s: float, read_timeout_s: float,
                 timestamp_headers: tuple[str, ...] = DEFAULT_TIMESTAMP_HEADERS) -> None:
        try:
            self._c = MjpegClient(url, timeout_s=open_timeout_s,
                                  timestamp_headers=timestamp_headers)
        except (OSError, MjpegProtocolError, ValueError) as exc:
            raise CameraError(f"cannot open camera {url!r}: {exc}") from None
        self._c._sock.settimeout(read_timeout_s)
        self._n = 0
        self.url = url
        self.timestamp_headers = timestamp_headers

    def describe(self) -> str:
        return (f"MJPEG over HTTP; capture time from the part headers "
                f"({' / '.join(self.timestamp_headers)}) when present, else receive - "
                "camera.latency_s")

    def read(self) -> CameraFrame:
        c = self._c
        try:
            for _ in range(MAX_DRAIN_READS):  # drain what is buffered, boundedly: a source
                r, _, _ = select.select([c._sock], [], [], 0.0)  # faster than us must not
                if not r:  # starve the reader nor grow the queue without end
                    break
                c._feed(c._recv())
                if len(c._pending) > 1:
                    del c._pending[:-1]
            if len(c._pending) > 1:
                del c._pending[:-1]
            f: MjpegFrame = c.read()
        except MjpegPartError as exc:  # this part only: a frame that says why
            self._n += 1
            return CameraFrame(self._n, np.zeros((0, 0), np.uint8), None, time.monotonic(),
                               str(exc))
        except (TimeoutError, OSError, ValueError) as exc:  # ValueError: socket closed
            raise CameraError(f"camera {self.url!r}: no frame ({exc})") from None
        except (EOFError, MjpegProtocolError) as exc:
            raise CameraError(f"camera {self.url!r}: {exc}") from None
        self._n += 1
        return CameraFrame(f.seq if f.seq is not None else self._n, f.image, f.time_boot_us,
                           f.rx_monotonic_ns * 1e-9)

    def close(self) -> None:
        self._c.close()


class _CvSource(_Source):
    """A V4L2 device, a GStreamer pipeline, an RTSP stream or a file
    (:mod:`companion.vision.capture`)."""

    close_while_reading = False  # cv2.VideoCapture.release under a read: a segfault

    def __init__(self, source: str, open_timeout_s: float, read_timeout_s: float,
                 settings: CaptureSettings | None = None) -> None:
        try:
            self.cap = CvCapture(source, open_timeout_s, read_timeout_s, settings)
        except CaptureError as exc:
            raise CameraError(str(exc)) from None
        self._n = 0

    def describe(self) -> str:
        c = self.cap
        if c.kind == "v4l2":
            return (f"V4L2 {c.note}; capture time from the driver's buffer timestamps "
                    "where plausible, else receive - camera.latency_s")
        what = "GStreamer pipeline" if c.kind == "gstreamer" else "FFmpeg (stream or file)"
        return f"{what}; no capture time: stamped receive - camera.latency_s (measure it)"

    def read(self) -> CameraFrame:
        try:
            img, rx, cap_s = self.cap.read()
        except CaptureError as exc:
            raise CameraError(str(exc)) from None
        self._n += 1
        return CameraFrame(self._n, img, None, rx, capture_monotonic_s=cap_s)

    def close(self) -> None:
        self.cap.close()


class CameraReader(Generic[R]):
    """Reader thread: newest frame -> ``process(frame)`` -> newest result."""

    def __init__(self, source: _Source, process: Callable[[CameraFrame], R],
                 read_timeout_s: float) -> None:
        self._src = source
        self._process = process
        self.read_timeout_s = read_timeout_s
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._latest: R | None = None
        self._count = 0
        self.error: str | None = None
        self.frames = 0
        self._stop = threading.Event()
        # one byte per result: a select() on wake_fd returns as soon as a frame is ready
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._th = threading.Thread(target=self._run, name="camera", daemon=True)
        self._th.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self._src.read()
                res = self._process(frame)
            except Exception as exc:  # reported below, never a silent thread death
                if not self._stop.is_set():
                    with self._cond:
                        self.error = str(exc) if isinstance(exc, CameraError | cv2.error) \
                            else f"camera reader failed: {type(exc).__name__}: {exc}"
                        self._cond.notify_all()
                return
            with self._cond:
                self._latest = res
                self._count += 1
                self.frames += 1
                self._cond.notify_all()
            with contextlib.suppress(OSError):  # full: the reader is already awake
                self._wake_w.send(b"\0")

    @property
    def wake_fd(self) -> int:
        """Readable when a new result is ready (call :meth:`clear_wake` after select)."""
        return self._wake_r.fileno()

    def clear_wake(self) -> None:
        with contextlib.suppress(OSError):
            while self._wake_r.recv(4096):
                pass

    def latest(self) -> tuple[int, R | None]:
        """``(count, newest result)``; ``count`` grows by one per processed frame."""
        with self._lock:
            return self._count, self._latest

    def describe(self) -> str:
        """The source and how its frames are stamped (one line for the log)."""
        return self._src.describe()

    def wait_first(self, timeout_s: float) -> R:
        with self._cond:
            self._cond.wait_for(lambda: self._latest is not None or self.error is not None,
                                timeout_s)
            if self._latest is not None:
                return self._latest
            raise CameraError(self.error or f"no frame within {timeout_s:.1f} s")

    def close(self) -> None:
        """Stop the reader and release the source. An MJPEG socket is closed first (that
        ends a blocked read at once); an OpenCV capture only after its reader stopped
        (releasing it under a running ``read`` is a use-after-free: a segfault), within
        the read timeout, else left to the process's exit."""
        self._stop.set()
        if self._src.close_while_reading:
            self._src.close()
            self._th.join(2.0)
        else:
            self._th.join(self.read_timeout_s + 2.0)
            if not self._th.is_alive():
                self._src.close()
        self._wake_r.close()
        self._wake_w.close()


def open_source(source: str, open_timeout_s: float = 5.0, read_timeout_s: float = 2.0,
                timestamp_headers: tuple[str, ...] = DEFAULT_TIMESTAMP_HEADERS,
                settings: CaptureSettings | None = None) -> _Source:
    if source_kind(source) == "mjpeg":
        return _MjpegSource(source, open_timeout_s, read_timeout_s, timestamp_headers)
    return _CvSource(source, open_timeout_s, read_timeout_s, settings)


def open_camera(source: str, process: Callable[[CameraFrame], R], open_timeout_s: float = 5.0,
                read_timeout_s: float = 2.0,
                timestamp_headers: tuple[str, ...] = DEFAULT_TIMESTAMP_HEADERS,
                settings: CaptureSettings | None = None) -> CameraReader[R]:
    """Open ``source`` and start its reader thread; ``timestamp_headers`` name the MJPEG
    part headers read as the capture time (first present wins); ``settings``: what to ask
    a V4L2 device for, and RTSP's transport."""
    return CameraReader(open_source(source, open_timeout_s, read_timeout_s,
                                    timestamp_headers, settings), process, read_timeout_s)
