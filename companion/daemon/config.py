"""The daemon's configuration: the ``link:``, ``camera:``, ``vision:`` and ``daemon:``
sections of the YAML file that also holds ``controller:`` (see docs/daemon.md for the
schema). Loaded once with :func:`companion.configtools.build` into frozen dataclasses;
the command line (``--mavlink``, ``--camera``) overrides ``link.url`` / ``camera.source``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from typing import Any

from companion.config import ControllerConfig, load_controller
from companion.configtools import (
    ConfigError,
    build,
    camera_source_problem,
    load_yaml,
    mavlink_url_problem,
)
from companion.daemon.failsafe import FailsafeParams
from companion.daemon.hover import HoverParams
from companion.daemon.hover_adapt import HoverAdaptParams
from companion.daemon.sink import SinkParams
from companion.daemon.states import MachineParams
from companion.link.signing import load_key
from companion.vision.capture import CaptureSettings, gstreamer_problem, source_kind

MAV_CMD_USER_1 = 31010


@dataclass(frozen=True)
class LinkConfig:
    url: str = "udpin:0.0.0.0:14540"  # any pymavlink URL; serial: /dev/ttyS0 (+ baud)
    baud: int = 921600
    autopilot: str = "auto"  # auto (from the heartbeat) | px4 | ardupilot
    system_id: int = 0  # 0: the autopilot's system id
    component_id: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    target_component: int = 1
    connect_timeout_s: float = 10.0  # wall seconds to the first heartbeat: else an error
    heartbeat_timeout_s: float = 3.0  # autopilot seconds without heartbeat (1 Hz): lost
    attitude_rate_hz: float = 100.0  # requested ATTITUDE / HIGHRES_IMU rate
    attitude_rate_min_ratio: float = 0.8  # measured / requested below this: not ok
    attitude_stale_s: float = 0.2  # autopilot seconds without ATTITUDE: stale
    safe_mode: str = ""  # "" = chosen by companion.link.safemode; px4 HOLD | POSCTL,
    # ardupilot BRAKE | ALT_HOLD | LOITER (the last two follow the throttle stick)
    hover_throttle: str = "measure"  # measure | param | value
    hover_throttle_value: float = 0.0  # with hover_throttle: value
    timesync_period_s: float = 1.0
    signing_key_file: str = ""  # "" = signing off; `companion keygen` (relative to CONFIG)
    signing_link_id: int = 0  # MAVLink 2 signing link id of our packets, 0..255
    autopilot_system_id: int = 0  # 0: the first autopilot heartbeat's
    autopilot_component_id: int = 0  # 0: the first autopilot heartbeat's

    def __post_init__(self) -> None:
        if self.autopilot not in ("auto", "px4", "ardupilot"):
            raise ValueError(f"autopilot must be auto, px4 or ardupilot, got {self.autopilot!r}")
        if not 0 <= self.system_id <= 255 or not 1 <= self.component_id <= 255:
            raise ValueError("system_id must be 0..255 (0 = the autopilot's), component_id "
                             "1..255")
        if self.safe_mode not in ("", "HOLD", "POSCTL", "BRAKE", "ALT_HOLD", "LOITER"):
            raise ValueError("safe_mode must be \"\" (chosen), HOLD or POSCTL (px4), BRAKE, "
                             f"ALT_HOLD or LOITER (ardupilot), got {self.safe_mode!r}")
        if self.hover_throttle not in ("measure", "param", "value"):
            raise ValueError("hover_throttle must be measure, param or value")
        if self.hover_throttle == "value" and not 0.05 <= self.hover_throttle_value <= 0.9:
            raise ValueError("hover_throttle: value needs hover_throttle_value in [0.05, 0.9]")
        for k in ("connect_timeout_s", "heartbeat_timeout_s", "attitude_rate_hz",
                  "attitude_stale_s", "timesync_period_s"):
            if not getattr(self, k) > 0.0:
                raise ValueError(f"{k} must be > 0")
        if self.attitude_rate_hz < 100.0:
            raise ValueError("attitude_rate_hz must be >= 100 (the law needs it)")
        if not 0.0 < self.attitude_rate_min_ratio <= 1.0:
            raise ValueError("attitude_rate_min_ratio must be in (0, 1]")
        if not 0 <= self.signing_link_id <= 255:
            raise ValueError("signing_link_id must be 0..255")
        if not 0 <= self.autopilot_system_id <= 255 or \
                not 0 <= self.autopilot_component_id <= 255:
            raise ValueError("autopilot_system_id and autopilot_component_id must be 0..255 "
                             "(0 = the first autopilot heartbeat's)")


_HTTP_TOKEN = frozenset("!#$%&'*+-.^_`|~0123456789abcdefghijklmnopqrstuvwxyz"
                        "ABCDEFGHIJKLMNOPQRSTUVWXYZ")


def _check_timestamp_headers(names: tuple[str, ...]) -> None:
    if not names:
        raise ValueError("timestamp_headers must name at least one header, e.g. "
                         "[X-Timestamp-Us]")
    for n in names:
        if not n or not set(n) <= _HTTP_TOKEN:
            raise ValueError(f"timestamp_headers: {n!r} is not an HTTP header name")
        if n.lower() == "x-timestamp":  # mjpg-streamer: wall-clock seconds, not time_boot
            raise ValueError("timestamp_headers: X-Timestamp is mjpg-streamer's wall-clock "
                             "time in seconds, not the autopilot's time_boot in us")


@dataclass(frozen=True)
class CameraConfig:
    # a V4L2 device (/dev/videoN, index), gst:PIPELINE, an MJPEG http:// or rtsp:// URL,
    # a file (companion.vision.capture)
    source: str = "0"
    calibration: str = ""  # OpenCV YAML or ROS camera_info (relative to the config)
    mount: str = "forward"  # forward | downward
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    timestamps: str = "auto"  # auto (MJPEG headers when present) | latency
    # MJPEG part headers carrying the capture time (autopilot time_boot, us); first wins
    timestamp_headers: tuple[str, ...] = ("X-Timestamp-Us", "X-Time-Boot-Us")
    latency_s: float = 0.03  # capture -> receive, for a source without timestamps
    open_timeout_s: float = 5.0
    read_timeout_s: float = 2.0
    # what to ask a V4L2 device for (format, size, fps) and RTSP's transport
    capture: CaptureSettings = field(default_factory=CaptureSettings)

    def __post_init__(self) -> None:
        if self.mount not in ("forward", "downward"):
            raise ValueError(f"mount must be forward or downward, got {self.mount!r}")
        if self.timestamps not in ("auto", "latency"):
            raise ValueError("timestamps must be auto (the source's: MJPEG headers, V4L2 "
                             "driver stamps) or latency")
        if not 0.0 <= self.latency_s < 1.0:
            raise ValueError("latency_s must be in [0, 1)")
        _check_timestamp_headers(self.timestamp_headers)
        if not (self.open_timeout_s > 0.0 and self.read_timeout_s > 0.0):
            raise ValueError("open_timeout_s and read_timeout_s must be > 0")


@dataclass(frozen=True)
class VisionConfig:
    detector: str = "dots"  # dots | aruco
    n_marks: int = 0  # 0: len(controller.desired.marks_W_m); aruco: 4
    aruco_dictionary: str = "DICT_4X4_50"
    aruco_id: int = 0

    def __post_init__(self) -> None:
        if self.detector not in ("dots", "aruco"):
            raise ValueError(f"detector must be dots or aruco, got {self.detector!r}")
        if self.n_marks < 0 or (self.detector == "aruco" and self.n_marks not in (0, 4)):
            raise ValueError("n_marks must be >= 0 (aruco: 4)")


@dataclass(frozen=True)
class DaemonConfig:
    engage: str = "flag"  # flag (--engage) | command (MAV_CMD to us) | rc (a switch)
    engage_command: int = MAV_CMD_USER_1
    engage_rc_channel: int = 0  # 1..18 with engage: rc
    engage_rc_threshold_us: int = 1700
    attitude_tracking: bool = True
    # the tracking's proportional and integral gains (companion.daemon.attitude): the
    # error's poles at -5, -5 1/s (critically damped), 0 for proportional only
    attitude_tracking_gain_1_s: float = 10.0
    attitude_tracking_integral_1_s2: float = 25.0
    max_servo_s: float = 0.0  # > 0: DONE after this long servoing (autopilot clock)
    takeover: bool = False  # an engage may take over a control mode another controller holds
    tlog: str = "companion.tlog"  # "" = no tlog (relative to --out DIR, else the config's dir)
    session_file: str = "companion.session"  # "" = none; relative as tlog (session_marker)
    # earlier sessions' tlogs kept as companion.1.tlog, .2, ... (companion.logs.tlog_rotate):
    # at most this many, and this much together (the newest first); 0 keeps none
    tlog_keep: int = 20
    tlog_keep_total_mb: float = 2000.0
    # the current session's tlog: a part this large is moved aside like an earlier
    # session's (companion.1.tlog ...) and the log goes on in a new part that begins with
    # the config record (each part replays alone); ~150 kB/s here, so ~55 min a part
    tlog_max_mb: float = 500.0
    machine: MachineParams = field(default_factory=MachineParams)
    failsafe: FailsafeParams = field(default_factory=FailsafeParams)
    hover: HoverParams = field(default_factory=HoverParams)
    sink: SinkParams = field(default_factory=SinkParams)
    hover_adapt: HoverAdaptParams = field(default_factory=HoverAdaptParams)

    def __post_init__(self) -> None:
        if self.engage not in ("flag", "command", "rc"):
            raise ValueError(f"engage must be flag, command or rc, got {self.engage!r}")
        if self.engage == "rc" and not 1 <= self.engage_rc_channel <= 18:
            raise ValueError("engage: rc needs engage_rc_channel in 1..18")
        if min(self.attitude_tracking_gain_1_s, self.attitude_tracking_integral_1_s2,
               self.max_servo_s) < 0.0:
            raise ValueError("attitude_tracking_gain_1_s, attitude_tracking_integral_1_s2 "
                             "and max_servo_s must be >= 0")
        if self.tlog_keep < 0 or not self.tlog_keep_total_mb > 0.0:
            raise ValueError("tlog_keep must be >= 0 and tlog_keep_total_mb > 0")
        if not 0.1 <= self.tlog_max_mb <= self.tlog_keep_total_mb:
            raise ValueError(f"tlog_max_mb must be in [0.1, tlog_keep_total_mb "
                             f"({self.tlog_keep_total_mb:g})], got {self.tlog_max_mb}")


@dataclass(frozen=True)
class RunConfig:
    """Everything ``companion run`` needs."""

    controller: ControllerConfig
    link: LinkConfig
    camera: CameraConfig
    vision: VisionConfig
    daemon: DaemonConfig
    source: str

    def n_marks(self) -> int:
        if self.vision.detector == "aruco":
            return 4
        if self.vision.n_marks:
            return self.vision.n_marks
        m = self.controller.desired.marks_W_m
        if m is None:
            raise ConfigError(self.source, "vision.n_marks",
                              "needed when controller.desired has no marks_W_m")
        return len(m)


_SECTIONS = ("link", "camera", "vision", "daemon")


def _set_dotted(node: dict[str, Any], dotted: str, value: Any, src: str, key: str) -> None:
    parts = dotted.split(".")
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(src, key, "is not a section")
        node[p] = nxt = dict(nxt)
        node = nxt
    node[parts[-1]] = value


def check_sources(rc: RunConfig, mavlink: bool = False, camera: bool = False) -> None:
    """For ``companion run`` / ``teach`` at start (exit 2): refuse a malformed link URL or
    camera URL and a missing or unusable calibration file (``mavlink`` / ``camera``: the
    URL came from that option). Whether the link and the camera answer is checked when
    they open (exit 3 / 4). Not for ``companion replay``, which needs neither."""
    src, link, cam = rc.source, rc.link, rc.camera
    why = mavlink_url_problem(link.url)
    if why:
        raise ConfigError(src, "--mavlink" if mavlink else "link.url", why)
    why = camera_source_problem(cam.source)
    if why is None and source_kind(cam.source) == "gstreamer":
        why = gstreamer_problem(cam.source)
    if why:
        raise ConfigError(src, "--camera" if camera else "camera.source", why)
    if not os.path.isfile(cam.calibration):
        raise ConfigError(src, "camera.calibration", f"file {cam.calibration!r} not found")
    from companion.vision.calibration import CalibrationError, load_calibration

    try:
        k = load_calibration(cam.calibration)
    except (CalibrationError, OSError) as exc:
        raise ConfigError(src, "camera.calibration", f"unusable: {exc}") from None
    c = cam.capture
    if c.width_px and (k.width_px, k.height_px) != (c.width_px, c.height_px):
        raise ConfigError(src, "camera.capture.width_px", f"{c.width_px}x{c.height_px} is "
                          f"not the calibration's {k.width_px}x{k.height_px} "
                          f"({cam.calibration})")


def load_run_config(path: str | os.PathLike[str], *, mavlink: str | None = None,
                    camera: str | None = None, overrides: dict[str, Any] | None = None,
                    out_dir: str | None = None) -> RunConfig:
    """Load all sections; command-line URLs override the file's. ``overrides`` maps
    dotted keys to values: ``link.*``, ``camera.*``, ``vision.*``, ``daemon.*`` go to those
    sections, anything else (or ``controller.*``) to the controller. Relative
    ``daemon.tlog`` / ``daemon.session_file`` paths are in ``out_dir`` (``--out``), else
    in the config file's directory (never the working directory)."""
    src = os.fspath(path)
    data = load_yaml(src)
    ov: dict[str, Any] = dict(overrides or {})
    sect: dict[str, dict[str, Any]] = {k: dict(data.get(k) or {}) for k in _SECTIONS}
    for key in list(ov):
        head, _, rest = key.partition(".")
        if head in _SECTIONS and rest:
            _set_dotted(sect[head], rest, ov.pop(key), src, key)
        elif head == "controller" and rest:
            ov[rest] = ov.pop(key)
    ctl = load_controller(src, ov)
    link = build(LinkConfig, sect["link"], src, "link")
    cam = build(CameraConfig, sect["camera"], src, "camera")
    vis = build(VisionConfig, sect["vision"], src, "vision")
    dmn = build(DaemonConfig, sect["daemon"], src, "daemon")
    if mavlink:
        link = replace(link, url=mavlink)
    if camera:
        cam = replace(cam, source=camera)
    if not cam.calibration:
        raise ConfigError(src, "camera.calibration", "required (OpenCV YAML or ROS "
                          "camera_info file)")
    calib = cam.calibration
    if not os.path.isabs(calib):
        calib = os.path.join(os.path.dirname(os.path.abspath(src)), calib)
    cam = replace(cam, calibration=calib)
    if link.signing_key_file:
        key_file = link.signing_key_file
        if not os.path.isabs(key_file):
            key_file = os.path.join(os.path.dirname(os.path.abspath(src)), key_file)
        load_key(key_file, "link.signing_key_file")  # refuse a bad key file now (exit 2)
        link = replace(link, signing_key_file=key_file)
    base = out_dir if out_dir else os.path.dirname(os.path.abspath(src))
    dmn = replace(dmn, tlog=_in_dir(base, dmn.tlog),
                  session_file=_in_dir(base, dmn.session_file))
    rc = RunConfig(ctl, link, cam, vis, dmn, src)
    rc.n_marks()
    return rc


def _in_dir(base: str, path: str) -> str:
    """``path`` relative to ``base`` ("" stays "": off)."""
    if not path or os.path.isabs(path):
        return path
    return os.path.join(base, path)
