"""`companion teach`: record the desired feature vector b* from the live image at the
current (desired) pose and save it for `companion run --desired FILE`.

``b*_W = R_WB q`` with ``q`` the features of the current image (body frame) and
``R_WB`` the attitude at the frame's capture time; averaged over ``n_frames`` frames.
The image's bearings in the world frame (``bearings_W = R_WB p_i``, averaged, marks matched
to the first frame's) are saved too: they are the desired image of the compass-free
heading (``controller.heading.source: target``, docs/derivation.md section 8), which then
holds the heading relative to the target that the autopilot reported at teach time.
"""

from __future__ import annotations

import time

import numpy as np
import yaml

from companion.configtools import ConfigError, load_yaml
from companion.daemon.attitude import AttitudeHistory
from companion.daemon.config import RunConfig
from companion.daemon.edges import make_frame_processor, make_link
from companion.daemon.measure import Measurement
from companion.frames import euler_to_R_WB
from companion.ibvs.features import FeatureError, compute_features
from companion.link.clock import ClockMap
from companion.link.mavlink_io import LinkError
from companion.vision.camera import CameraError, CameraReader, open_camera


def load_desired(path: str) -> dict[str, object]:
    """The desired image saved by :func:`teach`, as controller overrides:
    ``desired.b_star_W`` and, when the file has them, ``desired.bearings_W``."""
    data = load_yaml(path)
    v = data.get("b_star_W")
    if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, int | float)
                                                          for x in v)):
        raise ConfigError(path, "b_star_W", "expected a list of 3 numbers")
    ov: dict[str, object] = {"desired.b_star_W": [float(x) for x in v]}
    b = data.get("bearings_W")
    if b is not None:
        if not (isinstance(b, list) and len(b) >= 3 and all(
                isinstance(r, list) and len(r) == 3 and all(isinstance(x, int | float)
                                                            for x in r) for r in b)):
            raise ConfigError(path, "bearings_W", "expected a list of >= 3 lists of 3 numbers")
        ov["desired.bearings_W"] = [[float(x) for x in r] for r in b]
    return ov


def _matched(first: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``b``'s rows in the order of their nearest rows of ``first`` (a static vehicle)."""
    d = np.linalg.norm(first[:, None, :] - b[None, :, :], axis=-1)
    return b[np.argmin(d, axis=1)]


def teach(rc: RunConfig, out_path: str, n_frames: int = 30, timeout_s: float = 30.0) -> int:
    lk, cam = rc.link, rc.camera
    link = make_link(rc)
    try:
        link.wait_autopilot(lk.connect_timeout_s, lk.autopilot)
    except LinkError as exc:
        print(f"companion: error: {exc}")
        return 3
    proc = make_frame_processor(rc)
    try:
        reader: CameraReader[Measurement] = open_camera(cam.source, proc, cam.open_timeout_s,
                                                        cam.read_timeout_s,
                                                        cam.timestamp_headers, cam.capture)
    except CameraError as exc:
        print(f"companion: error: {exc}")
        return 4
    from companion.link.autopilot import AutopilotProfile

    assert link.peer is not None
    prof = AutopilotProfile(link.peer.flavour)
    link.request_streams(prof, prof.streams(lk.attitude_rate_hz))
    hist, clock = AttitudeHistory(), ClockMap()
    eta = np.asarray(rc.controller.desired.normal_W, dtype=float)
    got: list[np.ndarray] = []
    bearings: list[np.ndarray] = []
    seen = 0
    deadline = time.monotonic() + timeout_s
    try:
        while len(got) < n_frames and time.monotonic() < deadline:
            msg = link.recv(0.005)
            now = time.monotonic()
            if msg is not None and msg.get_type() == "ATTITUDE":
                t = msg.time_boot_ms * 1e-3
                clock = clock.add(now, t)
                hist.add(t, euler_to_R_WB(msg.roll, msg.pitch, msg.yaw))
            cnt, m = reader.latest()
            if cnt == seen or m is None or m.bearings_B is None or not clock.synced:
                continue
            seen = cnt
            t_cap = (m.capture_time_boot_us * 1e-6 if m.capture_time_boot_us is not None
                     else clock.boot_at(m.rx_monotonic_s) - cam.latency_s)
            try:
                R = hist.at(t_cap)
                f = compute_features(m.bearings_B, R.T @ eta)
            except (ValueError, FeatureError):
                continue
            got.append(R @ np.asarray(f.q))
            bw = np.asarray(m.bearings_B, dtype=float) @ R.T
            bearings.append(bw if not bearings else _matched(bearings[0], bw))
    finally:
        reader.close()
        link.close()
    if len(got) < n_frames:
        print(f"companion: error: only {len(got)} of {n_frames} frames with the whole target "
              f"within {timeout_s:.0f} s")
        return 4
    b = np.mean(got, axis=0)
    spread = float(np.max(np.linalg.norm(np.asarray(got) - b, axis=1)))
    bw = np.mean(bearings, axis=0)
    bw /= np.linalg.norm(bw, axis=1, keepdims=True)
    with open(out_path, "w", encoding="utf-8") as fh:
        yaml.safe_dump({"b_star_W": [float(x) for x in b],
                        "bearings_W": [[float(x) for x in r] for r in bw],
                        "normal_W": eta.tolist(), "frames": len(got),
                        "max_deviation": spread}, fh)
    print(f"companion: taught b* = {np.round(b, 5).tolist()} from {len(got)} frames "
          f"(max deviation {spread:.2g}) -> {out_path}")
    return 0
