"""`companion latency CONFIG`: measure the camera's latency on the bench (edge: the link,
the camera, the wall clock; the fit is :mod:`companion.vision.latency_fit`).

Props off, the target in view: hold the vehicle by hand and turn it about all axes
(about 0.5 rad/s, a few degrees each way) for the run. The daemon's own pieces do the
work: the link (streams as for the daemon), the clock map from ATTITUDE, the camera
with the daemon's frame processor. Each frame's receive time is mapped to the autopilot
clock as the daemon maps it, so the result is what ``camera.latency_s`` should be.
Read-only: nothing is sent but the heartbeat, TIMESYNC and the stream requests.
"""

from __future__ import annotations

import time

import numpy as np

from companion.daemon.attitude import attitude_problem
from companion.daemon.config import RunConfig
from companion.daemon.edges import make_frame_processor, make_link
from companion.daemon.inbound import say
from companion.daemon.measure import Measurement
from companion.frames import euler_to_R_WB
from companion.link.autopilot import AutopilotProfile
from companion.link.clock import ClockMap
from companion.link.mavlink_io import LinkError, MavlinkLink
from companion.vision.camera import CameraError, CameraReader, open_camera
from companion.vision.latency_fit import LatencyFit, fit_latency


def _open_link(rc: RunConfig) -> MavlinkLink:
    link = make_link(rc)
    try:
        link.wait_autopilot(rc.link.connect_timeout_s, rc.link.autopilot)
    except LinkError:
        link.close()
        raise
    return link


def record_and_fit(rc: RunConfig, duration_s: float) -> LatencyFit:
    """Record ``duration_s`` of frames and attitude, then fit; raises LinkError /
    CameraError when either cannot be opened."""
    link = _open_link(rc)
    assert link.peer is not None
    prof = AutopilotProfile(link.peer.flavour, rc.link.safe_mode)
    link.request_streams(prof, prof.streams(rc.link.attitude_rate_hz))
    cam = rc.camera
    proc = make_frame_processor(rc)
    try:
        reader: CameraReader[Measurement] = open_camera(
            cam.source, proc, cam.open_timeout_s, cam.read_timeout_s, cam.timestamp_headers,
            cam.capture)
    except CameraError:
        link.close()
        raise
    say(f"camera {cam.source}: {reader.describe()}")
    say(f"recording {duration_s:g} s: turn the vehicle by hand about all axes, the target "
        "in view")
    clock = ClockMap()
    att_t: list[float] = []
    att_R: list[np.ndarray] = []
    rx_boot: list[float] = []
    dirs: list[np.ndarray] = []
    picked = 0
    t0 = time.monotonic()
    t_hb = t_say = -1e9
    try:
        while (now := time.monotonic()) - t0 < duration_s:
            if now - t_hb >= 1.0:
                t_hb = now
                link.heartbeat()
            msg = link.recv(0.005)
            if msg is not None and msg.get_type() == "ATTITUDE" and not attitude_problem(
                    msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed,
                    msg.yawspeed):  # the daemon's own screen (non-finite, out of range)
                t = msg.time_boot_ms * 1e-3
                clock, ok = clock.add_checked(time.monotonic(), t)
                if ok and (not att_t or t > att_t[-1]):
                    att_t.append(t)
                    att_R.append(euler_to_R_WB(msg.roll, msg.pitch, msg.yaw))
            cnt, m = reader.latest()
            if cnt != picked and m is not None:
                picked = cnt
                if m.bearings_B is not None and clock.synced:
                    rx_boot.append(clock.boot_at(m.rx_monotonic_s))
                    d = m.bearings_B.mean(axis=0)
                    dirs.append(d / np.linalg.norm(d))
            if reader.error:
                raise CameraError(reader.error)
            if now - t_say >= 2.0:
                t_say = now
                say(f"... {now - t0:.0f} s: {len(rx_boot)} frames with the target, "
                    f"{len(att_t)} attitudes")
    finally:
        reader.close()
        link.close()
    if len(rx_boot) < 2 or len(att_t) < 2:
        return LatencyFit(None, np.nan, np.nan, np.nan, 0,
                          f"{len(rx_boot)} frames with the target and {len(att_t)} "
                          "attitudes recorded: the target must stay in view")
    return fit_latency(np.array(rx_boot), np.array(dirs), np.array(att_t), np.array(att_R))


def run_latency(rc: RunConfig, duration_s: float) -> int:
    """The command: 0 with a measured latency, 1 without one (the reason said), 3 when
    the link or the camera cannot be opened."""
    try:
        fit = record_and_fit(rc, duration_s)
    except (LinkError, CameraError) as exc:
        print(f"companion: error: {exc}", flush=True)
        return 3
    if not fit.ok:
        say(f"no latency measured: {fit.reason}")
        return 1
    assert fit.latency_s is not None
    say(f"camera latency (capture -> receive, on the autopilot clock): "
        f"{1e3 * fit.latency_s:.1f} ms over {fit.n_pairs} frame pairs; residual "
        f"{1e3 * fit.residual_rad:.2f} mrad (at 0 ms: {1e3 * fit.residual_at_zero_rad:.2f}), "
        f"body rate {fit.rate_rms_rad_s:.2f} rad/s rms")
    say(f"set camera.latency_s: {fit.latency_s:.3f}" + (
        "  (this source has capture timestamps of its own: the daemon uses those)"
        if rc.camera.timestamps == "auto" and rc.camera.source.startswith("http") else ""))
    return 0
