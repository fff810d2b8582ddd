"""The camera reader thread (edge): newest frame only, timestamps from the MJPEG headers,
a video file through cv2.VideoCapture, and clear errors (not hangs) for a missing
camera, a wrong URL or a stream that stops."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.vision.camera import CameraError, CameraFrame, open_camera
from sim_bridge.mjpeg import MjpegServer, encode_jpeg


def _img(k: int) -> np.ndarray:
    im = np.zeros((120, 160), np.uint8)
    cv2.circle(im, (20 + k % 120, 60), 8, 255, -1)
    return im


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_mjpeg_keeps_headers_and_only_the_newest_frame() -> None:
    """A consumer slower than the stream processes the newest frame, skipping the rest:
    asserted in frames counted (published vs processed), not in wall seconds, so that a
    loaded machine (which slows both threads) changes the counts but not the verdict."""
    jpgs = [encode_jpeg(_img(k)) for k in range(5)]
    with MjpegServer() as srv:
        stop = threading.Event()
        published = [0]

        def pub() -> None:
            k = 0
            while not stop.is_set():  # 500 fps: faster than the slow consumer below
                srv.publish(jpgs[k % 5], k, 1_000_000 + 33_333 * k)
                k += 1
                published[0] = k
                time.sleep(0.002)

        th = threading.Thread(target=pub, daemon=True)
        th.start()

        def slow(f: CameraFrame) -> CameraFrame:
            time.sleep(0.05)  # a 20 fps consumer
            return f

        cam = open_camera(srv.url, slow, open_timeout_s=2.0, read_timeout_s=1.0)
        try:
            cam.wait_first(2.0)
            time.sleep(0.3)
            n0, f0 = cam.latest()
            k0 = published[0]
            t_end = time.monotonic() + 20.0  # wall: only against a hang
            while cam.latest()[0] - n0 < 10 and time.monotonic() < t_end:
                time.sleep(0.01)
            n1, f1 = cam.latest()
            k1 = published[0]
        finally:
            stop.set()
            cam.close()
        assert f0 is not None and f1 is not None
        assert f1.capture_time_boot_us == 1_000_000 + 33_333 * f1.seq  # from the headers
        processed, pub_n = n1 - n0, k1 - k0
        per = pub_n / processed  # frames published per processed one (~25 when idle)
        print(f"{processed} processed while {pub_n} were published ({per:.1f} per frame); "
              f"newest processed {k1 - f1.seq} behind the newest published")
        assert processed >= 10
        # frames are skipped: the processed seqs advance with the stream, not one by one
        assert per > 3.0 and f1.seq - f0.seq >= pub_n - 3.0 * per - 5, (f0.seq, f1.seq, pub_n)
        # and the processed one is always near the newest (latency does not grow): at most
        # the frames of ~2 processing periods (the one in hand, the one being processed)
        assert k1 - f1.seq <= 3.0 * per + 5, (k1, f1.seq, per)
        assert f1.image.shape == (120, 160)


def test_video_file_through_videocapture(tmp_path: Path) -> None:
    path = str(tmp_path / "clip.avi")
    wr = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (160, 120))
    assert wr.isOpened()
    for k in range(20):
        wr.write(cv2.cvtColor(_img(k), cv2.COLOR_GRAY2BGR))
    wr.release()
    seen: list[int] = []
    cam = open_camera(path, lambda f: seen.append(f.seq) or f, 2.0, 1.0)
    try:
        f = cam.wait_first(2.0)
        t0 = time.monotonic()
        while cam.error is None and time.monotonic() - t0 < 3.0:
            time.sleep(0.02)
    finally:
        cam.close()
    assert f.image.shape == (120, 160, 3) and f.capture_time_boot_us is None
    assert seen[:3] == [1, 2, 3] and len(seen) == 20
    assert cam.error is not None and "end of stream" in cam.error  # a clear end, no hang


@pytest.mark.parametrize("source", ["/dev/video57", "/nonexistent/clip.avi"])
def test_missing_camera_is_an_error_within_the_timeout(source: str) -> None:
    t0 = time.monotonic()
    with pytest.raises(CameraError, match="cannot open camera"):
        open_camera(source, lambda f: f, open_timeout_s=2.0)
    assert time.monotonic() - t0 < 2.5


def test_wrong_url_is_an_error_within_the_timeout() -> None:
    t0 = time.monotonic()
    with pytest.raises(CameraError, match="cannot open camera"):
        open_camera(f"http://127.0.0.1:{_free_tcp_port()}/stream.mjpg", lambda f: f, 2.0)
    assert time.monotonic() - t0 < 2.5


def test_silent_server_is_an_error_within_the_timeout() -> None:
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    try:  # accepts the connection, never answers
        t0 = time.monotonic()
        with pytest.raises(CameraError):
            open_camera(f"http://127.0.0.1:{port}/stream.mjpg", lambda f: f, 1.0)
        assert time.monotonic() - t0 < 1.5
    finally:
        srv.close()


def test_stream_that_stops_sets_the_error() -> None:
    with MjpegServer() as srv:
        srv.publish(encode_jpeg(_img(0)), 0, 0)
        cam = open_camera(srv.url, lambda f: f, 2.0, read_timeout_s=0.5)
        try:
            cam.wait_first(2.0)
            time.sleep(1.0)
            assert cam.error is not None and "no frame" in cam.error
        finally:
            cam.close()
