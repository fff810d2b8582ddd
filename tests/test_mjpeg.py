"""MJPEG server and client over real sockets; cv2.VideoCapture on the live stream."""

from __future__ import annotations

import socket
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.frames import R_BC_FORWARD, euler_to_R_WB
from companion.vision.calibration import load_calibration
from companion.vision.detect import detect_dots
from companion.vision.mjpeg_client import (
    MjpegClient,
    MjpegPartParser,
    MjpegProtocolError,
)
from sim_bridge.mjpeg import BOUNDARY, MjpegServer, encode_jpeg
from sim_bridge.render import DotTarget, render_dots

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "cameras"
IDEAL = load_calibration(CONFIGS / "sim_640x480.yaml")
LENS = load_calibration(CONFIGS / "sim_640x480_distorted_ros.yaml")
WALL = DotTarget.square([3.0, 0.0, 0.0], 0.5, 0.04, [-1.0, 0, 0], [0, 0, -1.0])


@pytest.fixture
def server() -> Iterator[MjpegServer]:
    s = MjpegServer().start()
    try:
        yield s
    finally:
        s.stop()


class _Publisher:
    """Publishes the same JPEG at ~100 Hz with increasing seq, like the emulator."""

    def __init__(self, server: MjpegServer, jpeg: bytes) -> None:
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, args=(server, jpeg), daemon=True)
        self._t.start()

    def _run(self, server: MjpegServer, jpeg: bytes) -> None:
        seq = 0
        while not self._stop.is_set():
            server.publish(jpeg, seq, 5_000_000 + 33_333 * seq)
            seq += 1
            time.sleep(0.01)

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)


@pytest.mark.parametrize(("calib", "tol_px"), [(IDEAL, 0.5), (LENS, 1.0)], ids=["ideal", "lens"])
def test_videocapture_on_the_live_stream_then_detect(server: MjpegServer, calib,
                                                     tol_px: float) -> None:
    f = render_dots(WALL, calib, R_BC_FORWARD, np.array([0.3, -0.4, 0.2]),
                    euler_to_R_WB(0.2, -0.05, 0.1), noise_sigma=2.0, rng=3)
    assert f.visible_mask.all()
    pub = _Publisher(server, encode_jpeg(f.image, 90))
    try:
        cap = cv2.VideoCapture(server.url, cv2.CAP_FFMPEG,
                               [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 5000,
                                cv2.CAP_PROP_READ_TIMEOUT_MSEC, 5000])
        assert cap.isOpened()
        ok, frame = cap.read()
        cap.release()
    finally:
        pub.close()
    assert ok and frame.shape == (480, 640, 3)
    d = detect_dots(frame, 4)
    assert d.ok, d.detail
    assert np.abs(d.points_px - f.pixels_px).max() < tol_px


def test_client_returns_the_exact_seq_and_timestamps(server: MjpegServer) -> None:
    rng = np.random.default_rng(0)
    with MjpegClient(server.url, timeout_s=5.0) as client:
        for k in range(25):
            img = render_dots(WALL, IDEAL, R_BC_FORWARD, rng.uniform(-0.3, 0.3, 3),
                              np.eye(3), noise_sigma=1.0, rng=rng).image
            jpeg = encode_jpeg(img, 80)
            seq, t_us = 1000 + 3 * k, 2**40 + 33_333 * k  # large values parse exactly
            server.publish(jpeg, seq, t_us)
            got = client.read()
            assert (got.seq, got.time_boot_us) == (seq, t_us)
            assert np.array_equal(got.image, cv2.imdecode(np.frombuffer(jpeg, np.uint8),
                                                          cv2.IMREAD_GRAYSCALE))
            assert got.rx_monotonic_ns <= time.monotonic_ns()


def test_slow_client_never_blocks_the_publisher(server: MjpegServer) -> None:
    big = encode_jpeg(np.random.default_rng(1).integers(0, 256, (480, 640), np.uint8), 95)
    assert len(big) > 150_000
    stalled = socket.socket()
    stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    stalled.connect(("127.0.0.1", int(server.url.split(":")[2].split("/")[0])))
    stalled.sendall(b"GET /stream.mjpg HTTP/1.0\r\n\r\n")  # ...and never reads
    seen: list[int] = []

    def reader() -> None:
        with MjpegClient(server.url) as c:
            for fr in c:
                seen.append(fr.seq)
                if fr.seq == 299:
                    return

    t = threading.Thread(target=reader, daemon=True)
    t.start()
    deadline = time.monotonic() + 5.0
    while server.n_clients < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert server.n_clients == 2
    worst = 0.0
    for seq in range(300):
        t0 = time.perf_counter()
        server.publish(big, seq, seq * 1000)
        worst = max(worst, time.perf_counter() - t0)
        time.sleep(0.002)
    t.join(10.0)
    assert not t.is_alive() and seen[-1] == 299
    assert np.all(np.diff(seen) > 0)  # newest only, in order
    assert worst < 0.02, f"publish took {worst * 1e3:.1f} ms"
    t0 = time.monotonic()
    server.stop()  # must not hang on the stalled client
    assert time.monotonic() - t0 < 3.0
    assert server.n_clients == 0
    stalled.close()


def test_every_client_gets_the_newest_frame(server: MjpegServer) -> None:
    jpeg = encode_jpeg(np.full((48, 64), 100, np.uint8))
    clients = [MjpegClient(server.url) for _ in range(3)]
    try:
        server.publish(jpeg, 5, 50)
        assert [c.read().seq for c in clients] == [5, 5, 5]
        for s in (6, 7, 8):
            server.publish(jpeg, s, 10 * s)
        time.sleep(0.2)
        for c in clients:
            last = [c.read().seq]
            while last[-1] != 8:
                last.append(c.read().seq)
            assert len(last) <= 3 and last == sorted(last)
        late = MjpegClient(server.url)  # joins mid-stream: gets the current frame at once
        assert late.read().seq == 8
        late.close()
    finally:
        for c in clients:
            c.close()


def test_snapshot_404_and_lifecycle() -> None:
    s = MjpegServer()
    with pytest.raises(RuntimeError, match="not started"):
        _ = s.url
    s.start()
    try:
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(s.snapshot_url, timeout=5)
        assert e.value.code == 503
        jpeg = encode_jpeg(np.zeros((8, 8), np.uint8))
        s.publish(jpeg, 42, 123456789)
        with urllib.request.urlopen(s.snapshot_url, timeout=5) as r:
            assert r.headers["X-Frame-Seq"] == "42"
            assert r.headers["X-Timestamp-Us"] == "123456789"
            assert r.read() == jpeg
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(s.url.replace("stream.mjpg", "x"), timeout=5)
        assert e.value.code == 404
        with pytest.raises(MjpegProtocolError, match="not multipart"):
            MjpegClient(s.snapshot_url)
        with pytest.raises(MjpegProtocolError, match="404"):
            MjpegClient(s.url.replace("stream.mjpg", "nope"))
        url = s.url
    finally:
        s.stop()
    s.stop()  # idempotent
    with pytest.raises(ConnectionRefusedError):
        MjpegClient(url, timeout_s=1.0)


def test_publish_and_encode_validate() -> None:
    s = MjpegServer()
    with pytest.raises(ValueError, match="JPEG"):
        s.publish(b"\x89PNG....", 0, 0)
    with pytest.raises(ValueError, match=">= 0"):
        s.publish(encode_jpeg(np.zeros((8, 8), np.uint8)), -1, 0)
    with pytest.raises(ValueError, match="uint8"):
        encode_jpeg(np.zeros((8, 8), np.float32))
    with pytest.raises(ValueError, match="quality"):
        encode_jpeg(np.zeros((8, 8), np.uint8), 0)
    with pytest.raises(ValueError, match="http"):
        MjpegClient("rtsp://127.0.0.1/cam")


def _stream_bytes(parts: list[tuple[bytes, dict[str, str]]], boundary: str,
                  content_length: bool = True) -> bytes:
    out = b""
    for body, headers in parts:
        h = {"Content-Type": "image/jpeg", **headers}
        if content_length:
            h["Content-Length"] = str(len(body))
        out += f"--{boundary}\r\n".encode() + "".join(
            f"{k}: {v}\r\n" for k, v in h.items()).encode() + b"\r\n" + body + b"\r\n"
    return out


def test_parser_is_incremental_and_tolerant() -> None:
    bodies = [bytes([0xFF, 0xD8]) + bytes(range(256)) * (k + 1) for k in range(4)]
    parts = [(b, {"X-Frame-Seq": str(k), "X-Timestamp-Us": str(10 * k)})
             for k, b in enumerate(bodies)]
    for cl in (True, False):
        data = _stream_bytes(parts, BOUNDARY, cl)
        p = MjpegPartParser(BOUNDARY)
        got = []
        for i in range(len(data)):  # one byte at a time
            got += p.feed(data[i: i + 1])
        got += p.feed(b"--" + BOUNDARY.encode() + b"\r\n")  # next boundary ends the last
        assert [g.body for g in got] == bodies
        assert [g.int_header("X-Frame-Seq") for g in got] == [0, 1, 2, 3]
    # a boundary parameter that already carries the dashes (some IP cameras)
    p = MjpegPartParser("--myboundary")
    got = p.feed(_stream_bytes(parts[:2], "myboundary"))
    assert [g.body for g in got] == bodies[:2]
    assert p.feed(b"") == [] and got[0].int_header("X-Missing") is None
    bad = MjpegPartParser(BOUNDARY).feed(_stream_bytes([(bodies[0], {"X-Frame-Seq": "7a"})],
                                                       BOUNDARY))
    with pytest.raises(MjpegProtocolError, match="X-Frame-Seq"):
        bad[0].int_header("X-Frame-Seq")


@pytest.mark.parametrize(("sent", "read", "want"), [
    ("X-Timestamp-Us", None, 777_000),          # the product's own name, by default
    ("X-Time-Boot-Us", None, 777_000),          # a SITL camera bridge's name, by default
    ("X-Cam-Time-Us", None, None),              # an unknown name: no timestamp (latency)
    ("X-Cam-Time-Us", ("X-Cam-Time-Us",), 777_000),  # ... unless the config names it
    ("X-Timestamp-Us", ("X-Cam-Time-Us",), None),    # only the configured names are read
], ids=["default", "time-boot", "unknown", "configured", "only-configured"])
def test_timestamp_header_names_are_configurable(sent: str, read: tuple[str, ...] | None,
                                                 want: int | None) -> None:
    from companion.vision.camera import open_camera

    jpeg = encode_jpeg(np.full((48, 64), 30, np.uint8), 80)
    with MjpegServer(timestamp_header=sent) as srv:
        pub = threading.Thread(target=lambda: [srv.publish(jpeg, 5, 777_000)
                                               or time.sleep(0.02) for _ in range(100)],
                               daemon=True)
        pub.start()
        kw = {} if read is None else {"timestamp_headers": read}
        with MjpegClient(srv.url, timeout_s=5.0, **kw) as c:
            f = c.read()
        assert (f.seq, f.time_boot_us) == (5, want)
        # the daemon's camera reader passes the configured names through
        cam = open_camera(srv.url, lambda fr: fr, 2.0, 1.0, **kw)
        try:
            got = cam.wait_first(2.0)
        finally:
            cam.close()
        assert got.capture_time_boot_us == want
        pub.join(5.0)


def test_daemon_camera_config_timestamp_headers() -> None:
    from companion.daemon.config import CameraConfig

    assert CameraConfig().timestamp_headers == ("X-Timestamp-Us", "X-Time-Boot-Us")
    assert CameraConfig(timestamp_headers=("X-Cam-Us",)).timestamp_headers == ("X-Cam-Us",)
    for bad, why in (((), "at least one"), (("X Us",), "not an HTTP header name"),
                     (("X-Timestamp",), "wall-clock")):
        with pytest.raises(ValueError, match=why):
            CameraConfig(timestamp_headers=bad)
