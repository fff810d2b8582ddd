"""MJPEG over HTTP for the emulated camera (edge: sockets and threads).

``GET /stream.mjpg`` answers ``multipart/x-mixed-replace; boundary=ibvsframe``; each part
is one JPEG with headers ``Content-Type: image/jpeg``, ``Content-Length``,
``X-Frame-Seq`` (frame counter) and ``X-Timestamp-Us`` (capture time, mid-exposure, in
the autopilot's ``time_boot`` clock, microseconds). ``GET /snapshot.jpg`` returns the
newest frame once, with the same two headers. See ``docs/camera_timestamps.md``.

Every client gets the newest frame: ``publish`` only swaps a reference under a lock and
wakes the client threads, so it never waits on a socket. A client that reads slower than
frames are published simply skips frames; a stalled one is dropped after ``send_timeout_s``.
"""

from __future__ import annotations

import contextlib
import http.server
import socket
import threading
from dataclasses import dataclass
from types import TracebackType

import cv2
import numpy as np
from numpy.typing import NDArray

BOUNDARY = "ibvsframe"
STREAM_PATH = "/stream.mjpg"
SNAPSHOT_PATH = "/snapshot.jpg"


def encode_jpeg(image: NDArray[np.uint8], quality: int = 85) -> bytes:
    """JPEG bytes of a uint8 grayscale (h, w) or BGR (h, w, 3) image."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise ValueError(f"image must be a uint8 numpy array, got "
                         f"{getattr(image, 'dtype', type(image).__name__)}")
    if image.size == 0 or not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise ValueError(f"image must be (h, w) or (h, w, 3) and non-empty, got {image.shape}")
    if not 1 <= int(quality) <= 100:
        raise ValueError(f"JPEG quality must be in 1..100, got {quality}")
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("cv2.imencode failed")
    return buf.tobytes()


@dataclass(frozen=True)
class _Frame:
    jpeg: bytes
    seq: int
    time_boot_us: int


def _part(f: _Frame, ts_header: str) -> bytes:
    head = (f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(f.jpeg)}\r\n"
            f"X-Frame-Seq: {f.seq}\r\n{ts_header}: {f.time_boot_us}\r\n\r\n")
    return b"".join((head.encode("ascii"), f.jpeg, b"\r\n"))


class MjpegServer:
    """Threaded MJPEG server; ``port=0`` picks a free port (see :attr:`url`).
    ``timestamp_header`` names the capture-time header (as other cameras name it)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0,
                 send_timeout_s: float = 5.0, timestamp_header: str = "X-Timestamp-Us") -> None:
        if not timestamp_header.replace("-", "").isalnum():
            raise ValueError(f"timestamp_header {timestamp_header!r} is not a header name")
        self.timestamp_header = timestamp_header
        self._host, self._port = host, int(port)
        self._send_timeout_s = float(send_timeout_s)
        self._cond = threading.Condition()
        self._frame: _Frame | None = None
        self._stopping = False
        self._httpd: http.server.ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._clients: set[socket.socket] = set()
        self._client_threads: set[threading.Thread] = set()
        self.frames_sent = 0  # parts written, all clients together

    # --- lifecycle -----------------------------------------------------------------
    def start(self) -> MjpegServer:
        if self._httpd is not None:
            raise RuntimeError("MjpegServer already started")
        self._httpd = http.server.ThreadingHTTPServer((self._host, self._port),
                                                      self._handler_class())
        self._httpd.daemon_threads = True
        self._port = self._httpd.server_address[1]
        self._thread = threading.Thread(target=self._httpd.serve_forever,
                                        kwargs={"poll_interval": 0.1},
                                        name=f"mjpeg-{self._port}", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Close every client, stop serving, join the threads. Idempotent."""
        if self._httpd is None:
            return
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
            clients = list(self._clients)
        for s in clients:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
        self._httpd.shutdown()
        self._httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout_s)
        for t in list(self._client_threads):
            t.join(timeout_s)
        self._httpd = None

    def __enter__(self) -> MjpegServer:
        return self.start() if self._httpd is None else self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    @property
    def url(self) -> str:
        """``http://host:port/stream.mjpg``."""
        if self._httpd is None:
            raise RuntimeError("MjpegServer not started")
        return f"http://{self._host}:{self._port}{STREAM_PATH}"

    @property
    def snapshot_url(self) -> str:
        return self.url.replace(STREAM_PATH, SNAPSHOT_PATH)

    @property
    def n_clients(self) -> int:
        with self._cond:
            return len(self._clients)

    # --- publishing ------------------------------------------------------------------
    def publish(self, jpeg: bytes, seq: int, time_boot_us: int) -> None:
        """Make ``jpeg`` the newest frame. Never blocks on clients."""
        if not isinstance(jpeg, bytes | bytearray | memoryview) or len(jpeg) < 4 or \
                bytes(jpeg[:2]) != b"\xff\xd8":
            raise ValueError("publish() needs JPEG bytes (starting with FF D8)")
        if int(seq) < 0 or int(time_boot_us) < 0:
            raise ValueError(f"seq and time_boot_us must be >= 0, got {seq}, {time_boot_us}")
        frame = _Frame(bytes(jpeg), int(seq), int(time_boot_us))
        with self._cond:
            self._frame = frame
            self._cond.notify_all()

    def _next(self, last: _Frame | None) -> _Frame | None:
        """Block until a frame newer than ``last`` exists (None when stopping)."""
        with self._cond:
            while not self._stopping and (self._frame is None or self._frame is last):
                self._cond.wait(0.25)
            return None if self._stopping else self._frame

    # --- HTTP --------------------------------------------------------------------------
    def _handler_class(self) -> type[http.server.BaseHTTPRequestHandler]:
        server = self

        class Handler(http.server.BaseHTTPRequestHandler):
            timeout = server._send_timeout_s

            def log_message(self, format: str, *args: object) -> None:
                pass

            def do_GET(self) -> None:
                path = self.path.split("?", 1)[0]
                if path == STREAM_PATH:
                    server._serve_stream(self)
                elif path == SNAPSHOT_PATH:
                    server._serve_snapshot(self)
                else:
                    self.send_error(404, f"try {STREAM_PATH} or {SNAPSHOT_PATH}")

        return Handler

    def _serve_snapshot(self, h: http.server.BaseHTTPRequestHandler) -> None:
        with self._cond:
            f = self._frame
        if f is None:
            h.send_error(503, "no frame published yet")
            return
        h.send_response(200)
        for k, v in (("Content-Type", "image/jpeg"), ("Content-Length", str(len(f.jpeg))),
                     ("X-Frame-Seq", str(f.seq)), (self.timestamp_header, str(f.time_boot_us)),
                     ("Cache-Control", "no-cache")):
            h.send_header(k, v)
        h.end_headers()
        h.wfile.write(f.jpeg)

    def _serve_stream(self, h: http.server.BaseHTTPRequestHandler) -> None:
        sock = h.connection
        with self._cond:
            if self._stopping:
                return
            self._clients.add(sock)
            self._client_threads.add(threading.current_thread())
        try:
            h.send_response(200)
            h.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
            h.send_header("Cache-Control", "no-cache, no-store")
            h.send_header("Pragma", "no-cache")
            h.send_header("Connection", "close")
            h.end_headers()
            h.wfile.flush()
            last: _Frame | None = None
            while True:
                f = self._next(last)
                if f is None:
                    break
                h.wfile.write(_part(f, self.timestamp_header))
                last = f
                with self._cond:
                    self.frames_sent += 1
        except OSError:  # client went away, or stalled past the timeout
            pass
        finally:
            h.close_connection = True
            with self._cond:
                self._clients.discard(sock)
                self._client_threads.discard(threading.current_thread())
