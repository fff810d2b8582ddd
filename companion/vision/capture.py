"""OpenCV capture sources (edge: devices, pipelines, streams) for the camera reader.

Which backend a ``camera.source`` opens with (:func:`source_kind`):

- ``http://...``: MJPEG over HTTP (``companion.vision.camera``'s own client, with the
  capture time from the part headers);
- ``/dev/videoN`` or an index ``N``: a V4L2 device (``cv2.CAP_V4L2``), with the pixel
  format, size and frame rate set (:class:`CaptureSettings`, read back and checked) and
  each frame stamped with the driver's buffer timestamp (``CAP_PROP_POS_MSEC`` of the V4L2
  backend: the kernel's ``CLOCK_MONOTONIC``, the clock of ``time.monotonic``), when it is
  plausible (:func:`driver_capture_s`);
- ``gst:PIPELINE``: a GStreamer pipeline (``libcamerasrc``, ``nvarguscamerasrc``,
  ``rtspsrc``, ...) passed through to ``cv2.CAP_GSTREAMER``, an ``appsink`` appended when
  it has none; OpenCV must be built with GStreamer (PyPI's wheels are not: the
  distribution's ``python3-opencv`` on Raspberry Pi OS and JetPack is), else a clear
  error at start (:func:`gstreamer_problem`);
- anything else (``rtsp://``, ``rtmp://``, ``udp://``, a video file): FFmpeg
  (``cv2.CAP_FFMPEG``), RTSP over ``rtsp_transport`` (TCP by default: no lost packets
  smearing a frame).

Only V4L2 gives a capture time here; GStreamer and FFmpeg buffer times are stream
positions, not a clock, so those frames are stamped receive time - ``camera.latency_s``
(measure it: docs/deploy.md).
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from functools import cache
from typing import Any

import cv2

#: a driver timestamp older than this at receive (or in the future) is not trusted
MAX_DRIVER_AGE_S = 0.5
_FOURCC_CHARS = set("ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789 ")


class CaptureError(RuntimeError):
    """A capture source cannot be opened or does not deliver what was asked."""


@dataclass(frozen=True)
class CaptureSettings:
    """What to ask a V4L2 device for (0 / "": keep the device's current setting)."""

    fourcc: str = ""  # pixel format: MJPG, YUYV, GREY, ...
    width_px: int = 0
    height_px: int = 0
    fps: float = 0.0
    rtsp_transport: str = "tcp"  # tcp | udp (FFmpeg's RTSP)

    def __post_init__(self) -> None:
        if self.fourcc and (len(self.fourcc) != 4 or not set(self.fourcc.upper())
                            <= _FOURCC_CHARS):
            raise ValueError(f"fourcc must be 4 characters (e.g. MJPG, YUYV), got "
                             f"{self.fourcc!r}")
        if self.width_px < 0 or self.height_px < 0 or (self.width_px == 0) != (
                self.height_px == 0):
            raise ValueError("width_px and height_px must both be > 0, or both 0 (the "
                             "device's)")
        if not 0.0 <= self.fps <= 1000.0:
            raise ValueError("fps must be in [0, 1000] (0: the device's)")
        if self.rtsp_transport not in ("tcp", "udp"):
            raise ValueError("rtsp_transport must be tcp or udp")


def source_kind(source: str) -> str:
    """``mjpeg``, ``v4l2``, ``gstreamer`` or ``ffmpeg`` (module docstring)."""
    if source.startswith("http://"):
        return "mjpeg"
    if source.startswith("gst:"):
        return "gstreamer"
    if source.isdigit() or source.startswith("/dev/video"):
        return "v4l2"
    return "ffmpeg"


@cache
def _has_gstreamer() -> bool:
    for line in cv2.getBuildInformation().splitlines():
        if line.strip().startswith("GStreamer:"):
            return line.split(":", 1)[1].strip().upper().startswith("YES")
    return False


def gstreamer_problem(source: str) -> str | None:
    """Why ``gst:`` ``source`` cannot open here, or None."""
    if not source[4:].strip():
        return "gst: needs a pipeline, e.g. gst:libcamerasrc ! video/x-raw,width=640," \
            "height=480 ! videoconvert"
    if not _has_gstreamer():
        return (f"this OpenCV ({cv2.__version__}) was built without GStreamer (PyPI's "
                "opencv-python wheels are); install the distribution's OpenCV (python3-"
                "opencv on Raspberry Pi OS or JetPack) into the environment, or use a V4L2 "
                "device or an MJPEG/RTSP stream")
    return None


def gstreamer_pipeline(source: str) -> str:
    """The pipeline of ``gst:`` ``source``, ending in an ``appsink`` that keeps only the
    newest buffer (appended when the pipeline has no sink of its own)."""
    p = source[4:].strip()
    if "appsink" in p:
        return p
    return f"{p} ! videoconvert ! appsink drop=true max-buffers=1 sync=false"


def driver_capture_s(pos_msec: float, rx_s: float) -> float | None:
    """The driver's capture time (s, local monotonic clock) from V4L2's
    ``CAP_PROP_POS_MSEC``, or None when it cannot be one: not finite, after the receive
    time, or more than MAX_DRIVER_AGE_S before it (a driver stamping another clock, or
    none)."""
    t = pos_msec * 1e-3
    if not (t == t and abs(t) != float("inf")):
        return None
    age = rx_s - t
    return t if 0.0 <= age <= MAX_DRIVER_AGE_S else None


def _fourcc_text(v: float) -> str:
    n = int(v)
    return "".join(chr((n >> (8 * k)) & 0xFF) for k in range(4)).strip("\0")


def _open(src: int | str, api: int, params: list[int], timeout_s: float, what: str) -> Any:
    box: dict[str, Any] = {}

    def _run() -> None:
        try:
            box["cap"] = cv2.VideoCapture(src, api, params)
        except cv2.error as exc:
            box["err"] = str(exc)

    th = threading.Thread(target=_run, daemon=True)
    th.start()
    th.join(timeout_s)
    if th.is_alive():
        raise CaptureError(f"camera {what}: open timed out after {timeout_s} s")
    cap = box.get("cap")
    if cap is None or not cap.isOpened():
        raise CaptureError(f"cannot open camera {what}"
                           + (f": {box['err']}" if "err" in box else ""))
    return cap


def _apply_v4l2(cap: Any, s: CaptureSettings, what: str) -> str:
    """Ask the device for ``s`` and read back what it gives; raises for a size other than
    asked (the calibration is for that size), returns a note on the rest."""
    if s.fourcc:
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*s.fourcc.upper()))
    if s.width_px:
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, s.width_px)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, s.height_px)
    if s.fps:
        cap.set(cv2.CAP_PROP_FPS, s.fps)
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    fourcc, fps = _fourcc_text(cap.get(cv2.CAP_PROP_FOURCC)), float(cap.get(cv2.CAP_PROP_FPS))
    if s.width_px and (w, h) != (s.width_px, s.height_px):
        raise CaptureError(f"camera {what}: asked {s.width_px}x{s.height_px}, the device "
                           f"gives {w}x{h} ({fourcc or '?'} at {fps:g} fps)")
    notes = []
    if s.fourcc and fourcc.upper() != s.fourcc.upper():
        notes.append(f"format {fourcc or '?'} instead of {s.fourcc.upper()}")
    if s.fps and abs(fps - s.fps) > 0.05 * s.fps:
        notes.append(f"{fps:g} fps instead of {s.fps:g}")
    return f"{w}x{h} {fourcc or '?'} at {fps:g} fps" + (
        f" (warning: {', '.join(notes)})" if notes else "")


class CvCapture:
    """One OpenCV capture: opened by kind, read as ``(image, capture_monotonic_s)``."""

    def __init__(self, source: str, open_timeout_s: float, read_timeout_s: float,
                 settings: CaptureSettings | None = None) -> None:
        s = settings or CaptureSettings()
        self.kind = source_kind(source)
        self.source = source
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, int(open_timeout_s * 1000),
                  cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(read_timeout_s * 1000)]
        self.note = ""
        if self.kind == "gstreamer":
            why = gstreamer_problem(source)
            if why:
                raise CaptureError(f"camera {source!r}: {why}")
            self._cap = _open(gstreamer_pipeline(source), cv2.CAP_GSTREAMER, [],
                              open_timeout_s, repr(source))
        elif self.kind == "v4l2":
            dev: int | str = int(source) if source.isdigit() else source
            self._cap = _open(dev, cv2.CAP_V4L2, params, open_timeout_s, repr(source))
            self.note = _apply_v4l2(self._cap, s, repr(source))
        else:
            if source.startswith(("rtsp://", "rtsps://")):
                # FFmpeg's options for this process's captures (read at open)
                os.environ["OPENCV_FFMPEG_CAPTURE_OPTIONS"] = \
                    f"rtsp_transport;{s.rtsp_transport}"
            self._cap = _open(source, cv2.CAP_FFMPEG, params, open_timeout_s, repr(source))

    def read(self) -> tuple[Any, float, float | None]:
        """``(image, rx_monotonic_s, capture_monotonic_s)``; raises CaptureError when the
        source ends or fails."""
        ok, img = self._cap.read()
        rx = time.monotonic()
        if not ok or img is None:
            raise CaptureError(f"camera {self.source!r}: read failed (end of stream or "
                               "device gone)")
        cap_s = None
        if self.kind == "v4l2":  # an implausible stamp: receive - latency (doctor fails it)
            cap_s = driver_capture_s(float(self._cap.get(cv2.CAP_PROP_POS_MSEC)), rx)
        return img, rx, cap_s

    def close(self) -> None:
        self._cap.release()
