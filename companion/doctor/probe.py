"""`companion doctor`'s measurements (edge: the MAVLink link, the camera, /proc, the disk).

Read-only: it sends HEARTBEAT, the daemon's own stream requests (SET_MESSAGE_INTERVAL,
and REQUEST_DATA_STREAM on ArduPilot, :meth:`MavlinkLink.request_streams`),
PARAM_REQUEST_READ, MAV_CMD_REQUEST_MESSAGE (AUTOPILOT_VERSION) and TIMESYNC; never an
arm, a mode change or a PARAM_SET. The pieces are the daemon's: :class:`MavlinkLink`,
:func:`open_camera` with the daemon's :class:`FrameProcessor`, :class:`ClockMap`,
:class:`HoverEstimate` with ``daemon.hover``, and the daemon's parameter decoding.

One loop on the link for ``window_s`` (local seconds; it ends early, after
:data:`MIN_WINDOW_S`, once every measurement has its answer), while the camera's reader
thread runs the frame processor on the newest frames.
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from itertools import pairwise
from typing import Any

import numpy as np

from companion.daemon.config import RunConfig
from companion.daemon.edges import make_frame_processor, make_link
from companion.daemon.handover import EKF_POS_FLAGS, safety_params
from companion.daemon.hover import HoverEstimate
from companion.daemon.inbound import param_value, rc_value
from companion.daemon.measure import FrameProcessor, Measurement
from companion.doctor.facts import (
    CameraFacts,
    ClockFacts,
    Facts,
    HostFacts,
    HoverFacts,
    LinkFacts,
    StreamFacts,
)
from companion.link.autopilot import AutopilotProfile, Flavour, ModeKind
from companion.link.clock import ClockMap
from companion.link.mavlink_io import LinkError, MavlinkLink
from companion.logs.tlog_rotate import numbered
from companion.vision.calibration import load_calibration
from companion.vision.camera import CameraError, CameraFrame, CameraReader, open_camera

MIN_WINDOW_S = 3.0  # the streams' rates are measured over at least this long
RATE_SETTLE_S = 0.5  # after the stream request, before the rates are counted
RETRY_S = 1.0  # unanswered PARAM_REQUEST_READ / REQUEST_MESSAGE sent again
VERSION_TRIES = 3
OPTIONAL_AFTER_S = 1.5  # the safe mode's streams are asked for if not seen by then
TARGET_FRAMES = 5  # frames with the whole target that make "seen" settled
TARGET_TRIES = 30  # frames without it that make "not seen" settled
MSG_AUTOPILOT_VERSION = 148
_HOVERING = (ModeKind.SAFE, ModeKind.HOLD, ModeKind.CONTROL)  # as the daemon measures
_STAMPED = ("ATTITUDE", "ATTITUDE_TARGET")  # streams with time_boot_ms

Say = Callable[[str], None]


@dataclass(frozen=True)
class _FrameRow:
    seq: int
    rx_s: float
    t_cap_us: int | None
    size: tuple[int, int] | None
    seen: bool
    reason: str
    process_s: float
    cap_mono_s: float | None = None  # the driver's capture time (V4L2)


class _Recorder:
    """The daemon's frame processor, noting what doctor measures of each frame (in the
    camera's reader thread; list.append is atomic)."""

    def __init__(self, proc: FrameProcessor) -> None:
        self.proc = proc
        self.rows: list[_FrameRow] = []

    def __call__(self, frame: CameraFrame) -> Measurement:
        m = self.proc(frame)
        img = frame.image
        size = (int(img.shape[1]), int(img.shape[0])) if isinstance(img, np.ndarray) and \
            img.ndim in (2, 3) and img.size else None
        self.rows.append(_FrameRow(frame.seq, frame.rx_monotonic_s, frame.capture_time_boot_us,
                                   size, m.bearings_B is not None, m.reason, m.process_s,
                                   frame.capture_monotonic_s))
        return m


def cpu_times() -> tuple[float, float] | None:
    """(idle, total) jiffies of all cores (/proc/stat), None off Linux."""
    try:
        with open("/proc/stat", encoding="ascii") as fh:
            f = [float(x) for x in fh.readline().split()[1:9]]
    except (OSError, ValueError):
        return None
    return f[3] + f[4], sum(f)


class _Collect:
    """The link's side of the window: every autopilot message updates the facts."""

    def __init__(self, rc: RunConfig, link: MavlinkLink, t0: float) -> None:
        self.rc, self.link, self.t0 = rc, link, t0
        assert link.peer is not None
        self.prof = AutopilotProfile(link.peer.flavour, rc.link.safe_mode)
        self.streams = self.prof.streams(rc.link.attitude_rate_hz)
        fl = link.peer.flavour
        want = [self.prof.hover_param, *(n for n, _ in self.prof.required_params())]
        if fl is Flavour.PX4:
            want.append("COM_OF_LOSS_T")
        self.params_needed = tuple(dict.fromkeys(want))  # the checks' own: waited for
        # the safe mode's (RC mapping, RC3 range, dead zone): asked, not waited for
        self.params_asked = tuple(dict.fromkeys((*want, *safety_params(fl))))
        self.params: dict[str, float] = {}
        self.param_t = -1e9
        self.version: int | None = None
        self.version_tries, self.version_t = 0, -1e9
        self.clock, self.att_map = ClockMap(), ClockMap()
        self.times: dict[str, list[float]] = {s.message: [] for s in self.streams}
        self.seen: set[str] = set()
        self.optional_asked = False
        self.hover = HoverEstimate()
        self.hover_note = ""
        self.omega_rad_s = 0.0
        self.mode_name, self.mode_kind, self.armed = "?", ModeKind.OTHER, False
        self.ekf_pos: bool | None = None
        self.pos_seen = False
        self.rc_throttle_us: int | None = None
        self.ts_sent, self.ts_t = 0, -1e9
        self.rtt_s: list[float] = []
        self.lag_s: list[float] = []
        self.hb_t = -1e9
        self.bytes_in = 0
        link.request_streams(self.prof, self.streams)
        self.t_req = time.monotonic()

    # ---------------------------------------------------------------- timers
    def timers(self, now: float) -> None:
        lk = self.link
        if now - self.hb_t >= 1.0:
            self.hb_t = now
            lk.heartbeat()
        if now - self.ts_t >= self.rc.link.timesync_period_s:
            self.ts_t = now
            self.ts_sent += 1
            lk.timesync(time.monotonic_ns())
        if now - self.param_t >= RETRY_S and len(self.params) < len(self.params_asked):
            self.param_t = now
            for name in self.params_asked:
                if name not in self.params:
                    lk.param_request(name)
        if self.version is None and self.version_tries < VERSION_TRIES and \
                now - self.version_t >= RETRY_S:
            self.version_t, self.version_tries = now, self.version_tries + 1
            lk.request_message(MSG_AUTOPILOT_VERSION)
        if not self.optional_asked and now - self.t_req >= OPTIONAL_AFTER_S:
            self.optional_asked = True  # as the daemon: only what does not arrive
            for st in self.prof.optional_streams():
                if st.message not in self.seen:
                    lk.request_interval(st)

    def hover_settled(self) -> bool:
        """Measured, or not measurable (disarmed, not in a hovering mode)."""
        measured = self.hover.n > 0 and self.hover.done(0.0, self.rc.daemon.hover)
        return measured or not self.armed or self.mode_kind not in _HOVERING

    def settled(self) -> bool:
        return (all(n in self.params for n in self.params_needed)
                and (self.version is not None or self.version_tries >= VERSION_TRIES)
                and len(self.rtt_s) >= 2 and self.hover_settled())

    # ---------------------------------------------------------------- messages
    def handle(self, msg: Any, now: float) -> None:
        typ = msg.get_type()
        self.bytes_in += len(msg.get_msgbuf())
        self.seen.add(typ)
        t: float | None = None
        if typ == "ATTITUDE":
            t = msg.time_boot_ms * 1e-3
            self.clock, _ = self.clock.add_checked(now, t)
            self.att_map = self.att_map.add(now, t)
            w = (msg.rollspeed, msg.pitchspeed, msg.yawspeed)
            if all(math.isfinite(x) for x in w):
                self.omega_rad_s = float(np.linalg.norm(w))
        elif typ == "ATTITUDE_TARGET":
            t = msg.time_boot_ms * 1e-3
            self._hover(t, float(msg.thrust))
        elif typ == "HEARTBEAT":
            p = self.link.peer
            if p is not None and msg.get_srcComponent() == p.component_id:
                hv = self.prof.heartbeat(msg.base_mode, msg.custom_mode)
                self.mode_name, self.mode_kind, self.armed = hv.mode_name, hv.kind, hv.armed
        elif typ == "PARAM_VALUE":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
            if name in self.params_asked and math.isfinite(msg.param_value):
                self.params[name] = param_value(msg, self.prof.flavour)
        elif typ == "AUTOPILOT_VERSION":
            self.version = int(msg.flight_sw_version)
        elif typ == "TIMESYNC" and msg.tc1 != 0:
            back = time.monotonic_ns()
            rtt = (back - msg.ts1) * 1e-9
            if 0.0 < rtt < 5.0:
                self.rtt_s.append(rtt)
                mid = 0.5 * (msg.ts1 + back) * 1e-9
                if 0.0 < rtt < 0.2:  # the daemon's bound for a clock sample
                    self.clock, _ = self.clock.add_checked(mid, msg.tc1 * 1e-9)
                if self.att_map.synced:
                    self.lag_s.append(msg.tc1 * 1e-9 - self.att_map.boot_at(mid))
        elif typ == "LOCAL_POSITION_NED":
            self.pos_seen = self.pos_seen or all(math.isfinite(v)
                                                 for v in (msg.x, msg.y, msg.z))
        elif typ == "EKF_STATUS_REPORT":  # the daemon's precedence: EKF flags first
            self.ekf_pos = bool(int(msg.flags) & EKF_POS_FLAGS)
        elif typ == "RC_CHANNELS":
            ch = int(self.params.get("RC_MAP_THROTTLE" if self.prof.flavour is Flavour.PX4
                                     else "RCMAP_THROTTLE", 3) or 3)
            self.rc_throttle_us = rc_value(msg, ch) or None
        if typ in self.times and now >= self.t_req + RATE_SETTLE_S:
            if t is None:
                t = self.clock.boot_at(now) if self.clock.synced else None
            if t is not None:
                self.times[typ].append(t)

    def _hover(self, t: float, thrust: float) -> None:
        hp = self.rc.daemon.hover
        if not (self.armed and self.mode_kind in _HOVERING):
            self.hover = HoverEstimate()
            where = f"in {self.mode_name}" if self.armed else "disarmed"
            self.hover_note = (f"the vehicle is {where}, not hovering in "
                               f"{self.prof.hold_modes_text}: the hover throttle cannot be "
                               "measured (on the ground?)")
            return
        if self.hover.n > 0 and self.hover.done(t, hp):
            return  # measured: keep the window
        self.hover = self.hover.add(t, thrust, self.omega_rad_s, hp)
        self.hover_note = ""

    # ---------------------------------------------------------------- results
    def stream_facts(self) -> tuple[StreamFacts, ...]:
        out = []
        for st in self.streams:
            ts = sorted(self.times[st.message])
            gaps = np.diff(ts) if len(ts) > 1 else np.zeros(0)
            out.append(StreamFacts(st.message, st.rate_hz, len(ts),
                                   ts[-1] - ts[0] if ts else 0.0,
                                   float(gaps.max()) if gaps.size and st.message in _STAMPED
                                   else None))
        return tuple(out)

    def hover_facts(self) -> HoverFacts:
        hp = self.rc.daemon.hover
        if self.hover.n and self.hover.done(0.0, hp):
            return HoverFacts(float(self.hover.throttle), self.hover.n, "")
        why = self.hover_note or self.hover.problem(hp) or "no ATTITUDE_TARGET"
        if "ATTITUDE_TARGET" not in self.seen:
            why = "no ATTITUDE_TARGET from the autopilot"
        return HoverFacts(None, self.hover.n, why)

    def clock_facts(self) -> ClockFacts:
        return ClockFacts(self.ts_sent, tuple(self.rtt_s),
                          self.clock.rate if self.clock.synced else None, self.clock.rejected,
                          float(np.median(self.lag_s)) if self.lag_s else None)


def _quiet(fn: Callable[[], Any]) -> Any:
    """The link's own ``companion: ...`` lines go to stderr: stdout is the table."""
    with contextlib.redirect_stdout(sys.stderr):
        return fn()


def _camera_facts(src: str, rows: list[_FrameRow], error: str, latency_s: list[float]
                  ) -> CameraFacts:
    if not rows:
        return CameraFacts(src, error or "no frame processed")
    seqs = [r.seq for r in rows]
    src_frames = seqs[-1] - seqs[0] + 1 if all(b > a for a, b in pairwise(seqs)) else None
    return CameraFacts(src, error, len(rows), rows[-1].rx_s - rows[0].rx_s, src_frames,
                       dict(Counter(r.size for r in rows if r.size is not None)),
                       sum(r.t_cap_us is not None for r in rows), tuple(latency_s),
                       sum(r.seen for r in rows),
                       dict(Counter(r.reason for r in rows if not r.seen)),
                       tuple(r.process_s for r in rows),
                       tuple(r.rx_s - r.cap_mono_s for r in rows if r.cap_mono_s is not None))


def _host(rc: RunConfig, cpu0: tuple[float, float] | None, bytes_per_s: float | None
          ) -> HostFacts:
    cpu1 = cpu_times()
    idle = None
    if cpu0 is not None and cpu1 is not None and cpu1[1] > cpu0[1]:
        idle = (cpu1[0] - cpu0[0]) / (cpu1[1] - cpu0[1])
    try:
        load: float | None = os.getloadavg()[0]
    except OSError:
        load = None
    path = rc.daemon.tlog
    free = None
    existing = 0.0
    if path:
        d = os.path.dirname(os.path.abspath(path))
        while not os.path.isdir(d) and os.path.dirname(d) != d:
            d = os.path.dirname(d)  # where --out would create it
        with contextlib.suppress(OSError):
            free = shutil.disk_usage(d).free / 1e6
        k = 0
        while os.path.exists(numbered(path, k)) or k == 0:
            with contextlib.suppress(OSError):
                existing += os.path.getsize(numbered(path, k)) / 1e6
            k += 1
    return HostFacts(os.cpu_count() or 1, load, idle, path, free, existing, bytes_per_s)


def probe(rc: RunConfig, window_s: float, say: Say) -> Facts:
    """Measure for at most ``window_s`` (plus the connect and camera-open time-outs)."""
    lk, cam = rc.link, rc.camera
    cpu0 = cpu_times()
    say(f"waiting for the autopilot's heartbeat on {lk.url} "
        f"(link.connect_timeout_s {lk.connect_timeout_s:g} s)")
    link_facts = LinkFacts(lk.url)
    link: MavlinkLink | None = None
    col: _Collect | None = None
    try:
        link = _quiet(lambda: make_link(rc))
        link.wait_autopilot(lk.connect_timeout_s, lk.autopilot)
    except LinkError as exc:
        link_facts = LinkFacts(lk.url, str(exc))
        if link is not None:
            _quiet(link.close)
            link = None
    calib = load_calibration(cam.calibration)
    rec = _Recorder(make_frame_processor(rc, calib))
    say(f"opening the camera {cam.source} (camera.open_timeout_s {cam.open_timeout_s:g} s)")
    reader: CameraReader[Measurement] | None = None
    cam_error = ""
    try:
        reader = open_camera(cam.source, rec, cam.open_timeout_s, cam.read_timeout_s,
                             cam.timestamp_headers, cam.capture)
        reader.wait_first(cam.open_timeout_s)
    except CameraError as exc:
        cam_error = str(exc)
    t0 = time.monotonic()
    say(f"measuring for up to {window_s:g} s: streams, parameters, hover, clock, "
        "camera, target")
    if link is not None:
        col = _Collect(rc, link, t0)
    next_say = t0 + 2.0
    picked = 0
    latency_s: list[float] = []
    try:
        while True:
            now = time.monotonic()
            el = now - t0
            cam_done = reader is None or reader.error is not None or \
                sum(r.seen for r in rec.rows) >= TARGET_FRAMES or len(rec.rows) >= TARGET_TRIES
            if el >= window_s or (el >= MIN_WINDOW_S and cam_done and
                                  (col is None or col.settled())):
                break
            if now >= next_say:
                next_say = now + 2.0
                say(f"... {el:.0f} s: {len(rec.rows)} frames"
                    + (f", {len(col.params)} of {len(col.params_asked)} parameters, hover "
                       f"{'measured' if col.hover_facts().throttle is not None else 'pending'}"
                       if col is not None else ""))
            if col is None:
                time.sleep(0.02)
                continue
            msg = col.link.recv(0.01)
            if msg is not None:
                col.handle(msg, time.monotonic())
            with contextlib.suppress(OSError):  # a link gone mid-window: its rows say so
                col.timers(time.monotonic())
            if reader is not None:  # as the daemon's loop: mapped when picked up
                cnt, m = reader.latest()
                if cnt != picked and m is not None:
                    picked = cnt
                    if m.capture_time_boot_us is not None and col.clock.synced:
                        latency_s.append(col.clock.boot_at(m.rx_monotonic_s)
                                         - m.capture_time_boot_us * 1e-6)
        if reader is not None and reader.error:
            cam_error = reader.error
    finally:
        if reader is not None:
            reader.close()
        if link is not None:
            _quiet(link.close)
    wall = time.monotonic() - t0
    if col is None:
        return Facts(link_facts, camera=_camera_facts(cam.source, rec.rows, cam_error, []),
                     host=_host(rc, cpu0, None), window_s=wall)
    assert link is not None and link.peer is not None
    p = link.peer
    link_facts = LinkFacts(lk.url, "", p.flavour.value, p.system_id, p.component_id,
                           col.version, col.mode_name, col.mode_kind.value, col.armed)
    return Facts(link_facts, col.stream_facts(),
                 tuple(s.message for s in col.prof.optional_streams()
                       if s.message in col.seen),
                 col.ekf_pos if col.ekf_pos is not None else col.pos_seen,
                 col.rc_throttle_us, dict(col.params), col.params_asked,
                 col.hover_facts(), col.clock_facts(),
                 _camera_facts(cam.source, rec.rows, cam_error, latency_s),
                 _host(rc, cpu0, col.bytes_in / wall if wall > 0 else None), wall)

