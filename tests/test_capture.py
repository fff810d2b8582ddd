"""Camera sources other than MJPEG over HTTP (issue 14): V4L2 devices, GStreamer
pipelines, RTSP and files (companion.vision.capture), and the driver's capture time.

What runs for real and what does not: this machine has no V4L2 device (no /dev/video*,
no v4l2loopback module), so the V4L2 backend is opened only to be refused by name and the
settings' read-back is tested on a stand-in for a device. PyPI's OpenCV has no
GStreamer: the product refuses a ``gst:`` source by name there, and runs it for real
under the system Python where Debian's OpenCV (built with GStreamer) is installed. RTSP
runs against a real gst-rtsp-server (tests/rtsp_server.py, the system Python's
PyGObject); files through the real FFmpeg backend (tests/test_camera_reader.py). The
tests that need the system packages skip without them."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from companion.configtools import ConfigError
from companion.daemon.attitude import AttitudeHistory
from companion.daemon.config import check_sources, load_run_config
from companion.daemon.framesync import FrameSync
from companion.daemon.measure import Measurement
from companion.link.clock import ClockMap
from companion.vision import capture as cp
from companion.vision.camera import CameraError, open_camera
from sim_bridge.serve_process import free_port

ROOT = Path(__file__).resolve().parents[1]
CFG = ROOT / "configs" / "daemon" / "emulator_px4.yaml"


@pytest.mark.parametrize("source, kind", [
    ("http://127.0.0.1:8554/stream.mjpg", "mjpeg"), ("0", "v4l2"), ("12", "v4l2"),
    ("/dev/video2", "v4l2"), ("gst:libcamerasrc ! videoconvert", "gstreamer"),
    ("rtsp://192.168.1.10:8554/cam", "ffmpeg"), ("/tmp/flight.avi", "ffmpeg"),
    ("udp://0.0.0.0:5600", "ffmpeg"),
])
def test_each_source_opens_with_its_backend(source, kind) -> None:
    assert cp.source_kind(source) == kind


@pytest.mark.parametrize("pos_msec, rx_s, expect", [
    (99_990.0, 100.0, 99.99),  # 10 ms old: the capture time
    (99_500.0, 100.0, 99.5),  # 0.5 s: the oldest accepted
    (99_499.0, 100.0, None),  # older: another clock, or a stalled queue
    (100_001.0, 100.0, None),  # after its receive: not this clock
    (0.0, 100.0, None),  # no timestamp (OpenCV's 0 before the first frame)
    (math.nan, 100.0, None),
    (1.7e12, 100.0, None),  # CLOCK_REALTIME in ms
])
def test_a_driver_timestamp_is_used_only_when_it_can_be_the_capture_time(
        pos_msec, rx_s, expect) -> None:
    got = cp.driver_capture_s(pos_msec, rx_s)
    assert got == (pytest.approx(expect, abs=1e-9) if expect is not None else None)


def test_a_frame_is_stamped_with_the_driver_time_mapped_to_the_autopilot_clock() -> None:
    """The autopilot clock runs 1000 s ahead of the local one: a frame whose driver
    stamp is 42 ms before its receive is captured at boot(rx) - 0.042, not at
    boot(rx) - camera.latency_s; with ``timestamps: latency`` (use_source_stamps False) the
    driver's stamp is ignored."""
    clock = ClockMap().add(50.0, 1050.0).add(51.0, 1051.0)
    hist = AttitudeHistory()
    for k in range(60):  # attitude from 1049 to 1051.95 s
        hist.add(1049.0 + 0.05 * k, np.eye(3))
    b = np.tile([1.0, 0.0, 0.0], (4, 1))
    m = Measurement(1, None, 51.0, b, "", 0.001, capture_monotonic_s=50.958)
    for use, t_expect in ((True, 1050.958), (False, 1051.0 - 0.03)):
        fs = FrameSync(hist, use, 0.03)
        assert fs.add(m, clock) is None
        assert fs.latest is not None and fs.latest.t_cap_s == pytest.approx(t_expect, 1e-9)


def test_capture_settings_are_checked_by_name(tmp_path) -> None:
    for key, value, words in (
            ("camera.capture.fourcc", "MJPEG", "4 characters"),
            ("camera.capture.width_px", 640, "both"),
            ("camera.capture.fps", -1.0, "fps"),
            ("camera.capture.rtsp_transport", "http", "tcp or udp")):
        with pytest.raises(ConfigError, match=words) as ei:
            load_run_config(CFG, overrides={key: value})
        assert "camera.capture" in str(ei.value)
    rc = load_run_config(CFG, overrides={"camera.capture.fourcc": "MJPG",
                                         "camera.capture.width_px": 640,
                                         "camera.capture.height_px": 480,
                                         "camera.capture.fps": 30.0})
    assert rc.camera.capture == cp.CaptureSettings("MJPG", 640, 480, 30.0)
    check_sources(rc)  # the calibration is 640x480
    rc = load_run_config(CFG, overrides={"camera.capture.width_px": 1280,
                                         "camera.capture.height_px": 720})
    with pytest.raises(ConfigError, match="1280x720 is not the calibration's 640x480"):
        check_sources(rc)


def test_a_missing_v4l2_device_is_refused_by_name() -> None:
    """The real V4L2 backend on a device that does not exist."""
    dev = next(f"/dev/video{k}" for k in range(40, 99) if not Path(f"/dev/video{k}").exists())
    with pytest.raises(CameraError, match=f"cannot open camera '{dev}'"):
        open_camera(dev, lambda f: f, open_timeout_s=3.0)


class _Device:
    """A stand-in for a V4L2 device's property interface (none can be had here): it
    keeps only the modes it has, as a driver does."""

    MODES = frozenset({(640, 480), (1280, 720)})

    def __init__(self) -> None:
        self.p = {cv2.CAP_PROP_FRAME_WIDTH: 1280.0, cv2.CAP_PROP_FRAME_HEIGHT: 720.0,
                  cv2.CAP_PROP_FPS: 30.0,
                  cv2.CAP_PROP_FOURCC: float(cv2.VideoWriter_fourcc(*"YUYV"))}
        self._w = 1280.0

    def set(self, prop: int, v: float) -> bool:
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            self._w = v
            return True
        if prop == cv2.CAP_PROP_FRAME_HEIGHT:
            if (int(self._w), int(v)) in self.MODES:
                self.p[cv2.CAP_PROP_FRAME_WIDTH], self.p[prop] = self._w, v
            return True
        if prop == cv2.CAP_PROP_FPS:
            self.p[prop] = min(v, 30.0)
            return True
        self.p[prop] = v
        return True

    def get(self, prop: int) -> float:
        return self.p[prop]


def test_v4l2_settings_are_read_back_and_a_wrong_size_is_refused() -> None:
    note = cp._apply_v4l2(_Device(), cp.CaptureSettings("MJPG", 640, 480, 30.0), "'dev'")
    assert note == "640x480 MJPG at 30 fps"
    note = cp._apply_v4l2(_Device(), cp.CaptureSettings("", 640, 480, 60.0), "'dev'")
    assert note == "640x480 YUYV at 30 fps (warning: 30 fps instead of 60)"
    with pytest.raises(cp.CaptureError, match="asked 800x600, the device gives 1280x720 "
                                              r"\(YUYV at 30 fps\)"):
        cp._apply_v4l2(_Device(), cp.CaptureSettings("", 800, 600), "'dev'")


def test_a_gstreamer_pipeline_needs_an_opencv_built_with_it() -> None:
    """PyPI's OpenCV: refused at start by name (check_sources, exit 2), and by the
    reader; an OpenCV with GStreamer runs a test pipeline to frames."""
    src = "gst:videotestsrc num-buffers=60 ! video/x-raw,width=640,height=480"
    assert cp.gstreamer_pipeline(src).endswith("appsink drop=true max-buffers=1 sync=false")
    assert cp.gstreamer_pipeline("gst:x ! appsink name=s") == "x ! appsink name=s"
    assert "needs a pipeline" in (cp.gstreamer_problem("gst: ") or "")
    if cp.gstreamer_problem(src):
        rc = load_run_config(CFG, camera=src)
        with pytest.raises(ConfigError, match="built without GStreamer"):
            check_sources(rc, camera=True)
        with pytest.raises(CameraError, match="built without GStreamer"):
            open_camera(src, lambda f: f, 2.0)
        return
    cam = open_camera(src, lambda f: f, 5.0, 2.0)  # pragma: no cover - needs GStreamer
    try:
        f = cam.wait_first(5.0)
        assert f.image.shape[:2] == (480, 640) and f.capture_monotonic_s is None
    finally:
        cam.close()


SYSTEM_PYTHON = "/usr/bin/python3"


def _system_python_has(code: str) -> bool:
    """Whether the system Python (outside the venv) runs ``code``: its OpenCV (Debian's
    python3-opencv is built with GStreamer) or PyGObject's GstRtspServer."""
    if not Path(SYSTEM_PYTHON).exists():
        return False
    r = subprocess.run([SYSTEM_PYTHON, "-c", code], capture_output=True, timeout=60)
    return r.returncode == 0


@pytest.fixture
def rtsp_url():
    """A real RTSP server (tests/rtsp_server.py, gst-rtsp-server) on a free port."""
    if not _system_python_has("import gi; gi.require_version('GstRtspServer', '1.0'); "
                              "from gi.repository import GstRtspServer"):
        pytest.skip("no gst-rtsp-server for the system python3 (Debian: python3-gi, "
                    "gir1.2-gst-rtsp-server-1.0, gstreamer1.0-plugins-good)")
    port = free_port(socket.SOCK_STREAM)
    srv = subprocess.Popen([SYSTEM_PYTHON, str(ROOT / "tests" / "rtsp_server.py"), str(port)],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert srv.stdout is not None and srv.stdout.readline().strip() == "ready"
        yield f"rtsp://127.0.0.1:{port}/cam"
    finally:
        srv.kill()
        srv.wait(10)


def test_an_rtsp_stream_is_read_through_ffmpeg(rtsp_url) -> None:
    """The product's reader (PyPI's OpenCV, FFmpeg over TCP) on a real RTSP server's
    RTP/JPEG 640x480 at 30 fps: frames arrive (at least 1 s of them in 3 s, a bound with
    room for a busy machine) and carry no capture time (stamped receive - latency)."""
    cam = open_camera(rtsp_url, lambda f: f, 10.0, 2.0)
    try:
        f = cam.wait_first(10.0)
        assert f.image.shape[:2] == (480, 640) and f.capture_monotonic_s is None
        assert "no capture time" in cam.describe()
        n0 = cam.frames
        time.sleep(3.0)
        assert cam.frames - n0 >= 30 and cam.error is None
    finally:
        cam.close()


def test_a_gstreamer_pipeline_runs_where_opencv_has_gstreamer() -> None:
    """The product's ``gst:`` source under the system Python, whose OpenCV (Debian's) has
    GStreamer: a 640x480 test pattern through the pipeline the product builds."""
    if not _system_python_has("import cv2, sys; sys.exit('GStreamer:                   YES' "
                              "not in cv2.getBuildInformation())"):
        pytest.skip("no OpenCV with GStreamer for the system python3 (Debian: python3-opencv)")
    code = (
        "import sys, time\n"
        "from companion.vision.camera import open_camera\n"
        "cam = open_camera('gst:videotestsrc is-live=true ! video/x-raw,width=640,"
        "height=480,framerate=30/1', lambda f: f, 10.0, 2.0)\n"
        "f = cam.wait_first(10.0)\n"
        "n0 = cam.frames; time.sleep(2.0)\n"
        "print(f.image.shape[1], f.image.shape[0], cam.frames - n0, f.capture_monotonic_s)\n"
        "print(cam.describe())\n"
        "cam.close()\n")
    r = subprocess.run([SYSTEM_PYTHON, "-c", code], capture_output=True, text=True,
                       timeout=60, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr[-2000:]
    w, h, n, stamp = r.stdout.splitlines()[0].split()
    assert (w, h, stamp) == ("640", "480", "None") and int(n) >= 20
    assert r.stdout.splitlines()[1].startswith("GStreamer pipeline; no capture time")
