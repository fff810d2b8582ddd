"""`companion doctor`'s camera, calibration and target rows (pure): below
:data:`FPS_WARN` a warning, below 2 frames per ``daemon.machine.target_lost_max_s`` a
failure; a frame size other than the calibration's a failure (the daemon refuses those
frames); capture times that are not the autopilot's clock a failure; the target not found
by the daemon's detector in any frame a failure; a lens model that does not invert or
folds back inside the image a failure."""

from __future__ import annotations

import math

import numpy as np

from companion.daemon.config import RunConfig
from companion.doctor.checks import Check, Status, fmt, skip
from companion.doctor.facts import CameraFacts
from companion.vision.bearings import undistort_normalized
from companion.vision.calibration import CameraCalibration

FPS_WARN = 15.0
TARGET_MIN_RATIO = 0.8  # frames with the whole target, of the frames processed
LATENCY_WARN_S = 0.1
LATENCY_FAIL_S = 0.5  # the daemon pairs frames with attitude for at most 0.5 s
AHEAD_FAIL_S = 0.02  # a capture time after its own receive: not the autopilot's clock


def camera_checks(rc: RunConfig, calib: CameraCalibration, c: CameraFacts | None
                  ) -> list[Check]:
    if c is None or (c.error and not c.frames):
        why = c.error if c is not None else "not opened"
        return [Check("camera", Status.FAIL, "no frames", f"{why}: check camera.source / "
                      "--camera, the cable, the stream's server"),
                skip("camera size", "no frames"), skip("camera timestamps", "no frames"),
                skip("target", "no frames")]
    out = []
    fps = c.fps
    need = 2.0 / rc.daemon.machine.target_lost_max_s
    value = fmt(fps, "fps")
    if c.error:
        out.append(Check("camera", Status.FAIL, value, f"stopped: {c.error}", fps))
    elif fps is None or fps < need:
        out.append(Check("camera", Status.FAIL, value, f"{c.frames} frames: fewer than 2 per "
                         f"daemon.machine.target_lost_max_s ({need:g} fps); the target would "
                         "count as lost", fps))
    elif fps < FPS_WARN:
        out.append(Check("camera", Status.WARN, value, f"below {FPS_WARN:g} fps: the law "
                         "sees the image late and seldom; raise the camera's rate", fps))
    else:
        proc = f", detection + bearings median {1e3 * float(np.median(c.process_s)):.1f} ms" \
            if c.process_s else ""
        out.append(Check("camera", Status.PASS, value, f"{c.frames} frames in "
                         f"{c.wall_s:.1f} s from {c.source}{proc}", fps))
    want = (calib.width_px, calib.height_px)
    sizes = ", ".join(f"{w}x{h}" for w, h in c.sizes)
    if set(c.sizes) == {want}:
        out.append(Check("camera size", Status.PASS, sizes, "as the calibration"))
    else:
        out.append(Check("camera size", Status.FAIL, sizes or "-", f"frames are {sizes}, the "
                         f"calibration {want[0]}x{want[1]}: the daemon refuses them; set the "
                         "camera's resolution or calibrate at this one"))
    out.append(_timestamps(rc, c))
    out.append(_target(rc, c))
    return out


def _timestamps(rc: RunConfig, c: CameraFacts) -> Check:
    cam = rc.camera
    if cam.timestamps == "auto" and c.stamped == 0 and c.driver_latency_s:
        return _driver_stamps(c)
    if cam.timestamps == "latency" or c.stamped == 0:
        why = "camera.timestamps: latency" if cam.timestamps == "latency" else \
            f"no {' / '.join(cam.timestamp_headers)} part headers"
        return Check("camera timestamps", Status.WARN, f"assumed {1e3 * cam.latency_s:.0f} ms",
                     f"{why}: frames are stamped receive time - camera.latency_s, assumed, "
                     "not measured: measure it with companion latency CONFIG (docs/deploy.md "
                     "step 6)", cam.latency_s)
    if c.stamped < c.frames:
        return Check("camera timestamps", Status.FAIL, f"{c.stamped} of {c.frames}",
                     "some frames without a capture time: the stream's headers come and go")
    if not c.latency_s:
        return Check("camera timestamps", Status.WARN, "headers, latency -", "capture time "
                     "in the headers; latency not measured (no autopilot clock)")
    lat = float(np.median(c.latency_s))
    value = f"{1e3 * lat:.1f} ms"
    src = f"capture time from the MJPEG part headers ({' / '.join(cam.timestamp_headers)})"
    if lat < -AHEAD_FAIL_S:
        return Check("camera timestamps", Status.FAIL, value, f"{src} is {-1e3 * lat:.0f} ms "
                     "after its receive: not the autopilot's time_boot (a wall clock?)", lat)
    if lat > LATENCY_FAIL_S:
        return Check("camera timestamps", Status.FAIL, value, f"{src}: capture -> receive "
                     f"over {LATENCY_FAIL_S:g} s: not the autopilot's time_boot, or a "
                     "stalled pipeline", lat)
    if lat > LATENCY_WARN_S:
        return Check("camera timestamps", Status.WARN, value, f"{src}: capture -> receive "
                     f"over {1e3 * LATENCY_WARN_S:.0f} ms", lat)
    return Check("camera timestamps", Status.PASS, value, f"{src}; capture -> receive "
                 f"median over {len(c.latency_s)} frames", lat)


def _driver_stamps(c: CameraFacts) -> Check:
    """A V4L2 device's buffer timestamps (local monotonic clock): on every frame, and
    capture -> receive within the bounds of the header stamps."""
    n = len(c.driver_latency_s)
    src = "capture time from the V4L2 driver's buffer timestamps"
    if n < c.frames:
        return Check("camera timestamps", Status.FAIL, f"{n} of {c.frames}",
                     f"{src} on some frames only: the others are implausible (another "
                     "clock, or none): the daemon stamps those receive time - "
                     "camera.latency_s")
    lat = float(np.median(c.driver_latency_s))
    value = f"{1e3 * lat:.1f} ms"
    if lat > LATENCY_WARN_S:
        return Check("camera timestamps", Status.WARN, value, f"{src}: capture -> receive "
                     f"over {1e3 * LATENCY_WARN_S:.0f} ms", lat)
    return Check("camera timestamps", Status.PASS, value, f"{src}; capture -> receive "
                 f"median over {n} frames", lat)


def _target(rc: RunConfig, c: CameraFacts) -> Check:
    n = rc.n_marks()
    what = f"{n} marks ({rc.vision.detector})"
    value = f"{c.seen}/{c.frames} frames"
    why = max(c.miss_reasons.items(), key=lambda kv: kv[1])[0] if c.miss_reasons else ""
    if c.seen == 0:
        return Check("target", Status.FAIL, value, f"target not seen: {why or 'no frame'}; "
                     f"show the camera the {what} (the daemon waits for it to engage)", 0.0)
    ratio = c.seen / c.frames
    if ratio < TARGET_MIN_RATIO:
        return Check("target", Status.WARN, value, f"{what} in only {100 * ratio:.0f} % of "
                     f"the frames; else: {why}", ratio)
    return Check("target", Status.PASS, value, f"{what} found by the daemon's detector",
                 ratio)


# ------------------------------------------------------------------------- calibration
def calibration_check(calib: CameraCalibration) -> Check:
    w, h = calib.width_px, calib.height_px
    hfov = math.degrees(2.0 * math.atan(0.5 * w / calib.fx))
    value = f"hfov {hfov:.0f} deg"
    name = "calibration"
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [-0.5, h - 0.5], [w - 0.5, h - 0.5]])
    try:
        xy = undistort_normalized(corners, calib)
    except ValueError as exc:
        return Check(name, Status.FAIL, value, f"{exc} (the image corners): calibrate again",
                     hfov)
    r = float(np.max(np.linalg.norm(xy, axis=1)))
    if r >= calib.max_valid_radius:
        return Check(name, Status.FAIL, value, f"the distortion model folds back inside the "
                     f"image (corner radius {r:.2f} > {calib.max_valid_radius:.2f}): "
                     "calibrate again", hfov)
    if not 20.0 <= hfov <= 150.0:
        return Check(name, Status.WARN, value, f"fx {calib.fx:.0f} px gives a "
                     f"{hfov:.0f} deg field of view for {w} px: the right image size?", hfov)
    aspect = calib.fy / calib.fx
    off = max(abs(calib.cx - 0.5 * (w - 1)) / w, abs(calib.cy - 0.5 * (h - 1)) / h)
    if abs(aspect - 1.0) > 0.05 or off > 0.15:
        return Check(name, Status.WARN, value, f"fy/fx {aspect:.3f}, principal point "
                     f"{100 * off:.0f} % of the image off centre: a calibration of another "
                     "resolution or crop?", hfov)
    return Check(name, Status.PASS, value, f"fx {calib.fx:.1f} fy {calib.fy:.1f} px, "
                 f"principal point ({calib.cx:.1f}, {calib.cy:.1f}) of {w}x{h}, distortion "
                 f"{'none' if not calib.has_distortion else 'valid to the corners'}", hfov)
