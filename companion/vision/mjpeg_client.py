"""Reader of an MJPEG-over-HTTP stream that keeps the per-part headers (edge: socket).

``cv2.VideoCapture`` decodes MJPEG streams but drops the part headers; this reader keeps
``X-Frame-Seq`` and the capture time in the autopilot's ``time_boot`` clock
(``X-Timestamp-Us`` or ``X-Time-Boot-Us`` by default; the names are configurable, see
``docs/camera_timestamps.md``), so the daemon knows when each frame was
exposed. Streams without those headers still work (the fields are ``None``).

A bad part (not a JPEG, undecodable, empty, malformed headers or header values) is a
:class:`MjpegPartError` for that part only: the stream goes on with the next one. A
stream that cannot be followed (no boundary, oversized headers or parts, a bad
Content-Length) is a :class:`MjpegProtocolError`.

:class:`MjpegPartParser` is the pure part: bytes in, parts out. :class:`MjpegClient` is
the socket around it.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass
from types import TracebackType
from urllib.parse import urlsplit

import cv2
import numpy as np
from numpy.typing import NDArray

MAX_HEADER_BYTES = 16 * 1024
#: part headers read as the capture time (autopilot ``time_boot``, microseconds), first
#: present wins; ``camera.timestamp_headers`` in the daemon's config overrides it
DEFAULT_TIMESTAMP_HEADERS: tuple[str, ...] = ("X-Timestamp-Us", "X-Time-Boot-Us")


class MjpegProtocolError(RuntimeError):
    """The server's bytes are not the MJPEG stream they claim to be."""


class MjpegPartError(MjpegProtocolError):
    """One part is unusable (the stream itself goes on)."""


@dataclass(frozen=True)
class MjpegPart:
    headers: dict[str, str]  # lower-case names
    body: bytes
    problem: str = ""  # why the part's headers are unusable ("" = fine)

    def int_header(self, name: str) -> int | None:
        v = self.headers.get(name.lower())
        if v is None:
            return None
        try:
            return int(v.strip())
        except ValueError:
            raise MjpegPartError(f"part header {name}: {v!r} is not an integer") from None


@dataclass(frozen=True, eq=False)
class MjpegFrame:
    """One decoded frame: ``seq`` / ``time_boot_us`` from the part headers (``None`` if the
    server does not send them) and the local receive time ``rx_monotonic_ns``."""

    seq: int | None
    time_boot_us: int | None
    image: NDArray[np.uint8]
    rx_monotonic_ns: int


def _headers(block: bytes) -> dict[str, str]:
    out: dict[str, str] = {}
    for line in block.decode("latin-1").split("\r\n"):
        if not line:
            continue
        if ":" not in line:
            raise MjpegProtocolError(f"malformed header line {line!r}")
        k, v = line.split(":", 1)
        out[k.strip().lower()] = v.strip()
    return out


class MjpegPartParser:
    """Incremental multipart parser: :meth:`feed` bytes, get complete parts back."""

    def __init__(self, boundary: str, max_part_bytes: int = 32 * 1024 * 1024) -> None:
        b = boundary.strip().strip('"')
        if not b:
            raise MjpegProtocolError("empty multipart boundary")
        # the delimiter is "--" + boundary; some servers already put "--" in the parameter
        self._delims = [b"--" + b.encode("latin-1")]
        if b.startswith("--"):
            self._delims.append(b.encode("latin-1"))
        self._buf = bytearray()
        self._max = max_part_bytes
        self._state = "seek"
        self._headers: dict[str, str] = {}
        self._problem = ""

    def _find_delim(self, start: int = 0) -> tuple[int, int]:
        hits = [(self._buf.find(d, start), len(d)) for d in self._delims]
        hits = [h for h in hits if h[0] >= 0]
        return min(hits) if hits else (-1, 0)

    def feed(self, data: bytes) -> list[MjpegPart]:
        self._buf += data
        parts: list[MjpegPart] = []
        while True:
            if self._state == "seek":
                i, n = self._find_delim()
                if i < 0:
                    if len(self._buf) > self._max:
                        raise MjpegProtocolError("no multipart boundary in the stream")
                    return parts
                eol = self._buf.find(b"\r\n", i + n)
                if eol < 0:
                    return parts
                del self._buf[: eol + 2]
                self._state = "headers"
            elif self._state == "headers":
                if self._buf.startswith(b"\r\n"):  # part without headers
                    end = -2
                else:
                    end = self._buf.find(b"\r\n\r\n")
                    if end < 0:
                        if len(self._buf) <= MAX_HEADER_BYTES:
                            return parts
                        raise MjpegProtocolError("part headers longer than 16 KiB")
                try:
                    self._headers, self._problem = _headers(bytes(self._buf[: max(end, 0)])), ""
                except MjpegProtocolError as exc:  # this part only: skip to the next boundary
                    self._headers, self._problem = {}, str(exc)
                del self._buf[: end + 4]
                self._state = "body"
            else:
                clen = self._headers.get("content-length")
                if clen is not None:
                    try:
                        n_body = int(clen)
                    except ValueError:
                        raise MjpegProtocolError(f"Content-Length {clen!r}") from None
                    if not 0 <= n_body <= self._max:
                        raise MjpegProtocolError(f"Content-Length {n_body} out of range")
                    if len(self._buf) < n_body:
                        return parts
                    body = bytes(self._buf[:n_body])
                    del self._buf[:n_body]
                else:
                    i, _ = self._find_delim()
                    if i < 0:
                        if len(self._buf) > self._max:
                            raise MjpegProtocolError("part larger than max_part_bytes")
                        return parts
                    body = bytes(self._buf[:i]).removesuffix(b"\r\n")
                    del self._buf[:i]
                parts.append(MjpegPart(self._headers, body, self._problem))
                self._state = "seek"


class MjpegClient:
    """Blocking reader of ``http://host:port/path`` MJPEG; iterate for :class:`MjpegFrame`.

    ``timeout_s`` bounds connecting and each socket read (``TimeoutError`` if no bytes
    arrive for that long). ``grayscale`` decodes to (h, w), otherwise BGR (h, w, 3).
    ``timestamp_headers``: the part headers that carry the capture time, in order of
    preference (the first one a part has is used).
    """

    def __init__(self, url: str, timeout_s: float = 5.0, grayscale: bool = True,
                 timestamp_headers: tuple[str, ...] = DEFAULT_TIMESTAMP_HEADERS) -> None:
        u = urlsplit(url)
        if u.scheme != "http" or not u.hostname:
            raise ValueError(f"MJPEG url must be http://host[:port]/path, got {url!r}")
        if not timestamp_headers:
            raise ValueError("timestamp_headers must name at least one header")
        self.url = url
        self.timestamp_headers = tuple(timestamp_headers)  # as configured, for messages
        self._flags = cv2.IMREAD_GRAYSCALE if grayscale else cv2.IMREAD_COLOR
        self._sock = socket.create_connection((u.hostname, u.port or 80), timeout=timeout_s)
        try:
            path = (u.path or "/") + (f"?{u.query}" if u.query else "")
            self._sock.sendall(f"GET {path} HTTP/1.0\r\nHost: {u.netloc}\r\n"
                               "Accept: multipart/x-mixed-replace\r\n\r\n".encode("latin-1"))
            self._parser, rest = self._read_response_head()
            self._pending: list[tuple[MjpegPart, int]] = []
            self._feed(rest)
        except BaseException:
            self._sock.close()
            raise

    def _recv(self) -> bytes:
        data = self._sock.recv(65536)
        if not data:
            raise EOFError(f"MJPEG stream {self.url} closed by the server")
        return data

    def _read_response_head(self) -> tuple[MjpegPartParser, bytes]:
        buf = b""
        while b"\r\n\r\n" not in buf:
            if len(buf) > MAX_HEADER_BYTES:
                raise MjpegProtocolError(f"{self.url}: HTTP response header too long")
            buf += self._recv()
        head, rest = buf.split(b"\r\n\r\n", 1)
        status, _, hdr = head.partition(b"\r\n")
        fields = status.decode("latin-1").split()
        if len(fields) < 2 or not fields[0].startswith("HTTP/") or fields[1] != "200":
            raise MjpegProtocolError(f"{self.url}: server answered {status!r}")
        headers = _headers(hdr)
        if "chunked" in headers.get("transfer-encoding", "").lower():
            raise MjpegProtocolError(f"{self.url}: chunked transfer encoding not supported")
        ctype = headers.get("content-type", "")
        if not ctype.lower().startswith("multipart/"):
            raise MjpegProtocolError(f"{self.url}: Content-Type {ctype!r} is not multipart")
        boundary = ""
        for param in ctype.split(";")[1:]:
            k, _, v = param.strip().partition("=")
            if k.strip().lower() == "boundary":
                boundary = v
        if not boundary:
            raise MjpegProtocolError(f"{self.url}: Content-Type {ctype!r} has no boundary")
        return MjpegPartParser(boundary), rest

    def _feed(self, data: bytes) -> None:
        rx = time.monotonic_ns()
        self._pending.extend((p, rx) for p in self._parser.feed(data))

    def read(self) -> MjpegFrame:
        """The next frame in the stream (blocking); :class:`MjpegPartError` for a bad part
        (the next call reads the next one)."""
        while not self._pending:
            self._feed(self._recv())
        part, rx = self._pending.pop(0)
        if part.problem:
            raise MjpegPartError(f"part headers: {part.problem}")
        ctype = part.headers.get("content-type", "image/jpeg").lower()
        if not ctype.startswith("image/jpeg"):
            raise MjpegPartError(f"part Content-Type {ctype!r}")
        name = next((h for h in self.timestamp_headers if h.lower() in part.headers), None)
        seq = part.int_header("X-Frame-Seq")
        t_us = None if name is None else part.int_header(name)
        img = None
        if part.body:
            try:
                img = cv2.imdecode(np.frombuffer(part.body, np.uint8), self._flags)
            except cv2.error:
                img = None
        if img is None or img.size == 0:
            raise MjpegPartError(f"part of {len(part.body)} bytes is not a decodable JPEG")
        return MjpegFrame(seq, t_us, img, rx)

    def __iter__(self) -> Iterator[MjpegFrame]:
        while True:
            try:
                yield self.read()
            except EOFError:
                return

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> MjpegClient:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
