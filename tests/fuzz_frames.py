"""Frame fuzzing: corrupt, truncated, zero-size JPEG parts, bad part headers and frames of
the wrong size / dtype / channels into the camera path.

- :class:`ScriptServer`: a real local HTTP server that answers ``GET`` with a scripted
  ``multipart/x-mixed-replace`` byte stream (whatever bytes the case says), so the
  product's :class:`~companion.vision.mjpeg_client.MjpegClient`, the camera reader
  thread and :class:`~companion.daemon.measure.FrameProcessor` run as in the daemon.
- :func:`stream_case`: a seeded script of good and bad parts; :func:`array_case`: a
  seeded bad image array for the processor itself.
- The oracle: a measurement with bearings must come from an intact part and match the
  drawn marks (:data:`MARKS_PX`); every other part gives a named reason.
"""

from __future__ import annotations

import random
import socket
import threading
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from companion.daemon.measure import FrameProcessor
from companion.frames import camera_mount_R_BC
from companion.vision.bearings import pixels_to_bearings_B
from companion.vision.calibration import load_calibration
from companion.vision.camera import CameraFrame
from companion.vision.mjpeg_client import MjpegClient, MjpegPartError

ROOT = Path(__file__).resolve().parents[1]
CALIB = ROOT / "configs" / "cameras" / "sim_640x480.yaml"
BOUNDARY = "fz"
MARKS_PX = np.array([[250.0, 180.0], [390.0, 180.0], [390.0, 300.0], [250.0, 300.0]])


def target_image(shift_px: float = 0.0) -> np.ndarray:
    img = np.full((480, 640), 20, np.uint8)
    for u, v in MARKS_PX:
        cv2.circle(img, (round((u + shift_px) * 16), round(v * 16)), 9 * 16, 230, -1,
                   lineType=cv2.LINE_AA, shift=4)
    return img


def processor() -> FrameProcessor:
    return FrameProcessor(load_calibration(str(CALIB)), camera_mount_R_BC("forward"), "dots",
                          4)


def expected_bearings(proc: FrameProcessor) -> np.ndarray:
    return pixels_to_bearings_B(MARKS_PX, proc.calib, proc.R_BC)


GOOD_JPEG = bytes(cv2.imencode(".jpg", target_image(), [cv2.IMWRITE_JPEG_QUALITY, 90])[1])


def part(body: bytes, headers: dict[str, str] | None = None, length: bool = True) -> bytes:
    h = {"Content-Type": "image/jpeg", **(headers or {})}
    if length:
        h = {**h, "Content-Length": str(len(body))}
    head = "".join(f"{k}: {v}\r\n" for k, v in h.items())
    return f"--{BOUNDARY}\r\n{head}\r\n".encode("latin-1") + body + b"\r\n"


def http_head() -> bytes:
    return (f"HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary={BOUNDARY}"
            "\r\n\r\n").encode("latin-1")


BAD_BODIES = ("empty", "truncated", "flipped", "garbage", "small", "color", "huge_header",
              "png", "not_jpeg_type", "bad_seq", "bad_ts", "neg_ts", "huge_ts", "no_length",
              "short_length", "no_headers")


def bad_part(kind: str, rng: random.Random, seq: int, jpeg: bytes = GOOD_JPEG,
             headers: dict[str, str] | None = None) -> tuple[bytes, bool]:
    """(bytes of one bad part, whether the stream stays parseable after it); ``jpeg`` and
    ``headers`` are the intact part's (default: :data:`GOOD_JPEG` at ``seq``)."""
    ok_h = headers or {"X-Frame-Seq": str(seq), "X-Timestamp-Us": str(1_000_000 + seq)}
    j = jpeg
    if kind == "empty":
        return part(b"", ok_h), True
    if kind == "truncated":
        return part(j[:rng.randrange(len(j))], ok_h), True
    if kind == "flipped":
        b = bytearray(j)
        for _ in range(rng.randint(1, 20)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        return part(bytes(b), ok_h), True
    if kind == "garbage":
        return part(bytes(rng.randrange(256) for _ in range(rng.randrange(2000))), ok_h), True
    if kind == "small":  # a decodable JPEG of the wrong size
        im = cv2.resize(target_image(), (320, 240))
        return part(bytes(cv2.imencode(".jpg", im)[1]), ok_h), True
    if kind == "color":  # 3 channels: decoded to gray by the client, must still work
        im = cv2.cvtColor(target_image(), cv2.COLOR_GRAY2BGR)
        return part(bytes(cv2.imencode(".jpg", im)[1]), ok_h), True
    if kind == "png":
        return part(bytes(cv2.imencode(".png", target_image())[1]), ok_h), True
    if kind == "not_jpeg_type":
        return part(j, {**ok_h, "Content-Type": "text/plain"}), True
    if kind == "bad_seq":
        return part(j, {**ok_h, "X-Frame-Seq": rng.choice(("abc", "", "1.5", "0x10"))}), True
    if kind == "bad_ts":
        return part(j, {**ok_h, "X-Timestamp-Us": rng.choice(("nan", "inf", "-", "1e9"))}), True
    if kind == "neg_ts":
        return part(j, {**ok_h, "X-Timestamp-Us": "-5000000"}), True
    if kind == "huge_ts":
        return part(j, {**ok_h, "X-Timestamp-Us": str(10**30)}), True
    if kind == "huge_header":
        return part(j, {**ok_h, "X-Pad": "x" * rng.choice((100, 4000))}), True
    if kind == "no_length":  # delimited by the next boundary instead
        return part(j, ok_h, length=False), True
    if kind == "short_length":  # Content-Length lies: the parser loses the part boundary
        b = part(j, ok_h, length=False)
        head, _, rest = b.partition(b"\r\n\r\n")
        return head + f"\r\nContent-Length: {len(j) // 2}".encode() + b"\r\n\r\n" + rest, True
    if kind == "no_headers":
        return f"--{BOUNDARY}\r\n\r\n".encode() + j + b"\r\n", True
    raise ValueError(kind)


def stream_case(rng: random.Random, n_parts: int = 12) -> tuple[list[bytes], list[str]]:
    """Parts, each good (``"good"``) or one of :data:`BAD_BODIES`."""
    kinds, parts = [], []
    for seq in range(n_parts):
        if rng.random() < 0.4:
            kinds.append("good")
            parts.append(part(GOOD_JPEG, {"X-Frame-Seq": str(seq),
                                          "X-Timestamp-Us": str(1_000_000 + seq)}))
        else:
            k = rng.choice(BAD_BODIES)
            kinds.append(k)
            parts.append(bad_part(k, rng, seq)[0])
    return parts, kinds


class LoopbackServer:
    """A TCP listener on 127.0.0.1 whose thread hands each accepted connection to
    :meth:`_handle` until :meth:`close`. Subclasses set their own state before calling
    ``__init__`` (the thread starts here)."""

    JOIN_S = 2.0

    def __init__(self) -> None:
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(4)
        self.port = self.sock.getsockname()[1]
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/stream.mjpg"

    def _run(self) -> None:
        self.sock.settimeout(0.2)
        while not self._stop.is_set():
            try:
                c, _ = self.sock.accept()
            except OSError:
                continue
            self._handle(c)

    def _handle(self, c: socket.socket) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self._stop.set()
        self._th.join(self.JOIN_S)
        self.sock.close()


class ScriptServer(LoopbackServer):
    """A real HTTP server: each connection gets :func:`http_head` (or ``head``), then the
    parts, ``gap_s`` apart, each in random-sized chunks; then it stays open until
    :meth:`close` (so a reader error is the product's, not an end of stream)."""

    def __init__(self, parts: list[bytes], gap_s: float = 0.02, seed: int = 0,
                 head: bytes | None = None) -> None:
        self.parts, self.gap_s, self.seed = parts, gap_s, seed
        self.head = http_head() if head is None else head
        self.sent = threading.Event()
        super().__init__()

    def _handle(self, c: socket.socket) -> None:
        with c:
            try:
                c.recv(4096)
                c.sendall(self.head)
                rng = random.Random(self.seed)
                for p in self.parts:
                    i = 0
                    while i < len(p):
                        n = rng.choice((1, 7, 100, 1400, 65536))
                        c.sendall(p[i:i + n])
                        i += n
                    if self._stop.wait(self.gap_s):
                        return
                self.sent.set()
                self._stop.wait()
            except OSError:
                pass

    def __enter__(self) -> ScriptServer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


DTYPES = (np.uint8, np.uint16, np.int8, np.float32, np.float64, np.bool_, np.int32)


def array_case(rng: random.Random) -> tuple[Any, str]:
    """A frame image that is wrong in some way (or, 1 in 8, right)."""
    k = rng.choice(("right", "shape", "dtype", "channels", "empty", "nd", "noncontig",
                    "transposed", "object", "values", "none"))
    base = target_image()
    if k == "right":
        return base, k
    if k == "shape":
        h, w = rng.choice(((240, 320), (480, 641), (1, 640), (480, 1), (7, 7), (960, 1280)))
        return np.full((h, w), rng.randrange(256), np.uint8), k
    if k == "dtype":
        return base.astype(rng.choice(DTYPES[1:])), k
    if k == "channels":
        c = rng.choice((1, 2, 3, 4))
        return np.repeat(base[:, :, None], c, axis=2), k
    if k == "empty":
        return np.zeros(rng.choice(((0, 0), (0, 640), (480, 0), (0,))), np.uint8), k
    if k == "nd":
        return rng.choice((np.uint8(7), np.zeros(640, np.uint8),
                           np.zeros((480, 640, 3, 2), np.uint8))), k
    if k == "noncontig":
        return np.repeat(base, 2, axis=1)[:, ::2], k
    if k == "transposed":
        return base.T, k
    if k == "object":
        return rng.choice(([[1, 2], [3, 4]], "frame", b"\xff\xd8", 3.0)), k
    if k == "values":  # saturated / noise frames of the right size
        return rng.choice((np.full((480, 640), 255, np.uint8),
                           np.random.default_rng(rng.randrange(1 << 30)).integers(
                               0, 256, (480, 640), dtype=np.uint8))), k
    return None, k


# --- the campaigns -----------------------------------------------------------------------

MUST_SEE = {"good", "color", "png", "huge_header", "no_length", "no_headers", "neg_ts",
            "huge_ts"}
MUST_MISS = {"empty", "garbage", "small", "not_jpeg_type", "bad_seq", "bad_ts"}


class FrameFuzzError(AssertionError):
    pass


def _measure(proc: FrameProcessor, client: MjpegClient, n: int) -> list[Any]:
    """Read ``n`` parts as the camera source does: a bad part is a frame with a problem."""
    out = []
    for i in range(n):
        try:
            f = client.read()
            cf = CameraFrame(f.seq if f.seq is not None else i, f.image, f.time_boot_us,
                             f.rx_monotonic_ns * 1e-9)
        except MjpegPartError as exc:
            cf = CameraFrame(i, np.zeros((0, 0), np.uint8), None, 0.0, str(exc))
        out.append(proc(cf))
    return out


def run_streams(n_streams: int, seed: int, stats: dict[str, int] | None = None
                ) -> dict[str, int]:
    """``n_streams`` scripted streams of 12 parts over real local HTTP; every part gives a
    measurement, and only intact parts give bearings (matching the drawn marks)."""
    proc = processor()
    want = expected_bearings(proc)
    st = stats if stats is not None else {}
    for k in range(n_streams):
        rng = random.Random(f"frames:{seed}:{k}")
        parts, kinds = stream_case(rng)
        sentinel = part(GOOD_JPEG)  # ends a last part that runs to the next boundary
        with ScriptServer([*parts, sentinel], gap_s=0.0, seed=k) as srv, \
                MjpegClient(srv.url, timeout_s=5.0) as client:
            got = _measure(proc, client, len(parts))
        for kind, m in zip(kinds, got, strict=True):
            seen = m.bearings_B is not None
            right = seen and bool(np.allclose(m.bearings_B, want, atol=2e-3))
            if not seen and not m.reason:
                raise FrameFuzzError(f"stream {k}: {kind} part: no bearings and no reason")
            if seen and not right and kind != "flipped":
                raise FrameFuzzError(f"stream {k}: {kind} part gave displaced bearings")
            if kind in MUST_SEE and not right:
                raise FrameFuzzError(f"stream {k}: intact {kind} part not seen: {m.reason}")
            if kind in MUST_MISS and seen:
                raise FrameFuzzError(f"stream {k}: bad {kind} part gave bearings")
            key = f"{kind}:{'seen' if right else 'displaced' if seen else 'miss'}"
            st[key] = st.get(key, 0) + 1
        st["parts"] = st.get("parts", 0) + len(parts)
    return st


def run_arrays(n: int, seed: int, stats: dict[str, int] | None = None) -> dict[str, int]:
    """Bad image arrays straight into the processor: a named miss, never an exception."""
    proc = processor()
    want = expected_bearings(proc)
    st = stats if stats is not None else {}
    for i in range(n):
        img, kind = array_case(random.Random(f"arrays:{seed}:{i}"))
        m = proc(CameraFrame(i, img, None, 0.0))  # type: ignore[arg-type]
        if m.bearings_B is None and not m.reason:
            raise FrameFuzzError(f"array {i} ({kind}): no bearings and no reason")
        if m.bearings_B is not None and not np.allclose(m.bearings_B, want, atol=2e-3):
            raise FrameFuzzError(f"array {i} ({kind}): displaced bearings")
        key = f"{kind}:{'seen' if m.bearings_B is not None else 'miss'}"
        st[key] = st.get(key, 0) + 1
    return st
